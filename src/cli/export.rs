//! `talo export`: its arguments, turned into `talo::export::ExportOptions`.

use std::path::PathBuf;

use talo::export::{CameraSelection, ExportOptions, FrameRange, PointFilter, Target};

use super::{progress_bar, say};

pub const EXAMPLES: &str = "Examples:
  talo export street-run --tum - | head
  talo export street-run --tum traj.tum --kitti traj.kitti --cameras FRONT
  talo export street-run --tum per-camera/ --cameras all
  talo export street-run --ply map.ply --ascii --ply-indices --frames 0..8 --max-depth 40
  talo export street-run --las map.las --voxel 0.05 --min-conf 80
  talo export street-run --colmap colmap/ --nerfstudio ns/
  talo export street-run --mcap street.mcap --voxel 0.1
  talo export street-run --las gt.las --tum gt.tum --metric-from-gt

Everything is re-derived from RUN_DIR's alignment.json and cached windows (RUN_DIR/windows/);
nothing is written unless every output could be made.";

/// `talo export` arguments.
#[derive(clap::Args)]
pub struct ExportArgs {
    /// Run folder made by `talo reconstruct` (run.json, alignment.json, windows/).
    run_dir: PathBuf,
    /// TUM trajectory `t tx ty tz qx qy qz qw` of the reference camera (or the one camera named by
    /// --cameras); a folder of CAMERA.tum files with `--cameras all` or several cameras; `-` for
    /// stdout. Example: --tum traj.tum
    #[arg(long, value_name = "FILE")]
    tum: Option<String>,
    /// KITTI trajectory, the 3×4 T_world_from_camera in 12 numbers per line; cameras as for --tum;
    /// `-` for stdout. Example: --kitti poses.txt
    #[arg(long, value_name = "FILE")]
    kitti: Option<String>,
    /// PLY point cloud: x y z float, red green blue uchar, confidence float; binary little-endian
    /// unless --ascii; `-` for stdout. Example: --ply map.ply
    #[arg(long, value_name = "FILE")]
    ply: Option<String>,
    /// Write the PLY as ASCII. Example: --ply map.ply --ascii
    #[arg(long, requires = "ply")]
    ascii: bool,
    /// Add `frame` and `camera` (scene indices) uint properties to the PLY. Example: --ply-indices
    #[arg(long, requires = "ply")]
    ply_indices: bool,
    /// LAS 1.4 point cloud (point format 7: RGB and GPS time = frame time, millimetre precision,
    /// coordinate system noted in a `talo` VLR); `-` for stdout. Example: --las map.las
    #[arg(long, value_name = "FILE")]
    las: Option<String>,
    /// COLMAP model folder: cameras (PINHOLE), images, points3D (voxelised map), as text or
    /// binary files (--colmap-format). Example: --colmap colmap/
    #[arg(long, value_name = "DIR")]
    colmap: Option<PathBuf>,
    /// COLMAP files: txt (cameras.txt, images.txt, points3D.txt) or bin (cameras.bin, images.bin,
    /// points3D.bin, as splatting trainers load them). Example: --colmap sparse/0 --colmap-format bin
    #[arg(
        long,
        value_name = "FORMAT",
        default_value = "txt",
        requires = "colmap"
    )]
    colmap_format: talo::export::ColmapFormat,
    /// nerfstudio folder: transforms.json (OpenGL camera-to-world, per-frame intrinsics) and
    /// sparse_pc.ply. Example: --nerfstudio ns/
    #[arg(long, value_name = "DIR")]
    nerfstudio: Option<PathBuf>,
    /// Foxglove recording: per frame at its time, the camera poses (/tf), each camera's image and
    /// calibration, the frame's points (/map) and the trajectory so far; the ground-truth poses as
    /// a second tree when the scene has them. Open it in Foxglove; `-` for stdout. Example: --mcap
    /// street.mcap
    #[arg(long, value_name = "FILE")]
    mcap: Option<String>,
    /// Cameras: `all`, or names separated by commas. Trajectories: which cameras (default the
    /// reference camera); points: whose points are kept (default all). Example: --cameras FRONT,SIDE_LEFT
    #[arg(long, value_name = "all|NAME,…")]
    cameras: Option<String>,
    /// One point per voxel of this size in world units (metres for metric runs), position and colour
    /// averaged. Example: --voxel 0.05
    #[arg(long, value_name = "M")]
    voxel: Option<f64>,
    /// Keep points at or above this percentile (0–100) of each window's confidences instead of the
    /// run's own threshold; at or above the run's `--confidence-percentile` (60), the pixels its
    /// cache keeps. Example: --min-conf 80
    #[arg(long, value_name = "PERCENTILE")]
    min_conf: Option<f64>,
    /// Keep the points of scene frames A..B (B exclusive; either end may be left open). Example: --frames 0..8
    #[arg(long, value_name = "A..B")]
    frames: Option<FrameRange>,
    /// Drop points farther than this along their camera's optical axis. Example: --max-depth 40
    #[arg(long, value_name = "M")]
    max_depth: Option<f64>,
    /// Voxel size for COLMAP's points3D.txt and nerfstudio's cloud when --voxel is not given.
    /// Example: --model-voxel 0.2
    #[arg(long, value_name = "M", default_value_t = 0.1)]
    model_voxel: f64,
    /// Scale and align every output into the scene's ground-truth world with the Sim(3) that maps
    /// the reference camera's centres onto the ground-truth ones (scenes with ground truth).
    /// Example: --metric-from-gt
    #[arg(long)]
    metric_from_gt: bool,
}

pub fn run(args: ExportArgs, quiet: bool) -> talo::Result<()> {
    let usage = |m: String| talo::Error::Input(m);
    if let Some(p) = args.min_conf
        && !(0.0..=100.0).contains(&p)
    {
        return Err(usage(format!(
            "--min-conf: expected a percentile from 0 to 100, got {p}"
        )));
    }
    for (name, value) in [
        ("--voxel", args.voxel),
        ("--max-depth", args.max_depth),
        ("--model-voxel", Some(args.model_voxel)),
    ] {
        if let Some(v) = value
            && !(v > 0.0 && v.is_finite())
        {
            return Err(usage(format!(
                "{name}: expected a positive size in metres, got {v}"
            )));
        }
    }
    let stdout_targets = [&args.tum, &args.kitti, &args.ply, &args.las, &args.mcap]
        .iter()
        .filter(|t| t.as_deref() == Some("-"))
        .count();
    if stdout_targets > 1 {
        return Err(usage("only one output can go to stdout (`-`)".into()));
    }
    let outputs = [
        args.tum.is_some(),
        args.kitti.is_some(),
        args.ply.is_some(),
        args.las.is_some(),
        args.colmap.is_some(),
        args.nerfstudio.is_some(),
        args.mcap.is_some(),
    ];
    if !outputs.contains(&true) {
        return Err(usage("nothing to export: give at least one of --tum, --kitti, --ply, --las, --colmap, --nerfstudio, --mcap".into()));
    }
    let cameras = match args.cameras.as_deref() {
        None => CameraSelection::Reference,
        Some("all") => CameraSelection::All,
        Some(list) => {
            let names: Vec<String> = list
                .split(',')
                .map(|s| s.trim().to_string())
                .filter(|s| !s.is_empty())
                .collect();
            if names.is_empty() {
                return Err(usage(format!(
                    "--cameras {list:?}: no camera names (expected `all` or names separated by commas)"
                )));
            }
            CameraSelection::Named(names)
        }
    };
    let options = ExportOptions {
        tum: args.tum.as_deref().map(Target::parse),
        kitti: args.kitti.as_deref().map(Target::parse),
        ply: args.ply.as_deref().map(Target::parse),
        ply_ascii: args.ascii,
        ply_indices: args.ply_indices,
        las: args.las.as_deref().map(Target::parse),
        colmap: args.colmap,
        colmap_format: args.colmap_format,
        nerfstudio: args.nerfstudio,
        mcap: args.mcap.as_deref().map(Target::parse),
        cameras: cameras.clone(),
        filter: PointFilter {
            voxel_m: args.voxel,
            min_conf_percentile: args.min_conf,
            frames: args.frames.unwrap_or_default(),
            cameras,
            max_depth_m: args.max_depth,
        },
        model_voxel_m: args.model_voxel,
        metric_from_gt: args.metric_from_gt,
    };
    let progress = progress_bar(quiet, "export");
    let summary = talo::export::export(
        &args.run_dir,
        &options,
        &progress,
        &mut std::io::stdout().lock(),
    )?;
    progress.finish_and_clear();
    if let Some(sim) = &summary.metric_from_gt {
        say(quiet, &format!("--metric-from-gt: scale {:.6}", sim.scale));
    }
    let written = summary
        .files
        .iter()
        .map(|p| p.display().to_string())
        .collect::<Vec<_>>()
        .join(", ");
    say(
        quiet,
        &format!(
            "exported {} poses, {} points: {}",
            summary.poses,
            summary.points,
            if written.is_empty() {
                "stdout".into()
            } else {
                written
            }
        ),
    );
    Ok(())
}
