//! `talo demo`: the main job on the embedded default, a synthetic waymo5 street scene. It
//! synthesises the scene and validates it.

use std::path::{Path, PathBuf};

use indicatif::ProgressBar;

use crate::error::Result;
use crate::scene::validate_scene;
use crate::synth::{SynthOptions, synthesize};

/// Where the demo put its outputs.
#[derive(Debug)]
pub struct DemoOutputs {
    pub scene_dir: PathBuf,
    pub cameras: usize,
    pub frames: usize,
}

/// Runs the demo into `out_dir`; `progress` follows the synthesis.
pub fn run(out_dir: &Path, progress: &ProgressBar) -> Result<DemoOutputs> {
    let scene_dir = out_dir.join("scene");
    synthesize(&SynthOptions::default(), &scene_dir, progress)?;
    let scene = validate_scene(&scene_dir)?;
    Ok(DemoOutputs {
        scene_dir,
        cameras: scene.cameras.len(),
        frames: scene.frames.len(),
    })
}
