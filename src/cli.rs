//! Arguments, dispatch, output and exit codes. Data goes to stdout or files, progress and
//! messages to stderr. Exit codes: 0 success, 1 the work failed, 2 bad usage or bad input.

mod eval;
mod export;
mod ingest_mcap;
mod ingest_nuscenes;
mod ingest_video;
mod ingest_waymo;
mod reconstruct;

use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use talo::synth::{Rig, SynthOptions};

const EXIT_CODES: &str = "Exit codes: 0 success, 1 the work failed (a solver diverged, a model failed), 2 bad usage or bad input.";

#[derive(Parser)]
#[command(name = "talo", version, about = "Globally consistent online 3D reconstruction from multi-camera driving recordings", after_help = EXIT_CODES)]
struct Cli {
    /// Print no progress bars or messages on stderr (errors are still printed).
    #[arg(long, short, global = true)]
    quiet: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
// Parsed once per process.
#[allow(clippy::large_enum_variant)]
enum Command {
    /// Synthesise a driving scene with exact ground truth (images, depth, LiDAR, poses).
    #[command(after_help = "Example:\n  talo synth -o street --rig nuscenes6 --frames 20 --seed 7")]
    Synth {
        /// Scene folder to write.
        #[arg(short, long)]
        output: PathBuf,
        /// Camera rig.
        #[arg(long, value_enum, default_value = "waymo5")]
        rig: Rig,
        /// Number of frames.
        #[arg(long, default_value_t = SynthOptions::default().frames)]
        frames: u32,
        /// Frame rate in Hz.
        #[arg(long, default_value_t = SynthOptions::default().hz)]
        hz: f64,
        /// Seed of the street layout and the route.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Image width in pixels.
        #[arg(long, default_value_t = SynthOptions::default().width)]
        width: u32,
        /// Image height in pixels.
        #[arg(long, default_value_t = SynthOptions::default().height)]
        height: u32,
        /// Write no LiDAR sweeps.
        #[arg(long)]
        no_lidar: bool,
    },
    /// Convert a dataset's recording into a scene folder (README "Scene folders";
    /// schemas/scene.schema.json).
    #[command(subcommand)]
    Ingest(Ingest),
    /// Check a scene folder against the schema and its files; one line per problem.
    #[command(after_help = "Example:\n  talo validate street")]
    Validate {
        /// Scene folder.
        scene_dir: PathBuf,
    },
    /// Reconstruct a scene: plan the windows (paper eq. 1), predict each one (an ONNX model with
    /// --model, the simulator with --simulate, or imported with --predictions), cache them, align
    /// them and write the run folder RUN_DIR (run.json, trajectories, map.ply).
    #[command(after_help = reconstruct::EXAMPLES)]
    Reconstruct(reconstruct::ReconstructArgs),
    /// Evaluate runs or TUM/PLY/LAS files against ground truth: ATE, RTE, RRE, accuracy,
    /// completeness, Chamfer, F-score, and for synthetic scenes the per-point truth error.
    #[command(after_help = eval::EXAMPLES)]
    Eval(eval::EvalArgs),
    /// Export a run's trajectories and map for downstream tools: TUM, KITTI, PLY, LAS 1.4, COLMAP
    /// (text or binary), nerfstudio transforms.json, a Foxglove recording (MCAP).
    #[command(after_help = export::EXAMPLES)]
    Export(export::ExportArgs),
    /// Run the main job on the embedded default: synthesise a street scene, reconstruct it with the
    /// simulated model and TALO, evaluate against its ground truth (no download needed).
    #[command(after_help = "Example:\n  talo demo /tmp/talo-demo")]
    Demo {
        /// Folder for everything the demo writes.
        out_dir: PathBuf,
    },
}

/// `talo ingest SOURCE`: one subcommand per source.
#[derive(Subcommand)]
enum Ingest {
    /// A Waymo Open Dataset segment: v2 parquet components or a v1 TFRecord.
    #[command(after_help = ingest_waymo::EXAMPLES)]
    Waymo(ingest_waymo::WaymoArgs),
    /// A nuScenes scene (or all of a version's scenes, or their list).
    #[command(after_help = ingest_nuscenes::EXAMPLES)]
    Nuscenes(ingest_nuscenes::NuscenesArgs),
    /// A folder of frames or a video file (through ffmpeg), or several synchronised cameras;
    /// intrinsics and poses unknown unless given.
    #[command(after_help = ingest_video::EXAMPLES)]
    Video(ingest_video::VideoArgs),
    /// A Foxglove (protobuf) or ROS 2 (CDR) MCAP recording: images, calibrations, TF; or --list
    /// its topics.
    #[command(after_help = ingest_mcap::EXAMPLES)]
    Mcap(ingest_mcap::McapArgs),
}

pub fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("error: {error}");
            ExitCode::from(error.exit_code() as u8)
        }
    }
}

fn run(cli: Cli) -> talo::Result<()> {
    let quiet = cli.quiet;
    match cli.command {
        Command::Synth {
            output,
            rig,
            frames,
            hz,
            seed,
            width,
            height,
            no_lidar,
        } => {
            let options = SynthOptions {
                rig,
                frames,
                hz,
                seed,
                width,
                height,
                lidar: !no_lidar,
            };
            let progress = progress_bar(quiet, "synth");
            let scene = talo::synth::synthesize(&options, &output, &progress)?;
            progress.finish_and_clear();
            say(
                quiet,
                &format!(
                    "wrote {}: {} cameras, {} frames",
                    output.display(),
                    scene.cameras.len(),
                    scene.frames.len()
                ),
            );
        }
        Command::Validate { scene_dir } => {
            let scene = talo::scene::validate_scene(&scene_dir)?;
            println!(
                "{}: valid scene, {} cameras, {} frames",
                scene_dir.display(),
                scene.cameras.len(),
                scene.frames.len()
            );
        }
        Command::Demo { out_dir } => {
            let progress = progress_bar(quiet, "demo");
            let outputs = talo::demo::run(&out_dir, &progress)?;
            progress.finish_and_clear();
            print!("{}", talo::eval::format_report(&outputs.report));
            println!("scene:      {}", outputs.scene_dir.display());
            println!(
                "run:        {} (run.json, trajectory.tum, cameras/, map.ply, metrics.json)",
                outputs.run_dir.display()
            );
        }
        Command::Ingest(Ingest::Waymo(args)) => ingest_waymo::run(args, quiet)?,
        Command::Ingest(Ingest::Nuscenes(args)) => ingest_nuscenes::run(args, quiet)?,
        Command::Ingest(Ingest::Video(args)) => ingest_video::run(args, quiet)?,
        Command::Ingest(Ingest::Mcap(args)) => ingest_mcap::run(args, quiet)?,
        Command::Eval(args) => eval::run(args, quiet)?,
        Command::Export(args) => {
            crate::keep_freed_memory();
            export::run(args, quiet)?
        }
        Command::Reconstruct(args) => {
            match args.drop_windows {
                true => crate::one_arena_per_core(),
                false => crate::keep_freed_memory(),
            }
            reconstruct::run(args, quiet)?
        }
    }
    Ok(())
}

/// A progress bar on stderr, hidden with `--quiet` or when stderr is not a terminal.
fn progress_bar(quiet: bool, label: &str) -> ProgressBar {
    if quiet || !std::io::stderr().is_terminal() {
        return ProgressBar::with_draw_target(None, ProgressDrawTarget::hidden());
    }
    let bar = ProgressBar::new(0).with_prefix(label.to_string());
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} {elapsed_precise} eta {eta}")
            .expect("a valid template"),
    );
    bar
}

/// A message on stderr unless `--quiet`.
fn say(quiet: bool, message: &str) {
    if !quiet {
        eprintln!("{message}");
    }
}
