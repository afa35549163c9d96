//! `talo eval` end to end: the trajectory metrics against evo (the standard tool), the geometry
//! metrics against a brute-force nearest-neighbour computation through PLY and LAS files, the
//! ground truth scoring zero on a synthetic scene (also after a similarity), comparison tables,
//! the plot, and bad inputs failing with exit code 2 and a message naming the file and line.
// Transforms are named by their frames, `T_world_from_camera`, as in the library.
#![allow(non_snake_case)]

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::{describe, python, python_has, scratch, talo};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde_json::Value;
use talo::geom::{Mat3, Rigid3, Sim3, Vec3, rotation_from_quat_wxyz};
use talo::run::ply::{PointCloud, write_ply};
use talo::run::tum::{TumPose, timestamp_s_from_ns, write_tum};
use talo::scene::Scene;

fn s(path: &Path) -> &str {
    path.to_str().expect("utf-8 path")
}

fn json_of(output: &std::process::Output) -> Value {
    assert!(output.status.success(), "{}", describe(output));
    serde_json::from_slice(&output.stdout)
        .unwrap_or_else(|e| panic!("not JSON ({e}):\n{}", describe(output)))
}

fn number(value: &Value, pointer: &str) -> f64 {
    value
        .pointer(pointer)
        .and_then(Value::as_f64)
        .unwrap_or_else(|| panic!("no number at {pointer} in {value}"))
}

fn small_rotation(rng: &mut ChaCha8Rng, sigma_deg: f64) -> Mat3 {
    let axis = Vec3::from_fn(|_, _| rng.sample::<f64, _>(StandardNormal));
    let angle = sigma_deg.to_radians() * rng.sample::<f64, _>(StandardNormal);
    let half = 0.5 * angle;
    let axis = axis.normalize() * half.sin();
    rotation_from_quat_wxyz([half.cos(), axis.x, axis.y, axis.z])
}

/// A ground-truth drive of `n` poses at 2 Hz and a noisy estimate of it in another similarity frame.
fn drive_and_noisy_estimate(n: usize) -> (Vec<TumPose>, Vec<TumPose>) {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let T_estimate_from_world = Sim3 {
        scale: 0.4,
        rotation: rotation_from_quat_wxyz([0.8, 0.3, -0.4, 0.33]),
        translation: Vec3::new(12.0, -40.0, 3.5),
    };
    let mut gt = Vec::new();
    let mut estimate = Vec::new();
    for i in 0..n {
        let t = 1_700_000_000.0 + 0.5 * i as f64;
        let a = i as f64 * 0.08;
        let heading = 0.3 * (2.0 * a).cos();
        let yaw = rotation_from_quat_wxyz([(heading / 2.0).cos(), 0.0, 0.0, (heading / 2.0).sin()]);
        // OpenCV camera looking along the heading: camera z forward = world x.
        let camera_axes = Mat3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0);
        let pose = Rigid3::new(
            yaw * camera_axes,
            Vec3::new(4.0 * i as f64, 15.0 * (2.0 * a).sin(), 1.6 + 0.2 * a.sin()),
        );
        let noisy = Rigid3::new(
            pose.rotation * small_rotation(&mut rng, 0.4),
            pose.translation + Vec3::from_fn(|_, _| 0.05 * rng.sample::<f64, _>(StandardNormal)),
        );
        gt.push(TumPose::new(t, pose));
        estimate.push(TumPose::new(
            t,
            T_estimate_from_world.transform_pose(&noisy),
        ));
    }
    (gt, estimate)
}

/// The rmse in `stats.json` of an evo results archive.
fn evo_rmse(zip: &Path) -> f64 {
    let script = "import json, sys, zipfile\nprint(json.load(zipfile.ZipFile(sys.argv[1]).open('stats.json'))['rmse'])";
    python(script, &[s(zip)])
        .trim()
        .parse()
        .expect("a number from evo's stats.json")
}

fn run_evo(dir: &Path, tool: &str, args: &[&str]) {
    let output = Command::new(tool)
        .args(args)
        .current_dir(dir)
        .env("MPLBACKEND", "Agg")
        .output()
        .unwrap_or_else(|e| panic!("{tool} runs (evo from tools/requirements-test.txt): {e}"));
    assert!(output.status.success(), "{tool}: {}", describe(&output));
}

#[test]
fn trajectory_metrics_agree_with_evo_ape_and_rpe() {
    if !python_has("evo") {
        return;
    }
    let dir = scratch("eval-evo");
    let (gt, estimate) = drive_and_noisy_estimate(50);
    let (gt_path, est_path) = (dir.join("gt.tum"), dir.join("est.tum"));
    write_tum(&gt_path, &gt).unwrap();
    write_tum(&est_path, &estimate).unwrap();

    let talo_json = |align: &str| {
        json_of(&talo(&[
            "eval",
            "--traj",
            s(&est_path),
            "--gt-traj",
            s(&gt_path),
            "--traj-align",
            align,
            "--json",
            "-q",
        ]))
    };
    let sim3 = talo_json("sim3");
    let se3 = talo_json("se3");

    let evo = |tool: &str, name: &str, extra: &[&str]| {
        let zip = dir.join(format!("{name}.zip"));
        let mut args = vec![
            "tum",
            "gt.tum",
            "est.tum",
            "--save_results",
            s(&zip),
            "--no_warnings",
        ];
        args.extend_from_slice(extra);
        run_evo(&dir, tool, &args);
        evo_rmse(&zip)
    };
    let rpe = ["--delta", "1", "--delta_unit", "f"];
    let ape_sim3 = evo("evo_ape", "ape-sim3", &["-as"]);
    let rte_sim3 = evo(
        "evo_rpe",
        "rte-sim3",
        &[&["-as", "--pose_relation", "trans_part"][..], &rpe].concat(),
    );
    let rre_sim3 = evo(
        "evo_rpe",
        "rre-sim3",
        &[&["-as", "--pose_relation", "angle_deg"][..], &rpe].concat(),
    );
    let are_sim3 = evo(
        "evo_ape",
        "are-sim3",
        &["-as", "--pose_relation", "angle_deg"],
    );
    let ape_se3 = evo("evo_ape", "ape-se3", &["-a"]);

    let ate = number(&sim3, "/trajectory/ate_m");
    let rte = number(&sim3, "/trajectory/rte_m");
    let rre = number(&sim3, "/trajectory/rre_deg");
    assert!(
        (ate - ape_sim3).abs() < 1e-6,
        "ATE talo {ate} evo {ape_sim3}"
    );
    assert!(
        (rte - rte_sim3).abs() < 1e-6,
        "RTE talo {rte} evo {rte_sim3}"
    );
    assert!(
        (rre - rre_sim3).abs() < 1e-6,
        "RRE talo {rre} evo {rre_sim3}"
    );
    let are = number(&sim3, "/trajectory/are_deg");
    assert!(
        (are - are_sim3).abs() < 1e-6,
        "ARE talo {are} evo {are_sim3}"
    );
    assert!((number(&se3, "/trajectory/ate_m") - ape_se3).abs() < 1e-6);
    // The estimate is noisy and scaled: the metrics are far from zero, so the agreement means
    // something, and the scale is recovered.
    assert!(
        ate > 0.03 && rte > 0.03 && rre > 0.2 && are > 0.2,
        "{ate} {rte} {rre} {are}"
    );
    assert!((number(&sim3, "/trajectory/scale") - 2.5).abs() < 0.05);
    assert_eq!(sim3["trajectory"]["poses"], 50);
    assert_eq!(sim3["trajectory"]["failure"], false);
}

/// A random cloud on a 1/1024 m grid, so that f32 PLY and LAS with scale 1/1024 hold it exactly.
fn grid_cloud(rng: &mut ChaCha8Rng, n: usize, spread_m: f64, far_fraction: f64) -> Vec<Vec3> {
    (0..n)
        .map(|_| {
            let spread = if rng.random::<f64>() < far_fraction {
                6.0 * spread_m
            } else {
                spread_m
            };
            Vec3::from_fn(|_, _| {
                (spread * rng.sample::<f64, _>(StandardNormal) * 1024.0).round() / 1024.0
            })
        })
        .collect()
}

fn brute_force_mean(from: &[Vec3], to: &[Vec3], max_dist_m: f64) -> f64 {
    let sum: f64 = from
        .iter()
        .map(|p| {
            to.iter()
                .map(|q| (p - q).norm())
                .fold(f64::INFINITY, f64::min)
                .min(max_dist_m)
        })
        .sum();
    sum / from.len() as f64
}

/// The fraction of `from` closer than `tau_m` to a point of `to`, by trying every pair.
fn brute_force_within(from: &[Vec3], to: &[Vec3], tau_m: f64) -> f64 {
    let within = from
        .iter()
        .filter(|p| to.iter().any(|q| (*p - q).norm() < tau_m))
        .count();
    within as f64 / from.len() as f64
}

fn write_las(path: &Path, points: &[Vec3]) {
    let mut builder = las::Builder::from((1, 2));
    let transform = las::Transform {
        scale: 1.0 / 1024.0,
        offset: 0.0,
    };
    builder.transforms = las::Vector {
        x: transform,
        y: transform,
        z: transform,
    };
    let mut writer = las::Writer::from_path(path, builder.into_header().unwrap()).unwrap();
    for p in points {
        writer
            .write_point(las::Point {
                x: p.x,
                y: p.y,
                z: p.z,
                ..Default::default()
            })
            .unwrap();
    }
    writer.close().unwrap();
}

#[test]
fn accuracy_and_completeness_equal_brute_force_through_ply_and_las_files() {
    let dir = scratch("eval-clouds");
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let gt = grid_cloud(&mut rng, 3000, 4.0, 0.0);
    let predicted = grid_cloud(&mut rng, 2500, 4.0, 0.3);
    let (predicted_path, gt_ply, gt_las) =
        (dir.join("est.ply"), dir.join("gt.ply"), dir.join("gt.las"));
    write_ply(
        &predicted_path,
        &PointCloud::from_positions(predicted.clone()),
    )
    .unwrap();
    write_ply(&gt_ply, &PointCloud::from_positions(gt.clone())).unwrap();
    write_las(&gt_las, &gt);

    for (gt_path, max_dist) in [(&gt_ply, "10"), (&gt_las, "10"), (&gt_ply, "2.5")] {
        let max_dist_m: f64 = max_dist.parse().unwrap();
        let report = json_of(&talo(&[
            "eval",
            "--cloud",
            s(&predicted_path),
            "--gt-cloud",
            s(gt_path),
            "--max-dist",
            max_dist,
            "--fscore-at",
            "0.5,1,2.5",
            "--json",
            "-q",
        ]));
        // Precision, recall and F-score at each τ, against every pair tried.
        let fscores = report["geometry"]["fscore"].as_array().unwrap();
        assert_eq!(fscores.len(), 3);
        for (f, tau_m) in fscores.iter().zip([0.5, 1.0, 2.5]) {
            let precision = brute_force_within(&predicted, &gt, tau_m);
            let recall = brute_force_within(&gt, &predicted, tau_m);
            assert_eq!(number(f, "/tau_m"), tau_m);
            assert!(
                (number(f, "/precision") - precision).abs() < 1e-12,
                "{f} vs {precision}"
            );
            assert!(
                (number(f, "/recall") - recall).abs() < 1e-12,
                "{f} vs {recall}"
            );
            let fscore = 2.0 * precision * recall / (precision + recall);
            assert!(
                (number(f, "/fscore") - fscore).abs() < 1e-12,
                "{f} vs {fscore}"
            );
            assert!(
                precision > 0.01 && precision < 0.99,
                "τ = {tau_m} is exercised"
            );
        }
        let accuracy = brute_force_mean(&predicted, &gt, max_dist_m);
        let completeness = brute_force_mean(&gt, &predicted, max_dist_m);
        let found = |key: &str| number(&report, &format!("/geometry/{key}"));
        assert!(
            (found("accuracy_m") - accuracy).abs() < 1e-9,
            "{} vs {accuracy}",
            found("accuracy_m")
        );
        assert!((found("completeness_m") - completeness).abs() < 1e-9);
        assert!((found("chamfer_m") - 0.5 * (accuracy + completeness)).abs() < 1e-9);
        assert!(
            found("accuracy_clamped_fraction") > 0.02,
            "the clamp is exercised at {max_dist} m"
        );
        assert_eq!(report["geometry"]["gt_points"], 3000);
    }
    let unclamped = brute_force_mean(&predicted, &gt, f64::INFINITY);
    assert!(
        unclamped > brute_force_mean(&predicted, &gt, 10.0) + 0.1,
        "the clamp changes the result"
    );

    let voxel = json_of(&talo(&[
        "eval",
        "--cloud",
        s(&predicted_path),
        "--gt-cloud",
        s(&gt_ply),
        "--voxel",
        "2",
        "--json",
        "-q",
    ]));
    let points = voxel["geometry"]["gt_points"].as_u64().unwrap();
    assert!(
        points > 10 && points < 3000,
        "voxel downsampling keeps one point per cell: {points}"
    );
    assert_eq!(number(&voxel, "/geometry/voxel_m"), 2.0);
}

/// A run folder holding a scene's own ground truth, carried by `T_estimate_from_world`: the
/// reference and every camera's trajectory, and as map the LiDAR points the cameras see.
fn ground_truth_run(scene_dir: &Path, run_dir: &Path, T_estimate_from_world: &Sim3) -> usize {
    let scene = Scene::read(scene_dir).unwrap();
    let cameras: Vec<&talo::scene::Camera> = scene.cameras.iter().collect();
    let frames: Vec<&talo::scene::Frame> = scene.frames.iter().collect();
    std::fs::create_dir_all(run_dir).unwrap();
    let manifest = serde_json::json!({
        "tool": "talo test",
        "scene_dir": std::fs::canonicalize(scene_dir).unwrap(),
        "cameras": cameras.iter().map(|c| c.name.clone()).collect::<Vec<_>>(),
        "frames": frames.iter().map(|f| f.index).collect::<Vec<_>>(),
    });
    std::fs::write(
        run_dir.join("run.json"),
        serde_json::to_vec_pretty(&manifest).unwrap(),
    )
    .unwrap();
    for (k, camera) in cameras.iter().enumerate() {
        let poses: Vec<TumPose> = frames
            .iter()
            .map(|f| {
                let T_world_from_camera = f.T_world_from_ego() * camera.T_ego_from_camera();
                TumPose::new(
                    timestamp_s_from_ns(f.timestamp_ns),
                    T_estimate_from_world.transform_pose(&T_world_from_camera),
                )
            })
            .collect();
        if k == 0 {
            write_tum(&run_dir.join("trajectory.tum"), &poses).unwrap();
        }
        write_tum(
            &run_dir.join("cameras").join(format!("{}.tum", camera.name)),
            &poses,
        )
        .unwrap();
    }
    let visible =
        talo::eval::ground_truth::visible_lidar_points(scene_dir, &cameras, &frames).unwrap();
    let map: Vec<Vec3> = visible
        .iter()
        .map(|p| T_estimate_from_world.transform_point(p))
        .collect();
    write_ply(&run_dir.join("map.ply"), &PointCloud::from_positions(map)).unwrap();
    frames
        .iter()
        .map(|f| f.lidar.as_ref().map_or(0, |l| l.num_points as usize))
        .sum()
}

fn synth_scene(dir: &Path) -> PathBuf {
    let scene_dir = dir.join("scene");
    common::synth(
        &scene_dir,
        &[
            "--rig", "waymo5", "--frames", "6", "--width", "64", "--height", "48",
        ],
    );
    scene_dir
}

fn assert_zero_errors(report: &Value) {
    let t = &report["trajectory"];
    assert!(
        number(t, "/ate_m") < 1e-9 && number(t, "/rte_m") < 1e-9,
        "{t}"
    );
    assert!(number(t, "/rre_deg") < 1e-6, "{t}");
    let g = &report["geometry"];
    // The map is stored as f32: world coordinates of up to ~100 m round to a few micrometres.
    assert!(number(g, "/chamfer_m") < 1e-5, "{g}");
    assert!(
        number(g, "/accuracy_m") < 1e-5 && number(g, "/completeness_m") < 1e-5,
        "{g}"
    );
}

#[test]
fn the_ground_truth_itself_scores_zero_also_after_a_similarity() {
    let dir = scratch("eval-ground-truth");
    let scene_dir = synth_scene(&dir);
    let exact = dir.join("exact");
    let lidar_points = ground_truth_run(&scene_dir, &exact, &Sim3::identity());
    let moved = dir.join("moved");
    let T_estimate_from_world = Sim3 {
        scale: 0.5,
        rotation: rotation_from_quat_wxyz([0.9, -0.2, 0.3, 0.1]),
        translation: Vec3::new(-3.0, 8.0, 1.0),
    };
    ground_truth_run(&scene_dir, &moved, &T_estimate_from_world);

    let plot = dir.join("plot.png");
    let report = json_of(&talo(&[
        "eval",
        s(&exact),
        "--all-cameras",
        "--plot",
        s(&plot),
        "--json",
        "-q",
    ]));
    assert_zero_errors(&report);
    assert_eq!(report["trajectory"]["poses"], 6);
    assert_eq!(report["trajectory"]["camera"], "FRONT");
    let cameras = report["cameras"].as_array().unwrap();
    assert_eq!(cameras.len(), 5);
    assert!(
        cameras
            .iter()
            .all(|c| number(c, "/ate_m") < 1e-9 && number(c, "/rre_deg") < 1e-6)
    );
    // The visibility filter keeps the points the cameras see, not every LiDAR return (the rig has
    // no rear camera).
    let gt_points = report["geometry"]["gt_points"].as_u64().unwrap() as usize;
    assert!(
        gt_points > 100 && gt_points < lidar_points,
        "{gt_points} of {lidar_points}"
    );
    let written: Value =
        serde_json::from_slice(&std::fs::read(exact.join("metrics.json")).unwrap()).unwrap();
    assert_eq!(written["trajectory"], report["trajectory"]);
    assert_eq!(written["geometry"], report["geometry"]);
    let png = std::fs::read(&plot).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");

    // The map is carried by the trajectory's similarity: after Sim(3) alignment both are exact.
    let report = json_of(&talo(&["eval", s(&moved), "--json", "-q"]));
    assert_zero_errors(&report);
    assert!((number(&report, "/trajectory/scale") - 2.0).abs() < 1e-9);
    // Without alignment the same trajectory is a catastrophic failure.
    let unaligned = json_of(&talo(&[
        "eval",
        "--traj",
        s(&moved.join("trajectory.tum")),
        "--gt-traj",
        s(&exact.join("trajectory.tum")),
        "--traj-align",
        "none",
        "--json",
        "-q",
    ]));
    assert!(number(&unaligned, "/trajectory/ate_m") > 1.0);
    assert_eq!(unaligned["trajectory"]["failure"], true);

    // The readable report names the metrics with their units.
    let text = talo(&["eval", s(&moved), "-q"]);
    assert!(text.status.success(), "{}", describe(&text));
    let text = String::from_utf8_lossy(&text.stdout);
    for word in [
        "ATE",
        "RTE",
        "RRE",
        "accuracy",
        "completeness",
        "chamfer",
        " m\n",
        " deg\n",
    ] {
        assert!(text.contains(word), "{word} missing in:\n{text}");
    }
}

#[test]
fn several_runs_give_one_comparison_table_with_failures_marked() {
    let dir = scratch("eval-compare");
    let scene_dir = synth_scene(&dir);
    let good = dir.join("good");
    ground_truth_run(&scene_dir, &good, &Sim3::identity());
    let bad = dir.join("bad");
    ground_truth_run(&scene_dir, &bad, &Sim3::identity());
    // The "bad" run's trajectory is scrambled: far off the ground truth, a catastrophic failure.
    let mut poses = talo::run::tum::read_tum(&bad.join("trajectory.tum")).unwrap();
    for (i, pose) in poses.iter_mut().enumerate() {
        pose.T_world_from_camera.translation += Vec3::new(0.0, 40.0 * ((i * 7) % 5) as f64, 0.0);
    }
    write_tum(&bad.join("trajectory.tum"), &poses).unwrap();
    // Without a map, the run has trajectory metrics only.
    std::fs::remove_file(bad.join("map.ply")).unwrap();
    let missing = dir.join("missing");

    let output = talo(&["eval", s(&good), s(&bad), s(&missing), "--csv", "-q"]);
    assert_eq!(output.status.code(), Some(2), "{}", describe(&output));
    let stdout = String::from_utf8_lossy(&output.stdout);
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(lines.len(), 4, "{stdout}");
    assert!(
        lines[0].starts_with("run,ate_m,rte_m,rre_deg,are_deg,accuracy_m,completeness_m,chamfer_m,fscore_at_0.2_m,fscore_at_0.5_m,truth_error_mean_m,status")
    );
    assert!(
        lines[1].starts_with(s(&good)) && lines[1].contains(",ok,"),
        "{}",
        lines[1]
    );
    assert!(
        lines[2].starts_with(s(&bad)) && lines[2].contains(",failed,"),
        "{}",
        lines[2]
    );
    assert!(
        lines[3].starts_with(s(&missing)) && lines[3].contains(",error,"),
        "{}",
        lines[3]
    );
    assert!(String::from_utf8_lossy(&output.stderr).contains("run.json"));

    let output = talo(&["eval", s(&good), s(&bad), "-q"]);
    assert!(output.status.success(), "{}", describe(&output));
    let table = String::from_utf8_lossy(&output.stdout);
    assert!(table.starts_with(
        "| run | ATE (m) | RTE (m) | RRE (deg) | ARE (deg) | Acc (m) | Comp (m) | Chamfer (m) | F@0.2 | F@0.5 | Truth (m) | status |"
    ));
    assert!(
        table
            .lines()
            .nth(3)
            .is_some_and(|l| l.contains("| failed |") && l.contains("**")),
        "{table}"
    );
}

fn assert_input_error(output: &std::process::Output, needles: &[&str]) {
    assert_eq!(output.status.code(), Some(2), "{}", describe(output));
    let stderr = String::from_utf8_lossy(&output.stderr);
    for needle in needles {
        assert!(stderr.contains(needle), "`{needle}` missing in: {stderr}");
    }
}

#[test]
fn bad_inputs_fail_with_exit_code_2_naming_the_file_and_line() {
    let dir = scratch("eval-bad-inputs");
    let (gt, estimate) = drive_and_noisy_estimate(5);
    let gt_path = dir.join("gt.tum");
    write_tum(&gt_path, &gt).unwrap();

    let malformed = dir.join("malformed.tum");
    let mut text = String::new();
    for pose in &estimate[..2] {
        let p = pose.T_world_from_camera.translation;
        text.push_str(&format!(
            "{} {} {} {} 0 0 0 1\n",
            pose.timestamp_s, p.x, p.y, p.z
        ));
    }
    text.push_str("1700000001.0 1 2 3 0 0 one 1\n");
    std::fs::write(&malformed, text).unwrap();
    let output = talo(&["eval", "--traj", s(&malformed), "--gt-traj", s(&gt_path)]);
    assert_input_error(&output, &["malformed.tum", "line 3", "qz"]);

    // Poses on another clock match none of the ground truth's.
    let shifted: Vec<TumPose> = estimate
        .iter()
        .map(|p| TumPose::new(p.timestamp_s + 100.0, p.T_world_from_camera))
        .collect();
    let shifted_path = dir.join("shifted.tum");
    write_tum(&shifted_path, &shifted).unwrap();
    let output = talo(&["eval", "--traj", s(&shifted_path), "--gt-traj", s(&gt_path)]);
    assert_input_error(
        &output,
        &["shifted.tum", "only 0 of 5 poses match", "line 2"],
    );

    let empty = dir.join("empty.ply");
    std::fs::write(&empty, "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\nend_header\n").unwrap();
    let gt_cloud = dir.join("gt.ply");
    write_ply(
        &gt_cloud,
        &PointCloud::from_positions(vec![Vec3::zeros(), Vec3::x()]),
    )
    .unwrap();
    let output = talo(&["eval", "--cloud", s(&empty), "--gt-cloud", s(&gt_cloud)]);
    assert_input_error(&output, &["empty.ply", "no points"]);

    // A run trajectory with a pose at the time of no frame of its scene.
    let scene_dir = synth_scene(&dir);
    let run = dir.join("run");
    ground_truth_run(&scene_dir, &run, &Sim3::identity());
    // A scene that moved since the run: named in the error, and `--gt` points to where it is now.
    let manifest_path = run.join("run.json");
    let mut manifest: Value =
        serde_json::from_slice(&std::fs::read(&manifest_path).unwrap()).unwrap();
    manifest["scene_dir"] = Value::from("/nonexistent/street");
    std::fs::write(&manifest_path, serde_json::to_vec(&manifest).unwrap()).unwrap();
    let output = talo(&["eval", s(&run), "-q"]);
    assert_input_error(&output, &["/nonexistent/street/scene.json"]);
    let output = talo(&["eval", s(&run), "--gt", s(&scene_dir), "--json", "-q"]);
    assert_eq!(json_of(&output)["inputs"]["scene_dir"], s(&scene_dir));

    let trajectory = run.join("trajectory.tum");
    let mut poses = talo::run::tum::read_tum(&trajectory).unwrap();
    poses[3].timestamp_s += 0.2;
    write_tum(&trajectory, &poses).unwrap();
    let output = talo(&["eval", s(&run), "--gt", s(&scene_dir)]);
    assert_input_error(&output, &["trajectory.tum", "line 5", "no frame"]);

    let output = talo(&["eval"]);
    assert_input_error(&output, &["nothing to evaluate"]);
}

#[test]
fn max_range_leaves_the_ground_truth_far_from_the_trajectory_out_of_completeness_and_recall() {
    let dir = scratch("eval-max-range");
    // A drive along x; the estimate is the ground truth itself, so the alignment is the identity.
    let poses: Vec<TumPose> = (0..10)
        .map(|i| {
            let x = 2.0 * i as f64;
            TumPose::new(
                i as f64,
                Rigid3::new(Mat3::identity(), Vec3::new(x, 0.1 * x * x / 18.0, 0.0)),
            )
        })
        .collect();
    let trajectory = dir.join("trajectory.tum");
    write_tum(&trajectory, &poses).unwrap();
    // Ground truth: 300 points beside the road (3 m from it), 100 points 60 m away; the map
    // holds the near points exactly.
    let near: Vec<Vec3> = (0..300)
        .map(|i| Vec3::new(0.06 * i as f64, -3.0, 0.5 * (i % 3) as f64))
        .collect();
    let far: Vec<Vec3> = (0..100)
        .map(|i| Vec3::new(0.18 * i as f64, 60.0, 0.0))
        .collect();
    let (map, gt_cloud) = (dir.join("map.ply"), dir.join("gt.ply"));
    write_ply(&map, &PointCloud::from_positions(near.clone())).unwrap();
    let all: Vec<Vec3> = near.iter().chain(&far).copied().collect();
    write_ply(&gt_cloud, &PointCloud::from_positions(all)).unwrap();
    let eval = |extra: &[&str]| {
        let mut args = vec![
            "eval",
            "--traj",
            s(&trajectory),
            "--gt-traj",
            s(&trajectory),
            "--cloud",
            s(&map),
            "--gt-cloud",
            s(&gt_cloud),
            "--json",
            "-q",
        ];
        args.extend_from_slice(extra);
        json_of(&talo(&args))
    };
    // Every point counts by default: the far quarter is clamped at 10 m and never recalled.
    let paper = eval(&[]);
    assert!(
        (number(&paper, "/geometry/completeness_m") - 2.5).abs() < 1e-5,
        "{paper}"
    );
    assert!((number(&paper, "/geometry/fscore/0/recall") - 0.75).abs() < 1e-12);
    assert!(paper["geometry"].get("max_range_m").is_none());
    // Within 20 m of the trajectory only the near points count, and the map covers them.
    let ranged = eval(&["--max-range", "20"]);
    let g = &ranged["geometry"];
    assert!(number(g, "/completeness_m") < 1e-5, "{g}");
    assert_eq!(number(g, "/fscore/0/recall"), 1.0);
    assert_eq!(number(g, "/fscore/1/recall"), 1.0);
    assert_eq!(
        (g["gt_points_in_range"].as_u64(), g["gt_points"].as_u64()),
        (Some(300), Some(400))
    );
    assert_eq!(number(g, "/max_range_m"), 20.0);
    assert_eq!(
        number(g, "/accuracy_m"),
        number(&paper, "/geometry/accuracy_m"),
        "accuracy is measured against all of the ground truth"
    );
    // The range is measured from the ground-truth trajectory: without one it is refused.
    let output = talo(&[
        "eval",
        "--cloud",
        s(&map),
        "--gt-cloud",
        s(&gt_cloud),
        "--max-range",
        "20",
    ]);
    assert_input_error(&output, &["--max-range", "--gt-traj"]);
    let output = talo(&[
        "eval",
        "--cloud",
        s(&map),
        "--gt-cloud",
        s(&gt_cloud),
        "--fscore-at",
        "0.2,12",
    ]);
    assert_input_error(&output, &["--fscore-at 12", "--max-dist"]);
}

#[test]
fn refine_icp_takes_out_a_tilt_of_the_map_that_the_trajectory_leaves() {
    let dir = scratch("eval-refine-icp");
    let scene_dir = synth_scene(&dir);
    let run = dir.join("tilted");
    ground_truth_run(&scene_dir, &run, &Sim3::identity());
    // The trajectory is exact; the map alone is rolled by 0.3° about the driving direction (x)
    // through the drive's start and lifted 5 cm, as an alignment by a straight path leaves it.
    let scene = Scene::read(&scene_dir).unwrap();
    let cameras: Vec<&talo::scene::Camera> = scene.cameras.iter().collect();
    let frames: Vec<&talo::scene::Frame> = scene.frames.iter().collect();
    let visible =
        talo::eval::ground_truth::visible_lidar_points(&scene_dir, &cameras, &frames).unwrap();
    let roll = 0.3f64.to_radians();
    let tilt = Sim3 {
        scale: 1.0,
        rotation: rotation_from_quat_wxyz([(roll / 2.0).cos(), (roll / 2.0).sin(), 0.0, 0.0]),
        translation: Vec3::new(0.0, 0.0, 0.05),
    };
    let origin = frames[0].T_world_from_ego().translation;
    let map: Vec<Vec3> = visible
        .iter()
        .map(|p| tilt.transform_point(&(p - origin)) + origin)
        .collect();
    write_ply(&run.join("map.ply"), &PointCloud::from_positions(map)).unwrap();

    // The paper's protocol scores the tilt: points a few metres off the path move by more than
    // a few centimetres.
    let paper = json_of(&talo(&["eval", s(&run), "--json", "-q"]));
    assert!(number(&paper, "/trajectory/ate_m") < 1e-9);
    assert!(number(&paper, "/geometry/accuracy_m") > 0.02, "{paper}");
    assert!(paper["geometry"].get("refinement").is_none());
    // Refined, the map lies on the ground truth again, and metrics.json says by how much it was
    // moved; the trajectory's metrics are untouched.
    let refined = json_of(&talo(&[
        "eval",
        s(&run),
        "--refine-icp",
        "0.5",
        "--json",
        "-q",
    ]));
    let g = &refined["geometry"];
    assert!(number(g, "/accuracy_m") < 1e-4, "{g}");
    assert!(number(g, "/completeness_m") < 1e-4, "{g}");
    assert_eq!(number(g, "/fscore/0/fscore"), 1.0);
    assert!(
        (number(g, "/refinement/rotation_deg") - 0.3).abs() < 1e-3,
        "{g}"
    );
    assert_eq!(number(g, "/refinement/max_pair_m"), 0.5);
    assert_eq!(refined["trajectory"], paper["trajectory"]);
    let written: Value =
        serde_json::from_slice(&std::fs::read(run.join("metrics.json")).unwrap()).unwrap();
    assert_eq!(written["geometry"]["refinement"], g["refinement"]);
    let text = talo(&["eval", s(&run), "--refine-icp", "0.5", "-q"]);
    assert!(String::from_utf8_lossy(&text.stdout).contains("refined onto the ground truth by ICP"));

    for bad in ["0", "-1", "inf"] {
        let output = talo(&["eval", s(&run), &format!("--refine-icp={bad}"), "-q"]);
        assert_input_error(&output, &["--refine-icp", "positive length"]);
    }
}

#[test]
fn a_synthetic_run_reports_the_truth_error_and_exact_predictions_have_none() {
    let dir = scratch("eval-truth-error");
    let scene_dir = synth_scene(&dir);
    let reconstruct = |run: &Path, extra: &[&str]| {
        let mut args = vec!["-q", "reconstruct", s(&scene_dir), "-o", s(run)];
        args.extend_from_slice(extra);
        let output = talo(&args);
        assert!(output.status.success(), "{}", describe(&output));
    };
    // A network size that is no integer fraction of the 64×48 images: the pixel mapping matters.
    let (exact, noisy, imported) = (dir.join("exact"), dir.join("noisy"), dir.join("sim3"));
    reconstruct(
        &exact,
        &[
            "--simulate",
            "case1",
            "--network-size",
            "40x30",
            "--sim-rotation-noise-deg",
            "0",
            "--sim-translation-noise-m",
            "0",
            "--sim-depth-noise",
            "0",
            "--sim-outliers",
            "0",
        ],
    );
    reconstruct(&noisy, &["--simulate", "case3", "--network-size", "40x30"]);
    let windows = noisy.join("windows");
    reconstruct(
        &imported,
        &["--predictions", s(&windows), "--align", "sim3"],
    );
    let truth = |report: &Value| number(report, "/geometry/truth_error_mean_m");

    let exact_report = json_of(&talo(&["eval", s(&exact), "--json", "-q"]));
    let g = &exact_report["geometry"];
    let points = g["truth_error_points"].as_u64().unwrap();
    let predicted = g["predicted_points"].as_u64().unwrap();
    let skipped = g["truth_error_skipped_points"].as_u64().unwrap();
    assert!(points > 1000, "{g}");
    assert_eq!(
        points + skipped,
        predicted,
        "every map point is scored or skipped"
    );
    // Exact predictions fuse onto the true surfaces, up to f32 storage and the deformation's fit
    // (about 4e-7 m); the nearest-neighbour metrics of the same map are far from zero, as the
    // LiDAR is sparser than the map.
    assert!(truth(&exact_report) < 1e-4, "{g}");
    assert!(number(g, "/truth_error_median_m") <= truth(&exact_report) + 1e-9);

    let noisy_report = json_of(&talo(&["eval", s(&noisy), "--json", "-q"]));
    assert!(
        truth(&noisy_report) > 0.01 && truth(&noisy_report) > 20.0 * truth(&exact_report),
        "case 3's errors are measured: {}",
        noisy_report["geometry"]
    );
    // Another alignment of the same predictions is traced to the same pixels.
    let imported_report = json_of(&talo(&["eval", s(&imported), "--json", "-q"]));
    assert!(
        truth(&imported_report) > 0.01,
        "{}",
        imported_report["geometry"]
    );
    let notes = imported_report["notes"].to_string();
    assert!(notes.contains("whole image resized"), "{notes}");

    let text = talo(&["eval", s(&noisy), "-q"]);
    let text = String::from_utf8_lossy(&text.stdout);
    for word in ["truth error", "F@0.2 m", "F@0.5 m", "precision", "recall"] {
        assert!(text.contains(word), "{word} missing in:\n{text}");
    }

    // A run folder without the windows it was fused from: no truth error, and a note says why.
    let ground_truth = dir.join("ground-truth");
    ground_truth_run(&scene_dir, &ground_truth, &Sim3::identity());
    let report = json_of(&talo(&["eval", s(&ground_truth), "--json", "-q"]));
    assert!(report["geometry"].get("truth_error_mean_m").is_none());
    let notes = report["notes"].to_string();
    assert!(notes.contains("truth error not evaluated"), "{notes}");
}

#[test]
fn plot_map_colours_the_map_by_its_distance_to_the_lidar_with_a_colour_bar() {
    use talo::eval::plot::ramp_colour;
    let dir = scratch("eval-plot-map");
    let scene_dir = synth_scene(&dir);
    let run_dir = dir.join("run");
    let made = talo(&[
        "-q",
        "reconstruct",
        s(&scene_dir),
        "-o",
        s(&run_dir),
        "--simulate",
        "case3",
        "--network-size",
        "112x70",
    ]);
    assert!(made.status.success(), "{}", describe(&made));
    let plot = dir.join("map.png");
    let output = talo(&["-q", "eval", s(&run_dir), "--plot-map", s(&plot), "--json"]);
    assert!(output.status.success(), "{}", describe(&output));
    let image = image::open(&plot).unwrap().to_rgb8();
    assert_eq!(image.dimensions(), (1000, 800));
    let count = |x: std::ops::Range<u32>, colour: [u8; 3]| {
        x.flat_map(|x| (0..800).map(move |y| (x, y)))
            .filter(|&(x, y)| image.get_pixel(x, y).0 == colour)
            .count()
    };
    // The LiDAR in grey beneath, and map points of low and of high error.
    assert!(
        count(0..870, [205, 205, 205]) > 100,
        "no ground truth drawn"
    );
    let coloured = (0..870)
        .flat_map(|x| (0..800).map(move |y| (x, y)))
        .filter(|&(x, y)| {
            let [r, g, b] = image.get_pixel(x, y).0;
            let spread = r.max(g).max(b) - r.min(g).min(b);
            spread > 60 && [r, g, b] != [230, 0, 160]
        })
        .count();
    assert!(coloured > 2000, "{coloured} coloured map pixels");
    // The colour bar: the ramp's bottom step below its top step, beside the map.
    let rows_of = |colour: [u8; 3]| -> Vec<u32> {
        (0..800)
            .filter(|&y| (870..1000).any(|x| image.get_pixel(x, y).0 == colour))
            .collect()
    };
    let (bottom, top) = (rows_of(ramp_colour(0.005)), rows_of(ramp_colour(0.995)));
    assert!(!bottom.is_empty() && !top.is_empty(), "no colour bar");
    assert!(
        top.iter().max() < bottom.iter().min(),
        "the bar runs from 0 at the bottom up"
    );
    assert_eq!(ramp_colour(0.0), [40, 20, 110]);
    assert_eq!(
        ramp_colour(2.0),
        ramp_colour(1.0),
        "errors beyond the range take the top colour"
    );

    let two = talo(&[
        "-q",
        "eval",
        s(&run_dir),
        s(&run_dir),
        "--plot-map",
        s(&plot),
    ]);
    assert_eq!(two.status.code(), Some(2), "{}", describe(&two));
}
