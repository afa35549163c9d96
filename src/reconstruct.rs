//! `talo reconstruct SCENE_DIR -o RUN_DIR`: the main pipeline, stage by stage — plan the windows
//! (paper eq. 1), make one prediction per window (a model pass, or an import of predictions made
//! elsewhere) cached in `RUN_DIR/windows/`, align them (TALO, or a baseline), write the
//! trajectories, the fused map and the alignment state, and describe the run in `RUN_DIR/run.json`.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use indicatif::ProgressBar;

use crate::align::{
    Event, OnEvent, Outcome, Placement, Sim3Config, Sl4Config, TaloConfig, align_sim3, align_sl4,
    align_talo,
};
use crate::error::{Error, Result};
use crate::model::onnx::OnnxSettings;
use crate::model::simulated::{SimulatedModel, SimulatedSettings};
use crate::model::{WindowInput, WindowModel};
use crate::run::{
    AlignmentRecord, CacheKey, ModelRecord, RunManifest, RunOutputs, ScheduleRecord, Timings,
    WINDOWS_DIR, WindowCache, WindowRecord,
};
use crate::scene::{Scene, validate_scene};
use crate::window::{
    self, ScaleKind, Schedule, ScheduleOptions, SparseWindow, Window, WindowFile, WindowPrediction,
};

/// Where the window predictions come from.
#[derive(Clone, Debug, PartialEq)]
pub enum PredictionSource {
    /// The simulated foundation model on a synthetic scene (`--simulate`).
    Simulate(SimulatedSettings),
    /// `.npz` files made elsewhere, `DIR/w00000.npz …` in schedule order (`--predictions DIR`);
    /// `metric` declares them metric.
    Import { dir: PathBuf, metric: bool },
    /// A foundation model's ONNX export (`--model FILE.onnx --model-kind K`).
    Onnx(OnnxSettings),
}

/// Which alignment runs, with its settings.
#[derive(Clone, Debug, PartialEq)]
pub enum AlignMethod {
    Talo(TaloConfig),
    Sim3(Sim3Config),
    Sl4(Sl4Config),
}

impl AlignMethod {
    /// The percentile of a window's positive confidences its pixels are trusted at and above.
    pub fn confidence_percentile(&self) -> f64 {
        match self {
            AlignMethod::Talo(config) => config.confidence_percentile,
            AlignMethod::Sim3(config) => config.confidence_percentile,
            AlignMethod::Sl4(config) => config.confidence_percentile,
        }
    }
}

/// What `talo reconstruct` is asked to do.
#[derive(Clone, Debug, PartialEq)]
pub struct ReconstructOptions {
    /// The scene folder to reconstruct.
    pub scene_dir: PathBuf,
    /// The run folder to write.
    pub run_dir: PathBuf,
    /// Where the window predictions come from.
    pub source: PredictionSource,
    /// How to cut the frames into windows.
    pub schedule: ScheduleOptions,
    /// How to align the windows.
    pub align: AlignMethod,
    /// Print one JSON line per window on stdout as soon as it is aligned ([`stream_line`]).
    pub stream: bool,
    /// Follow a scene whose manifest grows (`--follow`).
    pub follow: Option<Follow>,
    /// Keep no window predictions (`--drop-windows`): each window is made when the alignment
    /// reaches it and its file leaves the cache once read, so that the run folder's disk use does
    /// not grow with the drive beyond its outputs.
    pub drop_windows: bool,
}

/// `--follow`: align the windows of a growing scene as their frames arrive.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Follow {
    /// Stop (and finish the run folder) once the scene has this many frames (`--until-frames`).
    pub until_frames: Option<usize>,
}

/// The window predictions of a run, cached in `RUN_DIR/windows/`: what the alignment reads, one
/// window at a time in schedule order.
pub struct Predictions {
    /// The run folder's window cache, holding every window's prediction.
    pub cache: WindowCache,
    /// What made the predictions (recorded in `run.json`).
    pub model: ModelRecord,
    /// One record per window of the schedule.
    pub windows: Vec<WindowRecord>,
    /// The identity of each window's file when it was first read (for `alignment.json`).
    files: Mutex<Vec<Option<WindowFile>>>,
}

impl Predictions {
    /// The predictions of `windows`, in `cache`, none read yet.
    fn new(cache: WindowCache, model: ModelRecord, windows: Vec<WindowRecord>) -> Predictions {
        Predictions {
            cache,
            model,
            files: Mutex::new(vec![None; windows.len()]),
            windows,
        }
    }

    /// Reads and validates the cached prediction of `window`, checking that it is at the network
    /// resolution its record (and so every window) has, and that its file is the one an earlier
    /// read of this run found. An imported window is checked whole here, first (its import read
    /// only its per-image arrays): the errors name the file it was imported from, and a window
    /// refused is dropped from the cache, so that the next run imports the file afresh.
    pub fn load(&self, window: &Window) -> Result<SparseWindow> {
        let lock = || self.files.lock().unwrap_or_else(|e| e.into_inner());
        let first = lock().get(window.index).cloned().flatten();
        let source = (self.model.predictions_dir.as_ref())
            .map(|dir| dir.join(window::window_file_name(window.index)));
        let loaded = self.cache.load(window, first.as_ref(), source.as_deref());
        if loaded.is_err() && source.is_some() {
            self.cache.forget(window.index);
        }
        let (read, file) = loaded?;
        let path = self.cache.prediction_path(window.index);
        let mut files = lock();
        if files.len() <= window.index {
            files.resize(window.index + 1, None);
        }
        match &files[window.index] {
            None => files[window.index] = Some(file),
            Some(first) if *first != file => {
                return Err(Error::input(
                    &path,
                    format!(
                        "the file changed during the run ({} bytes, XXH3 {}; first read as {} bytes, XXH3 {})",
                        file.bytes, file.xxh3_64, first.bytes, first.xxh3_64
                    ),
                ));
            }
            Some(_) => {}
        }
        drop(files);
        let prediction = &read.prediction;
        if let Some(record) = self.windows.get(window.index)
            && (prediction.height, prediction.width) != (record.height, record.width)
        {
            return Err(Error::input(
                &path,
                format!(
                    "the prediction is at {}×{} px (H×W) but its record says {}×{} (expected the window file talo cached)",
                    prediction.height, prediction.width, record.height, record.width
                ),
            ));
        }
        Ok(read)
    }

    /// The prediction of `window`, made by `predictor` (or reused from the cache) and then read as
    /// [`Self::load`] reads it, with the seconds the making took: for a run that makes each window
    /// as the alignment reaches it (`--follow`, `--drop-windows`). Windows come in schedule order;
    /// one made again (a followed scene re-read) replaces its record and every later one. With
    /// `drop`, the window leaves the cache once read.
    fn make_and_load(
        &mut self,
        predictor: &Predictor,
        scene: &Scene,
        scene_dir: &Path,
        window: &Window,
        drop: bool,
    ) -> Result<(SparseWindow, f64)> {
        let making = Instant::now();
        let record =
            predictor.prepare(&self.cache, scene, scene_dir, window, self.windows.first())?;
        self.windows.truncate(window.index);
        self.windows.push(record);
        let made_s = making.elapsed().as_secs_f64();
        let prediction = self.load(window)?;
        if drop {
            self.cache.forget(window.index);
        }
        Ok((prediction, made_s))
    }

    /// The identities of the window files, as the alignment read them; an error naming the first
    /// window not read.
    pub fn files(&self) -> Result<Vec<WindowFile>> {
        let files = self.files.lock().unwrap_or_else(|e| e.into_inner());
        files
            .iter()
            .enumerate()
            .map(|(k, file)| {
                file.clone().ok_or_else(|| {
                    Error::Failed(format!("window {k} was never read by the alignment"))
                })
            })
            .collect()
    }
}

/// Runs the pipeline; `progress` counts windows. Returns the manifest written to `run.json`.
/// First the temporaries of runs no longer running are removed from the run folder. A run that
/// fails in a folder it created leaves no folder that looks started: the folder is
/// removed unless it holds cached windows, which are kept for the next try (it reuses them); what
/// else it holds is removed.
pub fn run(options: &ReconstructOptions, progress: &ProgressBar) -> Result<RunManifest> {
    let fresh = std::fs::read_dir(&options.run_dir).map_or(true, |mut e| e.next().is_none());
    // What killed runs left: their folders may get no write from this run (a reused cache).
    for dir in [
        options.run_dir.clone(),
        options.run_dir.join(WINDOWS_DIR),
        options.run_dir.join("cameras"),
    ] {
        crate::atomic::remove_stale_temporaries(&dir);
    }
    let result = run_stages(options, progress);
    if result.is_err() && fresh {
        remove_unfinished(&options.run_dir);
    }
    result
}

/// What a failed run leaves of a folder it created: the window cache if a window was cached
/// (its record is written last), else nothing.
fn remove_unfinished(run_dir: &Path) {
    let cache = run_dir.join(WINDOWS_DIR);
    let cached = std::fs::read_dir(&cache).is_ok_and(|entries| {
        entries.filter_map(|e| e.ok()).any(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            name.starts_with('w') && name.ends_with(".json")
        })
    });
    if !cached {
        let _ = std::fs::remove_dir_all(run_dir);
        return;
    }
    if let Ok(entries) = std::fs::read_dir(run_dir) {
        for entry in entries.filter_map(|e| e.ok()) {
            let path = entry.path();
            if path != cache {
                let _ = if path.is_dir() {
                    std::fs::remove_dir_all(&path)
                } else {
                    std::fs::remove_file(&path)
                };
            }
        }
    }
}

fn run_stages(options: &ReconstructOptions, progress: &ProgressBar) -> Result<RunManifest> {
    if let Some(follow) = &options.follow {
        return follow_stages(options, follow.until_frames, progress);
    }
    let started = Instant::now();
    let scene_dir = absolute(&options.scene_dir)?;
    let scene = validate_scene(&scene_dir)?;
    let schedule = plan(&scene, &options.schedule)?;
    let schedule_s = started.elapsed().as_secs_f64();

    let predictor = Predictor::new(&scene, &scene_dir, options)?;
    let cache = WindowCache::open(
        &options.run_dir,
        &predictor.cache_key(&scene, &scene_dir, &schedule),
    )?;
    let predicting = Instant::now();
    let mut predictions = match options.drop_windows {
        // Made as the alignment reaches them, below.
        true => Predictions::new(cache, predictor.record.clone(), Vec::new()),
        false => predict_all(&predictor, cache, &scene, &scene_dir, &schedule, progress)?,
    };
    release_freed_memory();
    let mut predictions_s = predicting.elapsed().as_secs_f64();

    let aligning = Instant::now();
    let mut streamer = Streamer::new(options.stream);
    let mut outputs = RunOutputs::new(&options.run_dir)?;
    let load = |k: usize| {
        let window = &schedule.windows[k];
        if !options.drop_windows {
            return predictions.load(window).map(Some);
        }
        let (prediction, made_s) =
            predictions.make_and_load(&predictor, &scene, &scene_dir, window, true)?;
        predictions_s += made_s;
        Ok(Some(prediction))
    };
    let (outcome, mut alignment) = align(
        &options.align,
        schedule.windows.len(),
        load,
        schedule.cameras[0],
        predictor.record.scale.is_metric(),
        progress,
        &mut |event| {
            take(event, &mut outputs, |placed| {
                streamer.emit(&scene, schedule.cameras[0], placed)
            })
        },
    )?;
    streamer.finish(&mut alignment);
    let align_s = match options.drop_windows {
        true => aligning.elapsed().as_secs_f64() - predictions_s,
        false => aligning.elapsed().as_secs_f64(),
    };
    let timings = Timings {
        schedule_s,
        predictions_s,
        align_s,
        outputs_s: 0.0,
        total_s: 0.0,
    };
    let run = Aligned {
        scene_dir,
        scene,
        schedule,
        predictions,
        outcome,
        alignment,
        outputs,
    };
    finish(options, run, timings, started)
}

/// Hands the memory the allocator holds free back to the kernel: after the predictions, whose
/// windows' full arrays (tens of MB each, on every core's thread) the alignment does not reuse,
/// so that they do not stay resident beside its own (`talo` tells glibc to keep freed memory,
/// for the windows read one after another).
fn release_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim only returns free pages of the allocator's heaps to the kernel.
    unsafe {
        libc::malloc_trim(0);
    }
}

/// Hands an alignment event to the outputs, and a placed window to `emit` (the `--stream` line).
fn take(
    event: Event<'_>,
    outputs: &mut RunOutputs,
    emit: impl FnOnce(&Placement<'_>) -> Result<()>,
) -> Result<()> {
    match event {
        Event::Placed(placed) => {
            outputs.place(
                placed.stats.window,
                placed.alignment,
                placed.prediction,
                placed.trusted,
            )?;
            emit(&placed)
        }
        Event::Final {
            window,
            tps,
            lattice_spacing,
        } => outputs.write_final(window, tps, lattice_spacing),
    }
}

/// How long `--follow` waits before reading a growing scene's manifest again.
const FOLLOW_POLL: Duration = Duration::from_millis(100);

/// Set by the first SIGINT or SIGTERM once [`stop_following_on_signals`] was called.
static STOP_FOLLOWING: AtomicBool = AtomicBool::new(false);

/// Makes the first SIGINT (Ctrl-C) or SIGTERM end `--follow` as `--until-frames` does: no window
/// is started after it, and the run folder is finished as a run of the frames aligned so far. A
/// second signal ends talo at once, as it would without this.
#[cfg(unix)]
pub fn stop_following_on_signals() {
    extern "C" fn requested(_: libc::c_int) {
        STOP_FOLLOWING.store(true, Ordering::SeqCst);
    }
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe; SA_RESETHAND puts
    // the default action back once it has run, and the action is zeroed before its fields are set.
    unsafe {
        let mut action: libc::sigaction = std::mem::zeroed();
        action.sa_sigaction = requested as extern "C" fn(libc::c_int) as libc::sighandler_t;
        action.sa_flags = libc::SA_RESETHAND | libc::SA_RESTART;
        libc::sigemptyset(&mut action.sa_mask);
        for signal in [libc::SIGINT, libc::SIGTERM] {
            libc::sigaction(signal, &action, std::ptr::null_mut());
        }
    }
}

#[cfg(not(unix))]
pub fn stop_following_on_signals() {}

fn stop_requested() -> bool {
    STOP_FOLLOWING.load(Ordering::SeqCst)
}

/// `--follow`: reconstructs a scene folder whose manifest grows (frames appended by a writer
/// beside talo, each manifest written whole), predicting and aligning each window as soon as its
/// frames are there. The run ends once the scene has `until_frames` frames (of `--frames`), or
/// when it is stopped ([`stop_following_on_signals`]) after at least one window, and is finished
/// as a run of the frames it aligned would be.
fn follow_stages(
    options: &ReconstructOptions,
    until_frames: Option<usize>,
    progress: &ProgressBar,
) -> Result<RunManifest> {
    let started = Instant::now();
    let scene_dir = absolute(&options.scene_dir)?;
    let manifest = scene_dir.join(crate::scene::MANIFEST);
    while !manifest.exists() {
        if stop_requested() {
            return Err(nothing_followed());
        }
        std::thread::sleep(FOLLOW_POLL);
    }
    let scene = validate_scene(&scene_dir)?;
    let schedule = plan_until(&scene, &options.schedule, until_frames)?;
    let predictor = Predictor::new(&scene, &scene_dir, options)?;
    let reference_camera = schedule.cameras[0];
    let new = options.schedule.window_new;
    let count = until_frames.map_or(usize::MAX, |n| n.div_ceil(new));
    let hidden = ProgressBar::hidden();
    let progress = if until_frames.is_some() {
        progress
    } else {
        &hidden
    };
    let cache = WindowCache::open_growing(
        &options.run_dir,
        &predictor.cache_key(&scene, &scene_dir, &schedule),
    )?;
    let mut predictions = Predictions::new(cache, predictor.record.clone(), Vec::new());
    let latest = Mutex::new((scene, schedule));
    let mut predictions_s = 0.0;
    let aligning = Instant::now();
    let mut streamer = Streamer::new(options.stream);
    let mut outputs = RunOutputs::new(&options.run_dir)?;
    let load = |k: usize| -> Result<Option<SparseWindow>> {
        let needed = ((k + 1) * new).min(until_frames.unwrap_or(usize::MAX));
        let (scene, schedule) = loop {
            if stop_requested() {
                return Ok(None);
            }
            let (scene, schedule) = read_growing(&scene_dir, options, until_frames, &latest)?;
            if schedule.frames.len() >= needed {
                break (scene, schedule);
            }
            std::thread::sleep(FOLLOW_POLL);
        };
        let preparing = Instant::now();
        predictions.cache = WindowCache::open_growing(
            &options.run_dir,
            &predictor.cache_key(&scene, &scene_dir, &schedule),
        )?;
        let opening_s = preparing.elapsed().as_secs_f64();
        let (prediction, made_s) = predictions.make_and_load(
            &predictor,
            &scene,
            &scene_dir,
            &schedule.windows[k],
            options.drop_windows,
        )?;
        predictions_s += opening_s + made_s;
        Ok(Some(prediction))
    };
    let (outcome, mut alignment) = align(
        &options.align,
        count,
        load,
        reference_camera,
        predictor.record.scale.is_metric(),
        progress,
        &mut |event| {
            take(event, &mut outputs, |placed| {
                streamer.emit(&latest_scene(&latest).0, reference_camera, placed)
            })
        },
    )?;
    streamer.finish(&mut alignment);
    let (scene, mut schedule) = latest.into_inner().unwrap_or_else(|e| e.into_inner());
    let aligned = outcome.alignment.windows.len();
    if aligned < count {
        // Stopped: the run is the one of the frames its windows hold.
        let last = aligned
            .checked_sub(1)
            .and_then(|k| schedule.windows.get(k))
            .ok_or_else(nothing_followed)?;
        let frames = (schedule.frames.iter())
            .position(|f| Some(f) == last.frames.last())
            .map(|i| i + 1);
        schedule = plan_until(&scene, &options.schedule, frames)?;
        if let Some(warnings) = alignment.stats["warnings"].as_array_mut() {
            warnings.push(
                format!(
                    "--follow was stopped after window {}: the run holds its {} frames",
                    aligned - 1,
                    schedule.frames.len()
                )
                .into(),
            );
        }
    }
    let timings = Timings {
        schedule_s: 0.0,
        predictions_s,
        align_s: aligning.elapsed().as_secs_f64() - predictions_s,
        outputs_s: 0.0,
        total_s: 0.0,
    };
    let run = Aligned {
        scene_dir,
        scene,
        schedule,
        predictions,
        outcome,
        alignment,
        outputs,
    };
    finish(options, run, timings, started)
}

/// The error of a `--follow` stopped before its first window was aligned.
fn nothing_followed() -> Error {
    Error::Failed(
        "--follow was stopped before its first window was aligned: nothing written".into(),
    )
}

fn latest_scene(latest: &Mutex<(Scene, Schedule)>) -> std::sync::MutexGuard<'_, (Scene, Schedule)> {
    latest.lock().unwrap_or_else(|e| e.into_inner())
}

/// The windows over the scene's frames, the first `until_frames` of them when given.
fn plan_until(
    scene: &Scene,
    options: &ScheduleOptions,
    until_frames: Option<usize>,
) -> Result<Schedule> {
    let schedule = plan(scene, options)?;
    match until_frames {
        Some(n) if schedule.frames.len() > n => {
            let cameras: Vec<&str> = scene.cameras.iter().map(|c| c.name.as_str()).collect();
            Schedule::plan(&schedule.frames[..n], &cameras, options)
        }
        _ => Ok(schedule),
    }
}

/// The followed scene as its manifest is now, and its windows ([`plan_until`]), recorded in
/// `latest`; refused when the frames read before are no longer its first ones.
fn read_growing(
    scene_dir: &Path,
    options: &ReconstructOptions,
    until_frames: Option<usize>,
    latest: &Mutex<(Scene, Schedule)>,
) -> Result<(Scene, Schedule)> {
    let scene = validate_scene(scene_dir)?;
    let schedule = plan_until(&scene, &options.schedule, until_frames)?;
    let mut latest = latest_scene(latest);
    if !schedule.frames.starts_with(&latest.1.frames) {
        return Err(Error::input(
            &scene_dir.join(crate::scene::MANIFEST),
            format!(
                "--follow: the scene's frames changed: {} frames read before, {} now, not their continuation (expected frames only appended)",
                latest.1.frames.len(),
                schedule.frames.len()
            ),
        ));
    }
    *latest = (scene.clone(), schedule.clone());
    Ok((scene, schedule))
}

/// A run's windows, aligned: what [`finish`] writes the outputs of.
struct Aligned {
    scene_dir: PathBuf,
    scene: Scene,
    schedule: Schedule,
    predictions: Predictions,
    outcome: Outcome,
    alignment: AlignmentRecord,
    /// The map written so far (all of it: every window is final).
    outputs: RunOutputs,
}

/// Writes the run folder's outputs, then the alignment state and `run.json`, last: a folder
/// without them is not a finished run.
fn finish(
    options: &ReconstructOptions,
    run: Aligned,
    timings: Timings,
    started: Instant,
) -> Result<RunManifest> {
    let Aligned {
        scene_dir,
        scene,
        schedule,
        predictions,
        mut outcome,
        alignment,
        outputs,
    } = run;
    let writing = Instant::now();
    for (window, file) in outcome
        .alignment
        .windows
        .iter_mut()
        .zip(predictions.files()?)
    {
        window.file = Some(file);
    }
    outputs.finish(&scene, &schedule.cameras, &outcome.alignment)?;
    outcome.alignment.write(&options.run_dir)?;
    let manifest = RunManifest {
        tool: format!("talo {}", env!("CARGO_PKG_VERSION")),
        scene_dir,
        cameras: camera_names(&scene, &schedule),
        frames: schedule.frames.clone(),
        schedule: Some(ScheduleRecord {
            window_new: schedule.window_new,
            window_overlap: schedule.window_overlap,
            frame_range: options.schedule.frames.to_string(),
            windows: schedule.windows.len(),
        }),
        model: Some(predictions.model),
        windows: predictions.windows,
        alignment: Some(alignment),
        timings: Some(Timings {
            outputs_s: writing.elapsed().as_secs_f64(),
            total_s: started.elapsed().as_secs_f64(),
            ..timings
        }),
    };
    manifest.write(&options.run_dir)?;
    Ok(manifest)
}

/// `--stream`: each window's [`stream_line`] on stdout as soon as it is aligned. A consumer that
/// stops reading ends the stream, not the run (recorded as a warning).
struct Streamer {
    on: bool,
    cut: Option<String>,
}

impl Streamer {
    fn new(on: bool) -> Streamer {
        Streamer { on, cut: None }
    }

    fn emit(&mut self, scene: &Scene, reference_camera: u32, placed: &Placement<'_>) -> Result<()> {
        if !self.on || self.cut.is_some() {
            return Ok(());
        }
        let line = stream_line(scene, reference_camera, placed)?;
        let mut stdout = std::io::stdout().lock();
        if let Err(e) = writeln!(stdout, "{line}").and_then(|()| stdout.flush()) {
            self.cut = Some(format!(
                "window {}: --stream stopped, stdout could not be written ({e}); the run went on",
                placed.stats.window
            ));
        }
        Ok(())
    }

    /// Records a cut stream among the alignment's warnings.
    fn finish(self, alignment: &mut AlignmentRecord) {
        if let (Some(why), Some(warnings)) = (self.cut, alignment.stats["warnings"].as_array_mut())
        {
            warnings.push(why.into());
        }
    }
}

/// Aligns the windows with `method`; models with metric scale get no scale estimation.
/// The `--stream` line of a window just aligned: its index, the frames it adds to the
/// reconstruction (those it owns) with their timestamps and the reference camera's
/// `T_world_from_camera` as the window places it (before rig averaging, which needs every window),
/// its control points and scale, and the alignment's time on it.
pub fn stream_line(
    scene: &Scene,
    reference_camera: u32,
    placed: &Placement<'_>,
) -> Result<serde_json::Value> {
    let frames = placed
        .images
        .iter()
        .filter(|(_, camera, _)| *camera == reference_camera)
        .map(|&(frame, _, T_world_from_camera)| {
            let timestamp_ns = scene
                .frames
                .iter()
                .find(|f| f.index == frame)
                .map(|f| f.timestamp_ns)
                .ok_or_else(|| {
                    Error::Failed(format!(
                        "window {}: frame {frame} is not in the scene",
                        placed.stats.window
                    ))
                })?;
            Ok(serde_json::json!({
                "frame": frame,
                "timestamp_ns": timestamp_ns,
                "T_world_from_camera": T_world_from_camera.to_rows(),
            }))
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(serde_json::json!({
        "window": placed.stats.window,
        "frames": frames,
        "scale": placed.alignment.scale,
        "control_points": {
            "propagated": placed.stats.propagated,
            "created": placed.stats.created,
        },
        "latency_ms": placed.stats.align_ms,
    }))
}

fn align(
    method: &AlignMethod,
    count: usize,
    load: impl FnMut(usize) -> Result<Option<SparseWindow>>,
    reference_camera: u32,
    metric: bool,
    progress: &ProgressBar,
    on_event: &mut OnEvent<'_>,
) -> Result<(Outcome, AlignmentRecord)> {
    fn settings(config: &impl serde::Serialize) -> serde_json::Value {
        serde_json::to_value(config).unwrap_or_default()
    }
    let (outcome, name, settings) = match method {
        AlignMethod::Talo(config) => {
            let config = TaloConfig {
                estimate_scale: config.estimate_scale && !metric,
                ..config.clone()
            };
            (
                align_talo(count, load, reference_camera, &config, progress, on_event)?,
                "talo",
                settings(&config),
            )
        }
        AlignMethod::Sim3(config) => {
            let config = Sim3Config {
                estimate_scale: config.estimate_scale && !metric,
                ..config.clone()
            };
            (
                align_sim3(count, load, reference_camera, &config, progress, on_event)?,
                "sim3",
                settings(&config),
            )
        }
        AlignMethod::Sl4(config) => (
            align_sl4(count, load, reference_camera, config, progress, on_event)?,
            "sl4",
            settings(config),
        ),
    };
    let stats = serde_json::to_value(&outcome.stats)
        .map_err(|e| Error::Failed(format!("cannot record the alignment statistics: {e}")))?;
    Ok((
        outcome,
        AlignmentRecord {
            method: name.into(),
            settings,
            stats,
        },
    ))
}

/// The windows of paper eq. (1) over the scene's frames and the chosen cameras.
pub fn plan(scene: &Scene, options: &ScheduleOptions) -> Result<Schedule> {
    let frames: Vec<u32> = scene.frames.iter().map(|f| f.index).collect();
    let cameras: Vec<&str> = scene.cameras.iter().map(|c| c.name.as_str()).collect();
    Schedule::plan(&frames, &cameras, options)
}

/// Makes (or reuses from `cache`) every window's prediction, before any is aligned.
fn predict_all(
    predictor: &Predictor,
    cache: WindowCache,
    scene: &Scene,
    scene_dir: &Path,
    schedule: &Schedule,
    progress: &ProgressBar,
) -> Result<Predictions> {
    progress.set_length(schedule.windows.len() as u64);
    let mut windows = Vec::with_capacity(schedule.windows.len());
    for window in &schedule.windows {
        let record = predictor.prepare(&cache, scene, scene_dir, window, windows.first())?;
        windows.push(record);
        progress.inc(1);
    }
    Ok(Predictions::new(cache, predictor.record.clone(), windows))
}

/// What makes the windows' predictions: the model (none for an import) and its record.
struct Predictor {
    model: Option<Box<dyn WindowModel>>,
    record: ModelRecord,
    /// The run's confidence percentile: the pixels its predictions are cached with are those at
    /// and above it.
    percentile: f64,
}

impl Predictor {
    fn new(scene: &Scene, scene_dir: &Path, options: &ReconstructOptions) -> Result<Predictor> {
        let (model, record) = match &options.source {
            PredictionSource::Simulate(settings) => with_record(Box::new(SimulatedModel::new(
                settings.clone(),
                scene,
                scene_dir,
            )?)),
            PredictionSource::Onnx(settings) => {
                with_record(onnx_model(settings, &options.run_dir)?)
            }
            PredictionSource::Import { dir, metric } => (
                None,
                ModelRecord {
                    source: "predictions".into(),
                    scale: ScaleKind::declared(*metric),
                    predictions_dir: Some(absolute(dir)?),
                    settings: serde_json::json!({}),
                },
            ),
        };
        Ok(Predictor {
            model,
            record,
            percentile: options.align.confidence_percentile(),
        })
    }

    /// The key of the cache holding `schedule`'s windows as this predictor makes them.
    fn cache_key(&self, scene: &Scene, scene_dir: &Path, schedule: &Schedule) -> CacheKey {
        CacheKey {
            scene_dir: scene_dir.to_path_buf(),
            window_new: schedule.window_new,
            window_overlap: schedule.window_overlap,
            cameras: camera_names(scene, schedule),
            frames: schedule.frames.clone(),
            model: self.record.clone(),
        }
    }

    /// The record of `window`, whose prediction is reused from `cache` where it holds one of the
    /// window's frames with every pixel the run trusts, else made (or imported) and cached; `first`
    /// is the first window's record.
    fn prepare(
        &self,
        cache: &WindowCache,
        scene: &Scene,
        scene_dir: &Path,
        window: &Window,
        first: Option<&WindowRecord>,
    ) -> Result<WindowRecord> {
        if let Some(record) = cache.lookup(window.index)?
            && record.frames == window.frames
            && record
                .kept_percentile
                .is_none_or(|kept| kept <= self.percentile)
        {
            check_resolution(first, &record, &cache.prediction_path(window.index))?;
            return Ok(WindowRecord {
                cached: true,
                ..record
            });
        }
        let made = match (&self.model, &self.record.predictions_dir) {
            (Some(model), _) => run_model(model.as_ref(), scene, scene_dir, window)?,
            (None, Some(dir)) => import(dir, window)?,
            (None, None) => {
                return Err(Error::Failed(
                    "no model and no predictions to import".into(),
                ));
            }
        };
        let source = match &self.record.predictions_dir {
            Some(dir) => dir.join(window::window_file_name(window.index)),
            None => cache.prediction_path(window.index),
        };
        check_resolution(first, &made.record, &source)?;
        let writing = Instant::now();
        let kept_percentile = match &made.prediction {
            Some(prediction) => {
                cache.write_prediction(window.index, prediction, self.percentile)?;
                Some(self.percentile)
            }
            None => {
                cache.import_prediction(window.index, &source)?;
                None
            }
        };
        let record = WindowRecord {
            write_s: writing.elapsed().as_secs_f64(),
            kept_percentile,
            ..made.record
        };
        cache.write_record(window.index, &record)?;
        Ok(record)
    }
}

/// Refuses a window whose network resolution (H×W) differs from the first window's: the
/// alignment compares consecutive windows pixel by pixel over the images they share, which needs
/// one resolution for all. `file` is where the window's prediction came from.
fn check_resolution(
    first: Option<&WindowRecord>,
    record: &WindowRecord,
    file: &Path,
) -> Result<()> {
    let Some(first) = first else {
        return Ok(());
    };
    if (record.height, record.width) == (first.height, first.width) {
        return Ok(());
    }
    Err(Error::input(
        file,
        format!(
            "window {} is at a network resolution of {}×{} px (H×W) but window {} ({}) is at {}×{} (expected every window at one resolution: talo aligns windows pixel by pixel over their shared images)",
            record.index,
            record.height,
            record.width,
            first.index,
            first.file,
            first.height,
            first.width
        ),
    ))
}

/// A model with the record `run.json` and the cache key keep of it.
fn with_record(model: Box<dyn WindowModel>) -> (Option<Box<dyn WindowModel>>, ModelRecord) {
    let record = ModelRecord {
        source: model.name().into(),
        scale: model.scale_kind(),
        predictions_dir: None,
        settings: model.settings(),
    };
    (Some(model), record)
}

/// The ONNX model of `settings`, caching its sky masks in the run folder.
#[cfg(feature = "onnx")]
fn onnx_model(settings: &OnnxSettings, run_dir: &Path) -> Result<Box<dyn WindowModel>> {
    let settings = OnnxSettings {
        model: absolute(&settings.model)?,
        sky_model: settings.sky_model.as_deref().map(absolute).transpose()?,
        sky_cache: Some(run_dir.join(crate::model::onnx::sky::SKY_DIR)),
        ..settings.clone()
    };
    Ok(Box::new(crate::model::onnx::OnnxModel::new(settings)?))
}

#[cfg(not(feature = "onnx"))]
fn onnx_model(settings: &OnnxSettings, _run_dir: &Path) -> Result<Box<dyn WindowModel>> {
    Err(Error::Input(format!(
        "{}: this talo was built without ONNX Runtime support (rebuild with the cargo feature `onnx`, which is on by default)",
        settings.model.display()
    )))
}

/// A freshly made window and its record (without the write time).
struct Made {
    /// The prediction made; `None` for one imported, whose file is placed in the cache as it is.
    prediction: Option<WindowPrediction>,
    record: WindowRecord,
}

fn run_model(
    model: &dyn WindowModel,
    scene: &Scene,
    scene_dir: &Path,
    window: &Window,
) -> Result<Made> {
    let reading = Instant::now();
    let input = WindowInput::load(scene_dir, scene, window)?;
    let read_s = reading.elapsed().as_secs_f64();
    let predicting = Instant::now();
    let output = model.predict(&input)?;
    let model_s = predicting.elapsed().as_secs_f64();
    output.prediction.check_images(window).map_err(|why| {
        Error::Failed(format!(
            "{} made a wrong prediction for window {}: {why}",
            model.name(),
            window.index
        ))
    })?;
    Ok(Made {
        record: WindowRecord {
            intrinsics: output.intrinsics,
            ..record(window, &output.prediction, read_s, model_s, output.truth)
        },
        prediction: Some(output.prediction),
    })
}

fn import(dir: &Path, window: &Window) -> Result<Made> {
    let path = dir.join(window::window_file_name(window.index));
    if !path.exists() {
        return Err(Error::input(
            &path,
            format!(
                "missing (expected one file per window of the schedule, {} … in schedule order; check --window-new, --window-overlap, --cameras and --frames)",
                window::window_file_name(0)
            ),
        ));
    }
    // Only the file's per-image arrays and its resolution are read here: the alignment reads it
    // whole, and checks every array and value, when it gets to the window (the first read of a
    // file in a run is checked whole; see `Predictions::load`), so that it is read once.
    let reading = Instant::now();
    let (poses, [height, width]) = window::read_layout(&path)?;
    poses.check_images(window).map_err(|why| {
        Error::input(
            &path,
            format!("{why}; the predictions were made for another schedule (check --window-new, --window-overlap, --cameras and --frames)"),
        )
    })?;
    let read_s = reading.elapsed().as_secs_f64();
    Ok(Made {
        record: WindowRecord {
            height,
            width,
            ..record(window, &poses, read_s, 0.0, None)
        },
        prediction: None,
    })
}

fn record(
    window: &Window,
    prediction: &WindowPrediction,
    read_s: f64,
    model_s: f64,
    truth: Option<crate::window::SimulationTruth>,
) -> WindowRecord {
    WindowRecord {
        index: window.index,
        file: format!("{WINDOWS_DIR}/{}", window::window_file_name(window.index)),
        frames: window.frames.clone(),
        overlap: window.overlap,
        images: prediction.len(),
        height: prediction.height,
        width: prediction.width,
        cached: false,
        read_s,
        model_s,
        write_s: 0.0,
        truth,
        intrinsics: Vec::new(),
        kept_percentile: None,
    }
}

fn camera_names(scene: &Scene, schedule: &Schedule) -> Vec<String> {
    schedule
        .cameras
        .iter()
        .map(|&c| scene.cameras[c as usize].name.clone())
        .collect()
}

fn absolute(path: &Path) -> Result<PathBuf> {
    std::path::absolute(path)
        .map_err(|e| Error::input(path, format!("cannot resolve the path: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::{Mat3, Rigid3};
    use crate::run::{CacheKey, ModelRecord};
    use crate::window::{ImageId, ScaleKind, write_prediction};

    fn one_pixel(depth: f32) -> WindowPrediction {
        WindowPrediction {
            frame: vec![0],
            camera: vec![0],
            K: vec![Mat3::new(
                300.0, 0.0, 160.0, 0.0, 300.0, 90.0, 0.0, 0.0, 1.0,
            )],
            T_window_from_camera: vec![Rigid3::identity()],
            height: 1,
            width: 1,
            points: vec![0.0, 0.0, depth],
            conf: vec![1.0],
            rgb: None,
        }
    }

    #[test]
    fn the_alignment_records_the_files_it_read_and_refuses_one_that_changes_during_the_run() {
        let run_dir = std::env::temp_dir().join(format!("talo-files-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&run_dir);
        let key = CacheKey {
            scene_dir: run_dir.join("scene"),
            window_new: 1,
            window_overlap: 0,
            cameras: vec!["FRONT".into()],
            frames: vec![0],
            model: ModelRecord {
                source: "predictions".into(),
                scale: ScaleKind::UpToScale,
                predictions_dir: None,
                settings: serde_json::json!({}),
            },
        };
        let cache = WindowCache::open(&run_dir, &key).unwrap();
        write_prediction(&cache.prediction_path(0), &one_pixel(5.0)).unwrap();
        let window = Window {
            index: 0,
            frames: vec![0],
            overlap: 0,
            images: vec![ImageId {
                frame: 0,
                camera: 0,
            }],
        };
        let predictions = Predictions::new(cache, key.model.clone(), Vec::new());
        predictions.load(&window).unwrap();
        predictions.load(&window).unwrap();
        let bytes = std::fs::read(predictions.cache.prediction_path(0)).unwrap();
        assert_eq!(predictions.files().unwrap(), vec![WindowFile::of(&bytes)]);
        write_prediction(&predictions.cache.prediction_path(0), &one_pixel(6.0)).unwrap();
        let message = predictions.load(&window).unwrap_err().to_string();
        assert!(
            message.contains("w00000.npz") && message.contains("changed during the run"),
            "{message}"
        );
        std::fs::remove_dir_all(&run_dir).unwrap();
    }
}
