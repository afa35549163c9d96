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
    /// Reads `SCENE_DIR/scene.json`, checking its structure only (not its paths or files): the
    /// commands read a scene with [`validate_scene`], which refuses paths outside the folder.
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

/// Why `path`, a path a file gives (a scene's image, a dataset's `filename`), is not a plain
/// relative path that stays inside the folder it is relative to: absolute, or with a `..` (or a
/// Windows drive prefix). `None` if it is one. Nothing is looked up on disk.
pub fn escapes_folder(path: &str) -> Option<&'static str> {
    use std::path::Component;
    if path.is_empty() {
        return Some("is empty");
    }
    for component in Path::new(path).components() {
        match component {
            Component::Normal(_) | Component::CurDir => {}
            Component::ParentDir => return Some("has a `..` component"),
            Component::RootDir | Component::Prefix(_) => return Some("is an absolute path"),
        }
    }
    None
}

/// Why `name` cannot be a camera name, which is also a folder name (`images/<name>/`) and a file
/// name (`cameras/<name>.tum`): empty, `.`, `..`, or with a path separator. `None` if it can.
pub fn bad_camera_name(name: &str) -> Option<&'static str> {
    match name {
        "" => Some("is empty"),
        "." | ".." => Some("names a folder (`.` or `..`)"),
        _ if name.contains(['/', '\\', '\0']) => Some("contains a path separator"),
        _ => None,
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

/// Reads a ground-truth depth map (see [`CameraSample::depth`]): z-depth in metres, row by row,
/// `camera.height × camera.width` values, 0 where nothing was hit.
pub fn read_depth_map(path: &Path, camera: &Camera) -> Result<Vec<f32>> {
    let bytes = std::fs::read(path)
        .map_err(|e| Error::input(path, format!("cannot read the depth map: {e}")))?;
    let npy = npyz::NpyFile::new(&bytes[..])
        .map_err(|e| Error::input(path, format!("not a .npy depth map: {e}")))?;
    let expected = [camera.height as u64, camera.width as u64];
    if npy.shape() != expected || npy.order() != npyz::Order::C {
        return Err(Error::input(
            path,
            format!(
                "depth map of shape {:?} (expected f32 {expected:?} in C order)",
                npy.shape()
            ),
        ));
    }
    npy.into_vec::<f32>()
        .map_err(|e| Error::input(path, format!("depth map: {e} (expected f32 values)")))
}

/// See [`image_path`].
pub fn lidar_path(frame: u32) -> String {
    format!("lidar/{frame:06}.bin")
}
