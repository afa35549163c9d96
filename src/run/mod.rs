//! The run folder (DESIGN.md §3.3): `run.json` (what ran, with every parameter), the window cache,
//! the alignment state, and the trajectory (TUM) and map (PLY) files.

mod alignment;
mod cache;
mod outputs;
pub mod ply;
pub mod tum;

pub use alignment::{ALIGNMENT, Alignment, LATTICE_MAX_NODES, RigCamera, WindowAlignment};
pub use cache::{
    CACHE_KEY, CacheKey, WINDOWS_DIR, WindowCache, for_each_prefetched,
    for_each_prefetched_in_steps,
};
pub use outputs::{FusedImage, RunOutputs, for_each_fused_image};

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::atomic;
use crate::error::{Error, Result};
use crate::scene::Intrinsics;
use crate::window::{ScaleKind, SimulationTruth};

/// The run's self-description file inside a run folder.
pub const RUN_MANIFEST: &str = "run.json";

/// `run.json`: what ran, so that a result can be reproduced and evaluated from the folder alone.
/// Fields after `frames` are absent from runs that did not get that far.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RunManifest {
    /// `talo <version>` that wrote the run.
    pub tool: String,
    /// The scene folder the run reconstructs (absolute).
    pub scene_dir: PathBuf,
    /// Names of the cameras used, reference camera first.
    pub cameras: Vec<String>,
    /// Scene frame indices used, in order.
    pub frames: Vec<u32>,
    /// How the frames were cut into windows (paper eq. 1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub schedule: Option<ScheduleRecord>,
    /// What made the window predictions, with every setting and seed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<ModelRecord>,
    /// One record per window, in schedule order.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub windows: Vec<WindowRecord>,
    /// Which alignment ran, with every setting, its per-window timings and control-point
    /// statistics.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub alignment: Option<AlignmentRecord>,
    /// Wall-clock time of the stages of this run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub timings: Option<Timings>,
}

/// What aligned the windows (the state itself is in `alignment.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AlignmentRecord {
    /// `talo`, `sim3` or `sl4`.
    pub method: String,
    /// The method's settings as used.
    pub settings: serde_json::Value,
    /// Per-window timings and counts, TPS refits, warnings.
    pub stats: serde_json::Value,
}

/// The window schedule's parameters (paper eq. 1); the cameras and frames are the manifest's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScheduleRecord {
    /// `L`, new frames per window (`--window-new`).
    pub window_new: usize,
    /// `O`, overlap frames per window (`--window-overlap`).
    pub window_overlap: usize,
    /// The `--frames` range asked for, e.g. `..` (all) or `10..30`.
    pub frame_range: String,
    /// Number of windows.
    pub windows: usize,
}

/// What made the window predictions.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelRecord {
    /// `simulated` (`--simulate`), `predictions` (imported with `--predictions`), or the ONNX
    /// model's kind: `vggt`, `pi3`, `mapanything` (`--model`).
    pub source: String,
    /// The units of the predictions: `metric` ones get no per-window scale estimate.
    pub scale: ScaleKind,
    /// The folder predictions were imported from (absolute), for `predictions`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub predictions_dir: Option<PathBuf>,
    /// Every setting of the model, including its seed; for `simulated` the fields of
    /// `talo::model::simulated::SimulatedSettings`.
    pub settings: serde_json::Value,
}

/// One window of the run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WindowRecord {
    /// Position `k` in the schedule.
    pub index: usize,
    /// The prediction file, relative to the run folder: `windows/w00000.npz`.
    pub file: String,
    /// Scene frame indices, the first `overlap` shared with the previous window.
    pub frames: Vec<u32>,
    /// Number of leading frames shared with the previous window.
    pub overlap: usize,
    /// Images in the window, `S`.
    pub images: usize,
    /// Network resolution of the prediction, pixels.
    pub height: usize,
    /// See [`WindowRecord::height`].
    pub width: usize,
    /// Whether this run reused the window from the cache instead of making it.
    #[serde(default)]
    pub cached: bool,
    /// Seconds spent reading the window's input (images, or the imported file) when it was made.
    pub read_s: f64,
    /// Seconds the model took on the window when it was made (0 for imports).
    pub model_s: f64,
    /// Seconds spent writing the window file.
    pub write_s: f64,
    /// The simulation's truth about the window (scale, window pose, injected errors); simulated
    /// predictions only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub truth: Option<SimulationTruth>,
    /// Each image's intrinsics as the model predicted them, in the original image's pixels
    /// (ONNX models; the prediction's `K` is in network pixels).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub intrinsics: Vec<Intrinsics>,
    /// The confidence percentile the cached file keeps the pixels at and above (the cache's
    /// compact layout, `schemas/predictions.md`): a run at a lower percentile predicts the window
    /// again. Absent where the file keeps every pixel (an import).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kept_percentile: Option<f64>,
}

/// Wall-clock seconds per stage of a run.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Timings {
    /// Reading the scene and planning the windows.
    pub schedule_s: f64,
    /// Making, importing or reusing the window predictions.
    pub predictions_s: f64,
    /// Aligning the windows (including every TPS refit), and deforming and writing each window's
    /// points into the map as soon as it is final. Where each window is made as the alignment
    /// reaches it (`--follow`, `--drop-windows`), the alignment's time beyond `predictions_s`.
    #[serde(default)]
    pub align_s: f64,
    /// Writing the trajectories, and the map's header with its count (its vertices are written
    /// during the alignment).
    #[serde(default)]
    pub outputs_s: f64,
    /// The whole run.
    pub total_s: f64,
}

impl RunManifest {
    pub fn read(run_dir: &Path) -> Result<RunManifest> {
        let path = run_dir.join(RUN_MANIFEST);
        let text = std::fs::read_to_string(&path)
            .map_err(|e| Error::input(&path, format!("cannot read the run manifest: {e}")))?;
        serde_json::from_str(&text)
            .map_err(|e| Error::input(&path, format!("not a talo run manifest: {e}")))
    }

    pub fn write(&self, run_dir: &Path) -> Result<()> {
        let json = serde_json::to_vec_pretty(self)
            .map_err(|e| Error::Failed(format!("cannot serialise run.json: {e}")))?;
        atomic::write_bytes(&run_dir.join(RUN_MANIFEST), &json)
    }
}
