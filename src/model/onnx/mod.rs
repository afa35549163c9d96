//! The foundation models through ONNX Runtime (DESIGN.md §8, `shared/notes/models.md`): VGGT, π³
//! and MapAnything exports run window by window. [`preprocess`] reproduces each model's own image
//! loader, [`adapter`] holds each model's input and output contract and turns its outputs into a
//! window prediction, [`sky`] masks the sky with a segmentation model, and the runner (cargo
//! feature `onnx`) loads the ONNX Runtime library, builds the sessions and checks them against the
//! contract before any window runs. The preprocessing and decoding are plain Rust, tested without
//! the library.

pub mod adapter;
pub mod preprocess;
#[cfg(feature = "onnx")]
mod runner;
pub mod sky;

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

#[cfg(feature = "onnx")]
pub use runner::{OnnxModel, find_library};

/// Which model an export is: its contract, preprocessing and decoding.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum ModelKind {
    /// VGGT (the public `akretz/VGGT-1B-onnx` export's names): normalised scale.
    Vggt,
    /// π³ (Pi3), or π³X with its `metric` output: up to scale (π³X metric).
    Pi3,
    /// MapAnything: metric.
    #[value(name = "mapanything")]
    #[serde(rename = "mapanything")]
    MapAnything,
}

impl ModelKind {
    /// The name used on the command line and in `run.json`.
    pub fn name(self) -> &'static str {
        match self {
            ModelKind::Vggt => "vggt",
            ModelKind::Pi3 => "pi3",
            ModelKind::MapAnything => "mapanything",
        }
    }
}

/// VGGT's preprocessing mode (its loader's `mode`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum ImageMode {
    /// 518 wide, the height kept in proportion (a multiple of 14), centre-cropped to 518.
    Crop,
    /// The long side 518, padded with white to 518×518 (exports with a fixed 518×518 input).
    Pad,
}

/// Where ONNX Runtime runs the model.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Device {
    /// The CPU execution provider.
    #[default]
    Cpu,
    /// NVIDIA CUDA (needs an ONNX Runtime library built with it, e.g. `onnxruntime-gpu`).
    Cuda,
    /// NVIDIA TensorRT (likewise).
    Tensorrt,
}

/// Everything `talo reconstruct --model` is told about the model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OnnxSettings {
    /// The `.onnx` file (its external data, if any, beside it).
    pub model: PathBuf,
    /// Which model it is.
    pub kind: ModelKind,
    /// VGGT's crop or pad mode; `None` = pad if the export takes a fixed 518×518 input, else crop.
    pub image_mode: Option<ImageMode>,
    /// π³'s pixel budget.
    pub pixel_limit: usize,
    /// The export normalises its input itself (MapAnything exports that fold the ImageNet
    /// normalisation in): talo feeds RGB in [0, 1].
    pub input_normalized: bool,
    /// Declares the predictions metric whatever the kind.
    pub metric: bool,
    /// A sky-segmentation model whose sky pixels get confidence 0.
    pub sky_model: Option<PathBuf>,
    /// Where sky masks are cached (the run folder's `sky/`), set by the pipeline.
    #[serde(skip)]
    pub sky_cache: Option<PathBuf>,
    /// The ONNX Runtime library (`--ort-lib`); `None` = `ORT_DYLIB_PATH`, else the `onnxruntime`
    /// Python package's.
    #[serde(skip)]
    pub library: Option<PathBuf>,
    /// Intra-op threads; 0 = ONNX Runtime's default (one per core).
    #[serde(skip)]
    pub threads: usize,
    /// Execution provider.
    #[serde(skip)]
    pub device: Device,
}

impl OnnxSettings {
    /// The settings of a model file of `kind`, with every default.
    pub fn new(model: PathBuf, kind: ModelKind) -> Self {
        OnnxSettings {
            model,
            kind,
            image_mode: None,
            pixel_limit: preprocess::DEFAULT_PIXEL_LIMIT,
            input_normalized: false,
            metric: false,
            sky_model: None,
            sky_cache: None,
            library: None,
            threads: 0,
            device: Device::Cpu,
        }
    }
}
