//! `talo export`: re-derives a run folder's trajectories and fused map from its alignment state and
//! cached window predictions, filters the points, and writes them for downstream tools — TUM and
//! KITTI trajectories, PLY and LAS 1.4 point clouds, a COLMAP model, a nerfstudio
//! `transforms.json` and a Foxglove recording (MCAP). Every output is written under a temporary
//! name and all are renamed into place only when all of them have been made, so a failing export
//! (a missing or corrupted window file) leaves no partial output. Depends on `scene`, `run`,
//! `window` and `geom`, and on the Foxglove SDK for MCAP.

mod colmap;
pub use colmap::ColmapFormat;
mod filter;
mod las;
mod mcap;
mod nerfstudio;
mod trajectory;

pub use filter::{FrameRange, PointFilter, percentile, voxel_downsample};
pub use las::{LAS_SCALE_M, las_bytes};
pub use trajectory::{kitti_text, tum_text};

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use indicatif::ProgressBar;

use crate::atomic;
use crate::error::{Error, Result};
use crate::geom::{Rigid3, Sim3, Vec3, align_poses};
use crate::run::ply::{PlyOptions, PointCloud, write_ply_with};
use crate::run::tum::timestamp_s_from_ns;
use crate::run::{Alignment, RunManifest};
use crate::scene::{Intrinsics, Scene, validate_scene};

/// Grey for points of predictions made without their images (as in the run's own `map.ply`).
const NO_COLOUR: [u8; 3] = [160, 160, 160];

/// Where an output goes: a file, or stdout (`-`) for the formats that allow it.
#[derive(Clone, Debug, PartialEq)]
pub enum Target {
    File(PathBuf),
    Stdout,
}

impl Target {
    /// `-` is stdout, anything else a path.
    pub fn parse(text: &str) -> Target {
        if text == "-" {
            Target::Stdout
        } else {
            Target::File(PathBuf::from(text))
        }
    }
}

/// Which cameras the trajectories are written for, and which cameras' points are kept.
#[derive(Clone, Debug, Default, PartialEq)]
pub enum CameraSelection {
    /// Trajectories: the reference camera; points: every camera.
    #[default]
    Reference,
    /// Every camera of the run: one trajectory file per camera, into a folder.
    All,
    /// These cameras by name: one file for a single camera, else a folder.
    Named(Vec<String>),
}

/// What to export and how.
#[derive(Clone, Debug, Default)]
pub struct ExportOptions {
    /// TUM trajectory (a folder with `--cameras all` or several cameras).
    pub tum: Option<Target>,
    /// KITTI trajectory, 12 numbers per line (a folder like `tum`).
    pub kitti: Option<Target>,
    /// PLY point cloud.
    pub ply: Option<Target>,
    /// ASCII PLY instead of binary little-endian.
    pub ply_ascii: bool,
    /// Add `frame` and `camera` index properties to the PLY.
    pub ply_indices: bool,
    /// LAS 1.4 point cloud.
    pub las: Option<PathBuf>,
    /// COLMAP model folder.
    pub colmap: Option<PathBuf>,
    /// Text or binary COLMAP files.
    pub colmap_format: ColmapFormat,
    /// nerfstudio folder (`transforms.json` and `sparse_pc.ply`).
    pub nerfstudio: Option<PathBuf>,
    /// Foxglove recording (MCAP).
    pub mcap: Option<PathBuf>,
    pub cameras: CameraSelection,
    pub filter: PointFilter,
    /// Voxel size for COLMAP's `points3D.txt` and nerfstudio's cloud when `filter.voxel_m` is unset.
    pub model_voxel_m: f64,
    /// Map everything into the ground-truth world with the Sim(3) that aligns the reference
    /// camera's poses to the scene's ground truth (the alignment of `talo eval`, with scale).
    pub metric_from_gt: bool,
}

/// What an export wrote.
#[derive(Debug, Default)]
pub struct ExportSummary {
    /// Files written, in order.
    pub files: Vec<PathBuf>,
    /// Bytes for stdout (the targets given as `-`), for the caller to print.
    pub stdout: Vec<u8>,
    /// Points in the point outputs after filtering.
    pub points: usize,
    /// Poses in the reference trajectory.
    pub poses: usize,
    /// The similarity applied by `--metric-from-gt`.
    pub metric_from_gt: Option<Sim3>,
}

/// Points with the frame and camera each came from.
#[derive(Clone, Debug, Default)]
pub struct ExportCloud {
    /// Positions (world, or ground-truth world after `--metric-from-gt`), colours, confidences.
    pub cloud: PointCloud,
    /// Scene frame index of each point.
    pub frame: Vec<u32>,
    /// Scene camera index of each point.
    pub camera: Vec<u32>,
}

impl ExportCloud {
    /// An empty cloud with colours and confidences, room for `n` points.
    pub fn with_capacity(n: usize) -> ExportCloud {
        ExportCloud {
            cloud: PointCloud {
                positions: Vec::with_capacity(n),
                rgb: Some(Vec::with_capacity(n)),
                confidence: Some(Vec::with_capacity(n)),
            },
            frame: Vec::with_capacity(n),
            camera: Vec::with_capacity(n),
        }
    }

    pub fn len(&self) -> usize {
        self.frame.len()
    }

    pub fn is_empty(&self) -> bool {
        self.frame.is_empty()
    }

    /// Appends one point.
    pub fn push(&mut self, position: Vec3, rgb: [u8; 3], confidence: f32, frame: u32, camera: u32) {
        self.cloud.positions.push(position);
        if let Some(c) = self.cloud.rgb.as_mut() {
            c.push(rgb);
        }
        if let Some(c) = self.cloud.confidence.as_mut() {
            c.push(confidence);
        }
        self.frame.push(frame);
        self.camera.push(camera);
    }
}

/// Everything an export is made from: the run's scene, its reference trajectory and its points.
pub struct RunData {
    pub scene: Scene,
    /// The scene folder (absolute, from `run.json`).
    pub scene_dir: PathBuf,
    /// Scene camera indices used by the run, reference first.
    pub cameras: Vec<u32>,
    pub alignment: Alignment,
    /// `(scene frame index, T_world_from_reference_camera)` in frame order.
    pub reference: Vec<(u32, Rigid3)>,
    /// The filtered points (before `--voxel`).
    pub points: ExportCloud,
    /// `--metric-from-gt`: the similarity from the run's world to the ground-truth world, applied
    /// to `points` already and to the trajectories by [`RunData::camera_trajectory`].
    pub T_gt_from_world: Option<Sim3>,
}

impl RunData {
    /// The scene's image of scene camera `camera` at `frame` (relative path), or where talo would
    /// have put it.
    pub fn image_path(&self, camera: u32, frame: u32) -> String {
        let name = &self.scene.cameras[camera as usize].name;
        self.scene
            .frames
            .iter()
            .find(|f| f.index == frame)
            .and_then(|f| f.samples.iter().find(|s| &s.camera == name))
            .map_or_else(
                || crate::scene::image_path(name, frame, "png"),
                |s| s.image.clone(),
            )
    }

    /// `T_world_from_camera` of scene camera `camera` at every frame of the trajectory.
    pub fn camera_trajectory(&self, camera: u32) -> Vec<(u32, Rigid3)> {
        let rig = self.alignment.rig_transform(camera);
        let place = |T_world_from_camera: Rigid3| {
            self.T_gt_from_world
                .as_ref()
                .map_or(T_world_from_camera, |sim| {
                    sim.transform_pose(&T_world_from_camera)
                })
        };
        self.reference
            .iter()
            .map(|&(frame, T_world_from_reference)| (frame, place(T_world_from_reference * rig)))
            .collect()
    }

    /// Frame time in seconds (the scene's clock).
    pub fn timestamp_s(&self, frame: u32) -> Result<f64> {
        self.scene.frames.iter().find(|f| f.index == frame).map(|f| timestamp_s_from_ns(f.timestamp_ns)).ok_or_else(|| {
            Error::Input(format!("{}: the run has frame {frame}, which the scene does not (expected the run's own scene)", self.scene.source.id))
        })
    }
}

/// Reads a run folder and re-derives its trajectory and its points, keeping the points `filter`
/// admits (all but `voxel_m`, which the point outputs apply).
pub fn load_run(run_dir: &Path, filter: &PointFilter, progress: &ProgressBar) -> Result<RunData> {
    let manifest = RunManifest::read(run_dir)?;
    let alignment = Alignment::read(run_dir)?;
    let mut scene = validate_scene(&manifest.scene_dir)?;
    use_predicted_intrinsics(&mut scene, &manifest);
    let cameras = manifest
        .cameras
        .iter()
        .map(|name| {
            scene
                .cameras
                .iter()
                .position(|c| &c.name == name)
                .map(|i| i as u32)
                .ok_or_else(|| {
                    Error::input(
                        &run_dir.join(crate::run::RUN_MANIFEST),
                        format!(
                            "camera `{name}` is not in the scene {}",
                            manifest.scene_dir.display()
                        ),
                    )
                })
        })
        .collect::<Result<Vec<_>>>()?;
    let keep_camera = filter.camera_indices(&scene, &cameras)?;
    let mut reference = Vec::new();
    let mut points = ExportCloud::with_capacity(0);
    progress.set_length(alignment.windows.len() as u64);
    for (k, window) in alignment.windows.iter().enumerate() {
        let prediction = alignment.read_window(run_dir, k)?;
        let mut window = window.clone();
        if let Some(p) = filter.min_conf_percentile {
            window.confidence_threshold = percentile(&prediction.conf, p);
        }
        let pixels = prediction.height * prediction.width;
        for s in
            (0..prediction.len()).filter(|&s| window.owned_frames.contains(&prediction.frame[s]))
        {
            let (frame, camera) = (prediction.frame[s], prediction.camera[s]);
            if camera == alignment.reference_camera {
                reference.push((
                    frame,
                    alignment.T_world_from_reference(&window, &prediction, s),
                ));
            }
            if !filter.frames.contains(frame) || !keep_camera.contains(&camera) {
                continue;
            }
            let (world, kept) = window.world_points(&prediction, s, alignment.lattice_spacing);
            let T_camera_from_window = prediction.T_window_from_camera[s].inverse();
            let offset = s * pixels;
            for (p, &i) in world.chunks_exact(3).zip(&kept) {
                let j = offset + i as usize;
                if let Some(max_depth_m) = filter.max_depth_m {
                    let q = &prediction.points[3 * j..3 * j + 3];
                    let depth_m = window.scale
                        * T_camera_from_window
                            .transform_point(&Vec3::new(q[0] as f64, q[1] as f64, q[2] as f64))
                            .z;
                    if depth_m.is_nan() || depth_m > max_depth_m {
                        continue;
                    }
                }
                let rgb = prediction.rgb.as_ref().map_or(NO_COLOUR, |rgb| {
                    [rgb[3 * j], rgb[3 * j + 1], rgb[3 * j + 2]]
                });
                points.push(
                    Vec3::new(p[0] as f64, p[1] as f64, p[2] as f64),
                    rgb,
                    prediction.conf[j],
                    frame,
                    camera,
                );
            }
        }
        progress.inc(1);
    }
    reference.sort_by_key(|(frame, _)| *frame);
    Ok(RunData {
        scene,
        scene_dir: manifest.scene_dir.clone(),
        cameras,
        alignment,
        reference,
        points,
        T_gt_from_world: None,
    })
}

/// Cameras the scene has no calibration for (`unknown.intrinsics`, e.g. an ingested video) get the
/// median of the intrinsics the model predicted for their images (in original pixels, recorded in
/// `run.json` by the ONNX models) instead of the scene's prior.
fn use_predicted_intrinsics(scene: &mut Scene, manifest: &RunManifest) {
    let unknown = scene.unknown.intrinsics.clone();
    for name in &unknown {
        let Some(slot) = manifest.cameras.iter().position(|c| c == name) else {
            continue;
        };
        let predicted: Vec<&Intrinsics> = manifest
            .windows
            .iter()
            .flat_map(|w| {
                w.intrinsics
                    .iter()
                    .skip(slot)
                    .step_by(manifest.cameras.len())
            })
            .collect();
        if predicted.is_empty() {
            continue;
        }
        let median = |value: fn(&Intrinsics) -> f64| {
            let mut values: Vec<f64> = predicted.iter().map(|k| value(k)).collect();
            values.sort_by(f64::total_cmp);
            values[values.len() / 2]
        };
        if let Some(camera) = scene.cameras.iter_mut().find(|c| &c.name == name) {
            camera.intrinsics = Intrinsics {
                fx: median(|k| k.fx),
                fy: median(|k| k.fy),
                cx: median(|k| k.cx),
                cy: median(|k| k.cy),
            };
        }
    }
}

/// The Sim(3) `T_gt_world_from_world` aligning the reference camera's poses to the scene's
/// ground-truth ones (`T_world_from_ego · T_ego_from_camera` of each frame), with scale, by the
/// alignment `talo eval` takes ([`align_poses`]: Umeyama on the centres, the rotation about a
/// straight drive from the orientations).
pub fn similarity_to_ground_truth(data: &RunData) -> Result<Sim3> {
    let camera = &data.scene.cameras[data.alignment.reference_camera as usize];
    let T_ego_from_camera = Rigid3::from_rows(&camera.T_ego_from_camera);
    let mut estimated = Vec::new();
    let mut truth = Vec::new();
    for &(frame, T_world_from_camera) in &data.reference {
        if let Some(f) = data.scene.frames.iter().find(|f| f.index == frame) {
            estimated.push(T_world_from_camera);
            truth.push(Rigid3::from_rows(&f.T_world_from_ego) * T_ego_from_camera);
        }
    }
    align_poses(&estimated, &truth, true)
        .map(|found| found.T_dst_from_src)
        .ok_or_else(|| {
            Error::Input(format!(
                "{}: --metric-from-gt needs at least 3 frames with ground-truth poses and a trajectory that moves (got {})",
                data.scene.source.id,
                estimated.len()
            ))
        })
}

/// Applies `T_gt_from_world` to the points and records it for the trajectories.
fn apply_similarity(data: &mut RunData, T_gt_from_world: &Sim3) {
    for p in &mut data.points.cloud.positions {
        *p = T_gt_from_world.transform_point(p);
    }
    data.T_gt_from_world = Some(*T_gt_from_world);
}

/// The outputs made so far: files staged under their temporary names (put in place together by
/// [`Outputs::commit`], removed if the export fails before), bytes bound for stdout.
#[derive(Default)]
struct Outputs {
    staged: Vec<atomic::Staged>,
    files: Vec<PathBuf>,
    stdout: Vec<u8>,
}

impl Outputs {
    /// Writes one output to `target`, refusing a file another output already went to
    /// ([`Outputs::refuse_twice`]).
    fn add(
        &mut self,
        target: &Target,
        write: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
    ) -> Result<()> {
        match target {
            Target::Stdout => write(&mut self.stdout)
                .map_err(|e| Error::Failed(format!("cannot render the output: {e}"))),
            Target::File(path) => self.add_owned(path, |mut file| write(&mut file).map(|()| file)),
        }
    }

    /// [`Outputs::add`] of a file whose writer owns and seeks it ([`atomic::stage_owned`]).
    fn add_owned(
        &mut self,
        path: &Path,
        write: impl FnOnce(BufWriter<File>) -> std::io::Result<BufWriter<File>>,
    ) -> Result<()> {
        self.refuse_twice(path)?;
        self.staged.push(atomic::stage_owned(path, write)?);
        self.files.push(path.to_path_buf());
        Ok(())
    }

    /// Refuses a second output bound for `path` (`--ply X --las X`), which would overwrite the
    /// first.
    fn refuse_twice(&self, path: &Path) -> Result<()> {
        let absolute = |p: &Path| std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf());
        if self.files.iter().any(|f| absolute(f) == absolute(path)) {
            return Err(Error::input(
                path,
                "two outputs would be written to this one file (expected a different path for each of --tum, --kitti, --ply, --las, --colmap, --nerfstudio, --mcap)",
            ));
        }
        Ok(())
    }

    fn add_bytes(&mut self, target: &Target, bytes: &[u8]) -> Result<()> {
        self.add(target, |w| w.write_all(bytes))
    }

    /// Puts every staged file in place.
    fn commit(self, summary: &mut ExportSummary) -> Result<()> {
        for staged in self.staged {
            staged.commit()?;
        }
        summary.files = self.files;
        summary.stdout = self.stdout;
        Ok(())
    }
}

/// Exports `run_dir` as `options` say. Nothing is written unless every output could be made.
pub fn export(
    run_dir: &Path,
    options: &ExportOptions,
    progress: &ProgressBar,
) -> Result<ExportSummary> {
    let mut data = load_run(run_dir, &options.filter, progress)?;
    let mut summary = ExportSummary {
        poses: data.reference.len(),
        ..ExportSummary::default()
    };
    if options.metric_from_gt {
        let similarity = similarity_to_ground_truth(&data)?;
        apply_similarity(&mut data, &similarity);
        summary.metric_from_gt = Some(similarity);
    }
    let mut outputs = Outputs::default();
    let trajectory_cameras = trajectory_cameras(&data, &options.cameras)?;
    for (target, render) in [
        (&options.tum, tum_text as TrajectoryRenderer),
        (&options.kitti, kitti_text as TrajectoryRenderer),
    ] {
        let Some(target) = target else { continue };
        let extension = if std::ptr::fn_addr_eq(render, tum_text as TrajectoryRenderer) {
            "tum"
        } else {
            "txt"
        };
        match (&trajectory_cameras, target) {
            (TrajectoryCameras::One(camera), _) => {
                outputs.add_bytes(target, &render(&data, *camera)?)?
            }
            (TrajectoryCameras::Folder(_), Target::Stdout) => {
                return Err(Error::Input(
                    "several cameras' trajectories go into a folder, not to stdout (`-`)".into(),
                ));
            }
            (TrajectoryCameras::Folder(cameras), Target::File(dir)) => {
                for &camera in cameras {
                    let name = &data.scene.cameras[camera as usize].name;
                    outputs.add_bytes(
                        &Target::File(dir.join(format!("{name}.{extension}"))),
                        &render(&data, camera)?,
                    )?;
                }
            }
        }
    }
    let voxel_m = options.filter.voxel_m;
    // COLMAP's and nerfstudio's voxelised cloud first, so that the points can then be moved, not
    // copied, into the point outputs.
    let model_points = (options.colmap.is_some() || options.nerfstudio.is_some())
        .then(|| voxel_downsample(&data.points, voxel_m.unwrap_or(options.model_voxel_m)));
    let needs_points = options.ply.is_some() || options.las.is_some() || options.mcap.is_some();
    let selected = data.points.len();
    let points = match (needs_points, voxel_m) {
        (false, _) => ExportCloud::default(),
        (true, Some(v)) => voxel_downsample(&data.points, v),
        (true, None) => std::mem::take(&mut data.points),
    };
    if needs_points {
        if points.is_empty() {
            return Err(Error::Input(format!(
                "{}: no points selected: the filters (--frames, --cameras, --max-depth, --min-conf) keep none of the run's {} points (expected a selection with points for --ply, --las or --mcap)",
                run_dir.display(),
                selected
            )));
        }
        summary.points = points.len();
    }
    if let Some(target) = &options.ply {
        let ply_options = PlyOptions {
            ascii: options.ply_ascii,
            frame: options.ply_indices.then_some(points.frame.as_slice()),
            camera: options.ply_indices.then_some(points.camera.as_slice()),
        };
        outputs.add(target, |w| {
            write_ply_with(w, &points.cloud, &ply_options)
                .map_err(|e| std::io::Error::other(e.to_string()))
        })?;
    }
    if let Some(path) = &options.las {
        outputs.add_owned(path, |file| {
            las::write_run_las(file, &data, &points, options.metric_from_gt)
                .map_err(std::io::Error::other)
        })?;
    }
    if let Some(path) = &options.mcap {
        outputs.add_owned(path, |file| {
            mcap::write_mcap(file, &data, &points, options.metric_from_gt)
                .map_err(|e| std::io::Error::other(e.to_string()))
        })?;
    }
    if let Some(model_points) = &model_points {
        if let Some(dir) = &options.colmap {
            for (name, bytes) in colmap::colmap_files(&data, model_points, options.colmap_format) {
                outputs.add_bytes(&Target::File(dir.join(name)), &bytes)?;
            }
        }
        if let Some(dir) = &options.nerfstudio {
            for (name, bytes) in nerfstudio::nerfstudio_files(&data, model_points)? {
                outputs.add_bytes(&Target::File(dir.join(name)), &bytes)?;
            }
        }
    }
    outputs.commit(&mut summary)?;
    Ok(summary)
}

type TrajectoryRenderer = fn(&RunData, u32) -> Result<Vec<u8>>;

enum TrajectoryCameras {
    One(u32),
    Folder(Vec<u32>),
}

fn trajectory_cameras(data: &RunData, selection: &CameraSelection) -> Result<TrajectoryCameras> {
    Ok(match selection {
        CameraSelection::Reference => TrajectoryCameras::One(data.alignment.reference_camera),
        CameraSelection::All => TrajectoryCameras::Folder(data.cameras.clone()),
        CameraSelection::Named(names) => {
            let cameras = filter::named_cameras(&data.scene, &data.cameras, names)?;
            match cameras.as_slice() {
                [one] => TrajectoryCameras::One(*one),
                _ => TrajectoryCameras::Folder(cameras),
            }
        }
    })
}
