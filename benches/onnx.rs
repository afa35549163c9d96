//! Benchmark of the ONNX runner's plumbing on the tiny fixtures of `fixtures/onnx/`: one window of
//! 5 cameras × 4 frames of Waymo-sized images (1920×1280 fronts, 1920×886 sides), preprocessed,
//! run and decoded by each kind. The fixtures compute almost nothing, so the times are talo's and
//! ONNX Runtime's overhead per window, not a model's. Needs the ONNX Runtime library (ORT_DYLIB_PATH
//! or the onnxruntime Python package, as tools/test.sh installs it). Run with
//! `cargo bench --bench onnx`; it prints the median and fastest of several passes per stage.

use std::path::Path;
use std::time::{Duration, Instant};

use talo::model::RgbImage;
use talo::model::onnx::{ModelKind, OnnxModel, OnnxSettings, find_library};

const PASSES: usize = 5;

fn image(width: u32, height: u32, seed: u32) -> RgbImage {
    let data = (0..width * height * 3)
        .map(|i| ((i / 3 % width) * 3 + (i / 3 / width) * 5 + i % 3 * 40 + seed) as u8)
        .collect();
    RgbImage {
        width,
        height,
        data,
    }
}

fn summary(times: &mut [Duration]) -> String {
    times.sort();
    format!(
        "median {:7.1} ms, fastest {:7.1} ms",
        times[times.len() / 2].as_secs_f64() * 1e3,
        times[0].as_secs_f64() * 1e3
    )
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    if let Err(e) = find_library(None) {
        eprintln!("skipped: {e}");
        return Ok(());
    }
    // Time-major, then camera: FRONT, FRONT_LEFT, FRONT_RIGHT, SIDE_LEFT, SIDE_RIGHT.
    let images: Vec<RgbImage> = (0..4)
        .flat_map(|frame| {
            (0..5).map(move |camera| {
                let height = if camera < 3 { 1280 } else { 886 };
                image(1920, height, frame * 5 + camera)
            })
        })
        .collect();
    let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/onnx");
    for (file, kind) in [
        ("vggt.onnx", ModelKind::Vggt),
        ("vggt_static.onnx", ModelKind::Vggt),
        ("pi3.onnx", ModelKind::Pi3),
        ("mapanything.onnx", ModelKind::MapAnything),
    ] {
        let loading = Instant::now();
        let model = OnnxModel::new(OnnxSettings::new(fixtures.join(file), kind))?;
        let load = loading.elapsed();
        let (mut prepare, mut infer) = (Vec::new(), Vec::new());
        let mut size = (0, 0);
        for _ in 0..PASSES {
            let t = Instant::now();
            let prepared = model.prepare(&images)?;
            prepare.push(t.elapsed());
            size = (prepared.width, prepared.height);
            let t = Instant::now();
            std::hint::black_box(model.infer(&prepared)?);
            infer.push(t.elapsed());
        }
        println!(
            "{file:18} {} images at {}×{}: load {:6.1} ms; preprocess {}; run + decode {}",
            images.len(),
            size.0,
            size.1,
            load.as_secs_f64() * 1e3,
            summary(&mut prepare),
            summary(&mut infer)
        );
    }
    Ok(())
}
