//! `tools/ray/talo_batch.py` on a local Ray (2 CPUs): three tiny synthetic scenes and one broken
//! input, a Ray worker killed in the middle of a reconstruction, the results table against the
//! same commands run by hand, and a second submission that skips every finished stage.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::{describe, python, python_has, scratch, talo};

fn s(path: &Path) -> &str {
    path.to_str().expect("utf-8 path")
}

/// The scenes: (name, synth options, reconstruct options, export options). `slow` is the one whose
/// worker is killed; its reconstruction is the longest.
const SCENES: [(&str, &str, &str, &str); 3] = [
    (
        "slow",
        "--rig waymo5 --frames 12 --width 128 --height 80 --seed 4",
        "--simulate case3 --network-size 112x70",
        "--las map.las",
    ),
    (
        "ring",
        "--rig nuscenes6 --frames 6 --width 96 --height 64 --seed 5",
        "--simulate case3 --network-size 112x70 --align sim3",
        "--tum traj.tum",
    ),
    (
        "mono",
        "--rig mono --frames 8 --width 96 --height 64 --seed 6",
        "--simulate case2 --network-size 112x70",
        "--las map.las",
    ),
];

fn words(text: &str) -> Vec<String> {
    text.split(' ').map(String::from).collect()
}

fn batch(manifest: &Path, out: &Path) -> Child {
    Command::new("python3")
        .args([
            "tools/ray/talo_batch.py",
            s(manifest),
            "--out",
            s(out),
            "--talo",
            env!("CARGO_BIN_EXE_talo"),
            "--num-cpus",
            "2",
        ])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("python3 runs")
}

/// The pid of a running `talo reconstruct` whose arguments contain `needle`, and its parent's.
fn find_reconstruct(needle: &str) -> Option<(u32, u32)> {
    for entry in std::fs::read_dir("/proc").ok()?.filter_map(|e| e.ok()) {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(cmdline) = std::fs::read(entry.path().join("cmdline")) else {
            continue;
        };
        let args: Vec<String> = cmdline
            .split(|&b| b == 0)
            .map(|a| String::from_utf8_lossy(a).into_owned())
            .collect();
        if args.iter().any(|a| a == "reconstruct") && args.iter().any(|a| a.contains(needle)) {
            let stat = std::fs::read_to_string(entry.path().join("stat")).ok()?;
            // Field 4 of /proc/PID/stat, after the parenthesised command name.
            let parent = stat
                .rsplit_once(')')?
                .1
                .split_whitespace()
                .nth(1)?
                .parse()
                .ok()?;
            return Some((pid, parent));
        }
    }
    None
}

/// Whether process `pid` exists and is not a zombie.
fn alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .ok()
        .and_then(|stat| {
            stat.rsplit_once(')')
                .map(|(_, rest)| rest.trim_start().starts_with('Z'))
        })
        .is_some_and(|zombie| !zombie)
}

/// The rows of results.parquet, read with pyarrow, as JSON objects.
fn rows(out: &Path) -> Vec<serde_json::Value> {
    let text = python(
        "import sys, json, pyarrow.parquet as pq\nprint(json.dumps(pq.read_table(sys.argv[1]).to_pylist()))",
        &[s(&out.join("results.parquet"))],
    );
    serde_json::from_str::<Vec<serde_json::Value>>(&text).expect("rows as JSON")
}

fn row<'a>(rows: &'a [serde_json::Value], name: &str) -> &'a serde_json::Value {
    rows.iter()
        .find(|r| r["name"] == name)
        .unwrap_or_else(|| panic!("no row {name}: {rows:?}"))
}

#[test]
fn a_manifest_runs_on_local_ray_with_retries_failures_and_skips_and_matches_the_commands_by_hand() {
    if !python_has("ray") || !python_has("pyarrow") {
        return;
    }
    let dir = scratch("ray-batch");
    std::fs::write(dir.join("broken.tfrecord"), b"not a tfrecord").unwrap();
    let mut manifest = String::new();
    for (name, synth, reconstruct, export) in SCENES {
        manifest += &serde_json::json!({
            "name": name, "synth": words(synth), "reconstruct": words(reconstruct),
            "export": words(export),
        })
        .to_string();
        manifest += "\n";
    }
    manifest += r#"{"name": "broken", "ingest": ["waymo", "broken.tfrecord"], "reconstruct": ["--simulate", "case3"]}"#;
    manifest += "\n";
    let manifest_path = dir.join("scenes.jsonl");
    std::fs::write(&manifest_path, manifest).unwrap();
    let out = dir.join("out");

    // First submission: kill the Ray worker running `slow`'s reconstruction as soon as it starts.
    let child = batch(&manifest_path, &out);
    let needle = format!("{}", out.join("slow/run").display());
    let started = Instant::now();
    let killed = loop {
        if let Some((pid, worker)) = find_reconstruct(&needle) {
            // The shell's own `kill`: no kill program need be installed.
            let status = Command::new("sh")
                .args(["-c", &format!("kill -9 {worker}")])
                .status();
            assert!(
                status.is_ok_and(|s| s.success()),
                "kill the worker {worker}"
            );
            break pid;
        }
        assert!(
            started.elapsed() < Duration::from_secs(100),
            "slow's reconstruction never started"
        );
        std::thread::sleep(Duration::from_millis(10));
    };
    let first = child.wait_with_output().expect("the batch finishes");
    // A scene failed (broken), so the batch exits 1; the killed task was retried.
    assert_eq!(first.status.code(), Some(1), "{}", describe(&first));
    let table = rows(&out);
    assert_eq!(table.len(), 4, "{table:?}");
    let broken = row(&table, "broken");
    assert_eq!(broken["status"], "failed");
    assert_eq!(broken["failed_stage"], "scene");
    assert_eq!(broken["exit_code"], 2);
    assert!(
        broken["message"]
            .as_str()
            .unwrap()
            .contains("broken.tfrecord"),
        "{broken}"
    );
    assert_eq!(broken["reconstruct"], "not-run");
    let summary = String::from_utf8_lossy(&first.stdout);
    assert!(
        summary.contains("failed: broken: scene (exit 2)"),
        "{summary}"
    );
    assert!(!alive(killed), "the killed worker's talo died with it");

    // The same commands by hand give the same metrics.
    for (name, synth, reconstruct, _) in SCENES {
        let r = row(&table, name);
        assert_eq!(r["status"], "ok", "{r}");
        for stage in ["scene", "reconstruct", "eval", "export"] {
            assert_eq!(r[stage], "ran", "{name} {stage}: {r}");
        }
        let by_hand = dir.join("by-hand").join(name);
        let (scene, run) = (by_hand.join("scene"), by_hand.join("run"));
        let mut args = vec!["-q", "synth", "-o", s(&scene)];
        let synth = words(synth);
        args.extend(synth.iter().map(String::as_str));
        assert!(talo(&args).status.success());
        let reconstruct = words(reconstruct);
        let mut args = vec!["-q", "reconstruct", s(&scene), "-o", s(&run)];
        args.extend(reconstruct.iter().map(String::as_str));
        assert!(talo(&args).status.success());
        assert!(talo(&["-q", "eval", s(&run), "--json"]).status.success());
        let metrics: serde_json::Value =
            serde_json::from_slice(&std::fs::read(run.join("metrics.json")).unwrap()).unwrap();
        for (column, value) in [
            ("ate_m", &metrics["trajectory"]["ate_m"]),
            ("rre_deg", &metrics["trajectory"]["rre_deg"]),
            ("are_deg", &metrics["trajectory"]["are_deg"]),
            ("chamfer_m", &metrics["geometry"]["chamfer_m"]),
            ("fscore_0.2", &metrics["geometry"]["fscore"][0]["fscore"]),
            (
                "truth_error_mean_m",
                &metrics["geometry"]["truth_error_mean_m"],
            ),
        ] {
            // Equal up to the last bits: eval's parallel sums are not added in a fixed order.
            let (found, expected) = (r[column].as_f64().unwrap(), value.as_f64().unwrap());
            assert!(
                (found - expected).abs() <= 1e-12 * expected.abs(),
                "{name} {column}: {found} against {expected} by hand"
            );
        }
        let frames = synth[synth.iter().position(|a| a == "--frames").unwrap() + 1].clone();
        assert_eq!(r["frames"].to_string(), frames, "{r}");
        let method = if name == "ring" { "sim3" } else { "talo" };
        assert_eq!(r["method"], method, "{r}");
    }
    assert!(out.join("slow/map.las").is_file() && out.join("ring/traj.tum").is_file());

    // Second submission: every finished stage is skipped, and nothing is rewritten.
    let record = out.join("slow/stages/reconstruct.json");
    let before = std::fs::read(&record).unwrap();
    let second = batch(&manifest_path, &out).wait_with_output().unwrap();
    assert_eq!(second.status.code(), Some(1), "{}", describe(&second));
    let again = rows(&out);
    for (name, ..) in SCENES {
        let r = row(&again, name);
        for stage in ["scene", "reconstruct", "eval", "export"] {
            assert_eq!(r[stage], "skipped", "{name} {stage}: {r}");
            assert_eq!(r[format!("{stage}_s")], 0.0, "{name} {stage}: {r}");
        }
        assert_eq!(r["ate_m"], row(&table, name)["ate_m"]);
    }
    assert_eq!(std::fs::read(&record).unwrap(), before);
    assert_eq!(row(&again, "broken")["failed_stage"], "scene");
}

/// A manifest line that cannot run is refused before Ray starts, naming the file and line.
#[test]
fn a_bad_manifest_is_refused_with_its_line_and_exit_2() {
    if !python_has("ray") || !python_has("pyarrow") {
        return;
    }
    let dir = scratch("ray-batch-bad");
    for (line, words) in [
        (r#"{"name": "../escape", "synth": []}"#, "name"),
        (
            r#"{"name": "a", "synth": [], "scene": "x"}"#,
            "exactly one of",
        ),
        (r#"{"name": "a", "synth": ["--frames", 8]}"#, "synth"),
        ("not json", "not JSON"),
    ] {
        let manifest = dir.join("m.jsonl");
        std::fs::write(
            &manifest,
            format!("{{\"name\": \"ok\", \"synth\": []}}\n{line}\n"),
        )
        .unwrap();
        let out: PathBuf = dir.join("out");
        let done = batch(&manifest, &out).wait_with_output().unwrap();
        let stderr = String::from_utf8_lossy(&done.stderr);
        assert_eq!(done.status.code(), Some(2), "{line}: {}", describe(&done));
        assert!(
            stderr.contains("m.jsonl:2") && stderr.contains(words),
            "{line}: {stderr}"
        );
        assert!(!out.exists(), "{line}: nothing written");
    }
}
