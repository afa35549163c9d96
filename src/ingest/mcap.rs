//! `talo ingest mcap`: a Foxglove or ROS 2 recording into a scene folder, and `--list` of what a
//! recording holds. Channels are read by schema name (chosen here, decoded into the types of
//! [`messages`]): compressed images (one camera per image topic), camera calibrations and TF
//! transforms, in Foxglove protobuf ([`foxglove`]) or ROS 2 CDR ([`cdr`]); every other channel is
//! skipped.
//!
//! Two passes over the file, streamed (memory follows the largest chunk, not the file): the first
//! reads every image's time, the calibrations and the TF tree ([`tf`]); frames are then chosen —
//! the reference camera (the first topic) at `--hz`, each other camera's image nearest in time
//! within `--tolerance-ms` (a frame lacking a camera is dropped) — and the second pass stores the
//! chosen images as they are (same bytes). Calibration comes from the `CameraInfo` /
//! `CameraCalibration` of the image's `frame_id` (or of the topic's namespace); camera mountings
//! and ego poses from the TF tree when it links the base frame to the cameras and a world frame
//! (`map`, `world` or `odom`) to the base. What is missing is marked in the manifest's `unknown`.
//! Times are the messages' own stamps (sensor time), or the log time when a stamp is 0.

mod cdr;
mod foxglove;
mod framing;
mod messages;
mod tf;

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::Path;

use indicatif::ProgressBar;
use rayon::prelude::*;

use self::messages::{CalibrationMessage, ImageMessage, TransformMessage};
use self::tf::TfTree;
use super::output::source;
use super::{Rate, SceneOutput};
use crate::error::{Error, Result};
use crate::geom::{Rigid3, Vec3, rotation_from_quat_xyzw};
use crate::scene::{
    self, Camera, CameraSample, Distortion, DistortionModel, Frame, Intrinsics, SCHEMA_VERSION,
    Scene, T_EGO_FROM_CAMERA_UNKNOWN, Unknown,
};

/// World frames looked for, in this order, when `--world-frame` is not given.
pub const WORLD_FRAMES: [&str; 3] = ["map", "world", "odom"];
/// Base (ego) frames looked for, in this order, when `--base-frame` is not given.
pub const BASE_FRAMES: [&str; 3] = ["base_link", "base_footprint", "base"];

/// How to ingest a recording. `Default`: every image topic at the paper's 2 Hz.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct McapOptions {
    /// Image topics, one camera each, the reference camera first; empty = every image topic, in
    /// name order.
    pub topics: Vec<String>,
    /// Rate of the frames (the reference camera's images kept).
    pub rate: Rate,
    /// Largest time difference between a frame's reference image and another camera's image, ms.
    pub tolerance_ms: f64,
    /// TF frame of the world; the first of [`WORLD_FRAMES`] in the tree if `None`.
    pub world_frame: Option<String>,
    /// TF frame of the ego vehicle; the first of [`BASE_FRAMES`] in the tree if `None`.
    pub base_frame: Option<String>,
}

impl Default for McapOptions {
    fn default() -> Self {
        Self {
            topics: Vec::new(),
            rate: Rate::Hz(2.0),
            tolerance_ms: 50.0,
            world_frame: None,
            base_frame: None,
        }
    }
}

/// One topic of a recording, as `--list` shows it.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct TopicListing {
    pub topic: String,
    /// Schema name, e.g. `sensor_msgs/msg/CompressedImage`; `None` for schemaless channels.
    pub schema: Option<String>,
    /// Schema encoding, e.g. `ros2msg`, `protobuf`.
    pub schema_encoding: Option<String>,
    /// Message encoding, e.g. `cdr`, `protobuf`, `json`.
    pub message_encoding: String,
    pub messages: u64,
    /// Log time of the first and last message, ns.
    pub first_log_time_ns: u64,
    pub last_log_time_ns: u64,
    /// Mean message rate over the topic's time span, Hz; `None` below two messages.
    pub rate_hz: Option<f64>,
    /// What `talo ingest mcap` reads from it (`image`, `calibration`, `transforms`); `None` =
    /// skipped.
    pub read_as: Option<&'static str>,
}

/// A written scene and what the ingest left out, for the caller to report.
#[derive(Clone, Debug)]
pub struct Ingested {
    pub scene: Scene,
    /// Remarks on what was dropped or not found (frames without every camera, missing poses).
    pub notes: Vec<String>,
}

// Which channels talo reads, chosen by schema name and message encoding, and their decoders.
// Every other channel is skipped.

/// What a channel carries, for talo.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    Image,
    Calibration,
    Transforms,
}

impl Kind {
    pub fn name(self) -> &'static str {
        match self {
            Kind::Image => "image",
            Kind::Calibration => "calibration",
            Kind::Transforms => "transforms",
        }
    }
}

/// The schema family a channel's messages are decoded with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Codec {
    /// Foxglove schemas in protobuf (`foxglove.*`).
    FoxgloveProtobuf,
    /// ROS 2 messages in CDR.
    Ros2Cdr,
}

/// Every (schema name, message encoding) talo reads.
const KNOWN: [(&str, &str, Kind, Codec); 7] = [
    (
        "foxglove.CompressedImage",
        "protobuf",
        Kind::Image,
        Codec::FoxgloveProtobuf,
    ),
    (
        "sensor_msgs/msg/CompressedImage",
        "cdr",
        Kind::Image,
        Codec::Ros2Cdr,
    ),
    (
        "foxglove.CameraCalibration",
        "protobuf",
        Kind::Calibration,
        Codec::FoxgloveProtobuf,
    ),
    (
        "sensor_msgs/msg/CameraInfo",
        "cdr",
        Kind::Calibration,
        Codec::Ros2Cdr,
    ),
    (
        "foxglove.FrameTransform",
        "protobuf",
        Kind::Transforms,
        Codec::FoxgloveProtobuf,
    ),
    (
        "foxglove.FrameTransforms",
        "protobuf",
        Kind::Transforms,
        Codec::FoxgloveProtobuf,
    ),
    (
        "tf2_msgs/msg/TFMessage",
        "cdr",
        Kind::Transforms,
        Codec::Ros2Cdr,
    ),
];

/// What talo reads from a channel with this schema and message encoding, if anything.
fn classify(schema_name: Option<&str>, message_encoding: &str) -> Option<(Kind, Codec)> {
    let schema_name = schema_name?;
    KNOWN
        .iter()
        .find(|(name, encoding, _, _)| *name == schema_name && *encoding == message_encoding)
        .map(|&(_, _, kind, codec)| (kind, codec))
}

/// The image schemas talo reads, for error messages.
fn image_schemas() -> String {
    KNOWN
        .iter()
        .filter(|(_, _, kind, _)| *kind == Kind::Image)
        .map(|(name, encoding, _, _)| format!("{name} ({encoding})"))
        .collect::<Vec<_>>()
        .join(" or ")
}

fn decode_image(codec: Codec, payload: &[u8]) -> std::result::Result<ImageMessage<'_>, String> {
    match codec {
        Codec::FoxgloveProtobuf => foxglove::compressed_image(payload),
        Codec::Ros2Cdr => cdr::compressed_image(payload),
    }
}

/// An image message without its pixels (cheaper: the data is skipped where the encoding allows).
fn decode_image_header(
    codec: Codec,
    payload: &[u8],
) -> std::result::Result<ImageMessage<'_>, String> {
    match codec {
        Codec::FoxgloveProtobuf => foxglove::compressed_image_header(payload),
        Codec::Ros2Cdr => cdr::compressed_image(payload),
    }
}

fn decode_calibration(
    codec: Codec,
    payload: &[u8],
) -> std::result::Result<CalibrationMessage, String> {
    match codec {
        Codec::FoxgloveProtobuf => foxglove::camera_calibration(payload),
        Codec::Ros2Cdr => cdr::camera_info(payload),
    }
}

fn decode_transforms(
    codec: Codec,
    schema_name: &str,
    payload: &[u8],
) -> std::result::Result<Vec<TransformMessage>, String> {
    match codec {
        Codec::FoxgloveProtobuf if schema_name == "foxglove.FrameTransform" => {
            foxglove::frame_transform(payload).map(|t| vec![t])
        }
        Codec::FoxgloveProtobuf => foxglove::frame_transforms(payload),
        Codec::Ros2Cdr => cdr::tf_message(payload),
    }
}

/// Decodes one message payload as `talo ingest mcap` does for a channel with this schema name and
/// message encoding: `None` when talo skips such channels, else whether the payload decoded (the
/// error says why not). For the fuzz targets (`fuzz/`); the decoders themselves stay private.
pub fn decode_message(
    schema_name: &str,
    message_encoding: &str,
    payload: &[u8],
) -> Option<std::result::Result<(), String>> {
    let (kind, codec) = classify(Some(schema_name), message_encoding)?;
    Some(match kind {
        Kind::Image => decode_image_header(codec, payload)
            .and_then(|_| decode_image(codec, payload))
            .map(|_| ()),
        Kind::Calibration => decode_calibration(codec, payload).map(|_| ()),
        Kind::Transforms => decode_transforms(codec, schema_name, payload).map(|_| ()),
    })
}

/// The topics of the recording at `path`, in name order. `progress` counts bytes read.
pub fn list(path: &Path, progress: &ProgressBar) -> Result<Vec<TopicListing>> {
    let mut topics: BTreeMap<String, TopicListing> = BTreeMap::new();
    for_each_message(path, progress, |_, message| {
        let channel = &message.channel;
        let entry = topics.entry(channel.topic.clone()).or_insert_with(|| {
            let schema = channel.schema.as_ref();
            TopicListing {
                topic: channel.topic.clone(),
                schema: schema.map(|s| s.name.clone()),
                schema_encoding: schema.map(|s| s.encoding.clone()),
                message_encoding: channel.message_encoding.clone(),
                messages: 0,
                first_log_time_ns: message.log_time,
                last_log_time_ns: message.log_time,
                rate_hz: None,
                read_as: classify(schema.map(|s| s.name.as_str()), &channel.message_encoding)
                    .map(|(kind, _)| kind.name()),
            }
        });
        entry.messages += 1;
        entry.first_log_time_ns = entry.first_log_time_ns.min(message.log_time);
        entry.last_log_time_ns = entry.last_log_time_ns.max(message.log_time);
        Ok(())
    })?;
    Ok(topics
        .into_values()
        .map(|mut t| {
            let span_s = (t.last_log_time_ns - t.first_log_time_ns) as f64 * 1e-9;
            t.rate_hz = (t.messages >= 2 && span_s > 0.0).then(|| (t.messages - 1) as f64 / span_s);
            t
        })
        .collect())
}

/// One image of a camera topic, found in the first pass.
#[derive(Clone, Copy)]
struct ImageRef {
    timestamp_ns: i64,
    /// Position of the message in the file.
    ordinal: u64,
}

/// A camera: an image topic and what the first pass found of it.
struct CameraTopic {
    topic: String,
    codec: Codec,
    frame_id: String,
    images: Vec<ImageRef>,
}

/// What the first pass gathers.
#[derive(Default)]
struct Gathered {
    cameras: HashMap<String, CameraTopic>,
    /// The first calibration of each calibration topic.
    calibrations: BTreeMap<String, CalibrationMessage>,
    tf: TfTree,
    /// Every topic seen, with its schema name, for error messages.
    topics: BTreeMap<String, (Option<String>, Option<Kind>)>,
}

/// Ingests the recording at `path` into the scene folder `scene_dir`. `progress` counts bytes in
/// the first pass and stored images in the second.
pub fn ingest(
    path: &Path,
    scene_dir: &Path,
    options: &McapOptions,
    progress: &ProgressBar,
) -> Result<Ingested> {
    if !(options.tolerance_ms.is_finite() && options.tolerance_ms >= 0.0) {
        return Err(Error::Input(format!(
            "talo ingest mcap: --tolerance-ms {} (expected milliseconds ≥ 0)",
            options.tolerance_ms
        )));
    }
    if let Some(k) = options.topics.iter().position(|t| t.trim().is_empty()) {
        return Err(Error::Input(format!(
            "talo ingest mcap: --topics item {} is empty (expected image topic names separated by commas)",
            k + 1
        )));
    }
    if let Some((k, topic)) = options
        .topics
        .iter()
        .enumerate()
        .find(|(k, topic)| options.topics[..*k].contains(topic))
    {
        return Err(Error::Input(format!(
            "talo ingest mcap: --topics names {topic} twice (items {} and {}; expected each image topic once, one camera each)",
            options.topics.iter().position(|t| t == topic).unwrap_or(0) + 1,
            k + 1
        )));
    }
    let output = SceneOutput::create(scene_dir)?;
    let gathered = gather(path, options, progress)?;
    let cameras = camera_topics(path, options, gathered.cameras, &gathered.topics)?;
    let names = camera_names(&cameras);
    let tolerance_ns = (options.tolerance_ms * 1e6).round() as i64;
    let mut notes = Vec::new();

    let (world, base) = pose_frames(path, options, &gathered.tf)?;
    let chosen = synchronise(&cameras, options.rate, tolerance_ns);
    if chosen.dropped > 0 {
        notes.push(format!(
            "{} frames dropped: not every camera had an image within {} ms of the reference image",
            chosen.dropped, options.tolerance_ms
        ));
    }
    let pose_at = |t: i64| match (&world, &base) {
        (Some(world), Some(base)) => gathered.tf.lookup(world, base, t, tolerance_ns),
        _ => None,
    };
    let posed = |images: &Vec<ImageRef>| {
        images
            .iter()
            .all(|image| pose_at(image.timestamp_ns).is_some())
    };
    // Poses are known when the chain exists at some frame; frames outside it are then dropped.
    let poses_known = chosen.frames.iter().any(&posed);
    let mut frames_images = Vec::new();
    let mut without_pose = 0;
    for images in chosen.frames {
        if poses_known && !posed(&images) {
            without_pose += 1;
        } else {
            frames_images.push(images);
        }
    }
    if without_pose > 0 {
        notes.push(format!(
            "{without_pose} frames dropped: the TF tree gives no {} → {} transform at their time",
            world.as_deref().unwrap_or_default(),
            base.as_deref().unwrap_or_default()
        ));
    }
    if frames_images.is_empty() {
        return Err(Error::input(
            path,
            format!(
                "no frame has an image of every camera ({}) within {} ms{} (expected synchronised image topics)",
                cameras
                    .iter()
                    .map(|c| c.topic.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
                options.tolerance_ms,
                if without_pose > 0 {
                    " and an ego pose"
                } else {
                    ""
                }
            ),
        ));
    }

    // Second pass: store the chosen images as they are.
    let mut wanted: HashMap<u64, (usize, usize)> = HashMap::new();
    for (f, images) in frames_images.iter().enumerate() {
        for (c, image) in images.iter().enumerate() {
            wanted.insert(image.ordinal, (f, c));
        }
    }
    progress.set_length(wanted.len() as u64);
    progress.set_position(0);
    let stored = store_images(path, &cameras, &names, &wanted, &output, progress)?;

    let first_time_ns = frames_images[0][0].timestamp_ns;
    let mut unknown = Unknown {
        T_world_from_ego: !poses_known,
        ..Unknown::default()
    };
    let mut scene_cameras = Vec::with_capacity(cameras.len());
    for (c, camera) in cameras.iter().enumerate() {
        let (width, height) = stored.sizes[c];
        let calibration = find_calibration(camera, &gathered.calibrations);
        let (intrinsics, distortion) = match calibration {
            Some((topic, calibration)) => {
                camera_model(path, topic, calibration, &camera.topic, (width, height))?
            }
            None => None,
        }
        .unwrap_or_else(|| {
            unknown.intrinsics.push(names[c].clone());
            (Intrinsics::prior(width, height), Distortion::none())
        });
        let T_ego_from_camera = base
            .as_ref()
            .and_then(|base| {
                gathered
                    .tf
                    .lookup(base, &camera.frame_id, first_time_ns, tolerance_ns)
            })
            .map(|T| T.to_rows())
            .unwrap_or_else(|| {
                unknown.T_ego_from_camera.push(names[c].clone());
                T_EGO_FROM_CAMERA_UNKNOWN
            });
        scene_cameras.push(Camera {
            name: names[c].clone(),
            width,
            height,
            intrinsics,
            distortion,
            T_ego_from_camera,
        });
    }
    if !poses_known {
        notes.push(format!(
            "ego poses unknown: the TF tree has no {} → {} chain",
            world.as_deref().unwrap_or("world/map/odom"),
            base.as_deref().unwrap_or("base_link")
        ));
    }

    let frames = frames_images
        .iter()
        .enumerate()
        .map(|(f, images)| {
            let timestamp_ns = images[0].timestamp_ns;
            let T_world_from_ego = pose_at(timestamp_ns).unwrap_or_else(Rigid3::identity);
            let samples = images
                .iter()
                .enumerate()
                .map(|(c, image)| CameraSample {
                    camera: names[c].clone(),
                    timestamp_ns: image.timestamp_ns,
                    image: stored.paths[f][c].clone(),
                    T_world_from_ego: (poses_known && image.timestamp_ns != timestamp_ns)
                        .then(|| pose_at(image.timestamp_ns).map(|T| T.to_rows()))
                        .flatten(),
                    depth: None,
                })
                .collect();
            Frame {
                index: f as u32,
                timestamp_ns,
                T_world_from_ego: T_world_from_ego.to_rows(),
                samples,
                lidar: None,
            }
        })
        .collect();
    let scene = Scene {
        schema_version: SCHEMA_VERSION,
        source: source(
            "mcap",
            &path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
            serde_json::to_value(options).map_err(|e| Error::Failed(e.to_string()))?,
        ),
        cameras: scene_cameras,
        frames,
        unknown,
    };
    output.finish(&scene)?;
    Ok(Ingested { scene, notes })
}

/// Counts the bytes a reader hands out, for the progress bar.
struct Counted<'a, R> {
    inner: R,
    progress: &'a ProgressBar,
}

impl<R: Read> Read for Counted<'_, R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.progress.inc(n as u64);
        Ok(n)
    }
}

/// Streams every message of the file through `visit(ordinal, message)`; a file that cannot be
/// read to its end (truncated, corrupt, not MCAP) is an input error naming it.
fn for_each_message(
    path: &Path,
    progress: &ProgressBar,
    mut visit: impl FnMut(u64, &mcap::Message<'static>) -> Result<()>,
) -> Result<u64> {
    let record_length_limit = framing::record_length_limit(path)?;
    let file = File::open(path).map_err(|e| Error::input(path, format!("cannot open: {e}")))?;
    if let Ok(meta) = file.metadata() {
        progress.set_length(meta.len());
    }
    let reader = BufReader::with_capacity(
        1 << 20,
        Counted {
            inner: file,
            progress,
        },
    );
    let mut ordinal = 0;
    let options =
        mcap::sans_io::LinearReaderOptions::default().with_record_length_limit(record_length_limit);
    for message in mcap::io::MessageReader::new_with_options(reader, options) {
        let message = message.map_err(|e| {
            Error::input(
                path,
                format!(
                    "not a readable MCAP file after {ordinal} messages: {e} (expected a complete MCAP file; `mcap recover` can repair a truncated one{})",
                    if e.to_string().to_ascii_lowercase().contains("compression") {
                        "; talo reads uncompressed and zstd chunks, `mcap compress` converts lz4 ones"
                    } else {
                        ""
                    }
                ),
            )
        })?;
        visit(ordinal, &message)?;
        ordinal += 1;
    }
    Ok(ordinal)
}

/// The time of a message: its own stamp, or its log time when the stamp is 0.
fn message_time_ns(path: &Path, stamp_ns: i64, message: &mcap::Message) -> Result<i64> {
    if stamp_ns != 0 {
        return Ok(stamp_ns);
    }
    i64::try_from(message.log_time).map_err(|_| {
        Error::input(
            path,
            format!(
                "topic {}: log time {} ns is out of range (expected below 2^63)",
                message.channel.topic, message.log_time
            ),
        )
    })
}

fn bad_message(path: &Path, message: &mcap::Message, schema: &str, why: String) -> Error {
    Error::input(
        path,
        format!(
            "topic {} (message at log time {} ns): not a valid {schema}: {why}",
            message.channel.topic, message.log_time
        ),
    )
}

/// The first pass: image times, calibrations, the TF tree.
fn gather(path: &Path, options: &McapOptions, progress: &ProgressBar) -> Result<Gathered> {
    let mut gathered = Gathered::default();
    for_each_message(path, progress, |ordinal, message| {
        let channel = &message.channel;
        let schema_name = channel.schema.as_ref().map(|s| s.name.as_str());
        let class = classify(schema_name, &channel.message_encoding);
        gathered
            .topics
            .entry(channel.topic.clone())
            .or_insert_with(|| (schema_name.map(String::from), class.map(|(k, _)| k)));
        let requested = options.topics.iter().any(|t| *t == channel.topic);
        let schema_name = schema_name.unwrap_or("(no schema)");
        match class {
            Some((Kind::Image, codec)) if requested || options.topics.is_empty() => {
                let header = decode_image_header(codec, &message.data)
                    .map_err(|why| bad_message(path, message, schema_name, why))?;
                let timestamp_ns = message_time_ns(path, header.stamp_ns, message)?;
                let camera = gathered
                    .cameras
                    .entry(channel.topic.clone())
                    .or_insert_with(|| CameraTopic {
                        topic: channel.topic.clone(),
                        codec,
                        frame_id: header.frame_id.clone(),
                        images: Vec::new(),
                    });
                camera.images.push(ImageRef {
                    timestamp_ns,
                    ordinal,
                });
            }
            _ if requested => {
                return Err(Error::input(
                    path,
                    format!(
                        "topic {} has schema {schema_name} with {} messages, which talo does not read as images (expected {})",
                        channel.topic,
                        channel.message_encoding,
                        image_schemas()
                    ),
                ));
            }
            Some((Kind::Calibration, codec))
                if !gathered.calibrations.contains_key(&channel.topic) =>
            {
                let calibration = decode_calibration(codec, &message.data)
                    .map_err(|why| bad_message(path, message, schema_name, why))?;
                gathered
                    .calibrations
                    .insert(channel.topic.clone(), calibration);
            }
            Some((Kind::Transforms, codec)) => {
                let fixed = channel.topic.ends_with("tf_static");
                let transforms = decode_transforms(codec, schema_name, &message.data)
                    .map_err(|why| bad_message(path, message, schema_name, why))?;
                for t in transforms {
                    let time_ns = message_time_ns(path, t.stamp_ns, message)?;
                    let T_parent_from_child =
                        rigid(&t.translation, &t.rotation_xyzw).map_err(|why| {
                            bad_message(
                                path,
                                message,
                                schema_name,
                                format!("transform {} → {}: {why}", t.parent, t.child),
                            )
                        })?;
                    gathered
                        .tf
                        .add(&t.parent, &t.child, time_ns, T_parent_from_child, fixed);
                }
            }
            // Not asked for, or not read by talo: skipped.
            _ => {}
        }
        Ok(())
    })?;
    gathered.tf.finish();
    Ok(gathered)
}

fn rigid(translation: &[f64; 3], rotation_xyzw: &[f64; 4]) -> std::result::Result<Rigid3, String> {
    let norm = rotation_xyzw.iter().map(|v| v * v).sum::<f64>().sqrt();
    if !(norm.is_finite() && norm > 1e-9 && translation.iter().all(|v| v.is_finite())) {
        return Err(format!(
            "translation {translation:?}, rotation x y z w {rotation_xyzw:?} (expected finite values and a non-zero quaternion)"
        ));
    }
    Ok(Rigid3::new(
        rotation_from_quat_xyzw(*rotation_xyzw),
        Vec3::from(*translation),
    ))
}

/// The cameras in order: the requested topics, or every image topic by name; each with its
/// images in time order (one per time).
fn camera_topics(
    path: &Path,
    options: &McapOptions,
    mut found: HashMap<String, CameraTopic>,
    topics: &BTreeMap<String, (Option<String>, Option<Kind>)>,
) -> Result<Vec<CameraTopic>> {
    let image_topics = || {
        let listed: Vec<&str> = topics
            .iter()
            .filter(|(_, (_, kind))| *kind == Some(Kind::Image))
            .map(|(topic, _)| topic.as_str())
            .collect();
        if listed.is_empty() {
            format!(
                "it has none; its topics: {}",
                topics
                    .iter()
                    .map(|(t, (schema, _))| format!(
                        "{t} ({})",
                        schema.as_deref().unwrap_or("no schema")
                    ))
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        } else {
            format!("its image topics: {}", listed.join(", "))
        }
    };
    let order: Vec<String> = if options.topics.is_empty() {
        let mut all: Vec<String> = found.keys().cloned().collect();
        all.sort();
        if all.is_empty() {
            return Err(Error::input(
                path,
                format!(
                    "no image topics (expected a topic of {}; {})",
                    image_schemas(),
                    image_topics()
                ),
            ));
        }
        all
    } else {
        options.topics.clone()
    };
    let mut cameras = Vec::with_capacity(order.len());
    for topic in &order {
        let mut camera = found.remove(topic).ok_or_else(|| {
            Error::input(
                path,
                format!(
                    "no messages on topic {topic} (expected an image topic of the recording; {})",
                    image_topics()
                ),
            )
        })?;
        camera.images.sort_by_key(|i| (i.timestamp_ns, i.ordinal));
        camera.images.dedup_by_key(|i| i.timestamp_ns);
        cameras.push(camera);
    }
    Ok(cameras)
}

/// Camera names from the topics: the topic's namespace, its image leaf and transport left off
/// (`/cam_front/image` → `cam_front`, `/CAM_FRONT/image_rect_compressed` → `CAM_FRONT`,
/// `/camera/left/image_raw/compressed` → `camera_left`), the segments joined by `_` (letters,
/// digits, `_`, `.`, `-`), the whole topic where nothing else is left (`/image` → `image`), made
/// unique.
fn camera_names(cameras: &[CameraTopic]) -> Vec<String> {
    let mut names: Vec<String> = Vec::with_capacity(cameras.len());
    for camera in cameras {
        let mut segments: Vec<&str> = camera.topic.split('/').filter(|s| !s.is_empty()).collect();
        if segments.len() > 1 && segments.last().is_some_and(|s| TRANSPORTS.contains(s)) {
            segments.pop();
        }
        if segments.len() > 1 && segments.last().is_some_and(|s| s.starts_with("image")) {
            segments.pop();
        }
        let base: String = segments
            .join("_")
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || matches!(c, '_' | '.' | '-') {
                    c
                } else {
                    '_'
                }
            })
            .collect();
        let base = if crate::scene::bad_camera_name(&base).is_some() {
            "camera".to_string()
        } else {
            base
        };
        let mut name = base.clone();
        let mut k = 2;
        while names.contains(&name) {
            name = format!("{base}_{k}");
            k += 1;
        }
        names.push(name);
    }
    names
}

/// The last topic segments of ROS image transports, left off a camera's name.
const TRANSPORTS: [&str; 4] = ["compressed", "compressedDepth", "theora", "zstd"];

/// The world and base frames of the TF tree: as given (which must exist), or the first found of
/// [`WORLD_FRAMES`] and [`BASE_FRAMES`].
fn pose_frames(
    path: &Path,
    options: &McapOptions,
    tf: &TfTree,
) -> Result<(Option<String>, Option<String>)> {
    let pick = |given: &Option<String>,
                candidates: &[&str],
                option: &str|
     -> Result<Option<String>> {
        match given {
            Some(frame) if tf.has_frame(frame) => Ok(Some(frame.clone())),
            Some(frame) => Err(Error::input(
                path,
                format!(
                    "{option} {frame}: no such frame in the TF tree (expected a frame of its transforms)"
                ),
            )),
            None => Ok(candidates
                .iter()
                .find(|f| tf.has_frame(f))
                .map(|f| f.to_string())),
        }
    };
    Ok((
        pick(&options.world_frame, &WORLD_FRAMES, "--world-frame")?,
        pick(&options.base_frame, &BASE_FRAMES, "--base-frame")?,
    ))
}

struct Chosen {
    /// Per frame, one image per camera (the reference first).
    frames: Vec<Vec<ImageRef>>,
    /// Reference images kept at the rate but left out for want of another camera's image.
    dropped: usize,
}

/// Frames: the reference camera's images at the rate, each with every other camera's image
/// nearest in time within the tolerance (and later than that camera's image of the frame before).
fn synchronise(cameras: &[CameraTopic], rate: Rate, tolerance_ns: i64) -> Chosen {
    let reference = &cameras[0].images;
    let times: Vec<i64> = reference.iter().map(|i| i.timestamp_ns).collect();
    let mut last_used: Vec<Option<usize>> = vec![None; cameras.len()];
    let mut chosen = Chosen {
        frames: Vec::new(),
        dropped: 0,
    };
    for r in rate.select(&times) {
        let t = reference[r].timestamp_ns;
        let mut images = vec![reference[r]];
        let mut picks = Vec::with_capacity(cameras.len());
        for (c, camera) in cameras.iter().enumerate().skip(1) {
            let nearest = nearest(&camera.images, t)
                .filter(|&i| (camera.images[i].timestamp_ns - t).abs() <= tolerance_ns)
                .filter(|&i| last_used[c].is_none_or(|last| i > last));
            match nearest {
                Some(i) => {
                    images.push(camera.images[i]);
                    picks.push((c, i));
                }
                None => break,
            }
        }
        if images.len() == cameras.len() {
            for (c, i) in picks {
                last_used[c] = Some(i);
            }
            chosen.frames.push(images);
        } else {
            chosen.dropped += 1;
        }
    }
    chosen
}

/// The image nearest in time to `t` (the earlier of two equally near).
fn nearest(images: &[ImageRef], t: i64) -> Option<usize> {
    let after = images.partition_point(|i| i.timestamp_ns < t);
    let candidates = [
        after.checked_sub(1),
        (after < images.len()).then_some(after),
    ];
    candidates
        .into_iter()
        .flatten()
        .min_by_key(|&i| (images[i].timestamp_ns - t).abs())
}

struct Stored {
    /// Per frame and camera, the image's path in the scene.
    paths: Vec<Vec<String>>,
    /// Per camera, the image size.
    sizes: Vec<(u32, u32)>,
}

/// The second pass: decodes each wanted image (so an unreadable one fails here, naming its
/// message), checks a camera's images share one size, and writes the bytes as they are.
fn store_images(
    path: &Path,
    cameras: &[CameraTopic],
    names: &[String],
    wanted: &HashMap<u64, (usize, usize)>,
    output: &SceneOutput,
    progress: &ProgressBar,
) -> Result<Stored> {
    let frame_count = wanted.values().map(|&(f, _)| f + 1).max().unwrap_or(0);
    let mut stored = Stored {
        paths: vec![vec![String::new(); cameras.len()]; frame_count],
        sizes: vec![(0, 0); cameras.len()],
    };
    let silent = ProgressBar::hidden();
    let mut batch: Vec<(usize, usize, mcap::Message<'static>)> = Vec::new();
    let flush = |batch: &mut Vec<(usize, usize, mcap::Message<'static>)>,
                 stored: &mut Stored|
     -> Result<()> {
        let written = batch
            .par_iter()
            .map(|(f, c, message)| {
                let (relative, size) =
                    store_image(path, &cameras[*c], &names[*c], *f, message, output)?;
                progress.inc(1);
                Ok((*f, *c, relative, size, message.log_time))
            })
            .collect::<Result<Vec<_>>>()?;
        for (f, c, relative, size, log_time) in written {
            let first = &mut stored.sizes[c];
            if *first == (0, 0) {
                *first = size;
            } else if *first != size {
                return Err(Error::input(
                    path,
                    format!(
                        "topic {} (message at log time {log_time} ns): image is {}×{} (expected {}×{} as the topic's other images; a camera's images share one size)",
                        cameras[c].topic, size.0, size.1, first.0, first.1
                    ),
                ));
            }
            stored.paths[f][c] = relative;
        }
        batch.clear();
        Ok(())
    };
    for_each_message(path, &silent, |ordinal, message| {
        if let Some(&(f, c)) = wanted.get(&ordinal) {
            batch.push((f, c, message.clone()));
            if batch.len() >= 32 {
                flush(&mut batch, &mut stored)?;
            }
        }
        Ok(())
    })?;
    flush(&mut batch, &mut stored)?;
    Ok(stored)
}

/// Decodes one image message, checks the image, writes `images/<camera>/<frame:06>.<jpg|png>`.
fn store_image(
    path: &Path,
    camera: &CameraTopic,
    name: &str,
    frame: usize,
    message: &mcap::Message,
    output: &SceneOutput,
) -> Result<(String, (u32, u32))> {
    let schema_name = message
        .channel
        .schema
        .as_ref()
        .map_or("(no schema)", |s| s.name.as_str());
    let image = decode_image(camera.codec, &message.data)
        .map_err(|why| bad_message(path, message, schema_name, why))?;
    let unreadable = |why: String| {
        Error::input(
            path,
            format!(
                "topic {} (message at log time {} ns, format {:?}): not a readable image: {why} (expected JPEG or PNG data)",
                camera.topic, message.log_time, image.format
            ),
        )
    };
    let format = image::guess_format(&image.data).map_err(|e| unreadable(e.to_string()))?;
    let extension = match format {
        image::ImageFormat::Jpeg => "jpg",
        image::ImageFormat::Png => "png",
        other => return Err(unreadable(format!("{other:?} data"))),
    };
    let decoded = image::load_from_memory_with_format(&image.data, format)
        .map_err(|e| unreadable(e.to_string()))?;
    let relative = scene::image_path(name, frame as u32, extension);
    output.write_bytes(&relative, &image.data)?;
    Ok((relative, (decoded.width(), decoded.height())))
}

/// The calibration of a camera: the calibration topic whose `frame_id` is the image's, else the
/// one whose namespace holds the image topic (`/cam/camera_info` for `/cam/image/compressed`).
fn find_calibration<'a>(
    camera: &CameraTopic,
    calibrations: &'a BTreeMap<String, CalibrationMessage>,
) -> Option<(&'a str, &'a CalibrationMessage)> {
    let by_frame = calibrations
        .iter()
        .find(|(_, c)| !camera.frame_id.is_empty() && c.frame_id == camera.frame_id);
    let by_namespace = || {
        calibrations
            .iter()
            .filter_map(|(topic, c)| {
                let namespace = &topic[..topic.rfind('/')?];
                (!namespace.is_empty() && camera.topic.starts_with(&format!("{namespace}/")))
                    .then_some((namespace.len(), topic, c))
            })
            .max_by_key(|&(length, _, _)| length)
            .map(|(_, topic, c)| (topic, c))
    };
    by_frame
        .or_else(by_namespace)
        .map(|(topic, c)| (topic.as_str(), c))
}

/// Intrinsics and distortion from a calibration, or `None` when it is uncalibrated (`K[0] = 0`).
fn camera_model(
    path: &Path,
    calibration_topic: &str,
    calibration: &CalibrationMessage,
    image_topic: &str,
    image_size: (u32, u32),
) -> Result<Option<(Intrinsics, Distortion)>> {
    let bad = |why: String| {
        Error::input(
            path,
            format!("topic {calibration_topic} (calibration of {image_topic}): {why}"),
        )
    };
    let k = &calibration.k;
    if k.len() != 9 {
        return Err(bad(format!("K has {} values (expected 9)", k.len())));
    }
    if k[0] == 0.0 {
        return Ok(None);
    }
    let intrinsics = Intrinsics {
        fx: k[0],
        fy: k[4],
        cx: k[2],
        cy: k[5],
    };
    let finite = k.iter().chain(&calibration.d).all(|v| v.is_finite());
    if !finite || !intrinsics.is_valid() {
        return Err(bad(format!(
            "K = {k:?} (expected finite values and positive focal lengths)"
        )));
    }
    let (width, height) = (calibration.width, calibration.height);
    if (width, height) != (0, 0) && (width, height) != image_size {
        return Err(bad(format!(
            "calibrated for {width}×{height} images but the images are {}×{} (expected the calibration of these images)",
            image_size.0, image_size.1
        )));
    }
    let d = &calibration.d;
    let distortion = if d.iter().all(|&v| v == 0.0) {
        Distortion::none()
    } else {
        match calibration.distortion_model.as_str() {
            "plumb_bob" | "rational_polynomial" | "" if (4..=8).contains(&d.len()) => Distortion {
                model: DistortionModel::Opencv,
                coefficients: d.clone(),
            },
            model => {
                return Err(bad(format!(
                    "distortion model {model:?} with {} coefficients (expected plumb_bob or rational_polynomial, 4 to 8 coefficients)",
                    d.len()
                )));
            }
        }
    };
    Ok(Some((intrinsics, distortion)))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera(topic: &str, times: &[i64]) -> CameraTopic {
        CameraTopic {
            topic: topic.into(),
            codec: Codec::Ros2Cdr,
            frame_id: String::new(),
            images: times
                .iter()
                .enumerate()
                .map(|(i, &t)| ImageRef {
                    timestamp_ns: t,
                    ordinal: i as u64,
                })
                .collect(),
        }
    }

    #[test]
    fn frames_pair_the_nearest_images_within_the_tolerance() {
        let ms = 1_000_000;
        let cameras = [
            camera("/front", &[0, 100 * ms, 200 * ms, 300 * ms]),
            camera("/left", &[5 * ms, 98 * ms, 290 * ms]),
        ];
        let chosen = synchronise(&cameras, Rate::All, 20 * ms);
        let left: Vec<i64> = chosen.frames.iter().map(|f| f[1].timestamp_ns).collect();
        assert_eq!(left, vec![5 * ms, 98 * ms, 290 * ms]);
        assert_eq!(chosen.dropped, 1, "200 ms has no left image within 20 ms");
    }

    #[test]
    fn camera_names_come_from_topics_and_are_unique() {
        let cameras = [
            camera("/cam front/image", &[]),
            camera("/cam_front/image", &[]),
            camera("/CAM_FRONT/image_rect_compressed", &[]),
            camera("/camera/left/image_raw/compressed", &[]),
            camera("/image", &[]),
            camera("/front/rgb", &[]),
            camera("/compressed", &[]),
        ];
        assert_eq!(
            camera_names(&cameras),
            [
                "cam_front",
                "cam_front_2",
                "CAM_FRONT",
                "camera_left",
                "image",
                "front_rgb",
                "compressed"
            ]
        );
    }

    #[test]
    fn calibration_is_found_by_frame_then_namespace() {
        let calibration = |frame: &str| CalibrationMessage {
            frame_id: frame.into(),
            width: 0,
            height: 0,
            distortion_model: String::new(),
            d: Vec::new(),
            k: vec![0.0; 9],
        };
        let mut calibrations = BTreeMap::new();
        calibrations.insert("/a/camera_info".to_string(), calibration("cam_a"));
        calibrations.insert("/b/camera_info".to_string(), calibration("other"));
        let mut by_frame = camera("/x/image", &[]);
        by_frame.frame_id = "cam_a".into();
        assert_eq!(
            find_calibration(&by_frame, &calibrations).unwrap().0,
            "/a/camera_info"
        );
        let by_namespace = camera("/b/image/compressed", &[]);
        assert_eq!(
            find_calibration(&by_namespace, &calibrations).unwrap().0,
            "/b/camera_info"
        );
        assert!(find_calibration(&camera("/c/image", &[]), &calibrations).is_none());
    }

    #[test]
    fn channels_are_chosen_by_schema_and_encoding() {
        assert_eq!(
            classify(Some("foxglove.CompressedImage"), "protobuf"),
            Some((Kind::Image, Codec::FoxgloveProtobuf))
        );
        assert_eq!(
            classify(Some("tf2_msgs/msg/TFMessage"), "cdr"),
            Some((Kind::Transforms, Codec::Ros2Cdr))
        );
        // The same schema in another encoding (ROS 1, JSON) is not read.
        assert_eq!(classify(Some("tf2_msgs/TFMessage"), "ros1"), None);
        assert_eq!(classify(Some("foxglove.CompressedImage"), "json"), None);
        assert_eq!(classify(None, "json"), None);
    }
}
