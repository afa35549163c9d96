//! What the simulated model knows about a window it predicted: the scale, the ground-truth pose of
//! the window frame and every error it injected. Kept in `run.json` beside each window, so that an
//! evaluation or a test can check a prediction against the truth; real models have none.

use serde::{Deserialize, Serialize};

use crate::geom::{Rows4, Vec3};

/// The known truth of one simulated window prediction (DESIGN.md §6).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SimulationTruth {
    /// Model units per metre: a point (and a pose translation) in the window frame is `scale`
    /// times its metric value. 1 for metric predictions.
    pub scale: f64,
    /// Ground-truth pose of the window frame (the camera frame of the window's first reference
    /// image, OpenCV axes) in the scene's world frame, metres; 4×4 row-major.
    pub T_world_from_window: Rows4,
    /// The errors injected per camera of the schedule, in the schedule's camera order.
    pub cameras: Vec<CameraTruth>,
    /// The pose noise injected per image, in the window's image order.
    pub images: Vec<ImageTruth>,
    /// The distortion of this window's points drawn for this window alone (case 3); absent when
    /// off (and in runs made before it existed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub distortion: Option<WindowDistortion>,
}

/// A smooth random displacement of one window's predicted points, drawn independently for every
/// window, so that two windows predict the images they share differently, as two independent
/// inferences do (paper Fig. 1). It is a function of the position in the window frame alone, so
/// the cameras of one window distort a surface they both see alike, as a joint prediction does.
///
/// A point `p` (metres, window frame, where the prediction put it before this distortion) moves to
/// `p + strength · ρ(p) · g(p)`, where `ρ(p)` is the distance from `p` to the nearest of the
/// window's predicted camera centres (so the displacement grows with distance, and vanishes at the
/// cameras, whose predicted poses it leaves unchanged) and `g` is a random vector field with
/// `E|g|² = 1` and a squared-exponential correlation of length `length_m`, sampled by random
/// Fourier features: `g(p) = √(2/N) Σⱼ aⱼ cos(ωⱼ · p + φⱼ)`, `aⱼ ~ N(0, I/3)`,
/// `ωⱼ ~ N(0, I/length_m²)`. The RMS displacement is `strength` times the distance, and two
/// windows' predictions of one surface differ by about `√2 · strength` times the distance.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WindowDistortion {
    /// RMS displacement as a fraction of the distance from the nearest camera (0 = none).
    pub strength: f64,
    /// Correlation length of the field, metres.
    pub length_m: f64,
    /// The window's predicted camera centres, metres, window frame.
    pub centres_m: Vec<[f64; 3]>,
    /// The field's Fourier components.
    pub waves: Vec<DistortionWave>,
}

/// One random Fourier component of a [`WindowDistortion`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DistortionWave {
    /// Wave vector `ω`, radians per metre, window frame.
    pub wavevector_per_m: [f64; 3],
    /// Phase `φ`, radians.
    pub phase_rad: f64,
    /// Amplitude `a` (unitless: a fraction of the distance before `strength`), window frame.
    pub amplitude: [f64; 3],
}

impl WindowDistortion {
    /// The distance from `point_m` to the nearest camera centre, metres (0 without centres).
    pub fn distance_m(&self, point_m: &Vec3) -> f64 {
        if self.centres_m.is_empty() {
            return 0.0;
        }
        self.centres_m
            .iter()
            .map(|c| (point_m - Vec3::from(*c)).norm_squared())
            .fold(f64::INFINITY, f64::min)
            .sqrt()
    }

    /// The unit field `g(point_m)`, before `strength` and the distance.
    pub fn field(&self, point_m: &Vec3) -> Vec3 {
        let mut g = Vec3::zeros();
        for wave in &self.waves {
            let phase = Vec3::from(wave.wavevector_per_m).dot(point_m) + wave.phase_rad;
            g += Vec3::from(wave.amplitude) * phase.cos();
        }
        if self.waves.is_empty() {
            g
        } else {
            g * (2.0 / self.waves.len() as f64).sqrt()
        }
    }

    /// The displacement of a point at `point_m` (metres, window frame), metres.
    pub fn displacement_m(&self, point_m: &Vec3) -> Vec3 {
        if self.strength == 0.0 || self.centres_m.is_empty() {
            return Vec3::zeros();
        }
        self.field(point_m) * (self.strength * self.distance_m(point_m))
    }
}

/// The per-window errors of one camera (supplementary cases 2 and 3).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraTruth {
    /// Index into the scene's cameras.
    pub camera: u32,
    /// Predicted over true focal length, the same for fx and fy (1 = exact).
    pub focal_factor: f64,
    /// Depth bias of this camera in this window: the predicted depth is
    /// `d · (1 + b)` with `b = sign · strength · (½·distance_weight·tanh(ln(d / reference_m)) +
    /// ½·image_weight·(cos θ·x̂ + sin θ·ŷ))`, where `x̂, ŷ ∈ [−1, 1]` are the pixel's offsets from the
    /// principal point over half the image size and `θ = direction_deg`.
    pub depth_bias: DepthBias,
}

/// The parameters of a camera's depth bias in one window; see [`CameraTruth::depth_bias`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DepthBias {
    /// +1 or −1, alternating between neighbouring cameras of the rig.
    pub sign: f64,
    /// The largest relative bias, `|b| ≤ strength` (0 = no bias).
    pub strength: f64,
    /// Weight in [0.5, 1] of the distance-dependent term in this window.
    pub distance_weight: f64,
    /// Weight in [0.5, 1] of the image-position-dependent term in this window.
    pub image_weight: f64,
    /// Direction of the image-position gradient in this window, degrees (x̂ towards ŷ).
    pub direction_deg: f64,
    /// Depth at which the distance term changes sign, metres.
    pub reference_m: f64,
}

/// The pose noise injected into one image's predicted pose.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ImageTruth {
    /// Scene frame index.
    pub frame: u32,
    /// Index into the scene's cameras.
    pub camera: u32,
    /// Angle of the rotation error, degrees.
    pub rotation_noise_deg: f64,
    /// Length of the camera-centre error, metres (before scaling to model units).
    pub translation_noise_m: f64,
}
