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

/// `talo -q reconstruct SCENE -o RUN --predictions PREDICTIONS`.
fn realign_args<'a>(scene: &'a Path, run: &'a Path, predictions: &'a Path) -> [&'a str; 7] {
    [
        "-q",
        "reconstruct",
        path(scene),
        "-o",
        path(run),
        "--predictions",
        path(predictions),
    ]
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

/// The three window files of the 5-frame `run` copied into the folder `to` (made), as predictions
/// to import.
fn copied_windows(run: &Path, to: &Path) -> PathBuf {
    std::fs::create_dir_all(to).unwrap();
    for k in 0..3 {
        let file = format!("w{k:05}.npz");
        std::fs::copy(run.join("windows").join(&file), to.join(&file)).unwrap();
    }
    to.to_path_buf()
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
            &realign_args(&scene, &run, &predictions),
            &[
                path(&predictions.join("w00001.npz")),
                "network resolution",
                "24×32",
            ],
            &untouched,
        );
    }
}

/// An import reads only a file's per-image arrays; the alignment checks the rest when it first
/// reads the window. A damaged value there is refused naming the imported file and the array, and
/// the window is dropped from the cache, so that the next run, once the file is replaced, imports
/// it afresh and gives the map of a run that never saw the damage.
#[test]
fn an_imported_window_damaged_in_its_values_is_refused_and_not_kept_in_the_cache() {
    let dir = scratch("bad-input-damaged-import");
    let scene = small_scene(&dir, "mono", 5);
    let made = dir.join("made");
    simulate(&scene, &made, &["--network-size", "32x24"]);
    let predictions = copied_windows(&made, &dir.join("predictions"));
    let damaged = predictions.join("w00001.npz");
    let good = std::fs::read(&damaged).unwrap();
    let mut bytes = good.clone();
    // The middle of the file lies in the bytes of `pixels` (the cache's compact layout), its
    // largest array by far.
    let middle = bytes.len() / 2;
    bytes[middle] ^= 0x40;
    std::fs::write(&damaged, &bytes).unwrap();

    let run = dir.join("run");
    let args = realign_args(&scene, &run, &predictions);
    let outputs = run_outputs(&run);
    let untouched: Vec<&Path> = outputs.iter().map(PathBuf::as_path).collect();
    refuses(
        &args,
        &[path(&damaged), "array `pixels`", "CRC-32"],
        &untouched,
    );
    let cache = run.join("windows");
    assert!(
        cache.join("w00000.json").exists(),
        "the window before it stays cached"
    );
    for name in ["w00001.json", "w00001.npz"] {
        assert!(!cache.join(name).exists(), "{name} was kept in the cache");
    }

    // The file replaced by another (a new inode, as a copy and a rename make it).
    let fresh = predictions.join("fresh.tmp");
    std::fs::write(&fresh, &good).unwrap();
    std::fs::rename(&fresh, &damaged).unwrap();
    let output = talo(&args);
    assert!(output.status.success(), "{}", describe(&output));
    assert_eq!(
        std::fs::read(run.join("map.ply")).unwrap(),
        std::fs::read(made.join("map.ply")).unwrap(),
        "the map of the run made from the intact files"
    );
}

/// A LAS 1.2 file of point format 0 (20-byte records) holding `points`, whose header declares
/// `declared` points and x scale `x_scale`.
fn las_bytes(points: &[[i32; 3]], declared: u32, x_scale: f64) -> Vec<u8> {
    let mut header = vec![0u8; 227];
    header[..4].copy_from_slice(b"LASF");
    header[24] = 1;
    header[25] = 2;
    header[94..96].copy_from_slice(&227u16.to_le_bytes());
    header[96..100].copy_from_slice(&227u32.to_le_bytes());
    header[104] = 0;
    header[105..107].copy_from_slice(&20u16.to_le_bytes());
    header[107..111].copy_from_slice(&declared.to_le_bytes());
    header[111..115].copy_from_slice(&declared.to_le_bytes());
    for (i, scale) in [x_scale, 0.001, 0.001].into_iter().enumerate() {
        header[131 + 8 * i..139 + 8 * i].copy_from_slice(&scale.to_le_bytes());
    }
    for (i, bound) in [10.0f64, 0.0, 10.0, 0.0, 10.0, 0.0].into_iter().enumerate() {
        header[179 + 8 * i..187 + 8 * i].copy_from_slice(&bound.to_le_bytes());
    }
    for p in points {
        for c in p {
            header.extend(c.to_le_bytes());
        }
        header.extend([0u8; 8]);
    }
    header
}

/// Regression (issue 15, defects 3 and 13): a LAS header whose legacy point count (4e9) lies made
/// `eval --gt-cloud` allocate 144 GB and abort; a scale factor of 0 was accepted.
#[test]
fn las_headers_that_lie_are_refused_before_reading_the_points() {
    let dir = scratch("bad-input-las");
    let estimate = dir.join("estimate.ply");
    std::fs::write(
        &estimate,
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n1 0 0\n0 1 0\n",
    )
    .unwrap();
    let points = [[0, 0, 0], [1000, 0, 0], [0, 1000, 0]];
    let good = dir.join("good.las");
    std::fs::write(&good, las_bytes(&points, 3, 0.001)).unwrap();
    let output = talo(&[
        "-q",
        "eval",
        "--cloud",
        path(&estimate),
        "--gt-cloud",
        path(&good),
    ]);
    assert!(output.status.success(), "{}", describe(&output));
    for (name, declared, x_scale, words) in [
        (
            "count.las",
            4_000_000_000,
            0.001,
            &["legacy number of point records", "4000000000"][..],
        ),
        ("scale.las", 3, 0.0, &["x scale factor", "non-zero"][..]),
    ] {
        let las = dir.join(name);
        std::fs::write(&las, las_bytes(&points, declared, x_scale)).unwrap();
        let mut words = words.to_vec();
        words.push(name);
        refuses(
            &[
                "-q",
                "eval",
                "--cloud",
                path(&estimate),
                "--gt-cloud",
                path(&las),
            ],
            &words,
            &[&dir],
        );
    }
}

/// Regression (issue 15, defect 4): `ingest video --resize 100000` was accepted and allocated
/// 18 GB per frame; a width that keeps the aspect ratio but makes the height too large is refused
/// too, and so is a network size of the same kind.
#[test]
fn image_sizes_beyond_the_limits_are_refused() {
    let dir = scratch("bad-input-resize");
    let frames = dir.join("frames");
    std::fs::create_dir_all(&frames).unwrap();
    for i in 0..2 {
        image::RgbImage::new(16, 32)
            .save(frames.join(format!("{i:03}.png")))
            .unwrap();
    }
    let out = dir.join("out");
    for (resize, words) in [
        ("100000", &["--resize", "100000", "8192"][..]),
        ("100000x10", &["--resize", "100000x10"][..]),
        ("8000", &["--resize 8000", "8000×16000", "8192"][..]),
    ] {
        refuses(
            &[
                "-q",
                "ingest",
                "video",
                path(&frames),
                "-o",
                path(&out),
                "--resize",
                resize,
            ],
            words,
            &[&out, &frames],
        );
    }
    let scene = small_scene(&dir, "mono", 2);
    let run = dir.join("run");
    refuses(
        &[
            "-q",
            "reconstruct",
            path(&scene),
            "-o",
            path(&run),
            "--simulate",
            "case1",
            "--network-size",
            "100000x10",
        ],
        &["--network-size", "4096"],
        &[&run],
    );
}

/// Regression (issue 15, defect 5): `reconstruct` did not validate its scene, so a camera named
/// `../../../escaped_cam` wrote its trajectory outside the run folder and an image path could
/// name any file. Every command that reads a scene refuses paths that leave it, before writing.
#[test]
fn scene_paths_outside_the_scene_folder_are_refused_by_every_command() {
    let dir = scratch("bad-input-escape");
    let scene = small_scene(&dir, "mono", 3);
    let good_run = dir.join("good-run");
    simulate(&scene, &good_run, &["--network-size", "16x12"]);

    let escaped = dir.parent().unwrap().join("escaped_cam.tum");
    let _ = std::fs::remove_file(&escaped);
    type Edit = fn(&Path);
    let rename: Edit = |scene| {
        edit_manifest(scene, |m| {
            m["cameras"][0]["name"] = "../../../escaped_cam".into();
            for frame in m["frames"].as_array_mut().unwrap() {
                frame["samples"][0]["camera"] = "../../../escaped_cam".into();
            }
        })
    };
    let dot_dot: Edit = |scene| {
        edit_manifest(scene, |m| {
            m["cameras"][0]["name"] = "..".into();
            for frame in m["frames"].as_array_mut().unwrap() {
                frame["samples"][0]["camera"] = "..".into();
            }
        })
    };
    let absolute: Edit = |scene| {
        edit_manifest(scene, |m| {
            m["frames"][1]["samples"][0]["image"] = "/etc/passwd".into()
        })
    };
    let parent: Edit = |scene| {
        edit_manifest(scene, |m| {
            m["frames"][1]["samples"][0]["image"] = "../scene/x.png".into()
        })
    };
    let depth: Edit = |scene| {
        edit_manifest(scene, |m| {
            m["frames"][0]["samples"][0]["depth"] = "../../depth.npy".into()
        })
    };
    // The manifest is right, but the image file is a symbolic link to a file outside the folder.
    let link: Edit = |scene| {
        let manifest: serde_json::Value =
            serde_json::from_slice(&std::fs::read(scene.join("scene.json")).unwrap()).unwrap();
        let image = scene.join(
            manifest["frames"][1]["samples"][0]["image"]
                .as_str()
                .unwrap(),
        );
        let outside = scene.parent().unwrap().join("outside.png");
        std::fs::copy(&image, &outside).unwrap();
        std::fs::remove_file(&image).unwrap();
        std::os::unix::fs::symlink(&outside, &image).unwrap();
    };
    for (name, edit, words) in [
        ("rename", rename, &["cameras[0].name", "escaped_cam"][..]),
        ("dot-dot", dot_dot, &["cameras[0].name", "\"..\""][..]),
        (
            "absolute",
            absolute,
            &["frames[1].samples[0].image", "/etc/passwd"][..],
        ),
        (
            "parent",
            parent,
            &["frames[1].samples[0].image", "`..`", "inside"][..],
        ),
        (
            "depth",
            depth,
            &["frames[0].samples[0].depth", "`..`", "inside"][..],
        ),
        (
            "link",
            link,
            &["frames[1].samples[0].image", "symbolic link", "outside.png"][..],
        ),
    ] {
        let bad = dir.join(format!("scene-{name}"));
        copy_dir(&scene, &bad);
        edit(&bad);
        let run = dir.join(format!("run-{name}"));
        refuses(
            &["validate", path(&bad)],
            words,
            &[&bad, &escaped, &dir.join("escaped_cam.tum")],
        );
        refuses(
            &[
                "-q",
                "reconstruct",
                path(&bad),
                "-o",
                path(&run),
                "--simulate",
                "case1",
                "--network-size",
                "16x12",
            ],
            words,
            &[&run, &bad, &escaped, &dir.join("escaped_cam.tum")],
        );
        // A run whose scene was changed afterwards: export and eval read it, and refuse it too.
        let run = dir.join(format!("later-{name}"));
        copy_dir(&good_run, &run);
        let mut manifest: serde_json::Value =
            serde_json::from_slice(&std::fs::read(run.join("run.json")).unwrap()).unwrap();
        manifest["scene_dir"] = path(&bad).into();
        std::fs::write(
            run.join("run.json"),
            serde_json::to_vec_pretty(&manifest).unwrap(),
        )
        .unwrap();
        let ply = dir.join(format!("export-{name}.ply"));
        refuses(
            &["-q", "export", path(&run), "--ply", path(&ply)],
            words,
            &[&ply, &run, &escaped],
        );
        refuses(&["-q", "eval", path(&run)], words, &[&run, &escaped]);
    }
}

fn copy_dir(from: &Path, to: &Path) {
    let _ = std::fs::remove_dir_all(to);
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), &target).unwrap();
        }
    }
}

/// Regression (issue 15, defect 10): frame index 4,000,000,000 passed `validate`, was written as
/// int32 into the window cache and then refused as a negative value in talo's own file. Frame
/// indices are bounded to int32 everywhere; the scene is refused naming the field.
#[test]
fn frame_indices_beyond_int32_are_refused_by_validate() {
    let dir = scratch("bad-input-frame-index");
    let scene = small_scene(&dir, "mono", 3);
    edit_manifest(&scene, |m| {
        m["frames"][2]["index"] = 4_000_000_000u64.into()
    });
    let words = ["frames[2].index", "4000000000", "2147483647"];
    refuses(&["validate", path(&scene)], &words, &[&scene]);
    let run = dir.join("run");
    refuses(
        &[
            "-q",
            "reconstruct",
            path(&scene),
            "-o",
            path(&run),
            "--simulate",
            "case1",
        ],
        &words,
        &[&run, &scene],
    );
}

/// Regression (issue 15, defect 9): `eval` accepted a ground-truth trajectory whose centres all
/// coincide (path 0 m, ATE 0, status ok) while it refused the same estimate.
#[test]
fn a_ground_truth_that_does_not_move_is_refused_like_an_estimate() {
    let dir = scratch("bad-input-static-gt");
    let tum = |name: &str, moving: bool| {
        let text: String = (0..5)
            .map(|i| {
                let x = if moving { i as f64 } else { 2.0 };
                let y = if moving { 0.1 * (i * i) as f64 } else { 1.0 };
                format!("{i}.0 {x} {y} 0 0 0 0 1\n")
            })
            .collect();
        let file = dir.join(name);
        std::fs::write(&file, text).unwrap();
        file
    };
    let (moving, still) = (tum("moving.tum", true), tum("still.tum", false));
    for (est, gt, named) in [
        (&moving, &still, "still.tum"),
        (&still, &moving, "still.tum"),
    ] {
        refuses(
            &["-q", "eval", "--traj", path(est), "--gt-traj", path(gt)],
            &[named],
            &[&dir],
        );
    }
    let stderr = refuses(
        &[
            "-q",
            "eval",
            "--traj",
            path(&moving),
            "--gt-traj",
            path(&still),
        ],
        &["coincide", "ground-truth"],
        &[&dir],
    );
    assert!(stderr.contains(path(&still)), "{stderr}");
}

/// Regression (issue 15, defect 8): `export` wrote NaN and infinite points from a finite but huge
/// number in `alignment.json` and accepted a non-rigid rotation there; every number read back is
/// now checked, naming the field.
#[test]
fn alignment_states_with_impossible_numbers_are_refused_by_export() {
    let dir = scratch("bad-input-alignment");
    let scene = small_scene(&dir, "mono", 5);
    let good_run = dir.join("good-run");
    simulate(&scene, &good_run, &["--network-size", "16x12"]);
    type Edit = fn(&mut serde_json::Value);
    let huge: Edit = |a| a["windows"][1]["scale"] = 1e300.into();
    let translation: Edit = |a| a["windows"][2]["T_world_from_window"][1][3] = (-3e15).into();
    let stretched: Edit = |a| {
        let value = a["windows"][1]["T_world_from_window"][0][0]
            .as_f64()
            .unwrap();
        a["windows"][1]["T_world_from_window"][0][0] = (1.5 * value).into();
    };
    let method: Edit = |a| a["method"] = "magic".into();
    for (name, edit, words) in [
        ("huge", huge, &["windows[1].scale", "1e300"][..]),
        (
            "translation",
            translation,
            &["windows[2].T_world_from_window", "magnitude"][..],
        ),
        (
            "stretched",
            stretched,
            &["windows[1].T_world_from_window", "rotation"][..],
        ),
        ("method", method, &["method", "magic"][..]),
    ] {
        let run = dir.join(format!("run-{name}"));
        copy_dir(&good_run, &run);
        let file = run.join("alignment.json");
        let mut alignment: serde_json::Value =
            serde_json::from_slice(&std::fs::read(&file).unwrap()).unwrap();
        edit(&mut alignment);
        std::fs::write(&file, serde_json::to_vec(&alignment).unwrap()).unwrap();
        let mut words = words.to_vec();
        words.push("alignment.json");
        let (ply, tum) = (
            dir.join(format!("{name}.ply")),
            dir.join(format!("{name}.tum")),
        );
        refuses(
            &[
                "-q",
                "export",
                path(&run),
                "--ply",
                path(&ply),
                "--tum",
                path(&tum),
            ],
            &words,
            &[&ply, &tum, &run],
        );
    }
}

/// Regression (issue 15, defect 7): `export` did not notice that `alignment.json` and the cached
/// windows disagree — a window removed from `alignment.json` exported fewer poses, `w00002.npz`
/// copied over `w00001.npz` moved a pose by metres. `alignment.json` records each window file's
/// size and XXH3 hash; a mismatch, a count that differs or a state without the record (or with
/// the FNV-1a hash of older talos) is refused, naming the window file and `alignment.json`.
#[test]
fn window_files_that_disagree_with_the_alignment_state_are_refused_by_export() {
    let dir = scratch("bad-input-window-identity");
    let scene = small_scene(&dir, "mono", 5);
    let good_run = dir.join("good-run");
    simulate(&scene, &good_run, &["--network-size", "16x12"]);
    let edit_alignment = |run: &Path, edit: &dyn Fn(&mut serde_json::Value)| {
        let file = run.join("alignment.json");
        let mut alignment: serde_json::Value =
            serde_json::from_slice(&std::fs::read(&file).unwrap()).unwrap();
        edit(&mut alignment);
        std::fs::write(&file, serde_json::to_vec(&alignment).unwrap()).unwrap();
    };
    let window = |run: &Path, k: usize| run.join(format!("windows/w{k:05}.npz"));
    type Case<'a> = (&'a str, &'a dyn Fn(&Path), Vec<String>);
    let cases: [Case; 5] = [
        (
            "swapped",
            &|run| {
                std::fs::copy(window(run, 2), window(run, 1))
                    .map(drop)
                    .unwrap()
            },
            vec![path(&window(&dir.join("run-swapped"), 1)).to_string()],
        ),
        (
            "removed-last",
            &|run| {
                edit_alignment(run, &|a| {
                    a["windows"].as_array_mut().unwrap().pop();
                })
            },
            vec!["2 windows".into(), "w00002.npz".into()],
        ),
        (
            "removed-middle",
            &|run| {
                edit_alignment(run, &|a| {
                    a["windows"].as_array_mut().unwrap().remove(1);
                })
            },
            vec!["2 windows".into(), "w00002.npz".into()],
        ),
        (
            "older",
            &|run| {
                edit_alignment(run, &|a| {
                    for w in a["windows"].as_array_mut().unwrap() {
                        w.as_object_mut().unwrap().remove("file");
                    }
                })
            },
            vec!["windows[0].file".into(), "re-run".into()],
        ),
        (
            "fnv",
            &|run| {
                edit_alignment(run, &|a| {
                    for w in a["windows"].as_array_mut().unwrap() {
                        let file = w["file"].as_object_mut().unwrap();
                        let hash = file.remove("xxh3_64").unwrap();
                        file.insert("fnv1a64".into(), hash);
                    }
                })
            },
            vec!["windows[0].file".into(), "xxh3_64".into(), "re-run".into()],
        ),
    ];
    for (name, break_it, words) in cases {
        let run = dir.join(format!("run-{name}"));
        copy_dir(&good_run, &run);
        break_it(&run);
        let mut words: Vec<&str> = words.iter().map(String::as_str).collect();
        words.push("alignment.json");
        let tum = dir.join(format!("{name}.tum"));
        refuses(
            &["-q", "export", path(&run), "--tum", path(&tum)],
            &words,
            &[&tum, &run],
        );
        // With a point output the poses are read unchecked first; the points' pass refuses.
        let ply = dir.join(format!("{name}.ply"));
        refuses(
            &[
                "-q",
                "export",
                path(&run),
                "--tum",
                path(&tum),
                "--ply",
                path(&ply),
            ],
            &words,
            &[&tum, &ply, &run],
        );
    }
    // The untouched run exports.
    let out = talo(&[
        "-q",
        "export",
        path(&good_run),
        "--tum",
        path(&dir.join("good.tum")),
    ]);
    assert!(out.status.success(), "{}", describe(&out));
}

/// Regression (issue 15, defect 13): `export --ply X --las X` overwrote one output with the other,
/// and `--frames 4..2` said "the cloud spans inf m"; both are refused with what is wrong, as is a
/// selection that keeps no point.
#[test]
fn export_refuses_one_path_for_two_outputs_and_a_selection_without_points() {
    let dir = scratch("bad-input-export-selection");
    let scene = small_scene(&dir, "mono", 5);
    let run = dir.join("run");
    simulate(&scene, &run, &["--network-size", "16x12"]);
    let same = dir.join("same.out");
    refuses(
        &[
            "-q",
            "export",
            path(&run),
            "--ply",
            path(&same),
            "--las",
            path(&same),
        ],
        &[path(&same), "two outputs"],
        &[&same, &run],
    );
    let las = dir.join("map.las");
    refuses(
        &[
            "-q",
            "export",
            path(&run),
            "--las",
            path(&las),
            "--frames",
            "4..2",
        ],
        &["--frames", "4..2", "selects no frames"],
        &[&las, &run],
    );
    // Found only once every window was read, after the streamed outputs were started: their
    // temporary files go too.
    let (ply, mcap) = (dir.join("map.ply"), dir.join("map.mcap"));
    refuses(
        &[
            "-q",
            "export",
            path(&run),
            "--las",
            path(&las),
            "--ply",
            path(&ply),
            "--mcap",
            path(&mcap),
            "--frames",
            "100..200",
        ],
        &["no points selected", "--frames"],
        &[&las, &ply, &mcap, &run],
    );
    // `--cameras ,` named no camera and was taken for "several cameras".
    let tum = dir.join("trajectory.tum");
    refuses(
        &[
            "-q",
            "export",
            path(&run),
            "--tum",
            path(&tum),
            "--cameras",
            ",",
        ],
        &["--cameras", "no camera names"],
        &[&tum, &run],
    );
}

/// A binary little-endian PLY of float x y z vertices, its header declaring `declared` of them and
/// then `extra` header lines.
fn ply_bytes(points: &[[f32; 3]], declared: usize, extra: &str) -> Vec<u8> {
    let mut bytes = format!(
        "ply\nformat binary_little_endian 1.0\nelement vertex {declared}\nproperty float x\nproperty float y\nproperty float z\n{extra}end_header\n"
    )
    .into_bytes();
    for p in points {
        for c in p {
            bytes.extend_from_slice(&c.to_le_bytes());
        }
    }
    bytes
}

/// Regression (issue 15, defect 13): a PLY whose header understates its vertex count was read in
/// part, and a declared `element face` that the file lacks was accepted; both are refused.
#[test]
fn ply_files_that_do_not_hold_what_their_header_declares_are_refused() {
    let dir = scratch("bad-input-ply");
    let points: Vec<[f32; 3]> = (0..8)
        .map(|i| [i as f32, (i * i) as f32 * 0.1, 1.0 + (i % 3) as f32])
        .collect();
    let good = dir.join("good.ply");
    std::fs::write(&good, ply_bytes(&points, 8, "")).unwrap();
    let out = talo(&[
        "-q",
        "eval",
        "--cloud",
        path(&good),
        "--gt-cloud",
        path(&good),
    ]);
    assert!(out.status.success(), "{}", describe(&out));
    for (name, bytes, words) in [
        (
            "understated.ply",
            ply_bytes(&points, 4, ""),
            &["understates", "4 vertex"][..],
        ),
        (
            "faceless.ply",
            ply_bytes(
                &points,
                8,
                "element face 2\nproperty list uchar int vertex_indices\n",
            ),
            &["face"][..],
        ),
    ] {
        let file = dir.join(name);
        std::fs::write(&file, bytes).unwrap();
        let mut words = words.to_vec();
        words.push(name);
        refuses(
            &[
                "-q",
                "eval",
                "--cloud",
                path(&file),
                "--gt-cloud",
                path(&good),
            ],
            &words,
            &[&dir],
        );
    }
}

/// A process id that no process has any more: a child that has exited.
fn dead_pid() -> u32 {
    let mut child = std::process::Command::new("true").spawn().unwrap();
    let pid = child.id();
    child.wait().unwrap();
    pid
}

/// Regression (issue 15, defect 14): the `.NAME.tmpPID` files and `.NAME.partialPID` folders of
/// killed runs piled up. A rerun removes those of processes no longer running from the folders it
/// writes (a live process's stay); a reconstruct that fails in a folder it created leaves none.
#[test]
fn reruns_remove_what_dead_runs_left_and_a_failed_reconstruct_leaves_no_run_folder() {
    let dir = scratch("bad-input-left-overs");
    let scene = small_scene(&dir, "mono", 5);
    let run = dir.join("run");
    simulate(&scene, &run, &["--network-size", "16x12"]);
    let dead = dead_pid();
    let live = std::process::id();
    let stale = [
        run.join(format!(".map.ply.tmp{dead}")),
        run.join(format!("windows/.w00001.npz.tmp{dead}")),
        run.join(format!("cameras/.FRONT.tum.tmp{dead}")),
        dir.join(format!(".export.tum.tmp{dead}")),
    ];
    let partial = dir.join(format!(".ingested.partial{dead}"));
    let kept = [
        run.join(format!(".trajectory.tum.tmp{live}")),
        dir.join(format!(".export.tum.tmp{live}")),
    ];
    for file in stale.iter().chain(&kept) {
        std::fs::write(file, b"half-written").unwrap();
    }
    std::fs::create_dir_all(partial.join("images")).unwrap();
    simulate(&scene, &run, &["--network-size", "16x12"]);
    let out = talo(&[
        "-q",
        "export",
        path(&run),
        "--tum",
        path(&dir.join("export.tum")),
    ]);
    assert!(out.status.success(), "{}", describe(&out));
    // An ingest starts its scene folder beside the others (this one then fails: no recording).
    let _ = talo(&[
        "-q",
        "ingest",
        "mcap",
        path(&dir.join("missing.mcap")),
        "-o",
        path(&dir.join("ingested")),
    ]);
    for file in &stale[..3] {
        assert!(!file.exists(), "{} was left", file.display());
    }
    assert!(!stale[3].exists(), "{} was left", stale[3].display());
    for file in &kept {
        assert!(
            file.exists(),
            "{} of a running process was removed",
            file.display()
        );
    }
    assert!(!partial.exists(), "{} was left", partial.display());
    for file in &kept {
        std::fs::remove_file(file).unwrap();
    }

    // A reconstruct that fails at its first window leaves no run folder behind.
    let predictions = copied_windows(&run, &dir.join("predictions"));
    std::fs::write(predictions.join("w00000.npz"), b"not a zip").unwrap();
    let failed = dir.join("failed-run");
    refuses(
        &realign_args(&scene, &failed, &predictions),
        &["w00000.npz"],
        &[&failed],
    );
}

/// The files a finished run is judged by: its map, its trajectories and its alignment.
fn judged_outputs(run: &Path) -> Vec<(String, Vec<u8>)> {
    let mut names = vec![
        "map.ply".to_string(),
        "trajectory.tum".to_string(),
        "alignment.json".to_string(),
    ];
    let mut cameras: Vec<String> = std::fs::read_dir(run.join("cameras"))
        .unwrap()
        .map(|e| format!("cameras/{}", e.unwrap().file_name().to_string_lossy()))
        .collect();
    cameras.sort();
    names.extend(cameras);
    names
        .into_iter()
        .map(|name| {
            let bytes = std::fs::read(run.join(&name)).unwrap();
            (name, bytes)
        })
        .collect()
}

/// Issue 15: `kill -9` at any moment of a reconstruct, then a rerun into the same folder, leaves
/// no temporary file behind and gives the same bytes of `map.ply`, the TUM files and
/// `alignment.json` as a run never interrupted (the windows cached before the kill are reused).
#[test]
fn a_reconstruct_killed_at_any_moment_reruns_to_identical_outputs() {
    let dir = scratch("bad-input-killed");
    let scene = small_scene(&dir, "waymo5", 10);
    let options = ["--network-size", "32x24"];
    let clean = dir.join("clean");
    let started = std::time::Instant::now();
    simulate(&scene, &clean, &options);
    let duration = started.elapsed();
    let expected = judged_outputs(&clean);
    for (i, fraction) in [0.05, 0.2, 0.4, 0.6, 0.8, 0.95].into_iter().enumerate() {
        let run = dir.join(format!("killed-{i}"));
        let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_talo"))
            .args(["-q", "reconstruct", path(&scene), "-o", path(&run)])
            .args(["--simulate", "case1"])
            .args(options)
            .spawn()
            .unwrap();
        std::thread::sleep(duration.mul_f64(fraction));
        let _ = child.kill(); // SIGKILL on Unix; a run already finished is fine too
        child.wait().unwrap();
        simulate(&scene, &run, &options);
        let left = common::temporaries(&run, true);
        assert!(
            left.is_empty(),
            "killed at {fraction} of the run: left {left:?}"
        );
        for ((name, bytes), (_, clean_bytes)) in judged_outputs(&run).iter().zip(&expected) {
            assert!(
                bytes == clean_bytes,
                "killed at {fraction} of the run: {name} differs from the uninterrupted run's"
            );
        }
        assert_eq!(judged_outputs(&run).len(), expected.len());
    }
}

/// A regression input of the fuzz targets (`fuzz/`), kept in `tests/inputs/`.
fn fuzz_finding(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/inputs")
        .join(name)
}

/// A reader's refusal, called as a library function: an input error (exit code 2) whose message
/// holds every one of `words`.
fn assert_input_error<T: std::fmt::Debug>(result: talo::Result<T>, words: &[&str]) {
    let error = result.unwrap_err();
    assert_eq!(error.exit_code(), 2, "{error}");
    let message = error.to_string();
    for word in words {
        assert!(message.contains(word), "{word:?} missing from: {message}");
    }
}

/// Fuzz finding (`mcap` target): an uncompressed chunk holding a record longer than the chunk made
/// the `mcap` crate subtract past zero (a panic with overflow checks, garbage without). talo walks
/// an uncompressed chunk's records before the crate reads it.
#[test]
fn an_mcap_chunk_whose_record_overruns_it_is_refused() {
    let dir = scratch("bad-input-fuzz-mcap");
    let input = dir.join("recording.mcap");
    std::fs::copy(fuzz_finding("mcap-chunk-record-overrun.mcap"), &input).unwrap();
    let words = [
        "recording.mcap",
        "opcode 0x06",
        "of its records",
        "bytes of them follow",
    ];
    refuses(
        &["-q", "ingest", "mcap", path(&input), "--list"],
        &words,
        &[&dir],
    );
    let scene = dir.join("scene");
    refuses(
        &["-q", "ingest", "mcap", path(&input), "-o", path(&scene)],
        &words,
        &[&dir],
    );
}

/// Fuzz finding (`waymo_parquet` target): a parquet footer declaring a column chunk at a negative
/// offset made the parquet crate panic. talo checks every chunk lies inside the file first.
#[test]
fn a_parquet_footer_with_a_chunk_outside_the_file_is_refused() {
    let input = fuzz_finding("waymo-vehicle-pose-negative-chunk.parquet");
    assert_input_error(
        talo::ingest::waymo::v2::read_vehicle_poses(&input, None),
        &[
            "waymo-vehicle-pose-negative-chunk.parquet",
            "row group",
            "the footer is corrupt",
        ],
    );
}

/// Fuzz finding (`las` target): a header marking its points compressed (LAZ) with a 1.4 point
/// count near 2⁶⁴ made the `las` crate overflow multiplying it by the record length before it
/// refused LAZ. talo refuses compressed points itself, before the crate reads the header.
#[test]
fn a_laz_header_with_a_huge_count_is_refused_as_laz() {
    let input = fuzz_finding("las-compressed-huge-count.las");
    assert_input_error(
        talo::eval::ground_truth::read_cloud_positions(&input),
        &["las-compressed-huge-count.las", "LAZ"],
    );
}

/// Fuzz finding (`las` target): a LAS 1.4 extended VLR declaring 10¹⁶ bytes made the `las` crate
/// allocate them. The finding (761 kB) is rebuilt here as the smallest such file: a 1.4 header
/// without points and one extended VLR header declaring 2⁶⁰ bytes.
#[test]
fn a_las_extended_vlr_longer_than_the_file_is_refused() {
    let dir = scratch("bad-input-fuzz-las-evlr");
    let mut las = vec![0u8; 375];
    las[..4].copy_from_slice(b"LASF");
    (las[24], las[25]) = (1, 4);
    las[94..96].copy_from_slice(&375u16.to_le_bytes());
    las[96..100].copy_from_slice(&375u32.to_le_bytes());
    las[105..107].copy_from_slice(&20u16.to_le_bytes());
    for axis in 0..3 {
        let at = 131 + 8 * axis;
        las[at..at + 8].copy_from_slice(&0.001f64.to_le_bytes());
    }
    las[235..243].copy_from_slice(&375u64.to_le_bytes());
    las[243..247].copy_from_slice(&1u32.to_le_bytes());
    let mut evlr = vec![0u8; 60];
    evlr[20..28].copy_from_slice(&(1u64 << 60).to_le_bytes());
    las.extend(evlr);
    let input = dir.join("evlr.las");
    std::fs::write(&input, &las).unwrap();
    assert_input_error(
        talo::eval::ground_truth::read_cloud_positions(&input),
        &["evlr.las", "extended VLR"],
    );
    // The same file with an extended VLR that fits is read (no points).
    las[375 + 20..375 + 28].copy_from_slice(&0u64.to_le_bytes());
    std::fs::write(&input, &las).unwrap();
    let read = talo::eval::ground_truth::read_cloud_positions(&input);
    assert!(read.as_ref().is_ok_and(|p| p.is_empty()), "{read:?}");
}

/// Fuzz finding (`waymo_parquet` target): corrupt run-length data in a page made the parquet crate
/// panic (`attempt to shift left with overflow` in its VLQ decoder; an assertion without overflow
/// checks). talo turns a panic of the parquet reader into an error naming the file.
#[test]
fn a_parquet_page_the_parquet_crate_panics_on_is_refused() {
    let input = fuzz_finding("waymo-vehicle-pose-bad-rle.parquet");
    assert_input_error(
        talo::ingest::waymo::v2::read_vehicle_poses(&input, None),
        &["waymo-vehicle-pose-bad-rle.parquet", "corrupt page data"],
    );
}

/// Fuzz finding (`mcap` target): an attachment record shorter than its header and CRC made the
/// `mcap` crate slice past its body (`slice index starts at 40 but ends at 36`). talo checks an
/// attachment's declared lengths before the crate reads the file.
#[test]
fn an_mcap_attachment_shorter_than_it_declares_is_refused() {
    let dir = scratch("bad-input-fuzz-mcap-attachment");
    let input = dir.join("recording.mcap");
    std::fs::copy(fuzz_finding("mcap-attachment-too-short.mcap"), &input).unwrap();
    refuses(
        &["-q", "ingest", "mcap", path(&input), "--list"],
        &["recording.mcap", "opcode 0x09", "attachment"],
        &[&dir],
    );
}

/// Fuzz finding (`waymo_parquet` target): an 11 kB vehicle_pose file whose footer is sane but
/// whose transform column has a corrupt data page header made the parquet crate's arrow reader
/// use 8 GB before noticing. talo reads every page header first (headers only) and refuses the
/// file at the corrupt one.
#[test]
fn a_parquet_page_header_that_cannot_be_read_is_refused_before_decoding() {
    let input = fuzz_finding("waymo-vehicle-pose-page-header.parquet");
    assert_input_error(
        talo::ingest::waymo::v2::read_vehicle_poses(&input, None),
        &[
            "waymo-vehicle-pose-page-header.parquet",
            "world_from_vehicle.transform",
            "corrupt page header",
        ],
    );
}
