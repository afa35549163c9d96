//! Scale estimation for models without metric scale (supplementary, "Additional Implementation
//! Details"): one closed-form least-squares scale between the overlap pointmaps after the
//! registration's rotation, each point taken relative to its own camera, so that
//! `x_prev − c_prev ≈ s · R (x − c)`:  `s = Σ aᵀb / Σ bᵀb`.
//!
//! The paper clips the scale to [0.7, 1.3], which assumes windows normalised alike (as VGGT's
//! per-window normalisation nearly does). talo clips the pointmap scale to that band around the
//! overlap cameras' baseline ratio (the scale the poses alone imply), which is the paper's band
//! when windows are normalised alike and keeps working when they are not.

use rayon::prelude::*;

use super::placed::{Overlap, Placed};
use crate::geom::Rigid3;

/// What the scale step found.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct ScaleEstimate {
    /// The least-squares scale of the overlap pointmaps; `None` when the overlap holds no
    /// confident point of both windows.
    pub from_points: Option<f64>,
    /// The ratio of the overlap cameras' baselines; `None` when they did not move apart (a
    /// stationary vehicle, a turn on the spot).
    pub from_poses: Option<f64>,
    /// The scale applied: `from_points` clipped to the band around `from_poses` (or 1); without
    /// points, the band's centre.
    pub applied: f64,
}

/// The scale for `window` relative to `previous` given the registration `H`
/// (`T_prev_window_from_window`).
pub fn estimate_scale(
    previous: &Placed,
    window: &Placed,
    overlap: &Overlap,
    H: &Rigid3,
    clip: [f64; 2],
    reference_camera: u32,
) -> ScaleEstimate {
    let (numerator, denominator) = overlap
        .pairs
        .par_iter()
        .zip(&overlap.confident)
        .map(|(&(a, b), confident)| {
            let (c_prev, c_window) = (previous.camera_centre(a), window.camera_centre(b));
            let (mut ab, mut bb) = (0.0, 0.0);
            for pixel in confident.iter() {
                let from_prev = previous.point_in_window(a, pixel) - c_prev;
                let from_window = H.rotation * (window.point_in_window(b, pixel) - c_window);
                ab += from_prev.dot(&from_window);
                bb += from_window.norm_squared();
            }
            (ab, bb)
        })
        .reduce(|| (0.0, 0.0), |x, y| (x.0 + y.0, x.1 + y.1));
    let from_points = (denominator > 0.0 && numerator > 0.0).then(|| numerator / denominator);
    let from_poses = baseline_ratio(previous, window, overlap, reference_camera);
    let centre = from_poses.unwrap_or(1.0);
    let applied = from_points
        .unwrap_or(centre)
        .clamp(clip[0] * centre, clip[1] * centre);
    ScaleEstimate {
        from_points,
        from_poses,
        applied,
    }
}

/// `Σ‖c_prev_i − c_prev_0‖ / Σ‖c_i − c_0‖` over the overlap's reference cameras, when they moved
/// apart by more than a millionth of the previous window's extent.
fn baseline_ratio(
    previous: &Placed,
    window: &Placed,
    overlap: &Overlap,
    reference_camera: u32,
) -> Option<f64> {
    let pairs: Vec<(usize, usize)> = overlap
        .reference_pairs(&previous.prediction, reference_camera)
        .collect();
    let centre = |placed: &Placed, s: usize| placed.camera_centre(s);
    let (first_prev, first) = *pairs.first()?;
    let (mut prev_length, mut length) = (0.0, 0.0);
    for &(a, b) in &pairs[1..] {
        prev_length += (centre(previous, a) - centre(previous, first_prev)).norm();
        length += (centre(window, b) - centre(window, first)).norm();
    }
    let extent = (0..previous.prediction.len())
        .map(|s| previous.camera_centre(s).norm())
        .fold(0.0, f64::max);
    (length > 1e-6 * extent.max(f64::MIN_POSITIVE) && prev_length > 0.0)
        .then(|| prev_length / length)
}

#[cfg(test)]
mod tests {
    use super::super::testing::{register_all_images, two_windows};
    use super::*;

    #[test]
    fn recovers_a_relative_scale_and_then_the_registration() {
        for true_scale in [0.5, 0.9, 1.0, 1.2, 2.5] {
            let (previous, mut window, overlap, truth) = two_windows(true_scale, 0.0);
            let H = register_all_images(&previous, &window, &overlap);
            let estimate = estimate_scale(&previous, &window, &overlap, &H, [0.7, 1.3], 0);
            assert!(
                (estimate.from_points.unwrap() - true_scale).abs() < 1e-6,
                "{estimate:?}"
            );
            assert!(
                (estimate.from_poses.unwrap() - true_scale).abs() < 1e-6,
                "{estimate:?}"
            );
            assert!((estimate.applied - true_scale).abs() < 1e-6);
            window.rescale(estimate.applied);
            let H = register_all_images(&previous, &window, &overlap);
            assert!(
                (H.to_matrix() - truth.to_matrix()).abs().max() < 1e-6,
                "scale {true_scale}"
            );
        }
    }

    #[test]
    fn a_wild_pointmap_scale_is_clipped_to_the_band_around_the_poses() {
        let (previous, mut window, overlap, _) = two_windows(1.0, 0.0);
        let points = window.trusted.images.iter_mut().flat_map(|i| &mut i.points);
        points.flatten().for_each(|x| *x *= 0.25);
        let H = register_all_images(&previous, &window, &overlap);
        let estimate = estimate_scale(&previous, &window, &overlap, &H, [0.7, 1.3], 0);
        let from_poses = estimate.from_poses.unwrap();
        assert!((from_poses - 1.0).abs() < 1e-9, "the poses were left alone");
        assert!(estimate.from_points.unwrap() > 2.0, "{estimate:?}");
        assert!((estimate.applied - 1.3 * from_poses).abs() < 1e-9);
    }
}
