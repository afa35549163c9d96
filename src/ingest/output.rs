//! The scene folder an ingest writes: a temporary sibling folder that becomes the scene folder in
//! one rename once the manifest is written and the whole folder validates. Dropped without
//! [`SceneOutput::finish`] (an error, a panic), the temporary folder is removed, so no partial scene
//! folder is ever left behind.

use std::fs;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::scene::{self, MANIFEST, Scene, Source};

/// A scene folder being written. Files go under [`SceneOutput::dir`], the temporary folder;
/// [`SceneOutput::finish`] writes the manifest, validates and renames it into place.
#[derive(Debug)]
pub struct SceneOutput {
    scene_dir: PathBuf,
    staging_dir: PathBuf,
    finished: bool,
}

impl SceneOutput {
    /// Starts writing the scene folder `scene_dir`. It may not exist yet, be empty, or be an
    /// earlier scene folder (holding a `scene.json`), which is replaced only when the new one is
    /// complete; any other existing path is refused, so an ingest never deletes unrelated files.
    pub fn create(scene_dir: &Path) -> Result<Self> {
        check_replaceable(scene_dir)?;
        let name = scene_dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .ok_or_else(|| {
                Error::input(
                    scene_dir,
                    "not a folder name (expected a scene folder path)",
                )
            })?;
        let parent = parent_of(scene_dir);
        fs::create_dir_all(parent).map_err(|e| Error::io(parent, "cannot create folder", &e))?;
        crate::atomic::remove_stale_temporaries(parent);
        let staging_dir = parent.join(format!(".{name}.partial{}", std::process::id()));
        if staging_dir.exists() {
            fs::remove_dir_all(&staging_dir).map_err(|e| {
                Error::input(
                    &staging_dir,
                    format!("cannot remove a stale partial folder: {e}"),
                )
            })?;
        }
        fs::create_dir(&staging_dir)
            .map_err(|e| Error::io(&staging_dir, "cannot create folder", &e))?;
        Ok(Self {
            scene_dir: scene_dir.to_path_buf(),
            staging_dir,
            finished: false,
        })
    }

    /// The folder files are written into until [`SceneOutput::finish`].
    pub fn dir(&self) -> &Path {
        &self.staging_dir
    }

    /// The scene folder this becomes.
    pub fn scene_dir(&self) -> &Path {
        &self.scene_dir
    }

    /// Writes `bytes` to the scene-relative path `relative` (an image as it is), creating folders.
    /// Plain writes suffice: the folder as a whole only appears at [`SceneOutput::finish`].
    pub fn write_bytes(&self, relative: &str, bytes: &[u8]) -> Result<()> {
        let path = self.inside(relative)?;
        if let Some(parent) = path.parent() {
            fs::create_dir_all(parent)
                .map_err(|e| Error::io(parent, "cannot create folder", &e))?;
        }
        fs::write(&path, bytes).map_err(|e| Error::io(&path, "cannot write", &e))
    }

    /// Writes a LiDAR sweep of f32 records to the scene-relative path `relative`.
    pub fn write_lidar(&self, relative: &str, records: &[f32]) -> Result<()> {
        scene::write_lidar(&self.inside(relative)?, records)
    }

    /// The path of the scene-relative `relative` in the folder being written, refused if it would
    /// leave it (a camera name from the input such as `..`).
    fn inside(&self, relative: &str) -> Result<PathBuf> {
        match scene::escapes_folder(relative) {
            None => Ok(self.staging_dir.join(relative)),
            Some(why) => Err(Error::input(
                &self.scene_dir,
                format!(
                    "the scene file {relative:?} {why} (expected a path inside the scene folder; check the camera names of the input)"
                ),
            )),
        }
    }

    /// Writes the manifest, validates the folder ([`scene::validate_scene`]) and renames it to the
    /// scene folder, replacing an earlier scene there.
    pub fn finish(mut self, scene: &Scene) -> Result<()> {
        scene.write(&self.staging_dir)?;
        scene::validate_scene(&self.staging_dir)?;
        check_replaceable(&self.scene_dir)?;
        let parent = parent_of(&self.scene_dir);
        let old = self.scene_dir.exists().then(|| {
            let name = self.staging_dir.file_name().unwrap_or_default();
            parent.join(format!("{}.old", name.to_string_lossy()))
        });
        if let Some(old) = &old {
            fs::rename(&self.scene_dir, old).map_err(|e| {
                Error::input(
                    &self.scene_dir,
                    format!("cannot move the earlier scene aside: {e}"),
                )
            })?;
        }
        if let Err(e) = fs::rename(&self.staging_dir, &self.scene_dir) {
            if let Some(old) = &old {
                let _ = fs::rename(old, &self.scene_dir);
            }
            return Err(Error::input(
                &self.scene_dir,
                format!("cannot move the new scene into place: {e}"),
            ));
        }
        self.finished = true;
        if let Some(old) = &old {
            let _ = fs::remove_dir_all(old);
        }
        Ok(())
    }
}

impl Drop for SceneOutput {
    fn drop(&mut self) {
        if !self.finished {
            let _ = fs::remove_dir_all(&self.staging_dir);
        }
    }
}

/// The `source` of a manifest written by this build of talo.
pub(crate) fn source(dataset: &str, id: &str, parameters: serde_json::Value) -> Source {
    Source {
        dataset: dataset.to_string(),
        id: id.to_string(),
        tool: format!("talo {}", env!("CARGO_PKG_VERSION")),
        parameters: Some(parameters),
    }
}

fn parent_of(path: &Path) -> &Path {
    path.parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
}

fn check_replaceable(scene_dir: &Path) -> Result<()> {
    let Ok(meta) = fs::symlink_metadata(scene_dir) else {
        return Ok(());
    };
    if !meta.is_dir() {
        return Err(Error::input(
            scene_dir,
            "exists and is not a folder (expected a new folder or an earlier scene folder)",
        ));
    }
    let empty = fs::read_dir(scene_dir)
        .map_err(|e| Error::input(scene_dir, format!("cannot read folder: {e}")))?
        .next()
        .is_none();
    if empty || scene_dir.join(MANIFEST).is_file() {
        Ok(())
    } else {
        Err(Error::input(
            scene_dir,
            format!(
                "is a non-empty folder without a {MANIFEST} (expected a new folder, an empty one, or an earlier scene folder to replace)"
            ),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("talo-output-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn dropped_output_leaves_nothing_behind() {
        let dir = scratch("dropped");
        let output = SceneOutput::create(&dir.join("scene")).unwrap();
        output.write_bytes("images/A/000000.jpg", b"x").unwrap();
        drop(output);
        assert_eq!(fs::read_dir(&dir).unwrap().count(), 0);
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn refuses_a_non_empty_folder_that_is_not_a_scene() {
        let dir = scratch("refuse");
        fs::write(dir.join("notes.txt"), "keep me").unwrap();
        let error = SceneOutput::create(&dir).unwrap_err();
        assert!(
            error.to_string().contains("without a scene.json"),
            "{error}"
        );
        assert!(dir.join("notes.txt").exists());
        fs::remove_dir_all(&dir).unwrap();
    }
}
