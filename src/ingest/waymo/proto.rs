//! The Waymo Open Dataset v1 protos that talo reads, as hand-written `prost` messages
//! (`waymo_open_dataset/dataset.proto`, proto2, package `waymo.open_dataset`). Only the fields
//! ingest uses are declared; prost skips the others (labels, map features, segmentation) when it
//! decodes. Field numbers and types follow the proto; proto2 `optional` fields are `Option`s,
//! enums are their `int32` values, repeated scalars are unpacked unless the proto says
//! `packed = true`. Encoding is used by tests and fixture generators.

/// `Frame`: one 0.1 s step of a segment.
#[derive(Clone, PartialEq, prost::Message)]
pub struct Frame {
    /// The segment's calibrations, the same in every frame.
    #[prost(message, optional, tag = "1")]
    pub context: Option<Context>,
    /// Start of the frame: the time of the first TOP LiDAR scan, microseconds.
    #[prost(int64, optional, tag = "2")]
    pub timestamp_micros: Option<i64>,
    /// Vehicle to world, about the middle of the frame (not at `timestamp_micros`).
    #[prost(message, optional, tag = "3")]
    pub pose: Option<Transform>,
    #[prost(message, repeated, tag = "4")]
    pub images: Vec<CameraImage>,
    #[prost(message, repeated, tag = "5")]
    pub lasers: Vec<Laser>,
}

/// A `Frame` read for its time only (every other field is skipped, not copied): to check the
/// order of the records between the ones kept.
#[derive(Clone, PartialEq, prost::Message)]
pub struct FrameTime {
    #[prost(int64, optional, tag = "2")]
    pub timestamp_micros: Option<i64>,
}

/// `Context`: the segment and its sensors.
#[derive(Clone, PartialEq, prost::Message)]
pub struct Context {
    /// The segment's name.
    #[prost(string, optional, tag = "1")]
    pub name: Option<String>,
    #[prost(message, repeated, tag = "2")]
    pub camera_calibrations: Vec<CameraCalibration>,
    #[prost(message, repeated, tag = "3")]
    pub laser_calibrations: Vec<LaserCalibration>,
}

/// `Transform`: a 4×4 row-major matrix.
#[derive(Clone, PartialEq, prost::Message)]
pub struct Transform {
    #[prost(double, repeated, packed = "false", tag = "1")]
    pub transform: Vec<f64>,
}

/// `CameraCalibration`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct CameraCalibration {
    /// `CameraName.Name`: FRONT = 1 … SIDE_RIGHT = 5.
    #[prost(int32, optional, tag = "1")]
    pub name: Option<i32>,
    /// `[f_u, f_v, c_u, c_v, k1, k2, p1, p2, k3]`, pixels and OpenCV distortion coefficients.
    #[prost(double, repeated, packed = "false", tag = "2")]
    pub intrinsic: Vec<f64>,
    /// Camera (Waymo axes: x forward, y left, z up) to vehicle.
    #[prost(message, optional, tag = "3")]
    pub extrinsic: Option<Transform>,
    #[prost(int32, optional, tag = "4")]
    pub width: Option<i32>,
    #[prost(int32, optional, tag = "5")]
    pub height: Option<i32>,
    /// `RollingShutterReadOutDirection`.
    #[prost(int32, optional, tag = "6")]
    pub rolling_shutter_direction: Option<i32>,
}

/// `LaserCalibration`.
#[derive(Clone, PartialEq, prost::Message)]
pub struct LaserCalibration {
    /// `LaserName.Name`: TOP = 1, FRONT = 2, SIDE_LEFT = 3, SIDE_RIGHT = 4, REAR = 5.
    #[prost(int32, optional, tag = "1")]
    pub name: Option<i32>,
    /// Per-row beam inclinations, radians, lowest beam first; empty for uniform beams.
    #[prost(double, repeated, packed = "false", tag = "2")]
    pub beam_inclinations: Vec<f64>,
    #[prost(double, optional, tag = "3")]
    pub beam_inclination_min: Option<f64>,
    #[prost(double, optional, tag = "4")]
    pub beam_inclination_max: Option<f64>,
    /// LiDAR to vehicle.
    #[prost(message, optional, tag = "5")]
    pub extrinsic: Option<Transform>,
}

/// `CameraImage`: one camera's JPEG and the vehicle pose at its own time.
#[derive(Clone, PartialEq, prost::Message)]
pub struct CameraImage {
    /// `CameraName.Name`.
    #[prost(int32, optional, tag = "1")]
    pub name: Option<i32>,
    /// The JPEG bytes.
    #[prost(bytes = "vec", optional, tag = "2")]
    pub image: Option<Vec<u8>>,
    /// Vehicle to world at `pose_timestamp`.
    #[prost(message, optional, tag = "3")]
    pub pose: Option<Transform>,
    /// Seconds since the Unix epoch.
    #[prost(double, optional, tag = "5")]
    pub pose_timestamp: Option<f64>,
    #[prost(double, optional, tag = "6")]
    pub shutter: Option<f64>,
    #[prost(double, optional, tag = "7")]
    pub camera_trigger_time: Option<f64>,
    #[prost(double, optional, tag = "8")]
    pub camera_readout_done_time: Option<f64>,
}

/// `Laser`: the two returns of one LiDAR.
#[derive(Clone, PartialEq, prost::Message)]
pub struct Laser {
    /// `LaserName.Name`.
    #[prost(int32, optional, tag = "1")]
    pub name: Option<i32>,
    #[prost(message, optional, tag = "2")]
    pub ri_return1: Option<RangeImage>,
    #[prost(message, optional, tag = "3")]
    pub ri_return2: Option<RangeImage>,
}

/// `RangeImage`: zlib-compressed serialized matrices.
#[derive(Clone, PartialEq, prost::Message)]
pub struct RangeImage {
    /// A `MatrixFloat` `[H, W, 4]`: range (m), intensity, elongation, in-no-label-zone.
    #[prost(bytes = "vec", optional, tag = "2")]
    pub range_image_compressed: Option<Vec<u8>>,
    /// A `MatrixInt32` `[H, W, 6]`: the pixels' camera projections.
    #[prost(bytes = "vec", optional, tag = "3")]
    pub camera_projection_compressed: Option<Vec<u8>>,
    /// A `MatrixFloat` `[H, W, 6]`: roll, pitch, yaw, x, y, z of vehicle to world per pixel (TOP,
    /// first return only).
    #[prost(bytes = "vec", optional, tag = "4")]
    pub range_image_pose_compressed: Option<Vec<u8>>,
}

/// `MatrixShape`: dimensions, outermost first.
#[derive(Clone, PartialEq, prost::Message)]
pub struct MatrixShape {
    #[prost(int32, repeated, packed = "false", tag = "1")]
    pub dims: Vec<i32>,
}

/// `MatrixFloat`: a row-major float tensor.
#[derive(Clone, PartialEq, prost::Message)]
pub struct MatrixFloat {
    #[prost(float, repeated, packed = "true", tag = "1")]
    pub data: Vec<f32>,
    #[prost(message, optional, tag = "2")]
    pub shape: Option<MatrixShape>,
}
