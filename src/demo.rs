//! `talo demo`: the main job on the embedded default. It synthesises a five-camera street scene
//! with ground truth, reconstructs it with the simulated foundation model (case 3, the realistic
//! non-linear distortions) and TALO, writes the trajectory and the fused map, and evaluates them
//! against the scene's poses and LiDAR.

use std::path::{Path, PathBuf};

use indicatif::ProgressBar;

use crate::align::TaloConfig;
use crate::error::Result;
use crate::eval::{EvalOptions, Report, evaluate_run, write_metrics};
use crate::model::NetworkSize;
use crate::model::simulated::{Case, SimulatedSettings};
use crate::reconstruct::{self, AlignMethod, PredictionSource, ReconstructOptions};
use crate::scene::validate_scene;
use crate::synth::{SynthOptions, synthesize};
use crate::window::ScheduleOptions;

/// The demo's scene: 20 frames (10 s at 2 Hz) of the waymo5 rig.
const DEMO_FRAMES: u32 = 20;
/// The simulated network resolution (multiples of 14, the reference camera's aspect ratio).
const DEMO_NETWORK: NetworkSize = NetworkSize::Fixed {
    width: 280,
    height: 168,
};

/// Where the demo put its outputs, and the evaluation.
#[derive(Debug)]
pub struct DemoOutputs {
    pub scene_dir: PathBuf,
    pub run_dir: PathBuf,
    pub report: Report,
}

/// Runs the demo into `out_dir` (`scene/` and `run/`); `progress` follows each stage.
pub fn run(out_dir: &Path, progress: &ProgressBar) -> Result<DemoOutputs> {
    let scene_dir = out_dir.join("scene");
    synthesize(
        &SynthOptions {
            frames: DEMO_FRAMES,
            ..SynthOptions::default()
        },
        &scene_dir,
        progress,
    )?;
    validate_scene(&scene_dir)?;
    let run_dir = out_dir.join("run");
    let options = ReconstructOptions {
        scene_dir: scene_dir.clone(),
        run_dir: run_dir.clone(),
        source: PredictionSource::Simulate(SimulatedSettings {
            network: DEMO_NETWORK,
            ..SimulatedSettings::for_case(Case::Case3)
        }),
        schedule: ScheduleOptions::default(),
        align: AlignMethod::Talo(TaloConfig::default()),
        stream: false,
        follow: None,
        drop_windows: false,
    };
    progress.reset();
    reconstruct::run(&options, progress)?;
    let report = evaluate_run(&run_dir, &EvalOptions::default(), progress)?;
    write_metrics(&run_dir, &report)?;
    Ok(DemoOutputs {
        scene_dir,
        run_dir,
        report,
    })
}
