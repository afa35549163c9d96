//! `talo ingest waymo`: fixtures written here (a v1 TFRecord of prost-encoded frames with zlib
//! range images, v2 parquet components in the official schema) ingest with known answers — a
//! LiDAR return on a known wall lands at its world position and projects into the FRONT camera
//! pixel Waymo's camera model gives — the real sample files read, and bad inputs fail with exit
//! code 2, naming the file and the record or column, leaving no scene folder behind.
#![allow(non_snake_case)]

mod common;
mod waymo_fixtures;

use std::path::{Path, PathBuf};

use common::{describe, scratch, talo};
use nalgebra::{Matrix4, Vector3};
use prost::Message;
use talo::ingest::waymo::{proto, tfrecord, v2};
use talo::scene::{DistortionModel, Scene, read_lidar};
use waymo_fixtures::*;

const REAL_V1: &str = "../shared/data/waymo/v1/pvps_data_one_frame.tfrecord";
const REAL_V2_POSE: &str =
    "../shared/data/waymo/v2/vehicle_pose/10023947602400723454_1120_000_1140_000.parquet";
const MOCK_V2: &str = "../shared/data/waymo/v2-mock";

fn ingest_ok(args: &[&str]) {
    let output = talo(args);
    assert!(output.status.success(), "{}", describe(&output));
}

fn rows(m: &[[f64; 4]; 4]) -> Matrix4<f64> {
    Matrix4::from_fn(|r, c| m[r][c])
}

fn real(path: &str) -> Option<PathBuf> {
    let path = PathBuf::from(path);
    if path.exists() {
        Some(path)
    } else {
        eprintln!(
            "skipped: {} is absent (the shared real sample files, ../shared/data)",
            path.display()
        );
        None
    }
}

/// The folder holds nothing but `keep` (no scene folder, no partial folder).
fn assert_only(dir: &Path, keep: &[&str]) {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    let mut keep: Vec<String> = keep.iter().map(|s| s.to_string()).collect();
    keep.sort();
    assert_eq!(names, keep, "files left in {}", dir.display());
}

/// Checks an ingested fixture scene against the segment it came from; `kept` are the source
/// frames of the scene's frames.
fn check_scene(scene_dir: &Path, segment: &Segment, kept: &[usize], lidar: bool) {
    let scene = Scene::read(scene_dir).unwrap();
    assert_eq!(scene.source.dataset, "waymo");
    assert_eq!(scene.source.id, SEGMENT_NAME);
    assert!(scene.source.tool.starts_with("talo "));
    assert_eq!(scene.frames.len(), kept.len());
    let names: Vec<&str> = scene.cameras.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "FRONT",
            "FRONT_LEFT",
            "FRONT_RIGHT",
            "SIDE_LEFT",
            "SIDE_RIGHT"
        ]
    );
    for (camera, spec) in scene.cameras.iter().zip(&segment.cameras) {
        assert_eq!((camera.width, camera.height), (spec.width, spec.height));
        let [f_u, f_v, c_u, c_v, k1, k2, p1, p2, k3] = spec.intrinsic;
        assert_eq!(
            [
                camera.intrinsics.fx,
                camera.intrinsics.fy,
                camera.intrinsics.cx,
                camera.intrinsics.cy
            ],
            [f_u, f_v, c_u, c_v]
        );
        assert_eq!(camera.distortion.model, DistortionModel::Opencv);
        assert_eq!(camera.distortion.coefficients, vec![k1, k2, p1, p2, k3]);
    }
    for (frame, &k) in scene.frames.iter().zip(kept) {
        let source = &segment.frames[k];
        assert_eq!(frame.timestamp_ns, source.timestamp_micros * 1000);
        assert!((rows(&frame.T_world_from_ego) - source.T_world_from_vehicle).norm() < 1e-9);
        for (sample, image) in frame.samples.iter().zip(&source.images) {
            let bytes = std::fs::read(scene_dir.join(&sample.image)).unwrap();
            assert!(
                bytes == image.jpeg,
                "{} differs from the source JPEG",
                sample.image
            );
            assert_eq!(
                sample.timestamp_ns,
                (image.pose_timestamp_s * 1e9).round() as i64
            );
            let T = rows(sample.T_world_from_ego.as_ref().expect("a per-image pose"));
            assert!((T - image.T_world_from_vehicle).norm() < 1e-9);
        }
        match (&frame.lidar, lidar) {
            (None, false) => {}
            (Some(_), true) => check_known_answers(scene_dir, &scene, frame, segment, k),
            (got, _) => panic!("lidar {got:?}, expected lidar: {lidar}"),
        }
    }
}

/// The marked LiDAR returns land on the wall where the fixture put them and project into the
/// FRONT camera's pixel by Waymo's camera model (pinhole part; the distortion is carried as data).
fn check_known_answers(
    scene_dir: &Path,
    scene: &Scene,
    frame: &talo::scene::Frame,
    segment: &Segment,
    k: usize,
) {
    let lidar = frame.lidar.as_ref().unwrap();
    assert_eq!(
        lidar.fields,
        ["x", "y", "z", "intensity", "elongation", "laser"]
    );
    assert_eq!(lidar.timestamp_ns, frame.timestamp_ns);
    let records = read_lidar(&scene_dir.join(&lidar.path), 6).unwrap();
    // Three ordinary returns and one marked return per laser.
    assert_eq!(lidar.num_points, 8);
    assert_eq!(records.len(), 8 * 6);
    let T_world_from_ego = rows(&lidar.T_world_from_ego);
    let camera = scene.camera("FRONT").unwrap();
    let sample = &frame.samples[0];
    let T_world_from_camera =
        rows(sample.T_world_from_ego.as_ref().unwrap()) * rows(&camera.T_ego_from_camera);
    let T_camera_from_world = T_world_from_camera.try_inverse().unwrap();
    let t_s = k as f64 * 0.1;
    for (mark, laser_id, pixel, T_pose) in [
        (MARK_TOP, 1i8, TOP_PIXEL, T_world_from_vehicle_of_pixel(t_s)),
        (
            MARK_FRONT,
            2i8,
            FRONT_LASER_PIXEL,
            segment.frames[k].T_world_from_vehicle,
        ),
    ] {
        let record = records
            .chunks_exact(6)
            .find(|r| r[3] == mark)
            .unwrap_or_else(|| panic!("no return with intensity {mark}"));
        assert_eq!(record[5], laser_id as f32);
        let laser = segment.lasers.iter().find(|l| l.id == laser_id).unwrap();
        let range = range_to_wall(laser, pixel.0, pixel.1, &T_pose);
        let expected = hit(laser, pixel.0, pixel.1, range, &T_pose);
        let n = Vector3::from(WALL_NORMAL);
        assert!(
            (n.dot(&expected) - WALL_OFFSET_M).abs() < 1e-3,
            "the fixture's hit is on the wall"
        );
        let in_world = apply(
            &T_world_from_ego,
            &Vector3::new(record[0] as f64, record[1] as f64, record[2] as f64),
        );
        assert!(
            (in_world - expected).norm() < 2e-3,
            "laser {laser_id}: world position {in_world} (expected {expected} on the wall)"
        );
        let image = &segment.frames[k].images[0];
        let (u_expected, v_expected) =
            waymo_pixel(&segment.cameras[0], &image.T_world_from_vehicle, &expected);
        assert!(u_expected > 0.0 && u_expected < 64.0 && v_expected > 0.0 && v_expected < 48.0);
        let p = apply(&T_camera_from_world, &in_world);
        assert!(p.z > 0.0, "in front of the camera (OpenCV z forward)");
        let u = camera.intrinsics.fx * p.x / p.z + camera.intrinsics.cx;
        let v = camera.intrinsics.fy * p.y / p.z + camera.intrinsics.cy;
        assert!(
            (u - u_expected).abs() < 1e-3 && (v - v_expected).abs() < 1e-3,
            "laser {laser_id}: pixel ({u}, {v}) (expected ({u_expected}, {v_expected}))"
        );
    }
}

#[test]
fn v1_tfrecord_ingests_with_known_answers() {
    let dir = scratch("ingest_waymo_v1");
    let segment = segment(10);
    let input = dir.join("segment.tfrecord");
    write_v1(&segment, &input);
    let scene_dir = dir.join("scene");
    ingest_ok(&[
        "ingest",
        "waymo",
        input.to_str().unwrap(),
        "-o",
        scene_dir.to_str().unwrap(),
        "-q",
    ]);
    check_scene(&scene_dir, &segment, &[0, 5], true);
    let validate = talo(&["validate", scene_dir.to_str().unwrap()]);
    assert!(validate.status.success(), "{}", describe(&validate));
    let scene = Scene::read(&scene_dir).unwrap();
    let parameters = scene.source.parameters.unwrap();
    assert_eq!(parameters["format"], "v1");
    assert_eq!(parameters["lidar_top_motion_compensated"], true);
}

#[test]
fn v2_parquet_ingests_with_known_answers() {
    let dir = scratch("ingest_waymo_v2");
    let segment = segment(10);
    let input = dir.join("training");
    write_v2(
        &segment,
        &input,
        &V2Style {
            row_group_rows: 3,
            reversed_lidar_pose: true,
            ..V2Style::default()
        },
    );
    let scene_dir = dir.join("scene");
    ingest_ok(&[
        "ingest",
        "waymo",
        input.to_str().unwrap(),
        "--segment",
        SEGMENT_NAME,
        "-o",
        scene_dir.to_str().unwrap(),
        "-q",
    ]);
    check_scene(&scene_dir, &segment, &[0, 5], true);
    let parameters = Scene::read(&scene_dir).unwrap().source.parameters.unwrap();
    assert_eq!(parameters["format"], "v2");
    assert_eq!(parameters["lidar_top_motion_compensated"], true);
}

#[test]
fn v1_and_v2_of_one_segment_give_the_same_scene() {
    let dir = scratch("ingest_waymo_same");
    let segment = segment(6);
    write_v1(&segment, &dir.join("segment.tfrecord"));
    write_v2(
        &segment,
        &dir.join("v2"),
        &V2Style {
            row_group_rows: 4,
            compression: Some(parquet::basic::Compression::SNAPPY),
            ..V2Style::default()
        },
    );
    for (input, out) in [("segment.tfrecord", "from_v1"), ("v2", "from_v2")] {
        ingest_ok(&[
            "ingest",
            "waymo",
            dir.join(input).to_str().unwrap(),
            "-o",
            dir.join(out).to_str().unwrap(),
            "--hz",
            "5",
            "-q",
        ]);
    }
    let (a, b) = (
        Scene::read(&dir.join("from_v1")).unwrap(),
        Scene::read(&dir.join("from_v2")).unwrap(),
    );
    assert_eq!(a.cameras, b.cameras);
    assert_eq!(a.frames, b.frames);
    assert_eq!(a.frames.len(), 3);
    for frame in &a.frames {
        let path = &frame.lidar.as_ref().unwrap().path;
        assert_eq!(
            std::fs::read(dir.join("from_v1").join(path)).unwrap(),
            std::fs::read(dir.join("from_v2").join(path)).unwrap()
        );
    }
}

#[test]
fn v2_accepts_f32_transforms_and_string_camera_names() {
    let dir = scratch("ingest_waymo_v2_variants");
    let segment = segment(10);
    let input = dir.join("v2");
    write_v2(
        &segment,
        &input,
        &V2Style {
            f32_transforms: true,
            string_camera_names: true,
            row_group_rows: 5,
            ..V2Style::default()
        },
    );
    let scene_dir = dir.join("scene");
    ingest_ok(&[
        "ingest",
        "waymo",
        input.to_str().unwrap(),
        "-o",
        scene_dir.to_str().unwrap(),
        "--hz",
        "5",
        "--cameras",
        "SIDE_LEFT,front",
        "-q",
    ]);
    let scene = Scene::read(&scene_dir).unwrap();
    let names: Vec<&str> = scene.cameras.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(names, ["SIDE_LEFT", "FRONT"]);
    assert_eq!(scene.frames.len(), 5);
    assert_eq!(
        scene.frames[1].timestamp_ns,
        segment.frames[2].timestamp_micros * 1000
    );
    let T = rows(&scene.frames[1].T_world_from_ego);
    assert!(
        (T - segment.frames[2].T_world_from_vehicle).norm() < 1e-4,
        "f32 precision"
    );
    let bytes = std::fs::read(scene_dir.join(&scene.frames[1].samples[0].image)).unwrap();
    assert!(
        bytes == segment.frames[2].images[3].jpeg,
        "SIDE_LEFT of frame 2"
    );
}

#[test]
fn no_lidar_writes_no_sweeps_and_a_missing_lidar_component_is_noted() {
    let dir = scratch("ingest_waymo_no_lidar");
    let segment = segment(5);
    write_v1(&segment, &dir.join("segment.tfrecord"));
    let scene_dir = dir.join("scene");
    ingest_ok(&[
        "ingest",
        "waymo",
        dir.join("segment.tfrecord").to_str().unwrap(),
        "-o",
        scene_dir.to_str().unwrap(),
        "--no-lidar",
        "--hz",
        "10",
        "-q",
    ]);
    check_scene(&scene_dir, &segment, &[0, 1, 2, 3, 4], false);
    assert!(!scene_dir.join("lidar").exists());

    let v2_dir = dir.join("v2");
    write_v2(
        &segment,
        &v2_dir,
        &V2Style {
            no_lidar: true,
            row_group_rows: 10,
            ..V2Style::default()
        },
    );
    let scene_dir = dir.join("scene_v2");
    ingest_ok(&[
        "ingest",
        "waymo",
        v2_dir.to_str().unwrap(),
        "-o",
        scene_dir.to_str().unwrap(),
        "-q",
    ]);
    let scene = Scene::read(&scene_dir).unwrap();
    assert!(scene.frames.iter().all(|f| f.lidar.is_none()));
    let notes = scene.source.parameters.unwrap()["notes"].to_string();
    assert!(notes.contains("no lidar component"), "{notes}");
}

#[test]
fn rerunning_replaces_an_earlier_scene_but_never_an_unrelated_folder() {
    let dir = scratch("ingest_waymo_replace");
    let segment = segment(5);
    let input = dir.join("segment.tfrecord");
    write_v1(&segment, &input);
    let scene_dir = dir.join("scene");
    ingest_ok(&[
        "ingest",
        "waymo",
        input.to_str().unwrap(),
        "-o",
        scene_dir.to_str().unwrap(),
        "--hz",
        "10",
        "-q",
    ]);
    ingest_ok(&[
        "ingest",
        "waymo",
        input.to_str().unwrap(),
        "-o",
        scene_dir.to_str().unwrap(),
        "--hz",
        "5",
        "-q",
    ]);
    assert_eq!(Scene::read(&scene_dir).unwrap().frames.len(), 3);
    assert!(
        !scene_dir.join("images/FRONT/000004.jpg").exists(),
        "the earlier scene's files are gone"
    );

    let unrelated = dir.join("notes");
    std::fs::create_dir(&unrelated).unwrap();
    std::fs::write(unrelated.join("keep.txt"), "mine").unwrap();
    let output = talo(&[
        "ingest",
        "waymo",
        input.to_str().unwrap(),
        "-o",
        unrelated.to_str().unwrap(),
        "-q",
    ]);
    assert_eq!(output.status.code(), Some(2), "{}", describe(&output));
    assert!(unrelated.join("keep.txt").exists());
    assert_only(&dir, &["notes", "scene", "segment.tfrecord"]);
}

/// Runs an ingest that must be refused ([`common::refuses`]: exit code 2, a message containing
/// every one of `needles`, `dir` left as it was), and `dir` must hold only `keep`.
fn ingest_fails(args: &[&str], needles: &[&str], dir: &Path, keep: &[&str]) -> String {
    let stderr = common::refuses(args, needles, &[dir]);
    assert_only(dir, keep);
    stderr
}

#[test]
fn a_truncated_tfrecord_fails_naming_the_file_and_the_record_offset() {
    let dir = scratch("ingest_waymo_truncated");
    let segment = segment(3);
    let input = dir.join("segment.tfrecord");
    write_v1(&segment, &input);
    let bytes = std::fs::read(&input).unwrap();
    let first = 12 + v1_frame(&segment, 0).encode_to_vec().len() as u64 + 4;
    let second = first + 12 + v1_frame(&segment, 1).encode_to_vec().len() as u64 + 4;
    std::fs::write(&input, &bytes[..bytes.len() - 100]).unwrap();
    let scene_dir = dir.join("scene");
    ingest_fails(
        &[
            "ingest",
            "waymo",
            input.to_str().unwrap(),
            "-o",
            scene_dir.to_str().unwrap(),
            "--hz",
            "10",
            "-q",
        ],
        &[
            "segment.tfrecord",
            &format!("byte offset {second}"),
            "truncated",
        ],
        &dir,
        &["segment.tfrecord"],
    );

    // A flipped byte inside the second record's data fails its checksum.
    let mut corrupt = bytes.clone();
    corrupt[(first + 12 + 40) as usize] ^= 0x10;
    std::fs::write(&input, &corrupt).unwrap();
    ingest_fails(
        &[
            "ingest",
            "waymo",
            input.to_str().unwrap(),
            "-o",
            scene_dir.to_str().unwrap(),
            "-q",
        ],
        &[
            "segment.tfrecord",
            &format!("byte offset {first}"),
            "checksum",
        ],
        &dir,
        &["segment.tfrecord"],
    );
}

#[test]
fn a_parquet_file_missing_a_required_column_fails_naming_the_file_and_the_column() {
    let dir = scratch("ingest_waymo_missing_column");
    let segment = segment(3);
    for (component, column) in [
        ("camera_image", "[CameraImageComponent].pose.transform"),
        (
            "camera_calibration",
            "[CameraCalibrationComponent].intrinsic.f_u",
        ),
        ("lidar", "[LiDARComponent].range_image_return1.shape"),
    ] {
        let input = dir.join("v2");
        let _ = std::fs::remove_dir_all(&input);
        write_v2(
            &segment,
            &input,
            &V2Style {
                omit: Some((component, column)),
                row_group_rows: 8,
                ..V2Style::default()
            },
        );
        let scene_dir = dir.join("scene");
        ingest_fails(
            &[
                "ingest",
                "waymo",
                input.to_str().unwrap(),
                "-o",
                scene_dir.to_str().unwrap(),
                "-q",
            ],
            &[
                &format!("{component}/{SEGMENT_NAME}.parquet"),
                &format!("missing column `{column}`"),
            ],
            &dir,
            &["v2"],
        );
    }
}

#[test]
fn a_missing_camera_or_segment_fails_naming_what_is_missing() {
    let dir = scratch("ingest_waymo_missing");
    let segment = segment(3);
    let input = dir.join("v2");
    write_v2(
        &segment,
        &input,
        &V2Style {
            row_group_rows: 8,
            ..V2Style::default()
        },
    );
    let scene_dir = dir.join("scene");
    ingest_fails(
        &[
            "ingest",
            "waymo",
            input.to_str().unwrap(),
            "-o",
            scene_dir.to_str().unwrap(),
            "--cameras",
            "FRONT,REAR",
            "-q",
        ],
        &["camera_calibration", "no calibration of camera REAR"],
        &dir,
        &["v2"],
    );
    ingest_fails(
        &[
            "ingest",
            "waymo",
            input.to_str().unwrap(),
            "-o",
            scene_dir.to_str().unwrap(),
            "--segment",
            "other_segment",
            "-q",
        ],
        &["no camera_image component for segment other_segment"],
        &dir,
        &["v2"],
    );
    ingest_fails(
        &[
            "ingest",
            "waymo",
            input.to_str().unwrap(),
            "-o",
            scene_dir.to_str().unwrap(),
            "--hz",
            "3",
            "-q",
        ],
        &["--hz 3", "divisor of 10"],
        &dir,
        &["v2"],
    );
}

#[test]
fn the_real_v1_frame_ingests_with_its_cameras_calibrations_and_jpeg_bytes() {
    let Some(input) = real(REAL_V1) else { return };
    let dir = scratch("ingest_waymo_real_v1");
    let scene_dir = dir.join("scene");
    ingest_ok(&[
        "ingest",
        "waymo",
        input.to_str().unwrap(),
        "-o",
        scene_dir.to_str().unwrap(),
        "-q",
    ]);
    let scene = Scene::read(&scene_dir).unwrap();
    assert_eq!(scene.source.id, "1024360143612057520_3580_000_3600_000");
    assert_eq!(scene.frames.len(), 1);
    assert!(
        scene.frames[0].lidar.is_none(),
        "the real frame's range images are empty"
    );

    // The frame decoded independently of the ingest, with the proto structs.
    let bytes = std::fs::read(&input).unwrap();
    let record = tfrecord::TfRecordReader::new(bytes.as_slice())
        .next_record()
        .unwrap()
        .unwrap();
    let frame = proto::Frame::decode(record.data.as_slice()).unwrap();
    let context = frame.context.unwrap();
    let sizes: Vec<(&str, u32, u32)> = scene
        .cameras
        .iter()
        .map(|c| (c.name.as_str(), c.width, c.height))
        .collect();
    assert_eq!(
        sizes,
        [
            ("FRONT", 1920, 1280),
            ("FRONT_LEFT", 1920, 1280),
            ("FRONT_RIGHT", 1920, 1280),
            ("SIDE_LEFT", 1920, 886),
            ("SIDE_RIGHT", 1920, 886)
        ]
    );
    for (id, camera) in (1..=5).zip(&scene.cameras) {
        let calibration = context
            .camera_calibrations
            .iter()
            .find(|c| c.name == Some(id))
            .unwrap();
        let i = &calibration.intrinsic;
        assert_eq!(
            [
                camera.intrinsics.fx,
                camera.intrinsics.fy,
                camera.intrinsics.cx,
                camera.intrinsics.cy
            ],
            [i[0], i[1], i[2], i[3]]
        );
        assert_eq!(camera.distortion.coefficients, i[4..9].to_vec());
        let image = frame.images.iter().find(|im| im.name == Some(id)).unwrap();
        let written =
            std::fs::read(scene_dir.join(&scene.frames[0].samples[(id - 1) as usize].image))
                .unwrap();
        assert!(
            &written == image.image.as_ref().unwrap(),
            "{}: the JPEG bytes are copied as they are",
            camera.name
        );
        assert_eq!(
            scene.frames[0].samples[(id - 1) as usize].timestamp_ns,
            (image.pose_timestamp.unwrap() * 1e9).round() as i64
        );
    }
    // After the axis conversion the FRONT camera's optical axis (OpenCV z) points along ego +x.
    let T = rows(&scene.cameras[0].T_ego_from_camera);
    let optical_axis = T.fixed_view::<3, 1>(0, 2).into_owned();
    assert!(optical_axis.x > 0.99, "FRONT optical axis {optical_axis}");
    let down = T.fixed_view::<3, 1>(0, 1).into_owned();
    assert!(down.z < -0.99, "FRONT image down {down}");
    let validate = talo(&["validate", scene_dir.to_str().unwrap()]);
    assert!(validate.status.success(), "{}", describe(&validate));
}

#[test]
fn the_real_v2_vehicle_pose_file_reads_with_its_f32_transforms() {
    let Some(path) = real(REAL_V2_POSE) else {
        return;
    };
    let poses = v2::read_vehicle_poses(&path, None).unwrap();
    assert_eq!(poses.len(), 199);
    assert!(
        poses
            .windows(2)
            .all(|w| w[1].0 - w[0].0 > 90_000 && w[1].0 - w[0].0 < 110_000),
        "10 Hz"
    );
    let travelled: f64 = poses
        .windows(2)
        .map(|w| (w[1].1.translation - w[0].1.translation).norm())
        .sum();
    assert!(
        travelled > 1.0 && travelled < 600.0,
        "a 20 s drive: {travelled} m"
    );
}

#[test]
fn the_mock_v2_files_read_with_their_schema() {
    let Some(dir) = real(MOCK_V2) else { return };
    let poses = v2::read_vehicle_poses(&dir.join("vehicle_pose.parquet"), None).unwrap();
    assert!(!poses.is_empty());
    let (cameras, notes) =
        v2::read_camera_calibrations(&dir.join("camera_calibration.parquet"), None).unwrap();
    assert_eq!(cameras.len(), 5, "{cameras:?}");
    for camera in &cameras {
        assert!(camera.width > 0 && camera.height > 0 && camera.intrinsic[0] > 0.0);
    }
    // The mock file has f_u and f_v but no c_u, c_v or distortion columns: noted, not guessed silently.
    assert!(notes.iter().any(|n| n.contains("c_u")), "{notes:?}");
    let lasers = v2::read_lidar_calibrations(&dir.join("lidar_calibration.parquet"), None).unwrap();
    assert_eq!(lasers.len(), 5, "{lasers:?}");
    assert!(lasers.iter().any(|l| l.laser == 1));
}

/// Writes the benchmark inputs (a full-size 199-frame segment as v1 and v2) into
/// `$TALO_BENCH_DIR` (see README, `talo ingest waymo`). Ignored by default: `TALO_BENCH_DIR=DIR
/// cargo test --test ingest_waymo -- --ignored generate_benchmark_inputs` (about 5 minutes).
#[test]
#[ignore]
fn generate_benchmark_inputs() {
    let dir = PathBuf::from(
        std::env::var("TALO_BENCH_DIR").expect("TALO_BENCH_DIR, the folder to write"),
    );
    std::fs::create_dir_all(&dir).unwrap();
    let segment = waymo_fixtures::full_size_segment(199);
    write_v1(&segment, &dir.join("segment.tfrecord"));
    write_v2(
        &segment,
        &dir.join("v2"),
        &V2Style {
            row_group_rows: 20,
            compression: Some(parquet::basic::Compression::SNAPPY),
            ..V2Style::default()
        },
    );
}

#[test]
fn a_repeated_tfrecord_frame_is_refused_even_between_the_frames_kept() {
    let dir = scratch("ingest_waymo_repeated_frame");
    let segment = segment(6);
    let input = dir.join("segment.tfrecord");
    // Frame 1 twice: at 2 Hz (every fifth record kept) the copy is not kept itself, but it shifts
    // which frames are.
    let mut out = std::io::BufWriter::new(std::fs::File::create(&input).unwrap());
    for k in [0, 1, 1, 2, 3, 4, 5] {
        tfrecord::write_record(&mut out, &v1_frame(&segment, k).encode_to_vec()).unwrap();
    }
    std::io::Write::flush(&mut out).unwrap();
    drop(out);
    let scene_dir = dir.join("scene");
    ingest_fails(
        &[
            "ingest",
            "waymo",
            input.to_str().unwrap(),
            "-o",
            scene_dir.to_str().unwrap(),
            "-q",
        ],
        &[
            "segment.tfrecord",
            "record 2",
            "timestamp_micros",
            "repeated or out-of-order frame",
        ],
        &dir,
        &["segment.tfrecord"],
    );
}

#[test]
fn a_non_positive_focal_length_fails_naming_the_input_field_not_the_scene_field() {
    let dir = scratch("ingest_waymo_focal");
    let mut segment = segment(3);
    segment.cameras[0].intrinsic[0] = 0.0;
    let camera = segment.cameras[0].name;
    let v1 = dir.join("segment.tfrecord");
    write_v1(&segment, &v1);
    let v2_dir = dir.join("v2");
    write_v2(
        &segment,
        &v2_dir,
        &V2Style {
            row_group_rows: 8,
            ..V2Style::default()
        },
    );
    let scene_dir = dir.join("scene");
    for (input, needles) in [
        (
            &v1,
            vec![
                "segment.tfrecord".to_string(),
                format!("context.camera_calibrations ({camera}).intrinsic"),
                "positive focal lengths".to_string(),
            ],
        ),
        (
            &v2_dir,
            vec![
                format!("camera_calibration/{SEGMENT_NAME}.parquet"),
                "[CameraCalibrationComponent].intrinsic.f_u".to_string(),
                "positive focal lengths".to_string(),
            ],
        ),
    ] {
        let needles: Vec<&str> = needles.iter().map(String::as_str).collect();
        let stderr = ingest_fails(
            &[
                "ingest",
                "waymo",
                input.to_str().unwrap(),
                "-o",
                scene_dir.to_str().unwrap(),
                "-q",
            ],
            &needles,
            &dir,
            &["segment.tfrecord", "v2"],
        );
        assert!(!stderr.contains("cameras[0]"), "{stderr}");
    }
}
