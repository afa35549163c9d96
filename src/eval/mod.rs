//! `talo eval`: evaluation against ground truth with the paper's metrics (DESIGN.md §7, paper
//! §4.1). The trajectory of the reference camera (or of every camera) is aligned to the ground
//! truth by Umeyama and scored by ATE, RTE and RRE ([`trajectory`]); the map, carried by the same
//! alignment, is scored against the LiDAR points the used cameras see by accuracy, completeness
//! and Chamfer distance, and beside them by precision, recall and F-score at distance thresholds,
//! optionally within a range of the trajectory ([`geometry`], [`ground_truth`]), and for synthetic
//! scenes by the per-point truth error ([`truth`]). Inputs are a talo run folder (the scene
//! recorded in `run.json`, or another) or standalone TUM and PLY/LAS files from any tool; results
//! are a [`Report`] (also `metrics.json` in the run folder), rendered as text or comparison tables
//! ([`report`]) and as a top-down plot ([`plot`]).

pub mod geometry;
pub mod ground_truth;
pub mod plot;
pub mod refine;
pub mod report;
pub mod trajectory;
pub mod truth;

pub use geometry::{
    DEFAULT_FSCORE_AT_M, DEFAULT_MAX_DIST_M, FScore, GeometryMetrics, GeometrySettings,
    TrajectoryRange, TruthError, geometry_metrics, voxel_downsample,
};
pub use report::{ComparisonRow, TableFormat, comparison_table, format_report};
pub use trajectory::{
    Alignment, TrajAlign, TrajectoryMetrics, align_trajectory, match_by_timestamp,
    trajectory_errors,
};

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use indicatif::ProgressBar;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::atomic;
use crate::error::{Error, Result};
use crate::geom::{Rigid3, Sim3, Vec3};
use crate::run::RunManifest;
use crate::run::ply::read_ply_positions;
use crate::run::tum::{TumPose, read_tum, timestamp_s_from_ns};
use crate::scene::{Camera, Frame, MANIFEST, Scene, validate_scene};

/// The file `talo eval` writes into a run folder.
pub const METRICS_FILE: &str = "metrics.json";

/// How close (seconds) a run trajectory's time must be to a scene frame's to be that frame. Run
/// trajectories carry the frames' own timestamps, so this only absorbs decimal rounding.
pub const RUN_TIME_TOLERANCE_S: f64 = 1e-3;

/// Evaluation settings; `Default` is the paper's.
#[derive(Clone, Debug, PartialEq)]
pub struct EvalOptions {
    /// Alignment of the estimated camera centres to the ground truth.
    pub traj_align: TrajAlign,
    /// Score every camera of a run, not only the reference camera.
    pub all_cameras: bool,
    /// Clamp of per-point distances in the geometry metrics, metres.
    pub max_dist_m: f64,
    /// Distance thresholds τ of precision, recall and F-score, metres.
    pub fscore_at_m: Vec<f64>,
    /// Count only the ground-truth points within this distance (metres) of the nearest
    /// ground-truth camera centre of the reference trajectory in completeness and recall; `None` =
    /// all (the paper's).
    pub max_range_m: Option<f64>,
    /// Downsample both clouds to one point per voxel of this edge (metres) before scoring.
    pub voxel_m: Option<f64>,
    /// Refine the map's placement after the trajectory's alignment by a rigid ICP onto the
    /// ground truth, pairs at most this far apart (metres; [`refine::refine_onto`]); `None` = the
    /// trajectory's alignment alone (the paper's).
    pub refine_icp_m: Option<f64>,
    /// Largest time difference of matched poses for standalone TUM files, seconds (evo's default).
    pub max_time_diff_s: f64,
    /// Evaluate a run against this scene instead of the one in its `run.json`.
    pub gt_scene_dir: Option<PathBuf>,
    /// Draw the run's map from above, coloured by each point's distance to the ground truth
    /// ([`plot::write_map_plot`]), into this PNG.
    pub plot_map: Option<PathBuf>,
}

impl Default for EvalOptions {
    fn default() -> Self {
        EvalOptions {
            traj_align: TrajAlign::Sim3,
            all_cameras: false,
            max_dist_m: DEFAULT_MAX_DIST_M,
            fscore_at_m: DEFAULT_FSCORE_AT_M.to_vec(),
            max_range_m: None,
            voxel_m: None,
            refine_icp_m: None,
            max_time_diff_s: 0.01,
            gt_scene_dir: None,
            plot_map: None,
        }
    }
}

/// What was evaluated.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Inputs {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub run_dir: Option<PathBuf>,
    /// The ground-truth scene folder.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scene_dir: Option<PathBuf>,
    /// The estimated trajectory (TUM).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trajectory: Option<PathBuf>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gt_trajectory: Option<PathBuf>,
    /// The estimated point cloud (PLY).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cloud: Option<PathBuf>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gt_cloud: Option<PathBuf>,
}

/// Camera centres after alignment, for the top-down plot.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct AlignedCentres {
    /// Ground-truth camera centres, world metres, in time order.
    pub gt: Vec<Vec3>,
    /// Estimated camera centres carried into the ground-truth world by the alignment.
    pub estimate: Vec<Vec3>,
}

/// The result of one evaluation; serialised as `metrics.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// `talo <version>` that evaluated.
    pub tool: String,
    pub inputs: Inputs,
    /// The reference camera's (or the standalone trajectory's) metrics.
    pub trajectory: Option<TrajectoryMetrics>,
    /// With `--all-cameras`: every camera, each carried by the reference camera's alignment.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub cameras: Vec<TrajectoryMetrics>,
    pub geometry: Option<GeometryMetrics>,
    /// What was not evaluated and why, or was left out.
    pub notes: Vec<String>,
    /// The aligned trajectories for plotting (not serialised).
    #[serde(skip)]
    pub aligned: Option<AlignedCentres>,
}

impl Report {
    fn new(inputs: Inputs) -> Report {
        Report {
            tool: format!("talo {}", env!("CARGO_PKG_VERSION")),
            inputs,
            trajectory: None,
            cameras: Vec::new(),
            geometry: None,
            notes: Vec::new(),
            aligned: None,
        }
    }

    /// Whether the trajectory failed catastrophically (ATE > 5% of the path length).
    pub fn failed(&self) -> bool {
        self.trajectory.as_ref().is_some_and(|t| t.failure)
    }
}

/// Evaluates a run folder: `trajectory.tum` (and with `all_cameras` every `cameras/<camera>.tum`)
/// against the scene's poses, and `map.ply` against the scene's LiDAR where both exist.
/// `progress` counts the stages.
pub fn evaluate_run(
    run_dir: &Path,
    options: &EvalOptions,
    progress: &ProgressBar,
) -> Result<Report> {
    check_options(options)?;
    let manifest_path = run_dir.join(crate::run::RUN_MANIFEST);
    let manifest = RunManifest::read(run_dir)?;
    let scene_dir = match &options.gt_scene_dir {
        Some(dir) => dir.clone(),
        None if manifest.scene_dir.is_relative() => run_dir.join(&manifest.scene_dir),
        None => manifest.scene_dir.clone(),
    };
    let scene = validate_scene(&scene_dir)?;
    let mut report = Report::new(Inputs {
        run_dir: Some(run_dir.to_path_buf()),
        scene_dir: Some(scene_dir.clone()),
        trajectory: Some(run_dir.join("trajectory.tum")),
        cloud: Some(run_dir.join("map.ply")),
        ..Inputs::default()
    });
    progress.set_length(4);

    let cameras: Vec<&Camera> = manifest
        .cameras
        .iter()
        .map(|name| {
            scene.camera(name).ok_or_else(|| {
                Error::input(
                    &manifest_path,
                    format!(
                        "camera `{name}` is not a camera of the scene {}",
                        scene_dir.display()
                    ),
                )
            })
        })
        .collect::<Result<_>>()?;
    let Some(reference) = cameras.first().copied() else {
        return Err(Error::input(
            &manifest_path,
            "`cameras` is empty, expected the reference camera first",
        ));
    };
    let frame_by_index: HashMap<u32, &Frame> = scene.frames.iter().map(|f| (f.index, f)).collect();
    let run_frames: Vec<&Frame> = manifest
        .frames
        .iter()
        .map(|index| {
            frame_by_index.get(index).copied().ok_or_else(|| {
                Error::input(
                    &manifest_path,
                    format!(
                        "frame {index} is not a frame of the scene {}",
                        scene_dir.display()
                    ),
                )
            })
        })
        .collect::<Result<_>>()?;

    // Trajectory of the reference camera.
    let trajectory_path = run_dir.join("trajectory.tum");
    let matched = match_run_poses(
        &read_tum(&trajectory_path)?,
        &scene,
        &scene_dir,
        &trajectory_path,
    )?;
    let gt: Vec<Rigid3> = matched
        .iter()
        .map(|(frame, _)| ground_truth::T_world_from_camera(frame, reference))
        .collect();
    let est: Vec<Rigid3> = matched.iter().map(|(_, pose)| *pose).collect();
    let alignment = align_or_fail(
        &gt,
        &est,
        options.traj_align,
        (&scene_dir.join(MANIFEST), &trajectory_path),
        &mut report.notes,
    )?;
    let errors = trajectory::errors_after_alignment(&gt, &est, &alignment);
    report.trajectory = Some(TrajectoryMetrics::new(
        &reference.name,
        options.traj_align,
        matched.len(),
        0,
        &errors,
    ));
    report.aligned = Some(aligned_centres(&gt, &est, &alignment));
    if matched.len() < run_frames.len() {
        report.notes.push(format!(
            "{} of the run's {} frames have no pose in {}",
            run_frames.len() - matched.len(),
            run_frames.len(),
            trajectory_path.display()
        ));
    }
    if options.all_cameras {
        for camera in &cameras {
            let path = run_dir.join("cameras").join(format!("{}.tum", camera.name));
            let matched = match_run_poses(&read_tum(&path)?, &scene, &scene_dir, &path)?;
            let gt: Vec<Rigid3> = matched
                .iter()
                .map(|(frame, _)| ground_truth::T_world_from_camera(frame, camera))
                .collect();
            let est: Vec<Rigid3> = matched.iter().map(|(_, pose)| *pose).collect();
            let errors = trajectory::errors_after_alignment(&gt, &est, &alignment);
            report.cameras.push(TrajectoryMetrics::new(
                &camera.name,
                options.traj_align,
                matched.len(),
                0,
                &errors,
            ));
        }
    }
    progress.inc(1);

    // Geometry of the map against the LiDAR the run's cameras see.
    let map_path = run_dir.join("map.ply");
    if !map_path.exists() {
        report
            .notes
            .push(format!("no {}: geometry not evaluated", map_path.display()));
        report.inputs.cloud = None;
    } else if run_frames.iter().all(|f| f.lidar.is_none()) {
        report.notes.push(format!(
            "the scene {} has no LiDAR sweeps for the run's frames: geometry not evaluated",
            scene_dir.display()
        ));
    } else {
        let gt_points = ground_truth::visible_lidar_points(&scene_dir, &cameras, &run_frames)?;
        if gt_points.is_empty() {
            return Err(Error::input(
                &scene_dir.join(MANIFEST),
                "no LiDAR point of the run's frames is seen by the run's cameras",
            ));
        }
        progress.inc(1);
        let predicted = read_nonempty_cloud(&map_path, read_ply_positions(&map_path)?)?;
        let map_points = predicted.len();
        let (predicted, placement, refinement) =
            place_map(&alignment, predicted, &gt_points, options)?;
        if let Some(path) = &options.plot_map {
            plot::write_map_plot(path, &report, &predicted, &gt_points, options.max_dist_m)?;
        }
        progress.inc(1);
        let centres: Vec<Vec3> = gt.iter().map(|pose| pose.translation).collect();
        let mut geometry = score_geometry(predicted, gt_points, options, &centres)?;
        geometry.refinement = refinement;
        geometry.truth_error = truth::run_truth_error(
            run_dir,
            &manifest,
            &scene,
            &scene_dir,
            &placement,
            map_points,
            &mut report.notes,
        )?;
        report.geometry = Some(geometry);
    }
    if let (Some(path), None) = (&options.plot_map, &report.geometry) {
        return Err(Error::input(
            path,
            format!(
                "--plot-map needs the run's map and the scene's LiDAR ({})",
                report.notes.last().map_or("", String::as_str)
            ),
        ));
    }
    progress.inc(1);
    Ok(report)
}

/// Standalone files to evaluate: an estimated trajectory with its ground truth, an estimated
/// cloud with its ground truth, or both (then the cloud is carried by the trajectory's alignment).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FileInputs {
    pub trajectory: Option<PathBuf>,
    pub gt_trajectory: Option<PathBuf>,
    pub cloud: Option<PathBuf>,
    pub gt_cloud: Option<PathBuf>,
}

/// Evaluates standalone TUM and PLY/LAS files; poses are matched by timestamp within
/// `options.max_time_diff_s`.
pub fn evaluate_files(
    files: &FileInputs,
    options: &EvalOptions,
    progress: &ProgressBar,
) -> Result<Report> {
    check_options(options)?;
    let pair = |a: &Option<PathBuf>, b: &Option<PathBuf>, what: &str| match (a, b) {
        (Some(a), Some(b)) => Ok(Some((a.clone(), b.clone()))),
        (None, None) => Ok(None),
        _ => Err(Error::Input(format!(
            "eval: --{what} and --gt-{what} go together"
        ))),
    };
    let trajectory_files = pair(&files.trajectory, &files.gt_trajectory, "traj")?;
    let cloud_files = pair(&files.cloud, &files.gt_cloud, "cloud")?;
    if trajectory_files.is_none() && cloud_files.is_none() {
        return Err(Error::Input(
            "eval: nothing to evaluate: give a run folder, --traj with --gt-traj, or --cloud with --gt-cloud".into(),
        ));
    }
    let mut report = Report::new(Inputs {
        trajectory: files.trajectory.clone(),
        gt_trajectory: files.gt_trajectory.clone(),
        cloud: files.cloud.clone(),
        gt_cloud: files.gt_cloud.clone(),
        ..Inputs::default()
    });
    progress.set_length(2);
    if options.max_range_m.is_some() && trajectory_files.is_none() {
        return Err(Error::Input(
            "eval: --max-range needs --traj and --gt-traj: the range is measured from the ground-truth camera centres".into(),
        ));
    }
    let mut alignment = Sim3::identity();
    let mut centres = Vec::new();
    if let Some((est_path, gt_path)) = &trajectory_files {
        let (est_poses, gt_poses) = (read_tum(est_path)?, read_tum(gt_path)?);
        let pairs = match_by_timestamp(&gt_poses, &est_poses, options.max_time_diff_s);
        let minimum = if options.traj_align == TrajAlign::None {
            2
        } else {
            3
        };
        if pairs.len() < minimum {
            let matched: std::collections::HashSet<usize> = pairs.iter().map(|p| p.1).collect();
            let first = est_poses
                .iter()
                .enumerate()
                .find(|(i, _)| !matched.contains(i));
            let example = first.map_or(String::new(), |(_, pose)| {
                format!(
                    "; line {} (t = {} s) matches none",
                    pose.line, pose.timestamp_s
                )
            });
            return Err(Error::input(
                est_path,
                format!(
                    "only {} of {} poses match a pose of {} within {} s, at least {minimum} are needed{example} (check the time bases or --max-time-diff)",
                    pairs.len(),
                    est_poses.len(),
                    gt_path.display(),
                    options.max_time_diff_s
                ),
            ));
        }
        let gt: Vec<Rigid3> = pairs
            .iter()
            .map(|&(g, _)| gt_poses[g].T_world_from_camera)
            .collect();
        let est: Vec<Rigid3> = pairs
            .iter()
            .map(|&(_, e)| est_poses[e].T_world_from_camera)
            .collect();
        alignment = align_or_fail(
            &gt,
            &est,
            options.traj_align,
            (gt_path.as_path(), est_path.as_path()),
            &mut report.notes,
        )?;
        centres = gt.iter().map(|pose| pose.translation).collect();
        let errors = trajectory::errors_after_alignment(&gt, &est, &alignment);
        let unmatched = est_poses.len() - pairs.len();
        if unmatched > 0 {
            report.notes.push(format!(
                "{unmatched} of {} poses of {} match no ground-truth pose within {} s and were left out",
                est_poses.len(),
                est_path.display(),
                options.max_time_diff_s
            ));
        }
        let name = est_path
            .file_stem()
            .map_or("trajectory".into(), |s| s.to_string_lossy());
        report.trajectory = Some(TrajectoryMetrics::new(
            &name,
            options.traj_align,
            pairs.len(),
            unmatched,
            &errors,
        ));
        report.aligned = Some(aligned_centres(&gt, &est, &alignment));
    }
    progress.inc(1);
    if let Some((est_path, gt_path)) = &cloud_files {
        let predicted =
            read_nonempty_cloud(est_path, ground_truth::read_cloud_positions(est_path)?)?;
        let gt_points = read_nonempty_cloud(gt_path, ground_truth::read_cloud_positions(gt_path)?)?;
        if trajectory_files.is_none() {
            report.notes.push(
                "no trajectory given: the cloud is taken as already in ground-truth coordinates"
                    .into(),
            );
        }
        let (predicted, _, refinement) = place_map(&alignment, predicted, &gt_points, options)?;
        let mut geometry = score_geometry(predicted, gt_points, options, &centres)?;
        geometry.refinement = refinement;
        report.geometry = Some(geometry);
    }
    progress.inc(1);
    Ok(report)
}

/// Writes `report` as `RUN_DIR/metrics.json`, atomically.
pub fn write_metrics(run_dir: &Path, report: &Report) -> Result<()> {
    let json = serde_json::to_vec_pretty(report)
        .map_err(|e| Error::Failed(format!("cannot serialise {METRICS_FILE}: {e}")))?;
    atomic::write_bytes(&run_dir.join(METRICS_FILE), &json)
}

impl EvalOptions {
    /// The geometry metrics' settings, a range limit measured from `camera_centres` (the
    /// ground-truth camera centres of the reference trajectory).
    fn geometry_settings(&self, camera_centres: &[Vec3]) -> GeometrySettings {
        GeometrySettings {
            max_dist_m: self.max_dist_m,
            fscore_at_m: self.fscore_at_m.clone(),
            range: self.max_range_m.map(|max_range_m| TrajectoryRange {
                camera_centres: camera_centres.to_vec(),
                max_range_m,
            }),
        }
    }
}

fn check_options(options: &EvalOptions) -> Result<()> {
    options.geometry_settings(&[]).validate()?;
    if options
        .voxel_m
        .is_some_and(|v| !(v > 0.0) || !v.is_finite())
    {
        return Err(Error::Input(
            "eval: --voxel must be a positive length in metres".into(),
        ));
    }
    if options
        .refine_icp_m
        .is_some_and(|m| !(m > 0.0) || !m.is_finite())
    {
        return Err(Error::Input(
            "eval: --refine-icp must be a positive length in metres".into(),
        ));
    }
    if !(options.max_time_diff_s >= 0.0) {
        return Err(Error::Input(
            "eval: --max-time-diff must not be negative".into(),
        ));
    }
    Ok(())
}

/// Each pose of a run trajectory paired with the scene frame at its timestamp, in frame order.
/// A pose at no frame's time, or a second pose for a frame, is an error naming the line.
fn match_run_poses<'a>(
    poses: &[TumPose],
    scene: &'a Scene,
    scene_dir: &Path,
    path: &Path,
) -> Result<Vec<(&'a Frame, Rigid3)>> {
    let mut frames: Vec<(f64, &Frame)> = scene
        .frames
        .iter()
        .map(|f| (timestamp_s_from_ns(f.timestamp_ns), f))
        .collect();
    frames.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut seen: HashMap<u32, usize> = HashMap::new();
    let mut matched = Vec::with_capacity(poses.len());
    for pose in poses {
        let at = frames.partition_point(|(t, _)| *t < pose.timestamp_s);
        let nearest = [at.wrapping_sub(1), at]
            .into_iter()
            .filter_map(|k| frames.get(k))
            .min_by(|a, b| {
                (a.0 - pose.timestamp_s)
                    .abs()
                    .total_cmp(&(b.0 - pose.timestamp_s).abs())
            });
        let Some(&(_, frame)) =
            nearest.filter(|(t, _)| (t - pose.timestamp_s).abs() <= RUN_TIME_TOLERANCE_S)
        else {
            return Err(Error::input(
                path,
                format!(
                    "line {}: t = {} s is the time of no frame of the scene {}{}",
                    pose.line,
                    pose.timestamp_s,
                    scene_dir.display(),
                    nearest.map_or(String::new(), |(t, f)| format!(
                        " (nearest: frame {} at {t} s)",
                        f.index
                    ))
                ),
            ));
        };
        if let Some(first) = seen.insert(frame.index, pose.line) {
            return Err(Error::input(
                path,
                format!(
                    "line {}: a second pose for frame {} (the first is line {first})",
                    pose.line, frame.index
                ),
            ));
        }
        matched.push((frame, pose.T_world_from_camera));
    }
    matched.sort_by_key(|(frame, _)| frame.index);
    Ok(matched)
}

/// The alignment, with a note in `notes` when the centres were collinear. A ground truth whose
/// centres all coincide is refused like such an estimate: it has no path to score against.
fn align_or_fail(
    gt: &[Rigid3],
    est: &[Rigid3],
    align: TrajAlign,
    (gt_path, path): (&Path, &Path),
    notes: &mut Vec<String>,
) -> Result<Sim3> {
    if let Some(first) = gt.first()
        && gt.iter().all(|p| p.translation == first.translation)
    {
        return Err(Error::input(
            gt_path,
            format!(
                "the camera centres of the {} ground-truth poses matched with {} all coincide (a path of 0 m; expected a trajectory that moves, at least 3 distinct centres)",
                gt.len(),
                path.display()
            ),
        ));
    }
    let alignment = trajectory::align_trajectory(gt, est, align).ok_or_else(|| {
        Error::input(
            path,
            format!(
                "cannot align {} matched poses by {}: at least 3 with distinct camera centres are needed",
                gt.len(),
                align.as_str()
            ),
        )
    })?;
    if alignment.collinear {
        notes.push(format!(
            "the camera centres of {} lie on a line: the rotation about it was taken from the camera orientations",
            path.display()
        ));
    }
    Ok(alignment.T_world_from_estimate)
}

fn aligned_centres(gt: &[Rigid3], est: &[Rigid3], alignment: &Sim3) -> AlignedCentres {
    AlignedCentres {
        gt: gt.iter().map(|p| p.translation).collect(),
        estimate: est
            .iter()
            .map(|p| alignment.transform_point(&p.translation))
            .collect(),
    }
}

fn read_nonempty_cloud(path: &Path, points: Vec<Vec3>) -> Result<Vec<Vec3>> {
    if points.is_empty() {
        return Err(Error::input(path, "the point cloud has no points"));
    }
    Ok(points)
}

fn transform_points(alignment: &Sim3, mut points: Vec<Vec3>) -> Vec<Vec3> {
    points
        .par_iter_mut()
        .for_each(|p| *p = alignment.transform_point(p));
    points
}

/// The map `predicted` carried by the trajectory's `alignment` and, with `--refine-icp`, refined
/// onto `gt`: its points, the transform that placed them, and the refinement.
fn place_map(
    alignment: &Sim3,
    predicted: Vec<Vec3>,
    gt: &[Vec3],
    options: &EvalOptions,
) -> Result<(Vec<Vec3>, Sim3, Option<refine::Refinement>)> {
    let aligned = transform_points(alignment, predicted);
    let Some(max_pair_m) = options.refine_icp_m else {
        return Ok((aligned, *alignment, None));
    };
    let (refined, refinement) = refine::refine_onto(&aligned, gt, max_pair_m)?;
    Ok((
        transform_points(&refined, aligned),
        refined * *alignment,
        Some(refinement),
    ))
}

/// The geometry metrics of the aligned `predicted` against `gt`, completeness and recall within
/// `--max-range` of `camera_centres` if asked.
fn score_geometry(
    predicted: Vec<Vec3>,
    gt: Vec<Vec3>,
    options: &EvalOptions,
    camera_centres: &[Vec3],
) -> Result<GeometryMetrics> {
    let (predicted, gt) = match options.voxel_m {
        Some(voxel_m) => rayon::join(
            || voxel_downsample(&predicted, voxel_m),
            || voxel_downsample(&gt, voxel_m),
        ),
        None => (predicted, gt),
    };
    let mut metrics = geometry_metrics(predicted, gt, &options.geometry_settings(camera_centres))?;
    metrics.voxel_m = options.voxel_m;
    Ok(metrics)
}
