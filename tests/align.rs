//! The alignment end to end on synthetic scenes with known answers: `talo reconstruct` with the
//! simulated model, then `talo eval`. TALO's trajectories do not fail on any rig; its TPS-warped
//! maps beat registration alone (`--tps-at never`) on case 3 and are no worse on case 1; the
//! outputs are read by evo and plyfile; the baselines write the same run folder.

mod common;

use std::path::{Path, PathBuf};

use common::{describe, python, python_has, scratch, talo};

/// A small seeded scene of `rig` (10 frames, 160×96), in a folder of the test `test`'s own.
fn scene(rig: &str, test: &str) -> PathBuf {
    let dir = scratch(&format!("align-{test}-{rig}")).join("scene");
    common::synth(
        &dir,
        &[
            "--rig", rig, "--frames", "10", "--width", "160", "--height", "96", "--seed", "1",
        ],
    );
    dir
}

/// `talo -q reconstruct SCENE -o RUN_DIR EXTRA…`, which must succeed; its output.
fn reconstruct(scene: &Path, run_dir: &Path, extra: &[&str]) -> std::process::Output {
    let mut args = vec![
        "-q",
        "reconstruct",
        scene.to_str().unwrap(),
        "-o",
        run_dir.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let output = talo(&args);
    assert!(
        output.status.success(),
        "talo {args:?}\n{}",
        describe(&output)
    );
    output
}

fn metrics(run_dir: &Path) -> serde_json::Value {
    let output = talo(&["-q", "eval", run_dir.to_str().unwrap(), "--json"]);
    assert!(output.status.success(), "{}", describe(&output));
    serde_json::from_slice(&output.stdout).expect("eval --json prints JSON")
}

fn number(metrics: &serde_json::Value, section: &str, key: &str) -> f64 {
    metrics[section][key]
        .as_f64()
        .unwrap_or_else(|| panic!("{section}.{key} in {metrics}"))
}

#[test]
fn tps_beats_registration_alone_on_case3_and_is_no_worse_on_case1_on_every_rig() {
    for rig in ["waymo5", "nuscenes6", "mono"] {
        let scene = scene(rig, "tps");
        let root = scene.parent().unwrap().to_path_buf();
        for case in ["case1", "case3"] {
            let (online, never) = (
                root.join(format!("{case}-online")),
                root.join(format!("{case}-never")),
            );
            reconstruct(
                &scene,
                &online,
                &[
                    "--simulate",
                    case,
                    "--sim-seed",
                    "1",
                    "--network-size",
                    "112x70",
                ],
            );
            let windows = online.join("windows");
            reconstruct(
                &scene,
                &never,
                &[
                    "--predictions",
                    windows.to_str().unwrap(),
                    "--tps-at",
                    "never",
                ],
            );
            let (with_tps, without) = (metrics(&online), metrics(&never));
            for m in [&with_tps, &without] {
                assert_eq!(
                    m["trajectory"]["failure"], false,
                    "{rig} {case}: ATE above 5% of the path: {m}"
                );
            }
            let (chamfer_tps, chamfer_registration) = (
                number(&with_tps, "geometry", "chamfer_m"),
                number(&without, "geometry", "chamfer_m"),
            );
            eprintln!(
                "{rig} {case}: chamfer with TPS {chamfer_tps:.4} m, registration alone {chamfer_registration:.4} m"
            );
            assert!(
                chamfer_tps < chamfer_registration,
                "{rig} {case}: TPS {chamfer_tps} vs registration alone {chamfer_registration}"
            );
            assert_eq!(
                number(&with_tps, "trajectory", "ate_m"),
                number(&without, "trajectory", "ate_m"),
                "TPS moves points, not poses"
            );
        }
    }
}

#[test]
fn outputs_are_read_by_evo_and_plyfile_and_the_baselines_write_the_same_folder() {
    let scene = scene("waymo5", "outputs");
    let root = scene.parent().unwrap().to_path_buf();
    let talo_run = root.join("talo");
    reconstruct(
        &scene,
        &talo_run,
        &[
            "--simulate",
            "case2",
            "--network-size",
            "112x70",
            "--frames",
            "0..6",
        ],
    );
    let windows = talo_run.join("windows");
    for method in ["sim3", "sl4"] {
        let run_dir = root.join(method);
        reconstruct(
            &scene,
            &run_dir,
            &[
                "--predictions",
                windows.to_str().unwrap(),
                "--frames",
                "0..6",
                "--align",
                method,
            ],
        );
        let manifest: serde_json::Value =
            serde_json::from_slice(&std::fs::read(run_dir.join("run.json")).unwrap()).unwrap();
        assert_eq!(manifest["alignment"]["method"], method);
        // The import links the files into the run's cache rather than copying them.
        use std::os::unix::fs::MetadataExt;
        let inode = |p: std::path::PathBuf| std::fs::metadata(p).unwrap().ino();
        assert_eq!(
            inode(run_dir.join("windows/w00000.npz")),
            inode(windows.join("w00000.npz")),
            "{method}: the imported window is a hard link"
        );
        let m = metrics(&run_dir);
        assert!(
            number(&m, "trajectory", "ate_m").is_finite()
                && number(&m, "geometry", "chamfer_m").is_finite(),
            "{method}: {m}"
        );
    }
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(talo_run.join("run.json")).unwrap()).unwrap();
    assert_eq!(manifest["alignment"]["method"], "talo");
    assert_eq!(manifest["alignment"]["settings"]["tps_at"], "final");
    assert!(
        manifest["alignment"]["stats"]["refits"]
            .as_array()
            .is_some_and(|r| !r.is_empty())
    );
    let tum = std::fs::read_to_string(talo_run.join("trajectory.tum")).unwrap();
    assert_eq!(
        tum.lines().filter(|l| !l.starts_with('#')).count(),
        6,
        "one pose per frame"
    );

    if python_has("evo") {
        for file in [
            "trajectory.tum",
            "cameras/FRONT.tum",
            "cameras/SIDE_LEFT.tum",
        ] {
            let output = std::process::Command::new("evo_traj")
                .args(["tum", talo_run.join(file).to_str().unwrap()])
                .output()
                .expect("evo_traj runs");
            assert!(
                output.status.success(),
                "evo_traj on {file}: {}",
                describe(&output)
            );
            assert!(
                String::from_utf8_lossy(&output.stdout).contains("6 poses"),
                "{}",
                describe(&output)
            );
        }
    }
    if python_has("plyfile") {
        let script = "import sys, plyfile\nv = plyfile.PlyData.read(sys.argv[1])['vertex']\nprint(len(v), ' '.join(p.name for p in v.properties))";
        let printed = python(script, &[talo_run.join("map.ply").to_str().unwrap()]);
        let (count, properties) = printed.trim().split_once(' ').unwrap();
        assert!(count.parse::<usize>().unwrap() > 1000, "{printed}");
        assert_eq!(properties, "x y z red green blue confidence");
    }
}

/// The TUM file's poses as `(timestamp s, [tx, ty, tz, qx, qy, qz, qw])`.
fn tum_poses(path: &Path) -> Vec<(f64, [f64; 7])> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with('#'))
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
            (v[0], std::array::from_fn(|i| v[i + 1]))
        })
        .collect()
}

#[test]
fn stream_prints_each_window_once_with_the_frames_it_adds_and_their_final_poses() {
    let scene = scene("mono", "stream");
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(scene.join("scene.json")).unwrap()).unwrap();
    let timestamps: Vec<u64> = manifest["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["timestamp_ns"].as_u64().unwrap())
        .collect();
    for method in ["talo", "sim3"] {
        let run_dir = scratch(&format!("align-stream-{method}")).join("run");
        let output = talo(&[
            "-q",
            "reconstruct",
            scene.to_str().unwrap(),
            "-o",
            run_dir.to_str().unwrap(),
            "--simulate",
            "case3",
            "--network-size",
            "112x70",
            "--align",
            method,
            "--stream",
            "--no-rig-averaging",
        ]);
        assert!(output.status.success(), "{}", describe(&output));
        let lines: Vec<serde_json::Value> = String::from_utf8(output.stdout)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).expect("each stdout line is one JSON object"))
            .collect();
        let run: serde_json::Value =
            serde_json::from_slice(&std::fs::read(run_dir.join("run.json")).unwrap()).unwrap();
        assert_eq!(lines.len(), run["windows"].as_array().unwrap().len());
        // Every frame once, in order, at the scene's timestamp; without rig averaging (which
        // pools each frame's pose with the next window's, not yet aligned when the frame is
        // streamed) the streamed pose is the final one, up to the TUM file's printing.
        let trajectory = tum_poses(&run_dir.join("trajectory.tum"));
        let streamed: Vec<&serde_json::Value> = lines
            .iter()
            .flat_map(|l| l["frames"].as_array().unwrap())
            .collect();
        assert_eq!(streamed.len(), trajectory.len());
        for (k, line) in lines.iter().enumerate() {
            assert_eq!(line["window"], k);
            assert!(line["latency_ms"].as_f64().unwrap() >= 0.0);
            if k > 0 && method == "talo" {
                assert!(
                    line["control_points"]["created"].as_u64().unwrap() > 0,
                    "{line}"
                );
            }
        }
        for (i, (frame, (t, pose))) in streamed.iter().zip(&trajectory).enumerate() {
            assert_eq!(frame["frame"], i);
            let ns = frame["timestamp_ns"].as_u64().unwrap();
            assert_eq!(ns, timestamps[i]);
            assert!((ns as f64 * 1e-9 - t).abs() < 1e-6);
            let rows = &frame["T_world_from_camera"];
            for (axis, expected) in pose[..3].iter().enumerate() {
                let found = rows[axis][3].as_f64().unwrap();
                assert!(
                    (found - expected).abs() < 1e-9,
                    "{method} frame {i}: t{axis} {found} streamed, {expected} in trajectory.tum"
                );
            }
        }
    }
}

#[test]
fn a_stream_reader_that_goes_away_ends_the_stream_not_the_run() {
    let scene = scene("mono", "stream-cut");
    let run_dir = scratch("align-stream-cut").join("run");
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_talo"))
        .args(["-q", "reconstruct", scene.to_str().unwrap(), "-o"])
        .arg(&run_dir)
        .args([
            "--simulate",
            "case1",
            "--network-size",
            "112x70",
            "--stream",
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take()); // the reader closes the pipe before the first line
    let output = child.wait_with_output().unwrap();
    assert!(output.status.success(), "{}", describe(&output));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("--stream stopped"), "{stderr}");
    assert!(run_dir.join("run.json").is_file() && run_dir.join("map.ply").is_file());
}

/// Copies the scene folder `from` into `to` without its manifest, and returns a writer of `to`'s
/// manifest with the first `n` frames of `from`'s (written whole, then renamed into place).
fn growing_copy(from: &Path, to: &Path) -> impl Fn(usize) {
    fn copy(from: &Path, to: &Path) {
        std::fs::create_dir_all(to).unwrap();
        for entry in std::fs::read_dir(from).unwrap().map(|e| e.unwrap()) {
            let target = to.join(entry.file_name());
            if entry.file_type().unwrap().is_dir() {
                copy(&entry.path(), &target);
            } else if entry.file_name() != "scene.json" {
                std::fs::copy(entry.path(), target).unwrap();
            }
        }
    }
    copy(from, to);
    let full: serde_json::Value =
        serde_json::from_slice(&std::fs::read(from.join("scene.json")).unwrap()).unwrap();
    let to = to.to_path_buf();
    move |n| {
        let mut scene = full.clone();
        scene["frames"].as_array_mut().unwrap().truncate(n);
        let temporary = to.join(".scene.json.writing");
        std::fs::write(&temporary, serde_json::to_vec(&scene).unwrap()).unwrap();
        std::fs::rename(&temporary, to.join("scene.json")).unwrap();
    }
}

/// A stream line without its latency (the one field that differs between two runs).
fn without_latency(line: &str) -> serde_json::Value {
    let mut value: serde_json::Value = serde_json::from_str(line).unwrap();
    value.as_object_mut().unwrap().remove("latency_ms");
    value
}

/// The simulator settings and `--stream` of the `--follow` tests and their batch runs.
const FOLLOW_COMMON: [&str; 5] = [
    "--simulate",
    "case3",
    "--network-size",
    "112x70",
    "--stream",
];

/// `talo reconstruct SCENE -o RUN_DIR` with [`FOLLOW_COMMON`] and `extra`, started with its
/// stdout and stderr piped.
fn spawn_reconstruct(scene: &Path, run_dir: &Path, extra: &[&str]) -> std::process::Child {
    use std::process::{Command, Stdio};
    Command::new(env!("CARGO_BIN_EXE_talo"))
        .args(["-q", "reconstruct", scene.to_str().unwrap(), "-o"])
        .arg(run_dir)
        .args(FOLLOW_COMMON)
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// [`spawn_reconstruct`] with `--follow` and `extra`.
fn follow(scene: &Path, run_dir: &Path, extra: &[&str]) -> std::process::Child {
    spawn_reconstruct(scene, run_dir, &[&["--follow"], extra].concat())
}

/// The stream lines (without latency) of a batch run of `scene` into `run_dir` with
/// [`FOLLOW_COMMON`] and `extra`.
fn batch_stream(scene: &Path, run_dir: &Path, extra: &[&str]) -> Vec<serde_json::Value> {
    let output = reconstruct(scene, run_dir, &[&FOLLOW_COMMON[..], extra].concat());
    String::from_utf8(output.stdout)
        .unwrap()
        .lines()
        .map(without_latency)
        .collect()
}

/// Asserts that the followed run's trajectory, map and alignment are the batch run's, byte for
/// byte.
fn assert_outputs_equal(followed: &Path, batch: &Path) {
    for file in ["trajectory.tum", "map.ply", "alignment.json"] {
        assert!(
            std::fs::read(followed.join(file)).unwrap() == std::fs::read(batch.join(file)).unwrap(),
            "{file} of the followed run is the batch run's"
        );
    }
}

/// The window files in `run_dir`'s cache.
fn window_files(run_dir: &Path) -> usize {
    std::fs::read_dir(run_dir.join("windows")).map_or(0, |entries| {
        (entries.filter_map(|e| e.ok()))
            .filter(|e| e.file_name().to_string_lossy().ends_with(".npz"))
            .count()
    })
}

#[test]
fn drop_windows_keeps_at_most_two_window_files_and_writes_what_a_run_that_keeps_them_writes() {
    use std::io::BufRead;
    let scene = scene("waymo5", "drop");
    let dir = scratch("align-drop");
    let (dropped, kept) = (dir.join("dropped"), dir.join("kept"));
    let mut child = spawn_reconstruct(&scene, &dropped, &["--drop-windows"]);
    // As each window is streamed, the cache holds at most the next one, being made or read.
    let mut most = 0;
    let mut lines = Vec::new();
    for line in std::io::BufReader::new(child.stdout.take().unwrap()).lines() {
        most = most.max(window_files(&dropped));
        lines.push(without_latency(&line.unwrap()));
    }
    let output = child.wait_with_output().unwrap();
    assert!(output.status.success(), "{}", describe(&output));
    assert_eq!(lines.len(), 5, "10 frames, 2 new per window");
    assert!(most <= 2, "{most} window files at once");
    assert_eq!(window_files(&dropped), 0);
    assert_eq!(lines, batch_stream(&scene, &kept, &[]));
    assert_eq!(window_files(&kept), 5);
    assert_outputs_equal(&dropped, &kept);

    // What needs the windows says so; the evaluation goes on without the truth error.
    let ply = dir.join("export.ply");
    let output = talo(&[
        "export",
        dropped.to_str().unwrap(),
        "--ply",
        ply.to_str().unwrap(),
    ]);
    assert_eq!(output.status.code(), Some(2), "{}", describe(&output));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("w00000.npz") && stderr.contains("--drop-windows"),
        "{stderr}"
    );
    assert!(!ply.exists());
    let (metrics, with_windows) = (metrics(&dropped), metrics(&kept));
    assert_eq!(metrics["trajectory"], with_windows["trajectory"]);
    assert!(with_windows["geometry"]["truth_error_mean_m"].is_f64());
    assert!(
        metrics["geometry"]["truth_error_mean_m"].is_null(),
        "{metrics}"
    );
    assert!(
        metrics["notes"].to_string().contains("w00000.npz"),
        "{metrics}"
    );
}

#[test]
fn a_followed_run_stopped_by_a_signal_is_finished_as_a_run_of_the_frames_it_aligned() {
    use std::io::BufRead;
    let full = scene("mono", "follow-stop");
    let dir = full.parent().unwrap();
    let growing = dir.join("growing");
    let write_frames = growing_copy(&full, &growing);
    let (followed, batch) = (dir.join("followed"), dir.join("batch"));
    write_frames(7);
    // Keeping no windows, as a live drive too long to cache would.
    let mut child = follow(&growing, &followed, &["--drop-windows"]);
    let mut stdout = std::io::BufReader::new(child.stdout.take().unwrap());
    let mut streamed = Vec::new();
    for _ in 0..3 {
        let mut line = String::new();
        stdout.read_line(&mut line).unwrap();
        streamed.push(without_latency(&line));
    }
    // Windows 0–2 (frames 0–5) are aligned; window 3 waits for frame 7, which never comes.
    std::thread::sleep(std::time::Duration::from_millis(300));
    // SAFETY: kill only sends a signal to the child, which is still running (it waits for frames).
    assert_eq!(
        unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGINT) },
        0
    );
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut stdout, &mut rest).unwrap();
    let output = child.wait_with_output().unwrap();
    assert!(output.status.success(), "{}", describe(&output));
    assert!(rest.is_empty(), "no window after the signal: {rest}");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("--follow was stopped after window 2: the run holds its 6 frames"),
        "{stderr}"
    );
    // The run is that of the 6 frames its windows hold.
    assert_eq!(
        streamed,
        batch_stream(&full, &batch, &["--frames", "0..6"]),
        "the streamed windows are the batch run's"
    );
    assert_outputs_equal(&followed, &batch);
    assert_eq!((window_files(&followed), window_files(&batch)), (0, 3));
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(followed.join("run.json")).unwrap()).unwrap();
    assert_eq!(manifest["frames"].as_array().unwrap().len(), 6);
    let leftovers: Vec<_> = std::fs::read_dir(&followed)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|name| name.starts_with('.'))
        .collect();
    assert!(leftovers.is_empty(), "temporaries left: {leftovers:?}");
}

#[test]
fn follow_aligns_a_growing_scene_as_its_frames_arrive_and_equals_a_batch_run() {
    use std::io::BufRead;
    use std::time::Duration;
    let full = scene("waymo5", "follow");
    let dir = full.parent().unwrap();
    let growing = dir.join("growing");
    let write_frames = growing_copy(&full, &growing);
    let (followed, batch) = (dir.join("followed"), dir.join("batch"));
    let mut child = follow(&growing, &followed, &["--until-frames", "10"]);
    // talo waits for the manifest; the lines come through a channel as they are printed.
    std::thread::sleep(Duration::from_millis(300));
    let (sender, lines) = std::sync::mpsc::channel();
    let stdout = child.stdout.take().unwrap();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(stdout).lines() {
            let _ = sender.send(line.unwrap());
        }
    });
    write_frames(3);
    let first = lines
        .recv_timeout(Duration::from_secs(120))
        .expect("window 0 is streamed while the scene has 3 of its 10 frames");
    // Nothing more can be aligned until window 1's frames (2 and 3) are all there.
    assert!(
        lines.recv_timeout(Duration::from_millis(500)).is_err(),
        "window 1 waits for frame 3"
    );
    for n in 4..=10 {
        write_frames(n);
        std::thread::sleep(Duration::from_millis(50));
    }
    let output = child.wait_with_output().unwrap();
    assert!(output.status.success(), "{}", describe(&output));
    let mut streamed = vec![first];
    streamed.extend(lines.try_iter());
    let followed_lines: Vec<serde_json::Value> =
        streamed.iter().map(|l| without_latency(l)).collect();
    assert_eq!(followed_lines.len(), 5, "10 frames, 2 new per window");
    assert_eq!(
        followed_lines,
        batch_stream(&full, &batch, &[]),
        "the streamed windows are the batch run's"
    );
    assert_outputs_equal(&followed, &batch);
    // Following without an end, a scene whose frames are rewritten instead of appended is
    // refused, naming its manifest.
    write_frames(6);
    let mut child = follow(&growing, &dir.join("rewritten"), &[]);
    let mut stdout = std::io::BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    stdout.read_line(&mut line).unwrap();
    assert!(line.contains("\"window\":0"), "{line}");
    write_frames(2);
    let output = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("scene.json") && stderr.contains("frames changed"),
        "{stderr}"
    );
    let conflict = talo(&[
        "reconstruct",
        growing.to_str().unwrap(),
        "-o",
        dir.join("conflict").to_str().unwrap(),
        "--follow",
        "--predictions",
        "x",
    ]);
    assert_eq!(
        conflict.status.code(),
        Some(2),
        "--follow with --predictions"
    );
}
