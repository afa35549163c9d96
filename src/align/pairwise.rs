//! The frame the baselines share, so that comparisons with TALO differ only in the alignment:
//! each window is placed by one transform between its overlap pointmap and the previous window's
//! (a similarity for [`super::sim3`], a projective map for [`super::sl4`]), chained into the world;
//! poses, owned frames, rig averaging and outputs are as for TALO.

use std::time::Instant;

use indicatif::ProgressBar;

use super::placed::{Overlap, Placed};
use super::rig::rig_cameras;
use super::talo::{AlignStats, Outcome, WindowStats, owned_frames};
use super::{Event, OnEvent, Placement};
use crate::error::Result;
use crate::geom::{Mat4, Vec3};
use crate::run::{Alignment, WindowAlignment};
use crate::window::SparseWindow;

/// What a baseline estimated between two windows: `T_prev_window_from_window` as a 4×4 (a
/// similarity or a projective map), and its inlier count where it has one; `Err` says why the
/// pair is degenerate (the window is then placed as the previous one and reported).
pub struct PairEstimate {
    pub T_prev_from_window: Mat4,
    pub inliers: Option<usize>,
}

/// The confident correspondences of an overlap, in each window's own frame:
/// `(point in previous, point in window, √(c_prev · c_window))`.
pub fn correspondences(
    previous: &Placed,
    window: &Placed,
    overlap: &Overlap,
) -> (Vec<Vec3>, Vec<Vec3>, Vec<f64>) {
    let (mut in_previous, mut in_window, mut weights) = (Vec::new(), Vec::new(), Vec::new());
    for ((a, b), confident) in overlap.images() {
        for pixel in confident.iter() {
            in_previous.push(previous.point_in_window(a, pixel));
            in_window.push(window.point_in_window(b, pixel));
            let (c_prev, c_window) = (previous.confidence(a, pixel), window.confidence(b, pixel));
            weights.push(((c_prev * c_window) as f64).sqrt());
        }
    }
    (in_previous, in_window, weights)
}

/// Aligns `count` windows with `estimate` between consecutive ones (fewer where `load` has no
/// more: `None`).
#[allow(clippy::too_many_arguments)]
pub fn align_pairwise(
    method: &str,
    count: usize,
    mut load: impl FnMut(usize) -> Result<Option<SparseWindow>>,
    reference_camera: u32,
    confidence_percentile: f64,
    rig_averaging: bool,
    progress: &ProgressBar,
    on_event: &mut OnEvent<'_>,
    mut estimate: impl FnMut(&Placed, &Placed, &Overlap) -> std::result::Result<PairEstimate, String>,
) -> Result<Outcome> {
    let mut previous: Option<Placed> = None;
    let mut M_world_from_previous = Mat4::identity();
    let (mut windows, mut poses, mut stats) = (Vec::new(), Vec::new(), AlignStats::default());
    progress.set_length(count as u64);
    for k in 0..count {
        let Some(prediction) = load(k)? else {
            break;
        };
        let window = Placed::new(k, prediction, confidence_percentile)?;
        let started = Instant::now();
        let mut window_stats = WindowStats {
            window: k,
            ..WindowStats::default()
        };
        let M_world_from_window = match &previous {
            None => Mat4::identity(),
            Some(previous) => {
                match estimate(previous, &window, &Overlap::between(previous, &window)) {
                    Ok(pair) => {
                        window_stats.inliers = pair.inliers;
                        M_world_from_previous * pair.T_prev_from_window
                    }
                    Err(why) => {
                        stats
                            .warnings
                            .push(format!("window {k}: {why}; placed as window {}", k - 1));
                        M_world_from_previous
                    }
                }
            }
        };
        window_stats.align_ms = started.elapsed().as_secs_f64() * 1e3;
        stats.windows.push(window_stats);
        let (scale, T_world_from_window) = split_similarity(&M_world_from_window);
        windows.push(WindowAlignment {
            scale,
            T_world_from_window,
            confidence_threshold: window.threshold,
            owned_frames: owned_frames(
                previous.as_ref().map(|p| &p.prediction),
                &window.prediction,
            ),
            tps: None,
            file: None,
        });
        let mut scaled = window.image_poses();
        for (_, _, T) in &mut scaled {
            T.translation *= scale;
        }
        poses.push(scaled);
        on_event(Event::Placed(Placement::new(
            &windows[k],
            &stats.windows[k],
            &window,
        )))?;
        // Nothing moves a window once the baseline has placed it.
        on_event(Event::Final {
            window: k,
            tps: None,
            lattice_spacing: 0.0,
        })?;
        M_world_from_previous = M_world_from_window;
        previous = Some(window);
        progress.inc(1);
    }
    let alignment = Alignment {
        method: method.into(),
        reference_camera,
        windows,
        rig: rig_cameras(&poses, reference_camera, rig_averaging),
        lattice_spacing: 0.0,
    };
    Ok(Outcome { alignment, stats })
}

/// A similarity 4×4 as `(scale, rigid rows)`; any other 4×4 as `(1, itself)`.
fn split_similarity(M: &Mat4) -> (f64, crate::geom::Rows4) {
    let block: crate::geom::Mat3 = M.fixed_view::<3, 3>(0, 0).into();
    let scale = block.determinant().cbrt();
    let affine = M
        .row(3)
        .iter()
        .zip([0.0, 0.0, 0.0, 1.0])
        .all(|(a, b)| (a - b).abs() < 1e-12);
    if affine && scale > 0.0 && crate::geom::is_rotation(&(block / scale), 1e-6) {
        let mut rigid = *M;
        rigid
            .fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(block / scale));
        (
            scale,
            std::array::from_fn(|r| std::array::from_fn(|c| rigid[(r, c)])),
        )
    } else {
        (
            1.0,
            std::array::from_fn(|r| std::array::from_fn(|c| M[(r, c)])),
        )
    }
}

#[cfg(test)]
mod tests {
    use indicatif::ProgressBar;

    use super::super::testing::{Drive, assert_outputs_finite, no_confident_overlap_in_window_2};
    use super::super::{Sim3Config, Sl4Config, align_sim3, align_sl4};
    use super::*;

    /// Aligns four windows of `drive` ([`Drive::degenerate_windows`]) with each baseline and
    /// checks that every number handed on is finite; the warnings of each.
    fn align_degenerate(
        drive: Drive,
        edit: impl Fn(usize, &mut crate::window::WindowPrediction),
    ) -> Vec<Vec<String>> {
        let windows = drive.degenerate_windows(edit);
        let load = |k: usize| Ok(Some(SparseWindow::of(windows[k].clone())));
        let hidden = ProgressBar::hidden();
        let outcomes = [
            align_sim3(4, load, 0, &Sim3Config::default(), &hidden, &mut |_| Ok(())).unwrap(),
            align_sl4(4, load, 0, &Sl4Config::default(), &hidden, &mut |_| Ok(())).unwrap(),
        ];
        outcomes
            .into_iter()
            .map(|outcome| {
                assert_outputs_finite(&outcome.alignment, &windows);
                outcome.stats.warnings
            })
            .collect()
    }

    #[test]
    fn degenerate_drives_keep_every_baseline_output_finite() {
        let still = Drive {
            speed: 0.0,
            yaw_rate: 0.0,
            ..Drive::CORRIDOR
        };
        let spinning = Drive {
            speed: 0.0,
            yaw_rate: 0.2,
            ..Drive::CORRIDOR
        };
        let plane = Drive {
            ground_only: true,
            ..Drive::CORRIDOR
        };
        let one_camera = Drive {
            cameras: 1,
            ..Drive::CORRIDOR
        };
        for drive in [still, spinning, plane, one_camera] {
            align_degenerate(drive, |_, _| {});
        }
    }

    #[test]
    fn a_window_without_confident_overlap_is_placed_as_the_previous_one_with_a_warning() {
        let warnings = align_degenerate(Drive::CORRIDOR, no_confident_overlap_in_window_2);
        for (method, warnings) in ["sim3", "sl4"].iter().zip(&warnings) {
            assert!(
                warnings
                    .iter()
                    .any(|w| w.starts_with("window 2:") && w.ends_with("placed as window 1")),
                "{method}: {warnings:?}"
            );
        }
    }
}
