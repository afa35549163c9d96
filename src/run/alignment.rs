//! The alignment state (`RUN_DIR/alignment.json`): everything needed to re-derive the trajectory
//! and the fused map from the cached window predictions without re-running the alignment — per
//! window its scale, its placement in the world, its confidence threshold, the frames it owns and
//! its deformation and the identity of its cache file; per camera its rig transform.

use std::path::{Path, PathBuf};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::WINDOWS_DIR;
use crate::atomic;
use crate::error::{Error, Result};
use crate::geom::{Mat4, Rigid3, Rows4, ThinPlateSpline, Vec3, decompose_projection, is_rotation};
use crate::window::{
    SparseImage, SparseWindow, WindowFile, WindowPrediction, read_poses, read_poses_hashed,
    read_sparse_window, window_file_name,
};

/// The alignment state's file name inside a run folder.
pub const ALIGNMENT: &str = "alignment.json";

/// How windows were aligned and where each one went.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Alignment {
    /// `talo`, `sim3` or `sl4`.
    pub method: String,
    /// Scene camera index of the reference camera.
    pub reference_camera: u32,
    pub windows: Vec<WindowAlignment>,
    /// `T_reference_from_camera` of every used camera (scene camera index → transform) after rig
    /// averaging; the reference camera's is the identity.
    pub rig: Vec<RigCamera>,
    /// Spacing of the lattice the deformations are applied through, world units (0 = exactly).
    pub lattice_spacing: f64,
}

/// One window's place in the world.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WindowAlignment {
    /// Scale applied to the window's points and pose translations before placing it.
    pub scale: f64,
    /// The scaled window frame in the world (the first window's frame): rigid for TALO and Sim(3)
    /// (whose scale is in `scale`), a general 4×4 projective map for SL(4).
    pub T_world_from_window: Rows4,
    /// Points with confidence below this were not used or fused.
    pub confidence_threshold: f32,
    /// Scene frame indices this window owns in the outputs (the frames new in it).
    pub owned_frames: Vec<u32>,
    /// The window's deformation in world coordinates; `None` = registration alone.
    pub tps: Option<ThinPlateSpline>,
    /// What the window's cache file (`windows/wNNNNN.npz`) was when the alignment read it, so
    /// that re-deriving the outputs from another file is refused. Filled by `reconstruct` from
    /// the files its alignment read; absent in files of older talos, which are refused.
    #[serde(default)]
    pub file: Option<WindowFile>,
}

/// A camera's rig transform.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RigCamera {
    pub camera: u32,
    pub T_reference_from_camera: Rows4,
}

impl Alignment {
    /// Reads `RUN_DIR/alignment.json` and checks every number in it ([`Alignment::check`]).
    pub fn read(run_dir: &Path) -> Result<Alignment> {
        let path = run_dir.join(ALIGNMENT);
        let text = std::fs::read_to_string(&path)
            .map_err(|e| Error::input(&path, format!("cannot read the alignment state: {e}")))?;
        let alignment: Alignment = serde_json::from_str(&text)
            .map_err(|e| Error::input(&path, format!("not a talo alignment state: {e}")))?;
        alignment.check().map_err(|why| Error::input(&path, why))?;
        if let Some(k) = alignment
            .windows
            .iter()
            .position(|w| w.file.as_ref().is_none_or(|f| f.xxh3_64.is_empty()))
        {
            return Err(Error::input(
                &path,
                format!(
                    "windows[{k}].file: missing or without `xxh3_64` (an alignment state written by an older talo; re-run `talo reconstruct` into this run folder, which reuses the cached windows)"
                ),
            ));
        }
        let extra = window_path(run_dir, alignment.windows.len());
        if extra.exists() {
            return Err(Error::input(
                &path,
                format!(
                    "{} windows, but the cache also has {} (expected the alignment state of these windows; re-run `talo reconstruct`)",
                    alignment.windows.len(),
                    extra.display()
                ),
            ));
        }
        Ok(alignment)
    }

    /// Reads window `k`'s prediction from `RUN_DIR/windows/` as the map is made from it, its
    /// pixels of positive confidence held sparsely, of the images `wanted(frame, camera)` picks
    /// alone (all where `None`; [`read_sparse_window`]). A file other than the one the alignment
    /// state was made from (a different size or hash) is refused, naming both files.
    pub fn read_sparse_window(
        &self,
        run_dir: &Path,
        k: usize,
        wanted: Option<&dyn Fn(u32, u32) -> bool>,
    ) -> Result<SparseWindow> {
        let path = kept_window_path(run_dir, k)?;
        let recorded = self.windows.get(k).and_then(|w| w.file.as_ref());
        let file = std::fs::File::open(&path)
            .map_err(|e| Error::input(&path, format!("cannot read: {e}")))?;
        let (window, found) = read_sparse_window(&path, file, recorded, wanted)?;
        self.check_file(run_dir, k, &path, &found)?;
        Ok(window)
    }

    /// [`Alignment::read_sparse_window`] of the images and poses alone ([`read_poses`]): what the
    /// trajectories are made from. Unless `checked`, only the file's per-image arrays are read
    /// and the file is not checked against the alignment: for a caller that reads every window
    /// with [`Alignment::read_sparse_window`] afterwards (which checks it) before it writes
    /// anything.
    pub fn read_window_poses(
        &self,
        run_dir: &Path,
        k: usize,
        checked: bool,
    ) -> Result<WindowPrediction> {
        let path = kept_window_path(run_dir, k)?;
        if !checked {
            return read_poses(&path);
        }
        let (poses, found) = read_poses_hashed(&path)?;
        self.check_file(run_dir, k, &path, &found)?;
        Ok(poses)
    }

    /// Refuses window `k`'s file `found` at `path` unless it is the one the alignment recorded
    /// (where it recorded one).
    fn check_file(&self, run_dir: &Path, k: usize, path: &Path, found: &WindowFile) -> Result<()> {
        let recorded = self.windows.get(k).and_then(|w| w.file.as_ref());
        if let Some(recorded) = recorded
            && recorded != found
        {
            return Err(Error::input(
                path,
                format!(
                    "{} bytes with XXH3 {}, but {} recorded windows[{k}] as {} bytes with XXH3 {} (the window file changed after the alignment; re-run `talo reconstruct`)",
                    found.bytes,
                    found.xxh3_64,
                    run_dir.join(ALIGNMENT).display(),
                    recorded.bytes,
                    recorded.xxh3_64
                ),
            ));
        }
        Ok(())
    }

    /// Whether every number is one talo can have written, the field and the reason if not: the
    /// method is known; scales are positive; every value is finite and at most
    /// [`MAX_MAGNITUDE`] in magnitude, so that the points carried through stay finite in f32;
    /// placements of `talo` and `sim3` and every rig transform are rigid; an `sl4` placement is
    /// invertible; deformations have one weight per centre.
    pub fn check(&self) -> std::result::Result<(), String> {
        let rigid_placement = match self.method.as_str() {
            "talo" | "sim3" => true,
            "sl4" => false,
            other => return Err(format!("method: {other:?} (expected talo, sim3 or sl4)")),
        };
        let rows = |T: &Rows4| T.iter().flatten().copied().collect::<Vec<f64>>();
        bounded("lattice_spacing", std::iter::once(self.lattice_spacing))?;
        if self.lattice_spacing < 0.0 {
            return Err(format!(
                "lattice_spacing: {} (expected ≥ 0)",
                self.lattice_spacing
            ));
        }
        for (k, window) in self.windows.iter().enumerate() {
            let at = format!("windows[{k}]");
            bounded(&format!("{at}.scale"), std::iter::once(window.scale))?;
            if !(window.scale > 0.0) {
                return Err(format!("{at}.scale: {} (expected > 0)", window.scale));
            }
            let field = format!("{at}.T_world_from_window");
            bounded(&field, rows(&window.T_world_from_window))?;
            if rigid_placement {
                check_rigid(&field, &window.T_world_from_window)?;
            } else if !(Mat4::from_fn(|r, c| window.T_world_from_window[r][c])
                .determinant()
                .abs()
                > 1e-12)
            {
                return Err(format!(
                    "{field}: a singular matrix (expected an invertible projective map)"
                ));
            }
            let threshold = f64::from(window.confidence_threshold);
            bounded(
                &format!("{at}.confidence_threshold"),
                std::iter::once(threshold),
            )?;
            if threshold < 0.0 {
                return Err(format!(
                    "{at}.confidence_threshold: {threshold} (expected ≥ 0)"
                ));
            }
            if let Some(tps) = &window.tps {
                let field = format!("{at}.tps");
                if tps.centres.len() != tps.weights.len() {
                    return Err(format!(
                        "{field}: {} centres and {} weights (expected one weight per centre)",
                        tps.centres.len(),
                        tps.weights.len()
                    ));
                }
                let values = tps
                    .centres
                    .iter()
                    .chain(&tps.weights)
                    .chain(&tps.affine)
                    .flatten()
                    .copied();
                bounded(&field, values)?;
            }
        }
        for (i, rig) in self.rig.iter().enumerate() {
            let field = format!("rig[{i}].T_reference_from_camera");
            bounded(&field, rows(&rig.T_reference_from_camera))?;
            check_rigid(&field, &rig.T_reference_from_camera)?;
        }
        Ok(())
    }

    pub fn write(&self, run_dir: &Path) -> Result<()> {
        let json = serde_json::to_vec(self)
            .map_err(|e| Error::Failed(format!("cannot serialise the alignment state: {e}")))?;
        atomic::write_bytes(&run_dir.join(ALIGNMENT), &json)
    }

    /// `T_reference_from_camera` of scene camera `camera` (identity if unknown).
    pub fn rig_transform(&self, camera: u32) -> Rigid3 {
        self.rig
            .iter()
            .find(|r| r.camera == camera)
            .map_or(Rigid3::identity(), |r| {
                Rigid3::from_rows(&r.T_reference_from_camera)
            })
    }

    /// The world pose of the reference camera at every frame of the windows, in frame order, from
    /// each window's `(alignment, images)`: its alignment as it applies to the images (the poses
    /// of a prediction of it). With a rig (rig averaging on), the mean (chordal L2 rotation, mean
    /// translation) of the poses every window that predicted the frame gives it, as each
    /// [`Self::T_world_from_reference`]: two consecutive windows predict the frames they share
    /// independently, and the registration places them on each other, so their mean halves the
    /// variance of what is independent in their errors. The world's anchor (the first window's
    /// first image) keeps its exact pose, which defines the world frame. Without a rig, the pose
    /// of the window that owns the frame.
    pub fn reference_poses<'a>(
        &self,
        windows: impl IntoIterator<Item = (&'a WindowAlignment, &'a WindowPrediction)>,
    ) -> Vec<(u32, Rigid3)> {
        let pooled = !self.rig.is_empty();
        let mut anchor = None;
        let mut poses = Vec::new();
        for (window, images) in windows {
            anchor = anchor.or(images.frame.first().copied());
            for s in (0..images.len()).filter(|&s| {
                (pooled || window.owned_frames.contains(&images.frame[s]))
                    && images.camera[s] == self.reference_camera
            }) {
                poses.push((
                    images.frame[s],
                    self.T_world_from_reference(window, images, s),
                ));
            }
        }
        // Stable: each frame's poses stay in window order, the anchor's first.
        poses.sort_by_key(|(frame, _)| *frame);
        poses
            .chunk_by(|a, b| a.0 == b.0)
            .map(|same_frame| match same_frame {
                [only] => *only,
                [first, ..] if Some(first.0) == anchor => *first,
                _ => {
                    let poses: Vec<Rigid3> = same_frame.iter().map(|&(_, T)| T).collect();
                    (
                        same_frame[0].0,
                        Rigid3::mean(&poses).expect("two poses or more"),
                    )
                }
            })
            .collect()
    }

    /// The world pose of the reference camera at the frame of image `s` (a reference-camera image)
    /// of `window`'s `prediction`. With a rig, the mean (chordal L2 rotation, mean translation) of
    /// the poses that each of the frame's images implies through its camera's rig transform: as
    /// rig averaging (supplementary) pools each camera's pose relative to the reference over time,
    /// this pools the frame's images, so that one image's pose noise is averaged with the others'.
    /// Without a rig, and for a window's first image (whose pose defines the window frame, exact
    /// by construction, and for the first window the world origin), the image's own pose.
    pub fn T_world_from_reference(
        &self,
        window: &WindowAlignment,
        prediction: &WindowPrediction,
        s: usize,
    ) -> Rigid3 {
        let own = window.T_world_from_camera(prediction, s);
        if self.rig.is_empty() || s == 0 {
            return own;
        }
        let implied: Vec<Rigid3> = (0..prediction.len())
            .filter(|&j| prediction.frame[j] == prediction.frame[s])
            .filter_map(|j| {
                let rig = self.rig.iter().find(|r| r.camera == prediction.camera[j])?;
                let T_reference_from_camera = Rigid3::from_rows(&rig.T_reference_from_camera);
                Some(window.T_world_from_camera(prediction, j) * T_reference_from_camera.inverse())
            })
            .collect();
        Rigid3::mean(&implied).unwrap_or(own)
    }
}

impl WindowAlignment {
    /// The world pose of image `s` of `prediction` (the window's own, unscaled prediction):
    /// `T_world_from_window · scale(T_window_from_camera)` for a rigid placement; for a projective
    /// one (SL(4)) the pose of the projected camera `K·T_camera_from_window·inv(M)`, decomposed
    /// into `K'·[R | t]` with K' discarded.
    pub fn T_world_from_camera(&self, prediction: &WindowPrediction, s: usize) -> Rigid3 {
        let T = prediction.T_window_from_camera[s];
        let T_window_from_camera = Rigid3::new(T.rotation, self.scale * T.translation);
        let M = Mat4::from_fn(|r, c| self.T_world_from_window[r][c]);
        let rigid = Rigid3::from_matrix(&M);
        if (M - rigid.to_matrix()).abs().max() < 1e-9 && is_rotation(&rigid.rotation, 1e-6) {
            return rigid * T_window_from_camera;
        }
        let projection = prediction.K[s]
            * T_window_from_camera
                .inverse()
                .to_matrix()
                .fixed_view::<3, 4>(0, 0);
        let projected = M.try_inverse().map(|inverse| projection * inverse);
        match projected.as_ref().and_then(decompose_projection) {
            Some((_, T_camera_from_world)) => T_camera_from_world.inverse(),
            None => rigid * T_window_from_camera,
        }
    }

    /// The points of `image` placed in the world (homogeneous map for SL(4)), as xyz triples, of
    /// every pixel it holds. Each point is first scaled in single precision, `p · (scale as f32)`,
    /// as TALO's stages read the points of the window they align: so both see the same bits. A
    /// placement whose last row is `0 0 0 1` (all but SL(4)'s) divides by nothing.
    pub fn placed_points(&self, image: &SparseImage) -> Vec<f32> {
        let M = Mat4::from_fn(|r, c| self.T_world_from_window[r][c]);
        let projective = self.T_world_from_window[3] != [0.0, 0.0, 0.0, 1.0];
        let affine = M.fixed_view::<3, 4>(0, 0).into_owned();
        let scale = self.scale as f32;
        let mut placed = Vec::with_capacity(3 * image.len());
        for p in &image.points {
            let p = Vec3::new(
                (p[0] * scale) as f64,
                (p[1] * scale) as f64,
                (p[2] * scale) as f64,
            );
            let x = if projective {
                let x = M * p.push(1.0);
                x.xyz() / x.w
            } else {
                affine * p.push(1.0)
            };
            placed.extend([x.x as f32, x.y as f32, x.z as f32]);
        }
        placed
    }

    /// The points of each of `images` in the world, deformed, in their order: of every pixel each
    /// holds, which are this window's confident ones where its pixels were kept at
    /// [`Self::confidence_threshold`] ([`crate::window::SparsePixels::retain_at`]). The images are
    /// placed in parallel ([`Self::placed_points`]), then deformed together (the lattice nodes
    /// they share evaluated once).
    pub fn world_points_of(&self, images: &[&SparseImage], lattice_spacing: f64) -> Vec<Vec<f32>> {
        let mut placed: Vec<Vec<f32>> = images
            .par_iter()
            .map(|image| self.placed_points(image))
            .collect();
        let mut clouds: Vec<&mut [f32]> = placed.iter_mut().map(Vec::as_mut_slice).collect();
        deform(&mut clouds, self.tps.as_ref(), lattice_spacing);
        placed
    }
}

/// Applies `tps` to clouds of placed points (xyz triples, in place) through a lattice of spacing
/// `lattice_spacing`, or exactly where it is 0: each point moves as it would alone.
pub fn deform(clouds: &mut [&mut [f32]], tps: Option<&ThinPlateSpline>, lattice_spacing: f64) {
    match tps {
        Some(tps) if lattice_spacing > 0.0 => {
            tps.apply_on_lattice(clouds, lattice_spacing, LATTICE_MAX_NODES)
        }
        Some(tps) => clouds.iter_mut().for_each(|points| tps.apply_exact(points)),
        None => {}
    }
}

/// The cache file of window `k` in `run_dir`.
fn window_path(run_dir: &Path, k: usize) -> PathBuf {
    run_dir.join(WINDOWS_DIR).join(window_file_name(k))
}

/// [`window_path`], refused where the run kept no such file.
fn kept_window_path(run_dir: &Path, k: usize) -> Result<PathBuf> {
    let path = window_path(run_dir, k);
    if !path.exists() {
        return Err(Error::input(
            &path,
            "missing: talo re-derives a run's points and per-image poses from its window predictions, and this run kept none (made with `talo reconstruct --drop-windows`, or its windows/ emptied); its map.ply and trajectories are as it wrote them, or re-run `talo reconstruct` without --drop-windows",
        ));
    }
    Ok(path)
}

/// The largest magnitude of a number in the alignment state: a world of a million kilometres in
/// metres, far beyond any run, and small enough that points carried through it stay finite in f32.
pub const MAX_MAGNITUDE: f64 = 1e9;

/// Tolerance on `RᵀR = I`, `det R = 1` and the last row `0 0 0 1` of a rigid transform read back.
const RIGID_TOLERANCE: f64 = 1e-6;

fn bounded(field: &str, values: impl IntoIterator<Item = f64>) -> std::result::Result<(), String> {
    match values
        .into_iter()
        .find(|v| !(v.is_finite() && v.abs() <= MAX_MAGNITUDE))
    {
        Some(v) => Err(format!(
            "{field}: the value {} (expected finite values of magnitude at most {MAX_MAGNITUDE:e})",
            if v.abs() < 1e6 {
                v.to_string()
            } else {
                format!("{v:e}")
            }
        )),
        None => Ok(()),
    }
}

fn check_rigid(field: &str, T: &Rows4) -> std::result::Result<(), String> {
    let rotation = crate::geom::Mat3::from_fn(|r, c| T[r][c]);
    if !is_rotation(&rotation, RIGID_TOLERANCE) {
        return Err(format!(
            "{field}: the rotation block is not orthonormal with determinant 1 (expected a rigid transform, tolerance {RIGID_TOLERANCE:e})"
        ));
    }
    if T[3]
        .iter()
        .zip([0.0, 0.0, 0.0, 1.0])
        .any(|(a, b)| (a - b).abs() > RIGID_TOLERANCE)
    {
        return Err(format!(
            "{field}: the last row is {:?} (expected [0, 0, 0, 1])",
            T[3]
        ));
    }
    Ok(())
}

/// Upper bound on the nodes of the lattice one image is deformed through.
pub const LATTICE_MAX_NODES: usize = 1 << 24;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::{Mat3, Sim3};

    fn prediction() -> WindowPrediction {
        WindowPrediction {
            frame: vec![0],
            camera: vec![0],
            K: vec![Mat3::new(
                300.0, 0.0, 160.0, 0.0, 300.0, 90.0, 0.0, 0.0, 1.0,
            )],
            T_window_from_camera: vec![Rigid3::new(
                nalgebra::Rotation3::from_euler_angles(0.1, -0.3, 0.2).into_inner(),
                Vec3::new(1.0, 2.0, -0.5),
            )],
            height: 1,
            width: 1,
            points: vec![0.0, 0.0, 5.0],
            conf: vec![1.0],
            rgb: None,
        }
    }

    #[test]
    fn a_frames_reference_pose_pools_every_image_through_the_rig() {
        let rig_of = |c: u32| {
            Rigid3::new(
                nalgebra::Rotation3::from_euler_angles(0.0, 0.8 * c as f64, 0.0).into_inner(),
                Vec3::new(0.5 * c as f64, 0.0, -0.2 * c as f64),
            )
        };
        let T_window_from_reference = Rigid3::new(
            nalgebra::Rotation3::from_euler_angles(0.1, -0.3, 0.2).into_inner(),
            Vec3::new(1.0, 2.0, -0.5),
        );
        // The window's anchor (frame 0, camera 0, the identity) with camera 1 of frame 0 off by a
        // metre, then three cameras of frame 1, camera 2's pose off by 0.3 m.
        let mut prediction = prediction();
        prediction.frame = vec![0, 0, 1, 1, 1];
        prediction.camera = vec![0, 1, 0, 1, 2];
        prediction.K = vec![prediction.K[0]; 5];
        prediction.T_window_from_camera = vec![Rigid3::identity(), rig_of(1)];
        prediction.T_window_from_camera[1].translation += Vec3::new(1.0, 0.0, 0.0);
        prediction
            .T_window_from_camera
            .extend((0..3).map(|c| T_window_from_reference * rig_of(c)));
        prediction.T_window_from_camera[4].translation += Vec3::new(0.3, 0.0, 0.0);
        prediction.points = [0.0, 0.0, 5.0].repeat(5);
        prediction.conf = vec![1.0; 5];
        let window = WindowAlignment {
            scale: 1.0,
            T_world_from_window: Rigid3::identity().to_rows(),
            confidence_threshold: 0.0,
            owned_frames: vec![0, 1],
            tps: None,
            file: None,
        };
        let mut alignment = Alignment {
            method: "talo".into(),
            reference_camera: 0,
            windows: vec![window.clone()],
            rig: (0..3)
                .map(|c| RigCamera {
                    camera: c,
                    T_reference_from_camera: rig_of(c).to_rows(),
                })
                .collect(),
            lattice_spacing: 0.0,
        };
        let anchor = alignment.T_world_from_reference(&window, &prediction, 0);
        assert_eq!(
            anchor,
            Rigid3::identity(),
            "the anchor keeps its exact pose"
        );
        let pooled = alignment.T_world_from_reference(&window, &prediction, 2);
        assert!(
            (pooled.rotation - T_window_from_reference.rotation)
                .abs()
                .max()
                < 1e-12
        );
        let offset = pooled.translation - T_window_from_reference.translation;
        assert!(
            (offset - Vec3::new(0.1, 0.0, 0.0)).norm() < 1e-12,
            "one image's 0.3 m error is a third of the pooled pose's: {offset}"
        );
        alignment.rig.clear();
        let own = alignment.T_world_from_reference(&window, &prediction, 2);
        assert_eq!(
            own, T_window_from_reference,
            "without a rig, the image's own pose"
        );
    }

    #[test]
    fn a_frame_two_windows_predict_takes_the_mean_of_their_poses() {
        let turn =
            |angle: f64| nalgebra::Rotation3::from_axis_angle(&Vec3::z_axis(), angle).into_inner();
        // Window 0 (frames 0–1) is the world frame; window 1 (frames 1–2) is placed a metre on,
        // and predicts frame 1 0.2 m and 0.1 rad away from where window 0 does. A third window
        // predicts frame 0, the world's anchor, elsewhere.
        let one_camera = |frames: Vec<u32>, poses: Vec<Rigid3>| {
            let mut prediction = prediction();
            prediction.K = vec![prediction.K[0]; frames.len()];
            prediction.camera = vec![0; frames.len()];
            prediction.points = [0.0, 0.0, 5.0].repeat(frames.len());
            prediction.conf = vec![1.0; frames.len()];
            prediction.frame = frames;
            prediction.T_window_from_camera = poses;
            prediction
        };
        let frame_1 = Rigid3::new(turn(0.3), Vec3::new(1.0, 0.0, 0.0));
        let first = one_camera(vec![0, 1], vec![Rigid3::identity(), frame_1]);
        let second = one_camera(
            vec![1, 2],
            vec![
                Rigid3::identity(),
                Rigid3::new(turn(0.2), Vec3::new(1.5, 0.0, 0.0)),
            ],
        );
        let placed = |T_world_from_window: Rigid3, owned_frames: Vec<u32>| WindowAlignment {
            scale: 1.0,
            T_world_from_window: T_world_from_window.to_rows(),
            confidence_threshold: 0.0,
            owned_frames,
            tps: None,
            file: None,
        };
        let second_frame_1 = Rigid3::new(turn(0.4), Vec3::new(1.2, 0.0, 0.0));
        let third = one_camera(vec![0], vec![Rigid3::identity()]);
        let windows = [
            placed(Rigid3::identity(), vec![0, 1]),
            placed(second_frame_1, vec![2]),
            placed(Rigid3::new(turn(0.1), Vec3::new(0.0, 0.5, 0.0)), vec![]),
        ];
        let mut alignment = Alignment {
            method: "talo".into(),
            reference_camera: 0,
            windows: windows.to_vec(),
            rig: vec![RigCamera {
                camera: 0,
                T_reference_from_camera: Rigid3::identity().to_rows(),
            }],
            lattice_spacing: 0.0,
        };
        let poses = alignment.reference_poses(windows.iter().zip([&first, &second, &third]));
        assert_eq!(poses.iter().map(|p| p.0).collect::<Vec<_>>(), [0, 1, 2]);
        assert_eq!(
            poses[0].1,
            Rigid3::identity(),
            "the anchor keeps its exact pose"
        );
        let mean = poses[1].1;
        assert!(
            (mean.translation - Vec3::new(1.1, 0.0, 0.0)).norm() < 1e-12,
            "{mean:?}"
        );
        assert!((mean.rotation - turn(0.35)).abs().max() < 1e-12, "{mean:?}");
        let only = second_frame_1 * second.T_window_from_camera[1];
        assert!((poses[2].1.to_matrix() - only.to_matrix()).abs().max() < 1e-12);
        // Without a rig (rig averaging off), each frame's pose is its owner's.
        alignment.rig.clear();
        let owned = alignment.reference_poses(windows.iter().zip([&first, &second, &third]));
        assert_eq!(owned[1], (1, frame_1));
    }

    #[test]
    fn pose_decomposition_returns_the_rigid_pose_of_a_camera_moved_by_a_known_similarity() {
        let similarity = Sim3 {
            scale: 2.5,
            rotation: nalgebra::Rotation3::from_euler_angles(0.3, 0.2, -0.4).into_inner(),
            translation: Vec3::new(3.0, -1.0, 2.0),
        };
        let M = similarity.to_matrix();
        // As a general 4×4 (the SL(4) path): the projected camera's pose.
        let projective = WindowAlignment {
            scale: 1.0,
            T_world_from_window: std::array::from_fn(|r| std::array::from_fn(|c| M[(r, c)])),
            confidence_threshold: 0.0,
            owned_frames: vec![0],
            tps: None,
            file: None,
        };
        let prediction = prediction();
        let expected = similarity.transform_pose(&prediction.T_window_from_camera[0]);
        let found = projective.T_world_from_camera(&prediction, 0);
        assert!(
            (found.to_matrix() - expected.to_matrix()).abs().max() < 1e-9,
            "{found:?} vs {expected:?}"
        );
        // As scale and rigid part (the TALO and Sim(3) path): the same pose.
        let split = WindowAlignment {
            scale: 2.5,
            T_world_from_window: Rigid3::new(similarity.rotation, similarity.translation).to_rows(),
            ..projective.clone()
        };
        assert!(
            (split.T_world_from_camera(&prediction, 0).to_matrix() - expected.to_matrix())
                .abs()
                .max()
                < 1e-9
        );
        let pixels = crate::window::SparsePixels::of(&prediction, 0.0);
        let points = split.placed_points(&pixels.images[0]);
        let point = similarity.transform_point(&Vec3::new(0.0, 0.0, 5.0));
        assert!(
            (Vec3::new(points[0] as f64, points[1] as f64, points[2] as f64) - point).norm() < 1e-4
        );
    }
}
