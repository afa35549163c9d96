//! The messages talo reads from MCAP channels, in one form whatever their encoding: compressed
//! images, camera calibrations and frame transforms. The decoders ([`super::cdr`],
//! [`super::foxglove`]) produce them; the reader ([`super`]) chooses the decoder by schema name.

use std::borrow::Cow;

/// A compressed image: JPEG or PNG bytes and where and when they were taken.
pub(super) struct ImageMessage<'a> {
    /// Capture time, ns; 0 when the message has none.
    pub stamp_ns: i64,
    /// The camera's frame (OpenCV axes by the Foxglove and ROS conventions).
    pub frame_id: String,
    /// The format the message declares (`jpeg`, `png`, `bgr8; jpeg compressed bgr8`, …).
    pub format: String,
    pub data: Cow<'a, [u8]>,
}

/// A pinhole calibration: ROS `CameraInfo` or Foxglove `CameraCalibration`.
pub(super) struct CalibrationMessage {
    pub frame_id: String,
    pub width: u32,
    pub height: u32,
    /// `plumb_bob`, `rational_polynomial`, … (empty when none is given).
    pub distortion_model: String,
    pub d: Vec<f64>,
    /// The 3×3 row-major camera matrix of the raw image.
    pub k: Vec<f64>,
}

/// One transform of a TF tree: the pose of `child` in `parent`, `p_parent = R·p_child + t`.
pub(super) struct TransformMessage {
    pub stamp_ns: i64,
    pub parent: String,
    pub child: String,
    pub translation: [f64; 3],
    pub rotation_xyzw: [f64; 4],
}
