//! `talo ingest nuscenes`: a nuScenes data root written here (the 13 tables, six small JPEGs per
//! key frame, LIDAR_TOP `.pcd.bin` key frames and sweeps, with the public CAM_FRONT and LIDAR_TOP
//! calibration of log n015) ingests with known answers — a LiDAR return on a known wall lands at
//! its world position and projects into the CAM_FRONT pixel it was cast through — and bad inputs
//! (a dangling token, a missing image) fail with exit code 2 naming the file and the record,
//! leaving no scene folder behind.
#![allow(non_snake_case)]

mod common;

use std::path::{Path, PathBuf};

use common::{describe, scratch, talo};
use nalgebra::{Matrix3, Matrix4, Rotation3, UnitQuaternion, Vector3};
use serde_json::{Value, json};
use talo::scene::{DistortionModel, Scene, read_lidar};

type Mat4 = Matrix4<f64>;
type Vec3 = Vector3<f64>;

const RING: [&str; 6] = [
    "CAM_FRONT",
    "CAM_FRONT_LEFT",
    "CAM_BACK_LEFT",
    "CAM_BACK",
    "CAM_BACK_RIGHT",
    "CAM_FRONT_RIGHT",
];
/// CAM_FRONT and LIDAR_TOP of log n015 (DESIGN.md §9).
const CAM_FRONT_T: [f64; 3] = [1.70079118954, 0.0159456324149, 1.51095763913];
const CAM_FRONT_Q: [f64; 4] = [
    0.4998015430569128,
    -0.5030316162024876,
    0.4997798114386805,
    -0.49737083824542755,
];
const LIDAR_T: [f64; 3] = [0.943713, 0.0, 1.84023];
const LIDAR_Q: [f64; 4] = [
    0.7077955119163518,
    -0.006492242056004365,
    0.010646214713995808,
    -0.7063073142877817,
];
/// The public K of CAM_FRONT (1600×900), scaled to the fixture's 160×90 images.
const SCALE: f64 = 0.1;
const K_FX: f64 = 1266.417203046554;
const K_CX: f64 = 816.2670197447984;
const K_CY: f64 = 491.50706579294757;
const WIDTH: u32 = 160;
const HEIGHT: u32 = 90;
/// The pixels the known-answer rays go through, and the intensities marking their returns.
const KEY_PIXEL: (f64, f64) = (100.0, 40.0);
const SWEEP_PIXEL: (f64, f64) = (60.0, 52.5);
const KEY_MARK: f32 = 77.0;
const SWEEP_MARK: f32 = 88.0;
const T0_US: i64 = 1_532_402_927_647_951;

fn token(kind: u8, i: usize) -> String {
    format!("{kind:02x}{i:030x}")
}

fn quat_wxyz(R: &Matrix3<f64>) -> [f64; 4] {
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*R));
    [q.w, q.i, q.j, q.k]
}

fn rigid(t: [f64; 3], q_wxyz: [f64; 4]) -> Mat4 {
    let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        q_wxyz[0], q_wxyz[1], q_wxyz[2], q_wxyz[3],
    ));
    let mut m = Mat4::identity();
    m.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(q.to_rotation_matrix().matrix());
    m.fixed_view_mut::<3, 1>(0, 3).copy_from(&Vec3::from(t));
    m
}

fn apply(m: &Mat4, p: &Vec3) -> Vec3 {
    (m * p.push(1.0)).xyz()
}

fn rows(m: &[[f64; 4]; 4]) -> Mat4 {
    Mat4::from_fn(|r, c| m[r][c])
}

/// The ego pose at `t_us`: a drive at 5 m/s slowly turning left.
fn ego_pose(t_us: i64) -> ([f64; 3], [f64; 4]) {
    let t = (t_us - T0_US) as f64 * 1e-6;
    let heading = 0.3 + 0.02 * t;
    (
        [
            600.0 + 5.0 * t * 0.3f64.cos(),
            1600.0 + 5.0 * t * 0.3f64.sin(),
            0.0,
        ],
        [(heading / 2.0).cos(), 0.0, 0.0, (heading / 2.0).sin()],
    )
}

/// Camera `c` of the ring: CAM_FRONT's public calibration turned about the ego z axis.
fn camera_calibration(c: usize) -> ([f64; 3], [f64; 4]) {
    if c == 0 {
        return (CAM_FRONT_T, CAM_FRONT_Q);
    }
    let yaw = [0.0, 0.96, 1.92, std::f64::consts::PI, -1.92, -0.96][c];
    let R_front = rigid([0.0; 3], CAM_FRONT_Q)
        .fixed_view::<3, 3>(0, 0)
        .into_owned();
    let R = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw).matrix() * R_front;
    ([1.5 * yaw.cos(), 0.5 * yaw.sin(), 1.55], quat_wxyz(&R))
}

fn camera_offset_us(c: usize) -> i64 {
    [12_000, 4_000, -35_000, -20_000, 21_000, 30_000][c]
}

fn K() -> Matrix3<f64> {
    Matrix3::new(
        K_FX * SCALE,
        0.0,
        K_CX * SCALE,
        0.0,
        K_FX * SCALE,
        K_CY * SCALE,
        0.0,
        0.0,
        1.0,
    )
}

fn jpeg(seed: usize) -> Vec<u8> {
    let mut rgb = Vec::new();
    for y in 0..HEIGHT {
        for x in 0..WIDTH {
            rgb.extend_from_slice(&[
                (seed * 40 % 256) as u8,
                (x * 2) as u8,
                (y * 2 + seed as u32) as u8,
            ]);
        }
    }
    let mut bytes = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, 80)
        .encode(&rgb, WIDTH, HEIGHT, image::ExtendedColorType::Rgb8)
        .unwrap();
    bytes
}

fn write_pcd(path: &Path, points: &[[f32; 5]]) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    let bytes: Vec<u8> = points
        .iter()
        .flatten()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    std::fs::write(path, bytes).unwrap();
}

/// The world point where the ray of CAM_FRONT pixel `pixel` (camera at `T_world_from_camera`)
/// meets the wall 20 m ahead of the camera, facing it.
fn wall_point(T_world_from_camera: &Mat4, pixel: (f64, f64)) -> Vec3 {
    let centre = T_world_from_camera.fixed_view::<3, 1>(0, 3).into_owned();
    let R = T_world_from_camera.fixed_view::<3, 3>(0, 0).into_owned();
    let forward = R * Vec3::z();
    let normal = -Vec3::new(forward.x, forward.y, 0.0).normalize();
    let offset = normal.dot(&(centre - 20.0 * normal));
    let direction = R * (K().try_inverse().unwrap() * Vec3::new(pixel.0, pixel.1, 1.0));
    let t = (offset - normal.dot(&centre)) / normal.dot(&direction);
    centre + t * direction
}

/// The fixture data root and the known answers of scene-0061.
struct Fixture {
    root: PathBuf,
    /// The world points of the marked returns of key frame 1: (key-frame sweep, previous sweep).
    key_point: Vec3,
    sweep_point: Vec3,
}

/// Writes a data root with two scenes (scene-0061: 3 key frames, scene-0103: 2) in v1.0-mini.
fn write_dataroot(root: &Path) -> Fixture {
    let tables = root.join("v1.0-mini");
    std::fs::create_dir_all(&tables).unwrap();
    let log = token(0x10, 0);
    let channels: Vec<&str> = RING
        .iter()
        .copied()
        .chain(["LIDAR_TOP", "RADAR_FRONT"])
        .collect();
    let sensors: Vec<Value> = channels
        .iter()
        .enumerate()
        .map(|(i, channel)| {
            let modality = if channel.starts_with("CAM") {
                "camera"
            } else if *channel == "LIDAR_TOP" {
                "lidar"
            } else {
                "radar"
            };
            json!({"token": token(0x20, i), "channel": channel, "modality": modality})
        })
        .collect();
    let K_rows: Vec<Vec<f64>> = (0..3)
        .map(|r| (0..3).map(|c| K()[(r, c)]).collect())
        .collect();
    let calibrated: Vec<Value> = channels
        .iter()
        .enumerate()
        .map(|(i, channel)| {
            let (t, q, k) = if i < 6 {
                let (t, q) = camera_calibration(i);
                (t, q, json!(K_rows))
            } else if *channel == "LIDAR_TOP" {
                (LIDAR_T, LIDAR_Q, json!([]))
            } else {
                ([3.4, 0.0, 0.5], [1.0, 0.0, 0.0, 0.0], json!([]))
            };
            json!({"token": token(0x30, i), "sensor_token": token(0x20, i), "translation": t, "rotation": q, "camera_intrinsic": k})
        })
        .collect();
    let mut samples = Vec::new();
    let mut sample_data = Vec::new();
    let mut ego_poses = Vec::new();
    let mut scenes = Vec::new();
    let mut key_point = Vec3::zeros();
    let mut sweep_point = Vec3::zeros();
    let T_ego_from_lidar = rigid(LIDAR_T, LIDAR_Q);
    let add_sd = |sample_data: &mut Vec<Value>,
                  ego_poses: &mut Vec<Value>,
                  id: usize,
                  sample: &str,
                  channel: usize,
                  t_us: i64,
                  key: bool,
                  filename: String,
                  prev: String,
                  next: String| {
        let (translation, rotation) = ego_pose(t_us);
        ego_poses.push(json!({"token": token(0x40, id), "timestamp": t_us, "rotation": rotation, "translation": translation}));
        let camera = channel < 6;
        sample_data.push(json!({
            "token": token(0x50, id), "sample_token": sample, "ego_pose_token": token(0x40, id),
            "calibrated_sensor_token": token(0x30, channel), "timestamp": t_us,
            "fileformat": if camera { "jpg" } else { "pcd" }, "is_key_frame": key,
            "height": if camera { HEIGHT } else { 0 }, "width": if camera { WIDTH } else { 0 },
            "filename": filename, "prev": prev, "next": next,
        }));
    };
    let mut sd_id = 0;
    let mut sample_id = 0;
    for (s, (name, count)) in [("scene-0061", 3usize), ("scene-0103", 2usize)]
        .into_iter()
        .enumerate()
    {
        let first = sample_id;
        let scene_t0 = T0_US + s as i64 * 30_000_000;
        // The LIDAR_TOP chain of this scene: sweep, key, sweep, key, … (each sweep 50 ms before its key frame).
        let mut lidar_prev = String::new();
        for k in 0..count {
            let sample = token(0x60, sample_id);
            let t_us = scene_t0 + k as i64 * 500_000;
            samples.push(json!({
                "token": sample, "timestamp": t_us, "scene_token": token(0x70, s),
                "prev": if k == 0 { String::new() } else { token(0x60, sample_id - 1) },
                "next": if k + 1 == count { String::new() } else { token(0x60, sample_id + 1) },
            }));
            for (c, channel) in RING.iter().enumerate() {
                let t_cam = t_us + camera_offset_us(c);
                let filename = format!(
                    "samples/{channel}/n015-2018-07-24-11-22-45+0800__{channel}__{t_cam}.jpg"
                );
                let path = root.join(&filename);
                std::fs::create_dir_all(path.parent().unwrap()).unwrap();
                std::fs::write(&path, jpeg(sample_id * 6 + c)).unwrap();
                add_sd(
                    &mut sample_data,
                    &mut ego_poses,
                    sd_id,
                    &sample,
                    c,
                    t_cam,
                    true,
                    filename,
                    String::new(),
                    String::new(),
                );
                sd_id += 1;
            }
            // A non-key CAM_FRONT image between key frames, which ingest must ignore.
            let t_nonkey = t_us + 250_000;
            let filename = format!(
                "sweeps/CAM_FRONT/n015-2018-07-24-11-22-45+0800__CAM_FRONT__{t_nonkey}.jpg"
            );
            std::fs::create_dir_all(root.join(&filename).parent().unwrap()).unwrap();
            std::fs::write(root.join(&filename), jpeg(999)).unwrap();
            let next_sample = if k + 1 == count {
                sample.clone()
            } else {
                token(0x60, sample_id + 1)
            };
            add_sd(
                &mut sample_data,
                &mut ego_poses,
                sd_id,
                &next_sample,
                0,
                t_nonkey,
                false,
                filename,
                String::new(),
                String::new(),
            );
            sd_id += 1;

            // The sweep 50 ms before the key frame, then the key frame.
            let t_sweep = t_us - 50_000;
            let (sweep_id, key_id) = (sd_id, sd_id + 1);
            let sweep_file = format!(
                "sweeps/LIDAR_TOP/n015-2018-07-24-11-22-45+0800__LIDAR_TOP__{t_sweep}.pcd.bin"
            );
            let key_file = format!(
                "samples/LIDAR_TOP/n015-2018-07-24-11-22-45+0800__LIDAR_TOP__{t_us}.pcd.bin"
            );
            let T_world_from_lidar = |t: i64| {
                let (translation, rotation) = ego_pose(t);
                rigid(translation, rotation) * T_ego_from_lidar
            };
            let mut sweep_points = vec![[1.0f32, 2.0, 0.5, 3.0, 1.0], [-4.0, 7.0, -1.0, 5.0, 2.0]];
            let mut key_points = vec![
                [2.0f32, -3.0, 0.2, 9.0, 4.0],
                [10.0, 1.0, -1.5, 1.0, 20.0],
                [-6.0, -6.0, 0.0, 2.0, 30.0],
            ];
            if s == 0 && k == 1 {
                // The known answers: rays of CAM_FRONT pixels (at the camera's own time) meeting
                // the wall, returned by the key-frame sweep and by the sweep before it.
                let c_time = t_us + camera_offset_us(0);
                let (translation, rotation) = ego_pose(c_time);
                let T_world_from_camera =
                    rigid(translation, rotation) * rigid(CAM_FRONT_T, CAM_FRONT_Q);
                key_point = wall_point(&T_world_from_camera, KEY_PIXEL);
                sweep_point = wall_point(&T_world_from_camera, SWEEP_PIXEL);
                let p = apply(&T_world_from_lidar(t_us).try_inverse().unwrap(), &key_point);
                key_points.push([p.x as f32, p.y as f32, p.z as f32, KEY_MARK, 9.0]);
                let q = apply(
                    &T_world_from_lidar(t_sweep).try_inverse().unwrap(),
                    &sweep_point,
                );
                sweep_points.push([q.x as f32, q.y as f32, q.z as f32, SWEEP_MARK, 11.0]);
            }
            write_pcd(&root.join(&sweep_file), &sweep_points);
            write_pcd(&root.join(&key_file), &key_points);
            add_sd(
                &mut sample_data,
                &mut ego_poses,
                sweep_id,
                &sample,
                6,
                t_sweep,
                false,
                sweep_file,
                lidar_prev.clone(),
                token(0x50, key_id),
            );
            add_sd(
                &mut sample_data,
                &mut ego_poses,
                key_id,
                &sample,
                6,
                t_us,
                true,
                key_file,
                token(0x50, sweep_id),
                if k + 1 == count {
                    String::new()
                } else {
                    token(0x50, key_id + 1)
                },
            );
            lidar_prev = token(0x50, key_id);
            sd_id += 2;
            sample_id += 1;
        }
        scenes.push(json!({
            "token": token(0x70, s), "log_token": log, "nbr_samples": count,
            "first_sample_token": token(0x60, first), "last_sample_token": token(0x60, sample_id - 1),
            "name": name, "description": format!("Fixture drive {s}, wall ahead, peds"),
        }));
    }
    let write = |name: &str, value: Value| {
        std::fs::write(
            tables.join(format!("{name}.json")),
            serde_json::to_vec_pretty(&value).unwrap(),
        )
        .unwrap()
    };
    write("scene", Value::Array(scenes));
    write("sample", Value::Array(samples));
    write("sample_data", Value::Array(sample_data));
    write("ego_pose", Value::Array(ego_poses));
    write("sensor", Value::Array(sensors));
    write("calibrated_sensor", Value::Array(calibrated));
    write(
        "log",
        json!([{"token": log, "logfile": "n015-2018-07-24-11-22-45+0800", "vehicle": "n015", "date_captured": "2018-07-24", "location": "singapore-onenorth"}]),
    );
    write(
        "map",
        json!([{"token": token(0x80, 0), "log_tokens": [log], "category": "semantic_prior", "filename": "maps/fixture.png"}]),
    );
    write(
        "category",
        json!([{"token": token(0x90, 0), "name": "human.pedestrian.adult", "description": "Adult subcategory."}]),
    );
    write(
        "attribute",
        json!([{"token": token(0xa0, 0), "name": "pedestrian.moving", "description": "The human is moving."}]),
    );
    write(
        "visibility",
        json!([{"token": "4", "level": "v80-100", "description": "visibility of whole object is between 80 and 100%"}]),
    );
    write(
        "instance",
        json!([{"token": token(0xb0, 0), "category_token": token(0x90, 0), "nbr_annotations": 1, "first_annotation_token": token(0xc0, 0), "last_annotation_token": token(0xc0, 0)}]),
    );
    write(
        "sample_annotation",
        json!([{
            "token": token(0xc0, 0), "sample_token": token(0x60, 0), "instance_token": token(0xb0, 0), "visibility_token": "4",
            "attribute_tokens": [token(0xa0, 0)], "translation": [610.0, 1605.0, 1.0], "size": [0.6, 0.7, 1.8],
            "rotation": [1.0, 0.0, 0.0, 0.0], "prev": "", "next": "", "num_lidar_pts": 3, "num_radar_pts": 0,
        }]),
    );
    Fixture {
        root: root.to_path_buf(),
        key_point,
        sweep_point,
    }
}

fn run_ok(args: &[&str]) -> String {
    let output = talo(args);
    assert!(output.status.success(), "{}", describe(&output));
    String::from_utf8_lossy(&output.stdout).into_owned()
}

fn pixel_of(scene: &Scene, frame: usize, point: &Vec3) -> (f64, f64) {
    let camera = scene.camera("CAM_FRONT").unwrap();
    let sample = &scene.frames[frame].samples[0];
    let T_world_from_camera =
        rows(sample.T_world_from_ego.as_ref().unwrap()) * rows(&camera.T_ego_from_camera);
    let p = apply(&T_world_from_camera.try_inverse().unwrap(), point);
    assert!(p.z > 0.0);
    (
        camera.intrinsics.fx * p.x / p.z + camera.intrinsics.cx,
        camera.intrinsics.fy * p.y / p.z + camera.intrinsics.cy,
    )
}

fn marked(records: &[f32], fields: usize, mark: f32) -> &[f32] {
    records
        .chunks_exact(fields)
        .find(|r| r[3] == mark)
        .unwrap_or_else(|| panic!("no return with intensity {mark}"))
}

#[test]
fn a_scene_ingests_with_known_answers() {
    let dir = scratch("ingest_nuscenes_scene");
    let fixture = write_dataroot(&dir.join("nuscenes"));
    let scene_dir = dir.join("scene");
    run_ok(&[
        "ingest",
        "nuscenes",
        fixture.root.to_str().unwrap(),
        "--version",
        "v1.0-mini",
        "--scene",
        "scene-0061",
        "-o",
        scene_dir.to_str().unwrap(),
        "-q",
    ]);
    let validate = talo(&["validate", scene_dir.to_str().unwrap()]);
    assert!(validate.status.success(), "{}", describe(&validate));
    let scene = Scene::read(&scene_dir).unwrap();
    assert_eq!(scene.source.dataset, "nuscenes");
    assert_eq!(scene.source.id, "scene-0061");
    let parameters = scene.source.parameters.as_ref().unwrap();
    assert_eq!(parameters["version"], "v1.0-mini");
    assert_eq!(parameters["log"]["location"], "singapore-onenorth");
    let names: Vec<&str> = scene.cameras.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(names, RING);
    for (c, camera) in scene.cameras.iter().enumerate() {
        assert_eq!((camera.width, camera.height), (WIDTH, HEIGHT));
        assert_eq!(camera.distortion.model, DistortionModel::None);
        assert!(
            (camera.intrinsics.fx - K_FX * SCALE).abs() < 1e-12
                && (camera.intrinsics.cy - K_CY * SCALE).abs() < 1e-12
        );
        let (t, q) = camera_calibration(c);
        assert!(
            (rows(&camera.T_ego_from_camera) - rigid(t, q)).norm() < 1e-9,
            "{}",
            camera.name
        );
    }
    // CAM_FRONT's optical axis is the ego's +x (nuScenes cameras are OpenCV already).
    assert!(rows(&scene.cameras[0].T_ego_from_camera)[(0, 2)] > 0.99);

    assert_eq!(scene.frames.len(), 3, "the key frames only");
    for (k, frame) in scene.frames.iter().enumerate() {
        let t_us = T0_US + k as i64 * 500_000;
        assert_eq!(frame.timestamp_ns, t_us * 1000);
        let (translation, rotation) = ego_pose(t_us);
        assert!(
            (rows(&frame.T_world_from_ego) - rigid(translation, rotation)).norm() < 1e-9,
            "the LIDAR_TOP ego pose"
        );
        for (c, sample) in frame.samples.iter().enumerate() {
            let t_cam = t_us + camera_offset_us(c);
            assert_eq!(
                sample.timestamp_ns,
                t_cam * 1000,
                "each image keeps its own time"
            );
            let (translation, rotation) = ego_pose(t_cam);
            assert!(
                (rows(sample.T_world_from_ego.as_ref().unwrap()) - rigid(translation, rotation))
                    .norm()
                    < 1e-9,
                "and its own ego pose"
            );
            let bytes = std::fs::read(scene_dir.join(&sample.image)).unwrap();
            assert!(
                bytes == jpeg(k * 6 + c),
                "{} is the source JPEG",
                sample.image
            );
        }
        let lidar = frame.lidar.as_ref().unwrap();
        assert_eq!(lidar.fields, ["x", "y", "z", "intensity", "ring"]);
        assert_eq!(lidar.num_points, if k == 1 { 4 } else { 3 });
    }
    let lidar = scene.frames[1].lidar.as_ref().unwrap();
    let records = read_lidar(&scene_dir.join(&lidar.path), 5).unwrap();
    let record = marked(&records, 5, KEY_MARK);
    assert_eq!(record[4], 9.0, "ring kept");
    let in_world = apply(
        &rows(&lidar.T_world_from_ego),
        &Vec3::new(record[0] as f64, record[1] as f64, record[2] as f64),
    );
    assert!(
        (in_world - fixture.key_point).norm() < 1e-3,
        "world position {in_world} (expected {})",
        fixture.key_point
    );
    let (u, v) = pixel_of(&scene, 1, &in_world);
    assert!(
        (u - KEY_PIXEL.0).abs() < 1e-3 && (v - KEY_PIXEL.1).abs() < 1e-3,
        "pixel ({u}, {v}) (expected {KEY_PIXEL:?})"
    );
}

#[test]
fn earlier_sweeps_are_accumulated_in_the_key_frame_ego_frame() {
    let dir = scratch("ingest_nuscenes_sweeps");
    let fixture = write_dataroot(&dir.join("nuscenes"));
    let scene_dir = dir.join("scene");
    run_ok(&[
        "ingest",
        "nuscenes",
        fixture.root.to_str().unwrap(),
        "--scene",
        "scene-0061",
        "--lidar-sweeps",
        "3",
        "-o",
        scene_dir.to_str().unwrap(),
        "-q",
    ]);
    let scene = Scene::read(&scene_dir).unwrap();
    let lidar = scene.frames[1].lidar.as_ref().unwrap();
    assert_eq!(
        lidar.fields,
        ["x", "y", "z", "intensity", "ring", "time_lag_s"]
    );
    // Key frame 1 (4 returns) + its sweep (3) + key frame 0 (3).
    assert_eq!(lidar.num_points, 10);
    assert_eq!(
        scene.frames[0].lidar.as_ref().unwrap().num_points,
        3 + 2,
        "the chain starts with the first sweep"
    );
    let records = read_lidar(&scene_dir.join(&lidar.path), 6).unwrap();
    let T = rows(&lidar.T_world_from_ego);
    for (mark, point, lag) in [
        (KEY_MARK, fixture.key_point, 0.0),
        (SWEEP_MARK, fixture.sweep_point, 0.05),
    ] {
        let record = marked(&records, 6, mark);
        let in_world = apply(
            &T,
            &Vec3::new(record[0] as f64, record[1] as f64, record[2] as f64),
        );
        assert!(
            (in_world - point).norm() < 1e-3,
            "mark {mark}: {in_world} (expected {point})"
        );
        assert!(
            (record[5] as f64 - lag).abs() < 1e-6,
            "time lag {}",
            record[5]
        );
    }
    let record = marked(&records, 6, SWEEP_MARK);
    let in_world = apply(
        &T,
        &Vec3::new(record[0] as f64, record[1] as f64, record[2] as f64),
    );
    let (u, v) = pixel_of(&scene, 1, &in_world);
    assert!(
        (u - SWEEP_PIXEL.0).abs() < 1e-3 && (v - SWEEP_PIXEL.1).abs() < 1e-3,
        "pixel ({u}, {v})"
    );
}

#[test]
fn list_prints_the_scenes_and_all_scenes_ingests_each() {
    let dir = scratch("ingest_nuscenes_all");
    let fixture = write_dataroot(&dir.join("nuscenes"));
    let listing = run_ok(&[
        "ingest",
        "nuscenes",
        fixture.root.to_str().unwrap(),
        "--list",
    ]);
    let lines: Vec<&str> = listing.lines().collect();
    assert_eq!(lines.len(), 2, "{listing}");
    assert!(
        lines[0].starts_with("scene-0061\t3\tsingapore-onenorth\tFixture drive 0"),
        "{listing}"
    );
    assert!(lines[1].starts_with("scene-0103\t2\t"), "{listing}");

    let out = dir.join("scenes");
    run_ok(&[
        "ingest",
        "nuscenes",
        fixture.root.to_str().unwrap(),
        "--all-scenes",
        "-o",
        out.to_str().unwrap(),
        "--cameras",
        "CAM_FRONT,CAM_BACK",
        "--no-lidar",
        "-q",
    ]);
    for (name, frames) in [("scene-0061", 3), ("scene-0103", 2)] {
        let scene = talo::scene::validate_scene(&out.join(name)).unwrap();
        assert_eq!(scene.frames.len(), frames);
        assert_eq!(scene.cameras.len(), 2);
        assert!(scene.frames.iter().all(|f| f.lidar.is_none()));
    }
    let second = Scene::read(&out.join("scene-0103")).unwrap();
    assert_eq!(second.frames[0].timestamp_ns, (T0_US + 30_000_000) * 1000);
}

/// The folder holds nothing but `keep`.
fn assert_only(dir: &Path, keep: &[&str]) {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, keep, "files left in {}", dir.display());
}

/// `talo ingest nuscenes ROOT --scene scene-0061 -o SCENE_DIR` is refused ([`common::refuses`]):
/// exit code 2, a message containing every one of `needles`, the data root and the scene folder's
/// parent left as they were.
fn ingest_fails(root: &Path, scene_dir: &Path, needles: &[&str]) -> String {
    common::refuses(
        &[
            "ingest",
            "nuscenes",
            root.to_str().unwrap(),
            "--scene",
            "scene-0061",
            "-o",
            scene_dir.to_str().unwrap(),
            "-q",
        ],
        needles,
        &[root, scene_dir.parent().unwrap()],
    )
}

#[test]
fn a_dangling_token_fails_naming_the_table_the_record_and_the_field() {
    let dir = scratch("ingest_nuscenes_dangling");
    let fixture = write_dataroot(&dir.join("nuscenes"));
    let path = fixture.root.join("v1.0-mini/sample_data.json");
    let original = std::fs::read(&path).unwrap();
    let mut table: Value = serde_json::from_slice(&original).unwrap();
    // The CAM_BACK image of key frame 2 points at a calibrated_sensor that does not exist.
    let record = table
        .as_array_mut()
        .unwrap()
        .iter_mut()
        .find(|r| {
            r["sample_token"] == token(0x60, 2) && r["calibrated_sensor_token"] == token(0x30, 3)
        })
        .unwrap();
    record["calibrated_sensor_token"] = json!(token(0x30, 99));
    let record_token = record["token"].as_str().unwrap().to_string();
    std::fs::write(&path, serde_json::to_vec(&table).unwrap()).unwrap();
    ingest_fails(
        &fixture.root,
        &dir.join("scene"),
        &[
            "sample_data.json",
            &record_token,
            "calibrated_sensor_token",
            &token(0x30, 99),
            "calibrated_sensor.json",
        ],
    );
    assert_only(&dir, &["nuscenes"]);

    // A sample whose next sample is missing from sample.json.
    std::fs::write(&path, &original).unwrap();
    let samples_path = fixture.root.join("v1.0-mini/sample.json");
    let mut samples: Value =
        serde_json::from_slice(&std::fs::read(&samples_path).unwrap()).unwrap();
    samples[0]["next"] = json!(token(0x60, 77));
    std::fs::write(&samples_path, serde_json::to_vec(&samples).unwrap()).unwrap();
    ingest_fails(
        &fixture.root,
        &dir.join("scene"),
        &["sample.json", &token(0x60, 0), "next", &token(0x60, 77)],
    );
    assert_only(&dir, &["nuscenes"]);
}

#[test]
fn a_missing_image_file_fails_naming_the_file_and_the_record() {
    let dir = scratch("ingest_nuscenes_missing_image");
    let fixture = write_dataroot(&dir.join("nuscenes"));
    let t_cam = T0_US + 2 * 500_000 + camera_offset_us(3);
    let missing = format!("samples/CAM_BACK/n015-2018-07-24-11-22-45+0800__CAM_BACK__{t_cam}.jpg");
    std::fs::remove_file(fixture.root.join(&missing)).unwrap();
    ingest_fails(
        &fixture.root,
        &dir.join("scene"),
        &[&missing, "sample_data record"],
    );
    assert_only(&dir, &["nuscenes"]);
}

#[test]
fn a_table_missing_a_field_or_a_broken_sweep_fails_naming_the_file() {
    let dir = scratch("ingest_nuscenes_bad_files");
    let fixture = write_dataroot(&dir.join("nuscenes"));
    let sweep = fixture.root.join(format!(
        "samples/LIDAR_TOP/n015-2018-07-24-11-22-45+0800__LIDAR_TOP__{}.pcd.bin",
        T0_US
    ));
    let mut bytes = std::fs::read(&sweep).unwrap();
    bytes.truncate(bytes.len() - 3);
    std::fs::write(&sweep, bytes).unwrap();
    ingest_fails(
        &fixture.root,
        &dir.join("scene"),
        &["LIDAR_TOP", ".pcd.bin", "20-byte points"],
    );
    assert_only(&dir, &["nuscenes"]);
    let unknown = talo(&[
        "ingest",
        "nuscenes",
        fixture.root.to_str().unwrap(),
        "--scene",
        "scene-9999",
        "-o",
        dir.join("scene").to_str().unwrap(),
    ]);
    assert_eq!(unknown.status.code(), Some(2), "{}", describe(&unknown));
    assert!(
        String::from_utf8_lossy(&unknown.stderr)
            .contains("no scene named \"scene-9999\" (expected one of scene-0061, scene-0103"),
        "{}",
        describe(&unknown)
    );

    let path = fixture.root.join("v1.0-mini/ego_pose.json");
    let mut table: Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    table[3].as_object_mut().unwrap().remove("rotation");
    std::fs::write(&path, serde_json::to_vec_pretty(&table).unwrap()).unwrap();
    ingest_fails(
        &fixture.root,
        &dir.join("scene"),
        &["ego_pose.json", "missing field `rotation`"],
    );
    assert_only(&dir, &["nuscenes"]);
}

/// Regression (issue 15, defect 5): a `sample_data` filename with `../` or an absolute path was
/// read from outside the data root; both are refused, naming the table, the record and the field.
#[test]
fn a_filename_outside_the_data_root_is_refused() {
    let dir = scratch("ingest_nuscenes_outside");
    let fixture = write_dataroot(&dir.join("nuscenes"));
    let outside = dir.join("outside.jpg");
    std::fs::write(&outside, jpeg(7)).unwrap();
    let path = fixture.root.join("v1.0-mini/sample_data.json");
    let original: Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    for filename in ["../outside.jpg", outside.to_str().unwrap()] {
        let mut table = original.clone();
        let record = table
            .as_array_mut()
            .unwrap()
            .iter_mut()
            .find(|r| {
                r["sample_token"] == token(0x60, 1)
                    && r["filename"].as_str().unwrap().contains("CAM_BACK__")
            })
            .unwrap();
        record["filename"] = json!(filename);
        let record_token = record["token"].as_str().unwrap().to_string();
        std::fs::write(&path, serde_json::to_vec(&table).unwrap()).unwrap();
        let scene_dir = dir.join("scene");
        common::refuses(
            &[
                "-q",
                "ingest",
                "nuscenes",
                fixture.root.to_str().unwrap(),
                "--scene",
                "scene-0061",
                "-o",
                scene_dir.to_str().unwrap(),
            ],
            &[
                "sample_data.json",
                &record_token,
                "filename",
                filename,
                "data root",
            ],
            &[&scene_dir],
        );
        assert_only(&dir, &["nuscenes", "outside.jpg"]);
    }
}

#[test]
fn two_key_frames_of_a_channel_or_two_scenes_of_a_name_are_refused() {
    let dir = scratch("ingest_nuscenes_duplicates");
    let fixture = write_dataroot(&dir.join("nuscenes"));
    // A second CAM_BACK key frame in sample 1: which image is the frame's would be a guess.
    let path = fixture.root.join("v1.0-mini/sample_data.json");
    let original = std::fs::read(&path).unwrap();
    let mut table: Value = serde_json::from_slice(&original).unwrap();
    let records = table.as_array_mut().unwrap();
    let first = records
        .iter()
        .find(|r| {
            r["sample_token"] == token(0x60, 1)
                && r["is_key_frame"] == json!(true)
                && r["filename"].as_str().unwrap().contains("CAM_BACK__")
        })
        .unwrap()
        .clone();
    let mut second = first.clone();
    second["token"] = json!(token(0x77, 1));
    records.push(second);
    std::fs::write(&path, serde_json::to_vec(&table).unwrap()).unwrap();
    ingest_fails(
        &fixture.root,
        &dir.join("scene"),
        &[
            "sample.json",
            &token(0x60, 1),
            "two CAM_BACK key frames",
            first["token"].as_str().unwrap(),
            &token(0x77, 1),
        ],
    );
    assert_only(&dir, &["nuscenes"]);

    // Two scenes named scene-0061: `--scene scene-0061` would pick one silently.
    std::fs::write(&path, &original).unwrap();
    let scenes_path = fixture.root.join("v1.0-mini/scene.json");
    let mut scenes: Value = serde_json::from_slice(&std::fs::read(&scenes_path).unwrap()).unwrap();
    scenes[1]["name"] = json!("scene-0061");
    std::fs::write(&scenes_path, serde_json::to_vec(&scenes).unwrap()).unwrap();
    ingest_fails(
        &fixture.root,
        &dir.join("scene"),
        &["scene.json", "two scenes named \"scene-0061\""],
    );
    assert_only(&dir, &["nuscenes"]);
}

#[test]
fn a_non_positive_focal_length_fails_naming_the_calibrated_sensor_record() {
    let dir = scratch("ingest_nuscenes_focal");
    let fixture = write_dataroot(&dir.join("nuscenes"));
    let path = fixture.root.join("v1.0-mini/calibrated_sensor.json");
    let mut table: Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    let record = table
        .as_array_mut()
        .unwrap()
        .iter_mut()
        .find(|r| {
            r["camera_intrinsic"]
                .as_array()
                .is_some_and(|k| !k.is_empty())
        })
        .unwrap();
    record["camera_intrinsic"][1][1] = json!(-5.0);
    let record_token = record["token"].as_str().unwrap().to_string();
    std::fs::write(&path, serde_json::to_vec(&table).unwrap()).unwrap();
    let stderr = ingest_fails(
        &fixture.root,
        &dir.join("scene"),
        &[
            "calibrated_sensor.json",
            &record_token,
            "camera_intrinsic",
            "positive focal lengths",
        ],
    );
    assert!(!stderr.contains("cameras["), "{stderr}");
    assert_only(&dir, &["nuscenes"]);
}
