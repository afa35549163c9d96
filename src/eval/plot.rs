//! The top-down plots of `talo eval`, on the world x–y plane with equal metres on both axes:
//! `--plot FILE.png`, the ground-truth and aligned estimated camera centres with a legend and the
//! metrics in the title; `--plot-map FILE.png`, the aligned map with each point coloured by its
//! distance to the nearest ground-truth point (a colour bar in metres), the LiDAR ground truth in
//! light grey beneath it and both trajectories on top. Drawn with plotters into a pixel buffer and
//! encoded as PNG; the text uses DejaVu Sans embedded in the binary (the `dejavu` crate through
//! plotters' `ab_glyph` feature), so the plots need no system fonts.

use std::path::Path;
use std::sync::OnceLock;

use image::ImageEncoder as _;
use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::FontStyle;

use rayon::prelude::*;

use super::Report;
use super::geometry::ClampedReference;
use crate::atomic;
use crate::error::{Error, Result};
use crate::geom::Vec3;

/// Plot size in pixels.
const WIDTH_PX: u32 = 1000;
const HEIGHT_PX: u32 = 800;
const MARGIN_PX: u32 = 20;
const X_LABEL_AREA_PX: u32 = 50;
const Y_LABEL_AREA_PX: u32 = 80;

/// Width of the colour bar's area of the map plot, pixels.
const COLOUR_BAR_AREA_PX: u32 = 130;
/// The map plot's colours span distances 0 to this, metres; farther points take the top colour.
pub const MAP_COLOUR_MAX_M: f64 = 1.0;
/// Most points of each cloud the map plot draws (evenly strided through the cloud).
const MAP_POINTS: usize = 400_000;
/// The grey of the ground truth beneath the map.
const GT_GREY: RGBColor = RGBColor(205, 205, 205);
/// The colour ramp of the map plot, from 0 to [`MAP_COLOUR_MAX_M`]: dark blue, blue, green,
/// yellow, red.
const RAMP: [(f64, [u8; 3]); 5] = [
    (0.0, [40, 20, 110]),
    (0.25, [40, 110, 230]),
    (0.5, [40, 190, 110]),
    (0.75, [245, 200, 40]),
    (1.0, [210, 30, 30]),
];

/// The family name the embedded font is registered under.
const FONT: &str = "sans-serif";

fn register_font() -> Result<()> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular()).is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err(Error::Failed(
            "plot: the embedded DejaVu Sans font did not load".into(),
        ))
    }
}

/// Writes the top-down plot of `report`'s aligned trajectory to `path` (PNG), atomically.
pub fn write_trajectory_plot(path: &Path, report: &Report) -> Result<()> {
    let (Some(aligned), Some(metrics)) = (&report.aligned, &report.trajectory) else {
        return Err(Error::input(path, "--plot needs a trajectory to evaluate"));
    };
    register_font()?;
    let title = format!(
        "{}: ATE {:.3} m, RTE {:.3} m, RRE {:.3}°{}",
        metrics.camera,
        metrics.ate_m,
        metrics.rte_m,
        metrics.rre_deg,
        if metrics.failure { " (FAILED)" } else { "" }
    );
    let gt: Vec<(f64, f64)> = aligned.gt.iter().map(|p| (p.x, p.y)).collect();
    let estimate: Vec<(f64, f64)> = aligned.estimate.iter().map(|p| (p.x, p.y)).collect();
    let mut pixels = vec![255u8; (WIDTH_PX * HEIGHT_PX * 3) as usize];
    draw(
        &mut pixels,
        &title,
        &gt,
        &estimate,
        metrics.alignment.as_str(),
    )
    .map_err(|e| Error::Failed(format!("plot {}: {e}", path.display())))?;
    write_png(path, &pixels)
}

/// The ramp's colour at `t` (0–1, clamped), interpolated linearly between its stops.
pub fn ramp_colour(t: f64) -> [u8; 3] {
    let t = t.clamp(0.0, 1.0);
    let upper = RAMP
        .iter()
        .position(|&(at, _)| at >= t)
        .unwrap_or(RAMP.len() - 1)
        .max(1);
    let ((t0, c0), (t1, c1)) = (RAMP[upper - 1], RAMP[upper]);
    let f = (t - t0) / (t1 - t0);
    std::array::from_fn(|i| (c0[i] as f64 + f * (c1[i] as f64 - c0[i] as f64)).round() as u8)
}

/// Every `len / most`-th point, at most about `most` of them.
fn strided(points: &[Vec3], most: usize) -> impl Iterator<Item = &Vec3> {
    points.iter().step_by(points.len().div_ceil(most).max(1))
}

/// Writes the map plot of `report`'s trajectories with the aligned map `map` and the
/// ground-truth cloud `gt` (distances clamped at `max_dist_m`, as the metrics clamp them) to
/// `path` (PNG), atomically.
pub fn write_map_plot(
    path: &Path,
    report: &Report,
    map: &[Vec3],
    gt: &[Vec3],
    max_dist_m: f64,
) -> Result<()> {
    let Some(aligned) = &report.aligned else {
        return Err(Error::input(path, "--plot-map needs a run to evaluate"));
    };
    register_font()?;
    let reference = ClampedReference::new(gt.to_vec(), max_dist_m)
        .ok_or_else(|| Error::input(path, "--plot-map: the ground truth has no finite point"))?;
    let sample: Vec<&Vec3> = strided(map, MAP_POINTS).collect();
    let mut points: Vec<(f64, f64, f64)> = sample
        .par_iter()
        .map(|p| {
            let d = reference.distance_within_clamp(p).unwrap_or(max_dist_m);
            (p.x, p.y, d)
        })
        .collect();
    // The largest errors are drawn last, on top, where a reviewer looks for them.
    points.sort_by(|a, b| a.2.total_cmp(&b.2));
    let gt: Vec<(f64, f64)> = strided(gt, MAP_POINTS).map(|p| (p.x, p.y)).collect();
    let gt_centres: Vec<(f64, f64)> = aligned.gt.iter().map(|p| (p.x, p.y)).collect();
    let estimate: Vec<(f64, f64)> = aligned.estimate.iter().map(|p| (p.x, p.y)).collect();
    let title = match &report.trajectory {
        Some(m) => format!(
            "map coloured by distance to the LiDAR; {}: ATE {:.3} m",
            m.camera, m.ate_m
        ),
        None => "map coloured by distance to the LiDAR".to_string(),
    };
    let mut pixels = vec![255u8; (WIDTH_PX * HEIGHT_PX * 3) as usize];
    draw_map(&mut pixels, &title, &points, &gt, &gt_centres, &estimate)
        .map_err(|e| Error::Failed(format!("plot {}: {e}", path.display())))?;
    write_png(path, &pixels)
}

fn write_png(path: &Path, pixels: &[u8]) -> Result<()> {
    let mut png = Vec::new();
    image::codecs::png::PngEncoder::new(&mut png)
        .write_image(pixels, WIDTH_PX, HEIGHT_PX, image::ExtendedColorType::Rgb8)
        .map_err(|e| Error::Failed(format!("plot {}: cannot encode PNG: {e}", path.display())))?;
    atomic::write_bytes(path, &png)
}

fn draw_map(
    pixels: &mut [u8],
    title: &str,
    points: &[(f64, f64, f64)],
    gt: &[(f64, f64)],
    gt_centres: &[(f64, f64)],
    estimate: &[(f64, f64)],
) -> std::result::Result<(), Box<dyn std::error::Error>> {
    let root = BitMapBackend::with_buffer(pixels, (WIDTH_PX, HEIGHT_PX)).into_drawing_area();
    root.fill(&WHITE)?;
    let area = root.titled(title, (FONT, 24))?;
    let (area_w, _) = area.dim_in_pixel();
    let (main, bar) = area.split_horizontally(area_w.saturating_sub(COLOUR_BAR_AREA_PX));
    let extent: Vec<(f64, f64)> = gt
        .iter()
        .chain(gt_centres)
        .chain(estimate)
        .copied()
        .collect();
    // No grid lines: they would hide the points.
    let mut chart = xy_chart(&main, &extent, false)?;
    chart.draw_series(gt.iter().map(|&p| Pixel::new(p, GT_GREY)))?;
    chart.draw_series(points.iter().map(|&(x, y, d)| {
        let [r, g, b] = ramp_colour(d / MAP_COLOUR_MAX_M);
        Pixel::new((x, y), RGBColor(r, g, b))
    }))?;
    let gt_colour = RGBColor(30, 30, 30);
    let estimate_colour = RGBColor(230, 0, 160);
    draw_line(
        &mut chart,
        gt_centres,
        gt_colour,
        3,
        "ground-truth trajectory",
    )?;
    draw_line(
        &mut chart,
        estimate,
        estimate_colour,
        2,
        "estimated trajectory (aligned)",
    )?;
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .label_font((FONT, 16))
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .draw()?;

    // The colour bar: the ramp from 0 (bottom) to MAP_COLOUR_MAX_M (top), in metres.
    let steps = 100;
    let mut scale = ChartBuilder::on(&bar)
        .margin_top(MARGIN_PX)
        .margin_bottom(MARGIN_PX + X_LABEL_AREA_PX)
        .margin_right(10)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..1.0, 0.0..MAP_COLOUR_MAX_M)?;
    scale
        .configure_mesh()
        .disable_x_axis()
        .disable_mesh()
        .y_desc(format!(
            "distance to LiDAR (m), ≥ {MAP_COLOUR_MAX_M} at the top"
        ))
        .label_style((FONT, 14))
        .axis_desc_style((FONT, 14))
        .draw()?;
    scale.draw_series((0..steps).map(|i| {
        let (a, b) = (i as f64 / steps as f64, (i + 1) as f64 / steps as f64);
        let [r, g, bl] = ramp_colour(0.5 * (a + b));
        Rectangle::new(
            [(0.0, a * MAP_COLOUR_MAX_M), (1.0, b * MAP_COLOUR_MAX_M)],
            RGBColor(r, g, bl).filled(),
        )
    }))?;
    root.present()?;
    Ok(())
}

/// A plot's x–y chart in metres.
type Chart<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// The x–y chart in metres on `area`, holding every point of `extent` with equal metres per pixel
/// on both axes, its axes labelled, with light grid lines if `grid`.
fn xy_chart<'a, 'b>(
    area: &'a DrawingArea<BitMapBackend<'b>, Shift>,
    extent: &[(f64, f64)],
    grid: bool,
) -> std::result::Result<Chart<'a, 'b>, Box<dyn std::error::Error>> {
    let (area_w, area_h) = area.dim_in_pixel();
    let plot_w = area_w
        .saturating_sub(2 * MARGIN_PX + Y_LABEL_AREA_PX)
        .max(1) as f64;
    let plot_h = area_h
        .saturating_sub(2 * MARGIN_PX + X_LABEL_AREA_PX)
        .max(1) as f64;
    let ((x0, x1), (y0, y1)) = equal_aspect_ranges(extent, plot_w, plot_h);
    let mut chart = ChartBuilder::on(area)
        .margin(MARGIN_PX)
        .x_label_area_size(X_LABEL_AREA_PX)
        .y_label_area_size(Y_LABEL_AREA_PX)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    let mut mesh = chart.configure_mesh();
    mesh.x_desc("x (m)")
        .y_desc("y (m)")
        .label_style((FONT, 16))
        .axis_desc_style((FONT, 18));
    if grid {
        mesh.light_line_style(RGBColor(238, 238, 238))
            .max_light_lines(4);
    } else {
        mesh.disable_mesh();
    }
    mesh.draw()?;
    Ok(chart)
}

/// Draws `points` as a line of `colour`, `width` pixels wide, named `label` in the legend.
fn draw_line(
    chart: &mut Chart<'_, '_>,
    points: &[(f64, f64)],
    colour: RGBColor,
    width: u32,
    label: &str,
) -> std::result::Result<(), Box<dyn std::error::Error>> {
    chart
        .draw_series(LineSeries::new(
            points.iter().copied(),
            colour.stroke_width(width),
        ))?
        .label(label)
        .legend(move |(x, y)| {
            PathElement::new(vec![(x, y), (x + 24, y)], colour.stroke_width(width))
        });
    Ok(())
}

/// Axis ranges holding every point with a margin, with equal metres per pixel on both axes of a
/// plotting area of `width_px × height_px`.
fn equal_aspect_ranges(
    points: &[(f64, f64)],
    width_px: f64,
    height_px: f64,
) -> ((f64, f64), (f64, f64)) {
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for &(x, y) in points {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if !(x0 <= x1 && y0 <= y1) {
        return ((-1.0, 1.0), (-1.0, 1.0));
    }
    let span = ((x1 - x0) / width_px).max((y1 - y0) / height_px).max(1e-3) * 1.1;
    let (cx, cy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
    let (half_w, half_h) = (0.5 * span * width_px, 0.5 * span * height_px);
    ((cx - half_w, cx + half_w), (cy - half_h, cy + half_h))
}

fn draw(
    pixels: &mut [u8],
    title: &str,
    gt: &[(f64, f64)],
    estimate: &[(f64, f64)],
    alignment: &str,
) -> std::result::Result<(), Box<dyn std::error::Error>> {
    let root = BitMapBackend::with_buffer(pixels, (WIDTH_PX, HEIGHT_PX)).into_drawing_area();
    root.fill(&WHITE)?;
    let area = root.titled(title, (FONT, 26))?;
    let all: Vec<(f64, f64)> = gt.iter().chain(estimate).copied().collect();
    let mut chart = xy_chart(&area, &all, true)?;

    let gt_colour = RGBColor(30, 30, 30);
    let estimate_colour = RGBColor(220, 50, 32);
    draw_line(&mut chart, gt, gt_colour, 3, "ground truth")?;
    let label = format!("estimate ({alignment}-aligned)");
    draw_line(&mut chart, estimate, estimate_colour, 2, &label)?;
    chart.draw_series(
        estimate
            .iter()
            .map(|&p| Circle::new(p, 3, estimate_colour.filled())),
    )?;
    if let Some(&start) = gt.first() {
        chart
            .draw_series(std::iter::once(Circle::new(
                start,
                7,
                gt_colour.stroke_width(2),
            )))?
            .label("start")
            .legend(move |(x, y)| Circle::new((x + 12, y), 6, gt_colour.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .label_font((FONT, 18))
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_have_equal_metres_per_pixel_and_hold_every_point() {
        let points = [(0.0, 0.0), (100.0, 10.0), (50.0, -5.0)];
        let ((x0, x1), (y0, y1)) = equal_aspect_ranges(&points, 800.0, 400.0);
        assert!(((x1 - x0) / 800.0 - (y1 - y0) / 400.0).abs() < 1e-12);
        assert!(
            points
                .iter()
                .all(|&(x, y)| x0 < x && x < x1 && y0 < y && y < y1)
        );
        assert_eq!(
            equal_aspect_ranges(&[], 10.0, 10.0),
            ((-1.0, 1.0), (-1.0, 1.0))
        );
    }
}
