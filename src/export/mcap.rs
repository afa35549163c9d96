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
use std::sync::Arc;

use foxglove::bytes::Bytes;
use foxglove::messages::{
    CameraCalibration, CompressedImage, FrameTransform, PackedElementField, PointCloud, Pose,
    PosesInFrame, Quaternion, Timestamp, Vector3, packed_element_field::NumericType,
};
use foxglove::{Channel, Context, McapWriterHandle};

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

/// The MCAP file of `data`'s trajectory, images and points (already filtered), written as the
/// points come: [`McapStream::add`] takes them in frame order, and each frame is logged once
/// [`McapStream::log_through`] says no more of its points will come.
pub struct McapStream<'a, W: Write + Seek + Send + 'static> {
    data: &'a RunData,
    metric_from_gt: bool,
    writer: McapWriterHandle<W>,
    tf: Channel<FrameTransform>,
    map: Channel<PointCloud>,
    trajectory: Channel<PosesInFrame>,
    truth_trajectory: Option<Channel<PosesInFrame>>,
    /// Each camera of the run (reference first) with its channels and trajectory.
    cameras: Vec<CameraChannels<'a>>,
    /// The index in `data.reference` of the next frame to log.
    next: usize,
    /// The encoded `/map` points of the frames not logged yet.
    pending: BTreeMap<u32, Vec<u8>>,
    poses: Vec<Pose>,
    truth_poses: Vec<Pose>,
    /// Keeps the channels' context alive as long as the writer.
    _context: Arc<Context>,
}

struct CameraChannels<'a> {
    camera: &'a Camera,
    image: Channel<CompressedImage>,
    calibration: Channel<CameraCalibration>,
    trajectory: Vec<(u32, Rigid3)>,
}

fn cannot_write(e: foxglove::FoxgloveError) -> Error {
    Error::Failed(format!("MCAP: cannot write: {e}"))
}

impl<'a, W: Write + Seek + Send + 'static> McapStream<'a, W> {
    pub fn create(out: W, data: &'a RunData, metric_from_gt: bool) -> Result<Self> {
        let context = Context::new();
        let writer = context.mcap_writer().create(out).map_err(cannot_write)?;
        let channel = |topic: &str| context.channel_builder(topic);
        let truth = !data.scene.unknown.T_world_from_ego;
        let cameras = data
            .cameras
            .iter()
            .map(|&c| {
                let camera = &data.scene.cameras[c as usize];
                CameraChannels {
                    camera,
                    image: channel(&format!("/{}/image", camera.name)).build(),
                    calibration: channel(&format!("/{}/calibration", camera.name)).build(),
                    trajectory: data.camera_trajectory(c),
                }
            })
            .collect();
        Ok(McapStream {
            data,
            metric_from_gt,
            writer,
            tf: channel("/tf").build(),
            map: channel("/map").build(),
            trajectory: channel("/trajectory").build(),
            truth_trajectory: truth.then(|| channel("/ground_truth/trajectory").build()),
            cameras,
            next: 0,
            pending: BTreeMap::new(),
            poses: Vec::new(),
            truth_poses: Vec::new(),
            _context: context,
        })
    }

    /// Adds points, to be logged with their frames.
    pub fn add(&mut self, points: &ExportCloud) {
        for (i, &frame) in points.frame.iter().enumerate() {
            let data = self.pending.entry(frame).or_default();
            let p = points.cloud.positions[i];
            let confidence = points.cloud.confidence.as_ref().map_or(1.0, |c| c[i]);
            for v in [p.x as f32, p.y as f32, p.z as f32, confidence] {
                data.extend_from_slice(&v.to_le_bytes());
            }
            let [r, g, b] = points.cloud.rgb.as_ref().map_or([255; 3], |c| c[i]);
            data.extend_from_slice(&[r, g, b, 255]);
        }
    }

    /// Logs every frame of the trajectory up to `frame` (inclusive) not logged yet.
    pub fn log_through(&mut self, frame: u32) -> Result<()> {
        while let Some(&(index, _)) = self.data.reference.get(self.next)
            && index <= frame
        {
            self.log_frame()?;
        }
        Ok(())
    }

    /// Logs the remaining frames and closes the file.
    pub fn finish(mut self) -> Result<W> {
        while self.next < self.data.reference.len() {
            self.log_frame()?;
        }
        self.writer.close().map_err(cannot_write)
    }

    /// Logs frame `data.reference[next]`: its transforms, images, calibrations, points and the
    /// trajectories so far.
    fn log_frame(&mut self) -> Result<()> {
        let (data, k) = (self.data, self.next);
        self.next += 1;
        let frame_index = data.reference[k].0;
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
        let truth = self.truth_trajectory.is_some();
        let log_time = log_time_ns(&data.scene.source.id, frame.timestamp_ns)?;
        let stamp = Some(timestamp(log_time));
        for (c, channels) in self.cameras.iter().enumerate() {
            let camera = channels.camera;
            let (_, T_world_from_camera) = channels.trajectory[k];
            self.tf.log_with_time(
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
                self.tf.log_with_time(
                    &frame_transform(sample_stamp, GROUND_TRUTH, &child, &T_world_from_camera),
                    log_time,
                );
                if c == 0 {
                    self.truth_poses.push(pose(&T_world_from_camera));
                }
            }
            let path = data.scene_dir.join(&sample.image);
            let bytes = std::fs::read(&path).map_err(|e| Error::input(&path, e.to_string()))?;
            let format = match path.extension().and_then(|e| e.to_str()) {
                Some(e) if e.eq_ignore_ascii_case("png") => "png",
                _ => "jpeg",
            };
            channels.image.log_with_time(
                &CompressedImage {
                    timestamp: sample_stamp,
                    frame_id: camera.name.clone(),
                    data: Bytes::from(bytes),
                    format: format.into(),
                },
                log_time,
            );
            channels
                .calibration
                .log_with_time(&camera_calibration(camera, sample_stamp), log_time);
        }
        if truth && self.metric_from_gt {
            self.tf.log_with_time(
                &frame_transform(stamp, WORLD, GROUND_TRUTH, &Rigid3::identity()),
                log_time,
            );
        }
        // The points of frames before this one that the trajectory does not have are dropped
        // with this frame's.
        let later = self.pending.split_off(&(frame_index + 1));
        let mut done = std::mem::replace(&mut self.pending, later);
        let points = done.remove(&frame_index).unwrap_or_default();
        self.map
            .log_with_time(&point_cloud(points, stamp), log_time);
        self.poses.push(pose(&self.cameras[0].trajectory[k].1));
        self.trajectory.log_with_time(
            &PosesInFrame {
                timestamp: stamp,
                frame_id: WORLD.into(),
                poses: self.poses.clone(),
            },
            log_time,
        );
        if let Some(channel) = &self.truth_trajectory {
            channel.log_with_time(
                &PosesInFrame {
                    timestamp: stamp,
                    frame_id: GROUND_TRUTH.into(),
                    poses: self.truth_poses.clone(),
                },
                log_time,
            );
        }
        Ok(())
    }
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

/// A `/map` message of `data`, points encoded as [`McapStream::add`] encodes them.
fn point_cloud(data: Vec<u8>, timestamp: Option<Timestamp>) -> PointCloud {
    let field = |name: &str, offset: u32, numeric: NumericType| PackedElementField {
        name: name.into(),
        offset,
        r#type: numeric as i32,
    };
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
