//! `talo ingest mcap`: synthetic scenes exported to MCAP (Foxglove protobuf, ROS 2 CDR — encoded
//! here independently of talo's decoders) come back with the same image bytes, intrinsics and
//! poses; real ROS 2 recordings list and their non-image messages are skipped; a truncated file,
//! a missing topic, a topic of an unknown schema and an unreadable image each fail with exit 2,
//! naming it, and leave no scene folder behind.
// Transforms and matrices are named as in the library: `T_world_from_ego`, `K`.
#![allow(non_snake_case)]

mod common;

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use common::{describe, scratch, talo};
use mcap::records::MessageHeader;
use talo::geom::{Rigid3, quat_xyzw_from_rotation};
use talo::scene::Scene;

/// Recording clock of the exported scenes: synthetic time 0 is this epoch time, ns.
const EPOCH_NS: i64 = 1_700_000_000_000_000_000;

fn synth_scene(dir: &Path, rig: &str, frames: u32) -> Scene {
    common::synth(
        dir,
        &[
            "--rig",
            rig,
            "--frames",
            &frames.to_string(),
            "--width",
            "32",
            "--height",
            "24",
            "--no-lidar",
        ],
    );
    Scene::read(dir).unwrap()
}

// ---- protobuf wire format, written out by hand -------------------------------------------------

#[derive(Default)]
struct Pb(Vec<u8>);

impl Pb {
    fn varint(&mut self, mut v: u64) {
        while v >= 0x80 {
            self.0.push((v as u8) | 0x80);
            v >>= 7;
        }
        self.0.push(v as u8);
    }
    fn key(&mut self, field: u32, wire_type: u8) {
        self.varint(((field as u64) << 3) | wire_type as u64);
    }
    fn int(mut self, field: u32, v: i64) -> Self {
        self.key(field, 0);
        self.varint(v as u64);
        self
    }
    fn bytes(mut self, field: u32, bytes: &[u8]) -> Self {
        self.key(field, 2);
        self.varint(bytes.len() as u64);
        self.0.extend_from_slice(bytes);
        self
    }
    fn string(self, field: u32, text: &str) -> Self {
        self.bytes(field, text.as_bytes())
    }
    fn message(self, field: u32, message: Pb) -> Self {
        self.bytes(field, &message.0)
    }
    fn double(mut self, field: u32, v: f64) -> Self {
        self.key(field, 1);
        self.0.extend(v.to_le_bytes());
        self
    }
    fn fixed32(mut self, field: u32, v: u32) -> Self {
        self.key(field, 5);
        self.0.extend(v.to_le_bytes());
        self
    }
    fn packed_doubles(self, field: u32, values: &[f64]) -> Self {
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.bytes(field, &bytes)
    }
}

fn pb_timestamp(t_ns: i64) -> Pb {
    Pb::default()
        .int(1, t_ns.div_euclid(1_000_000_000))
        .int(2, t_ns.rem_euclid(1_000_000_000))
}

fn pb_transform(t_ns: i64, parent: &str, child: &str, T: &Rigid3) -> Pb {
    let q = quat_xyzw_from_rotation(&T.rotation);
    let t = T.translation;
    Pb::default()
        .message(1, pb_timestamp(t_ns))
        .string(2, parent)
        .string(3, child)
        .message(
            4,
            Pb::default().double(1, t.x).double(2, t.y).double(3, t.z),
        )
        .message(
            5,
            Pb::default()
                .double(1, q[0])
                .double(2, q[1])
                .double(3, q[2])
                .double(4, q[3]),
        )
}

// ---- CDR (little-endian), written out by hand ---------------------------------------------------

struct Cdr(Vec<u8>);

impl Cdr {
    fn new() -> Self {
        Cdr(vec![0x00, 0x01, 0x00, 0x00])
    }
    fn align(&mut self, n: usize) {
        while !(self.0.len() - 4).is_multiple_of(n) {
            self.0.push(0);
        }
    }
    fn u32(&mut self, v: u32) -> &mut Self {
        self.align(4);
        self.0.extend(v.to_le_bytes());
        self
    }
    fn i32(&mut self, v: i32) -> &mut Self {
        self.align(4);
        self.0.extend(v.to_le_bytes());
        self
    }
    fn f64(&mut self, v: f64) -> &mut Self {
        self.align(8);
        self.0.extend(v.to_le_bytes());
        self
    }
    fn u8(&mut self, v: u8) -> &mut Self {
        self.0.push(v);
        self
    }
    fn string(&mut self, text: &str) -> &mut Self {
        self.u32(text.len() as u32 + 1);
        self.0.extend(text.as_bytes());
        self.0.push(0);
        self
    }
    fn bytes(&mut self, bytes: &[u8]) -> &mut Self {
        self.u32(bytes.len() as u32);
        self.0.extend(bytes);
        self
    }
    fn header(&mut self, t_ns: i64, frame_id: &str) -> &mut Self {
        self.i32(t_ns.div_euclid(1_000_000_000) as i32)
            .u32(t_ns.rem_euclid(1_000_000_000) as u32)
            .string(frame_id)
    }
    fn transform(&mut self, t_ns: i64, parent: &str, child: &str, T: &Rigid3) -> &mut Self {
        let q = quat_xyzw_from_rotation(&T.rotation);
        self.header(t_ns, parent).string(child);
        for v in [T.translation.x, T.translation.y, T.translation.z] {
            self.f64(v);
        }
        for v in q {
            self.f64(v);
        }
        self
    }
}

// ---- the exported recordings ---------------------------------------------------------------------

#[derive(Clone, Copy, PartialEq)]
enum Flavour {
    /// Foxglove schemas in protobuf: `/<camera>/image`, `/<camera>/calibration`, `/tf`
    /// (FrameTransforms, map → base_link and the mountings).
    Foxglove,
    /// ROS 2 in CDR: `/<camera>/image/compressed`, `/<camera>/camera_info` (no frame_id: found by
    /// namespace), `/tf` (odom → base_link), `/tf_static` (the mountings).
    Ros2,
}

impl Flavour {
    fn image_topic(self, camera: &str) -> String {
        match self {
            Flavour::Foxglove => format!("/{camera}/image"),
            Flavour::Ros2 => format!("/{camera}/image/compressed"),
        }
    }
}

struct Writer {
    inner: mcap::Writer<BufWriter<File>>,
    sequence: u32,
}

impl Writer {
    fn create(path: &Path, profile: &str) -> Self {
        let file = BufWriter::new(File::create(path).unwrap());
        let inner = mcap::WriteOptions::new()
            .profile(profile)
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(4096))
            .create(file)
            .unwrap();
        Writer { inner, sequence: 0 }
    }
    fn channel(&mut self, topic: &str, schema: &str, schema_encoding: &str, encoding: &str) -> u16 {
        let data: &[u8] = if schema_encoding == "ros2msg" {
            b"# message definition text, not needed by the reader\n"
        } else {
            b""
        };
        let schema = self
            .inner
            .add_schema(schema, schema_encoding, data)
            .unwrap();
        self.inner
            .add_channel(schema, topic, encoding, &BTreeMap::new())
            .unwrap()
    }
    fn write(&mut self, channel: u16, t_ns: i64, payload: &[u8]) {
        self.sequence += 1;
        let header = MessageHeader {
            channel_id: channel,
            sequence: self.sequence,
            log_time: t_ns as u64,
            publish_time: t_ns as u64,
        };
        self.inner.write_to_known_channel(&header, payload).unwrap();
    }
    fn finish(mut self) {
        self.inner.finish().unwrap();
    }
}

/// What to break in an exported recording.
#[derive(Default)]
struct Export {
    /// Replace the image of camera 0 in frame 1 with bytes that are no image.
    bad_image: bool,
}

/// Writes `scene` as an MCAP recording; returns the writer before `finish` for extra channels.
fn export(scene: &Scene, scene_dir: &Path, flavour: Flavour, path: &Path, how: &Export) -> Writer {
    let mut w = Writer::create(path, if flavour == Flavour::Ros2 { "ros2" } else { "" });
    let world = if flavour == Flavour::Ros2 {
        "odom"
    } else {
        "map"
    };
    let (image_schema, calibration_schema, tf_schema, schema_encoding, encoding) = match flavour {
        Flavour::Foxglove => (
            "foxglove.CompressedImage",
            "foxglove.CameraCalibration",
            "foxglove.FrameTransforms",
            "protobuf",
            "protobuf",
        ),
        Flavour::Ros2 => (
            "sensor_msgs/msg/CompressedImage",
            "sensor_msgs/msg/CameraInfo",
            "tf2_msgs/msg/TFMessage",
            "ros2msg",
            "cdr",
        ),
    };
    let tf = w.channel("/tf", tf_schema, schema_encoding, encoding);
    let tf_static = w.channel("/tf_static", tf_schema, schema_encoding, encoding);
    let mut image_channels = Vec::new();
    let mut calibration_channels = Vec::new();
    for camera in &scene.cameras {
        image_channels.push(w.channel(
            &flavour.image_topic(&camera.name),
            image_schema,
            schema_encoding,
            encoding,
        ));
        let calibration_topic = match flavour {
            Flavour::Foxglove => format!("/{}/calibration", camera.name),
            Flavour::Ros2 => format!("/{}/camera_info", camera.name),
        };
        calibration_channels.push(w.channel(
            &calibration_topic,
            calibration_schema,
            schema_encoding,
            encoding,
        ));
    }
    let t0 = EPOCH_NS + scene.frames[0].timestamp_ns;
    // Calibrations and mountings, once at the start.
    for (c, camera) in scene.cameras.iter().enumerate() {
        let k = camera.intrinsics;
        let K = [k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0];
        let optical = format!("{}_optical", camera.name);
        let mounting = camera.T_ego_from_camera();
        match flavour {
            Flavour::Foxglove => {
                let calibration = Pb::default()
                    .message(1, pb_timestamp(t0))
                    .fixed32(2, camera.width)
                    .fixed32(3, camera.height)
                    .string(4, "plumb_bob")
                    .packed_doubles(5, &[0.0; 5])
                    .packed_doubles(6, &K)
                    .string(9, &optical);
                w.write(calibration_channels[c], t0, &calibration.0);
                let transforms =
                    Pb::default().message(1, pb_transform(t0, "base_link", &optical, &mounting));
                w.write(tf, t0, &transforms.0);
            }
            Flavour::Ros2 => {
                let mut info = Cdr::new();
                info.header(t0, "")
                    .u32(camera.height)
                    .u32(camera.width)
                    .string("plumb_bob");
                info.u32(5);
                for _ in 0..5 {
                    info.f64(0.0);
                }
                for v in K {
                    info.f64(v);
                }
                for v in [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0] {
                    info.f64(v);
                }
                for v in [
                    k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
                ] {
                    info.f64(v);
                }
                info.u32(0).u32(0).u32(0).u32(0).u32(0).u32(0).u8(0);
                w.write(calibration_channels[c], t0, &info.0);
                let mut transforms = Cdr::new();
                transforms
                    .u32(1)
                    .transform(t0, "base_link", &optical, &mounting);
                w.write(tf_static, t0, &transforms.0);
            }
        }
    }
    for (f, frame) in scene.frames.iter().enumerate() {
        let t = EPOCH_NS + frame.timestamp_ns;
        let pose = frame.T_world_from_ego();
        match flavour {
            Flavour::Foxglove => {
                let transforms =
                    Pb::default().message(1, pb_transform(t, world, "base_link", &pose));
                w.write(tf, t, &transforms.0);
            }
            Flavour::Ros2 => {
                let mut transforms = Cdr::new();
                transforms.u32(1).transform(t, world, "base_link", &pose);
                w.write(tf, t, &transforms.0);
            }
        }
        for (c, sample) in frame.samples.iter().enumerate() {
            let mut bytes = std::fs::read(scene_dir.join(&sample.image)).unwrap();
            if how.bad_image && f == 1 && c == 0 {
                bytes = b"these bytes are no image".to_vec();
            }
            let optical = format!("{}_optical", sample.camera);
            let payload = match flavour {
                Flavour::Foxglove => {
                    Pb::default()
                        .message(1, pb_timestamp(t))
                        .bytes(2, &bytes)
                        .string(3, "png")
                        .string(4, &optical)
                        .0
                }
                Flavour::Ros2 => {
                    let mut image = Cdr::new();
                    image.header(t, &optical).string("png").bytes(&bytes);
                    image.0
                }
            };
            w.write(image_channels[c], t, &payload);
        }
    }
    w
}

/// Writes `scene` as a finished recording at `dir/NAME.mcap`.
fn exported(
    scene: &Scene,
    scene_dir: &Path,
    flavour: Flavour,
    name: &str,
    how: &Export,
) -> PathBuf {
    let path = scene_dir.parent().unwrap().join(format!("{name}.mcap"));
    export(scene, scene_dir, flavour, &path, how).finish();
    path
}

fn shared_mcap(name: &str) -> Option<PathBuf> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/mcap")
        .join(name);
    if path.is_file() {
        Some(path)
    } else {
        eprintln!(
            "skipped: {} is absent (the real sample recordings)",
            path.display()
        );
        None
    }
}

/// A test file of the `mcap` crate's package (`tests/data/`), in cargo's registry.
fn mcap_crate_file(name: &str) -> Option<PathBuf> {
    let home = std::env::var_os("CARGO_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cargo")))?;
    let found = std::fs::read_dir(home.join("registry/src"))
        .ok()?
        .filter_map(|index| index.ok())
        .filter_map(|index| std::fs::read_dir(index.path()).ok())
        .flatten()
        .filter_map(|package| package.ok())
        .filter(|package| {
            package
                .file_name()
                .to_string_lossy()
                .starts_with("mcap-0.26.")
        })
        .map(|package| package.path().join("tests/data").join(name))
        .find(|path| path.is_file());
    if found.is_none() {
        eprintln!("skipped: the mcap crate's tests/data/{name} is not in cargo's registry");
    }
    found
}

fn ingest(args: &[&str]) -> std::process::Output {
    let mut all = vec!["-q", "ingest", "mcap"];
    all.extend_from_slice(args);
    talo(&all)
}

/// `talo -q ingest mcap ARGS` is refused ([`common::refuses`]) and leaves nothing in the folder
/// of the scene `out` it was to write.
fn refuses_ingest(args: &[&str], words: &[&str], out: &Path) {
    let mut all = vec!["-q", "ingest", "mcap"];
    all.extend_from_slice(args);
    common::refuses(&all, words, &[out.parent().unwrap()]);
}

/// The ingested scene reproduces the synthetic one: image bytes, intrinsics, mountings, poses
/// and times (shifted to the recording's clock), within 1e-9.
fn assert_same_scene(synthetic: &Scene, synthetic_dir: &Path, ingested_dir: &Path) {
    let ingested = Scene::read(ingested_dir).unwrap();
    assert!(ingested.unknown.is_empty(), "{:?}", ingested.unknown);
    assert_eq!(ingested.source.dataset, "mcap");
    assert_eq!(ingested.cameras.len(), synthetic.cameras.len());
    assert_eq!(ingested.frames.len(), synthetic.frames.len());
    let close = |a: f64, b: f64, what: &str| assert!((a - b).abs() < 1e-9, "{what}: {a} vs {b}");
    let mut order = Vec::new();
    // Each camera keeps its name: its topic's namespace, the image leaf and transport left off.
    for camera in &ingested.cameras {
        let c = synthetic
            .cameras
            .iter()
            .position(|s| s.name == camera.name)
            .unwrap_or_else(|| panic!("camera {} has no synthetic counterpart", camera.name));
        let expected = &synthetic.cameras[c];
        assert_eq!(
            (camera.width, camera.height),
            (expected.width, expected.height)
        );
        let (k, e) = (camera.intrinsics, expected.intrinsics);
        for (a, b, what) in [
            (k.fx, e.fx, "fx"),
            (k.fy, e.fy, "fy"),
            (k.cx, e.cx, "cx"),
            (k.cy, e.cy, "cy"),
        ] {
            close(a, b, &format!("{} {what}", camera.name));
        }
        assert_eq!(camera.distortion, expected.distortion);
        for r in 0..4 {
            for col in 0..4 {
                close(
                    camera.T_ego_from_camera[r][col],
                    expected.T_ego_from_camera[r][col],
                    "T_ego_from_camera",
                );
            }
        }
        order.push(c);
    }
    for (frame, expected) in ingested.frames.iter().zip(&synthetic.frames) {
        assert_eq!(frame.timestamp_ns, EPOCH_NS + expected.timestamp_ns);
        for r in 0..4 {
            for col in 0..4 {
                close(
                    frame.T_world_from_ego[r][col],
                    expected.T_world_from_ego[r][col],
                    "T_world_from_ego",
                );
            }
        }
        for (sample, &c) in frame.samples.iter().zip(&order) {
            let original = &expected.samples[c];
            assert_eq!(sample.timestamp_ns, EPOCH_NS + original.timestamp_ns);
            assert!(sample.T_world_from_ego.is_none());
            let a = std::fs::read(ingested_dir.join(&sample.image)).unwrap();
            let b = std::fs::read(synthetic_dir.join(&original.image)).unwrap();
            assert!(a == b, "{} differs from {}", sample.image, original.image);
        }
    }
    let validated = talo(&["validate", ingested_dir.to_str().unwrap()]);
    assert!(validated.status.success(), "{}", describe(&validated));
}

#[test]
fn foxglove_protobuf_round_trip_reproduces_images_calibration_and_poses() {
    let dir = scratch("ingest-mcap-foxglove");
    let synthetic_dir = dir.join("synthetic");
    let synthetic = synth_scene(&synthetic_dir, "waymo5", 3);
    let recording = exported(
        &synthetic,
        &synthetic_dir,
        Flavour::Foxglove,
        "foxglove",
        &Export::default(),
    );
    let topics: Vec<String> = synthetic
        .cameras
        .iter()
        .map(|c| Flavour::Foxglove.image_topic(&c.name))
        .collect();
    let out = dir.join("scene");
    // The synthetic scene is at 2 Hz, the default rate: every frame is kept.
    let output = ingest(&[
        recording.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--topics",
        &topics.join(","),
    ]);
    assert!(output.status.success(), "{}", describe(&output));
    assert_same_scene(&synthetic, &synthetic_dir, &out);
    // The reference camera is the first topic asked for.
    let ingested = Scene::read(&out).unwrap();
    assert_eq!(ingested.cameras[0].name, "FRONT");
}

#[test]
fn ros2_cdr_round_trip_skips_other_schemas_and_real_ros2_messages() {
    let dir = scratch("ingest-mcap-ros2");
    let synthetic_dir = dir.join("synthetic");
    let synthetic = synth_scene(&synthetic_dir, "nuscenes6", 3);
    let recording = dir.join("ros2.mcap");
    let mut w = export(
        &synthetic,
        &synthetic_dir,
        Flavour::Ros2,
        &recording,
        &Export::default(),
    );
    // A topic of a schema talo does not read, not asked for: skipped.
    let lidar = w.channel("/lidar", "sensor_msgs/msg/PointCloud2", "ros2msg", "cdr");
    w.write(lidar, EPOCH_NS, &[0x00, 0x01, 0x00, 0x00, 0xde, 0xad]);
    // Real ROS 2 messages (std_msgs/String, rcl_interfaces/Log) from rosbag2: skipped.
    if let Some(real) = shared_mcap("ros2_talker.mcap") {
        let bytes = std::fs::read(real).unwrap();
        let mut channels = std::collections::HashMap::new();
        for message in mcap::MessageStream::new(&bytes).unwrap() {
            let message = message.unwrap();
            let channel = *channels.entry(message.channel.id).or_insert_with(|| {
                let schema = message.channel.schema.as_ref().unwrap();
                let id = w
                    .inner
                    .add_schema(&schema.name, &schema.encoding, &schema.data)
                    .unwrap();
                w.inner
                    .add_channel(
                        id,
                        &message.channel.topic,
                        &message.channel.message_encoding,
                        &BTreeMap::new(),
                    )
                    .unwrap()
            });
            w.write(channel, message.log_time as i64, &message.data);
        }
    }
    w.finish();
    let out = dir.join("scene");
    // No --topics: every image topic, in name order; every rate kept.
    let output = ingest(&[
        recording.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--hz",
        "all",
    ]);
    assert!(output.status.success(), "{}", describe(&output));
    assert_same_scene(&synthetic, &synthetic_dir, &out);
}

#[test]
fn lower_rate_keeps_every_other_frame_and_missing_tf_marks_poses_unknown() {
    let dir = scratch("ingest-mcap-rate");
    let synthetic_dir = dir.join("synthetic");
    let synthetic = synth_scene(&synthetic_dir, "mono", 5);
    let recording = dir.join("images-only.mcap");
    // Only the image channel: no calibration, no TF.
    let mut w = Writer::create(&recording, "");
    let images = w.channel(
        "/cam/image",
        "foxglove.CompressedImage",
        "protobuf",
        "protobuf",
    );
    for frame in &synthetic.frames {
        let t = EPOCH_NS + frame.timestamp_ns;
        let bytes = std::fs::read(synthetic_dir.join(&frame.samples[0].image)).unwrap();
        let payload = Pb::default()
            .message(1, pb_timestamp(t))
            .bytes(2, &bytes)
            .string(3, "png");
        w.write(images, t, &payload.0);
    }
    w.finish();
    let out = dir.join("scene");
    let output = ingest(&[
        recording.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--hz",
        "1",
    ]);
    assert!(output.status.success(), "{}", describe(&output));
    let scene = Scene::read(&out).unwrap();
    let times: Vec<i64> = scene
        .frames
        .iter()
        .map(|f| f.timestamp_ns - EPOCH_NS)
        .collect();
    assert_eq!(
        times,
        vec![0, 1_000_000_000, 2_000_000_000],
        "5 frames at 2 Hz kept at 1 Hz"
    );
    assert_eq!(scene.unknown.intrinsics, ["cam"]);
    assert_eq!(scene.unknown.T_ego_from_camera, ["cam"]);
    assert!(scene.unknown.T_world_from_ego);
    let validated = talo(&["validate", out.to_str().unwrap()]);
    assert!(validated.status.success(), "{}", describe(&validated));
}

#[test]
fn list_shows_topics_schemas_counts_and_rates() {
    let dir = scratch("ingest-mcap-list");
    let synthetic_dir = dir.join("synthetic");
    let synthetic = synth_scene(&synthetic_dir, "mono", 3);
    let recording = exported(
        &synthetic,
        &synthetic_dir,
        Flavour::Foxglove,
        "foxglove",
        &Export::default(),
    );
    let output = ingest(&[recording.to_str().unwrap(), "--list", "--json"]);
    assert!(output.status.success(), "{}", describe(&output));
    let topics: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    let image = topics
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["topic"] == "/FRONT/image")
        .unwrap_or_else(|| panic!("{topics:#}"));
    assert_eq!(image["schema"], "foxglove.CompressedImage");
    assert_eq!(image["message_encoding"], "protobuf");
    assert_eq!(image["messages"], 3);
    assert!((image["rate_hz"].as_f64().unwrap() - 2.0).abs() < 1e-9);
    assert_eq!(image["read_as"], "image");
    let table = ingest(&[recording.to_str().unwrap(), "--list"]);
    let text = String::from_utf8_lossy(&table.stdout);
    assert!(text.lines().next().unwrap().starts_with("topic"), "{text}");
    assert!(
        text.contains("/FRONT/calibration  foxglove.CameraCalibration"),
        "{text}"
    );
}

#[test]
fn real_ros2_recordings_list_and_hold_no_images() {
    for (name, expected) in [
        (
            "ros2_talker.mcap",
            [
                ("/rosout", "rcl_interfaces/msg/Log", 10),
                ("/topic", "std_msgs/msg/String", 10),
            ],
        ),
        (
            "ros2_cdr_test.mcap",
            [
                ("/array_topic", "test_msgs/msg/Arrays", 4),
                ("/test_topic", "test_msgs/msg/BasicTypes", 3),
            ],
        ),
    ] {
        let Some(path) = shared_mcap(name) else {
            return;
        };
        let output = ingest(&[path.to_str().unwrap(), "--list", "--json"]);
        assert!(output.status.success(), "{}", describe(&output));
        let topics: Vec<serde_json::Value> = serde_json::from_slice(&output.stdout).unwrap();
        let seen: Vec<(String, String, u64)> = topics
            .iter()
            .map(|t| {
                assert_eq!(t["message_encoding"], "cdr");
                assert_eq!(t["schema_encoding"], "ros2msg");
                assert!(t["read_as"].is_null(), "{t}");
                (
                    t["topic"].as_str().unwrap().into(),
                    t["schema"].as_str().unwrap().into(),
                    t["messages"].as_u64().unwrap(),
                )
            })
            .collect();
        let expected: Vec<(String, String, u64)> = expected
            .iter()
            .map(|(t, s, n)| (t.to_string(), s.to_string(), *n))
            .collect();
        assert_eq!(seen, expected, "{name}");
        // Ingesting reads through every message and finds no camera (not a decoding error).
        let out = scratch(&format!("ingest-mcap-real-{name}")).join("scene");
        let output = ingest(&[path.to_str().unwrap(), "-o", out.to_str().unwrap()]);
        assert_eq!(output.status.code(), Some(2), "{}", describe(&output));
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(
            stderr.contains(name) && stderr.contains("no image topics"),
            "{stderr}"
        );
        let (topic, schema, _) = &expected[0];
        assert!(stderr.contains(&format!("{topic} ({schema})")), "{stderr}");
        assert!(!out.exists());
    }
}

#[test]
fn zstd_ros1_recording_of_the_mcap_crate_lists() {
    let Some(path) = mcap_crate_file("compressed.mcap") else {
        return;
    };
    let output = ingest(&[path.to_str().unwrap(), "--list", "--json"]);
    assert!(output.status.success(), "{}", describe(&output));
    let topics: Vec<serde_json::Value> = serde_json::from_slice(&output.stdout).unwrap();
    let counts: Vec<(&str, u64)> = topics
        .iter()
        .map(|t| {
            (
                t["topic"].as_str().unwrap(),
                t["messages"].as_u64().unwrap(),
            )
        })
        .collect();
    assert_eq!(counts, [("/diagnostics", 52), ("/tf", 774)]);
    assert!(
        topics
            .iter()
            .all(|t| t["message_encoding"] == "ros1" && t["read_as"].is_null())
    );
}

#[test]
fn truncated_recording_fails_naming_the_file() {
    let dir = scratch("ingest-mcap-truncated");
    let synthetic_dir = dir.join("synthetic");
    let synthetic = synth_scene(&synthetic_dir, "mono", 3);
    let recording = exported(
        &synthetic,
        &synthetic_dir,
        Flavour::Foxglove,
        "whole",
        &Export::default(),
    );
    let bytes = std::fs::read(&recording).unwrap();
    let truncated = dir.join("cut-short.mcap");
    std::fs::write(&truncated, &bytes[..bytes.len() * 3 / 5]).unwrap();
    let out = dir.join("out").join("scene");
    std::fs::create_dir_all(out.parent().unwrap()).unwrap();
    refuses_ingest(
        &[truncated.to_str().unwrap(), "-o", out.to_str().unwrap()],
        &["cut-short.mcap", "not a readable MCAP file"],
        &out,
    );
    let listed = ingest(&[truncated.to_str().unwrap(), "--list"]);
    assert_eq!(listed.status.code(), Some(2), "{}", describe(&listed));
    if let Some(unclosed) = mcap_crate_file("chunk_not_closed.mcap") {
        let output = ingest(&[unclosed.to_str().unwrap(), "--list"]);
        assert_eq!(output.status.code(), Some(2), "{}", describe(&output));
        assert!(String::from_utf8_lossy(&output.stderr).contains("chunk_not_closed.mcap"));
    }
}

#[test]
fn missing_topic_and_topic_of_unknown_schema_fail_naming_them() {
    let dir = scratch("ingest-mcap-topics");
    let synthetic_dir = dir.join("synthetic");
    let synthetic = synth_scene(&synthetic_dir, "mono", 2);
    let recording = dir.join("with-lidar.mcap");
    let mut w = export(
        &synthetic,
        &synthetic_dir,
        Flavour::Foxglove,
        &recording,
        &Export::default(),
    );
    let lidar = w.channel("/lidar", "foxglove.PointCloud", "protobuf", "protobuf");
    w.write(lidar, EPOCH_NS, &[0x08, 0x01]);
    w.finish();
    let out = dir.join("out").join("scene");
    std::fs::create_dir_all(out.parent().unwrap()).unwrap();
    refuses_ingest(
        &[
            recording.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "--topics",
            "/FRONT/image,/nope",
        ],
        &["with-lidar.mcap", "/nope", "/FRONT/image"],
        &out,
    );
    refuses_ingest(
        &[
            recording.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "--topics",
            "/lidar",
        ],
        &["/lidar", "foxglove.PointCloud"],
        &out,
    );
    // Not asked for, the point cloud is skipped.
    let output = ingest(&[recording.to_str().unwrap(), "-o", out.to_str().unwrap()]);
    assert!(output.status.success(), "{}", describe(&output));
}

#[test]
fn unreadable_image_fails_naming_its_topic_and_leaves_no_scene() {
    let dir = scratch("ingest-mcap-bad-image");
    let synthetic_dir = dir.join("synthetic");
    let synthetic = synth_scene(&synthetic_dir, "mono", 3);
    let recording = exported(
        &synthetic,
        &synthetic_dir,
        Flavour::Ros2,
        "bad-image",
        &Export { bad_image: true },
    );
    let out = dir.join("out").join("scene");
    std::fs::create_dir_all(out.parent().unwrap()).unwrap();
    let at = format!("log time {}", EPOCH_NS + synthetic.frames[1].timestamp_ns);
    refuses_ingest(
        &[recording.to_str().unwrap(), "-o", out.to_str().unwrap()],
        &[
            "bad-image.mcap",
            "/FRONT/image/compressed",
            &at,
            "not a readable image",
        ],
        &out,
    );
}

/// The byte offset of the first chunk record of an MCAP file (its opcode).
fn first_chunk_at(bytes: &[u8]) -> usize {
    let mut at = 8;
    while bytes[at] != 0x06 {
        at += 9 + u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
    }
    at
}

/// `bytes` with bit `bit` of byte `at` flipped, written to `dir/name`.
fn flipped(dir: &Path, name: &str, bytes: &[u8], at: usize, bit: u8) -> PathBuf {
    let mut bytes = bytes.to_vec();
    bytes[at] ^= 1 << bit;
    let path = dir.join(name);
    std::fs::write(&path, bytes).unwrap();
    path
}

/// Regression (issue 15, defect 2): one flipped bit in a record length (the header's, a chunk's)
/// made the reader allocate 2.9e17 bytes and abort; lengths and a chunk's declared uncompressed
/// size are now checked against the file's size first, for the real ROS 2 recording and a
/// Foxglove one, listed and ingested.
#[test]
fn lengths_beyond_the_file_are_refused_before_allocating() {
    let dir = scratch("ingest-mcap-flipped");
    let synthetic_dir = dir.join("synthetic");
    let synthetic = synth_scene(&synthetic_dir, "mono", 3);
    let foxglove = exported(
        &synthetic,
        &synthetic_dir,
        Flavour::Foxglove,
        "foxglove",
        &Export::default(),
    );
    let mut recordings = vec![std::fs::read(&foxglove).unwrap()];
    recordings.extend(shared_mcap("ros2_talker.mcap").map(|p| std::fs::read(p).unwrap()));
    for (r, bytes) in recordings.iter().enumerate() {
        // A chunk: opcode, length, start and end time, then the uncompressed size.
        let chunk_at = first_chunk_at(bytes);
        let size_at = chunk_at + 9 + 16;
        // High bytes of the uncompressed size, of the chunk's length and of the first record's
        // length (the header record after the 8-byte magic).
        for (name, at, bit, field) in [
            ("uncompressed.mcap", size_at + 7, 3, "uncompressed size"),
            ("uncompressed-low.mcap", size_at + 4, 6, "uncompressed size"),
            (
                "chunk-length.mcap",
                chunk_at + 1 + 7,
                2,
                "declares a record of",
            ),
            ("length.mcap", 8 + 1 + 7, 2, "declares a record of"),
        ] {
            let name = format!("r{r}-{name}");
            let path = flipped(&dir, &name, bytes, at, bit);
            let path = path.to_str().unwrap();
            let out = dir.join("out").join(&name);
            std::fs::create_dir_all(out.parent().unwrap()).unwrap();
            common::refuses(
                &["-q", "ingest", "mcap", path, "-o", out.to_str().unwrap()],
                &[&name, field],
                &[&out],
            );
            common::refuses(
                &["-q", "ingest", "mcap", path, "--list"],
                &[&name, field],
                &[],
            );
        }
    }
}

/// Regression (issue 15, defect 13): `--topics A,A` said "no messages on topic A" (the second
/// camera found the topic taken); a topic named twice is refused as such, nothing written.
#[test]
fn a_topic_named_twice_is_refused() {
    let dir = scratch("ingest-mcap-topics-twice");
    let synthetic_dir = dir.join("synthetic");
    let synthetic = synth_scene(&synthetic_dir, "mono", 2);
    let recording = exported(
        &synthetic,
        &synthetic_dir,
        Flavour::Foxglove,
        "foxglove",
        &Export::default(),
    );
    let topic = Flavour::Foxglove.image_topic(&synthetic.cameras[0].name);
    let out = dir.join("scene");
    common::refuses(
        &[
            "-q",
            "ingest",
            "mcap",
            recording.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "--topics",
            &format!("{topic},{topic}"),
        ],
        &["--topics", &topic, "twice"],
        &[&out],
    );
    // `--topics ''` said "no messages on topic  (…)".
    common::refuses(
        &[
            "-q",
            "ingest",
            "mcap",
            recording.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "--topics",
            "",
        ],
        &["--topics item 1 is empty"],
        &[&out],
    );
}
