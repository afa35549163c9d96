//! `talo validate`: a hand-broken manifest is rejected with one line per problem, naming the
//! field and what was expected, and exit code 2.

mod common;

use std::path::Path;

use common::{describe, scratch, talo};

fn small_scene(name: &str) -> std::path::PathBuf {
    let dir = scratch(name);
    common::synth(
        &dir,
        &[
            "--rig", "waymo5", "--frames", "3", "--width", "32", "--height", "24",
        ],
    );
    dir
}

fn edit_manifest(dir: &Path, edit: impl FnOnce(&mut serde_json::Value)) {
    let path = dir.join("scene.json");
    let mut manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    edit(&mut manifest);
    std::fs::write(&path, serde_json::to_vec_pretty(&manifest).unwrap()).unwrap();
}

fn problems(dir: &Path) -> Vec<String> {
    let output = talo(&["validate", dir.to_str().unwrap()]);
    assert_eq!(output.status.code(), Some(2), "{}", describe(&output));
    String::from_utf8_lossy(&output.stderr)
        .lines()
        .map(|l| l.trim_start_matches("error: ").to_string())
        .collect()
}

#[test]
fn missing_image_non_rigid_rotation_and_duplicate_camera_are_each_reported() {
    let dir = small_scene("validate-broken");
    std::fs::remove_file(dir.join("images/FRONT_LEFT/000001.png")).unwrap();
    edit_manifest(&dir, |m| {
        m["frames"][2]["T_world_from_ego"][0][0] = serde_json::json!(1.5);
        m["cameras"][4]["name"] = serde_json::json!("FRONT");
    });
    let lines = problems(&dir);
    let has = |needle: &str| lines.iter().any(|l| l.contains(needle));
    assert!(
        has("frames[1].samples[1].image: images/FRONT_LEFT/000001.png does not exist"),
        "{lines:#?}"
    );
    assert!(
        has("frames[2].T_world_from_ego: rotation block is not orthonormal"),
        "{lines:#?}"
    );
    assert!(
        has("cameras[4].name: duplicate camera name \"FRONT\""),
        "{lines:#?}"
    );
    // The renamed camera leaves SIDE_RIGHT's samples without their camera.
    assert!(
        has("frames[0].samples[4].camera: unknown camera \"SIDE_RIGHT\""),
        "{lines:#?}"
    );
    assert!(
        lines
            .iter()
            .all(|l| l.contains(": ") && l.contains("(expected")),
        "every line names a field and what was expected: {lines:#?}"
    );
}

#[test]
fn schema_violations_name_the_field() {
    let dir = small_scene("validate-schema");
    edit_manifest(&dir, |m| {
        m["cameras"][0]["intrinsics"]["fx"] = serde_json::json!(-3.0);
        m["frames"][1]
            .as_object_mut()
            .unwrap()
            .remove("timestamp_ns");
        m["cameras"][1]["T_ego_from_camera"][3] = serde_json::json!([0, 0, 1]);
    });
    let lines = problems(&dir);
    assert_eq!(lines.len(), 3, "one line per problem: {lines:#?}");
    assert!(
        lines
            .iter()
            .any(|l| l.starts_with("cameras[0].intrinsics.fx: ")),
        "{lines:#?}"
    );
    assert!(
        lines
            .iter()
            .any(|l| l.starts_with("frames[1]: ") && l.contains("timestamp_ns")),
        "{lines:#?}"
    );
    assert!(
        lines
            .iter()
            .any(|l| l.starts_with("cameras[1].T_ego_from_camera[3]: ")),
        "{lines:#?}"
    );
}

#[test]
fn wrong_sizes_and_time_order_are_reported() {
    let dir = small_scene("validate-sizes");
    let lidar = dir.join("lidar/000000.bin");
    let bytes = std::fs::read(&lidar).unwrap();
    std::fs::write(&lidar, &bytes[..bytes.len() - 16]).unwrap();
    std::fs::copy(
        dir.join("images/FRONT/000000.png"),
        dir.join("images/FRONT/000000.copy.png"),
    )
    .unwrap();
    edit_manifest(&dir, |m| {
        m["cameras"][2]["width"] = serde_json::json!(33);
        m["frames"][2]["timestamp_ns"] = serde_json::json!(0);
    });
    let lines = problems(&dir);
    let has = |needle: &str| lines.iter().any(|l| l.contains(needle));
    assert!(
        has("frames[0].lidar.path: lidar/000000.bin has"),
        "{lines:#?}"
    );
    assert!(
        has("frames[0].samples[2].image: images/FRONT_RIGHT/000000.png is 32×24 (expected 33×24"),
        "{lines:#?}"
    );
    assert!(has("frames[2].timestamp_ns: 0 after"), "{lines:#?}");
}

#[test]
fn a_folder_without_a_manifest_is_a_clear_input_error() {
    let dir = scratch("validate-empty");
    let output = talo(&["validate", dir.to_str().unwrap()]);
    assert_eq!(output.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&output.stderr)
            .contains("scene.json: cannot read the scene manifest"),
        "{}",
        describe(&output)
    );
}
