//! `talo eval`: its arguments, the dispatch to `talo::eval` for a run folder, several run folders
//! (one comparison table) or standalone files, and the printing of the results.

use std::path::PathBuf;

use super::{progress_bar, say};

pub const EXAMPLES: &str = "Examples:
  talo eval runs/street --plot street.png
  talo eval runs/talo runs/sim3 runs/sl4 --csv > comparison.csv
  talo eval runs/street --fscore-at 0.1,0.2,0.5 --max-range 30
  talo eval --traj est.tum --gt-traj gt.tum --cloud est.ply --gt-cloud lidar.las";

/// `talo eval`: a run folder (or several: one comparison table), or standalone files.
#[derive(clap::Args)]
pub struct EvalArgs {
    /// Run folders to evaluate; each gets a metrics.json, several give one comparison table.
    #[arg(value_name = "RUN_DIR")]
    runs: Vec<PathBuf>,
    /// Ground-truth scene folder instead of the one recorded in run.json.
    #[arg(long, value_name = "SCENE_DIR")]
    gt: Option<PathBuf>,
    /// Estimated trajectory (TUM) to evaluate without a run folder, against --gt-traj.
    #[arg(long, value_name = "EST.tum", requires = "gt_traj", conflicts_with_all = ["runs", "gt"])]
    traj: Option<PathBuf>,
    /// Ground-truth trajectory (TUM) for --traj; poses are matched by timestamp.
    #[arg(long, value_name = "GT.tum", requires = "traj")]
    gt_traj: Option<PathBuf>,
    /// Estimated point cloud (PLY) to evaluate without a run folder, against --gt-cloud; with
    /// --traj it is carried by the trajectory's alignment, else taken as in ground-truth coordinates.
    #[arg(long, value_name = "EST.ply", requires = "gt_cloud", conflicts_with_all = ["runs", "gt"])]
    cloud: Option<PathBuf>,
    /// Ground-truth point cloud (PLY or LAS) for --cloud.
    #[arg(long, value_name = "GT.ply|GT.las", requires = "cloud")]
    gt_cloud: Option<PathBuf>,
    /// Alignment of the estimated camera centres to the ground truth (Umeyama).
    #[arg(long, value_enum, default_value = "sim3")]
    traj_align: talo::eval::TrajAlign,
    /// Also score every camera of a run (cameras/<camera>.tum) with the reference camera's alignment.
    #[arg(long)]
    all_cameras: bool,
    /// Clamp of every per-point distance of the geometry metrics, metres.
    #[arg(long, value_name = "M", default_value_t = talo::eval::DEFAULT_MAX_DIST_M)]
    max_dist: f64,
    /// Distance thresholds τ of precision, recall and F-score, metres, comma-separated (each at
    /// most --max-dist): precision = fraction of map points closer than τ to the ground truth,
    /// recall = fraction of ground-truth points closer than τ to the map, F = 2PR/(P+R).
    #[arg(long, value_name = "M,M…", value_delimiter = ',', default_values_t = talo::eval::DEFAULT_FSCORE_AT_M)]
    fscore_at: Vec<f64>,
    /// Count only the ground-truth points within this distance (metres) of the nearest
    /// ground-truth camera centre of the reference trajectory in completeness and recall
    /// [default: off, all points as in the paper].
    #[arg(long, value_name = "M")]
    max_range: Option<f64>,
    /// Downsample both clouds to one point (the mean) per voxel of this edge, metres.
    #[arg(long, value_name = "M")]
    voxel: Option<f64>,
    /// Refine the map's placement after the trajectory's alignment by a rigid ICP onto the ground
    /// truth, each map point paired with the nearest ground-truth point within this distance
    /// (metres), as Tanks and Temples refines its registration, so that the geometry metrics
    /// measure the map's shape rather than the roll a short straight path leaves to the alignment
    /// [default: off, the trajectory's alignment as in the paper].
    #[arg(long, value_name = "M")]
    refine_icp: Option<f64>,
    /// Largest time difference of matched poses of --traj and --gt-traj, seconds.
    #[arg(long, value_name = "S", default_value_t = talo::eval::EvalOptions::default().max_time_diff_s)]
    max_time_diff: f64,
    /// Print the results as JSON on stdout.
    #[arg(long, conflicts_with = "csv")]
    json: bool,
    /// Print the comparison table as CSV instead of markdown (also for a single run).
    #[arg(long)]
    csv: bool,
    /// Write a top-down plot of the aligned trajectories (PNG); a single run or --traj only.
    #[arg(long, value_name = "FILE.png")]
    plot: Option<PathBuf>,
    /// Write the aligned map from above (PNG), each point coloured by its distance to the nearest
    /// LiDAR point (0–1 m, a colour bar beside it), the LiDAR in light grey beneath and both
    /// trajectories on top; a single run.
    #[arg(long, value_name = "FILE.png")]
    plot_map: Option<PathBuf>,
}

pub fn run(args: EvalArgs, quiet: bool) -> talo::Result<()> {
    use talo::eval::{ComparisonRow, TableFormat};
    let options = talo::eval::EvalOptions {
        traj_align: args.traj_align,
        all_cameras: args.all_cameras,
        max_dist_m: args.max_dist,
        fscore_at_m: args.fscore_at.clone(),
        max_range_m: args.max_range,
        voxel_m: args.voxel,
        refine_icp_m: args.refine_icp,
        max_time_diff_s: args.max_time_diff,
        gt_scene_dir: args.gt.clone(),
        plot_map: args.plot_map.clone(),
    };
    let format = if args.csv {
        TableFormat::Csv
    } else {
        TableFormat::Markdown
    };
    if args.plot_map.is_some() && args.runs.len() != 1 {
        return Err(talo::Error::Input(
            "eval: --plot-map takes a single run".into(),
        ));
    }
    if args.runs.is_empty() {
        let files = talo::eval::FileInputs {
            trajectory: args.traj.clone(),
            gt_trajectory: args.gt_traj.clone(),
            cloud: args.cloud.clone(),
            gt_cloud: args.gt_cloud.clone(),
        };
        let progress = progress_bar(quiet, "eval");
        let report = talo::eval::evaluate_files(&files, &options, &progress)?;
        progress.finish_and_clear();
        let name = args.traj.as_ref().or(args.cloud.as_ref());
        let name = name.map_or(String::new(), |p| p.display().to_string());
        return print_single(&report, &name, &args, format, quiet);
    }
    if args.plot.is_some() && args.runs.len() > 1 {
        return Err(talo::Error::Input("eval: --plot takes a single run".into()));
    }
    let mut rows = Vec::new();
    let mut first_error = None;
    for run_dir in &args.runs {
        let progress = progress_bar(quiet, "eval");
        let outcome = talo::eval::evaluate_run(run_dir, &options, &progress).and_then(|report| {
            talo::eval::write_metrics(run_dir, &report)?;
            Ok(report)
        });
        progress.finish_and_clear();
        let run = run_dir.display().to_string();
        match outcome {
            Ok(report) => {
                say(
                    quiet,
                    &format!("wrote {}", run_dir.join(talo::eval::METRICS_FILE).display()),
                );
                rows.push(ComparisonRow {
                    run,
                    outcome: Ok(report),
                });
            }
            Err(error) if args.runs.len() == 1 => return Err(error),
            Err(error) => {
                eprintln!("error: {error}");
                rows.push(ComparisonRow {
                    run,
                    outcome: Err(error.to_string()),
                });
                first_error.get_or_insert(error);
            }
        }
    }
    if let [
        ComparisonRow {
            run,
            outcome: Ok(report),
        },
    ] = rows.as_slice()
    {
        return print_single(report, run, &args, format, quiet);
    }
    if args.json {
        let entries: Vec<serde_json::Value> = rows
            .iter()
            .map(|row| match &row.outcome {
                Ok(report) => serde_json::json!({ "run": row.run, "metrics": report }),
                Err(message) => serde_json::json!({ "run": row.run, "error": message }),
            })
            .collect();
        println!("{}", to_json(&entries)?);
    } else {
        for row in &rows {
            if let Ok(report) = &row.outcome {
                for note in &report.notes {
                    say(quiet, &format!("note: {}: {note}", row.run));
                }
            }
        }
        print!("{}", talo::eval::comparison_table(&rows, format));
    }
    match first_error {
        None => Ok(()),
        Some(error) => {
            let failed = rows.iter().filter(|r| r.outcome.is_err()).count();
            let message = format!(
                "eval: {failed} of {} runs could not be evaluated",
                rows.len()
            );
            Err(match error {
                talo::Error::Failed(_) => talo::Error::Failed(message),
                _ => talo::Error::Input(message),
            })
        }
    }
}

/// The output of one evaluation: the plot if asked, then JSON, a one-row table or the text report.
fn print_single(
    report: &talo::eval::Report,
    name: &str,
    args: &EvalArgs,
    format: talo::eval::TableFormat,
    quiet: bool,
) -> talo::Result<()> {
    if let Some(plot) = &args.plot {
        talo::eval::plot::write_trajectory_plot(plot, report)?;
        say(quiet, &format!("wrote {}", plot.display()));
    }
    if args.json {
        println!("{}", to_json(report)?);
    } else if args.csv {
        for note in &report.notes {
            say(quiet, &format!("note: {note}"));
        }
        let row = talo::eval::ComparisonRow {
            run: name.to_string(),
            outcome: Ok(report.clone()),
        };
        print!("{}", talo::eval::comparison_table(&[row], format));
    } else {
        print!("{}", talo::eval::format_report(report));
    }
    Ok(())
}

fn to_json(value: &impl serde::Serialize) -> talo::Result<String> {
    serde_json::to_string_pretty(value)
        .map_err(|e| talo::Error::Failed(format!("cannot serialise the results as JSON: {e}")))
}
