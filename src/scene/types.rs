//! The manifest types, field for field as in `schemas/scene.schema.json`.
//!
//! Conventions (DESIGN.md §3.1): transforms are `T_<to>_from_<from>`, 4×4 row-major f64; cameras
//! use the OpenCV axes (x right, y down, z forward); the ego frame is x forward, y left, z up;
//! times are i64 nanoseconds; lengths are metres; paths are relative to the scene folder, with `/`.

use serde::{Deserialize, Serialize};

use crate::geom::{Rigid3, Rows4};

/// A scene: cameras, and frames of synchronised samples. `cameras[0]` is the reference camera.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scene {
    /// Version of the schema this manifest follows; currently 1.
    pub schema_version: u32,
    pub source: Source,
    /// The cameras of the rig, reference camera first.
    pub cameras: Vec<Camera>,
    /// The frames in time order.
    pub frames: Vec<Frame>,
    /// Which values the recording did not give (a phone video has no calibration and no poses);
    /// empty, and absent from the file, when everything is known.
    #[serde(default, skip_serializing_if = "Unknown::is_empty")]
    pub unknown: Unknown,
}

/// Current [`Scene::schema_version`].
pub const SCHEMA_VERSION: u32 = 1;

/// The values of a manifest that are placeholders because the recording did not give them
/// (`talo ingest video`, an MCAP without calibration or TF). Every field of the manifest still
/// holds a value, so every reader works unchanged; the placeholders are documented values to be
/// estimated (by the model) or ignored, never trusted as calibration or ground truth.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Unknown {
    /// Cameras whose `intrinsics` are the prior [`Intrinsics::prior`] and whose distortion is
    /// `none`, not a calibration.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub intrinsics: Vec<String>,
    /// Cameras whose `T_ego_from_camera` is the placeholder [`T_EGO_FROM_CAMERA_UNKNOWN`] (at the
    /// ego origin, looking along the ego's x axis), not a calibration.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub T_ego_from_camera: Vec<String>,
    /// Every `T_world_from_ego` of the frames is the identity placeholder, and the samples have
    /// none of their own: the ego poses are not known.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub T_world_from_ego: bool,
}

impl Unknown {
    /// Whether every value of the manifest is known.
    pub fn is_empty(&self) -> bool {
        self.intrinsics.is_empty() && self.T_ego_from_camera.is_empty() && !self.T_world_from_ego
    }
}

/// The placeholder `T_ego_from_camera` of a camera whose mounting is unknown: at the ego origin,
/// looking forward along the ego's x axis, image right = ego −y, image down = ego −z.
pub const T_EGO_FROM_CAMERA_UNKNOWN: Rows4 = [
    [0.0, 0.0, 1.0, 0.0],
    [-1.0, 0.0, 0.0, 0.0],
    [0.0, -1.0, 0.0, 0.0],
    [0.0, 0.0, 0.0, 1.0],
];

/// Where a scene came from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Source {
    /// `synthetic`, `waymo`, `nuscenes`, `video` or `mcap`.
    pub dataset: String,
    /// The dataset's own identifier of the recording (segment, scene token, file name).
    pub id: String,
    /// The program that wrote the scene, `talo <version>`.
    pub tool: String,
    /// The arguments the scene was made with (generator or ingest options), for reproduction.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub parameters: Option<serde_json::Value>,
}

/// One camera of the rig.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Camera {
    /// Unique name, e.g. `FRONT` or `CAM_FRONT`; also the image sub-folder.
    pub name: String,
    /// Image width and height in pixels.
    pub width: u32,
    pub height: u32,
    /// Pinhole intrinsics of the stored images, in pixels.
    pub intrinsics: Intrinsics,
    /// Lens distortion of the stored images.
    pub distortion: Distortion,
    /// Camera (OpenCV axes) to ego; rigid.
    pub T_ego_from_camera: Rows4,
}

/// Pinhole intrinsics in pixels, OpenCV convention: the centre of the top-left pixel is (0, 0),
/// `u = fx·x/z + cx`, `v = fy·y/z + cy`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// Whether these can be a pinhole camera's: finite, with positive focal lengths. Readers
    /// check it where they read the values, to name the input's file and field.
    pub fn is_valid(&self) -> bool {
        [self.fx, self.fy, self.cx, self.cy]
            .iter()
            .all(|v| v.is_finite())
            && self.fx > 0.0
            && self.fy > 0.0
    }

    /// The prior of a camera whose intrinsics are unknown (see [`Unknown::intrinsics`]): the focal
    /// length COLMAP assumes, `fx = fy = 1.2·max(width, height)`, principal point at the image centre.
    pub fn prior(width: u32, height: u32) -> Self {
        let f = 1.2 * width.max(height) as f64;
        Self {
            fx: f,
            fy: f,
            cx: (width as f64 - 1.0) / 2.0,
            cy: (height as f64 - 1.0) / 2.0,
        }
    }
}

/// Lens distortion.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Distortion {
    pub model: DistortionModel,
    /// The model's coefficients in its order: `opencv` is k1 k2 p1 p2 [k3 [k4 k5 k6]].
    pub coefficients: Vec<f64>,
}

impl Distortion {
    /// No distortion (rectified or synthetic images).
    pub fn none() -> Self {
        Self {
            model: DistortionModel::None,
            coefficients: Vec::new(),
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DistortionModel {
    /// Undistorted pinhole images; no coefficients.
    None,
    /// OpenCV's radial-tangential model (Brown–Conrady).
    Opencv,
}

/// A synchronised set of images at one time step (the paper's frame).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Frame {
    /// Position of the frame in the scene, 0-based and increasing.
    pub index: u32,
    /// Time of the frame, nanoseconds (the dataset's clock).
    pub timestamp_ns: i64,
    /// Ego pose at `timestamp_ns`; rigid.
    pub T_world_from_ego: Rows4,
    /// One sample per camera, in the order of `Scene::cameras`.
    pub samples: Vec<CameraSample>,
    /// The LiDAR sweep of this frame, if the scene has LiDAR ground truth.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lidar: Option<LidarSample>,
}

/// One camera's image in a frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSample {
    /// Name of the camera (one of `Scene::cameras`).
    pub camera: String,
    /// Capture time of this image, nanoseconds.
    pub timestamp_ns: i64,
    /// Path of the image (JPEG or PNG) relative to the scene folder.
    pub image: String,
    /// Ego pose at this image's own time, where the dataset gives one (rolling shutter,
    /// unsynchronised cameras); otherwise the frame's pose applies.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub T_world_from_ego: Option<Rows4>,
    /// Ground-truth z-depth in metres along the camera's optical axis, `.npy` f32 `[height, width]`,
    /// 0 where nothing was hit (sky). Synthetic scenes only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth: Option<String>,
}

/// One LiDAR sweep: `num_points` records of `fields.len()` little-endian f32 values each, points in
/// the ego frame at `T_world_from_ego`. The first three fields are `x y z` in metres.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LidarSample {
    /// Path of the sweep relative to the scene folder.
    pub path: String,
    /// Names of the f32 fields of a record, starting `x y z`.
    pub fields: Vec<String>,
    pub num_points: u64,
    /// Time of the sweep, nanoseconds.
    pub timestamp_ns: i64,
    /// Ego pose the points are expressed in; rigid.
    pub T_world_from_ego: Rows4,
}

impl Camera {
    pub fn T_ego_from_camera(&self) -> Rigid3 {
        Rigid3::from_rows(&self.T_ego_from_camera)
    }
}

impl Frame {
    pub fn T_world_from_ego(&self) -> Rigid3 {
        Rigid3::from_rows(&self.T_world_from_ego)
    }

    /// The ego pose of one camera's image: its own where given, else the frame's.
    pub fn T_world_from_ego_at(&self, sample: &CameraSample) -> Rigid3 {
        Rigid3::from_rows(
            sample
                .T_world_from_ego
                .as_ref()
                .unwrap_or(&self.T_world_from_ego),
        )
    }
}

impl LidarSample {
    pub fn T_world_from_ego(&self) -> Rigid3 {
        Rigid3::from_rows(&self.T_world_from_ego)
    }
}
