//! Benchmark of the simulated foundation model: one window of 5 cameras × 4 frames at VGGT's
//! 518×350 network resolution (case 3, every corruption on), on a synthetic waymo5 scene rendered
//! at the same size. Run with `cargo bench --bench simulate`; it prints the median and the fastest
//! of several passes for decoding the window's images, the simulation itself, and writing and
//! reading the window's file, as full `.npz` arrays and in the cache's compact layout (the pixels
//! at or above the 60th percentile of its confidences), with the two files' sizes.

use std::time::{Duration, Instant};

use indicatif::ProgressBar;

use talo::model::simulated::{Case, SimulatedModel, SimulatedSettings};
use talo::model::{NetworkSize, WindowInput, WindowModel};
use talo::scene::Scene;
use talo::synth::{Rig, SynthOptions, synthesize};
use talo::window::confidence_threshold;
use talo::window::{Schedule, ScheduleOptions, read_prediction, write_confident, write_prediction};

const PASSES: usize = 10;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = std::env::temp_dir().join(format!("talo-bench-simulate-{}", std::process::id()));
    let options = SynthOptions {
        rig: Rig::Waymo5,
        frames: 4,
        width: 518,
        height: 350,
        lidar: false,
        ..SynthOptions::default()
    };
    synthesize(&options, &dir, &ProgressBar::hidden())?;
    let scene = Scene::read(&dir)?;
    let frames: Vec<u32> = scene.frames.iter().map(|f| f.index).collect();
    let cameras: Vec<&str> = scene.cameras.iter().map(|c| c.name.as_str()).collect();
    let schedule = Schedule::plan(&frames, &cameras, &ScheduleOptions::default())?;
    // Window 1 of eq. (1) with L = O = 2: frames 0..=3, all five cameras.
    let window = &schedule.windows[1];
    assert_eq!(window.images.len(), 20);
    let settings = SimulatedSettings {
        network: NetworkSize::Fixed {
            width: 518,
            height: 350,
        },
        ..SimulatedSettings::for_case(Case::Case3)
    };
    let model = SimulatedModel::new(settings, &scene, &dir)?;

    let (mut load, mut predict, mut write) = (Vec::new(), Vec::new(), Vec::new());
    let (mut read, mut write_compact, mut read_compact) = (Vec::new(), Vec::new(), Vec::new());
    let (full, compact) = (dir.join("w00001.npz"), dir.join("w00002.npz"));
    for _ in 0..PASSES + 1 {
        let t = Instant::now();
        let input = WindowInput::load(&dir, &scene, window)?;
        load.push(t.elapsed());
        let t = Instant::now();
        let output = model.predict(&input)?;
        predict.push(t.elapsed());
        let t = Instant::now();
        write_prediction(&full, &output.prediction)?;
        write.push(t.elapsed());
        let t = Instant::now();
        read_prediction(&full)?;
        read.push(t.elapsed());
        let t = Instant::now();
        let threshold = confidence_threshold(&output.prediction.conf, 60.0);
        write_confident(&compact, &output.prediction, threshold)?;
        write_compact.push(t.elapsed());
        let t = Instant::now();
        read_prediction(&compact)?;
        read_compact.push(t.elapsed());
    }
    let size = |path: &std::path::Path| std::fs::metadata(path).map(|m| m.len() as f64 / 1e6);
    let sizes = (size(&full)?, size(&compact)?);
    let _ = std::fs::remove_dir_all(&dir);
    println!(
        "simulate one window: 20 images (5 cameras × 4 frames) at 518×350, case3, {} threads, {PASSES} passes after a warm-up",
        rayon::current_num_threads()
    );
    for (name, times) in [
        ("decode images", load),
        ("simulate", predict),
        ("write .npz", write),
        ("read .npz", read),
        ("write compact", write_compact),
        ("read compact", read_compact),
    ] {
        let (median, fastest) = summary(&times[1..]);
        println!(
            "  {name:<14} median {:>7.1} ms   fastest {:>7.1} ms",
            ms(median),
            ms(fastest)
        );
    }
    println!("  files: .npz {:.1} MB, compact {:.1} MB", sizes.0, sizes.1);
    Ok(())
}

fn summary(times: &[Duration]) -> (Duration, Duration) {
    let mut sorted = times.to_vec();
    sorted.sort();
    (sorted[sorted.len() / 2], sorted[0])
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}
