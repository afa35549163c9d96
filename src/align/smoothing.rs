//! Gaussian smoothing of a submap's displacement field (paper §3.5, the equations after eq. 5):
//! each control point's target is its own position plus the Gaussian-weighted mean displacement
//! `p̄_j − p_j` of its Q nearest control points, `w_ij ∝ exp(−d_ij² / 2σ²)`, σ the median
//! distance to the Q-th neighbour.

use rayon::prelude::*;

use crate::geom::{Neighbour, Vec3};

/// Smoothed targets for `sources` (the submap's observations) moving to `targets` (canonical),
/// with each source's Q nearest sources given (indices into `sources`, nearest first, the point
/// itself included; the pipeline shares them with the MAD filter).
pub fn smooth_among(
    sources: &[Vec3],
    targets: &[Vec3],
    neighbourhoods: &[Vec<Neighbour>],
) -> Vec<Vec3> {
    let mut farthest: Vec<f64> = neighbourhoods
        .iter()
        .filter_map(|n| n.last().map(|x| x.distance))
        .collect();
    if farthest.is_empty() {
        return Vec::new();
    }
    let half = farthest.len() / 2;
    let sigma = *farthest.select_nth_unstable_by(half, f64::total_cmp).1;
    sources
        .par_iter()
        .zip(neighbourhoods)
        .map(|(p, neighbourhood)| {
            let weight = |d: f64| {
                if sigma > 0.0 {
                    (-(d * d) / (2.0 * sigma * sigma)).exp()
                } else {
                    1.0
                }
            };
            let (mut total, mut shift) = (0.0, Vec3::zeros());
            for n in neighbourhood {
                let w = weight(n.distance);
                total += w;
                shift += w * (targets[n.index] - sources[n.index]);
            }
            p + shift / total
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// [`smooth_among`] over each source's `neighbours` nearest sources.
    fn smooth_targets(sources: &[Vec3], targets: &[Vec3], neighbours: usize) -> Vec<Vec3> {
        let tree = crate::geom::KdTree::new(sources).expect("sources");
        smooth_among(sources, targets, &tree.nearest_k_batch(sources, neighbours))
    }

    fn grid() -> Vec<Vec3> {
        (0..400)
            .map(|i| Vec3::new((i % 20) as f64, (i / 20) as f64, ((i * 7) % 5) as f64 * 0.3))
            .collect()
    }

    #[test]
    fn a_constant_displacement_field_is_returned_unchanged() {
        let sources = grid();
        let shift = Vec3::new(0.3, -0.2, 0.1);
        let targets: Vec<Vec3> = sources.iter().map(|p| p + shift).collect();
        for (smoothed, target) in smooth_targets(&sources, &targets, 32).iter().zip(&targets) {
            assert!((smoothed - target).norm() < 1e-12);
        }
    }

    #[test]
    fn an_isolated_spike_is_spread_out() {
        let sources = grid();
        let mut targets = sources.clone();
        targets[210] += Vec3::new(0.0, 0.0, 1.0);
        let smoothed = smooth_targets(&sources, &targets, 32);
        let lift = smoothed[210].z - sources[210].z;
        assert!(lift > 0.0 && lift < 0.5, "the spike is damped: {lift}");
        assert!(
            smoothed[211].z > sources[211].z,
            "and shared with its neighbours"
        );
        assert!(
            (smoothed[0] - sources[0]).norm() < 1e-12,
            "far points do not move"
        );
    }
}
