//! The run folder (DESIGN.md §3.3): `run.json` (what ran, with every parameter), the window cache,
//! the alignment state, and the trajectory (TUM) and map (PLY) files.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::atomic;
use crate::error::{Error, Result};

/// The run's self-description file inside a run folder.
pub const RUN_MANIFEST: &str = "run.json";

/// `run.json`: what ran, so that a result can be reproduced and evaluated from the folder alone.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunManifest {
    /// `talo <version>` that wrote the run.
    pub tool: String,
    /// The scene folder the run reconstructs (absolute).
    pub scene_dir: PathBuf,
    /// Names of the cameras used, reference camera first.
    pub cameras: Vec<String>,
    /// Scene frame indices used, in order.
    pub frames: Vec<u32>,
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
