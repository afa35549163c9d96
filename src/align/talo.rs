//! The TALO pipeline (paper §3): for each window in turn, registration → scale → control points →
//! propagation, then aggregation → smoothing → TPS for the submaps the schedule refits. The
//! control-point pool and the per-window records are the state; only the last two windows'
//! pointmaps are kept in memory, and a submap's control points only until it is final (no track
//! of it alive any more), when its last fit is made and the tracks that end in it are forgotten.

use std::collections::{HashSet, VecDeque};
use std::time::Instant;

use indicatif::ProgressBar;
use serde::Serialize;

use super::control::{control_cell, generate};
use super::deform::{fit_submap, submap_control};
use super::placed::{Overlap, Placed};
use super::propagation::ControlPool;
use super::registration::{Levers, register};
use super::rig::{WindowPoses, rig_cameras};
use super::scale::{ScaleEstimate, estimate_scale};
use super::{Event, OnEvent, Placement, TaloConfig, TpsSchedule};
use crate::error::Result;
use crate::run::{Alignment, WindowAlignment, for_each_prefetched};
use crate::window::{SparseWindow, WindowPrediction};

/// An alignment and how it went (TALO's and the baselines').
pub struct Outcome {
    pub alignment: Alignment,
    pub stats: AlignStats,
}

/// Per-window timings and control-point counts, the TPS refits, and the fallbacks (for run.json).
#[derive(Clone, Debug, Default, Serialize)]
pub struct AlignStats {
    /// Control-point cell δ (world units, fixed at the first overlap).
    pub control_cell: f64,
    pub windows: Vec<WindowStats>,
    pub refits: Vec<TpsRefit>,
    /// Submaps left with registration alone because their TPS system was degenerate.
    pub tps_fallbacks: usize,
    /// What went wrong on the way, one line each: TPS fallbacks with their reason, degenerate
    /// baseline estimates.
    pub warnings: Vec<String>,
    /// Total control points (tracks) in the pool at the end.
    pub control_points: usize,
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct WindowStats {
    pub window: usize,
    /// Registration, scale, control points and propagation, excluding TPS refits.
    pub align_ms: f64,
    pub scale: Option<ScaleEstimate>,
    /// Control points carried on from the previous window.
    pub propagated: usize,
    /// Control points created in this window's overlap.
    pub created: usize,
    /// Inliers of a RANSAC estimate (SL(4)).
    pub inliers: Option<usize>,
}

/// One TPS fit.
#[derive(Clone, Debug, Serialize)]
pub struct TpsRefit {
    /// The window after which it ran (the sequence length for the final pass).
    pub after_window: usize,
    pub submap: usize,
    pub control_points: usize,
    pub fit_ms: f64,
}

/// Aligns `count` windows, read one at a time through `load` (fewer where it has no more: `None`),
/// into the frame of the first window's reference image (scene camera index `reference_camera`).
pub fn align_talo(
    count: usize,
    load: impl FnMut(usize) -> Result<Option<SparseWindow>>,
    reference_camera: u32,
    config: &TaloConfig,
    progress: &ProgressBar,
    on_event: &mut OnEvent<'_>,
) -> Result<Outcome> {
    let mut pool = ControlPool::default();
    // The previous window and, until the backward propagation, the one before it.
    let mut recent: VecDeque<Placed> = VecDeque::new();
    let mut previous_overlap: Option<Overlap> = None;
    let mut cell = None;
    let mut windows: Vec<WindowAlignment> = Vec::new();
    let mut poses: Vec<WindowPoses> = Vec::new();
    let mut stats = AlignStats::default();
    let mut fitted: Vec<Fitted> = Vec::new();
    // Submaps below this one are final: fitted for the last time, their tracks forgotten.
    let mut retired = 0;
    progress.set_length(count as u64);

    // Each window is read while the previous one is worked on, once its stages are done.
    for_each_prefetched(count, load, |k, prediction, read_next| {
        let mut window = Placed::new(k, prediction, config.confidence_percentile)?;
        let started = Instant::now();
        let mut window_stats = WindowStats {
            window: k,
            ..WindowStats::default()
        };
        if let Some(previous) = recent.back() {
            let overlap = Overlap::between(previous, &window);
            let mut levers = Levers::of(&window, &overlap, config.registration);
            let mut H = register(
                previous,
                &window,
                &overlap,
                &levers,
                config.registration,
                reference_camera,
            )?; // §3.2, eq. (2)
            if config.estimate_scale {
                let scale = estimate_scale(
                    previous,
                    &window,
                    &overlap,
                    &H,
                    config.scale_clip,
                    reference_camera,
                );
                stats
                    .warnings
                    .extend(scale_warnings(k, &scale, config.scale_clip));
                window.rescale(scale.applied);
                levers.rescale(scale.applied);
                H = register(
                    previous,
                    &window,
                    &overlap,
                    &levers,
                    config.registration,
                    reference_camera,
                )?;
                window_stats.scale = Some(scale);
            }
            window.T_world_from_window = previous.T_world_from_window * H;
            let cell = *cell.get_or_insert_with(|| {
                control_cell(previous, &overlap, config.voxel_fraction, config.voxel_min)
            });
            let occupied =
                pool.propagate_forward(previous, &window, &overlap, cell, config.search_px); // §3.4
            let created =
                pool.add_tracks(generate(previous, &window, &overlap, cell, &occupied), k); // eq. (3)–(4)
            if let (Some(before), Some(overlap_before)) = (
                recent.len().checked_sub(2).map(|i| &recent[i]),
                &previous_overlap,
            ) {
                pool.propagate_backward(
                    &created,
                    before,
                    previous,
                    overlap_before,
                    cell,
                    config.search_px,
                    k,
                );
            }
            (window_stats.propagated, window_stats.created) = (occupied.len(), created.len());
            previous_overlap = Some(overlap);
        }
        // The window before the previous one served the backward propagation only: its pointmaps
        // go now, not after the refits, while the next window is being read.
        if recent.len() == 2 {
            recent.pop_front();
        }
        window_stats.align_ms = started.elapsed().as_secs_f64() * 1e3;
        // The next window is decoded beside the writing and the refits, not the stages above:
        // on two cores its decode would stretch them by as much as it takes.
        read_next();
        stats.windows.push(window_stats);
        windows.push(WindowAlignment {
            scale: window.scale,
            T_world_from_window: window.T_world_from_window.to_rows(),
            confidence_threshold: window.threshold,
            owned_frames: owned_frames(recent.back().map(|p| &p.prediction), &window.prediction),
            tps: None,
            file: None,
        });
        poses.push(window.image_poses());
        fitted.push(Fitted::default());
        on_event(Event::Placed(Placement::new(
            &windows[k],
            &stats.windows[k],
            &window,
        )))?;

        let due = match config.tps_at {
            TpsSchedule::Online => k.saturating_sub(2)..k + 1,
            TpsSchedule::Every(n) if (k + 1) % n == 0 => retired..k + 1,
            _ => 0..0,
        };
        for submap in due {
            refit(
                submap,
                k,
                &pool,
                config,
                &mut windows,
                &mut fitted,
                &mut stats,
            );
        }
        // A submap two or more windows back whose tracks are all dead gets no new control points
        // and none of its own moves again: its last fit is final, made now rather than at the end,
        // and the tracks seen in no later submap are forgotten, so that the pool stays bounded.
        while retired + 2 <= k && pool.newest_window_seen_from(retired).is_none_or(|w| w < k) {
            if config.tps_at != TpsSchedule::Never && stale(&pool, retired, &fitted[retired]) {
                refit(
                    retired,
                    k,
                    &pool,
                    config,
                    &mut windows,
                    &mut fitted,
                    &mut stats,
                );
            }
            pool.retire(retired);
            on_event(Event::Final {
                window: retired,
                tps: windows[retired].tps.as_ref(),
                lattice_spacing: config.tps_lattice_cells * cell.unwrap_or(0.0),
            })?;
            retired += 1;
        }
        recent.push_back(window);
        progress.inc(1);
        Ok(())
    })?;

    let count = windows.len();
    if config.tps_at != TpsSchedule::Never {
        for submap in retired..count {
            if stale(&pool, submap, &fitted[submap]) {
                refit(
                    submap,
                    count,
                    &pool,
                    config,
                    &mut windows,
                    &mut fitted,
                    &mut stats,
                );
            }
        }
        let fallbacks = fallbacks(&windows, &fitted);
        stats.tps_fallbacks = fallbacks.len();
        stats.warnings.extend(fallbacks);
    }
    for (window, placed) in windows.iter().enumerate().skip(retired) {
        on_event(Event::Final {
            window,
            tps: placed.tps.as_ref(),
            lattice_spacing: config.tps_lattice_cells * cell.unwrap_or(0.0),
        })?;
    }
    stats.control_cell = cell.unwrap_or(0.0);
    stats.control_points = pool.created();

    let alignment = Alignment {
        method: "talo".into(),
        reference_camera,
        windows,
        rig: rig_cameras(&poses, reference_camera, config.rig_averaging),
        lattice_spacing: config.tps_lattice_cells * stats.control_cell,
    };
    Ok(Outcome { alignment, stats })
}

/// When a submap was last fitted, and why that fit failed if it did.
#[derive(Default)]
struct Fitted {
    after_window: Option<usize>,
    error: Option<String>,
}

/// Whether `submap` was never fitted or one of its tracks changed since its last fit.
fn stale(pool: &ControlPool, submap: usize, fitted: &Fitted) -> bool {
    let changed = pool
        .observations_in(submap)
        .map(|(t, _)| pool.track(t).changed_at)
        .max();
    fitted
        .after_window
        .is_none_or(|at| changed.is_some_and(|c| c > at))
}

/// Aggregation (§3.5) → smoothing → TPS (eq. 6–7) for one submap; a failed fit leaves the submap
/// with its registration alone.
fn refit(
    submap: usize,
    after_window: usize,
    pool: &ControlPool,
    config: &TaloConfig,
    windows: &mut [WindowAlignment],
    fitted: &mut [Fitted],
    stats: &mut AlignStats,
) {
    let started = Instant::now();
    let control = submap_control(pool, submap, config);
    let fit = fit_submap(&control, config);
    fitted[submap] = Fitted {
        after_window: Some(after_window),
        error: fit.as_ref().err().map(|e| e.to_string()),
    };
    windows[submap].tps = fit.ok();
    stats.refits.push(TpsRefit {
        after_window,
        submap,
        control_points: control.sources.len(),
        fit_ms: started.elapsed().as_secs_f64() * 1e3,
    });
}

/// The reason each submap without a deformation has none (its last fit's error).
fn fallbacks(windows: &[WindowAlignment], fitted: &[Fitted]) -> Vec<String> {
    (0..windows.len())
        .filter(|&s| windows[s].tps.is_none())
        .map(|s| {
            let reason = fitted[s].error.as_deref().unwrap_or("no fit");
            format!("window {s}: {reason}; registration alone")
        })
        .collect()
}

/// What the scale step of window `k` had to do without, one line each.
fn scale_warnings(k: usize, scale: &ScaleEstimate, clip: [f64; 2]) -> Vec<String> {
    let mut warnings = Vec::new();
    if scale.from_points.is_none() {
        warnings.push(format!(
            "window {k}: no confident point shared with window {}; scale {:.4} from the camera baselines alone",
            k - 1,
            scale.applied
        ));
    }
    if scale.from_poses.is_none() {
        warnings.push(format!(
            "window {k}: the shared cameras did not move apart (a stationary vehicle or a turn on the spot); scale {:.4} from the points, clipped to [{}, {}]",
            scale.applied, clip[0], clip[1]
        ));
    }
    warnings
}

/// The frames a window owns in the outputs: those not in the previous window (all, for the first).
pub(super) fn owned_frames(
    previous: Option<&WindowPrediction>,
    window: &WindowPrediction,
) -> Vec<u32> {
    let earlier: HashSet<u32> = previous
        .map(|p| p.frame.iter().copied().collect())
        .unwrap_or_default();
    let mut frames: Vec<u32> = window
        .frame
        .iter()
        .copied()
        .filter(|f| !earlier.contains(f))
        .collect();
    frames.dedup();
    frames
}

#[cfg(test)]
mod tests {
    use super::super::testing::{
        Drive, T_world_from_camera, assert_outputs_finite, no_confident_overlap_in_window_2, window,
    };
    use super::*;

    fn chain(scales: &[f64]) -> Vec<WindowPrediction> {
        scales
            .iter()
            .enumerate()
            .map(|(k, &s)| window(2 * k as u32..2 * k as u32 + 4, s, 0.0))
            .collect()
    }

    #[test]
    fn exact_windows_align_onto_the_truth_without_deformation() {
        let windows = chain(&[1.0, 1.1, 0.9, 1.2, 1.0]);
        let outcome = align_talo(
            windows.len(),
            |k| Ok(Some(SparseWindow::of(windows[k].clone()))),
            0,
            &TaloConfig::default(),
            &ProgressBar::hidden(),
            &mut |_| Ok(()),
        )
        .unwrap();
        let alignment = &outcome.alignment;
        let T_world_from_first = T_world_from_camera(0, 0).inverse();
        for (k, w) in alignment.windows.iter().enumerate() {
            let truth = T_world_from_first * T_world_from_camera(2 * k as u32, 0);
            let placed = w.T_world_from_camera(&windows[k], 0);
            assert!(
                (placed.to_matrix() - truth.to_matrix()).abs().max() < 1e-6,
                "window {k}"
            );
            let tps = w.tps.as_ref().expect("every submap is deformed");
            for p in tps.centres.iter().take(20) {
                let p = crate::geom::Vec3::from(*p);
                assert!(
                    (tps.apply(&p) - p).norm() < 1e-3,
                    "nothing needs to move in exact windows"
                );
            }
        }
        assert_eq!(alignment.windows[0].owned_frames, vec![0, 1, 2, 3]);
        assert_eq!(alignment.windows[1].owned_frames, vec![4, 5]);
        let rig = alignment.rig_transform(1);
        let truth = T_world_from_camera(3, 0).inverse() * T_world_from_camera(3, 1);
        assert!((rig.to_matrix() - truth.to_matrix()).abs().max() < 1e-6);
        assert_eq!(
            outcome.stats.tps_fallbacks, 0,
            "{:?}",
            outcome.stats.warnings
        );
        assert!(outcome.stats.windows[1..].iter().all(|w| w.created > 0));
        assert!(outcome.stats.windows[2..].iter().all(|w| w.propagated > 0));
    }

    fn align_with(windows: &[WindowPrediction], tps_at: TpsSchedule) -> Outcome {
        align_talo(
            windows.len(),
            |k| Ok(Some(SparseWindow::of(windows[k].clone()))),
            0,
            &TaloConfig {
                tps_at,
                ..TaloConfig::default()
            },
            &ProgressBar::hidden(),
            &mut |_| Ok(()),
        )
        .unwrap()
    }

    #[test]
    fn never_keeps_registration_alone_and_final_fits_once() {
        let windows = chain(&[1.0, 1.0, 1.0]);
        let never = align_with(&windows, TpsSchedule::Never);
        assert!(never.alignment.windows.iter().all(|w| w.tps.is_none()));
        assert!(never.stats.refits.is_empty() && never.stats.warnings.is_empty());
        let last = align_with(&windows, TpsSchedule::Final);
        assert_eq!(last.stats.refits.len(), 3);
        assert!(last.stats.refits.iter().all(|r| r.after_window == 3));
        let online = align_with(&windows, TpsSchedule::Online);
        assert!(online.stats.refits.len() > 3);
    }

    #[test]
    fn every_schedule_gives_the_same_deformations() {
        // Windows with pose noise, so that the submaps disagree and the splines bend.
        let windows: Vec<WindowPrediction> = [1.0, 1.1, 0.9, 1.2, 1.0, 0.95, 1.05]
            .iter()
            .enumerate()
            .map(|(k, &s)| window(2 * k as u32..2 * k as u32 + 4, s, 0.02))
            .collect();
        let last = align_with(&windows, TpsSchedule::Final);
        let fits = |outcome: &Outcome| -> Vec<Option<crate::geom::ThinPlateSpline>> {
            outcome
                .alignment
                .windows
                .iter()
                .map(|w| w.tps.clone())
                .collect()
        };
        assert!(fits(&last).iter().all(Option::is_some));
        for schedule in [TpsSchedule::Online, TpsSchedule::Every(2)] {
            let other = align_with(&windows, schedule);
            assert!(other.stats.refits.len() > last.stats.refits.len());
            assert_eq!(fits(&other), fits(&last), "{schedule}");
        }
    }

    /// Aligns four windows of `drive` ([`Drive::degenerate_windows`]) and checks that every
    /// number handed on is finite.
    fn align_degenerate(drive: Drive, edit: impl Fn(usize, &mut WindowPrediction)) -> AlignStats {
        let windows = drive.degenerate_windows(edit);
        let outcome = align_talo(
            windows.len(),
            |k| Ok(Some(SparseWindow::of(windows[k].clone()))),
            0,
            &TaloConfig::default(),
            &ProgressBar::hidden(),
            &mut |_| Ok(()),
        )
        .unwrap();
        assert_outputs_finite(&outcome.alignment, &windows);
        outcome.stats
    }

    fn has_warning(stats: &AlignStats, words: &str) -> bool {
        stats.warnings.iter().any(|w| w.contains(words))
    }

    #[test]
    fn a_stationary_vehicle_warns_and_keeps_every_output_finite() {
        let stats = align_degenerate(
            Drive {
                speed: 0.0,
                yaw_rate: 0.0,
                ..Drive::CORRIDOR
            },
            |_, _| {},
        );
        assert!(
            has_warning(&stats, "did not move apart"),
            "{:?}",
            stats.warnings
        );
        for window in &stats.windows[1..] {
            let scale = window.scale.unwrap();
            assert!(
                scale.from_poses.is_none() && scale.applied.is_finite(),
                "{scale:?}"
            );
        }
    }

    #[test]
    fn a_turn_on_the_spot_warns_and_keeps_every_output_finite() {
        let stats = align_degenerate(
            Drive {
                speed: 0.0,
                yaw_rate: 0.2,
                ..Drive::CORRIDOR
            },
            |_, _| {},
        );
        assert!(
            has_warning(&stats, "did not move apart"),
            "{:?}",
            stats.warnings
        );
    }

    #[test]
    fn control_points_on_one_plane_keep_every_output_finite() {
        let stats = align_degenerate(
            Drive {
                ground_only: true,
                ..Drive::CORRIDOR
            },
            |_, _| {},
        );
        // The warp of a planar control set is either fitted (the TPS's regularisation copes) or
        // refused with its reason; either way it is recorded, never NaN.
        assert_eq!(
            stats.tps_fallbacks,
            stats
                .warnings
                .iter()
                .filter(|w| w.contains("registration alone"))
                .count()
        );
        assert!(stats.control_points > 0);
    }

    #[test]
    fn a_one_camera_rig_aligns_without_warnings() {
        let stats = align_degenerate(
            Drive {
                cameras: 1,
                ..Drive::CORRIDOR
            },
            |_, _| {},
        );
        assert!(stats.warnings.is_empty(), "{:?}", stats.warnings);
    }

    #[test]
    fn a_window_without_confident_overlap_warns_and_falls_back_to_the_poses() {
        let stats = align_degenerate(Drive::CORRIDOR, no_confident_overlap_in_window_2);
        assert!(
            has_warning(&stats, "window 2: no confident point shared with window 1"),
            "{:?}",
            stats.warnings
        );
        let scale = stats.windows[2].scale.unwrap();
        assert!(scale.from_points.is_none());
        assert!(
            (scale.applied - scale.from_poses.unwrap()).abs() < 1e-9,
            "{scale:?}"
        );
    }
}
