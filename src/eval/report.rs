//! Reports as text: one evaluation as a readable block, several as one comparison table (rows =
//! runs, columns = ATE RTE RRE Acc Comp Chamfer and a status that marks catastrophic failures and
//! runs that could not be evaluated) in markdown or CSV. Formatting only; the CLI prints.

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
        let _ = writeln!(text, "  status        {}", status_words(t));
    }
    if !report.cameras.is_empty() {
        let _ = writeln!(
            text,
            "\nevery camera (with the reference camera's alignment):"
        );
        let _ = writeln!(
            text,
            "  {:<20} {:>12} {:>12} {:>12}",
            "camera", "ATE (m)", "RTE (m)", "RRE (deg)"
        );
        for c in &report.cameras {
            let _ = writeln!(
                text,
                "  {:<20} {:>12.6} {:>12.6} {:>12.6}",
                c.camera, c.ate_m, c.rte_m, c.rre_deg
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

/// The comparison table of `rows`: columns run, ATE, RTE, RRE, accuracy, completeness, Chamfer,
/// status (`ok`, `failed` for a catastrophic failure, `error` for a run that could not be
/// evaluated; markdown also bolds a failed run's ATE). Missing values are empty (CSV) or `–`.
pub fn comparison_table(rows: &[ComparisonRow], format: TableFormat) -> String {
    let mut text = String::new();
    match format {
        TableFormat::Markdown => {
            text.push_str(
                "| run | ATE (m) | RTE (m) | RRE (deg) | Acc (m) | Comp (m) | Chamfer (m) | status |\n\
                 |---|---:|---:|---:|---:|---:|---:|---|\n",
            );
        }
        TableFormat::Csv => {
            text.push_str(
                "run,ate_m,rte_m,rre_deg,accuracy_m,completeness_m,chamfer_m,status,message\n",
            );
        }
    }
    for row in rows {
        let (values, status, message) = match &row.outcome {
            Ok(report) => {
                let t = report.trajectory.as_ref();
                let g = report.geometry.as_ref();
                let values = [
                    t.map(|t| t.ate_m),
                    t.map(|t| t.rte_m),
                    t.map(|t| t.rre_deg),
                    g.map(|g| g.accuracy_m),
                    g.map(|g| g.completeness_m),
                    g.map(|g| g.chamfer_m),
                ];
                let status = if report.failed() { "failed" } else { "ok" };
                (values, status, String::new())
            }
            Err(message) => ([None; 6], "error", message.clone()),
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
    use super::super::{Inputs, Report, TrajAlign};
    use super::*;
    use crate::geom::Sim3;

    fn report(ate_m: f64) -> Report {
        let errors = super::super::trajectory::TrajectoryErrors {
            ate_m,
            rte_m: 0.25,
            rre_deg: 0.5,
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
            "| runs/talo | 0.1250 | 0.2500 | 0.5000 | – | – | – | ok |"
        );
        assert_eq!(
            lines[3],
            "| runs/sl4 | **2.0000** | 0.2500 | 0.5000 | – | – | – | failed |"
        );
        assert!(
            lines[4]
                .starts_with("| runs/broken | – | – | – | – | – | – | error: runs/broken/run.json")
        );
    }

    #[test]
    fn csv_table_has_one_row_per_run_and_quotes_messages() {
        let table = comparison_table(&rows(), TableFormat::Csv);
        let lines: Vec<&str> = table.lines().collect();
        assert_eq!(
            lines[0],
            "run,ate_m,rte_m,rre_deg,accuracy_m,completeness_m,chamfer_m,status,message"
        );
        assert_eq!(lines[1], "runs/talo,0.125,0.25,0.5,,,,ok,");
        assert_eq!(lines[2], "runs/sl4,2,0.25,0.5,,,,failed,");
        assert_eq!(
            lines[3],
            "runs/broken,,,,,,,error,\"runs/broken/run.json: cannot read, \"\"missing\"\"\""
        );
    }

    #[test]
    fn text_report_names_the_metrics_and_units() {
        let text = format_report(&report(2.0));
        assert!(text.contains("ATE") && text.contains(" m\n") && text.contains("deg"));
        assert!(text.contains("FAILED"));
        assert!(format_report(&report(0.1)).contains("status        ok"));
    }
}
