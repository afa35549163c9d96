//! `talo reconstruct`: its arguments, turned into `talo::reconstruct::ReconstructOptions`.

use std::path::PathBuf;

use clap::ArgGroup;

use talo::align::{Sim3Config, Sl4Config, TaloConfig};
use talo::model::NetworkSize;
use talo::model::onnx::{Device, ImageMode, ModelKind, OnnxSettings};
use talo::model::simulated::{Case, SimulatedSettings, Span};
use talo::reconstruct::{AlignMethod, PredictionSource, ReconstructOptions};
use talo::window::{DEFAULT_WINDOW_NEW, DEFAULT_WINDOW_OVERLAP, FrameRange, ScheduleOptions};

use super::{progress_bar, say};

pub const EXAMPLES: &str = "Examples:
  talo synth -o street --frames 12
  talo reconstruct street -o street-run --simulate case3 --sim-seed 1
  talo reconstruct street -o front-run --simulate case1 --cameras FRONT,FRONT_LEFT --frames 0..8
  talo reconstruct street -o imported --predictions gpu-job/windows
  talo reconstruct street -o street-sim3 --predictions street-run/windows --align sim3
  talo reconstruct street -o street-vggt --model vggt.onnx --model-kind vggt --sky-model skyseg.onnx
  talo reconstruct growing-scene -o live --simulate case3 --follow --until-frames 40 --stream
  talo reconstruct hour-long-drive -o drive-run --simulate case3 --drop-windows

A re-run into the same run folder reuses its cached windows (RUN_DIR/windows/) when the scene,
schedule and model settings are the same, and refuses, naming what differs, when they are not.
Prediction files are described in schemas/predictions.md.";

/// `talo reconstruct` arguments.
#[derive(clap::Args)]
#[command(group(ArgGroup::new("source").required(true).args(["simulate", "predictions", "model"])))]
pub struct ReconstructArgs {
    /// Scene folder to reconstruct.
    scene_dir: PathBuf,
    /// Run folder to write (run.json, windows/).
    #[arg(short, long, value_name = "RUN_DIR")]
    output: PathBuf,
    /// Predict with the simulated foundation model (synthetic scenes only): case1 = scale, depth
    /// and pose noise; case2 = plus focal-length errors; case3 = plus non-linear depth distortion.
    #[arg(long, value_enum)]
    simulate: Option<Case>,
    /// Import predictions made elsewhere: DIR/w00000.npz, w00001.npz, … one per window in
    /// schedule order (schemas/predictions.md).
    #[arg(long, value_name = "DIR")]
    predictions: Option<PathBuf>,
    /// Predict with a foundation model's ONNX export (`--model-kind` says which model it is; the
    /// ONNX Runtime library is found through --ort-lib, ORT_DYLIB_PATH or the onnxruntime Python
    /// package). External data (FILE.onnx_data) must sit beside it.
    #[arg(long, value_name = "FILE.onnx", requires = "model_kind")]
    model: Option<PathBuf>,
    /// New frames per window, L (paper eq. 1).
    #[arg(long, value_name = "L", default_value_t = DEFAULT_WINDOW_NEW)]
    window_new: usize,
    /// Frames each window shares with the previous one, O ≤ L (paper eq. 1).
    #[arg(long, value_name = "O", default_value_t = DEFAULT_WINDOW_OVERLAP)]
    window_overlap: usize,
    /// Cameras to use, comma-separated, in this order; the first is the reference camera
    /// [default: every camera, in the scene's order].
    #[arg(long, value_name = "NAMES", value_delimiter = ',')]
    cameras: Option<Vec<String>>,
    /// Scene frames to use: A..B (B excluded), A..=B, A.. or ..B [default: all].
    #[arg(long, value_name = "RANGE")]
    frames: Option<FrameRange>,
    /// The predictions are metric: the simulator draws no window scale; imported predictions and
    /// ONNX models are declared metric (MapAnything always is).
    #[arg(long)]
    metric: bool,
    /// Print one JSON line per window on stdout as soon as it is aligned: `window`, the `frames` it
    /// adds (`frame`, `timestamp_ns`, the reference camera's `T_world_from_camera` as the window
    /// places it, before rig averaging), `scale`, `control_points` (`propagated`, `created`) and
    /// `latency_ms` (the alignment's time on it).
    #[arg(long)]
    stream: bool,
    /// Follow a scene folder that grows: read its scene.json again as frames are appended (each
    /// version written whole, e.g. renamed into place) and predict and align each window as soon
    /// as its frames are there, until --until-frames or until stopped: Ctrl-C (or SIGTERM) starts
    /// no further window and finishes the run folder as a run of the frames aligned so far (a
    /// second one ends talo at once). Use with --stream to see each window's poses as it is
    /// aligned. Example: --follow --until-frames 40 --stream
    #[arg(long, conflicts_with = "predictions")]
    follow: bool,
    /// With --follow: stop once the scene has N frames (of --frames) and finish the run folder as
    /// a run of those frames would be (trajectories, map.ply, alignment.json). Example: --until-frames 40
    #[arg(long, value_name = "N", requires = "follow", value_parser = clap::value_parser!(u64).range(1..))]
    until_frames: Option<u64>,
    /// Keep no window predictions: predict each window when the alignment reaches it and remove
    /// its file from RUN_DIR/windows/ once read, so that the run folder's disk use stays flat
    /// however long the drive (the outputs aside). `talo export` and eval's truth error, which
    /// re-derive the map's points from the windows, then have none to read; a re-run predicts
    /// them again.
    #[arg(long, conflicts_with = "predictions")]
    pub drop_windows: bool,
    #[command(flatten)]
    sim: SimArgs,
    #[command(flatten)]
    onnx: OnnxArgs,
    #[command(flatten)]
    align: AlignArgs,
}

/// The ONNX model's options (DESIGN.md §8).
#[derive(clap::Args)]
#[command(next_help_heading = "ONNX model (with --model)")]
struct OnnxArgs {
    /// Which model the export is: vggt (the public akretz/VGGT-1B-onnx names), pi3 or
    /// mapanything (schemas/models.md has each contract).
    #[arg(long, value_enum, value_name = "KIND")]
    model_kind: Option<ModelKind>,
    /// The ONNX Runtime library (libonnxruntime.so) [default: ORT_DYLIB_PATH, else the
    /// onnxruntime Python package's].
    #[arg(long, value_name = "PATH")]
    ort_lib: Option<PathBuf>,
    /// Intra-op threads; 0 = one per core.
    #[arg(long, value_name = "N", default_value_t = 0)]
    threads: usize,
    /// Execution provider.
    #[arg(long, value_enum, default_value = "cpu")]
    ep: Device,
    /// VGGT's preprocessing: crop (518 wide, centre-cropped to 518 high) or pad (white, to
    /// 518×518) [default: pad for an export with a fixed 518×518 input, else crop].
    #[arg(long, value_enum, value_name = "MODE")]
    image_mode: Option<ImageMode>,
    /// π³'s pixel budget per image (sides multiples of 14).
    #[arg(long, value_name = "PIXELS", default_value_t = talo::model::onnx::preprocess::DEFAULT_PIXEL_LIMIT)]
    pixel_limit: usize,
    /// MapAnything: the export normalises its input itself, so talo feeds RGB in [0, 1] instead of
    /// ImageNet-normalised values.
    #[arg(long)]
    input_normalized: bool,
    /// A sky-segmentation export (skyseg.onnx: [1, 3, 320, 320] in, a score map out) whose sky
    /// pixels get confidence 0; masks are cached in RUN_DIR/sky/.
    #[arg(long, value_name = "FILE.onnx")]
    sky_model: Option<PathBuf>,
}

impl OnnxArgs {
    /// The first ONNX option given on the command line, if any.
    fn first_given(&self) -> Option<&'static str> {
        [
            (self.model_kind.is_some(), "--model-kind"),
            (self.ort_lib.is_some(), "--ort-lib"),
            (self.threads != 0, "--threads"),
            (self.ep != Device::Cpu, "--ep"),
            (self.image_mode.is_some(), "--image-mode"),
            (
                self.pixel_limit != talo::model::onnx::preprocess::DEFAULT_PIXEL_LIMIT,
                "--pixel-limit",
            ),
            (self.input_normalized, "--input-normalized"),
            (self.sky_model.is_some(), "--sky-model"),
        ]
        .into_iter()
        .find_map(|(given, name)| given.then_some(name))
    }

    fn settings(&self, model: PathBuf, metric: bool) -> talo::Result<OnnxSettings> {
        let kind = self.model_kind.ok_or_else(|| {
            talo::Error::Input(
                "reconstruct: --model needs --model-kind vggt|pi3|mapanything".into(),
            )
        })?;
        Ok(OnnxSettings {
            image_mode: self.image_mode,
            pixel_limit: self.pixel_limit,
            input_normalized: self.input_normalized,
            metric,
            sky_model: self.sky_model.clone(),
            library: self.ort_lib.clone(),
            threads: self.threads,
            device: self.ep,
            ..OnnxSettings::new(model, kind)
        })
    }
}

/// How the windows are aligned (DESIGN.md §5; defaults are the paper's).
#[derive(clap::Args)]
#[command(next_help_heading = "Alignment")]
struct AlignArgs {
    /// Alignment: talo (TPS on propagated control points), sim3 (VGGT-Long) or sl4 (VGGT-SLAM).
    #[arg(long, value_enum, default_value = "talo")]
    align: Method,
    /// Points at or above this percentile of a window's non-zero confidences are used.
    #[arg(long, value_name = "P", default_value_t = 60.0)]
    confidence_percentile: f64,
    /// Do not average each camera's pose relative to the reference camera over the windows, nor
    /// pool each frame's pose over its images and the windows that predicted it (the paper's
    /// poses: each frame's reference image, in the window in which the frame is new).
    #[arg(long)]
    no_rig_averaging: bool,
    /// TALO: which images two windows share the registration averages: all-images (robustly
    /// averaged) or reference (the reference camera's, as in the paper).
    #[arg(long, value_enum, value_name = "WHICH", default_value = "all-images")]
    registration: talo::align::Registration,
    /// TALO: when to fit the TPS deformations: final (each submap once, as soon as its control
    /// points are final), online (also the three newest after every window), every:N, or never
    /// (registration alone). All but never give the same map.
    #[arg(long, value_name = "WHEN", default_value = "final")]
    tps_at: talo::align::TpsSchedule,
    /// TALO: TPS kernel centres per submap, fitted in least squares to all its control points; 0 =
    /// the exact solve with a centre at every control point.
    #[arg(long, value_name = "N", default_value_t = 512)]
    tps_centres: usize,
    /// TALO: spacing of the lattice the deformation is applied through, in control-point cells; 0 =
    /// evaluate the spline at every point.
    #[arg(long, value_name = "CELLS", default_value_t = 1.0)]
    tps_lattice: f64,
    /// TALO: bending-energy weight λ of the TPS (paper eq. 7).
    #[arg(long, value_name = "LAMBDA", default_value_t = 1e-3)]
    tps_lambda: f64,
    /// Sim(3): Huber threshold in VGGT's normalised units (times the mean distance of the previous
    /// window's confident points from its first camera, which VGGT normalises to 1).
    #[arg(long, value_name = "D", default_value_t = 0.1)]
    huber_delta: f64,
    /// Sim(3): reweighting iterations.
    #[arg(long, value_name = "N", default_value_t = 10)]
    irls_iterations: usize,
    /// SL(4): RANSAC hypotheses per window pair.
    #[arg(long, value_name = "N", default_value_t = 300)]
    ransac_hypotheses: usize,
    /// SL(4): inlier distance in VGGT's normalised units (times the mean distance of the previous
    /// window's confident points from its first camera, which VGGT normalises to 1).
    #[arg(long, value_name = "D", default_value_t = 0.01)]
    inlier_threshold: f64,
    /// SL(4): seed of the RANSAC samples.
    #[arg(long, value_name = "SEED", default_value_t = 0)]
    ransac_seed: u64,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum Method {
    Talo,
    Sim3,
    Sl4,
}

impl AlignArgs {
    fn method(&self) -> AlignMethod {
        let rig_averaging = !self.no_rig_averaging;
        match self.align {
            Method::Talo => AlignMethod::Talo(TaloConfig {
                confidence_percentile: self.confidence_percentile,
                tps_at: self.tps_at,
                tps_centres: (self.tps_centres > 0).then_some(self.tps_centres),
                tps_lattice_cells: self.tps_lattice,
                tps_lambda: self.tps_lambda,
                rig_averaging,
                registration: self.registration,
                ..TaloConfig::default()
            }),
            Method::Sim3 => AlignMethod::Sim3(Sim3Config {
                confidence_percentile: self.confidence_percentile,
                huber_delta: self.huber_delta,
                iterations: self.irls_iterations,
                rig_averaging,
                ..Sim3Config::default()
            }),
            Method::Sl4 => AlignMethod::Sl4(Sl4Config {
                confidence_percentile: self.confidence_percentile,
                hypotheses: self.ransac_hypotheses,
                inlier_threshold: self.inlier_threshold,
                seed: self.ransac_seed,
                rig_averaging,
                ..Sl4Config::default()
            }),
        }
    }
}

/// The simulator's magnitudes; each defaults to the chosen case's value (DESIGN.md §6).
#[derive(clap::Args)]
#[command(next_help_heading = "Simulated model (with --simulate)")]
struct SimArgs {
    /// Network resolution: auto (518 wide, the height keeping the reference camera's aspect
    /// ratio, a multiple of 14) or WxH [default: auto].
    #[arg(long, value_name = "SIZE")]
    network_size: Option<NetworkSize>,
    /// Seed of every random draw of the simulator [default: 0].
    #[arg(long, value_name = "SEED")]
    sim_seed: Option<u64>,
    /// Window scale (model units per metre), drawn log-uniformly per window [default: 0.3..3].
    #[arg(long, value_name = "MIN..MAX")]
    sim_scale: Option<Span>,
    /// Rotation error of each image's pose, degrees about a random axis [default: 0.1..0.3].
    #[arg(long, value_name = "MIN..MAX")]
    sim_rotation_noise_deg: Option<Span>,
    /// Camera-centre error of each image's pose, metres [default: 0.05..0.15].
    #[arg(long, value_name = "MIN..MAX")]
    sim_translation_noise_m: Option<Span>,
    /// Relative focal-length error per window and camera, random sign [default: 0 for case1,
    /// 0.03..0.08 for case2 and case3].
    #[arg(long, value_name = "MIN..MAX")]
    sim_focal_error: Option<Span>,
    /// Largest relative depth bias, varying with distance and image position, opposite in
    /// neighbouring cameras [default: 0 for case1 and case2, 0.08 for case3].
    #[arg(long, value_name = "FRACTION")]
    sim_depth_bias: Option<f64>,
    /// Rotation of the depth-bias pattern from one window to the next, degrees [default: 30].
    #[arg(long, value_name = "DEG")]
    sim_depth_bias_drift_deg: Option<f64>,
    /// Standard deviation of the per-pixel relative depth noise [default: 0.0075].
    #[arg(long, value_name = "FRACTION")]
    sim_depth_noise: Option<f64>,
    /// RMS displacement of each window's points by a smooth 3D field drawn independently for
    /// every window (alike in all its cameras), as a fraction of the distance from the window's
    /// nearest camera; 0 = off [default: 0 for case1 and case2, 0.02 for case3].
    #[arg(long, value_name = "FRACTION")]
    sim_window_distortion: Option<f64>,
    /// Fraction of pixels with a gross depth error (a factor of 2^±¼ to 2^±1) [default: 0.005].
    #[arg(long, value_name = "FRACTION")]
    sim_outliers: Option<f64>,
    /// Factor on an outlier pixel's confidence, drawn log-uniformly per pixel; 1 = unchanged
    /// [default: 0.9..1].
    #[arg(long, value_name = "MIN..MAX")]
    sim_outlier_conf: Option<Span>,
    /// Fraction of pixels marked invalid (confidence 0), besides the sky [default: 0].
    #[arg(long, value_name = "FRACTION")]
    sim_invalid: Option<f64>,
    /// Confidence falls as exp(-depth / D) with the true depth; 0 = off [default: 50].
    #[arg(long, value_name = "D")]
    sim_conf_distance_m: Option<f64>,
    /// Confidence falls as exp(-e / E) with the injected relative depth error e; 0 = off
    /// [default: 0.1].
    #[arg(long, value_name = "E")]
    sim_conf_error: Option<f64>,
}

impl SimArgs {
    /// The first simulator option given on the command line, if any.
    fn first_given(&self) -> Option<&'static str> {
        [
            (self.network_size.is_some(), "--network-size"),
            (self.sim_seed.is_some(), "--sim-seed"),
            (self.sim_scale.is_some(), "--sim-scale"),
            (
                self.sim_rotation_noise_deg.is_some(),
                "--sim-rotation-noise-deg",
            ),
            (
                self.sim_translation_noise_m.is_some(),
                "--sim-translation-noise-m",
            ),
            (self.sim_focal_error.is_some(), "--sim-focal-error"),
            (self.sim_depth_bias.is_some(), "--sim-depth-bias"),
            (
                self.sim_depth_bias_drift_deg.is_some(),
                "--sim-depth-bias-drift-deg",
            ),
            (self.sim_depth_noise.is_some(), "--sim-depth-noise"),
            (
                self.sim_window_distortion.is_some(),
                "--sim-window-distortion",
            ),
            (self.sim_outliers.is_some(), "--sim-outliers"),
            (self.sim_outlier_conf.is_some(), "--sim-outlier-conf"),
            (self.sim_invalid.is_some(), "--sim-invalid"),
            (self.sim_conf_distance_m.is_some(), "--sim-conf-distance-m"),
            (self.sim_conf_error.is_some(), "--sim-conf-error"),
        ]
        .into_iter()
        .find_map(|(given, name)| given.then_some(name))
    }

    fn settings(&self, case: Case, metric: bool) -> SimulatedSettings {
        let mut s = SimulatedSettings::for_case(case);
        s.seed = self.sim_seed.unwrap_or(0);
        s.metric = metric;
        s.network = self.network_size.unwrap_or_default();
        let set = |field: &mut f64, value: Option<f64>| {
            if let Some(v) = value {
                *field = v;
            }
        };
        s.scale = self.sim_scale.unwrap_or(s.scale);
        s.rotation_noise_deg = self.sim_rotation_noise_deg.unwrap_or(s.rotation_noise_deg);
        s.translation_noise_m = self
            .sim_translation_noise_m
            .unwrap_or(s.translation_noise_m);
        s.focal_error = self.sim_focal_error.unwrap_or(s.focal_error);
        set(&mut s.depth_bias, self.sim_depth_bias);
        set(&mut s.depth_bias_drift_deg, self.sim_depth_bias_drift_deg);
        set(&mut s.depth_noise, self.sim_depth_noise);
        set(&mut s.window_distortion, self.sim_window_distortion);
        set(&mut s.outlier_fraction, self.sim_outliers);
        s.outlier_conf = self.sim_outlier_conf.unwrap_or(s.outlier_conf);
        set(&mut s.invalid_fraction, self.sim_invalid);
        set(&mut s.conf_distance_m, self.sim_conf_distance_m);
        set(&mut s.conf_error, self.sim_conf_error);
        s
    }
}

/// Runs `talo reconstruct` and reports what it wrote on stderr.
pub fn run(args: ReconstructArgs, quiet: bool) -> talo::Result<()> {
    if let (None, Some(option)) = (args.simulate, args.sim.first_given()) {
        return Err(talo::Error::Input(format!(
            "reconstruct: {option} is an option of the simulated model (expected it with --simulate)"
        )));
    }
    if let (None, Some(option)) = (&args.model, args.onnx.first_given()) {
        return Err(talo::Error::Input(format!(
            "reconstruct: {option} is an option of the ONNX model (expected it with --model)"
        )));
    }
    let source = match (args.simulate, args.predictions, args.model) {
        (Some(case), _, _) => PredictionSource::Simulate(args.sim.settings(case, args.metric)),
        (None, Some(dir), _) => PredictionSource::Import {
            dir,
            metric: args.metric,
        },
        (None, None, Some(model)) => {
            PredictionSource::Onnx(args.onnx.settings(model, args.metric)?)
        }
        (None, None, None) => {
            return Err(talo::Error::Input(
                "reconstruct: give --simulate CASE, --predictions DIR or --model FILE.onnx".into(),
            ));
        }
    };
    let options = ReconstructOptions {
        scene_dir: args.scene_dir,
        run_dir: args.output,
        source,
        schedule: ScheduleOptions {
            window_new: args.window_new,
            window_overlap: args.window_overlap,
            cameras: args.cameras,
            frames: args.frames.unwrap_or_default(),
        },
        align: args.align.method(),
        stream: args.stream,
        follow: args.follow.then_some(talo::reconstruct::Follow {
            until_frames: args.until_frames.map(|n| n as usize),
        }),
        drop_windows: args.drop_windows,
    };
    if options.follow.is_some() {
        talo::reconstruct::stop_following_on_signals();
    }
    let progress = progress_bar(quiet, "windows");
    let manifest = talo::reconstruct::run(&options, &progress)?;
    progress.finish_and_clear();
    // The alignment's fallbacks (recorded in run.json) are worth seeing even with --quiet.
    let warnings = manifest
        .alignment
        .as_ref()
        .and_then(|a| a.stats["warnings"].as_array());
    for warning in warnings.into_iter().flatten().filter_map(|w| w.as_str()) {
        eprintln!("warning: {warning}");
    }
    let reused = manifest.windows.iter().filter(|w| w.cached).count();
    let (height, width) = manifest
        .windows
        .first()
        .map_or((0, 0), |w| (w.height, w.width));
    say(
        quiet,
        &format!(
            "wrote {}: {} windows over {} frames × {} cameras at {width}×{height} ({reused} reused from the cache)",
            options.run_dir.join(talo::run::RUN_MANIFEST).display(),
            manifest.windows.len(),
            manifest.frames.len(),
            manifest.cameras.len(),
        ),
    );
    Ok(())
}
