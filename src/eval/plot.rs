//! The top-down trajectory plot of `talo eval --plot FILE.png`: ground-truth and aligned estimated
//! camera centres on the world x–y plane, equal metres on both axes, with a legend and the
//! metrics in the title. Drawn with plotters into a pixel buffer and encoded as PNG; the text uses
//! DejaVu Sans embedded in the binary (the `dejavu` crate through plotters' `ab_glyph` feature),
//! so the plot needs no system fonts.

use std::path::Path;
use std::sync::OnceLock;

use image::ImageEncoder as _;
use plotters::prelude::*;
use plotters::style::FontStyle;

use super::Report;
use crate::atomic;
use crate::error::{Error, Result};

/// Plot size in pixels.
const WIDTH_PX: u32 = 1000;
const HEIGHT_PX: u32 = 800;
const MARGIN_PX: u32 = 20;
const X_LABEL_AREA_PX: u32 = 50;
const Y_LABEL_AREA_PX: u32 = 80;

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
    let mut png = Vec::new();
    image::codecs::png::PngEncoder::new(&mut png)
        .write_image(&pixels, WIDTH_PX, HEIGHT_PX, image::ExtendedColorType::Rgb8)
        .map_err(|e| Error::Failed(format!("plot {}: cannot encode PNG: {e}", path.display())))?;
    atomic::write_bytes(path, &png)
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
    let (area_w, area_h) = area.dim_in_pixel();
    let plot_w = area_w
        .saturating_sub(2 * MARGIN_PX + Y_LABEL_AREA_PX)
        .max(1) as f64;
    let plot_h = area_h
        .saturating_sub(2 * MARGIN_PX + X_LABEL_AREA_PX)
        .max(1) as f64;
    let all: Vec<(f64, f64)> = gt.iter().chain(estimate).copied().collect();
    let ((x0, x1), (y0, y1)) = equal_aspect_ranges(&all, plot_w, plot_h);

    let mut chart = ChartBuilder::on(&area)
        .margin(MARGIN_PX)
        .x_label_area_size(X_LABEL_AREA_PX)
        .y_label_area_size(Y_LABEL_AREA_PX)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    chart
        .configure_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .label_style((FONT, 16))
        .axis_desc_style((FONT, 18))
        .light_line_style(RGBColor(238, 238, 238))
        .max_light_lines(4)
        .draw()?;

    let gt_colour = RGBColor(30, 30, 30);
    let estimate_colour = RGBColor(220, 50, 32);
    chart
        .draw_series(LineSeries::new(
            gt.iter().copied(),
            gt_colour.stroke_width(3),
        ))?
        .label("ground truth")
        .legend(move |(x, y)| {
            PathElement::new(vec![(x, y), (x + 24, y)], gt_colour.stroke_width(3))
        });
    chart
        .draw_series(LineSeries::new(
            estimate.iter().copied(),
            estimate_colour.stroke_width(2),
        ))?
        .label(format!("estimate ({alignment}-aligned)"))
        .legend(move |(x, y)| {
            PathElement::new(vec![(x, y), (x + 24, y)], estimate_colour.stroke_width(2))
        });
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
