//! The ONNX models end to end on the fixtures of `fixtures/onnx/` (made by
//! `tools/make_onnx_fixtures.py`, whose outputs are closed-form functions of the input pixels):
//! each kind's prediction against its formula applied to the preprocessed input, `talo
//! reconstruct --model` on a synthetic scene, sky masking, and the errors for a missing library,
//! a wrong signature and an unavailable execution provider. Needs the ONNX Runtime library, which
//! tools/test.sh installs from pip (`onnxruntime`).

#![cfg(feature = "onnx")]
#![allow(non_snake_case)]

mod common;

use std::path::{Path, PathBuf};

use common::{describe, python_has, scratch, talo};
use talo::geom::{Mat3, Rigid3, Vec3};
use talo::model::RgbImage;
use talo::model::onnx::preprocess::Prepared;
use talo::model::onnx::{ImageMode, ModelKind, OnnxModel, OnnxSettings, find_library};
use talo::run::RunManifest;
use talo::window::read_prediction;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/onnx")
        .join(name)
}

fn path(p: &Path) -> &str {
    p.to_str().expect("a UTF-8 path")
}

/// Whether the ONNX Runtime library is found (it must be under tools/test.sh).
fn runtime() -> bool {
    match find_library(None) {
        Ok(_) => true,
        Err(e) => {
            assert!(
                std::env::var("TALO_REQUIRE_ORACLES").is_err(),
                "the ONNX Runtime library is required (run tools/test.sh): {e}"
            );
            eprintln!("skipped: {e}");
            false
        }
    }
}

/// A colourful test image whose channels vary differently across it.
fn pattern(width: u32, height: u32, seed: u32) -> RgbImage {
    let mut data = Vec::with_capacity((3 * width * height) as usize);
    for v in 0..height {
        for u in 0..width {
            data.push(((u * 255) / width) as u8);
            data.push(((v * 255) / height) as u8);
            data.push(((u * 7 + v * 13 + seed * 50) % 256) as u8);
        }
    }
    RgbImage {
        width,
        height,
        data,
    }
}

fn rotation_y(angle: f64) -> Mat3 {
    let (s, c) = angle.sin_cos();
    Mat3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
}

/// What a fixture's formula (tools/make_onnx_fixtures.py) gives for image `s` of the prepared
/// input: intrinsics in network pixels, the pose in the model's world frame, and per pixel the
/// camera-frame point and the confidence.
struct Expected {
    K: Mat3,
    T_world_from_camera: Rigid3,
    point_and_conf: Box<dyn Fn(usize, usize) -> (Vec3, f64)>,
}

fn expected(kind: ModelKind, prepared: &Prepared, s: usize) -> Expected {
    let (W, H) = (prepared.width, prepared.height);
    let pixels = W * H;
    let channels: [Vec<f64>; 3] = std::array::from_fn(|c| {
        prepared.tensor[(3 * s + c) * pixels..(3 * s + c + 1) * pixels]
            .iter()
            .map(|&x| x as f64)
            .collect()
    });
    let (w, h, s_f) = (W as f64, H as f64, s as f64);
    match kind {
        ModelKind::Vggt => {
            let f = w / 1.2;
            let K = Mat3::new(f, 0.0, w / 2.0, 0.0, f, h / 2.0, 0.0, 0.0, 1.0);
            let T_camera_from_world = Rigid3::new(
                rotation_y(0.05 * s_f),
                Vec3::new(-0.1 * s_f, 0.02 * s_f, 0.0),
            );
            Expected {
                K,
                T_world_from_camera: T_camera_from_world.inverse(),
                point_and_conf: Box::new(move |u, v| {
                    let [c0, c1, c2] = [0, 1, 2].map(|c| channels[c][v * W + u]);
                    let d = 1.0 + 0.5 * c0 + c1 + 2.0 * c2;
                    let p = Vec3::new(
                        (u as f64 - w / 2.0) * d / f,
                        (v as f64 - h / 2.0) * d / f,
                        d,
                    );
                    (p, 1.0 + 3.0 * c0)
                }),
            }
        }
        ModelKind::Pi3 => {
            let (f, cx, cy) = (0.8 * w, 0.5 * w + 2.0, 0.5 * h - 1.0);
            Expected {
                K: Mat3::new(f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0),
                T_world_from_camera: Rigid3::new(
                    rotation_y(0.3 + 0.05 * s_f),
                    Vec3::new(1.0 + 0.2 * s_f, -0.5, 2.0),
                ),
                point_and_conf: Box::new(move |u, v| {
                    let [c0, c1, c2] = [0, 1, 2].map(|c| channels[c][v * W + u]);
                    let z = 0.5 + c0 + 0.25 * c1 + 0.5 * c2;
                    let p = Vec3::new((u as f64 - cx) * z / f, (v as f64 - cy) * z / f, z);
                    (p, 1.0 / (1.0 + (-(6.0 * c2 - 2.0)).exp()))
                }),
            }
        }
        ModelKind::MapAnything => {
            let f = 0.7 * w;
            Expected {
                K: Mat3::new(f, 0.0, w / 2.0, 0.0, f, h / 2.0, 0.0, 0.0, 1.0),
                T_world_from_camera: Rigid3::new(
                    rotation_y(0.04 * s_f),
                    Vec3::new(0.3 * s_f, 0.0, s_f),
                ),
                point_and_conf: Box::new(move |u, v| {
                    let [c0, c1, c2] = [0, 1, 2].map(|c| channels[c][v * W + u]);
                    let ray = Vec3::new((u as f64 - w / 2.0) / f, (v as f64 - h / 2.0) / f, 1.0)
                        .normalize();
                    let d = 3.0 + 0.25 * c0 + 0.5 * c1 + 0.125 * c2;
                    (ray * d, 1.0 + c0 * c0)
                }),
            }
        }
    }
}

/// Runs `settings`' model on `images` and checks the prediction against the fixture's formula.
fn check_against_formula(settings: OnnxSettings, images: &[RgbImage]) -> Prepared {
    let kind = settings.kind;
    let model = OnnxModel::new(settings).expect("the fixture loads");
    let prepared = model.prepare(images).expect("the images preprocess");
    let decoded = model.infer(&prepared).expect("the fixture runs");
    let (W, H) = (prepared.width, prepared.height);
    let pixels = W * H;
    let anchor = expected(kind, &prepared, 0).T_world_from_camera.inverse();
    for s in 0..images.len() {
        let e = expected(kind, &prepared, s);
        let K_error = (decoded.K[s] - e.K).abs().max();
        assert!(
            K_error < 1e-3 * W as f64,
            "{kind:?} image {s}: K {} vs {}",
            decoded.K[s],
            e.K
        );
        let T = anchor * e.T_world_from_camera;
        let pose = decoded.T_window_from_camera[s];
        assert!(
            (pose.rotation - T.rotation).abs().max() < 1e-5
                && (pose.translation - T.translation).norm() < 1e-5,
            "{kind:?} image {s}: pose {pose:?} vs {T:?}"
        );
        let placement = prepared.placements[s];
        let mut compared = 0;
        for v in 0..H {
            for u in 0..W {
                let i = s * pixels + v * W + u;
                let conf = decoded.conf[i] as f64;
                if !placement.covers(u, v) {
                    assert_eq!(conf, 0.0, "{kind:?} image {s}: padding at ({u}, {v})");
                    continue;
                }
                let (camera_point, expected_conf) = (e.point_and_conf)(u, v);
                let point = T.transform_point(&camera_point);
                let found = Vec3::new(
                    decoded.points[3 * i] as f64,
                    decoded.points[3 * i + 1] as f64,
                    decoded.points[3 * i + 2] as f64,
                );
                assert!(
                    (found - point).norm() < 1e-4 * (1.0 + point.norm()),
                    "{kind:?} image {s} pixel ({u}, {v}): {found:?} vs {point:?}"
                );
                assert!(
                    (conf - expected_conf).abs() < 1e-5 * (1.0 + expected_conf),
                    "{kind:?} image {s} pixel ({u}, {v}): confidence {conf} vs {expected_conf}"
                );
                compared += 1;
            }
        }
        assert!(
            compared > pixels / 3,
            "{kind:?} image {s}: {compared} pixels compared"
        );
    }
    prepared
}

#[test]
fn every_fixture_predicts_what_its_formula_gives_for_the_preprocessed_images() {
    if !runtime() {
        return;
    }
    // Two images of different heights in one window, as Waymo's front and side cameras.
    let images = [
        pattern(200, 130, 0),
        pattern(200, 92, 1),
        pattern(200, 130, 2),
    ];
    for (file, kind) in [
        ("vggt.onnx", ModelKind::Vggt),
        ("vggt_ext.onnx", ModelKind::Vggt),
        ("pi3.onnx", ModelKind::Pi3),
        ("mapanything.onnx", ModelKind::MapAnything),
    ] {
        let prepared = check_against_formula(OnnxSettings::new(fixture(file), kind), &images);
        // Each image keeps its aspect ratio: VGGT and π³ pad the shorter one, MapAnything crops
        // every image to its one table size; none is stretched.
        let [short, tall] = [prepared.placements[1], prepared.placements[0]];
        if kind != ModelKind::MapAnything {
            assert!(short.covered[3] - short.covered[1] < tall.covered[3] - tall.covered[1]);
        }
        assert!(
            (short.scale[0] / short.scale[1] - 1.0).abs() < 0.05,
            "{file}: {short:?}"
        );
    }
    // VGGT's fixed 518×518 export is fed in pad mode.
    let prepared = check_against_formula(
        OnnxSettings::new(fixture("vggt_static.onnx"), ModelKind::Vggt),
        &images[..2],
    );
    assert_eq!((prepared.width, prepared.height), (518, 518));
}

#[test]
fn a_folded_normalisation_export_predicts_the_same_from_unnormalised_input() {
    if !runtime() {
        return;
    }
    let images = [pattern(160, 120, 3), pattern(160, 120, 4)];
    let run = |file: &str, folded: bool| {
        let settings = OnnxSettings {
            input_normalized: folded,
            ..OnnxSettings::new(fixture(file), ModelKind::MapAnything)
        };
        let model = OnnxModel::new(settings).unwrap();
        let prepared = model.prepare(&images).unwrap();
        (prepared.tensor.clone(), model.infer(&prepared).unwrap())
    };
    let (normalised, plain) = run("mapanything.onnx", false);
    let (raw, folded) = run("mapanything_folded.onnx", true);
    // talo normalised one input and not the other …
    assert!(normalised.iter().any(|&x| x < 0.0) && raw.iter().all(|&x| (0.0..=1.0).contains(&x)));
    // … and both exports saw the same normalised pixels.
    let worst = plain
        .points
        .iter()
        .zip(&folded.points)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-4, "points differ by {worst}");
    // Feeding the folded export normalised values instead changes its prediction.
    let wrong = OnnxModel::new(OnnxSettings::new(
        fixture("mapanything_folded.onnx"),
        ModelKind::MapAnything,
    ))
    .unwrap();
    let prepared = wrong.prepare(&images).unwrap();
    let decoded = wrong.infer(&prepared).unwrap();
    assert!(
        decoded
            .points
            .iter()
            .zip(&plain.points)
            .any(|(a, b)| (a - b).abs() > 1e-2)
    );
}

/// A small synthetic scene made by `talo synth`.
fn synth(name: &str) -> PathBuf {
    let scene_dir = scratch(name).join("scene");
    common::synth(
        &scene_dir,
        &[
            "--rig",
            "waymo5",
            "--frames",
            "6",
            "--width",
            "96",
            "--height",
            "64",
            "--no-lidar",
            "--seed",
            "2",
        ],
    );
    scene_dir
}

#[test]
fn reconstruct_runs_the_whole_pipeline_with_each_fixture() {
    if !runtime() {
        return;
    }
    let scene_dir = synth("onnx-reconstruct");
    for (file, kind, scale) in [
        ("vggt.onnx", "vggt", "normalised"),
        ("vggt_ext.onnx", "vggt", "normalised"),
        ("pi3.onnx", "pi3", "up-to-scale"),
        ("mapanything.onnx", "mapanything", "metric"),
    ] {
        let run_dir = scene_dir.with_file_name(format!("run-{file}"));
        let model_file = fixture(file);
        let args = [
            "reconstruct",
            path(&scene_dir),
            "-o",
            path(&run_dir),
            "--model",
            path(&model_file),
            "--model-kind",
            kind,
            "--threads",
            "1",
        ];
        let output = talo(&args);
        assert!(output.status.success(), "{file}: {}", describe(&output));
        let manifest: RunManifest =
            serde_json::from_str(&std::fs::read_to_string(run_dir.join("run.json")).unwrap())
                .unwrap();
        let model = manifest.model.as_ref().unwrap();
        assert_eq!(model.source, kind);
        assert_eq!(serde_json::to_value(model.scale).unwrap(), scale);
        assert_eq!(manifest.windows.len(), 3);
        for window in &manifest.windows {
            let prediction = read_prediction(&run_dir.join(&window.file)).expect("a valid window");
            assert_eq!(prediction.len(), window.images);
            assert_eq!(window.intrinsics.len(), window.images);
            assert!(window.model_s > 0.0);
        }
        let trajectory = std::fs::read_to_string(run_dir.join("trajectory.tum")).unwrap();
        assert_eq!(
            trajectory.lines().filter(|l| !l.starts_with('#')).count(),
            6
        );
        assert!(run_dir.join("map.ply").is_file());
        // A second run reuses every window.
        let again = talo(&args);
        assert!(again.status.success(), "{}", describe(&again));
        let manifest: RunManifest =
            serde_json::from_str(&std::fs::read_to_string(run_dir.join("run.json")).unwrap())
                .unwrap();
        assert!(manifest.windows.iter().all(|w| w.cached), "{file}");
    }
}

#[test]
fn the_sky_model_zeroes_the_confidence_of_sky_pixels_and_caches_its_masks() {
    if !runtime() {
        return;
    }
    let scene_dir = synth("onnx-sky");
    let run_dir = scene_dir.with_file_name("run");
    let output = talo(&[
        "reconstruct",
        path(&scene_dir),
        "-o",
        path(&run_dir),
        "--model",
        path(&fixture("vggt.onnx")),
        "--model-kind",
        "vggt",
        "--sky-model",
        path(&fixture("skyseg.onnx")),
    ]);
    assert!(output.status.success(), "{}", describe(&output));
    let manifest: RunManifest =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("run.json")).unwrap()).unwrap();
    let scene = talo::scene::Scene::read(&scene_dir).unwrap();
    let masks = walk(&run_dir.join("sky"));
    assert_eq!(masks.len(), scene.frames.len() * scene.cameras.len());
    let (mut sky, mut ground) = (0, 0);
    for window in &manifest.windows {
        let prediction = read_prediction(&run_dir.join(&window.file)).unwrap();
        let (W, H) = (prediction.width, prediction.height);
        for s in 0..prediction.len() {
            let camera = &scene.cameras[prediction.camera[s] as usize];
            let mask_path = run_dir
                .join("sky")
                .join(&camera.name)
                .join(format!("{:06}.png", prediction.frame[s]));
            let mask = image::open(&mask_path).unwrap().to_luma8();
            assert_eq!(mask.dimensions(), (camera.width, camera.height));
            // Crop mode: the image fills the network input, column u ↔ u·width/W.
            for v in (0..H).step_by(5) {
                for u in (0..W).step_by(5) {
                    let x = ((u as f64 + 0.5) * camera.width as f64 / W as f64 - 0.5).round();
                    let y = ((v as f64 + 0.5) * camera.height as f64 / H as f64 - 0.5).round();
                    let is_sky = mask.get_pixel(x as u32, y as u32).0[0] > 127;
                    let conf = prediction.confidence(s, v, u);
                    if is_sky {
                        assert_eq!(conf, 0.0, "sky pixel ({u}, {v}) of image {s} kept");
                        sky += 1;
                    } else {
                        ground += (conf > 0.0) as usize;
                    }
                }
            }
        }
    }
    assert!(sky > 0 && ground > 0, "{sky} sky and {ground} other pixels");
}

fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut files = Vec::new();
    for entry in std::fs::read_dir(dir).unwrap().flatten() {
        let path = entry.path();
        if path.is_dir() {
            files.extend(walk(&path));
        } else {
            files.push(path);
        }
    }
    files
}

#[test]
fn bad_libraries_signatures_and_providers_are_clear_errors() {
    if !runtime() {
        return;
    }
    let scene_dir = synth("onnx-errors");
    let run_dir = scene_dir.with_file_name("run");
    let attempt = |extra: &[&str], model: &str, kind: &str| {
        let mut args = vec![
            "reconstruct",
            path(&scene_dir),
            "-o",
            path(&run_dir),
            "--model",
            model,
            "--model-kind",
            kind,
        ];
        args.extend_from_slice(extra);
        let output = talo(&args);
        assert_eq!(output.status.code(), Some(2), "{}", describe(&output));
        assert!(
            !run_dir.exists(),
            "a failed start wrote {}",
            run_dir.display()
        );
        String::from_utf8_lossy(&output.stderr).into_owned()
    };
    let vggt = fixture("vggt.onnx");
    let pi3 = fixture("pi3.onnx");

    // A π³ export run as VGGT: what was expected and what was found, before any window.
    let stderr = attempt(&[], path(&pi3), "vggt");
    for needle in [
        "not a vggt export",
        "no input `input_images`",
        "expected: input input_images [S, 3, H, W]",
        "pose_enc [S, 9]",
        "found:    inputs imgs [1, ?, 3, ?, ?]",
        "local_points",
    ] {
        assert!(
            stderr.contains(needle),
            "{needle:?} missing from:\n{stderr}"
        );
    }
    // No library where --ort-lib points, and a file that is not one.
    let stderr = attempt(
        &["--ort-lib", "/nonexistent/libonnxruntime.so"],
        path(&vggt),
        "vggt",
    );
    assert!(stderr.contains("/nonexistent/libonnxruntime.so") && stderr.contains("--ort-lib"));
    let readme = Path::new(env!("CARGO_MANIFEST_DIR")).join("README.md");
    let stderr = attempt(&["--ort-lib", path(&readme)], path(&vggt), "vggt");
    assert!(stderr.contains("cannot load ONNX Runtime"), "{stderr}");
    // A provider this (CPU-only) library does not have.
    let stderr = attempt(&["--ep", "cuda"], path(&vggt), "vggt");
    assert!(stderr.contains("no cuda execution provider"), "{stderr}");
    // A model file that is not ONNX.
    let stderr = attempt(&[], path(&readme), "vggt");
    assert!(stderr.contains("cannot load the model"), "{stderr}");

    // Nowhere to find a library: every place searched is named.
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_talo"))
        .args([
            "reconstruct",
            path(&scene_dir),
            "-o",
            path(&run_dir),
            "--model",
            path(&vggt),
            "--model-kind",
            "vggt",
        ])
        .env_remove("ORT_DYLIB_PATH")
        .env("PATH", "/nonexistent")
        .output()
        .unwrap();
    assert_eq!(output.status.code(), Some(2), "{}", describe(&output));
    let stderr = String::from_utf8_lossy(&output.stderr);
    for needle in ["--ort-lib", "ORT_DYLIB_PATH", "onnxruntime"] {
        assert!(
            stderr.contains(needle),
            "{needle:?} missing from:\n{stderr}"
        );
    }
}

#[test]
fn the_committed_fixtures_regenerate_byte_identically() {
    if !python_has("onnx") {
        return;
    }
    let out = scratch("onnx-regenerated");
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let output = std::process::Command::new("python3")
        .arg(root.join("tools/make_onnx_fixtures.py"))
        .args(["--out", path(&out)])
        .output()
        .unwrap();
    assert!(output.status.success(), "{}", describe(&output));
    let mut compared = 0;
    for entry in std::fs::read_dir(root.join("fixtures/onnx"))
        .unwrap()
        .flatten()
    {
        let name = entry.file_name();
        if name == "README.md" {
            continue;
        }
        let committed = std::fs::read(entry.path()).unwrap();
        let regenerated = std::fs::read(out.join(&name)).unwrap_or_default();
        assert!(
            committed == regenerated,
            "{name:?} differs from its regeneration"
        );
        compared += 1;
    }
    assert_eq!(compared, 8);
}

#[test]
fn crop_mode_is_the_default_and_pad_mode_can_be_asked_for() {
    if !runtime() {
        return;
    }
    let images = [pattern(160, 120, 5)];
    let pad = OnnxSettings {
        image_mode: Some(ImageMode::Pad),
        ..OnnxSettings::new(fixture("vggt.onnx"), ModelKind::Vggt)
    };
    let prepared = check_against_formula(pad, &images);
    assert_eq!((prepared.width, prepared.height), (518, 518));
    assert_eq!(prepared.placements[0].covered, [0, 63, 518, 455]);
    let crop = OnnxModel::new(OnnxSettings::new(fixture("vggt.onnx"), ModelKind::Vggt)).unwrap();
    let prepared = crop.prepare(&images).unwrap();
    assert_eq!((prepared.width, prepared.height), (518, 392));
    // A fixed 518×518 export cannot take crop-mode input.
    let static_crop = OnnxSettings {
        image_mode: Some(ImageMode::Crop),
        ..OnnxSettings::new(fixture("vggt_static.onnx"), ModelKind::Vggt)
    };
    let error = OnnxModel::new(static_crop)
        .unwrap()
        .prepare(&images)
        .unwrap_err()
        .to_string();
    assert!(
        error.contains("takes 518×518") && error.contains("--image-mode pad"),
        "{error}"
    );
}

#[test]
fn export_gives_uncalibrated_cameras_the_intrinsics_the_model_predicted() {
    if !runtime() {
        return;
    }
    // A single-camera scene whose intrinsics are declared unknown, as `talo ingest video` makes.
    let scene_dir = scratch("onnx-uncalibrated").join("scene");
    common::synth(
        &scene_dir,
        &[
            "--rig",
            "mono",
            "--frames",
            "6",
            "--width",
            "120",
            "--height",
            "80",
            "--no-lidar",
        ],
    );
    let manifest_path = scene_dir.join("scene.json");
    let mut manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&manifest_path).unwrap()).unwrap();
    let camera = manifest["cameras"][0]["name"].as_str().unwrap().to_string();
    manifest["unknown"] = serde_json::json!({ "intrinsics": [camera] });
    std::fs::write(
        &manifest_path,
        serde_json::to_vec_pretty(&manifest).unwrap(),
    )
    .unwrap();

    let run_dir = scene_dir.with_file_name("run");
    let output = talo(&[
        "reconstruct",
        path(&scene_dir),
        "-o",
        path(&run_dir),
        "--model",
        path(&fixture("pi3.onnx")),
        "--model-kind",
        "pi3",
    ]);
    assert!(output.status.success(), "{}", describe(&output));
    let colmap = run_dir.join("colmap");
    let output = talo(&["-q", "export", path(&run_dir), "--colmap", path(&colmap)]);
    assert!(output.status.success(), "{}", describe(&output));
    let cameras = std::fs::read_to_string(colmap.join("cameras.txt")).unwrap();
    let line = cameras.lines().find(|l| !l.starts_with('#')).unwrap();
    let fields: Vec<f64> = line
        .split(' ')
        .skip(2)
        .map(|f| f.parse().unwrap())
        .collect();
    // π³'s fixture: fx = 0.8·W in network pixels; 120×80 images run at π³'s budget size, whose
    // width maps back to 120 original pixels, so fx = 0.8·W·120/W = 96 original pixels.
    let network_width = talo::model::onnx::preprocess::pi3_size(120, 80, 255_000).0 as f64;
    let scale = network_width / 120.0;
    assert_eq!(&fields[..2], &[120.0, 80.0], "{line}");
    assert!(
        (fields[2] - 0.8 * network_width / scale).abs() < 0.05,
        "{line}"
    );
    // cx = 0.5·W + 2 network pixels → (cx + ½)/s − ½ original pixels, plus COLMAP's ½.
    let cx = (0.5 * network_width + 2.0 + 0.5) / scale - 0.5 + 0.5;
    assert!((fields[4] - cx).abs() < 0.05, "{line}: cx {cx}");
    // Not the prior talo gives an uncalibrated camera (fx = 1.2·max(width, height)).
    assert!((fields[2] - 144.0).abs() > 1.0, "{line}");
}
