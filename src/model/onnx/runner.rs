//! The ONNX Runtime runner: finds and loads the library (`--ort-lib`, else `ORT_DYLIB_PATH`, else
//! the `onnxruntime` Python package's `capi/` folder) with `ort::init_from`, so a missing or too
//! old library is an input error rather than a panic; builds one session per run from the model
//! file (so external data beside it is found), checks its inputs and outputs against the kind's
//! contract before any window runs, and runs the windows.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Mutex;

use ort::environment::Environment;
use ort::ep::{self, ExecutionProvider as _};
use ort::session::Session;
use ort::session::builder::GraphOptimizationLevel;
use ort::value::{Outlet, TensorElementType, TensorRef, ValueType};

use super::adapter::{self, Dim, Layout, Tensor, TensorSpec};
use super::preprocess::{Prepared, Preprocess};
use super::sky::{self, SKY_INPUT_PX};
use super::{Device, ImageMode, ModelKind, OnnxSettings};
use crate::error::{Error, Result};
use crate::model::{ModelOutput, RgbImage, WindowInput, WindowModel, scene_image};
use crate::scene::Intrinsics;
use crate::window::{ScaleKind, WindowPrediction};
use image::GrayImage;

/// The ONNX Runtime library to load, and where it was found (for messages).
fn locate(explicit: Option<&Path>) -> Result<(PathBuf, &'static str)> {
    if let Some(path) = explicit {
        return Ok((path.to_path_buf(), "--ort-lib"));
    }
    if let Some(path) = std::env::var_os("ORT_DYLIB_PATH").filter(|p| !p.is_empty()) {
        return Ok((PathBuf::from(path), "ORT_DYLIB_PATH"));
    }
    let searched = "no ONNX Runtime library: --ort-lib is not given, ORT_DYLIB_PATH is not set, and python3 finds no `onnxruntime` package with a capi/libonnxruntime library (expected one of them; `pip install onnxruntime` provides it)";
    let folder = python_package_dir().ok_or_else(|| Error::Input(searched.into()))?;
    let capi = folder.join("capi");
    let library = std::fs::read_dir(&capi)
        .ok()
        .into_iter()
        .flatten()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            let name = p.file_name().map(|n| n.to_string_lossy().into_owned());
            name.is_some_and(|n| {
                n.starts_with("libonnxruntime.so")
                    || n.starts_with("libonnxruntime.") && n.ends_with(".dylib")
                    || n == "onnxruntime.dll"
            })
        })
        .min();
    library
        .map(|path| (path, "the onnxruntime Python package"))
        .ok_or_else(|| {
            Error::Input(format!(
                "{searched}; {} has no libonnxruntime library",
                capi.display()
            ))
        })
}

/// The folder of the `onnxruntime` Python package, if `python3` (or `python`) finds one.
fn python_package_dir() -> Option<PathBuf> {
    let script = "import importlib.util as u; s = u.find_spec('onnxruntime'); print(s.submodule_search_locations[0] if s and s.submodule_search_locations else '')";
    ["python3", "python"].iter().find_map(|python| {
        let output = Command::new(python).args(["-c", script]).output().ok()?;
        let text = String::from_utf8(output.stdout).ok()?;
        let folder = PathBuf::from(text.trim());
        (output.status.success() && folder.is_dir()).then_some(folder)
    })
}

/// Finds the ONNX Runtime library (`--ort-lib`, `ORT_DYLIB_PATH`, the Python package) and loads
/// it; an input error naming what was searched, or why the library found cannot be used.
pub fn find_library(explicit: Option<&Path>) -> Result<PathBuf> {
    let (path, source) = locate(explicit)?;
    if !path.is_file() {
        return Err(Error::input(
            &path,
            format!("no such file (the ONNX Runtime library given by {source})"),
        ));
    }
    ort::init_from(&path).map_err(|e| {
        Error::input(
            &path,
            format!(
                "cannot load ONNX Runtime (given by {source}): {e} (expected libonnxruntime 1.{} or newer)",
                ort::MINOR_VERSION
            ),
        )
    })?;
    Ok(path)
}

/// A foundation model's export run through ONNX Runtime.
pub struct OnnxModel {
    settings: OnnxSettings,
    session: Mutex<Session>,
    /// The image input's name and its declared dimensions (negative = dynamic).
    input: (String, Vec<i64>),
    sky: Option<SkyModel>,
    preprocess: Preprocess,
    scale: ScaleKind,
    model_bytes: u64,
}

fn ort_error(path: &Path, what: &str) -> impl Fn(ort::Error) -> Error {
    move |e| Error::input(path, format!("{what}: {e}"))
}

/// The process's ONNX Runtime environment: ONNX Runtime allows one per process, ever, so it is made
/// once and kept.
fn environment() -> ort::Result<Environment> {
    static ENVIRONMENT: Mutex<Option<Environment>> = Mutex::new(None);
    let mut environment = ENVIRONMENT.lock().unwrap_or_else(|e| e.into_inner());
    if environment.is_none() {
        *environment = Some(ort::init().with_name("talo").build()?);
    }
    Ok(environment.clone().expect("made above"))
}

/// A session of `path` on `device` with `threads` intra-op threads.
fn session(path: &Path, device: Device, threads: usize, library: &Path) -> Result<Session> {
    if !path.is_file() {
        return Err(Error::input(
            path,
            "no such model file (expected an .onnx file)",
        ));
    }
    let fail = ort_error(path, "cannot load the model");
    let environment = environment().map_err(&fail)?;
    let mut builder = Session::builder(&environment)
        .map_err(&fail)?
        .with_optimization_level(GraphOptimizationLevel::Level3)
        .map_err(|e| fail(e.into()))?;
    if threads > 0 {
        builder = builder
            .with_intra_threads(threads)
            .map_err(|e| fail(e.into()))?;
    }
    let provider = match device {
        Device::Cpu => None,
        Device::Cuda => Some((
            ep::CUDA::is_available(),
            ep::CUDA::default().build(),
            "cuda",
        )),
        Device::Tensorrt => Some((
            ep::TensorRT::is_available(),
            ep::TensorRT::default().build(),
            "tensorrt",
        )),
    };
    if let Some((available, dispatch, name)) = provider {
        if !available.unwrap_or(false) {
            return Err(Error::input(
                library,
                format!(
                    "--ep {name}: this ONNX Runtime library has no {name} execution provider (the onnxruntime pip package is CPU only; onnxruntime-gpu has CUDA and TensorRT)"
                ),
            ));
        }
        builder = builder
            .with_execution_providers([dispatch.error_on_failure()])
            .map_err(|e| fail(e.into()))?;
    }
    builder.commit_from_file(path).map_err(fail)
}

/// `name [dims] dtype` of an input or output, as the model declares it (`?` for a dynamic size).
fn describe(outlet: &Outlet) -> String {
    match outlet.dtype() {
        ValueType::Tensor { ty, shape, .. } => {
            let dims: Vec<String> = shape
                .iter()
                .map(|&d| if d < 0 { "?".into() } else { d.to_string() })
                .collect();
            format!("{} [{}] {ty}", outlet.name(), dims.join(", "))
        }
        other => format!("{} {other:?}", outlet.name()),
    }
}

/// Why `outlet` does not fit `spec` (float32 or float16, the spec's rank or one more for a leading
/// batch of 1, static sizes equal), if it does not.
fn mismatch(outlet: &Outlet, spec: &TensorSpec, allow_f16: bool) -> Option<String> {
    let ValueType::Tensor { ty, shape, .. } = outlet.dtype() else {
        return Some("is not a tensor".into());
    };
    let float =
        *ty == TensorElementType::Float32 || (allow_f16 && *ty == TensorElementType::Float16);
    if !float {
        return Some(format!("has element type {ty} (expected float32)"));
    }
    let dims: &[i64] = shape;
    let batch = dims.len() == spec.dims.len() + 1 && (dims[0] == 1 || dims[0] < 0);
    if dims.len() != spec.dims.len() && !batch {
        return Some(format!(
            "has {} dimensions (expected {}, or {} with a leading batch of 1)",
            dims.len(),
            spec.dims.len(),
            spec.dims.len() + 1
        ));
    }
    let dims = if batch { &dims[1..] } else { dims };
    for (found, expected) in dims.iter().zip(spec.dims) {
        if let Dim::Fixed(n) = expected
            && *found >= 0
            && *found as usize != *n
        {
            return Some(format!("has a dimension of {found} where {n} is expected"));
        }
    }
    None
}

/// Checks a session against `kind`'s contract; the error lists expected and found signatures.
fn check_contract(session: &Session, kind: ModelKind, path: &Path) -> Result<(String, Vec<i64>)> {
    let expected_input = adapter::input(kind);
    let mut problems = Vec::new();
    let input = session
        .inputs()
        .iter()
        .find(|i| i.name() == expected_input.name);
    match input {
        None => problems.push(format!("no input `{}`", expected_input.name)),
        Some(input) => {
            if let Some(why) = mismatch(input, &expected_input, false) {
                problems.push(format!("input `{}` {why}", expected_input.name));
            }
        }
    }
    for spec in adapter::outputs(kind).iter().filter(|s| s.required) {
        match session.outputs().iter().find(|o| o.name() == spec.name) {
            None => problems.push(format!("no output `{}`", spec.name)),
            Some(output) => {
                if let Some(why) = mismatch(output, spec, true) {
                    problems.push(format!("output `{}` {why}", spec.name));
                }
            }
        }
    }
    if problems.is_empty() {
        let input = input.expect("checked above");
        let dims = input
            .dtype()
            .tensor_shape()
            .map(|s| s.to_vec())
            .unwrap_or_default();
        return Ok((input.name().to_string(), dims));
    }
    let outputs: Vec<String> = adapter::outputs(kind)
        .iter()
        .filter(|s| s.required)
        .map(TensorSpec::describe)
        .collect();
    let found_inputs: Vec<String> = session.inputs().iter().map(describe).collect();
    let found_outputs: Vec<String> = session.outputs().iter().map(describe).collect();
    Err(Error::input(
        path,
        format!(
            "not a {} export (--model-kind {}): {}\n  expected: input {}; outputs {}\n  found:    inputs {}; outputs {}",
            kind.name(),
            kind.name(),
            problems.join("; "),
            expected_input.describe(),
            outputs.join(", "),
            found_inputs.join(", "),
            found_outputs.join(", ")
        ),
    ))
}

/// The static `(width, height)` of an image input of declared dimensions `dims`, where the export
/// fixes them.
fn static_size(dims: &[i64]) -> Option<(usize, usize)> {
    let n = dims.len();
    (n >= 2 && dims[n - 2] > 0 && dims[n - 1] > 0)
        .then(|| (dims[n - 1] as usize, dims[n - 2] as usize))
}

/// The input's shape for `images` images of `width × height`, with the export's batch dimension.
fn input_shape(dims: &[i64], images: usize, width: usize, height: usize) -> Vec<usize> {
    let mut shape = vec![images, 3, height, width];
    if dims.len() == 5 {
        shape.insert(0, 1);
    }
    shape
}

/// Runs `session` on one float32 input, returning the named outputs as float32.
fn run(
    session: &Mutex<Session>,
    input: &str,
    shape: Vec<usize>,
    data: &[f32],
    wanted: &[&str],
) -> std::result::Result<HashMap<String, Tensor>, String> {
    let tensor = TensorRef::from_array_view((shape, data)).map_err(|e| e.to_string())?;
    let mut session = session
        .lock()
        .map_err(|_| "the session was poisoned".to_string())?;
    let outputs = session
        .run(ort::inputs![input => tensor])
        .map_err(|e| e.to_string())?;
    let mut tensors = HashMap::new();
    for &name in wanted {
        let Some(value) = outputs.get(name) else {
            continue;
        };
        let (shape, data) = match value.try_extract_tensor::<f32>() {
            Ok((shape, data)) => (shape.clone(), data.to_vec()),
            Err(_) => {
                let (shape, data) = value
                    .try_extract_tensor::<half::f16>()
                    .map_err(|e| format!("output `{name}`: {e}"))?;
                (shape.clone(), data.iter().map(|x| x.to_f32()).collect())
            }
        };
        let shape = shape.iter().map(|&d| d.max(0) as usize).collect();
        tensors.insert(name.to_string(), Tensor { shape, data });
    }
    Ok(tensors)
}

impl OnnxModel {
    /// Loads the library and the model (and the sky model), checking them against their
    /// contracts: every problem is found here, before any window runs.
    pub fn new(settings: OnnxSettings) -> Result<OnnxModel> {
        let library = find_library(settings.library.as_deref())?;
        if settings.input_normalized && settings.kind != ModelKind::MapAnything {
            return Err(Error::Input(format!(
                "--input-normalized applies to --model-kind mapanything (not {}, whose exports take RGB in [0, 1])",
                settings.kind.name()
            )));
        }
        let path = &settings.model;
        let session = session(path, settings.device, settings.threads, &library)?;
        let input = check_contract(&session, settings.kind, path)?;
        let mode = settings.image_mode.unwrap_or(match static_size(&input.1) {
            Some((518, 518)) => ImageMode::Pad,
            _ => ImageMode::Crop,
        });
        let preprocess = Preprocess {
            kind: settings.kind,
            mode,
            pixel_limit: settings.pixel_limit,
            normalise: settings.kind == ModelKind::MapAnything && !settings.input_normalized,
        };
        // π³X adds a `metric` output: its prediction is (approximately) metric.
        let metric_output = session.outputs().iter().any(|o| o.name() == "metric");
        let scale = match settings.kind {
            _ if settings.metric => ScaleKind::Metric,
            ModelKind::MapAnything => ScaleKind::Metric,
            ModelKind::Pi3 if metric_output => ScaleKind::Metric,
            ModelKind::Pi3 => ScaleKind::UpToScale,
            ModelKind::Vggt => ScaleKind::Normalised,
        };
        let sky = match &settings.sky_model {
            Some(sky_path) => Some(SkyModel::new(sky_path, &settings, &library)?),
            None => None,
        };
        let model_bytes = std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
        Ok(OnnxModel {
            session: Mutex::new(session),
            input,
            sky,
            preprocess,
            scale,
            model_bytes,
            settings,
        })
    }

    /// The network input of a window's images.
    pub fn prepare(&self, images: &[RgbImage]) -> Result<Prepared> {
        let (width, height) = self.preprocess.network_size(images);
        if let Some((w, h)) = static_size(&self.input.1)
            && (w, h) != (width, height)
        {
            return Err(Error::input(
                &self.settings.model,
                format!(
                    "the export takes {w}×{h} images but the window's images preprocess to {width}×{height} (a fixed 518×518 VGGT export needs --image-mode pad)"
                ),
            ));
        }
        Ok(self.preprocess.prepare(images))
    }

    /// Runs the model on prepared input: the decoded geometry (before sky masking).
    pub fn infer(&self, prepared: &Prepared) -> Result<adapter::Decoded> {
        let images = prepared.placements.len();
        let shape = input_shape(&self.input.1, images, prepared.width, prepared.height);
        let wanted: Vec<&str> = adapter::outputs(self.settings.kind)
            .iter()
            .map(|s| s.name)
            .collect();
        let failed = |why: String| {
            Error::Failed(format!(
                "{}: the model failed on a window of {images} images at {}×{}: {why}",
                self.settings.model.display(),
                prepared.width,
                prepared.height
            ))
        };
        let outputs = run(
            &self.session,
            &self.input.0,
            shape,
            &prepared.tensor,
            &wanted,
        )
        .map_err(failed)?;
        let covered: Vec<[usize; 4]> = prepared.placements.iter().map(|p| p.covered).collect();
        let layout = Layout {
            images,
            height: prepared.height,
            width: prepared.width,
            covered: &covered,
        };
        adapter::decode(self.settings.kind, &outputs, &layout).map_err(failed)
    }
}

/// The sky-segmentation model, with its file and its input and output names.
struct SkyModel {
    path: PathBuf,
    session: Mutex<Session>,
    input: String,
    output: String,
}

impl SkyModel {
    /// Loads the sky model and checks it against its contract: one float32 input
    /// `[1, 3, 320, 320]` and a first output of 320×320 scores.
    fn new(path: &Path, settings: &OnnxSettings, library: &Path) -> Result<SkyModel> {
        let session = session(path, settings.device, settings.threads, library)?;
        let spec = TensorSpec {
            name: "input",
            dims: &[
                Dim::Fixed(3),
                Dim::Fixed(SKY_INPUT_PX),
                Dim::Fixed(SKY_INPUT_PX),
            ],
            required: true,
        };
        let fits = session.inputs().len() == 1
            && !session.outputs().is_empty()
            && mismatch(&session.inputs()[0], &spec, false).is_none()
            && session.inputs()[0]
                .dtype()
                .tensor_shape()
                .and_then(|s| static_size(s))
                == Some((SKY_INPUT_PX, SKY_INPUT_PX));
        if !fits {
            let inputs: Vec<String> = session.inputs().iter().map(describe).collect();
            let outputs: Vec<String> = session.outputs().iter().map(describe).collect();
            return Err(Error::input(
                path,
                format!(
                    "not a sky-segmentation export (--sky-model)\n  expected: one input [1, 3, 320, 320] float32 (ImageNet-normalised RGB); a score map [1, 1, 320, 320]\n  found:    inputs {}; outputs {}",
                    inputs.join(", "),
                    outputs.join(", ")
                ),
            ));
        }
        Ok(SkyModel {
            path: path.to_path_buf(),
            input: session.inputs()[0].name().to_string(),
            output: session.outputs()[0].name().to_string(),
            session: Mutex::new(session),
        })
    }

    /// The sky mask of `image`, read from `cached` if it is there, else computed and cached.
    fn mask(&self, image: &RgbImage, cached: Option<PathBuf>) -> Result<GrayImage> {
        let path = &self.path;
        if let Some(mask) = cached
            .as_deref()
            .and_then(|p| sky::read_mask(p, image.width, image.height))
        {
            return Ok(mask);
        }
        let side = SKY_INPUT_PX;
        let outputs = run(
            &self.session,
            &self.input,
            vec![1, 3, side, side],
            &sky::sky_input(image),
            &[&self.output],
        )
        .map_err(|why| Error::Failed(format!("{}: {why}", path.display())))?;
        let scores = &outputs[&self.output];
        if scores.data.len() != side * side {
            return Err(Error::input(
                path,
                format!(
                    "output `{}` has shape {:?} (expected {side}×{side} scores)",
                    self.output, scores.shape
                ),
            ));
        }
        let mask = sky::sky_mask(&scores.data, image.width, image.height);
        if let Some(cached) = cached {
            sky::write_mask(&cached, &mask)?;
        }
        Ok(mask)
    }
}

impl WindowModel for OnnxModel {
    fn name(&self) -> &'static str {
        self.settings.kind.name()
    }

    fn scale_kind(&self) -> ScaleKind {
        self.scale
    }

    fn settings(&self) -> serde_json::Value {
        let mut value = serde_json::to_value(&self.settings).unwrap_or_default();
        value["model_bytes"] = self.model_bytes.into();
        value["image_mode"] = serde_json::to_value(self.preprocess.mode).unwrap_or_default();
        value
    }

    fn predict(&self, input: &WindowInput) -> Result<ModelOutput> {
        let prepared = self.prepare(&input.images)?;
        let mut decoded = self.infer(&prepared)?;
        let pixels = prepared.width * prepared.height;
        let mut intrinsics = Vec::with_capacity(input.images.len());
        for (s, (id, image)) in input.window.images.iter().zip(&input.images).enumerate() {
            let placement = &prepared.placements[s];
            if let Some(sky) = &self.sky {
                let (frame, _, camera) = scene_image(input.scene, input.scene_dir, *id)?;
                let cached = self
                    .settings
                    .sky_cache
                    .as_ref()
                    .map(|dir| sky::mask_path(dir, &camera.name, frame.index));
                let mask = sky.mask(image, cached)?;
                let conf = &mut decoded.conf[s * pixels..(s + 1) * pixels];
                sky::mask_confidence(conf, prepared.width, placement, &mask);
            }
            let K = placement.K_image(&decoded.K[s]);
            intrinsics.push(Intrinsics {
                fx: K[(0, 0)],
                fy: K[(1, 1)],
                cx: K[(0, 2)],
                cy: K[(1, 2)],
            });
        }
        Ok(ModelOutput {
            prediction: WindowPrediction {
                frame: input.window.images.iter().map(|i| i.frame).collect(),
                camera: input.window.images.iter().map(|i| i.camera).collect(),
                K: decoded.K,
                T_window_from_camera: decoded.T_window_from_camera,
                height: prepared.height,
                width: prepared.width,
                points: decoded.points,
                conf: decoded.conf,
                rgb: Some(prepared.rgb),
            },
            truth: None,
            intrinsics,
        })
    }
}
