//! What the simulated model knows about a window it predicted: the scale, the ground-truth pose of
//! the window frame and every error it injected. Kept in `run.json` beside each window, so that an
//! evaluation or a test can check a prediction against the truth; real models have none.

use serde::{Deserialize, Serialize};

use crate::geom::Rows4;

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
