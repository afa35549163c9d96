//! The bad-input suite (issue 15): each broken input, kept small and made here, is refused with
//! exit 2 and a message naming the file and the field, and nothing is written — no output, no
//! temporary file, nothing outside the folders given. MCAP and nuScenes inputs are in the tests of
//! their readers, with the same check ([`common::refuses`]).

mod common;

use std::path::{Path, PathBuf};

use common::{describe, refuses, scratch, talo};

fn path(p: &Path) -> &str {
    p.to_str().expect("a UTF-8 path")
}

/// A small synthetic scene without LiDAR, `DIR/scene`.
fn small_scene(dir: &Path, rig: &str, frames: u32) -> PathBuf {
    let scene = dir.join("scene");
    common::synth(
        &scene,
        &[
            "--rig",
            rig,
            "--frames",
            &frames.to_string(),
            "--width",
            "64",
            "--height",
            "48",
            "--no-lidar",
        ],
    );
    scene
}

/// `talo -q reconstruct SCENE -o RUN --simulate case1 EXTRA…`, failing the test if it fails.
fn simulate(scene: &Path, run: &Path, extra: &[&str]) {
    let mut args = vec![
        "-q",
        "reconstruct",
        path(scene),
        "-o",
        path(run),
        "--simulate",
        "case1",
    ];
    args.extend_from_slice(extra);
    let output = talo(&args);
    assert!(output.status.success(), "{}", describe(&output));
}

fn edit_manifest(scene: &Path, edit: impl FnOnce(&mut serde_json::Value)) {
    let file = scene.join("scene.json");
    let mut manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&file).unwrap()).unwrap();
    edit(&mut manifest);
    std::fs::write(&file, serde_json::to_vec_pretty(&manifest).unwrap()).unwrap();
}

/// The outputs a refused `reconstruct` must not have written.
fn run_outputs(run: &Path) -> [PathBuf; 4] {
    ["run.json", "alignment.json", "map.ply", "trajectory.tum"].map(|name| run.join(name))
}

/// Regression (issue 15, defects 1 and 6): a window at another network resolution than its
/// neighbours panicked (index out of bounds) when smaller and was aligned as if it had their size
/// when larger; both are refused, naming the window file.
#[test]
fn windows_at_different_network_resolutions_are_refused_naming_the_file() {
    let dir = scratch("bad-input-resolutions");
    let scene = small_scene(&dir, "mono", 5);
    let windows = |size: &str| {
        let run = dir.join(format!("run-{size}"));
        simulate(&scene, &run, &["--network-size", size]);
        run.join("windows")
    };
    let (usual, smaller, larger) = (windows("32x24"), windows("16x12"), windows("64x48"));
    for (name, odd) in [("smaller", &smaller), ("larger", &larger)] {
        let predictions = dir.join(format!("predictions-{name}"));
        std::fs::create_dir_all(&predictions).unwrap();
        for k in 0..3 {
            let file = format!("w{k:05}.npz");
            let from = if k == 1 { odd } else { &usual };
            std::fs::copy(from.join(&file), predictions.join(&file)).unwrap();
        }
        let run = dir.join(format!("run-{name}"));
        let outputs = run_outputs(&run);
        let untouched: Vec<&Path> = outputs.iter().map(PathBuf::as_path).collect();
        refuses(
            &[
                "-q",
                "reconstruct",
                path(&scene),
                "-o",
                path(&run),
                "--predictions",
                path(&predictions),
            ],
            &[
                path(&predictions.join("w00001.npz")),
                "network resolution",
                "24×32",
            ],
            &untouched,
        );
    }
}

