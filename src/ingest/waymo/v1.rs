//! The Waymo v1 reader: a TFRecord of `Frame` protos, one record per 0.1 s, read in order. Every
//! record's framing and checksums are checked; only the kept frames (every `10 / hz`-th) are
//! decoded. The calibrations come from the first kept frame's context; range images are
//! zlib-compressed `MatrixFloat`s.

use std::collections::HashMap;
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::Path;

use indicatif::ProgressBar;
use prost::Message;

use super::proto;
use super::range_image::{self, Motion, TOP_LASER, laser_name};
use super::tfrecord::TfRecordReader;
use super::{
    CameraCalibration, Ingested, LaserCalibration, RangeImage, WaymoCamera, WaymoOptions,
    check_intrinsic, check_jpeg, frame_step, ns_from_micros, ns_from_seconds, rigid_from_row_major,
    scene_camera, write_lidar_sample, write_sample,
};
use crate::error::{Error, Result};
use crate::geom::Rigid3;
use crate::ingest::SceneOutput;
use crate::scene::{Camera, Frame};

/// Reads the TFRecord `path`, writing images and sweeps into `output`.
pub(crate) fn read(
    path: &Path,
    output: &SceneOutput,
    options: &WaymoOptions,
    progress: &ProgressBar,
) -> Result<Ingested> {
    let step = frame_step(options.hz)?;
    let file = File::open(path).map_err(|e| Error::input(path, format!("cannot open: {e}")))?;
    let size = file.metadata().map(|m| m.len()).unwrap_or(0);
    progress.set_length(size);
    let mut records = TfRecordReader::new(BufReader::with_capacity(1 << 20, file));
    let mut context: Option<Context> = None;
    let mut frames: Vec<Frame> = Vec::new();
    let mut record_index = 0usize;
    let mut previous_micros: Option<i64> = None;
    while let Some(record) = records.next_record().map_err(|e| Error::input(path, e))? {
        let at = |what: String| {
            Error::input(
                path,
                format!(
                    "record {record_index} (byte offset {}): {what}",
                    record.offset
                ),
            )
        };
        // Every record, kept or not: a repeated or reordered frame would shift which are kept.
        let micros = proto::FrameTime::decode(record.data.as_slice())
            .map_err(|e| at(format!("not a Waymo Frame proto: {e}")))?
            .timestamp_micros
            .ok_or_else(|| at("no timestamp_micros (expected the frame's time)".into()))?;
        if let Some(previous) = previous_micros
            && micros <= previous
        {
            return Err(at(format!(
                "timestamp_micros {micros} is not after the previous record's {previous} (a repeated or out-of-order frame; expected frames in time order)"
            )));
        }
        previous_micros = Some(micros);
        if record_index.is_multiple_of(step) {
            let frame = proto::Frame::decode(record.data.as_slice())
                .map_err(|e| at(format!("not a Waymo Frame proto: {e}")))?;
            let context: &Context = match &mut context {
                Some(context) => context,
                slot => slot.insert(Context::from_frame(&frame, options).map_err(&at)?),
            };
            let index = frames.len() as u32;
            let converted =
                convert_frame(&frame, index, context, output, options).map_err(|e| match e {
                    FrameError::Message(what) => at(what),
                    FrameError::Output(error) => error,
                })?;
            frames.push(converted);
        }
        record_index += 1;
        progress.set_position(records.offset());
    }
    let Some(context) = context else {
        return Err(Error::input(
            path,
            "holds no records (expected a TFRecord of Waymo Frame protos)",
        ));
    };
    if let Some(segment) = &options.segment
        && *segment != context.segment
    {
        return Err(Error::input(
            path,
            format!(
                "holds segment {:?} (expected --segment {segment:?})",
                context.segment
            ),
        ));
    }
    let lidar_motion_compensated =
        frames.iter().any(|f| f.lidar.is_some()) && context.lasers.contains_key(&TOP_LASER);
    Ok(Ingested {
        segment: context.segment,
        format: "v1",
        cameras: context.cameras,
        frames,
        notes: Vec::new(),
        lidar_motion_compensated,
    })
}

/// The segment's calibrations, from the first kept frame.
struct Context {
    segment: String,
    /// In the order of `options.cameras`.
    cameras: Vec<Camera>,
    lasers: HashMap<i64, LaserCalibration>,
}

impl Context {
    fn from_frame(
        frame: &proto::Frame,
        options: &WaymoOptions,
    ) -> std::result::Result<Self, String> {
        let context = frame
            .context
            .as_ref()
            .ok_or("no context (expected the segment's calibrations in every frame)")?;
        let segment = context.name.clone().unwrap_or_default();
        let mut cameras = Vec::new();
        for &camera in &options.cameras {
            let calibration = context
                .camera_calibrations
                .iter()
                .find(|c| c.name.map(i64::from) == Some(camera.id()))
                .ok_or_else(|| {
                    format!("context.camera_calibrations: no calibration of camera {camera} (expected one per camera)")
                })?;
            cameras.push(scene_camera(&camera_calibration(camera, calibration)?));
        }
        let mut lasers = HashMap::new();
        for (i, calibration) in context.laser_calibrations.iter().enumerate() {
            let laser = calibration.name.unwrap_or(0) as i64;
            let at = format!("context.laser_calibrations[{i}] ({})", laser_name(laser));
            let extrinsic = calibration
                .extrinsic
                .as_ref()
                .ok_or_else(|| format!("{at}.extrinsic: missing (expected LiDAR → vehicle)"))?;
            let T_vehicle_from_laser = rigid_from_row_major(&extrinsic.transform)
                .map_err(|e| format!("{at}.extrinsic: {e}"))?;
            lasers.insert(
                laser,
                LaserCalibration {
                    laser,
                    beam_inclinations_rad: (!calibration.beam_inclinations.is_empty())
                        .then(|| calibration.beam_inclinations.clone()),
                    beam_inclination_min_rad: calibration.beam_inclination_min.unwrap_or(0.0),
                    beam_inclination_max_rad: calibration.beam_inclination_max.unwrap_or(0.0),
                    T_vehicle_from_laser,
                },
            );
        }
        Ok(Self {
            segment,
            cameras,
            lasers,
        })
    }
}

fn camera_calibration(
    camera: WaymoCamera,
    calibration: &proto::CameraCalibration,
) -> std::result::Result<CameraCalibration, String> {
    let at = format!("context.camera_calibrations ({camera})");
    let intrinsic: [f64; 9] = calibration.intrinsic.as_slice().try_into().map_err(|_| {
        format!(
            "{at}.intrinsic: {} values (expected 9: f_u f_v c_u c_v k1 k2 p1 p2 k3)",
            calibration.intrinsic.len()
        )
    })?;
    check_intrinsic(&intrinsic).map_err(|e| format!("{at}.intrinsic: {e}"))?;
    let extrinsic = calibration
        .extrinsic
        .as_ref()
        .ok_or_else(|| format!("{at}.extrinsic: missing (expected camera → vehicle)"))?;
    let T_vehicle_from_camera =
        rigid_from_row_major(&extrinsic.transform).map_err(|e| format!("{at}.extrinsic: {e}"))?;
    let size = |value: Option<i32>, field: &str| {
        value
            .filter(|&v| v > 0)
            .map(|v| v as u32)
            .ok_or_else(|| format!("{at}.{field}: {value:?} (expected a positive image size)"))
    };
    Ok(CameraCalibration {
        camera,
        intrinsic,
        T_vehicle_from_camera,
        width: size(calibration.width, "width")?,
        height: size(calibration.height, "height")?,
    })
}

enum FrameError {
    /// What is wrong with the record.
    Message(String),
    /// Writing the scene failed.
    Output(Error),
}

impl From<String> for FrameError {
    fn from(message: String) -> Self {
        FrameError::Message(message)
    }
}

fn convert_frame(
    frame: &proto::Frame,
    index: u32,
    context: &Context,
    output: &SceneOutput,
    options: &WaymoOptions,
) -> std::result::Result<Frame, FrameError> {
    let timestamp_micros = frame
        .timestamp_micros
        .ok_or("timestamp_micros: missing (expected the frame time)".to_string())?;
    let timestamp_ns = ns_from_micros(timestamp_micros)?;
    let pose = frame
        .pose
        .as_ref()
        .ok_or("pose: missing (expected the vehicle pose)".to_string())?;
    let T_world_from_vehicle =
        rigid_from_row_major(&pose.transform).map_err(|e| format!("pose: {e}"))?;
    let mut samples = Vec::with_capacity(options.cameras.len());
    for &camera in &options.cameras {
        let image = frame
            .images
            .iter()
            .find(|i| i.name.map(i64::from) == Some(camera.id()))
            .ok_or_else(|| {
                format!("images: no image of camera {camera} (expected one per camera)")
            })?;
        let at = format!("images ({camera})");
        let jpeg = image
            .image
            .as_deref()
            .ok_or_else(|| format!("{at}.image: missing (expected JPEG bytes)"))?;
        check_jpeg(jpeg).map_err(|e| format!("{at}.image: {e}"))?;
        let T_image = match &image.pose {
            Some(pose) => {
                Some(rigid_from_row_major(&pose.transform).map_err(|e| format!("{at}.pose: {e}"))?)
            }
            None => None,
        };
        let image_ns = match image.pose_timestamp {
            Some(seconds) => {
                ns_from_seconds(seconds).map_err(|e| format!("{at}.pose_timestamp: {e}"))?
            }
            None => timestamp_ns,
        };
        samples.push(
            write_sample(output, index, camera, jpeg, image_ns, T_image)
                .map_err(FrameError::Output)?,
        );
    }
    let lidar = if options.lidar {
        let records = frame_points(frame, context, &T_world_from_vehicle)?;
        match records {
            Some(records) => Some(
                write_lidar_sample(output, index, &records, timestamp_ns, &T_world_from_vehicle)
                    .map_err(FrameError::Output)?,
            ),
            None => None,
        }
    } else {
        None
    };
    Ok(Frame {
        index,
        timestamp_ns,
        T_world_from_ego: T_world_from_vehicle.to_rows(),
        samples,
        lidar,
    })
}

/// The first-return points of all lasers, or `None` when the frame holds no range image at all.
fn frame_points(
    frame: &proto::Frame,
    context: &Context,
    T_world_from_vehicle: &Rigid3,
) -> std::result::Result<Option<Vec<f32>>, String> {
    let mut records = Vec::new();
    let mut any = false;
    for laser in &frame.lasers {
        let id = laser.name.unwrap_or(0) as i64;
        let at = format!("lasers ({})", laser_name(id));
        let Some(first) = &laser.ri_return1 else {
            continue;
        };
        let Some(compressed) = first
            .range_image_compressed
            .as_deref()
            .filter(|b| !b.is_empty())
        else {
            continue;
        };
        any = true;
        let calibration = context.lasers.get(&id).ok_or_else(|| {
            format!("{at}: no calibration of this laser in the context (expected one per laser)")
        })?;
        let range = matrix(compressed, 3)
            .map_err(|e| format!("{at}.ri_return1.range_image_compressed: {e}"))?;
        let pixel_pose = match first
            .range_image_pose_compressed
            .as_deref()
            .filter(|b| !b.is_empty() && id == TOP_LASER)
        {
            Some(bytes) => Some(
                matrix(bytes, 6)
                    .map_err(|e| format!("{at}.ri_return1.range_image_pose_compressed: {e}"))?,
            ),
            None => None,
        };
        let motion = pixel_pose.as_ref().map(|pixel_pose| Motion {
            pixel_pose,
            T_vehicle_from_world: T_world_from_vehicle.inverse(),
        });
        range_image::append_points(&range, calibration, motion.as_ref(), &mut records)
            .map_err(|e| format!("{at}.ri_return1: {e}"))?;
    }
    Ok(any.then_some(records))
}

/// A zlib-compressed serialized `MatrixFloat` with at least `min_channels` channels.
fn matrix(compressed: &[u8], min_channels: usize) -> std::result::Result<RangeImage, String> {
    let mut bytes = Vec::new();
    flate2::read::ZlibDecoder::new(compressed)
        .read_to_end(&mut bytes)
        .map_err(|e| format!("not zlib data: {e}"))?;
    let matrix = proto::MatrixFloat::decode(bytes.as_slice())
        .map_err(|e| format!("not a MatrixFloat proto: {e}"))?;
    let dims: Vec<i64> = matrix
        .shape
        .map(|s| s.dims.into_iter().map(i64::from).collect())
        .unwrap_or_default();
    RangeImage::new(matrix.data, &dims, min_channels)
}
