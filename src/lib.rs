//! talo: globally consistent online 3D reconstruction from multi-camera driving recordings.
//!
//! The library follows the data flow of DESIGN.md §4: `geom` (maths, depends on nothing of ours),
//! `scene` (the common multi-camera frame schema), `window` (window schedule and
//! predictions), `run` (the run folder), `synth` (synthetic scenes with ground truth),
//! `eval` (metrics against ground truth), `export` (a run folder into TUM, KITTI, PLY, LAS, COLMAP, nerfstudio), `ingest` (datasets and recordings into scene folders), `model` (the window models: simulated, later ONNX),
//! `reconstruct` (schedule → predictions → alignment → run folder), `demo` (the main job on the embedded default). The binary parses arguments and calls one
//! function here per subcommand; nothing here prints.
// Transforms are named by their frames, `T_world_from_camera`, as in the paper and DESIGN.md §3.
#![allow(non_snake_case)]
// `!(x > 0.0)` is how a value check refuses NaN along with the values out of range.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod align;
pub mod atomic;
pub mod demo;
pub mod error;
pub mod eval;
pub mod export;
pub mod geom;
pub mod ingest;
pub mod model;
pub mod reconstruct;
pub mod run;
pub mod scene;
pub mod synth;
pub mod window;

pub use error::{Error, Result};
