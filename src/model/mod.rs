//! Models: the [`WindowModel`] trait a 3D foundation model implements to predict one window
//! (paper §3.1, `M(S_k) = (K, T, P)`), the input it is given (the window's images and their scene
//! metadata), and the implementations: [`simulated`], the simulated foundation model of DESIGN.md
//! §6, and [`onnx`], the foundation models of DESIGN.md §8 through ONNX Runtime. Depends on
//! `scene` and `window` only.

pub mod onnx;
pub mod simulated;

use std::path::{Path, PathBuf};
use std::str::FromStr;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::geom::Rigid3;
use crate::scene::{Camera, CameraSample, Frame, Intrinsics, Scene};
use crate::window::{ImageId, ScaleKind, SimulationTruth, Window, WindowPrediction};

/// A model that predicts one window at a time.
pub trait WindowModel: Sync {
    /// Short name recorded in `run.json`, e.g. `simulated`.
    fn name(&self) -> &'static str;
    /// The units of the predictions (metric ones get no per-window scale estimate).
    fn scale_kind(&self) -> ScaleKind;
    /// Every setting that changes the predictions, recorded in `run.json` and compared against a
    /// run folder's cache before it is reused.
    fn settings(&self) -> serde_json::Value;
    /// Predicts the window: intrinsics, poses in the window frame (the first reference image is
    /// the identity) and pointmaps, for `input.window.images` in their order.
    fn predict(&self, input: &WindowInput) -> Result<ModelOutput>;
}

/// What a model returns for a window.
#[derive(Clone, Debug)]
pub struct ModelOutput {
    /// The window's intrinsics, poses, pointmaps and confidences.
    pub prediction: WindowPrediction,
    /// What a simulated model knows about its prediction; `None` for real models.
    pub truth: Option<SimulationTruth>,
    /// Each image's predicted intrinsics in the original image's pixels (undoing the resize, crop
    /// and padding); empty unless the model predicts intrinsics of its own.
    pub intrinsics: Vec<Intrinsics>,
}

/// An RGB image, 8 bits per channel, rows top to bottom.
#[derive(Clone, Debug, PartialEq)]
pub struct RgbImage {
    /// Size in pixels.
    pub width: u32,
    /// See [`RgbImage::width`].
    pub height: u32,
    /// `[height, width, 3]` flattened.
    pub data: Vec<u8>,
}

/// The input of one model pass: the window, its images in the window's order, and the scene they
/// come from (cameras, poses, ground truth where a synthetic scene has it).
pub struct WindowInput<'a> {
    /// The scene's manifest.
    pub scene: &'a Scene,
    /// The scene folder, which the manifest's paths are relative to.
    pub scene_dir: &'a Path,
    /// The window to predict.
    pub window: &'a Window,
    /// One image per entry of `window.images`, at the camera's full resolution.
    pub images: Vec<RgbImage>,
}

impl<'a> WindowInput<'a> {
    /// Decodes the window's images from the scene folder (in parallel).
    pub fn load(scene_dir: &'a Path, scene: &'a Scene, window: &'a Window) -> Result<Self> {
        let images = window
            .images
            .par_iter()
            .map(|&id| {
                let (_, sample, camera) = scene_image(scene, scene_dir, id)?;
                read_rgb(&scene_dir.join(&sample.image), camera)
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(WindowInput {
            scene,
            scene_dir,
            window,
            images,
        })
    }
}

/// The frame, sample and camera of one image of a scene; an input error naming the manifest if
/// the scene has no such image.
pub fn scene_image<'s>(
    scene: &'s Scene,
    scene_dir: &Path,
    id: ImageId,
) -> Result<(&'s Frame, &'s CameraSample, &'s Camera)> {
    let manifest = scene_dir.join(crate::scene::MANIFEST);
    let camera = scene.cameras.get(id.camera as usize).ok_or_else(|| {
        Error::input(
            &manifest,
            format!(
                "no camera {} (the scene has {})",
                id.camera,
                scene.cameras.len()
            ),
        )
    })?;
    let frame = scene
        .frames
        .iter()
        .find(|f| f.index == id.frame)
        .ok_or_else(|| Error::input(&manifest, format!("no frame {}", id.frame)))?;
    let sample = frame
        .samples
        .iter()
        .find(|s| s.camera == camera.name)
        .ok_or_else(|| {
            Error::input(
                &manifest,
                format!("frame {}: no sample of camera {:?}", id.frame, camera.name),
            )
        })?;
    Ok((frame, sample, camera))
}

/// Ground-truth pose of an image's camera in the scene's world frame (OpenCV axes, metres).
pub fn T_world_from_camera(frame: &Frame, sample: &CameraSample, camera: &Camera) -> Rigid3 {
    frame.T_world_from_ego_at(sample) * camera.T_ego_from_camera()
}

fn read_rgb(path: &Path, camera: &Camera) -> Result<RgbImage> {
    let image = image::ImageReader::open(path)
        .and_then(|r| r.with_guessed_format())
        .map_err(|e| Error::input(path, format!("cannot open the image: {e}")))?
        .decode()
        .map_err(|e| {
            Error::input(
                path,
                format!("cannot decode the image: {e} (expected JPEG or PNG)"),
            )
        })?
        .to_rgb8();
    if (image.width(), image.height()) != (camera.width, camera.height) {
        return Err(Error::input(
            path,
            format!(
                "image is {}×{} (expected {}×{} as camera {:?} declares)",
                image.width(),
                image.height(),
                camera.width,
                camera.height,
                camera.name
            ),
        ));
    }
    Ok(RgbImage {
        width: image.width(),
        height: image.height(),
        data: image.into_raw(),
    })
}

/// The network resolution a model runs at: `auto` (VGGT's: 518 pixels wide, the height keeping the
/// reference camera's aspect ratio, rounded to a multiple of 14) or `WxH` pixels.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(into = "String", try_from = "String")]
pub enum NetworkSize {
    #[default]
    Auto,
    Fixed {
        width: usize,
        height: usize,
    },
}

/// VGGT's network width, pixels.
pub const AUTO_NETWORK_WIDTH: usize = 518;
/// The largest side of a network resolution, pixels: eight times VGGT's width (a window's arrays
/// grow with its square).
pub const MAX_NETWORK_SIDE: usize = 4096;
/// The network's patch size: `auto` heights are multiples of it.
pub const PATCH_PX: usize = 14;

impl NetworkSize {
    /// `(width, height)` for images of `image_width × image_height` pixels.
    pub fn resolve(&self, image_width: u32, image_height: u32) -> (usize, usize) {
        match *self {
            NetworkSize::Fixed { width, height } => (width, height),
            NetworkSize::Auto => {
                let height = AUTO_NETWORK_WIDTH as f64 * image_height as f64 / image_width as f64;
                let patches = ((height / PATCH_PX as f64).round() as usize).max(1);
                (AUTO_NETWORK_WIDTH, patches * PATCH_PX)
            }
        }
    }
}

impl FromStr for NetworkSize {
    type Err = String;

    fn from_str(text: &str) -> std::result::Result<Self, String> {
        if text == "auto" {
            return Ok(NetworkSize::Auto);
        }
        let expected = || {
            format!(
                "{text:?} is not a network size (expected auto or WxH, e.g. 518x350, each side from 1 to {MAX_NETWORK_SIDE})"
            )
        };
        let (w, h) = text.split_once(['x', '×']).ok_or_else(expected)?;
        let (width, height): (usize, usize) = (
            w.parse().map_err(|_| expected())?,
            h.parse().map_err(|_| expected())?,
        );
        if !(1..=MAX_NETWORK_SIDE).contains(&width) || !(1..=MAX_NETWORK_SIDE).contains(&height) {
            return Err(expected());
        }
        Ok(NetworkSize::Fixed { width, height })
    }
}

impl From<NetworkSize> for String {
    fn from(size: NetworkSize) -> String {
        size.to_string()
    }
}

impl TryFrom<String> for NetworkSize {
    type Error = String;
    fn try_from(text: String) -> std::result::Result<Self, String> {
        text.parse()
    }
}

impl std::fmt::Display for NetworkSize {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            NetworkSize::Auto => write!(f, "auto"),
            NetworkSize::Fixed { width, height } => write!(f, "{width}x{height}"),
        }
    }
}

/// Where a scene's depth map for an image lives, if the scene has one.
pub fn depth_map_path(scene_dir: &Path, sample: &CameraSample) -> Option<PathBuf> {
    sample.depth.as_ref().map(|d| scene_dir.join(d))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn network_sizes_parse_and_resolve() {
        assert_eq!("auto".parse::<NetworkSize>().unwrap(), NetworkSize::Auto);
        assert_eq!(
            "518x350".parse::<NetworkSize>().unwrap(),
            NetworkSize::Fixed {
                width: 518,
                height: 350
            }
        );
        assert!("518".parse::<NetworkSize>().is_err());
        assert!("0x3".parse::<NetworkSize>().is_err());
        // Waymo's 1920×1280 front camera gives VGGT's 518×350 (345.3 → 25 patches).
        assert_eq!(NetworkSize::Auto.resolve(1920, 1280), (518, 350));
        assert_eq!(NetworkSize::Auto.resolve(320, 192), (518, 308));
        assert_eq!(
            "64x48".parse::<NetworkSize>().unwrap().resolve(320, 192),
            (64, 48)
        );
        assert_eq!(
            NetworkSize::Fixed {
                width: 64,
                height: 48
            }
            .to_string(),
            "64x48"
        );
    }
}
