//! The simulated foundation model (DESIGN.md §6): window predictions made from a synthetic
//! scene's ground truth, corrupted with the error structure of the paper's supplementary analysis
//! of linear alignment ("Linear Transformation Assumptions"):
//!
//! - `case1`, consistent intrinsics and scaled depth: a random scale per window (unless metric),
//!   depth noise and small pose noise. Up to the noise, one Sim(3) maps the window onto the truth.
//! - `case2`, inconsistent intrinsics: case 1 plus a focal-length error per window and camera in
//!   the predicted `K`, the points unprojected through the wrong `K`. Each image's pointmap is a
//!   projective (affine) image of the truth, `T · diag(1/φ, 1/φ, 1) · T⁻¹`, that no Sim(3) fits.
//! - `case3`, non-linear depth distortion: case 2 plus a smooth depth bias `D' = D · (1 + b(u, v, D))`
//!   that depends non-linearly on distance and linearly on image position, of opposite sign in
//!   neighbouring cameras and drifting from window to window, so no linear map fits; and a smooth
//!   3D displacement of the points drawn independently for every window
//!   ([`crate::window::WindowDistortion`], a function of the position in the window frame, so
//!   alike in every camera of the window), so that two consecutive windows predict the images
//!   they share differently, as two independent inferences do (paper Fig. 1).
//!
//! A case only chooses the default magnitudes; every magnitude is a setting. Each window is
//! expressed in its own frame, the camera frame of its first reference image, whose pose is the
//! identity. Each image's pointmap is rigidly attached to its (noisy) predicted pose and lies on
//! the rays of its predicted intrinsics, as a depth-and-camera head's output does, up to the
//! per-window displacement, which moves the points but not the poses (it vanishes at the
//! window's camera centres): predicted poses are more reliable than predicted points (paper
//! §3.1). Every random
//! draw comes from a stream keyed by the seed, the window and the image (and the row, for pixels),
//! so predictions are deterministic, independent of threading, and switching one corruption off
//! leaves the others' draws unchanged.

use std::f64::consts::{PI, SQRT_2};
use std::fmt;
use std::path::Path;
use std::str::FromStr;

use nalgebra::Rotation3;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::{
    ModelOutput, NetworkSize, RgbImage, T_world_from_camera, WindowInput, WindowModel, scene_image,
};
use crate::error::{Error, Result};
use crate::geom::{Mat3, Rigid3, Vec3};
use crate::scene::{Camera, Scene};
use crate::window::{
    CameraTruth, DepthBias, DistortionWave, ImageTruth, ScaleKind, SimulationTruth,
    WindowDistortion, WindowPrediction,
};

/// Which error structure of the supplementary analysis to simulate.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum Case {
    /// Per-window scale, depth noise, small pose noise: one Sim(3) per window is right.
    Case1,
    /// Case 1 plus per-window, per-camera focal-length errors: projectively distorted.
    Case2,
    /// Case 2 plus smooth non-linear depth distortion per camera and window.
    Case3,
}

/// A closed interval `[min, max]` a magnitude is drawn from; written `A..B`, or `A` for `A..A`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(into = "[f64; 2]", from = "[f64; 2]")]
pub struct Span {
    /// Smallest value.
    pub min: f64,
    /// Largest value.
    pub max: f64,
}

impl Span {
    /// `[min, max]`.
    pub const fn new(min: f64, max: f64) -> Self {
        Span { min, max }
    }

    /// `[0, 0]`: the corruption is off.
    pub const ZERO: Span = Span::new(0.0, 0.0);

    /// A value drawn uniformly from the interval.
    fn draw(&self, rng: &mut ChaCha8Rng) -> f64 {
        self.min + rng.random::<f64>() * (self.max - self.min)
    }

    fn is_ordered(&self, lowest: f64) -> bool {
        self.min.is_finite() && self.max.is_finite() && lowest <= self.min && self.min <= self.max
    }
}

impl From<Span> for [f64; 2] {
    fn from(span: Span) -> [f64; 2] {
        [span.min, span.max]
    }
}

impl From<[f64; 2]> for Span {
    fn from([min, max]: [f64; 2]) -> Span {
        Span { min, max }
    }
}

impl FromStr for Span {
    type Err = String;

    fn from_str(text: &str) -> std::result::Result<Self, String> {
        let number = |s: &str| {
            s.trim()
                .parse::<f64>()
                .map_err(|_| format!("{text:?} is not a value or a range (expected A or A..B)"))
        };
        match text.split_once("..") {
            Some((a, b)) => Ok(Span::new(number(a)?, number(b)?)),
            None => {
                let value = number(text)?;
                Ok(Span::new(value, value))
            }
        }
    }
}

impl fmt::Display for Span {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.min == self.max {
            write!(f, "{}", self.min)
        } else {
            write!(f, "{}..{}", self.min, self.max)
        }
    }
}

/// Every magnitude of the simulator. [`SimulatedSettings::for_case`] gives a case's defaults
/// (DESIGN.md §6); each field can then be changed, whatever the case.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SimulatedSettings {
    /// The case whose defaults these started from.
    pub case: Case,
    /// Seed of every random draw.
    pub seed: u64,
    /// Metric predictions: the window scale is 1.
    pub metric: bool,
    /// Network resolution of the predictions.
    pub network: NetworkSize,
    /// Window scale (model units per metre), drawn log-uniformly per window: `--sim-scale`.
    pub scale: Span,
    /// Angle of each image's rotation error, degrees, about a random axis: `--sim-rotation-noise-deg`.
    pub rotation_noise_deg: Span,
    /// Length of each image's camera-centre error, metres, in a random direction:
    /// `--sim-translation-noise-m`.
    pub translation_noise_m: Span,
    /// Relative focal-length error per window and camera, random sign: `--sim-focal-error`.
    pub focal_error: Span,
    /// Largest relative depth bias of case 3 (0 = off): `--sim-depth-bias`.
    pub depth_bias: f64,
    /// Rotation of each camera's image-position bias pattern from one window to the next, degrees:
    /// `--sim-depth-bias-drift-deg`.
    pub depth_bias_drift_deg: f64,
    /// Standard deviation of the per-pixel relative depth noise: `--sim-depth-noise`.
    pub depth_noise: f64,
    /// RMS displacement of each window's points by a smooth random 3D field drawn for that
    /// window alone, as a fraction of their distance from the window's nearest camera (0 = off):
    /// `--sim-window-distortion`. See [`crate::window::WindowDistortion`].
    pub window_distortion: f64,
    /// Fraction of valid pixels whose depth is replaced by a gross error (a factor between 2^±¼
    /// and 2^±1): `--sim-outliers`.
    pub outlier_fraction: f64,
    /// Factor on an outlier pixel's confidence, drawn log-uniformly per pixel (`1` = unchanged):
    /// `--sim-outlier-conf`.
    pub outlier_conf: Span,
    /// Fraction of valid pixels marked invalid (confidence 0), besides the sky: `--sim-invalid`.
    pub invalid_fraction: f64,
    /// Confidence falls as `exp(−depth / conf_distance_m)` with the true depth (0 = off):
    /// `--sim-conf-distance-m`.
    pub conf_distance_m: f64,
    /// Confidence falls as `exp(−e / conf_error)` with the injected relative depth error `e` of
    /// bias and noise, not of outliers (0 = off): `--sim-conf-error`.
    pub conf_error: f64,
}

/// Default window scale range, model units per metre (DESIGN.md §6).
pub const DEFAULT_SCALE: Span = Span::new(0.3, 3.0);
/// Default rotation noise, degrees.
pub const DEFAULT_ROTATION_NOISE_DEG: Span = Span::new(0.1, 0.3);
/// Default translation noise, metres: about 1% of a default window's extent (4 frames at 2 Hz
/// and 8 m/s are 12 m of driving).
pub const DEFAULT_TRANSLATION_NOISE_M: Span = Span::new(0.05, 0.15);
/// Default focal-length error of cases 2 and 3.
pub const DEFAULT_FOCAL_ERROR: Span = Span::new(0.03, 0.08);
/// Default largest depth bias of case 3.
pub const DEFAULT_DEPTH_BIAS: f64 = 0.08;
/// Default drift of the depth-bias pattern per window, degrees.
pub const DEFAULT_DEPTH_BIAS_DRIFT_DEG: f64 = 30.0;
/// Default relative depth noise.
pub const DEFAULT_DEPTH_NOISE: f64 = 0.0075;
/// Default RMS per-window displacement of case 3, a fraction of the distance (README,
/// "Simulated model": consecutive windows then disagree by about 2.8% of the distance, 0.4 m at
/// 15 m, the scale of the ghosted walls of the paper's Fig. 1).
pub const DEFAULT_WINDOW_DISTORTION: f64 = 0.02;
/// Correlation length of the per-window displacement field, metres.
pub const WINDOW_DISTORTION_LENGTH_M: f64 = 10.0;
/// Random Fourier components of the per-window displacement field.
const WINDOW_DISTORTION_WAVES: usize = 16;
/// Default outlier fraction.
pub const DEFAULT_OUTLIER_FRACTION: f64 = 0.005;
/// Default range of the factor on an outlier's confidence: the confident pixels of a simulated
/// window lie within about 10% of its 60th-percentile confidence, so this lowers the share of
/// outliers that pass that threshold from about 41% (as any pixel) to about 22% (README).
pub const DEFAULT_OUTLIER_CONF: Span = Span::new(0.9, 1.0);
/// The outlier-confidence factor that leaves an outlier's confidence unchanged.
pub const UNCHANGED_OUTLIER_CONF: Span = Span::new(1.0, 1.0);
/// Default confidence fall-off distance, metres.
pub const DEFAULT_CONF_DISTANCE_M: f64 = 50.0;
/// Default confidence fall-off with the injected error.
pub const DEFAULT_CONF_ERROR: f64 = 0.1;

/// Depth at which the distance term of the depth bias changes sign, metres.
pub const DEPTH_BIAS_REFERENCE_M: f64 = 20.0;
/// Windows per period of the depth-bias weights' drift.
const DRIFT_PERIOD_WINDOWS: f64 = 8.0;
/// Depth at which sky pixels (confidence 0) are placed on their rays, metres.
pub const SKY_DEPTH_M: f64 = 500.0;

impl SimulatedSettings {
    /// The defaults of `case`, seed 0, normalised units, `auto` network size.
    pub fn for_case(case: Case) -> Self {
        let (focal_error, depth_bias, window_distortion) = match case {
            Case::Case1 => (Span::ZERO, 0.0, 0.0),
            Case::Case2 => (DEFAULT_FOCAL_ERROR, 0.0, 0.0),
            Case::Case3 => (
                DEFAULT_FOCAL_ERROR,
                DEFAULT_DEPTH_BIAS,
                DEFAULT_WINDOW_DISTORTION,
            ),
        };
        SimulatedSettings {
            case,
            seed: 0,
            metric: false,
            network: NetworkSize::Auto,
            scale: DEFAULT_SCALE,
            rotation_noise_deg: DEFAULT_ROTATION_NOISE_DEG,
            translation_noise_m: DEFAULT_TRANSLATION_NOISE_M,
            focal_error,
            depth_bias,
            depth_bias_drift_deg: DEFAULT_DEPTH_BIAS_DRIFT_DEG,
            depth_noise: DEFAULT_DEPTH_NOISE,
            window_distortion,
            outlier_fraction: DEFAULT_OUTLIER_FRACTION,
            outlier_conf: DEFAULT_OUTLIER_CONF,
            invalid_fraction: 0.0,
            conf_distance_m: DEFAULT_CONF_DISTANCE_M,
            conf_error: DEFAULT_CONF_ERROR,
        }
    }

    /// Every corruption off: the prediction is the ground truth in the window frame, times the
    /// window scale (and still scaled unless `metric`).
    pub fn exact(case: Case) -> Self {
        SimulatedSettings {
            rotation_noise_deg: Span::ZERO,
            translation_noise_m: Span::ZERO,
            focal_error: Span::ZERO,
            depth_bias: 0.0,
            depth_noise: 0.0,
            window_distortion: 0.0,
            outlier_fraction: 0.0,
            ..Self::for_case(case)
        }
    }

    /// An input error (exit 2) naming the option of the first invalid magnitude.
    pub fn validate(&self) -> Result<()> {
        let bad = |option: &str, value: &dyn fmt::Display, expected: &str| {
            Err(Error::Input(format!(
                "{option} {value}: expected {expected}"
            )))
        };
        let fraction = |x: f64| (0.0..=1.0).contains(&x);
        if !(self.scale.is_ordered(0.0) && self.scale.min > 0.0) {
            return bad("--sim-scale", &self.scale, "0 < min ≤ max");
        }
        if !(self.rotation_noise_deg.is_ordered(0.0) && self.rotation_noise_deg.max <= 180.0) {
            return bad(
                "--sim-rotation-noise-deg",
                &self.rotation_noise_deg,
                "0 ≤ min ≤ max ≤ 180",
            );
        }
        if !self.translation_noise_m.is_ordered(0.0) {
            return bad(
                "--sim-translation-noise-m",
                &self.translation_noise_m,
                "0 ≤ min ≤ max",
            );
        }
        if !(self.focal_error.is_ordered(0.0) && self.focal_error.max < 1.0) {
            return bad("--sim-focal-error", &self.focal_error, "0 ≤ min ≤ max < 1");
        }
        if !(0.0..1.0).contains(&self.depth_bias) {
            return bad("--sim-depth-bias", &self.depth_bias, "0 ≤ bias < 1");
        }
        if !self.depth_bias_drift_deg.is_finite() {
            return bad(
                "--sim-depth-bias-drift-deg",
                &self.depth_bias_drift_deg,
                "a finite angle",
            );
        }
        if !(0.0..1.0).contains(&self.depth_noise) {
            return bad("--sim-depth-noise", &self.depth_noise, "0 ≤ noise < 1");
        }
        if !(0.0..1.0).contains(&self.window_distortion) {
            return bad(
                "--sim-window-distortion",
                &self.window_distortion,
                "0 ≤ fraction < 1 (0 = off)",
            );
        }
        if !fraction(self.outlier_fraction) {
            return bad(
                "--sim-outliers",
                &self.outlier_fraction,
                "a fraction in [0, 1]",
            );
        }
        if !(self.outlier_conf.is_ordered(0.0)
            && self.outlier_conf.min > 0.0
            && self.outlier_conf.max <= 1.0)
        {
            return bad(
                "--sim-outlier-conf",
                &self.outlier_conf,
                "factors 0 < min ≤ max ≤ 1 (1 = unchanged)",
            );
        }
        if !fraction(self.invalid_fraction) {
            return bad(
                "--sim-invalid",
                &self.invalid_fraction,
                "a fraction in [0, 1]",
            );
        }
        if !(self.conf_distance_m >= 0.0 && self.conf_distance_m.is_finite()) {
            return bad(
                "--sim-conf-distance-m",
                &self.conf_distance_m,
                "a distance ≥ 0 (0 = off)",
            );
        }
        if !(self.conf_error >= 0.0 && self.conf_error.is_finite()) {
            return bad(
                "--sim-conf-error",
                &self.conf_error,
                "a value ≥ 0 (0 = off)",
            );
        }
        Ok(())
    }
}

/// The simulated foundation model on one synthetic scene.
pub struct SimulatedModel {
    settings: SimulatedSettings,
    /// Per scene camera: +1 or −1, alternating around the rig by the cameras' yaw.
    bias_signs: Vec<f64>,
    /// Per scene camera: phases of the depth-bias drift, radians.
    bias_phases: Vec<[f64; 3]>,
}

/// Keys of the random streams.
const STREAM_SCALE: u64 = 1;
const STREAM_FOCAL: u64 = 2;
const STREAM_POSE: u64 = 3;
const STREAM_PIXELS: u64 = 4;
const STREAM_PHASE: u64 = 5;
const STREAM_DISTORTION: u64 = 6;
const STREAM_OUTLIER_CONF: u64 = 7;

impl SimulatedModel {
    /// A simulator for the scene in `scene_dir`, which must be synthetic: every image needs its
    /// ground-truth depth map. Invalid settings and other scenes are input errors (exit 2).
    pub fn new(settings: SimulatedSettings, scene: &Scene, scene_dir: &Path) -> Result<Self> {
        settings.validate()?;
        let manifest = scene_dir.join(crate::scene::MANIFEST);
        for frame in &scene.frames {
            if let Some(sample) = frame.samples.iter().find(|s| s.depth.is_none()) {
                return Err(Error::input(
                    &manifest,
                    format!(
                        "--simulate needs a synthetic scene with ground-truth depth maps (made by `talo synth`), but frame {} camera {:?} has none (this is a {:?} scene)",
                        frame.index, sample.camera, scene.source.dataset
                    ),
                ));
            }
        }
        Ok(SimulatedModel {
            bias_signs: alternating_signs(&scene.cameras),
            bias_phases: (0..scene.cameras.len() as u64)
                .map(|c| {
                    let mut rng = stream(settings.seed, &[STREAM_PHASE, c]);
                    std::array::from_fn(|_| 2.0 * PI * rng.random::<f64>())
                })
                .collect(),
            settings,
        })
    }

    /// The per-window scale, model units per metre.
    fn window_scale(&self, k: u64) -> f64 {
        if self.settings.metric {
            return 1.0;
        }
        let u: f64 = stream(self.settings.seed, &[STREAM_SCALE, k]).random();
        let (a, b) = (self.settings.scale.min.ln(), self.settings.scale.max.ln());
        (a + u * (b - a)).exp()
    }

    /// The errors of camera `camera` in window `k` (cases 2 and 3).
    fn camera_truth(&self, k: u64, camera: u32) -> CameraTruth {
        let s = &self.settings;
        let mut rng = stream(s.seed, &[STREAM_FOCAL, k, camera as u64]);
        let magnitude = s.focal_error.draw(&mut rng);
        let sign = if rng.random::<bool>() { 1.0 } else { -1.0 };
        let [phase_distance, phase_image, direction] = self.bias_phases[camera as usize];
        let drift = 2.0 * PI * k as f64 / DRIFT_PERIOD_WINDOWS;
        CameraTruth {
            camera,
            focal_factor: 1.0 + sign * magnitude,
            depth_bias: DepthBias {
                sign: self.bias_signs[camera as usize],
                strength: s.depth_bias,
                distance_weight: 0.75 + 0.25 * (drift + phase_distance).sin(),
                image_weight: 0.75 + 0.25 * (drift + phase_image).sin(),
                direction_deg: (direction.to_degrees() + k as f64 * s.depth_bias_drift_deg)
                    .rem_euclid(360.0),
                reference_m: DEPTH_BIAS_REFERENCE_M,
            },
        }
    }
}

impl SimulatedModel {
    /// The displacement field of window `k` (case 3), vanishing at the window's predicted camera
    /// centres `centres_m` (metres, window frame); `None` when off. Its stream is its own, so
    /// drawing it shifts no other corruption's draws.
    fn window_distortion(&self, k: u64, centres_m: Vec<[f64; 3]>) -> Option<WindowDistortion> {
        let s = &self.settings;
        if s.window_distortion == 0.0 {
            return None;
        }
        let mut rng = stream(s.seed, &[STREAM_DISTORTION, k]);
        let waves = (0..WINDOW_DISTORTION_WAVES)
            .map(|_| {
                // ω ~ N(0, I / L²) gives the field a squared-exponential correlation of length
                // L; a ~ N(0, I / 3) gives it E|g|² = 1.
                let wavevector_per_m = std::array::from_fn(|_| {
                    rng.sample::<f64, _>(StandardNormal) / WINDOW_DISTORTION_LENGTH_M
                });
                let amplitude =
                    std::array::from_fn(|_| rng.sample::<f64, _>(StandardNormal) / 3f64.sqrt());
                let phase_rad = 2.0 * PI * rng.random::<f64>();
                DistortionWave {
                    wavevector_per_m,
                    phase_rad,
                    amplitude,
                }
            })
            .collect();
        Some(WindowDistortion {
            strength: s.window_distortion,
            length_m: WINDOW_DISTORTION_LENGTH_M,
            centres_m,
            waves,
        })
    }
}

impl WindowModel for SimulatedModel {
    fn name(&self) -> &'static str {
        "simulated"
    }

    fn scale_kind(&self) -> ScaleKind {
        ScaleKind::declared(self.settings.metric)
    }

    fn settings(&self) -> serde_json::Value {
        serde_json::to_value(&self.settings).unwrap_or(serde_json::Value::Null)
    }

    fn predict(&self, input: &WindowInput) -> Result<ModelOutput> {
        let (scene, scene_dir, window) = (input.scene, input.scene_dir, input.window);
        let k = window.index as u64;
        let Some(&first) = window.images.first() else {
            return Err(Error::Failed(format!("window {k}: no images to predict")));
        };
        if input.images.len() != window.images.len() {
            return Err(Error::Failed(format!(
                "window {k}: {} images given for {} scheduled",
                input.images.len(),
                window.images.len()
            )));
        }
        let (frame0, sample0, camera0) = scene_image(scene, scene_dir, first)?;
        let T_world_from_window = T_world_from_camera(frame0, sample0, camera0);
        let T_window_from_world = T_world_from_window.inverse();
        let (width, height) = self.settings.network.resolve(camera0.width, camera0.height);
        let scale = self.window_scale(k);

        let mut cameras: Vec<CameraTruth> = Vec::new();
        for image in &window.images {
            scene_image(scene, scene_dir, *image)?;
            if !cameras.iter().any(|c| c.camera == image.camera) {
                cameras.push(self.camera_truth(k, image.camera));
            }
        }

        let plans = window
            .images
            .par_iter()
            .enumerate()
            .map(|(i, &id)| {
                let (frame, sample, camera) = scene_image(scene, scene_dir, id)?;
                let depth_path = super::depth_map_path(scene_dir, sample).ok_or_else(|| {
                    Error::input(
                        &scene_dir.join(crate::scene::MANIFEST),
                        format!("frame {} camera {:?}: no depth map", id.frame, camera.name),
                    )
                })?;
                let depth_m = crate::scene::read_depth_map(&depth_path, camera)?;
                let truth = cameras.iter().find(|c| c.camera == id.camera).cloned();
                let truth = truth.unwrap_or_else(|| self.camera_truth(k, id.camera));
                let T_window_from_camera_true = if i == 0 {
                    Rigid3::identity()
                } else {
                    T_window_from_world * T_world_from_camera(frame, sample, camera)
                };
                let (noise, image_truth) = if i == 0 {
                    let truth = ImageTruth {
                        frame: id.frame,
                        camera: id.camera,
                        rotation_noise_deg: 0.0,
                        translation_noise_m: 0.0,
                    };
                    (Rigid3::identity(), truth)
                } else {
                    self.pose_noise(k, id.frame, id.camera)
                };
                let T_window_from_camera_noisy = Rigid3::new(
                    noise.rotation * T_window_from_camera_true.rotation,
                    T_window_from_camera_true.translation + noise.translation,
                );
                Ok(ImagePlan::new(
                    camera,
                    depth_m,
                    &input.images[i],
                    (width, height),
                    scale,
                    T_window_from_camera_noisy,
                    truth,
                    image_truth,
                    (id.frame, id.camera),
                ))
            })
            .collect::<Result<Vec<_>>>()?;
        let distortion = self.window_distortion(
            k,
            plans
                .iter()
                .map(|p| p.centre_m.into())
                .collect::<Vec<[f64; 3]>>(),
        );

        let s = plans.len();
        let mut points = vec![0f32; 3 * s * height * width];
        let mut conf = vec![0f32; s * height * width];
        let mut rgb = vec![0u8; 3 * s * height * width];
        points
            .par_chunks_mut(3 * width)
            .zip(conf.par_chunks_mut(width))
            .zip(rgb.par_chunks_mut(3 * width))
            .enumerate()
            .for_each(|(row, ((points, conf), rgb))| {
                let plan = &plans[row / height];
                let rows = RowOutput { points, conf, rgb };
                plan.fill_row(&self.settings, k, distortion.as_ref(), row % height, rows);
            });

        let prediction = WindowPrediction {
            frame: window.images.iter().map(|i| i.frame).collect(),
            camera: window.images.iter().map(|i| i.camera).collect(),
            K: plans.iter().map(|p| p.K_predicted).collect(),
            T_window_from_camera: plans.iter().map(|p| p.T_window_from_camera).collect(),
            height,
            width,
            points,
            conf,
            rgb: Some(rgb),
        };
        let truth = SimulationTruth {
            scale,
            T_world_from_window: T_world_from_window.to_rows(),
            cameras,
            images: plans.iter().map(|p| p.image_truth).collect(),
            distortion,
        };
        Ok(ModelOutput {
            prediction,
            truth: Some(truth),
            intrinsics: Vec::new(),
        })
    }
}

impl SimulatedModel {
    /// The pose error of one image: a rotation (applied in the window frame) and a camera-centre
    /// offset in metres.
    fn pose_noise(&self, k: u64, frame: u32, camera: u32) -> (Rigid3, ImageTruth) {
        let s = &self.settings;
        let mut rng = stream(s.seed, &[STREAM_POSE, k, frame as u64, camera as u64]);
        let angle_deg = s.rotation_noise_deg.draw(&mut rng);
        let axis = random_direction(&mut rng);
        let length_m = s.translation_noise_m.draw(&mut rng);
        let direction = random_direction(&mut rng);
        let rotation = Rotation3::from_scaled_axis(axis * angle_deg.to_radians()).into_inner();
        let truth = ImageTruth {
            frame,
            camera,
            rotation_noise_deg: angle_deg,
            translation_noise_m: length_m,
        };
        (Rigid3::new(rotation, direction * length_m), truth)
    }
}

/// Everything one image's pixels need, computed once.
struct ImagePlan<'a> {
    depth_m: Vec<f32>,
    image: &'a RgbImage,
    /// Scene pixel column of each network column, scene pixel row of each network row.
    columns: Vec<usize>,
    rows: Vec<usize>,
    /// True network intrinsics: principal point and half size for the bias's image position.
    cx: f64,
    cy: f64,
    half_width: f64,
    half_height: f64,
    /// Predicted network intrinsics, whose rays the points lie on.
    K_predicted: Mat3,
    /// The predicted pose, translation in model units.
    T_window_from_camera: Rigid3,
    /// `scale · R_window_from_camera` and `scale · t_window_from_camera` of the predicted pose:
    /// `point_in_window = scale · (R · point_in_camera + t_metres)`.
    R_scaled: Mat3,
    t_scaled: Vec3,
    /// The window scale, model units per metre.
    scale: f64,
    /// The predicted camera centre, metres, window frame.
    centre_m: Vec3,
    bias: DepthBias,
    image_truth: ImageTruth,
    frame: u32,
    camera: u32,
}

impl<'a> ImagePlan<'a> {
    #[allow(clippy::too_many_arguments)]
    fn new(
        camera: &Camera,
        depth_m: Vec<f32>,
        image: &'a RgbImage,
        (width, height): (usize, usize),
        scale: f64,
        T_window_from_camera: Rigid3,
        truth: CameraTruth,
        image_truth: ImageTruth,
        (frame, camera_index): (u32, u32),
    ) -> Self {
        let (sx, sy) = (
            width as f64 / camera.width as f64,
            height as f64 / camera.height as f64,
        );
        let i = camera.intrinsics;
        // Resizing maps pixel centres: u' + ½ = (u + ½) · sx.
        let (fx, fy) = (i.fx * sx, i.fy * sy);
        let (cx, cy) = ((i.cx + 0.5) * sx - 0.5, (i.cy + 0.5) * sy - 0.5);
        let phi = truth.focal_factor;
        let K_predicted = Mat3::new(phi * fx, 0.0, cx, 0.0, phi * fy, cy, 0.0, 0.0, 1.0);
        let nearest = |n: usize, s: f64, limit: u32| -> Vec<usize> {
            (0..n)
                .map(|p| {
                    (((p as f64 + 0.5) / s - 0.5).round().max(0.0) as usize).min(limit as usize - 1)
                })
                .collect()
        };
        ImagePlan {
            depth_m,
            image,
            columns: nearest(width, sx, camera.width),
            rows: nearest(height, sy, camera.height),
            cx,
            cy,
            half_width: width as f64 / 2.0,
            half_height: height as f64 / 2.0,
            K_predicted,
            T_window_from_camera: Rigid3::new(
                T_window_from_camera.rotation,
                scale * T_window_from_camera.translation,
            ),
            R_scaled: scale * T_window_from_camera.rotation,
            t_scaled: scale * T_window_from_camera.translation,
            scale,
            centre_m: T_window_from_camera.translation,
            bias: truth.depth_bias,
            image_truth,
            frame,
            camera: camera_index,
        }
    }

    /// Network row `v` of this image: points, confidences and colours.
    fn fill_row(
        &self,
        settings: &SimulatedSettings,
        k: u64,
        distortion: Option<&WindowDistortion>,
        v: usize,
        RowOutput { points, conf, rgb }: RowOutput<'_>,
    ) {
        let row_keys = |stream_key| {
            [
                stream_key,
                k,
                self.frame as u64,
                self.camera as u64,
                v as u64,
            ]
        };
        let mut rng = stream(settings.seed, &row_keys(STREAM_PIXELS));
        // The outliers' confidence factors have a stream of their own, so that they shift none of
        // the four draws per pixel above.
        let mut outlier_conf = (settings.outlier_conf != UNCHANGED_OUTLIER_CONF).then(|| {
            let (a, b) = (
                settings.outlier_conf.min.ln(),
                settings.outlier_conf.max.ln(),
            );
            (stream(settings.seed, &row_keys(STREAM_OUTLIER_CONF)), a, b)
        });
        let K = &self.K_predicted;
        let R: [[f64; 3]; 3] =
            std::array::from_fn(|r| std::array::from_fn(|c| self.R_scaled[(r, c)]));
        let t: [f64; 3] = std::array::from_fn(|r| self.t_scaled[r]);
        let (fx, fy, skew, cx_p, cy_p) = (K[(0, 0)], K[(1, 1)], K[(0, 1)], K[(0, 2)], K[(1, 2)]);
        let y_ray = (v as f64 - cy_p) / fy;
        let y_hat = (v as f64 - self.cy) / self.half_height;
        let scene_width = self.image.width as usize;
        let scene_row = self.rows[v];
        let bias = &self.bias;
        let (cos_t, sin_t) = (
            bias.direction_deg.to_radians().cos(),
            bias.direction_deg.to_radians().sin(),
        );
        for u in 0..conf.len() {
            // Four draws per pixel whatever the settings, so the streams stay aligned.
            let noise: f64 = rng.sample(StandardNormal);
            let (u_outlier, u_factor, u_invalid): (f64, f64, f64) =
                (rng.random(), rng.random(), rng.random());
            let scene_pixel = scene_row * scene_width + self.columns[u];
            let d = self.depth_m[scene_pixel] as f64;
            let (depth, confidence) = if !(d > 0.0 && d.is_finite()) {
                (SKY_DEPTH_M, 0.0)
            } else {
                let b = if bias.strength > 0.0 {
                    let x_hat = (u as f64 - self.cx) / self.half_width;
                    // tanh(ln x) = (x² − 1) / (x² + 1), without the transcendental functions.
                    let x2 = (d / bias.reference_m).powi(2);
                    let distance = (x2 - 1.0) / (x2 + 1.0);
                    let position = (cos_t * x_hat + sin_t * y_hat) / SQRT_2;
                    bias.sign
                        * bias.strength
                        * 0.5
                        * (bias.distance_weight * distance + bias.image_weight * position)
                } else {
                    0.0
                };
                let predicted =
                    (d * (1.0 + b) * (1.0 + settings.depth_noise * noise)).max(0.05 * d);
                let error = (predicted / d - 1.0).abs();
                let mut exponent = 0.0;
                if settings.conf_distance_m > 0.0 {
                    exponent -= d / settings.conf_distance_m;
                }
                if settings.conf_error > 0.0 {
                    exponent -= error / settings.conf_error;
                }
                let mut confidence = f64::exp(exponent);
                let mut depth = predicted;
                if u_outlier < settings.outlier_fraction {
                    let t = 2.0 * u_factor - 1.0;
                    depth *= 2f64.powf(t.signum() * (0.25 + 0.75 * t.abs()));
                    if let Some((rng, a, b)) = &mut outlier_conf {
                        confidence *= (*a + rng.random::<f64>() * (*b - *a)).exp();
                    }
                }
                // A valid pixel keeps a positive confidence; 0 means invalid.
                confidence = confidence.max(1e-30);
                if u_invalid < settings.invalid_fraction {
                    confidence = 0.0;
                }
                (depth, confidence)
            };
            // The point on the ray of the predicted intrinsics, K⁻¹ (u, v, 1) · depth, into the
            // window frame: scale · (R · point_in_camera + t).
            let x = depth * (u as f64 - cx_p - skew * y_ray) / fx;
            let (y, z) = (depth * y_ray, depth);
            let mut point: [f64; 3] =
                std::array::from_fn(|r| R[r][0] * x + R[r][1] * y + R[r][2] * z + t[r]);
            // The window's own displacement, of the point where the prediction put it (metres),
            // not of the sky.
            if let Some(distortion) = distortion.filter(|_| d > 0.0 && d.is_finite()) {
                let point_m = Vec3::from(point) / self.scale;
                let displacement_m = distortion.displacement_m(&point_m);
                for (r, p) in point.iter_mut().enumerate() {
                    *p += self.scale * displacement_m[r];
                }
            }
            for (out, p) in points[3 * u..3 * u + 3].iter_mut().zip(point) {
                *out = p as f32;
            }
            conf[u] = confidence as f32;
            rgb[3 * u..3 * u + 3]
                .copy_from_slice(&self.image.data[3 * scene_pixel..3 * scene_pixel + 3]);
        }
    }
}

/// One network row of an image's outputs: points (3 per pixel), confidences and colours (3 per
/// pixel).
struct RowOutput<'a> {
    points: &'a mut [f32],
    conf: &'a mut [f32],
    rgb: &'a mut [u8],
}

/// +1 / −1 alternating over the cameras sorted by the yaw of their optical axes in the ego frame,
/// so that neighbouring cameras of a chain or an even ring get opposite signs.
fn alternating_signs(cameras: &[Camera]) -> Vec<f64> {
    let yaw: Vec<f64> = cameras
        .iter()
        .map(|c| {
            let axis = c.T_ego_from_camera().rotation.column(2).into_owned();
            axis.y.atan2(axis.x)
        })
        .collect();
    let mut order: Vec<usize> = (0..cameras.len()).collect();
    order.sort_by(|&a, &b| yaw[a].total_cmp(&yaw[b]));
    let mut signs = vec![1.0; cameras.len()];
    for (rank, &c) in order.iter().enumerate() {
        signs[c] = if rank % 2 == 0 { 1.0 } else { -1.0 };
    }
    signs
}

/// A random stream keyed by the seed and `keys` (SplitMix64 mixing).
fn stream(seed: u64, keys: &[u64]) -> ChaCha8Rng {
    let mix = |mut z: u64| {
        z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    };
    let mut h = mix(seed);
    for &key in keys {
        h = mix(h ^ mix(key));
    }
    ChaCha8Rng::seed_from_u64(h)
}

fn random_direction(rng: &mut ChaCha8Rng) -> Vec3 {
    let v = Vec3::from_fn(|_, _| rng.sample::<f64, _>(StandardNormal));
    let n = v.norm();
    if n > 1e-12 { v / n } else { Vec3::x() }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spans_parse_print_and_serialise() {
        assert_eq!("0.3..3".parse::<Span>().unwrap(), Span::new(0.3, 3.0));
        assert_eq!("0.5".parse::<Span>().unwrap(), Span::new(0.5, 0.5));
        assert!("a..1".parse::<Span>().is_err());
        assert_eq!(Span::new(0.3, 3.0).to_string(), "0.3..3");
        assert_eq!(
            serde_json::to_string(&Span::new(1.0, 2.0)).unwrap(),
            "[1.0,2.0]"
        );
    }

    #[test]
    fn cases_differ_only_in_their_own_corruptions() {
        let (one, two, three) = (
            SimulatedSettings::for_case(Case::Case1),
            SimulatedSettings::for_case(Case::Case2),
            SimulatedSettings::for_case(Case::Case3),
        );
        assert_eq!(one.focal_error, Span::ZERO);
        assert_eq!(one.depth_bias, 0.0);
        assert!(one.rotation_noise_deg.min > 0.0 && one.translation_noise_m.min > 0.0);
        assert_eq!(
            SimulatedSettings {
                case: Case::Case1,
                focal_error: Span::ZERO,
                ..two.clone()
            },
            one
        );
        assert_eq!(
            SimulatedSettings {
                case: Case::Case2,
                depth_bias: 0.0,
                window_distortion: 0.0,
                ..three.clone()
            },
            two
        );
        assert_eq!(one.window_distortion, 0.0);
        assert_eq!(three.window_distortion, DEFAULT_WINDOW_DISTORTION);
        for settings in [one, two, three, SimulatedSettings::exact(Case::Case3)] {
            settings.validate().unwrap();
        }
    }

    #[test]
    fn invalid_magnitudes_name_their_option() {
        let base = SimulatedSettings::for_case(Case::Case3);
        let error = |s: SimulatedSettings| s.validate().unwrap_err().to_string();
        assert!(
            error(SimulatedSettings {
                scale: Span::new(0.0, 1.0),
                ..base.clone()
            })
            .starts_with("--sim-scale")
        );
        assert!(
            error(SimulatedSettings {
                focal_error: Span::new(0.2, 0.1),
                ..base.clone()
            })
            .starts_with("--sim-focal-error")
        );
        assert!(
            error(SimulatedSettings {
                outlier_fraction: 1.5,
                ..base.clone()
            })
            .starts_with("--sim-outliers")
        );
        assert!(
            error(SimulatedSettings {
                depth_noise: f64::NAN,
                ..base.clone()
            })
            .starts_with("--sim-depth-noise")
        );
        for window_distortion in [-0.1, 1.0, f64::NAN] {
            assert!(
                error(SimulatedSettings {
                    window_distortion,
                    ..base.clone()
                })
                .starts_with("--sim-window-distortion")
            );
        }
        for outlier_conf in [
            Span::new(0.0, 1.0),
            Span::new(0.5, 2.0),
            Span::new(0.8, 0.2),
        ] {
            assert!(
                error(SimulatedSettings {
                    outlier_conf,
                    ..base.clone()
                })
                .starts_with("--sim-outlier-conf")
            );
        }
    }

    /// A simulator without a scene, for the draws that need none.
    fn model(settings: SimulatedSettings) -> SimulatedModel {
        SimulatedModel {
            settings,
            bias_signs: Vec::new(),
            bias_phases: Vec::new(),
        }
    }

    /// Points of a street-sized box around a camera path along z (metres, window frame).
    fn street_points(n: usize) -> Vec<Vec3> {
        let mut rng = stream(99, &[0]);
        (0..n)
            .map(|_| {
                Vec3::new(
                    80.0 * rng.random::<f64>() - 40.0,
                    6.0 * rng.random::<f64>() - 4.0,
                    80.0 * rng.random::<f64>() - 20.0,
                )
            })
            .collect()
    }

    #[test]
    fn window_distortion_has_its_rms_magnitude_and_vanishes_at_the_cameras() {
        let settings = SimulatedSettings::for_case(Case::Case3);
        let centres = vec![[0.0, 0.0, 0.0], [1.5, 0.0, 4.0], [0.0, 0.0, 8.0]];
        let simulator = model(settings.clone());
        let mut sum_relative2 = 0.0;
        let mut windows = 0;
        for k in 0..40 {
            let field = simulator.window_distortion(k, centres.clone()).unwrap();
            assert_eq!(field.strength, settings.window_distortion);
            assert_eq!(field.waves.len(), WINDOW_DISTORTION_WAVES);
            for c in &centres {
                assert_eq!(field.displacement_m(&Vec3::from(*c)), Vec3::zeros());
            }
            for p in street_points(500) {
                let relative = field.displacement_m(&p).norm() / field.distance_m(&p);
                sum_relative2 += relative * relative;
            }
            windows += 1;
        }
        // The RMS over windows and space is the configured fraction of the distance.
        let rms = (sum_relative2 / (windows * 500) as f64).sqrt();
        let expected = settings.window_distortion;
        assert!(
            (rms / expected - 1.0).abs() < 0.1,
            "RMS relative displacement {rms}, configured {expected}"
        );
    }

    #[test]
    fn window_distortion_is_smooth_and_drawn_independently_for_every_window() {
        let simulator = model(SimulatedSettings::for_case(Case::Case3));
        let centres = vec![[0.0, 0.0, 0.0]];
        let field = |k| simulator.window_distortion(k, centres.clone()).unwrap();
        // Deterministic for a window, different for the next one.
        assert_eq!(field(3), field(3));
        assert_ne!(field(3).waves, field(4).waves);
        // The unit fields of consecutive windows are uncorrelated: their mean product over
        // many windows and points is about 0, while each field's mean square is about 1.
        let (mut cross, mut square) = (0.0, 0.0);
        let points = street_points(200);
        for k in 0..40 {
            let (a, b) = (field(k), field(k + 1));
            for p in &points {
                cross += a.field(p).dot(&b.field(p));
                square += a.field(p).norm_squared();
            }
        }
        let n = (40 * points.len()) as f64;
        assert!(
            (square / n - 1.0).abs() < 0.15,
            "mean square {}",
            square / n
        );
        assert!((cross / n).abs() < 0.15, "mean cross product {}", cross / n);
        // Low frequency: 1 m apart the unit field changes by a small part of its size.
        let a = field(0);
        let mut change = 0.0;
        for p in &points {
            change += (a.field(&(p + Vec3::new(1.0, 0.0, 0.0))) - a.field(p)).norm_squared();
        }
        let change = (change / points.len() as f64).sqrt();
        assert!(
            change < 0.25,
            "RMS change of the unit field over 1 m: {change}"
        );
        // Off: no field at all.
        let off = model(SimulatedSettings::for_case(Case::Case2));
        assert_eq!(off.window_distortion(0, centres.clone()), None);
    }

    /// A camera looking horizontally at `yaw_deg` (left positive) in the ego frame.
    fn camera_at_yaw(name: &str, yaw_deg: f64) -> Camera {
        let (s, c) = yaw_deg.to_radians().sin_cos();
        // Columns: camera x (right), y (down), z (forward) in ego axes (x forward, y left, z up).
        let rotation = Mat3::new(s, 0.0, c, -c, 0.0, s, 0.0, -1.0, 0.0);
        Camera {
            name: name.into(),
            width: 64,
            height: 48,
            intrinsics: crate::scene::Intrinsics {
                fx: 50.0,
                fy: 50.0,
                cx: 31.5,
                cy: 23.5,
            },
            distortion: crate::scene::Distortion::none(),
            T_ego_from_camera: Rigid3::new(rotation, Vec3::zeros()).to_rows(),
        }
    }

    #[test]
    fn neighbouring_cameras_get_opposite_bias_signs() {
        // Waymo's five cameras, in the paper's order.
        let waymo = [
            ("FRONT", 0.0),
            ("FRONT_LEFT", 45.0),
            ("FRONT_RIGHT", -45.0),
            ("SIDE_LEFT", 90.0),
            ("SIDE_RIGHT", -90.0),
        ];
        let cameras: Vec<Camera> = waymo
            .iter()
            .map(|&(n, yaw)| camera_at_yaw(n, yaw))
            .collect();
        let signs = alternating_signs(&cameras);
        for (a, b) in [(0, 1), (0, 2), (1, 3), (2, 4)] {
            assert_eq!(signs[a], -signs[b], "{} and {}", waymo[a].0, waymo[b].0);
        }
        // nuScenes' ring of six, clockwise from the front: every neighbour, wrapping round.
        let ring: Vec<Camera> = [0.0, -55.0, -110.0, 180.0, 110.0, 55.0]
            .iter()
            .enumerate()
            .map(|(i, &yaw)| camera_at_yaw(&format!("C{i}"), yaw))
            .collect();
        let signs = alternating_signs(&ring);
        for i in 0..6 {
            assert_eq!(
                signs[i],
                -signs[(i + 1) % 6],
                "ring cameras {i} and {}",
                (i + 1) % 6
            );
        }
    }

    #[test]
    fn streams_are_deterministic_and_distinct() {
        let a: u64 = stream(7, &[1, 2]).random();
        assert_eq!(a, stream(7, &[1, 2]).random::<u64>());
        assert_ne!(a, stream(7, &[2, 1]).random::<u64>());
        assert_ne!(a, stream(8, &[1, 2]).random::<u64>());
    }
}
