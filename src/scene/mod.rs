//! The scene folder: the common multi-camera frame schema every source is ingested into
//! (DESIGN.md §3.1), defined once in `schemas/scene.schema.json` and mirrored by the types here.
//! Owns reading, atomic writing and validation of a scene folder, and the LiDAR record files.
//!
//! ```text
//! SCENE_DIR/scene.json                      the manifest (`Scene`)
//! SCENE_DIR/images/<camera>/<frame:06>.png  images (or .jpg)
//! SCENE_DIR/depth/<camera>/<frame:06>.npy   synthetic scenes only: ground-truth z-depth, f32 [H, W]
//! SCENE_DIR/lidar/<frame:06>.bin            optional LiDAR sweeps, little-endian f32 records
//! ```

mod lidar;
mod types;
mod validate;

pub use lidar::{read_lidar, write_lidar};
pub use types::*;
pub use validate::{SCENE_SCHEMA, validate_scene};

use std::path::Path;

use crate::atomic;
use crate::error::{Error, Result};

/// The largest image side talo makes (`ingest video --resize`, `synth`), pixels: above 8K video
/// (7680 × 4320) and every camera of the supported datasets, and a frame of at most 8192² RGB
/// pixels (200 MB) once decoded.
pub const MAX_IMAGE_SIDE: u32 = 8192;

/// The manifest's file name inside a scene folder.
pub const MANIFEST: &str = "scene.json";

impl Scene {
    /// Reads `SCENE_DIR/scene.json`, checking its structure (not its files: see [`validate_scene`]).
    pub fn read(scene_dir: &Path) -> Result<Scene> {
        let path = scene_dir.join(MANIFEST);
        let text = std::fs::read_to_string(&path)
            .map_err(|e| Error::input(&path, format!("cannot read the scene manifest: {e}")))?;
        serde_json::from_str(&text)
            .map_err(|e| Error::input(&path, format!("not a talo scene manifest: {e}")))
    }

    /// Writes `SCENE_DIR/scene.json` atomically.
    pub fn write(&self, scene_dir: &Path) -> Result<()> {
        let json = serde_json::to_vec_pretty(self)
            .map_err(|e| Error::Failed(format!("cannot serialise the manifest: {e}")))?;
        atomic::write_bytes(&scene_dir.join(MANIFEST), &json)
    }

    /// The camera called `name`.
    pub fn camera(&self, name: &str) -> Option<&Camera> {
        self.cameras.iter().find(|c| c.name == name)
    }
}

/// The relative path of an image, a depth map or a LiDAR sweep inside a scene folder.
pub fn image_path(camera: &str, frame: u32, extension: &str) -> String {
    format!("images/{camera}/{frame:06}.{extension}")
}

/// See [`image_path`].
pub fn depth_path(camera: &str, frame: u32) -> String {
    format!("depth/{camera}/{frame:06}.npy")
}

/// See [`image_path`].
pub fn lidar_path(frame: u32) -> String {
    format!("lidar/{frame:06}.bin")
}
