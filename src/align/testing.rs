//! Window predictions with exact geometry for the stage tests: a corridor (ground, two walls, an
//! end wall) seen by a forward and a right-looking camera driving along it, cut into windows of
//! four frames overlapping by two; and the degenerate drives the alignment must survive ([`Drive`]).

use super::Registration;
use super::placed::{Overlap, Placed};
use super::registration::{Levers, register};
use crate::geom::{Mat3, Rigid3, Vec3};
use crate::run::Alignment;
use crate::window::{SparsePixels, SparseWindow, WindowPrediction};

const WIDTH: usize = 40;
const HEIGHT: usize = 30;

fn intrinsics() -> Mat3 {
    Mat3::new(30.0, 0.0, 19.5, 0.0, 30.0, 14.5, 0.0, 0.0, 1.0)
}

/// How the rig of the stage tests moves and what it sees; [`Drive::CORRIDOR`] for most tests, the
/// others for the degenerate inputs the alignment must survive.
#[derive(Clone, Copy, Debug)]
pub struct Drive {
    /// Distance per frame, as a multiple of the corridor drive's (0: standing still).
    pub speed: f64,
    /// Yaw per frame, radians.
    pub yaw_rate: f64,
    /// Cameras of the rig: 1 (forward) or 2 (forward and right).
    pub cameras: u32,
    /// Only the ground is there: every point lies on one plane.
    pub ground_only: bool,
}

impl Drive {
    pub const CORRIDOR: Drive = Drive {
        speed: 1.0,
        yaw_rate: 0.05,
        cameras: 2,
        ground_only: false,
    };

    /// Camera `c` (0 forward, 1 right) at frame `f`, in the corridor's frame (OpenCV-like: y
    /// down).
    pub fn T_world_from_camera(&self, f: u32, c: u32) -> Rigid3 {
        let yaw = self.yaw_rate * f as f64;
        let turn = nalgebra::Rotation3::from_axis_angle(&Vec3::y_axis(), yaw).into_inner();
        let look = if c == 0 {
            Mat3::identity()
        } else {
            nalgebra::Rotation3::from_axis_angle(&Vec3::y_axis(), std::f64::consts::FRAC_PI_2)
                .into_inner()
        };
        let offset = if c == 0 {
            Vec3::zeros()
        } else {
            Vec3::new(0.3, 0.0, -0.2)
        };
        Rigid3::new(
            turn * look,
            self.speed * Vec3::new(0.3 * f as f64, 0.0, 2.0 * f as f64) + turn * offset,
        )
    }

    /// Distance along `direction` from `origin` to the corridor (or the ground alone).
    fn cast(&self, origin: &Vec3, direction: &Vec3) -> Option<f64> {
        let planes: &[(usize, f64)] = if self.ground_only {
            &[(1, 1.5)]
        } else {
            &[(1, 1.5), (0, 6.0), (0, -6.0), (2, 60.0)]
        };
        planes
            .iter()
            .filter_map(|&(axis, value)| {
                let t = (value - origin[axis]) / direction[axis];
                (t.is_finite() && t > 1e-6).then_some(t)
            })
            .fold(None, |best: Option<f64>, t| {
                Some(best.map_or(t, |b| b.min(t)))
            })
    }

    /// The exact prediction of the window of `frames`, in the frame of its first forward image,
    /// with lengths divided by `scale`; `pose_noise` perturbs the non-first pose translations.
    pub fn window(
        &self,
        frames: std::ops::Range<u32>,
        scale: f64,
        pose_noise: f64,
    ) -> WindowPrediction {
        let first = self.T_world_from_camera(frames.start, 0);
        let K = intrinsics();
        let K_inverse = K.try_inverse().unwrap();
        let mut prediction = WindowPrediction {
            frame: vec![],
            camera: vec![],
            K: vec![],
            T_window_from_camera: vec![],
            height: HEIGHT,
            width: WIDTH,
            points: vec![],
            conf: vec![],
            rgb: None,
        };
        for f in frames.clone() {
            for c in 0..self.cameras {
                let T_world_from_cam = self.T_world_from_camera(f, c);
                let mut T = first.inverse() * T_world_from_cam;
                T.translation /= scale;
                if (f, c) != (frames.start, 0) {
                    let wobble = (f * 7 + c * 3) as f64;
                    T.translation +=
                        pose_noise * Vec3::new(wobble.sin(), wobble.cos(), (2.0 * wobble).sin());
                }
                prediction.frame.push(f);
                prediction.camera.push(c);
                prediction.K.push(K);
                prediction.T_window_from_camera.push(T);
                for v in 0..HEIGHT {
                    for u in 0..WIDTH {
                        let ray = T_world_from_cam.rotation
                            * (K_inverse * Vec3::new(u as f64, v as f64, 1.0));
                        let hit = self.cast(&T_world_from_cam.translation, &ray).map(|t| {
                            first
                                .inverse()
                                .transform_point(&(T_world_from_cam.translation + t * ray))
                                / scale
                        });
                        let p = hit.unwrap_or_else(Vec3::zeros);
                        prediction
                            .points
                            .extend([p.x as f32, p.y as f32, p.z as f32]);
                        prediction.conf.push(if hit.is_some() { 1.0 } else { 0.0 });
                    }
                }
            }
        }
        prediction
    }
}

/// Camera `c` (0 forward, 1 right) at frame `f` of the corridor drive.
pub fn T_world_from_camera(f: u32, c: u32) -> Rigid3 {
    Drive::CORRIDOR.T_world_from_camera(f, c)
}

/// The corridor drive's window of `frames` ([`Drive::window`]).
pub fn window(frames: std::ops::Range<u32>, scale: f64, pose_noise: f64) -> WindowPrediction {
    Drive::CORRIDOR.window(frames, scale, pose_noise)
}

/// Windows of frames 0–3 and 2–5 (the second scaled by `1/scale`) and the true
/// `T_prev_window_from_window` of the unscaled second window.
pub fn window_pair_truth() -> (WindowPrediction, WindowPrediction) {
    (window(0..4, 1.0, 0.0), window(2..6, 1.0, 0.0))
}

/// `T_prev_window_from_window` of `window` registered on `previous` from every shared image
/// (the default registration), its lever points found for the call.
pub fn register_all_images(previous: &Placed, window: &Placed, overlap: &Overlap) -> Rigid3 {
    let levers = Levers::of(window, overlap, Registration::AllImages);
    register(
        previous,
        window,
        overlap,
        &levers,
        Registration::AllImages,
        0,
    )
    .unwrap()
}

pub fn two_windows(scale: f64, pose_noise: f64) -> (Placed, Placed, Overlap, Rigid3) {
    let previous = Placed::new(0, SparseWindow::of(window(0..4, 1.0, 0.0)), 60.0).unwrap();
    let later = Placed::new(1, SparseWindow::of(window(2..6, scale, pose_noise)), 60.0).unwrap();
    let overlap = Overlap::between(&previous, &later);
    let truth = T_world_from_camera(0, 0).inverse() * T_world_from_camera(2, 0);
    (previous, later, overlap, truth)
}

impl Drive {
    /// Four windows of the drive (frames 0–3, 2–5, …), exact, with `edit` applied to each
    /// window's prediction.
    pub fn degenerate_windows(
        &self,
        edit: impl Fn(usize, &mut WindowPrediction),
    ) -> Vec<WindowPrediction> {
        (0..4)
            .map(|k| {
                let mut prediction = self.window(2 * k as u32..2 * k as u32 + 4, 1.0, 0.0);
                edit(k, &mut prediction);
                prediction
            })
            .collect()
    }
}

/// An edit for [`Drive::degenerate_windows`]: window 2 (frames 4–7) trusts none of its pixels in
/// the frames it shares with window 1 (4–5).
pub fn no_confident_overlap_in_window_2(k: usize, prediction: &mut WindowPrediction) {
    if k == 2 {
        let pixels = prediction.height * prediction.width;
        for s in 0..prediction.len() {
            if prediction.frame[s] < 6 {
                prediction.conf[s * pixels..(s + 1) * pixels].fill(0.0);
            }
        }
    }
}

/// Checks that every number `alignment` hands on for `windows` is finite: each image's world
/// pose, the rig, and each window's deformed world points.
pub fn assert_outputs_finite(alignment: &Alignment, windows: &[WindowPrediction]) {
    let method = &alignment.method;
    for (k, w) in alignment.windows.iter().enumerate() {
        let mut pixels = SparsePixels::of(&windows[k], 0.0);
        pixels.retain_at(w.confidence_threshold);
        for s in 0..windows[k].len() {
            let T = alignment
                .T_world_from_reference(w, &windows[k], s)
                .to_matrix();
            assert!(
                T.iter().all(|v| v.is_finite()),
                "{method} window {k} image {s}: {T}"
            );
            let points = w.world_points_of(&[&pixels.images[s]], alignment.lattice_spacing);
            assert!(
                points[0].iter().all(|v| v.is_finite()),
                "{method} window {k} image {s}"
            );
        }
    }
    for rig in &alignment.rig {
        assert!(
            rig.T_reference_from_camera
                .iter()
                .flatten()
                .all(|v| v.is_finite()),
            "{method}"
        );
    }
}
