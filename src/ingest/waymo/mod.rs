//! `talo ingest waymo`: a Waymo Open Dataset segment into a scene folder. Two readers share the
//! conversion here: [`v2`] reads the parquet components of the current release (a folder holding
//! `camera_image/`, `camera_calibration/`, `vehicle_pose/` and optionally `lidar/`,
//! `lidar_calibration/`, `lidar_pose/`), streaming row groups; [`v1`] reads a TFRecord of `Frame`
//! protos ([`tfrecord`], [`proto`]). The format is told from the input: a folder is v2, a file v1.
//!
//! Conventions converted once, here (DESIGN.md §9): Waymo cameras have the vehicle's axes (x
//! forward, y left, z up), so `T_ego_from_camera = T_vehicle_from_waymo_camera · M` with
//! [`T_WAYMO_CAMERA_FROM_OPENCV_CAMERA`] `= M`; intrinsics `f_u f_v c_u c_v` become `fx fy cx cy`
//! as they are and the distortion `k1 k2 p1 p2 k3` is kept (`opencv` model; images are copied as
//! they are, JPEG bytes unchanged, so they stay distorted); times in microseconds or seconds become
//! nanoseconds. Each image keeps its own time (`pose_timestamp`) and vehicle pose. The LiDAR
//! ([`range_image`]: all lasers, first return, TOP motion-compensated with its per-pixel pose) is
//! written in the vehicle frame of the frame pose. Waymo records at 10 Hz; `hz` keeps every
//! `10 / hz`-th frame, starting with the first.

mod columns;
pub mod proto;
pub mod range_image;
pub mod tfrecord;
mod v1;
pub mod v2;

use std::fmt;
use std::path::Path;
use std::str::FromStr;

use indicatif::ProgressBar;

use super::SceneOutput;
use crate::error::{Error, Result};
use crate::geom::{Mat3, Rigid3, Rows4, Vec3, is_rotation, project_to_so3};
use crate::scene::{
    self, Camera, CameraSample, Distortion, DistortionModel, Frame, Intrinsics, LidarSample,
    SCHEMA_VERSION, Scene,
};

pub use range_image::{LIDAR_FIELDS, LaserCalibration, RangeImage};

/// `M`: the OpenCV camera axes (x right, y down, z forward) written in Waymo's camera axes (x
/// forward, y left, z up), so that `T_ego_from_camera_opencv = T_ego_from_camera_waymo · M`.
pub const T_WAYMO_CAMERA_FROM_OPENCV_CAMERA: Rows4 = [
    [0.0, 0.0, 1.0, 0.0],
    [-1.0, 0.0, 0.0, 0.0],
    [0.0, -1.0, 0.0, 0.0],
    [0.0, 0.0, 0.0, 1.0],
];

/// Waymo's recording rate, Hz.
pub const WAYMO_HZ: u32 = 10;

/// A Waymo camera, `CameraName.Name` of `dataset.proto`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum WaymoCamera {
    Front = 1,
    FrontLeft = 2,
    FrontRight = 3,
    SideLeft = 4,
    SideRight = 5,
    RearLeft = 6,
    Rear = 7,
    RearRight = 8,
}

impl WaymoCamera {
    /// The five cameras of the perception dataset in the paper's order, the default selection.
    pub const PAPER_ORDER: [WaymoCamera; 5] = [
        WaymoCamera::Front,
        WaymoCamera::FrontLeft,
        WaymoCamera::FrontRight,
        WaymoCamera::SideLeft,
        WaymoCamera::SideRight,
    ];

    const ALL: [WaymoCamera; 8] = [
        WaymoCamera::Front,
        WaymoCamera::FrontLeft,
        WaymoCamera::FrontRight,
        WaymoCamera::SideLeft,
        WaymoCamera::SideRight,
        WaymoCamera::RearLeft,
        WaymoCamera::Rear,
        WaymoCamera::RearRight,
    ];

    /// The enum value in Waymo's files.
    pub fn id(self) -> i64 {
        self as i64
    }

    pub fn from_id(id: i64) -> Option<Self> {
        Self::ALL.into_iter().find(|c| c.id() == id)
    }

    /// The enum name, e.g. `FRONT_LEFT`; also the scene's camera name.
    pub fn name(self) -> &'static str {
        match self {
            WaymoCamera::Front => "FRONT",
            WaymoCamera::FrontLeft => "FRONT_LEFT",
            WaymoCamera::FrontRight => "FRONT_RIGHT",
            WaymoCamera::SideLeft => "SIDE_LEFT",
            WaymoCamera::SideRight => "SIDE_RIGHT",
            WaymoCamera::RearLeft => "REAR_LEFT",
            WaymoCamera::Rear => "REAR",
            WaymoCamera::RearRight => "REAR_RIGHT",
        }
    }
}

impl FromStr for WaymoCamera {
    type Err = String;
    /// An enum name, any case (`front_left`), or its number.
    fn from_str(text: &str) -> std::result::Result<Self, String> {
        let text = text.trim();
        Self::ALL
            .into_iter()
            .find(|c| c.name().eq_ignore_ascii_case(text))
            .or_else(|| text.parse().ok().and_then(Self::from_id))
            .ok_or_else(|| {
                format!(
                    "unknown Waymo camera {text:?} (expected one of {})",
                    Self::ALL.map(WaymoCamera::name).join(", ")
                )
            })
    }
}

impl fmt::Display for WaymoCamera {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// What to ingest. `Default` is the paper's setting: 2 Hz, the five cameras, LiDAR.
#[derive(Clone, Debug, PartialEq)]
pub struct WaymoOptions {
    /// The v2 segment (the components' file name); `None`: the only one in the folder. For v1 it
    /// is checked against the file's context name.
    pub segment: Option<String>,
    /// Frames per second to keep; a divisor of 10.
    pub hz: u32,
    /// Cameras in the scene's order; the first is the reference camera.
    pub cameras: Vec<WaymoCamera>,
    /// Write the LiDAR sweeps.
    pub lidar: bool,
}

impl Default for WaymoOptions {
    fn default() -> Self {
        Self {
            segment: None,
            hz: 2,
            cameras: WaymoCamera::PAPER_ORDER.to_vec(),
            lidar: true,
        }
    }
}

/// A camera's calibration as Waymo gives it.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraCalibration {
    pub camera: WaymoCamera,
    /// `[f_u, f_v, c_u, c_v, k1, k2, p1, p2, k3]`: pixels, then OpenCV distortion coefficients.
    pub intrinsic: [f64; 9],
    /// Camera (Waymo axes) to vehicle.
    pub T_vehicle_from_camera: Rigid3,
    pub width: u32,
    pub height: u32,
}

/// Ingests the Waymo segment `input` (a v2 component folder or a v1 `.tfrecord`) into
/// `scene_dir` and returns its manifest. `progress` counts input bytes (v1) or rows (v2).
pub fn ingest(
    input: &Path,
    scene_dir: &Path,
    options: &WaymoOptions,
    progress: &ProgressBar,
) -> Result<Scene> {
    frame_step(options.hz)?;
    check_cameras(&options.cameras)?;
    let ingested = if input.is_dir() {
        let output = SceneOutput::create(scene_dir)?;
        (v2::read(input, &output, options, progress)?, output)
    } else if input.is_file() {
        if input.extension().is_some_and(|e| e == "parquet") {
            return Err(Error::input(
                input,
                "a single parquet file (expected the folder holding the v2 component folders camera_image/, camera_calibration/, vehicle_pose/, …)",
            ));
        }
        let output = SceneOutput::create(scene_dir)?;
        (v1::read(input, &output, options, progress)?, output)
    } else {
        return Err(Error::input(
            input,
            "does not exist (expected a Waymo v1 .tfrecord file or a v2 folder of parquet components)",
        ));
    };
    let (ingested, output) = ingested;
    let parameters = serde_json::json!({
        "format": ingested.format,
        "input": input.display().to_string(),
        "hz": options.hz,
        "cameras": options.cameras.iter().map(|c| c.name()).collect::<Vec<_>>(),
        "lidar": ingested.frames.iter().any(|f| f.lidar.is_some()),
        "lidar_return": 1,
        "lidar_top_motion_compensated": ingested.lidar_motion_compensated,
        "notes": ingested.notes,
    });
    let scene = Scene {
        schema_version: SCHEMA_VERSION,
        source: super::output::source("waymo", &ingested.segment, parameters),
        cameras: ingested.cameras,
        frames: ingested.frames,
        unknown: Default::default(),
    };
    output.finish(&scene)?;
    Ok(scene)
}

/// What a reader hands back: the scene's parts, its images and sweeps already written.
pub(crate) struct Ingested {
    pub segment: String,
    pub format: &'static str,
    pub cameras: Vec<Camera>,
    pub frames: Vec<Frame>,
    /// Assumptions made about the input (missing optional columns), recorded in the manifest.
    pub notes: Vec<String>,
    pub lidar_motion_compensated: bool,
}

/// Every how many frames one is kept for `hz`.
pub fn frame_step(hz: u32) -> Result<usize> {
    if hz == 0 || !WAYMO_HZ.is_multiple_of(hz) {
        return Err(Error::Input(format!(
            "--hz {hz}: Waymo records at {WAYMO_HZ} Hz (expected a divisor of {WAYMO_HZ}: 1, 2, 5 or 10)"
        )));
    }
    Ok((WAYMO_HZ / hz) as usize)
}

fn check_cameras(cameras: &[WaymoCamera]) -> Result<()> {
    if cameras.is_empty() {
        return Err(Error::Input(
            "--cameras: no camera (expected at least one, e.g. FRONT)".into(),
        ));
    }
    for (i, camera) in cameras.iter().enumerate() {
        if cameras[..i].contains(camera) {
            return Err(Error::Input(format!(
                "--cameras: {camera} is listed twice (expected each camera once)"
            )));
        }
    }
    Ok(())
}

/// A Waymo camera calibration as a scene camera (OpenCV axes, see the module doc).
pub fn scene_camera(calibration: &CameraCalibration) -> Camera {
    let [f_u, f_v, c_u, c_v, k1, k2, p1, p2, k3] = calibration.intrinsic;
    let M = Rigid3::from_rows(&T_WAYMO_CAMERA_FROM_OPENCV_CAMERA);
    Camera {
        name: calibration.camera.name().to_string(),
        width: calibration.width,
        height: calibration.height,
        intrinsics: Intrinsics {
            fx: f_u,
            fy: f_v,
            cx: c_u,
            cy: c_v,
        },
        distortion: Distortion {
            model: DistortionModel::Opencv,
            coefficients: vec![k1, k2, p1, p2, k3],
        },
        T_ego_from_camera: (calibration.T_vehicle_from_camera * M).to_rows(),
    }
}

/// Checks a camera's `[f_u, f_v, c_u, c_v, k1, k2, p1, p2, k3]`: finite, with positive focal
/// lengths.
pub(crate) fn check_intrinsic(intrinsic: &[f64; 9]) -> std::result::Result<(), String> {
    let [f_u, f_v, c_u, c_v, ..] = *intrinsic;
    let pinhole = Intrinsics {
        fx: f_u,
        fy: f_v,
        cx: c_u,
        cy: c_v,
    };
    if pinhole.is_valid() && intrinsic.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(format!(
            "{intrinsic:?} (expected finite values and positive focal lengths f_u, f_v)"
        ))
    }
}

/// Rotations read from files are accepted this far from orthonormal (f32 storage), then projected
/// onto SO(3) so that the manifest's transforms are rigid to f64 precision.
const ROTATION_TOLERANCE: f64 = 1e-3;

/// A rigid transform from 16 row-major values.
pub(crate) fn rigid_from_row_major(values: &[f64]) -> std::result::Result<Rigid3, String> {
    if values.len() != 16 {
        return Err(format!(
            "{} values (expected 16, a row-major 4×4 transform)",
            values.len()
        ));
    }
    if values.iter().any(|v| !v.is_finite()) {
        return Err("a value is not finite (expected a 4×4 transform)".into());
    }
    if (0..4).any(|c| (values[12 + c] - if c == 3 { 1.0 } else { 0.0 }).abs() > 1e-6) {
        return Err(format!(
            "last row {:?} (expected [0, 0, 0, 1])",
            &values[12..]
        ));
    }
    let rotation = Mat3::from_fn(|r, c| values[4 * r + c]);
    if !is_rotation(&rotation, ROTATION_TOLERANCE) {
        return Err(format!(
            "rotation block {:?} is not a rotation (expected a rigid transform)",
            [&values[0..3], &values[4..7], &values[8..11]]
        ));
    }
    Ok(Rigid3::new(
        project_to_so3(&rotation),
        Vec3::new(values[3], values[7], values[11]),
    ))
}

/// Microseconds to nanoseconds.
pub(crate) fn ns_from_micros(micros: i64) -> std::result::Result<i64, String> {
    micros
        .checked_mul(1000)
        .ok_or_else(|| format!("timestamp {micros} µs is out of range"))
}

/// Seconds (Waymo's `pose_timestamp`) to nanoseconds.
pub(crate) fn ns_from_seconds(seconds: f64) -> std::result::Result<i64, String> {
    let ns = (seconds * 1e9).round();
    if ns.is_finite() && ns.abs() < 9.0e18 {
        Ok(ns as i64)
    } else {
        Err(format!("timestamp {seconds} s is out of range"))
    }
}

/// Checks that image bytes are a JPEG (start of image marker), as Waymo stores them.
pub(crate) fn check_jpeg(bytes: &[u8]) -> std::result::Result<(), String> {
    if bytes.starts_with(&[0xff, 0xd8, 0xff]) {
        Ok(())
    } else {
        Err(format!(
            "{} bytes that are not a JPEG (expected the JPEG marker FF D8 FF)",
            bytes.len()
        ))
    }
}

/// Writes one camera's JPEG of output frame `index` as it is and returns its sample.
pub(crate) fn write_sample(
    output: &SceneOutput,
    index: u32,
    camera: WaymoCamera,
    jpeg: &[u8],
    timestamp_ns: i64,
    T_world_from_vehicle: Option<Rigid3>,
) -> Result<CameraSample> {
    let image = scene::image_path(camera.name(), index, "jpg");
    output.write_bytes(&image, jpeg)?;
    Ok(CameraSample {
        camera: camera.name().to_string(),
        timestamp_ns,
        image,
        T_world_from_ego: T_world_from_vehicle.map(|T| T.to_rows()),
        depth: None,
    })
}

/// Writes the LiDAR records of output frame `index` and returns its sample.
pub(crate) fn write_lidar_sample(
    output: &SceneOutput,
    index: u32,
    records: &[f32],
    timestamp_ns: i64,
    T_world_from_vehicle: &Rigid3,
) -> Result<LidarSample> {
    let path = scene::lidar_path(index);
    output.write_lidar(&path, records)?;
    Ok(LidarSample {
        path,
        fields: LIDAR_FIELDS.map(String::from).to_vec(),
        num_points: (records.len() / LIDAR_FIELDS.len()) as u64,
        timestamp_ns,
        T_world_from_ego: T_world_from_vehicle.to_rows(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_front_camera_looks_along_the_vehicle_x_axis_after_conversion() {
        let calibration = CameraCalibration {
            camera: WaymoCamera::Front,
            intrinsic: [2000.0, 2000.0, 960.0, 640.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            T_vehicle_from_camera: Rigid3::new(Mat3::identity(), Vec3::new(1.5, 0.0, 2.0)),
            width: 1920,
            height: 1280,
        };
        let T = Rigid3::from_rows(&scene_camera(&calibration).T_ego_from_camera);
        // OpenCV z (optical axis) → vehicle +x, OpenCV x (right) → −y, OpenCV y (down) → −z.
        assert!((T.rotation * Vec3::z() - Vec3::x()).norm() < 1e-12);
        assert!((T.rotation * Vec3::x() + Vec3::y()).norm() < 1e-12);
        assert!((T.rotation * Vec3::y() + Vec3::z()).norm() < 1e-12);
        assert_eq!(T.translation, Vec3::new(1.5, 0.0, 2.0));
    }

    #[test]
    fn hz_must_divide_ten() {
        assert_eq!(frame_step(2).unwrap(), 5);
        assert_eq!(frame_step(10).unwrap(), 1);
        assert!(frame_step(3).is_err());
        assert!(frame_step(0).is_err());
    }

    #[test]
    fn camera_names_parse_in_any_case_and_by_number() {
        assert_eq!("front_left".parse(), Ok(WaymoCamera::FrontLeft));
        assert_eq!("5".parse(), Ok(WaymoCamera::SideRight));
        assert!("BACK".parse::<WaymoCamera>().is_err());
    }

    #[test]
    fn transforms_stored_as_f32_are_made_exactly_rigid() {
        let angle = 0.3f64;
        let values: Vec<f64> = [
            angle.cos(),
            -angle.sin(),
            0.0,
            10.0,
            angle.sin(),
            angle.cos(),
            0.0,
            -4.0,
            0.0,
            0.0,
            1.0,
            0.5,
            0.0,
            0.0,
            0.0,
            1.0,
        ]
        .map(|v| v as f32 as f64)
        .to_vec();
        let T = rigid_from_row_major(&values).unwrap();
        assert!(is_rotation(&T.rotation, 1e-12));
        let mut bad = values.clone();
        bad[0] = 2.0;
        assert!(rigid_from_row_major(&bad).is_err());
        assert!(rigid_from_row_major(&values[..12]).is_err());
    }
}
