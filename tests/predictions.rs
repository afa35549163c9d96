//! Window predictions end to end: the simulated foundation model against the ground truth of a
//! synthetic scene (supplementary cases 1–3), `talo reconstruct` and its window cache, and
//! prediction files written by Python's numpy, good and corrupted.

#![allow(non_snake_case)]

mod common;

use std::path::{Path, PathBuf};

use nalgebra::{DMatrix, Matrix4, SymmetricEigen, Vector4};

use common::{describe, python, python_has, scratch, talo};
use talo::geom::{Mat3, Rigid3, Vec3, rotation_angle_deg, umeyama};
use talo::model::simulated::{Case, SimulatedModel, SimulatedSettings, Span};
use talo::model::{ModelOutput, NetworkSize, WindowInput, WindowModel};
use talo::run::RunManifest;
use talo::scene::Scene;
use talo::window::{Schedule, ScheduleOptions, Window, WindowPrediction, read_prediction};

const WIDTH: u32 = 64;
const HEIGHT: u32 = 48;

/// A small synthetic scene without LiDAR, made by `talo synth`.
fn synth(name: &str, rig: &str, frames: u32) -> PathBuf {
    let scene_dir = scratch(name).join("scene");
    common::synth(
        &scene_dir,
        &[
            "--rig",
            rig,
            "--frames",
            &frames.to_string(),
            "--width",
            &WIDTH.to_string(),
            "--height",
            &HEIGHT.to_string(),
            "--no-lidar",
            "--seed",
            "3",
        ],
    );
    scene_dir
}

fn path(p: &Path) -> &str {
    p.to_str().expect("a UTF-8 path")
}

fn schedule(scene: &Scene) -> Schedule {
    let frames: Vec<u32> = scene.frames.iter().map(|f| f.index).collect();
    let cameras: Vec<&str> = scene.cameras.iter().map(|c| c.name.as_str()).collect();
    Schedule::plan(&frames, &cameras, &ScheduleOptions::default()).unwrap()
}

/// Window `k` of the scene predicted by the simulator with `settings` at the scene's resolution.
fn simulate(
    scene_dir: &Path,
    settings: SimulatedSettings,
    k: usize,
) -> (Scene, Window, ModelOutput) {
    let scene = Scene::read(scene_dir).unwrap();
    let window = schedule(&scene).windows[k].clone();
    let settings = SimulatedSettings {
        network: NetworkSize::Fixed {
            width: WIDTH as usize,
            height: HEIGHT as usize,
        },
        ..settings
    };
    let model = SimulatedModel::new(settings, &scene, scene_dir).unwrap();
    let input = WindowInput::load(scene_dir, &scene, &window).unwrap();
    let output = model.predict(&input).unwrap();
    (scene, window, output)
}

fn T_world_from_camera(scene: &Scene, frame: u32, camera: u32) -> Rigid3 {
    let camera = &scene.cameras[camera as usize];
    let frame = scene.frames.iter().find(|f| f.index == frame).unwrap();
    frame.T_world_from_ego() * camera.T_ego_from_camera()
}

fn depth_map(scene_dir: &Path, scene: &Scene, frame: u32, camera: u32) -> Vec<f32> {
    let name = &scene.cameras[camera as usize].name;
    let frame = scene.frames.iter().find(|f| f.index == frame).unwrap();
    let sample = frame.samples.iter().find(|s| &s.camera == name).unwrap();
    let bytes = std::fs::read(scene_dir.join(sample.depth.as_ref().unwrap())).unwrap();
    npyz::NpyFile::new(&bytes[..])
        .unwrap()
        .into_vec::<f32>()
        .unwrap()
}

/// The ground truth of a window, computed here from the scene alone: per image and pixel, the
/// ground-truth point (metres, in the window frame: the first image's camera frame) where the
/// depth map has a hit.
fn ground_truth(scene_dir: &Path, scene: &Scene, window: &Window) -> Vec<Vec<Option<Vec3>>> {
    let first = window.images[0];
    let T_window_from_world = T_world_from_camera(scene, first.frame, first.camera).inverse();
    window
        .images
        .iter()
        .map(|id| {
            let camera = &scene.cameras[id.camera as usize];
            let i = camera.intrinsics;
            let T = T_window_from_world * T_world_from_camera(scene, id.frame, id.camera);
            let depth = depth_map(scene_dir, scene, id.frame, id.camera);
            (0..(HEIGHT * WIDTH) as usize)
                .map(|p| {
                    let (u, v) = ((p % WIDTH as usize) as f64, (p / WIDTH as usize) as f64);
                    let d = depth[p] as f64;
                    (d > 0.0).then(|| {
                        T.transform_point(&Vec3::new(
                            d * (u - i.cx) / i.fx,
                            d * (v - i.cy) / i.fy,
                            d,
                        ))
                    })
                })
                .collect()
        })
        .collect()
}

/// `(truth, predicted)` pairs of one image's confident pixels.
fn pairs(
    truth: &[Option<Vec3>],
    prediction: &WindowPrediction,
    s: usize,
) -> (Vec<Vec3>, Vec<Vec3>) {
    let n = prediction.pixels();
    (0..n)
        .filter(|&p| prediction.conf[s * n + p] > 0.0)
        .filter_map(|p| {
            truth[p].map(|t| {
                (
                    t,
                    prediction.point(s, p / prediction.width, p % prediction.width),
                )
            })
        })
        .unzip()
}

/// RMS residual of the best similarity `dst ≈ s R src + t`, relative to the RMS spread of `dst`.
fn similarity_residual(src: &[Vec3], dst: &[Vec3]) -> f64 {
    let sim = umeyama(src, dst, true).unwrap();
    relative_rms(dst, src.iter().map(|p| sim.transform_point(p)))
}

/// RMS residual of the best projective transform of P³, `dst ~ H src` (4×4, 15 degrees of
/// freedom), fitted by DLT least squares with Hartley normalisation; relative as above.
fn projective_residual(src: &[Vec3], dst: &[Vec3]) -> f64 {
    let (ns, nd) = (normaliser(src), normaliser(dst));
    let mut normal = DMatrix::<f64>::zeros(16, 16);
    for (x, y) in src.iter().zip(dst) {
        let x = ns * Vector4::new(x.x, x.y, x.z, 1.0);
        let y = nd * Vector4::new(y.x, y.y, y.z, 1.0);
        // Rows h_r·x − y_r (h_3·x) = 0 for r = 0, 1, 2 over h = vec(H) row-major.
        for r in 0..3 {
            let mut a = [0.0; 16];
            for c in 0..4 {
                a[4 * r + c] = x[c];
                a[12 + c] = -y[r] * x[c];
            }
            for i in 0..16 {
                for j in 0..16 {
                    normal[(i, j)] += a[i] * a[j];
                }
            }
        }
    }
    let eigen = SymmetricEigen::new(normal);
    let smallest = eigen.eigenvalues.imin();
    let h = eigen.eigenvectors.column(smallest);
    let H_normalised = Matrix4::from_fn(|r, c| h[4 * r + c]);
    let H = nd.try_inverse().unwrap() * H_normalised * ns;
    relative_rms(
        dst,
        src.iter().map(|p| {
            let q = H * Vector4::new(p.x, p.y, p.z, 1.0);
            Vec3::new(q.x / q.w, q.y / q.w, q.z / q.w)
        }),
    )
}

/// Hartley normalisation: centroid to the origin, mean distance √3.
fn normaliser(points: &[Vec3]) -> Matrix4<f64> {
    let mean = points.iter().sum::<Vec3>() / points.len() as f64;
    let spread = points.iter().map(|p| (p - mean).norm()).sum::<f64>() / points.len() as f64;
    let s = 3f64.sqrt() / spread;
    Matrix4::new(
        s,
        0.0,
        0.0,
        -s * mean.x,
        0.0,
        s,
        0.0,
        -s * mean.y,
        0.0,
        0.0,
        s,
        -s * mean.z,
        0.0,
        0.0,
        0.0,
        1.0,
    )
}

fn relative_rms(dst: &[Vec3], fitted: impl Iterator<Item = Vec3>) -> f64 {
    let mean = dst.iter().sum::<Vec3>() / dst.len() as f64;
    let spread: f64 = dst.iter().map(|p| (p - mean).norm_squared()).sum();
    let residual: f64 = dst
        .iter()
        .zip(fitted)
        .map(|(d, f)| (d - f).norm_squared())
        .sum();
    (residual / spread).sqrt()
}

/// Every corruption off, whatever the case: only the window scale is left.
fn no_noise(case: Case) -> SimulatedSettings {
    SimulatedSettings::exact(case)
}

#[test]
fn simulation_without_corruptions_reproduces_the_ground_truth_up_to_the_recorded_scale() {
    let scene_dir = synth("predictions-exact", "waymo5", 4);
    let (scene, window, output) = simulate(&scene_dir, no_noise(Case::Case1), 1);
    let (prediction, truth) = (&output.prediction, output.truth.as_ref().unwrap());
    let scale = truth.scale;
    assert!((0.3..=3.0).contains(&scale), "scale {scale}");
    assert_eq!(prediction.len(), 20);
    let gt = ground_truth(&scene_dir, &scene, &window);
    let first = window.images[0];
    let T_world_from_window = T_world_from_camera(&scene, first.frame, first.camera);
    assert_eq!(
        Rigid3::from_rows(&truth.T_world_from_window),
        T_world_from_window
    );
    let mut hits = 0;
    for (s, id) in window.images.iter().enumerate() {
        // Intrinsics, pose and every point are the truth, the translations times the scale.
        let i = scene.cameras[id.camera as usize].intrinsics;
        assert_eq!(
            prediction.K[s],
            Mat3::new(i.fx, 0.0, i.cx, 0.0, i.fy, i.cy, 0.0, 0.0, 1.0)
        );
        let T_true =
            T_world_from_window.inverse() * T_world_from_camera(&scene, id.frame, id.camera);
        let T = prediction.T_window_from_camera[s];
        assert!(
            (T.rotation - T_true.rotation).abs().max() < 1e-12,
            "image {s}"
        );
        assert!(
            (T.translation - scale * T_true.translation).norm() < 1e-9,
            "image {s}"
        );
        for (p, truth_point) in gt[s].iter().enumerate() {
            let conf = prediction.conf[s * prediction.pixels() + p];
            let point = prediction.point(s, p / prediction.width, p % prediction.width);
            match truth_point {
                Some(t) => {
                    hits += 1;
                    assert!(
                        conf > 0.0,
                        "image {s} pixel {p}: a hit has confidence {conf}"
                    );
                    let error = (point - scale * t).norm() / (scale * t.norm()).max(1.0);
                    assert!(
                        error < 1e-6,
                        "image {s} pixel {p}: {point:?} vs {:?}",
                        scale * t
                    );
                }
                None => assert_eq!(conf, 0.0, "image {s} pixel {p}: sky must have confidence 0"),
            }
        }
    }
    assert!(hits > 10_000, "only {hits} pixels with a hit");
    assert_eq!(prediction.T_window_from_camera[0], Rigid3::identity());
    // The colours are the scene's images.
    let input = WindowInput::load(&scene_dir, &scene, &window).unwrap();
    let rgb = prediction.rgb.as_ref().unwrap();
    for (s, image) in input.images.iter().enumerate() {
        assert_eq!(
            &rgb[s * image.data.len()..(s + 1) * image.data.len()],
            &image.data[..]
        );
    }
}

#[test]
fn metric_predictions_have_scale_one() {
    let scene_dir = synth("predictions-metric", "mono", 4);
    let settings = SimulatedSettings {
        metric: true,
        ..no_noise(Case::Case1)
    };
    let (scene, window, output) = simulate(&scene_dir, settings, 1);
    assert_eq!(output.truth.as_ref().unwrap().scale, 1.0);
    let gt = ground_truth(&scene_dir, &scene, &window);
    let (truth, predicted) = pairs(&gt[3], &output.prediction, 3);
    let worst = truth
        .iter()
        .zip(&predicted)
        .map(|(t, p)| (t - p).norm())
        .fold(0.0, f64::max);
    assert!(worst < 1e-4, "worst error {worst} m");
}

#[test]
fn case1_differs_from_the_truth_by_one_similarity_plus_noise() {
    let scene_dir = synth("predictions-case1", "waymo5", 4);
    let window_pairs = |settings: SimulatedSettings| {
        let (scene, window, output) = simulate(&scene_dir, settings, 1);
        let gt = ground_truth(&scene_dir, &scene, &window);
        let (mut truth, mut predicted) = (Vec::new(), Vec::new());
        for (s, image_truth) in gt.iter().enumerate() {
            let (t, p) = pairs(image_truth, &output.prediction, s);
            truth.extend(t.into_iter().step_by(7));
            predicted.extend(p.into_iter().step_by(7));
        }
        (truth, predicted, output)
    };
    // Without noise one similarity is exact, and its scale is the recorded one.
    let (truth, predicted, output) = window_pairs(no_noise(Case::Case1));
    let exact = similarity_residual(&truth, &predicted);
    assert!(exact < 1e-6, "noise-free case1 residual {exact}");
    let sim = umeyama(&truth, &predicted, true).unwrap();
    assert!((sim.scale / output.truth.unwrap().scale - 1.0).abs() < 1e-6);
    assert!(rotation_angle_deg(&sim.rotation) < 1e-4);

    // With the default depth and pose noise (no outliers, which least squares is not robust to)
    // the similarity is still right up to residuals of the size of the noise.
    let settings = SimulatedSettings {
        outlier_fraction: 0.0,
        ..SimulatedSettings::for_case(Case::Case1)
    };
    let (truth, predicted, output) = window_pairs(settings);
    let noisy = similarity_residual(&truth, &predicted);
    assert!(
        noisy > 100.0 * exact.max(1e-9) && noisy < 0.02,
        "default case1 residual {noisy}"
    );
    let sim = umeyama(&truth, &predicted, true).unwrap();
    assert!((sim.scale / output.truth.as_ref().unwrap().scale - 1.0).abs() < 0.01);
    // The prediction's intrinsics are exact in case 1, and every pose but the first is noisy.
    let truth = output.truth.unwrap();
    assert!(
        truth
            .cameras
            .iter()
            .all(|c| c.focal_factor == 1.0 && c.depth_bias.strength == 0.0)
    );
    for image in &truth.images[1..] {
        assert!((0.1..=0.3).contains(&image.rotation_noise_deg), "{image:?}");
        assert!(
            (0.05..=0.15).contains(&image.translation_noise_m),
            "{image:?}"
        );
    }
}

#[test]
fn case2_is_projective_but_not_a_similarity_and_case3_is_neither() {
    let scene_dir = synth("predictions-case2-3", "waymo5", 4);
    let fits = |case: Case| {
        let (scene, window, output) = simulate(
            &scene_dir,
            SimulatedSettings {
                focal_error: SimulatedSettings::for_case(case).focal_error,
                depth_bias: SimulatedSettings::for_case(case).depth_bias,
                ..no_noise(case)
            },
            1,
        );
        let gt = ground_truth(&scene_dir, &scene, &window);
        let fits: Vec<(f64, f64)> = (0..window.images.len())
            .map(|s| {
                let (truth, predicted) = pairs(&gt[s], &output.prediction, s);
                (
                    similarity_residual(&truth, &predicted),
                    projective_residual(&truth, &predicted),
                )
            })
            .collect();
        (fits, output)
    };
    let (case2, output) = fits(Case::Case2);
    for (s, &(similarity, projective)) in case2.iter().enumerate() {
        assert!(
            projective < 1e-5,
            "case2 image {s}: projective residual {projective}"
        );
        assert!(
            similarity > 1e-3,
            "case2 image {s}: similarity residual {similarity}"
        );
    }
    // The focal errors are in the predicted intrinsics, as recorded.
    let truth = output.truth.unwrap();
    for camera in &truth.cameras {
        let e = (camera.focal_factor - 1.0).abs();
        assert!((0.03..=0.08).contains(&e), "{camera:?}");
    }
    let (case3, _) = fits(Case::Case3);
    // Case 2's projective residuals are round-off (about 1e-7); case 3's are thousands of times
    // larger.
    for (s, &(similarity, projective)) in case3.iter().enumerate() {
        assert!(
            projective > 5e-4,
            "case3 image {s}: projective residual {projective}"
        );
        assert!(
            similarity > 1e-3,
            "case3 image {s}: similarity residual {similarity}"
        );
    }
}

#[test]
fn each_case_adds_only_its_own_error() {
    let scene_dir = synth("predictions-nested", "nuscenes6", 4);
    let predict = |settings| simulate(&scene_dir, settings, 1).2.prediction;
    let case1 = predict(SimulatedSettings::for_case(Case::Case1));
    let case2 = SimulatedSettings::for_case(Case::Case2);
    assert_eq!(
        predict(SimulatedSettings {
            focal_error: Span::ZERO,
            ..case2.clone()
        }),
        case1
    );
    let case3 = SimulatedSettings::for_case(Case::Case3);
    assert_eq!(
        predict(SimulatedSettings {
            depth_bias: 0.0,
            window_distortion: 0.0,
            ..case3.clone()
        }),
        predict(case2.clone())
    );
    // Case 2 changes the intrinsics and the points, never the poses.
    let p2 = predict(case2);
    assert_eq!(p2.T_window_from_camera, case1.T_window_from_camera);
    assert_ne!(p2.K, case1.K);
    // Case 3 changes only the points (and the confidences, which fall with the injected error).
    let p3 = predict(case3);
    assert_eq!(
        (&p3.K, &p3.T_window_from_camera),
        (&p2.K, &p2.T_window_from_camera)
    );
    assert_ne!(p3.points, p2.points);
}

/// Without the per-window displacement (which moves points off their rays, not the poses).
#[test]
fn points_lie_on_the_rays_of_their_pixels_at_any_network_size() {
    let scene_dir = synth("predictions-rays", "nuscenes6", 5);
    let scene = Scene::read(&scene_dir).unwrap();
    // The short last window of eq. (1): frames 2, 3 (overlap) and 4.
    let window = schedule(&scene).windows[2].clone();
    assert_eq!(window.frames, [2, 3, 4]);
    let settings = SimulatedSettings {
        network: NetworkSize::Fixed {
            width: 42,
            height: 28,
        },
        window_distortion: 0.0,
        ..SimulatedSettings::for_case(Case::Case3)
    };
    let model = SimulatedModel::new(settings, &scene, &scene_dir).unwrap();
    let output = model
        .predict(&WindowInput::load(&scene_dir, &scene, &window).unwrap())
        .unwrap();
    let p = &output.prediction;
    assert_eq!((p.width, p.height), (42, 28));
    let mut checked = 0;
    for s in 0..p.len() {
        let T_camera_from_window = p.T_window_from_camera[s].inverse();
        for v in 0..p.height {
            for u in 0..p.width {
                if p.confidence(s, v, u) == 0.0 {
                    continue;
                }
                // The scale multiplies points and translations alike, so it cancels here.
                let q = p.K[s] * T_camera_from_window.transform_point(&p.point(s, v, u));
                let (pu, pv) = (q.x / q.z, q.y / q.z);
                assert!(
                    q.z > 0.0 && (pu - u as f64).abs() < 1e-2 && (pv - v as f64).abs() < 1e-2,
                    "image {s} ({u}, {v}) projects to ({pu}, {pv})"
                );
                checked += 1;
            }
        }
    }
    assert!(checked > 10_000);
}

#[test]
fn the_simulator_is_deterministic_for_a_seed() {
    let scene_dir = synth("predictions-seed", "mono", 4);
    let settings = SimulatedSettings::for_case(Case::Case3);
    let a = simulate(&scene_dir, settings.clone(), 1).2;
    let b = simulate(&scene_dir, settings.clone(), 1).2;
    assert_eq!(a.prediction, b.prediction);
    assert_eq!(a.truth, b.truth);
    let c = simulate(
        &scene_dir,
        SimulatedSettings {
            seed: 1,
            ..settings
        },
        1,
    )
    .2;
    assert_ne!(a.prediction.points, c.prediction.points);
}

#[test]
fn scenes_without_ground_truth_depth_are_refused() {
    let scene_dir = synth("predictions-not-synthetic", "mono", 2);
    let mut scene = Scene::read(&scene_dir).unwrap();
    for frame in &mut scene.frames {
        for sample in &mut frame.samples {
            sample.depth = None;
        }
    }
    scene.write(&scene_dir).unwrap();
    let run_dir = scene_dir.with_file_name("run");
    let output = talo(&[
        "reconstruct",
        path(&scene_dir),
        "-o",
        path(&run_dir),
        "--simulate",
        "case1",
    ]);
    assert_eq!(output.status.code(), Some(2), "{}", describe(&output));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("scene.json") && stderr.contains("synthetic scene"),
        "{stderr}"
    );
}

#[test]
fn reconstruct_caches_windows_and_refuses_a_cache_made_with_other_settings() {
    let scene_dir = synth("predictions-cache", "waymo5", 5);
    let run_dir = scene_dir.with_file_name("run");
    let args = |extra: &[&str]| {
        let mut args = vec![
            "reconstruct",
            path(&scene_dir),
            "-o",
            path(&run_dir),
            "--simulate",
            "case2",
            "--network-size",
            "32x24",
            "--cameras",
            "FRONT_LEFT,FRONT",
        ];
        args.extend_from_slice(extra);
        talo(&args)
    };
    let output = args(&["--sim-seed", "4", "--sim-focal-error", "0.05"]);
    assert!(output.status.success(), "{}", describe(&output));
    let manifest = RunManifest::read(&run_dir).unwrap();
    assert_eq!(manifest.cameras, ["FRONT_LEFT", "FRONT"]);
    assert_eq!(manifest.frames, [0, 1, 2, 3, 4]);
    let frames: Vec<Vec<u32>> = manifest.windows.iter().map(|w| w.frames.clone()).collect();
    assert_eq!(frames, vec![vec![0, 1], vec![0, 1, 2, 3], vec![2, 3, 4]]);
    let model = manifest.model.as_ref().unwrap();
    assert_eq!(model.source, "simulated");
    assert_eq!(model.settings["seed"], 4);
    assert_eq!(
        model.settings["focal_error"],
        serde_json::json!([0.05, 0.05])
    );
    assert_eq!(model.settings["case"], "case2");
    for window in &manifest.windows {
        assert!(!window.cached);
        let truth = window.truth.as_ref().unwrap();
        let prediction = read_prediction(&run_dir.join(&window.file)).unwrap();
        assert_eq!((prediction.width, prediction.height), (32, 24));
        assert_eq!(
            prediction.camera[..2],
            [1, 0],
            "FRONT_LEFT is the reference camera"
        );
        assert_eq!(prediction.T_window_from_camera[0], Rigid3::identity());
        // The recorded scale is the prediction's: the second frame's reference camera sits at
        // scale × its true distance from the first.
        if window.frames.len() > 1 {
            let scene = Scene::read(&scene_dir).unwrap();
            let truth_distance = (T_world_from_camera(&scene, window.frames[1], 1).translation
                - T_world_from_camera(&scene, window.frames[0], 1).translation)
                .norm();
            let predicted = prediction.T_window_from_camera[2].translation.norm();
            assert!((predicted / (truth.scale * truth_distance) - 1.0).abs() < 0.05);
        }
    }
    let modified = |k: usize| {
        std::fs::metadata(run_dir.join("windows").join(format!("w{k:05}.npz")))
            .unwrap()
            .modified()
            .unwrap()
    };
    let before = modified(1);

    // The same settings again: every window comes from the cache, untouched.
    let output = args(&["--sim-seed", "4", "--sim-focal-error", "0.05"]);
    assert!(output.status.success(), "{}", describe(&output));
    let again = RunManifest::read(&run_dir).unwrap();
    assert!(again.windows.iter().all(|w| w.cached));
    assert_eq!(modified(1), before);
    assert_eq!(
        again.windows.iter().map(|w| &w.truth).collect::<Vec<_>>(),
        manifest
            .windows
            .iter()
            .map(|w| &w.truth)
            .collect::<Vec<_>>()
    );

    // Other settings: refused, naming what differs.
    let output = args(&["--sim-seed", "5", "--sim-focal-error", "0.05"]);
    assert_eq!(output.status.code(), Some(2), "{}", describe(&output));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("model.settings.seed: 4 → 5"), "{stderr}");
    assert!(!stderr.contains("focal_error"), "{stderr}");
    let output = args(&[
        "--sim-seed",
        "4",
        "--sim-focal-error",
        "0.05",
        "--frames",
        "0..4",
    ]);
    assert_eq!(output.status.code(), Some(2), "{}", describe(&output));
    assert!(
        String::from_utf8_lossy(&output.stderr).contains("frames"),
        "{}",
        describe(&output)
    );
}

#[test]
fn bad_reconstruct_options_are_usage_errors() {
    let scene_dir = synth("predictions-usage", "mono", 3);
    let run_dir = scene_dir.with_file_name("run");
    for (args, expected) in [
        (
            vec![
                "--simulate",
                "case1",
                "--window-new",
                "2",
                "--window-overlap",
                "3",
            ],
            "overlap",
        ),
        (vec!["--simulate", "case1", "--cameras", "REAR"], "REAR"),
        (vec!["--simulate", "case1", "--frames", "7..9"], "--frames"),
        (
            vec!["--simulate", "case1", "--sim-scale", "0..2"],
            "--sim-scale",
        ),
        (
            vec!["--predictions", "nowhere", "--sim-seed", "3"],
            "--sim-seed",
        ),
        (vec!["--predictions", "nowhere"], "w00000.npz"),
    ] {
        let mut all = vec!["reconstruct", path(&scene_dir), "-o", path(&run_dir)];
        all.extend(&args);
        let output = talo(&all);
        assert_eq!(
            output.status.code(),
            Some(2),
            "{args:?}: {}",
            describe(&output)
        );
        assert!(
            String::from_utf8_lossy(&output.stderr).contains(expected),
            "{args:?}: {}",
            describe(&output)
        );
    }
}

/// Writes window predictions for a scene with numpy as a Python GPU job would: numpy's default
/// dtypes (int64 indices), one file compressed, one array in Fortran order, `rgb` in one window
/// only; `corrupt` then spoils window 1.
const WRITE_PREDICTIONS: &str = r#"
import json, os, sys
import numpy as np
scene_dir, out, corrupt = sys.argv[1], sys.argv[2], sys.argv[3]
scene = json.load(open(os.path.join(scene_dir, "scene.json")))
frames = [f["index"] for f in scene["frames"]]
cameras = scene["cameras"]
L = O = 2
H, W = 6, 8
os.makedirs(out, exist_ok=True)
k = 0
while k * L < len(frames):
    first = 0 if k == 0 else k * L - O
    window = frames[first:(k + 1) * L]
    frame = np.array([f for f in window for _ in cameras])
    camera = np.array([c for _ in window for c in range(len(cameras))])
    S = len(frame)
    K = np.array([[[c["intrinsics"]["fx"] / 8, 0, 3.5], [0, c["intrinsics"]["fy"] / 8, 2.5], [0, 0, 1]] for c in (cameras[i] for i in camera)])
    T = np.tile(np.eye(4), (S, 1, 1))
    for s in range(S):
        a = 0.1 * s
        T[s, :3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
        T[s, :3, 3] = [s, 0.5 * k, -1.0]
    points = (np.arange(S * H * W * 3, dtype=np.float32).reshape(S, H, W, 3) * 0.01 + k)
    conf = np.ones((S, H, W), dtype=np.float32)
    conf[:, 0, 0] = 0
    points[:, 0, 0, :] = np.nan
    arrays = dict(frame=frame, camera=camera, K=K, T_window_from_camera=T, points=points, conf=conf)
    if k == 0:
        arrays["rgb"] = (np.arange(S * H * W * 3) % 256).astype(np.uint8).reshape(S, H, W, 3)
        arrays["points"] = np.asfortranarray(points)
    if k == 1:
        if corrupt == "shape":
            arrays["conf"] = np.ones((S, H, W + 1), dtype=np.float32)
        elif corrupt == "nan-pose":
            arrays["T_window_from_camera"][2, 0, 3] = np.nan
        elif corrupt == "rotation":
            arrays["T_window_from_camera"][3, :3, :3] *= 1.5
        elif corrupt == "dtype":
            arrays["frame"] = frame.astype(np.float64)
    save = np.savez_compressed if k == 1 else np.savez
    save(os.path.join(out, "w%05d.npz" % k), **arrays)
    k += 1
"#;

fn python_predictions(name: &str, corrupt: &str) -> (PathBuf, PathBuf, PathBuf) {
    let scene_dir = synth(name, "waymo5", 5);
    let predictions = scene_dir.with_file_name("from-python");
    python(
        WRITE_PREDICTIONS,
        &[path(&scene_dir), path(&predictions), corrupt],
    );
    (
        scene_dir.clone(),
        predictions,
        scene_dir.with_file_name("run"),
    )
}

#[test]
fn predictions_written_by_numpy_import() {
    if !python_has("numpy") {
        return;
    }
    let (scene_dir, predictions, run_dir) = python_predictions("predictions-python", "none");
    let output = talo(&[
        "reconstruct",
        path(&scene_dir),
        "-o",
        path(&run_dir),
        "--predictions",
        path(&predictions),
    ]);
    assert!(output.status.success(), "{}", describe(&output));
    let manifest = RunManifest::read(&run_dir).unwrap();
    assert_eq!(manifest.windows.len(), 3);
    let model = manifest.model.unwrap();
    assert_eq!(model.source, "predictions");
    assert_eq!(
        model.predictions_dir.as_deref(),
        Some(predictions.as_path())
    );
    assert!(manifest.windows.iter().all(|w| w.truth.is_none()));
    let imported = read_prediction(&run_dir.join("windows/w00000.npz")).unwrap();
    assert_eq!(
        (imported.len(), imported.height, imported.width),
        (10, 6, 8)
    );
    assert!(imported.rgb.is_some());
    // Each imported file is in the cache as it is: hard-linked (one file on this file system).
    for k in 0..3 {
        let name = format!("w{k:05}.npz");
        let (theirs, ours) = (predictions.join(&name), run_dir.join("windows").join(&name));
        assert_eq!(
            std::fs::read(&theirs).unwrap(),
            std::fs::read(&ours).unwrap()
        );
        use std::os::unix::fs::MetadataExt;
        let inode = |p: &Path| std::fs::metadata(p).unwrap().ino();
        assert_eq!(inode(&theirs), inode(&ours), "{name} is a hard link");
    }
}

#[test]
fn corrupted_prediction_files_are_rejected_naming_the_file_and_the_array() {
    if !python_has("numpy") {
        return;
    }
    for (corrupt, array, why) in [
        ("shape", "conf", "shape"),
        ("nan-pose", "T_window_from_camera", "non-finite"),
        ("rotation", "T_window_from_camera", "not a rotation"),
        ("dtype", "frame", "dtype"),
    ] {
        let (scene_dir, predictions, run_dir) =
            python_predictions(&format!("predictions-corrupt-{corrupt}"), corrupt);
        let output = talo(&[
            "reconstruct",
            path(&scene_dir),
            "-o",
            path(&run_dir),
            "--predictions",
            path(&predictions),
        ]);
        assert_eq!(
            output.status.code(),
            Some(2),
            "{corrupt}: {}",
            describe(&output)
        );
        let stderr = String::from_utf8_lossy(&output.stderr);
        let file = predictions.join("w00001.npz");
        assert!(stderr.contains(path(&file)), "{corrupt}: {stderr}");
        assert!(
            stderr.contains(&format!("array `{array}`")) && stderr.contains(why),
            "{corrupt}: {stderr}"
        );
        assert!(
            !run_dir.join("run.json").exists(),
            "{corrupt}: no run.json after a failed import"
        );
    }
}

/// Each pixel's point of image `s` in the world frame, metres, the recorded window pose and scale
/// undone; `None` where the confidence is 0.
fn world_points(output: &ModelOutput, s: usize) -> Vec<Option<Vec3>> {
    let truth = output.truth.as_ref().unwrap();
    let T_world_from_window = Rigid3::from_rows(&truth.T_world_from_window);
    let p = &output.prediction;
    let n = p.pixels();
    (0..n)
        .map(|i| {
            (p.conf[s * n + i] > 0.0).then(|| {
                T_world_from_window
                    .transform_point(&(p.point(s, i / p.width, i % p.width) / truth.scale))
            })
        })
        .collect()
}

/// The predicted camera centres of a window in the world frame, metres.
fn world_centres(output: &ModelOutput) -> Vec<Vec3> {
    let truth = output.truth.as_ref().unwrap();
    let T_world_from_window = Rigid3::from_rows(&truth.T_world_from_window);
    output
        .prediction
        .T_window_from_camera
        .iter()
        .map(|T| T_world_from_window.transform_point(&(T.translation / truth.scale)))
        .collect()
}

fn nearest_distance(centres: &[Vec3], p: &Vec3) -> f64 {
    centres
        .iter()
        .map(|c| (p - c).norm())
        .fold(f64::INFINITY, f64::min)
}

/// How two windows predict the images they share (same frame, same camera), in the world frame:
/// `(Σ |Δ|² / (ρ_a² + ρ_b²), Σ |Δ|², pixels)`, with `Δ` the difference of a pixel's two points and
/// `ρ` its distance from each window's nearest camera.
fn disagreement(a: &ModelOutput, b: &ModelOutput) -> (f64, f64, usize) {
    let (centres_a, centres_b) = (world_centres(a), world_centres(b));
    let (mut relative2, mut metres2, mut n) = (0.0, 0.0, 0);
    for s in 0..a.prediction.len() {
        let id = (a.prediction.frame[s], a.prediction.camera[s]);
        let Some(t) = (0..b.prediction.len())
            .find(|&t| (b.prediction.frame[t], b.prediction.camera[t]) == id)
        else {
            continue;
        };
        for (p, q) in world_points(a, s).iter().zip(world_points(b, t)) {
            let (Some(p), Some(q)) = (p, q) else { continue };
            let mid = (p + q) / 2.0;
            let (ra, rb) = (
                nearest_distance(&centres_a, &mid),
                nearest_distance(&centres_b, &mid),
            );
            let d2 = (p - q).norm_squared();
            relative2 += d2 / (ra * ra + rb * rb);
            metres2 += d2;
            n += 1;
        }
    }
    (relative2, metres2, n)
}

/// Over every pair of consecutive windows of the scene and the seeds: the RMS of `|Δ| / √(ρ_a² +
/// ρ_b²)` (the configured distortion when the two windows' fields are independent) and the RMS
/// of `|Δ|` in metres.
fn consecutive_disagreement(
    scene_dir: &Path,
    settings: &SimulatedSettings,
    seeds: u64,
) -> (f64, f64) {
    let scene = Scene::read(scene_dir).unwrap();
    let windows = schedule(&scene).windows.len();
    let (mut relative2, mut metres2, mut n) = (0.0, 0.0, 0);
    for seed in 0..seeds {
        let settings = SimulatedSettings {
            seed,
            ..settings.clone()
        };
        let outputs: Vec<ModelOutput> = (0..windows)
            .map(|k| simulate(scene_dir, settings.clone(), k).2)
            .collect();
        for pair in outputs.windows(2) {
            let (r, m, count) = disagreement(&pair[0], &pair[1]);
            relative2 += r;
            metres2 += m;
            n += count;
        }
    }
    assert!(n > 10_000, "only {n} shared pixels");
    ((relative2 / n as f64).sqrt(), (metres2 / n as f64).sqrt())
}

#[test]
fn consecutive_windows_predict_their_shared_images_differently_by_the_window_distortion() {
    let scene_dir = synth("predictions-window-distortion", "waymo5", 8);
    // Every other corruption off: the two windows' points of a shared pixel differ by their
    // independent displacements alone, about √2 × the configured fraction of the distance.
    let distortion = 0.03;
    let only_distortion = SimulatedSettings {
        window_distortion: distortion,
        ..no_noise(Case::Case3)
    };
    let (relative, metres) = consecutive_disagreement(&scene_dir, &only_distortion, 3);
    eprintln!(
        "window distortion {distortion}: RMS relative disagreement {relative:.4}, {metres:.3} m"
    );
    assert!(
        (relative / distortion - 1.0).abs() < 0.25,
        "RMS disagreement {relative} of the distance, configured {distortion}"
    );
    // Off, with every other corruption off too, the windows agree to round-off.
    let (relative, metres) = consecutive_disagreement(&scene_dir, &no_noise(Case::Case3), 1);
    assert!(relative < 1e-5 && metres < 1e-4, "{relative}, {metres} m");

    // At the defaults, case 3 disagrees between windows more than before it had the component.
    let case3 = SimulatedSettings {
        outlier_fraction: 0.0,
        ..SimulatedSettings::for_case(Case::Case3)
    };
    let old_case3 = SimulatedSettings {
        window_distortion: 0.0,
        ..case3.clone()
    };
    let (_, with) = consecutive_disagreement(&scene_dir, &case3, 1);
    let (_, without) = consecutive_disagreement(&scene_dir, &old_case3, 1);
    eprintln!(
        "case3 defaults: RMS disagreement {with:.3} m; without the window distortion {without:.3} m"
    );
    assert!(with > 1.2 * without, "{with} m vs {without} m");
}

#[test]
fn the_window_distortion_moves_only_the_points_and_alike_in_every_camera_of_a_window() {
    let scene_dir = synth("predictions-distortion-alike", "waymo5", 4);
    let case3 = SimulatedSettings::for_case(Case::Case3);
    let off = SimulatedSettings {
        window_distortion: 0.0,
        ..case3.clone()
    };
    let (_, window, on) = simulate(&scene_dir, case3, 1);
    let (_, _, off) = simulate(&scene_dir, off, 1);
    // Poses, intrinsics and confidences are those of the prediction without it, and the points
    // differ by the recorded field at the point the prediction put without it: the component
    // draws from its own stream and leaves every other corruption as it was.
    assert_eq!(
        (
            &on.prediction.K,
            &on.prediction.T_window_from_camera,
            &on.prediction.conf
        ),
        (
            &off.prediction.K,
            &off.prediction.T_window_from_camera,
            &off.prediction.conf
        )
    );
    assert_eq!(off.truth.as_ref().unwrap().distortion, None);
    let truth = on.truth.as_ref().unwrap();
    let field = truth.distortion.as_ref().unwrap();
    assert_eq!(field.strength, 0.02);
    let (p_on, p_off) = (&on.prediction, &off.prediction);
    let mut moved = 0;
    for s in 0..p_on.len() {
        for i in 0..p_on.pixels() {
            let (v, u) = (i / p_on.width, i % p_on.width);
            let (a, b) = (p_on.point(s, v, u), p_off.point(s, v, u));
            if p_on.conf[s * p_on.pixels() + i] == 0.0 {
                assert_eq!(a, b, "the sky is not displaced");
                continue;
            }
            let expected = truth.scale * field.displacement_m(&(b / truth.scale));
            assert!(
                (a - b - expected).norm() < 1e-5 * b.norm().max(1.0),
                "image {s} pixel {i}: moved {:?}, expected {expected:?}",
                a - b
            );
            moved += usize::from(expected.norm() > 1e-3 * b.norm());
        }
    }
    assert!(moved > p_on.points.len() / 6, "only {moved} points moved");

    // Different images of the window seeing the same surface point (their points without the
    // component within 2 cm, every other corruption off) are displaced alike: the field is one
    // of the position in the window frame, not of the camera.
    let only = |window_distortion| SimulatedSettings {
        window_distortion,
        ..no_noise(Case::Case3)
    };
    let (_, _, on) = simulate(&scene_dir, only(0.02), 1);
    let (_, _, off) = simulate(&scene_dir, only(0.0), 1);
    let cell = 0.02;
    let key = |p: &Vec3| [p.x, p.y, p.z].map(|x| (x / cell).floor() as i64);
    let mut grid: std::collections::HashMap<[i64; 3], Vec<(usize, Vec3, Vec3)>> =
        Default::default();
    for s in 0..window.images.len() {
        for (b, a) in world_points(&off, s).into_iter().zip(world_points(&on, s)) {
            if let (Some(b), Some(a)) = (b, a) {
                grid.entry(key(&b)).or_default().push((s, b, a - b));
            }
        }
    }
    let (mut pairs, mut difference2, mut size2) = (0, 0.0, 0.0);
    for points in grid.values() {
        for (i, (s, b, d)) in points.iter().enumerate() {
            for (t, c, e) in &points[i + 1..] {
                if s != t && (b - c).norm() < cell {
                    pairs += 1;
                    difference2 += (d - e).norm_squared();
                    size2 += (d.norm_squared() + e.norm_squared()) / 2.0;
                }
            }
        }
    }
    assert!(
        pairs > 50,
        "only {pairs} pairs of images see the same point"
    );
    let ratio = (difference2 / size2).sqrt();
    assert!(
        ratio < 0.05,
        "{pairs} shared points: displacements differ by {ratio} of their size"
    );
}

/// The value at `percentile` of the non-zero confidences (as the alignment takes it).
fn percentile(conf: &[f32], percentile: f64) -> f32 {
    let mut positive: Vec<f32> = conf.iter().copied().filter(|c| *c > 0.0).collect();
    positive.sort_by(f32::total_cmp);
    let rank = ((percentile / 100.0) * (positive.len() - 1) as f64).round() as usize;
    positive[rank]
}

#[test]
fn outliers_get_a_lower_confidence_and_some_still_pass_the_threshold() {
    let scene_dir = synth("predictions-outlier-conf", "waymo5", 4);
    // Many outliers, to count them; the default confidence factor against an unchanged one.
    let settings = SimulatedSettings {
        outlier_fraction: 0.05,
        ..SimulatedSettings::for_case(Case::Case1)
    };
    assert_eq!(settings.outlier_conf, Span::new(0.9, 1.0));
    let unchanged = SimulatedSettings {
        outlier_conf: Span::new(1.0, 1.0),
        ..settings.clone()
    };
    let (scene, window, lowered) = simulate(&scene_dir, settings, 1);
    let (_, _, unchanged) = simulate(&scene_dir, unchanged, 1);
    let (p, q) = (&lowered.prediction, &unchanged.prediction);
    // Only the confidences change.
    assert_eq!(
        (&p.points, &p.K, &p.T_window_from_camera),
        (&q.points, &q.K, &q.T_window_from_camera)
    );
    let (threshold, threshold_unchanged) = (percentile(&p.conf, 60.0), percentile(&q.conf, 60.0));
    let n = p.pixels();
    let (mut outliers, mut passing, mut passing_unchanged) = (0, 0, 0);
    for (s, id) in window.images.iter().enumerate() {
        let depth = depth_map(&scene_dir, &scene, id.frame, id.camera);
        let T_camera_from_window = p.T_window_from_camera[s].inverse();
        for (i, &true_depth) in depth.iter().enumerate().take(n) {
            let (c, c_unchanged) = (p.conf[s * n + i], q.conf[s * n + i]);
            if c_unchanged == 0.0 {
                continue;
            }
            // An outlier's depth is off by 2^±¼ or more; the depth noise is 0.75%.
            let z = T_camera_from_window
                .transform_point(&p.point(s, i / p.width, i % p.width))
                .z
                / lowered.truth.as_ref().unwrap().scale;
            let ratio = z / true_depth as f64;
            if (ratio.ln()).abs() > 0.1 {
                outliers += 1;
                assert!(c < c_unchanged, "image {s} pixel {i}: {c} vs {c_unchanged}");
                passing += usize::from(c >= threshold);
                passing_unchanged += usize::from(c_unchanged >= threshold_unchanged);
            } else {
                assert_eq!(c, c_unchanged, "image {s} pixel {i} is not an outlier");
            }
        }
    }
    let share = passing as f64 / outliers as f64;
    let share_unchanged = passing_unchanged as f64 / outliers as f64;
    eprintln!(
        "{outliers} outliers: {share:.3} pass the 60th percentile ({share_unchanged:.3} at unchanged confidence)"
    );
    assert!(outliers > 1000, "{outliers} outliers");
    assert!(
        share > 0.1 && share < 0.75 * share_unchanged,
        "{share} of the outliers pass the threshold, {share_unchanged} at unchanged confidence"
    );
}

/// Per-window errors of a prediction against the exact prediction of the same window (every
/// corruption off, the same window scale), in metres of the window frame: the median rotation
/// (°) and camera-centre (m) errors of the images' predicted poses, and the median error of the
/// points (m, and as a fraction of their distance from their camera).
#[derive(Debug)]
struct Errors {
    rotation_deg: f64,
    centre_m: f64,
    point_m: f64,
    point_relative: f64,
}

fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    values[values.len() / 2]
}

fn errors_against_exact(
    scene_dir: &Path,
    settings: &SimulatedSettings,
    network: NetworkSize,
    windows: usize,
) -> Errors {
    let scene = Scene::read(scene_dir).unwrap();
    let predict = |settings: SimulatedSettings, window: &Window| {
        let settings = SimulatedSettings {
            network,
            ..settings
        };
        let model = SimulatedModel::new(settings, &scene, scene_dir).unwrap();
        let input = WindowInput::load(scene_dir, &scene, window).unwrap();
        model.predict(&input).unwrap()
    };
    let (mut rotation, mut centre, mut point, mut relative) = (vec![], vec![], vec![], vec![]);
    for window in schedule(&scene).windows.iter().skip(1).take(windows) {
        let noisy = predict(settings.clone(), window);
        let exact = predict(SimulatedSettings::exact(settings.case), window);
        let scale = exact.truth.as_ref().unwrap().scale;
        let (p, q) = (&noisy.prediction, &exact.prediction);
        for s in 1..p.len() {
            let (T, T_true) = (&p.T_window_from_camera[s], &q.T_window_from_camera[s]);
            rotation.push(rotation_angle_deg(
                &(T.rotation * T_true.rotation.transpose()),
            ));
            centre.push((T.translation - T_true.translation).norm() / scale);
        }
        for s in 0..p.len() {
            let c = q.T_window_from_camera[s].translation;
            for i in (0..p.pixels()).step_by(3) {
                if q.conf[s * p.pixels() + i] == 0.0 {
                    continue;
                }
                let (v, u) = (i / p.width, i % p.width);
                let (a, b) = (p.point(s, v, u), q.point(s, v, u));
                point.push((a - b).norm() / scale);
                relative.push((a - b).norm() / (b - c).norm());
            }
        }
    }
    Errors {
        rotation_deg: median(rotation),
        centre_m: median(centre),
        point_m: median(point),
        point_relative: median(relative),
    }
}

/// The corruptions of case 3 one at a time, then all together (outliers off: they are gross
/// errors of 0.5% of the pixels, not the typical error).
fn case3_error_table(
    scene_dir: &Path,
    network: NetworkSize,
    windows: usize,
) -> Vec<(&'static str, Errors)> {
    let case3 = SimulatedSettings {
        outlier_fraction: 0.0,
        ..SimulatedSettings::for_case(Case::Case3)
    };
    let exact = SimulatedSettings::exact(Case::Case3);
    let rows = [
        (
            "pose noise",
            SimulatedSettings {
                rotation_noise_deg: case3.rotation_noise_deg,
                translation_noise_m: case3.translation_noise_m,
                ..exact.clone()
            },
        ),
        (
            "depth noise",
            SimulatedSettings {
                depth_noise: case3.depth_noise,
                ..exact.clone()
            },
        ),
        (
            "focal error",
            SimulatedSettings {
                focal_error: case3.focal_error,
                ..exact.clone()
            },
        ),
        (
            "depth bias",
            SimulatedSettings {
                depth_bias: case3.depth_bias,
                ..exact.clone()
            },
        ),
        (
            "window distortion",
            SimulatedSettings {
                window_distortion: case3.window_distortion,
                ..exact.clone()
            },
        ),
        ("all of case 3", case3),
    ];
    rows.into_iter()
        .map(|(name, settings)| {
            let errors = errors_against_exact(scene_dir, &settings, network, windows);
            eprintln!(
                "{name:>18}: poses {:.3}° {:.3} m; points {:.3} m ({:.2}% of the distance)",
                errors.rotation_deg,
                errors.centre_m,
                errors.point_m,
                100.0 * errors.point_relative
            );
            (name, errors)
        })
        .collect()
}

#[test]
fn predicted_poses_are_more_reliable_than_predicted_points() {
    let scene_dir = synth("predictions-pose-vs-points", "waymo5", 8);
    let network = NetworkSize::Fixed {
        width: WIDTH as usize,
        height: HEIGHT as usize,
    };
    let table = case3_error_table(&scene_dir, network, 3);
    // The points' error that the pose noise alone causes is a small part of case 3's (paper
    // §3.1: the overlapping poses are more stable than the points).
    let (pose, all) = (&table[0].1, &table[5].1);
    assert!(pose.rotation_deg > 0.05 && pose.centre_m > 0.02, "{pose:?}");
    assert!(
        pose.point_m < 0.5 * all.point_m,
        "points moved by the pose noise alone {pose:?}, by all of case 3 {all:?}"
    );
}

/// The same table on a default-size scene (`talo synth` defaults, network size `auto`), for the
/// README: `cargo test --test predictions -- --ignored --nocapture`.
#[test]
#[ignore = "a measurement on a default-size scene (about a minute)"]
fn measure_pose_and_point_errors_on_a_default_scene() {
    let scene_dir = scratch("predictions-measure-default").join("scene");
    common::synth(&scene_dir, &["--no-lidar", "--seed", "3"]);
    case3_error_table(&scene_dir, NetworkSize::Auto, 6);
}

/// The cache keeps a run's confident pixels alone (`schemas/predictions.md`, "The cache's compact
/// layout"): the same predictions imported as full files and as compact ones give the same
/// trajectory and map, bit for bit, at the percentile the compact files keep and above, and the
/// same export; below it an import and an export are refused, and a simulated run predicts again.
#[test]
fn compact_window_files_give_what_full_ones_give_at_their_percentile_and_above() {
    let scene_dir = synth("compact-cache", "waymo5", 8);
    let scene = Scene::read(&scene_dir).unwrap();
    let (full, compact) = (
        scene_dir.with_file_name("full"),
        scene_dir.with_file_name("compact"),
    );
    for dir in [&full, &compact] {
        std::fs::create_dir_all(dir).unwrap();
    }
    let windows = schedule(&scene).windows.len();
    assert!(windows >= 4, "{windows} windows");
    for k in 0..windows {
        let settings = SimulatedSettings::for_case(Case::Case3);
        let prediction = simulate(&scene_dir, settings, k).2.prediction;
        let name = talo::window::window_file_name(k);
        talo::window::write_prediction(&full.join(&name), &prediction).unwrap();
        let threshold = talo::window::confidence_threshold(&prediction.conf, 60.0);
        talo::window::write_confident(&compact.join(&name), &prediction, threshold).unwrap();
        let size = |dir: &Path| std::fs::metadata(dir.join(&name)).unwrap().len();
        assert!(
            3 * size(&compact) < size(&full),
            "window {k}: {} bytes compact, {} full",
            size(&compact),
            size(&full)
        );
    }
    let run = |predictions: &Path, run_dir: &Path, extra: &[&str]| {
        let mut args = vec![
            "-q",
            "reconstruct",
            path(&scene_dir),
            "-o",
            path(run_dir),
            "--predictions",
            path(predictions),
        ];
        args.extend_from_slice(extra);
        talo(&args)
    };
    let read = |run_dir: &Path, file: &str| std::fs::read(run_dir.join(file)).unwrap();
    let (from_full, from_compact) = (
        scene_dir.with_file_name("run-full"),
        scene_dir.with_file_name("run-compact"),
    );
    for extra in [
        &[][..],
        &["--confidence-percentile", "70"],
        &["--align", "sim3", "--confidence-percentile", "60"],
    ] {
        for (predictions, run_dir) in [(&full, &from_full), (&compact, &from_compact)] {
            let output = run(predictions, run_dir, extra);
            assert!(output.status.success(), "{extra:?}: {}", describe(&output));
        }
        for file in ["trajectory.tum", "map.ply"] {
            assert!(
                read(&from_full, file) == read(&from_compact, file),
                "{extra:?}: {file} differs"
            );
        }
    }
    let export = |run_dir: &Path, percentile: &str| {
        let ply = run_dir.join("export.ply");
        let args = [
            "-q",
            "export",
            path(run_dir),
            "--ply",
            path(&ply),
            "--min-conf",
            percentile,
        ];
        (talo(&args), ply)
    };
    let (exported_full, ply_full) = export(&from_full, "80");
    let (exported_compact, ply_compact) = export(&from_compact, "80");
    assert!(
        exported_full.status.success(),
        "{}",
        describe(&exported_full)
    );
    assert!(
        exported_compact.status.success(),
        "{}",
        describe(&exported_compact)
    );
    assert!(std::fs::read(&ply_full).unwrap() == std::fs::read(&ply_compact).unwrap());

    // Below the compact files' percentile: their pixels there are gone.
    let refused = |output: std::process::Output| {
        assert_eq!(output.status.code(), Some(2), "{}", describe(&output));
        let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
        assert!(
            stderr.contains("windows/w00000.npz") && stderr.contains("percentile 40"),
            "{stderr}"
        );
    };
    let exported = std::fs::read(&ply_compact).unwrap();
    refused(export(&from_compact, "40").0);
    assert!(
        std::fs::read(&ply_compact).unwrap() == exported,
        "the refused export's file"
    );
    let names = std::fs::read_dir(&from_compact).unwrap();
    let names: Vec<String> = names
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    assert!(
        !names.iter().any(|n| n.starts_with(".export.ply")),
        "{names:?}"
    );
    refused(run(
        &compact,
        &from_compact,
        &["--confidence-percentile", "40"],
    ));
    assert!(export(&from_full, "40").0.status.success());

    // A simulated run caches its windows at its percentile, and predicts them again for a
    // lower one.
    let simulated = scene_dir.with_file_name("run-simulated");
    let simulate_at = |percentile: &str| {
        let args = [
            "-q",
            "reconstruct",
            path(&scene_dir),
            "-o",
            path(&simulated),
            "--simulate",
            "case3",
            "--confidence-percentile",
            percentile,
        ];
        let output = talo(&args);
        assert!(output.status.success(), "{}", describe(&output));
        let manifest = RunManifest::read(&simulated).unwrap();
        let windows = manifest.windows.iter();
        windows
            .map(|w| (w.cached, w.kept_percentile))
            .collect::<Vec<_>>()
    };
    let at = |cached: bool, kept: f64| vec![(cached, Some(kept)); windows];
    assert_eq!(simulate_at("60"), at(false, 60.0));
    assert_eq!(simulate_at("75"), at(true, 60.0));
    assert_eq!(simulate_at("40"), at(false, 40.0));
    assert_eq!(simulate_at("60"), at(true, 40.0));
}
