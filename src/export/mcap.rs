//! `talo export --mcap`: the reconstruction as a Foxglove recording (MCAP, protobuf messages of
//! Foxglove's `foxglove.*` schemas, written with the Foxglove SDK). Each frame of the trajectory
//! is logged at its scene time:
//!
//! - `/tf` — `FrameTransform`s `world` → each camera of the run (after rig averaging);
//! - `/CAMERA/image` and `/CAMERA/calibration` — the scene's image file of each camera as a
//!   `CompressedImage` and its pinhole `CameraCalibration`, in the camera's frame;
//! - `/map` — the points the frame contributes (after the export filters) as a `PointCloud` in
//!   `world`, with fields `x y z` (float32), `confidence` (float32), `red green blue alpha` (uint8);
//! - `/trajectory` — the reference camera's poses so far as `PosesInFrame` in `world`.
//!
//! A scene with ground-truth poses adds a second tree, `ground_truth` → `ground_truth/CAMERA`, and
//! its trajectory so far on `/ground_truth/trajectory`. After `--metric-from-gt` the run's world is
//! the ground-truth world, and an identity `world` → `ground_truth` joins the two trees.

use std::collections::BTreeMap;
use std::io::{Seek, Write};

use foxglove::Context;
use foxglove::bytes::Bytes;
use foxglove::messages::{
    CameraCalibration, CompressedImage, FrameTransform, PackedElementField, PointCloud, Pose,
    PosesInFrame, Quaternion, Timestamp, Vector3, packed_element_field::NumericType,
};

use super::{ExportCloud, RunData};
use crate::error::{Error, Result};
use crate::geom::{Rigid3, quat_xyzw_from_rotation};
use crate::scene::{Camera, DistortionModel};

/// The frame the run's map and trajectory are in.
const WORLD: &str = "world";
/// The root of the ground-truth tree.
const GROUND_TRUTH: &str = "ground_truth";
/// Bytes per point of `/map`: x, y, z, confidence (float32), red, green, blue, alpha (uint8).
const POINT_STRIDE: usize = 20;

/// Writes the MCAP file of `data`'s trajectory, images and `points` (already filtered) to `out`.
pub fn write_mcap<W: Write + Seek + Send + 'static>(
    out: W,
    data: &RunData,
    points: &ExportCloud,
    metric_from_gt: bool,
) -> Result<W> {
    let failed = |e: foxglove::FoxgloveError| Error::Failed(format!("MCAP: cannot write: {e}"));
    let context = Context::new();
    let writer = context.mcap_writer().create(out).map_err(failed)?;
    let channel = |topic: &str| context.channel_builder(topic);
    let tf = channel("/tf").build::<FrameTransform>();
    let map = channel("/map").build::<PointCloud>();
    let trajectory = channel("/trajectory").build::<PosesInFrame>();
    let truth = !data.scene.unknown.T_world_from_ego;
    let truth_trajectory =
        truth.then(|| channel("/ground_truth/trajectory").build::<PosesInFrame>());
    // Reference camera first (`RunData::cameras`).
    let cameras: Vec<(&Camera, _, _, Vec<(u32, Rigid3)>)> = data
        .cameras
        .iter()
        .map(|&c| {
            let camera = &data.scene.cameras[c as usize];
            (
                camera,
                channel(&format!("/{}/image", camera.name)).build::<CompressedImage>(),
                channel(&format!("/{}/calibration", camera.name)).build::<CameraCalibration>(),
                data.camera_trajectory(c),
            )
        })
        .collect();
    let points_of_frame = points_by_frame(points);
    let mut poses = Vec::new();
    let mut truth_poses = Vec::new();
    for (k, &(frame_index, _)) in data.reference.iter().enumerate() {
        let frame = data
            .scene
            .frames
            .iter()
            .find(|f| f.index == frame_index)
            .ok_or_else(|| {
                Error::Input(format!(
                    "{}: the run has frame {frame_index}, which the scene does not (expected the run's own scene)",
                    data.scene.source.id
                ))
            })?;
        let log_time = log_time_ns(&data.scene.source.id, frame.timestamp_ns)?;
        let stamp = Some(timestamp(log_time));
        for (camera, image, calibration, trajectory) in &cameras {
            let (_, T_world_from_camera) = trajectory[k];
            tf.log_with_time(
                &frame_transform(stamp, WORLD, &camera.name, &T_world_from_camera),
                log_time,
            );
            let Some(sample) = frame.samples.iter().find(|s| s.camera == camera.name) else {
                continue;
            };
            let sample_stamp = Some(timestamp(log_time_ns(
                &data.scene.source.id,
                sample.timestamp_ns,
            )?));
            if truth {
                let T_world_from_camera =
                    frame.T_world_from_ego_at(sample) * camera.T_ego_from_camera();
                let child = format!("{GROUND_TRUTH}/{}", camera.name);
                tf.log_with_time(
                    &frame_transform(sample_stamp, GROUND_TRUTH, &child, &T_world_from_camera),
                    log_time,
                );
                if camera.name == cameras[0].0.name {
                    truth_poses.push(pose(&T_world_from_camera));
                }
            }
            let path = data.scene_dir.join(&sample.image);
            let bytes = std::fs::read(&path).map_err(|e| Error::input(&path, e.to_string()))?;
            let format = match path.extension().and_then(|e| e.to_str()) {
                Some(e) if e.eq_ignore_ascii_case("png") => "png",
                _ => "jpeg",
            };
            image.log_with_time(
                &CompressedImage {
                    timestamp: sample_stamp,
                    frame_id: camera.name.clone(),
                    data: Bytes::from(bytes),
                    format: format.into(),
                },
                log_time,
            );
            calibration.log_with_time(&camera_calibration(camera, sample_stamp), log_time);
        }
        if truth && metric_from_gt {
            tf.log_with_time(
                &frame_transform(stamp, WORLD, GROUND_TRUTH, &Rigid3::identity()),
                log_time,
            );
        }
        map.log_with_time(
            &point_cloud(
                points,
                points_of_frame.get(&frame_index).map_or(&[], Vec::as_slice),
                stamp,
            ),
            log_time,
        );
        poses.push(pose(&cameras[0].3[k].1));
        trajectory.log_with_time(
            &PosesInFrame {
                timestamp: stamp,
                frame_id: WORLD.into(),
                poses: poses.clone(),
            },
            log_time,
        );
        if let Some(channel) = &truth_trajectory {
            channel.log_with_time(
                &PosesInFrame {
                    timestamp: stamp,
                    frame_id: GROUND_TRUTH.into(),
                    poses: truth_poses.clone(),
                },
                log_time,
            );
        }
    }
    writer.close().map_err(failed)
}

/// A scene time as an MCAP log time: nanoseconds from 1970 that Foxglove's timestamps (unsigned
/// 32-bit seconds) can hold.
fn log_time_ns(scene_id: &str, timestamp_ns: i64) -> Result<u64> {
    u64::try_from(timestamp_ns)
        .ok()
        .filter(|&t| t / 1_000_000_000 <= u64::from(u32::MAX))
        .ok_or_else(|| {
            Error::Input(format!(
                "{scene_id}: timestamp {timestamp_ns} ns cannot be a Foxglove time (expected 0 to 2^32 s after 1970)"
            ))
        })
}

fn timestamp(ns: u64) -> Timestamp {
    Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

fn pose(T: &Rigid3) -> Pose {
    let [x, y, z, w] = quat_xyzw_from_rotation(&T.rotation);
    let t = T.translation;
    Pose {
        position: Some(Vector3 {
            x: t.x,
            y: t.y,
            z: t.z,
        }),
        orientation: Some(Quaternion { x, y, z, w }),
    }
}

fn frame_transform(
    timestamp: Option<Timestamp>,
    parent: &str,
    child: &str,
    T_parent_from_child: &Rigid3,
) -> FrameTransform {
    let Pose {
        position,
        orientation,
    } = pose(T_parent_from_child);
    FrameTransform {
        timestamp,
        parent_frame_id: parent.into(),
        child_frame_id: child.into(),
        translation: position,
        rotation: orientation,
    }
}

/// The pinhole calibration of a camera's stored images (OpenCV's pixel convention, which is
/// Foxglove's too), with its distortion as `plumb_bob` (k1 k2 p1 p2 k3) or, with more than five
/// coefficients, `rational_polynomial` (k1 k2 p1 p2 k3 k4 k5 k6).
fn camera_calibration(camera: &Camera, timestamp: Option<Timestamp>) -> CameraCalibration {
    let k = camera.intrinsics;
    let mut d = match camera.distortion.model {
        DistortionModel::None => Vec::new(),
        DistortionModel::Opencv => camera.distortion.coefficients.clone(),
    };
    let (model, length) = if d.len() > 5 {
        ("rational_polynomial", 8)
    } else {
        ("plumb_bob", 5)
    };
    d.resize(length, 0.0);
    CameraCalibration {
        timestamp,
        frame_id: camera.name.clone(),
        width: camera.width,
        height: camera.height,
        distortion_model: model.into(),
        d,
        k: vec![k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0],
        r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: vec![
            k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
        ],
    }
}

/// The indices of the points of each frame, in the cloud's order.
fn points_by_frame(points: &ExportCloud) -> BTreeMap<u32, Vec<usize>> {
    let mut by_frame: BTreeMap<u32, Vec<usize>> = BTreeMap::new();
    for (i, &frame) in points.frame.iter().enumerate() {
        by_frame.entry(frame).or_default().push(i);
    }
    by_frame
}

fn point_cloud(
    points: &ExportCloud,
    indices: &[usize],
    timestamp: Option<Timestamp>,
) -> PointCloud {
    let field = |name: &str, offset: u32, numeric: NumericType| PackedElementField {
        name: name.into(),
        offset,
        r#type: numeric as i32,
    };
    let mut data = Vec::with_capacity(indices.len() * POINT_STRIDE);
    for &i in indices {
        let p = points.cloud.positions[i];
        let confidence = points.cloud.confidence.as_ref().map_or(1.0, |c| c[i]);
        for v in [p.x as f32, p.y as f32, p.z as f32, confidence] {
            data.extend_from_slice(&v.to_le_bytes());
        }
        let [r, g, b] = points.cloud.rgb.as_ref().map_or([255; 3], |c| c[i]);
        data.extend_from_slice(&[r, g, b, 255]);
    }
    PointCloud {
        timestamp,
        frame_id: WORLD.into(),
        pose: Some(pose(&Rigid3::identity())),
        point_stride: POINT_STRIDE as u32,
        fields: vec![
            field("x", 0, NumericType::Float32),
            field("y", 4, NumericType::Float32),
            field("z", 8, NumericType::Float32),
            field("confidence", 12, NumericType::Float32),
            field("red", 16, NumericType::Uint8),
            field("green", 17, NumericType::Uint8),
            field("blue", 18, NumericType::Uint8),
            field("alpha", 19, NumericType::Uint8),
        ],
        data: Bytes::from(data),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{Distortion, Intrinsics, T_EGO_FROM_CAMERA_UNKNOWN};

    fn camera(distortion: Distortion) -> Camera {
        Camera {
            name: "FRONT".into(),
            width: 640,
            height: 480,
            intrinsics: Intrinsics {
                fx: 500.0,
                fy: 510.0,
                cx: 319.5,
                cy: 239.5,
            },
            distortion,
            T_ego_from_camera: T_EGO_FROM_CAMERA_UNKNOWN,
        }
    }

    #[test]
    fn calibrations_pad_opencv_coefficients_to_plumb_bob_or_rational_polynomial() {
        let none = camera_calibration(&camera(Distortion::none()), None);
        assert_eq!(none.distortion_model, "plumb_bob");
        assert_eq!(none.d, [0.0; 5]);
        assert_eq!(none.k[..3], [500.0, 0.0, 319.5]);
        assert_eq!(none.p[4..8], [0.0, 510.0, 239.5, 0.0]);
        let opencv = |coefficients: Vec<f64>| Distortion {
            model: DistortionModel::Opencv,
            coefficients,
        };
        let four = camera_calibration(&camera(opencv(vec![0.1, -0.2, 0.01, 0.02])), None);
        assert_eq!(four.distortion_model, "plumb_bob");
        assert_eq!(four.d, [0.1, -0.2, 0.01, 0.02, 0.0]);
        let six = camera_calibration(&camera(opencv(vec![0.1, -0.2, 0.01, 0.02, 0.3, 0.4])), None);
        assert_eq!(six.distortion_model, "rational_polynomial");
        assert_eq!(six.d, [0.1, -0.2, 0.01, 0.02, 0.3, 0.4, 0.0, 0.0]);
    }

    #[test]
    fn times_before_1970_or_beyond_32_bit_seconds_are_refused_naming_the_scene() {
        assert_eq!(log_time_ns("s", 1_500_000_000).unwrap(), 1_500_000_000);
        let t = log_time_ns("s", 1_700_000_000_123_456_789).unwrap();
        assert_eq!(
            (timestamp(t).sec(), timestamp(t).nsec()),
            (1_700_000_000, 123_456_789)
        );
        for bad in [-1, (1 << 32) * 1_000_000_000] {
            let message = log_time_ns("seg-7", bad).unwrap_err().to_string();
            assert!(
                message.contains("seg-7") && message.contains(&bad.to_string()),
                "{message}"
            );
        }
    }
}
