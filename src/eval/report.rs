//! Reports as text: one evaluation as a readable block, several as one comparison table (rows =
//! runs, columns = ATE RTE RRE Acc Comp Chamfer, the F-score at each threshold, the mean truth
//! error, and a status that marks catastrophic failures and runs that could not be evaluated) in
//! markdown or CSV. Formatting only; the CLI prints.

use std::fmt::Write as _;

use super::Report;
use super::trajectory::TrajectoryMetrics;

/// One evaluation as a readable block of text.
pub fn format_report(report: &Report) -> String {
    let mut text = String::new();
    let inputs = &report.inputs;
    if let Some(run) = &inputs.run_dir {
        let _ = writeln!(text, "run      {}", run.display());
    }
    if let Some(scene) = &inputs.scene_dir {
        let _ = writeln!(text, "scene    {}", scene.display());
    }
    if let (Some(est), Some(gt)) = (&inputs.trajectory, &inputs.gt_trajectory) {
        let _ = writeln!(text, "poses    {} against {}", est.display(), gt.display());
    }
    if let (Some(est), Some(gt)) = (&inputs.cloud, &inputs.gt_cloud) {
        let _ = writeln!(text, "cloud    {} against {}", est.display(), gt.display());
    }
    if let Some(t) = &report.trajectory {
        let _ = writeln!(
            text,
            "\ntrajectory of {}: {} poses, {} alignment (scale {:.6}), ground-truth path {:.3} m",
            t.camera,
            t.poses,
            t.alignment.as_str(),
            t.scale,
            t.path_length_m
        );
        let _ = writeln!(text, "  ATE           {:>12.6} m", t.ate_m);
        let _ = writeln!(text, "  RTE           {:>12.6} m", t.rte_m);
        let _ = writeln!(text, "  RRE           {:>12.6} deg", t.rre_deg);
        let _ = writeln!(text, "  ARE           {:>12.6} deg", t.are_deg);
        let _ = writeln!(text, "  status        {}", status_words(t));
    }
    if !report.cameras.is_empty() {
        let _ = writeln!(
            text,
            "\nevery camera (with the reference camera's alignment):"
        );
        let _ = writeln!(
            text,
            "  {:<20} {:>12} {:>12} {:>12} {:>12}",
            "camera", "ATE (m)", "RTE (m)", "RRE (deg)", "ARE (deg)"
        );
        for c in &report.cameras {
            let _ = writeln!(
                text,
                "  {:<20} {:>12.6} {:>12.6} {:>12.6} {:>12.6}",
                c.camera, c.ate_m, c.rte_m, c.rre_deg, c.are_deg
            );
        }
    }
    if let Some(g) = &report.geometry {
        let voxel = g
            .voxel_m
            .map_or(String::new(), |v| format!(", voxel {v} m"));
        let _ = writeln!(
            text,
            "\ngeometry: {} predicted and {} ground-truth points, distances clamped at {} m{voxel}",
            g.predicted_points, g.gt_points, g.max_dist_m
        );
        if let Some(r) = &g.refinement {
            let _ = writeln!(
                text,
                "  (after the trajectory's alignment the map was refined onto the ground truth by ICP: turned {:.4}°, moved {:.4} m; {} of {} sampled points paired within {} m, {} iterations)",
                r.rotation_deg,
                r.translation_m,
                r.paired_points,
                r.sampled_points,
                r.max_pair_m,
                r.iterations
            );
        }
        let _ = writeln!(
            text,
            "  accuracy      {:>12.6} m   ({:.1}% clamped)",
            g.accuracy_m,
            100.0 * g.accuracy_clamped_fraction
        );
        let _ = writeln!(
            text,
            "  completeness  {:>12.6} m   ({:.1}% clamped)",
            g.completeness_m,
            100.0 * g.completeness_clamped_fraction
        );
        let _ = writeln!(text, "  chamfer       {:>12.6} m", g.chamfer_m);
        if let Some(max_range_m) = g.max_range_m {
            let _ = writeln!(
                text,
                "  (completeness and recall count the {} of {} ground-truth points within {max_range_m} m of the ground-truth trajectory)",
                g.gt_points_in_range, g.gt_points
            );
        }
        for f in &g.fscore {
            let _ = writeln!(
                text,
                "  {:<13} {:>12.6}     (precision {:.6}, recall {:.6})",
                format!("F@{} m", f.tau_m),
                f.fscore,
                f.precision,
                f.recall
            );
        }
        if let Some(t) = &g.truth_error {
            let _ = writeln!(
                text,
                "  truth error   {:>12.6} m   mean; median {:.6} m over {} map points ({} without a true depth)",
                t.mean_m, t.median_m, t.points, t.skipped_points
            );
        }
    }
    for note in &report.notes {
        let _ = writeln!(text, "\nnote: {note}");
    }
    text
}

fn status_words(t: &TrajectoryMetrics) -> &'static str {
    if t.failure {
        "FAILED (ATE above 5% of the ground-truth path length)"
    } else {
        "ok"
    }
}

/// Layout of a comparison table.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TableFormat {
    Markdown,
    Csv,
}

/// One run of a comparison: its name (the folder as given) and its report, or why it could not be
/// evaluated.
#[derive(Clone, Debug)]
pub struct ComparisonRow {
    pub run: String,
    pub outcome: std::result::Result<Report, String>,
}

/// The thresholds τ of the F-scores of `rows`, in the order they first appear.
fn fscore_thresholds(rows: &[ComparisonRow]) -> Vec<f64> {
    let mut taus: Vec<f64> = Vec::new();
    let scores = rows
        .iter()
        .filter_map(|row| row.outcome.as_ref().ok()?.geometry.as_ref())
        .flat_map(|g| &g.fscore);
    for f in scores {
        if !taus.contains(&f.tau_m) {
            taus.push(f.tau_m);
        }
    }
    taus
}

/// The value columns of a comparison table besides its F-scores: ATE, RTE, RRE, ARE, accuracy,
/// completeness, Chamfer and (after the F-scores) the truth error.
const VALUE_COLUMNS: usize = 8;

/// The comparison table of `rows`: columns run, ATE, RTE, RRE, ARE, accuracy, completeness,
/// Chamfer, the F-score at each threshold the rows have, the mean truth error, status (`ok`,
/// `failed` for a catastrophic failure, `error` for a run that could not be evaluated; markdown
/// also bolds a failed run's ATE). Missing values are empty (CSV) or `–`.
pub fn comparison_table(rows: &[ComparisonRow], format: TableFormat) -> String {
    let taus = fscore_thresholds(rows);
    let mut text = String::new();
    match format {
        TableFormat::Markdown => {
            let fscores: String = taus.iter().map(|tau| format!(" F@{tau} |")).collect();
            let _ = writeln!(
                text,
                "| run | ATE (m) | RTE (m) | RRE (deg) | ARE (deg) | Acc (m) | Comp (m) | Chamfer (m) |{fscores} Truth (m) | status |"
            );
            let _ = writeln!(
                text,
                "|---|{}---|",
                "---:|".repeat(VALUE_COLUMNS + taus.len())
            );
        }
        TableFormat::Csv => {
            let fscores: String = taus
                .iter()
                .map(|tau| format!("fscore_at_{tau}_m,"))
                .collect();
            let _ = writeln!(
                text,
                "run,ate_m,rte_m,rre_deg,are_deg,accuracy_m,completeness_m,chamfer_m,{fscores}truth_error_mean_m,status,message"
            );
        }
    }
    for row in rows {
        let (values, status, message) = match &row.outcome {
            Ok(report) => {
                let t = report.trajectory.as_ref();
                let g = report.geometry.as_ref();
                let mut values = vec![
                    t.map(|t| t.ate_m),
                    t.map(|t| t.rte_m),
                    t.map(|t| t.rre_deg),
                    t.map(|t| t.are_deg),
                    g.map(|g| g.accuracy_m),
                    g.map(|g| g.completeness_m),
                    g.map(|g| g.chamfer_m),
                ];
                values.extend(taus.iter().map(|tau| {
                    g.and_then(|g| g.fscore.iter().find(|f| f.tau_m == *tau))
                        .map(|f| f.fscore)
                }));
                values.push(g.and_then(|g| g.truth_error.as_ref()).map(|t| t.mean_m));
                let status = if report.failed() { "failed" } else { "ok" };
                (values, status, String::new())
            }
            Err(message) => (
                vec![None; VALUE_COLUMNS + taus.len()],
                "error",
                message.clone(),
            ),
        };
        match format {
            TableFormat::Markdown => {
                let cells: Vec<String> = values
                    .iter()
                    .enumerate()
                    .map(|(i, v)| match v {
                        Some(v) if i == 0 && status == "failed" => format!("**{v:.4}**"),
                        Some(v) => format!("{v:.4}"),
                        None => "–".into(),
                    })
                    .collect();
                let status = if message.is_empty() {
                    status.to_string()
                } else {
                    format!("error: {}", message.replace('|', "\\|").replace('\n', " "))
                };
                let _ = writeln!(
                    text,
                    "| {} | {} | {status} |",
                    row.run.replace('|', "\\|"),
                    cells.join(" | ")
                );
            }
            TableFormat::Csv => {
                let cells: Vec<String> = values
                    .iter()
                    .map(|v| v.map_or(String::new(), |v| format!("{v}")))
                    .collect();
                let _ = writeln!(
                    text,
                    "{},{},{status},{}",
                    csv_field(&row.run),
                    cells.join(","),
                    csv_field(&message)
                );
            }
        }
    }
    text
}

/// A CSV field, quoted when it holds a comma, quote or line break (RFC 4180).
fn csv_field(value: &str) -> String {
    if value.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", value.replace('"', "\"\""))
    } else {
        value.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::super::{FScore, GeometryMetrics, Inputs, Report, TrajAlign, TruthError};
    use super::*;
    use crate::geom::Sim3;

    fn report(ate_m: f64) -> Report {
        let errors = super::super::trajectory::TrajectoryErrors {
            ate_m,
            rte_m: 0.25,
            rre_deg: 0.5,
            are_deg: 0.75,
            path_length_m: 10.0,
            T_world_from_estimate: Sim3::identity(),
        };
        let mut report = Report::new(Inputs::default());
        report.trajectory = Some(TrajectoryMetrics::new(
            "FRONT",
            TrajAlign::Sim3,
            5,
            0,
            &errors,
        ));
        report
    }

    fn rows() -> Vec<ComparisonRow> {
        vec![
            ComparisonRow {
                run: "runs/talo".into(),
                outcome: Ok(report(0.125)),
            },
            ComparisonRow {
                run: "runs/sl4".into(),
                outcome: Ok(report(2.0)),
            },
            ComparisonRow {
                run: "runs/broken".into(),
                outcome: Err("runs/broken/run.json: cannot read, \"missing\"".into()),
            },
        ]
    }

    #[test]
    fn markdown_table_marks_failures_and_errors() {
        let table = comparison_table(&rows(), TableFormat::Markdown);
        let lines: Vec<&str> = table.lines().collect();
        assert_eq!(lines.len(), 5);
        assert_eq!(
            lines[2],
            "| runs/talo | 0.1250 | 0.2500 | 0.5000 | 0.7500 | – | – | – | – | ok |"
        );
        assert_eq!(
            lines[3],
            "| runs/sl4 | **2.0000** | 0.2500 | 0.5000 | 0.7500 | – | – | – | – | failed |"
        );
        assert!(lines[4].starts_with(
            "| runs/broken | – | – | – | – | – | – | – | – | error: runs/broken/run.json"
        ));
    }

    #[test]
    fn csv_table_has_one_row_per_run_and_quotes_messages() {
        let table = comparison_table(&rows(), TableFormat::Csv);
        let lines: Vec<&str> = table.lines().collect();
        assert_eq!(
            lines[0],
            "run,ate_m,rte_m,rre_deg,are_deg,accuracy_m,completeness_m,chamfer_m,truth_error_mean_m,status,message"
        );
        assert_eq!(lines[1], "runs/talo,0.125,0.25,0.5,0.75,,,,,ok,");
        assert_eq!(lines[2], "runs/sl4,2,0.25,0.5,0.75,,,,,failed,");
        assert_eq!(
            lines[3],
            "runs/broken,,,,,,,,,error,\"runs/broken/run.json: cannot read, \"\"missing\"\"\""
        );
    }

    fn geometry(fscore: &[(f64, f64)], truth_mean_m: Option<f64>) -> GeometryMetrics {
        GeometryMetrics {
            accuracy_m: 0.25,
            completeness_m: 0.5,
            chamfer_m: 0.375,
            max_dist_m: 10.0,
            voxel_m: None,
            predicted_points: 100,
            gt_points: 80,
            accuracy_clamped_fraction: 0.0,
            completeness_clamped_fraction: 0.0,
            fscore: fscore
                .iter()
                .map(|&(tau_m, fscore)| FScore {
                    tau_m,
                    precision: fscore,
                    recall: fscore,
                    fscore,
                })
                .collect(),
            max_range_m: Some(30.0),
            gt_points_in_range: 60,
            truth_error: truth_mean_m.map(|mean_m| TruthError {
                mean_m,
                median_m: 0.5 * mean_m,
                points: 90,
                skipped_points: 10,
            }),
            refinement: None,
        }
    }

    #[test]
    fn tables_have_a_column_per_fscore_threshold_and_the_truth_error() {
        let mut with = report(0.125);
        with.geometry = Some(geometry(&[(0.2, 0.75), (0.5, 0.875)], Some(0.0625)));
        // A run scored at one threshold only, without the truth error (not a synthetic scene).
        let mut without = report(0.125);
        without.geometry = Some(geometry(&[(0.5, 0.5)], None));
        let rows = [
            ComparisonRow {
                run: "a".into(),
                outcome: Ok(with),
            },
            ComparisonRow {
                run: "b".into(),
                outcome: Ok(without),
            },
        ];
        let csv = comparison_table(&rows, TableFormat::Csv);
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(
            lines[0],
            "run,ate_m,rte_m,rre_deg,are_deg,accuracy_m,completeness_m,chamfer_m,fscore_at_0.2_m,fscore_at_0.5_m,truth_error_mean_m,status,message"
        );
        assert_eq!(
            lines[1],
            "a,0.125,0.25,0.5,0.75,0.25,0.5,0.375,0.75,0.875,0.0625,ok,"
        );
        assert_eq!(lines[2], "b,0.125,0.25,0.5,0.75,0.25,0.5,0.375,,0.5,,ok,");
        let markdown = comparison_table(&rows, TableFormat::Markdown);
        let lines: Vec<&str> = markdown.lines().collect();
        assert_eq!(
            lines[0],
            "| run | ATE (m) | RTE (m) | RRE (deg) | ARE (deg) | Acc (m) | Comp (m) | Chamfer (m) | F@0.2 | F@0.5 | Truth (m) | status |"
        );
        assert_eq!(
            lines[1],
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|"
        );
        assert_eq!(
            lines[2],
            "| a | 0.1250 | 0.2500 | 0.5000 | 0.7500 | 0.2500 | 0.5000 | 0.3750 | 0.7500 | 0.8750 | 0.0625 | ok |"
        );
        let text = format_report(&rows[0].outcome.clone().unwrap());
        for needle in [
            "F@0.2 m",
            "F@0.5 m",
            "(precision 0.750000, recall 0.750000)",
            "truth error",
            "median 0.031250 m over 90 map points (10 without a true depth)",
            "the 60 of 80 ground-truth points within 30 m",
        ] {
            assert!(text.contains(needle), "`{needle}` missing in:\n{text}");
        }
    }

    #[test]
    fn text_report_names_the_metrics_and_units() {
        let text = format_report(&report(2.0));
        assert!(text.contains("ATE") && text.contains(" m\n") && text.contains("deg"));
        assert!(text.contains("FAILED"));
        assert!(format_report(&report(0.1)).contains("status        ok"));
    }
}
