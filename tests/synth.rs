//! `talo synth`: every rig writes a scene that validates (against the JSON Schema with an
//! independent validator, and with `talo validate`), the output is deterministic, and depth, LiDAR
//! and poses agree.
#![allow(non_snake_case)]

mod common;

use std::collections::BTreeMap;
use std::path::Path;

use common::{describe, scratch, talo};
use talo::geom::Vec3;
use talo::scene::{Scene, read_lidar};

fn synth(dir: &Path, rig: &str, extra: &[&str]) {
    let mut args = vec!["-q", "synth", "-o", dir.to_str().unwrap(), "--rig", rig];
    args.extend_from_slice(extra);
    let output = talo(&args);
    assert!(output.status.success(), "{}", describe(&output));
}

#[test]
fn every_rig_writes_a_scene_that_validates() {
    let schema: serde_json::Value =
        serde_json::from_str(include_str!("../schemas/scene.schema.json")).unwrap();
    let validator =
        jsonschema::draft202012::new(&schema).expect("the schema is valid JSON Schema 2020-12");
    for (rig, cameras) in [("waymo5", 5), ("nuscenes6", 6), ("mono", 1)] {
        let dir = scratch(&format!("synth-rig-{rig}"));
        synth(
            &dir,
            rig,
            &["--frames", "3", "--width", "64", "--height", "48"],
        );
        let manifest: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.join("scene.json")).unwrap()).unwrap();
        let errors: Vec<String> = validator
            .iter_errors(&manifest)
            .map(|e| e.to_string())
            .collect();
        assert!(errors.is_empty(), "{rig}: schema violations {errors:?}");
        let output = talo(&["validate", dir.to_str().unwrap()]);
        assert!(output.status.success(), "{rig}: {}", describe(&output));
        let scene = Scene::read(&dir).unwrap();
        assert_eq!(scene.cameras.len(), cameras);
        assert_eq!(scene.frames.len(), 3);
        assert!(
            scene
                .frames
                .iter()
                .all(|f| f.lidar.as_ref().is_some_and(|l| l.num_points > 10_000))
        );
    }
}

fn files_below(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut files = BTreeMap::new();
    let mut pending = vec![dir.to_path_buf()];
    while let Some(folder) = pending.pop() {
        for entry in std::fs::read_dir(&folder).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                pending.push(path);
            } else {
                files.insert(
                    path.strip_prefix(dir).unwrap().display().to_string(),
                    std::fs::read(&path).unwrap(),
                );
            }
        }
    }
    files
}

#[test]
fn the_same_arguments_give_byte_identical_files() {
    let (a, b, c) = (
        scratch("synth-determinism-a"),
        scratch("synth-determinism-b"),
        scratch("synth-determinism-c"),
    );
    let args = [
        "--frames", "4", "--width", "48", "--height", "32", "--seed", "5",
    ];
    synth(&a, "nuscenes6", &args);
    synth(&b, "nuscenes6", &args);
    let (files_a, files_b) = (files_below(&a), files_below(&b));
    assert_eq!(
        files_a.len(),
        1 + 4 * 6 * 2 + 4,
        "manifest, images and depth per camera and frame, a sweep per frame"
    );
    assert!(
        files_a == files_b,
        "two runs with the same arguments differ"
    );
    synth(
        &c,
        "nuscenes6",
        &[
            "--frames", "4", "--width", "48", "--height", "32", "--seed", "6",
        ],
    );
    assert_ne!(
        files_a.get("images/CAM_FRONT/000000.png"),
        files_below(&c).get("images/CAM_FRONT/000000.png"),
        "the seed changes the street"
    );
}

fn read_depth(path: &Path) -> (Vec<u64>, Vec<f32>) {
    let bytes = std::fs::read(path).unwrap();
    let npy = npyz::NpyFile::new(bytes.as_slice()).unwrap();
    let shape = npy.shape().to_vec();
    (shape, npy.into_vec::<f32>().unwrap())
}

#[test]
fn lidar_points_land_on_the_rendered_depth_in_every_camera() {
    let dir = scratch("synth-lidar-depth");
    synth(
        &dir,
        "waymo5",
        &[
            "--frames", "2", "--width", "160", "--height", "96", "--seed", "2",
        ],
    );
    let scene = Scene::read(&dir).unwrap();
    for frame in &scene.frames {
        let lidar = frame.lidar.as_ref().unwrap();
        let records = read_lidar(&dir.join(&lidar.path), lidar.fields.len()).unwrap();
        let T_world_from_lidar_ego = lidar.T_world_from_ego();
        for (camera, sample) in scene.cameras.iter().zip(&frame.samples) {
            let (shape, depth) = read_depth(&dir.join(sample.depth.as_ref().unwrap()));
            assert_eq!(shape, [camera.height as u64, camera.width as u64]);
            let T_camera_from_world =
                (frame.T_world_from_ego_at(sample) * camera.T_ego_from_camera()).inverse();
            let k = camera.intrinsics;
            let mut relative_errors = Vec::new();
            for record in records.chunks_exact(lidar.fields.len()) {
                let in_world = T_world_from_lidar_ego.transform_point(&Vec3::new(
                    record[0] as f64,
                    record[1] as f64,
                    record[2] as f64,
                ));
                let p = T_camera_from_world.transform_point(&in_world);
                if p.z < 1.0 {
                    continue;
                }
                let (u, v) = (
                    (k.fx * p.x / p.z + k.cx).round(),
                    (k.fy * p.y / p.z + k.cy).round(),
                );
                if u < 0.0 || v < 0.0 || u >= camera.width as f64 || v >= camera.height as f64 {
                    continue;
                }
                let rendered = depth[v as usize * camera.width as usize + u as usize] as f64;
                if rendered > 0.0 {
                    relative_errors.push((rendered - p.z).abs() / p.z);
                }
            }
            assert!(
                relative_errors.len() > 300,
                "{}: only {} LiDAR points in view",
                camera.name,
                relative_errors.len()
            );
            relative_errors.sort_by(f64::total_cmp);
            let median = relative_errors[relative_errors.len() / 2];
            assert!(
                median < 0.01,
                "frame {} {}: median relative depth error {median}",
                frame.index,
                camera.name
            );
        }
    }
}

#[test]
fn images_show_a_street_with_sky_above_and_road_below() {
    let dir = scratch("synth-look");
    synth(
        &dir,
        "mono",
        &["--frames", "1", "--width", "96", "--height", "64"],
    );
    let image = image::open(dir.join("images/FRONT/000000.png"))
        .unwrap()
        .to_rgb8();
    let (sky, road) = (image.get_pixel(48, 0), image.get_pixel(48, 63));
    assert!(
        sky[2] > sky[0] && sky[2] > 150,
        "the top centre is blue sky: {sky:?}"
    );
    assert!(
        road[0].abs_diff(road[2]) < 20 && road[0] < 120,
        "the bottom centre is grey asphalt: {road:?}"
    );
    let (_, depth) = read_depth(&dir.join("depth/FRONT/000000.npy"));
    assert_eq!(depth[48], 0.0, "no depth in the sky");
    let bottom = depth[63 * 96 + 48];
    assert!(
        bottom > 1.0 && bottom < 6.0,
        "the road just ahead of the car: {bottom} m"
    );
}

#[test]
fn bad_synth_arguments_are_usage_errors() {
    let dir = scratch("synth-bad");
    let output = talo(&["synth", "-o", dir.to_str().unwrap(), "--frames", "0"]);
    assert_eq!(output.status.code(), Some(2), "{}", describe(&output));
    assert!(String::from_utf8_lossy(&output.stderr).contains("frame"));
    let output = talo(&["synth", "-o", dir.to_str().unwrap(), "--rig", "tesla8"]);
    assert_eq!(output.status.code(), Some(2), "{}", describe(&output));
}
