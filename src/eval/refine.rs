//! The map's placement refined onto the ground truth after the trajectory's alignment
//! (`talo eval --refine-icp M`), as the Tanks and Temples evaluation (Knapitsch et al., SIGGRAPH
//! 2017) refines the registration that its camera trajectory gives by an ICP of the dense clouds
//! before scoring.
//!
//! The paper aligns the camera centres by Umeyama and carries the map by the same transform
//! (§4.1). On a short, nearly straight and level drive the centres hardly constrain the roll
//! about the driving direction: a few centimetres of height noise in the estimated trajectory tilt
//! the whole map by a fraction of a degree, which moves points metres from the path by more than
//! the F-score's τ. The geometry metrics then score the trajectory's noise as much as the map. A
//! rigid point-to-point ICP of the aligned map onto the ground truth takes that tilt out (it
//! keeps the scale, which the path's length fixes well), so that the metrics measure the map's
//! own shape. It is an option beside the paper's protocol, not a replacement: the default scores
//! as the paper does.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::geom::{KdTree, Rows4, Sim3, Vec3, rotation_angle_deg, umeyama};

/// The most map points the refinement pairs up, taken at an even stride through the map.
const SAMPLED_POINTS: usize = 200_000;

/// The most ICP iterations.
const MAX_ITERATIONS: usize = 100;

/// The refinement has converged when an iteration moves the sampled points by less than this
/// fraction of the pairing distance (root mean square). Point-to-point ICP creeps on for hundreds
/// of iterations along what the ground truth leaves nearly free (along a straight road between its
/// walls) by a fraction of a millimetre each, which changes no metric.
const CONVERGED: f64 = 1e-3;

/// How the aligned map was moved onto the ground truth; in `metrics.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Refinement {
    /// The largest distance of a map point from its ground-truth partner, metres (`--refine-icp`).
    pub max_pair_m: f64,
    /// Map points the refinement paired up (an even sample of the map).
    pub sampled_points: usize,
    /// Of them, those with a partner within `max_pair_m` at the last iteration.
    pub paired_points: usize,
    pub iterations: usize,
    /// The angle of the refinement's rotation, degrees.
    pub rotation_deg: f64,
    /// The length of its translation, metres.
    pub translation_m: f64,
    /// The refinement as a 4×4 row-major rigid transform, from the trajectory-aligned map to
    /// the ground-truth world.
    pub T_world_from_aligned: Rows4,
}

/// The rigid transform that moves `aligned` (the map after the trajectory's alignment) onto the
/// ground truth `gt`: point-to-point ICP, each sampled map point paired with its nearest
/// ground-truth point within `max_pair_m`, the transform re-fitted to all pairs (Umeyama without
/// scale) until it stops moving. Fails when fewer than 3 points find a partner.
pub fn refine_onto(aligned: &[Vec3], gt: &[Vec3], max_pair_m: f64) -> Result<(Sim3, Refinement)> {
    let tree = KdTree::new(gt)
        .ok_or_else(|| Error::Failed("eval: the ground truth is empty or not finite".into()))?;
    let stride = aligned.len().div_ceil(SAMPLED_POINTS).max(1);
    let sample: Vec<Vec3> = aligned.iter().step_by(stride).copied().collect();
    let mut T = Sim3::identity();
    let (mut iterations, mut paired_points) = (0, 0);
    while iterations < MAX_ITERATIONS {
        iterations += 1;
        // Each paired point as sampled, where it lies now, and its partner.
        let pairs: Vec<(Vec3, Vec3, Vec3)> = sample
            .par_iter()
            .filter_map(|p| {
                let at = T.transform_point(p);
                let partner = tree.nearest_within(&at, max_pair_m)?;
                Some((*p, at, gt[partner.index]))
            })
            .collect();
        let (from, to): (Vec<Vec3>, Vec<Vec3>) = pairs.iter().map(|&(p, _, q)| (p, q)).unzip();
        paired_points = from.len();
        let Some(next) = umeyama(&from, &to, false) else {
            return Err(Error::Failed(format!(
                "eval: --refine-icp {max_pair_m}: {paired_points} of {} sampled map points lie within {max_pair_m} m of the ground truth after the trajectory's alignment, at least 3 are needed (raise the distance)",
                sample.len()
            )));
        };
        // Summed in order, so that the same inputs stop at the same iteration.
        let moved_squared: f64 = pairs
            .iter()
            .map(|(p, at, _)| (next.transform_point(p) - at).norm_squared())
            .sum();
        T = next;
        if moved_squared.sqrt() < CONVERGED * max_pair_m * (from.len() as f64).sqrt() {
            break;
        }
    }
    let m = T.to_matrix();
    let refinement = Refinement {
        max_pair_m,
        sampled_points: sample.len(),
        paired_points,
        iterations,
        rotation_deg: rotation_angle_deg(&T.rotation),
        translation_m: T.translation.norm(),
        T_world_from_aligned: std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)])),
    };
    Ok((T, refinement))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::Mat3;

    /// A floor and two walls, 8 m across, 12,000 random points on each: a shape ICP can lock onto
    /// in every direction.
    fn room() -> Vec<Vec3> {
        use rand::RngExt;
        let mut rng = crate::geom::testing::rng(7);
        let mut uniform = || 8.0 * rng.random::<f64>();
        (0..12_000)
            .flat_map(|_| {
                let (a, b) = (uniform(), uniform());
                let (c, d) = (uniform(), uniform());
                let (e, f) = (uniform(), uniform());
                [
                    Vec3::new(a, b, 0.0),
                    Vec3::new(c, 0.0, 0.5 * d),
                    Vec3::new(0.0, e, 0.5 * f),
                ]
            })
            .collect()
    }

    fn tilted(points: &[Vec3], T: &Sim3) -> Vec<Vec3> {
        points.iter().map(|p| T.transform_point(p)).collect()
    }

    #[test]
    fn a_roll_about_the_path_and_a_shift_are_undone() {
        // The size of what the trajectory's alignment left on a short straight mono drive: 0.76°
        // about the driving direction and 0.2 m, more than the points' spacing.
        let gt = room();
        let rotation =
            *nalgebra::Rotation3::from_euler_angles(0.76f64.to_radians(), 0.0, 0.0).matrix();
        let misplaced = Sim3 {
            scale: 1.0,
            rotation,
            translation: Vec3::new(0.05, 0.21, -0.02),
        };
        let map = tilted(&gt, &misplaced);
        let (T, refinement) = refine_onto(&map, &gt, 0.5).unwrap();
        let recovered = T * misplaced;
        assert!(
            rotation_angle_deg(&recovered.rotation) < 1e-6,
            "{refinement:?}"
        );
        assert!(recovered.translation.norm() < 1e-6, "{refinement:?}");
        assert_eq!(recovered.scale, 1.0, "the scale is kept");
        let angle = rotation_angle_deg(&misplaced.rotation);
        assert!(
            (refinement.rotation_deg - angle).abs() < 1e-4,
            "{refinement:?}"
        );
        assert_eq!(refinement.paired_points, refinement.sampled_points);
        assert!(refinement.iterations < MAX_ITERATIONS, "{refinement:?}");
    }

    #[test]
    fn a_map_in_place_stays_in_place() {
        let gt = room();
        let (T, refinement) = refine_onto(&gt, &gt, 0.5).unwrap();
        assert!((T.rotation - Mat3::identity()).abs().max() < 1e-12);
        assert!(T.translation.norm() < 1e-12);
        assert_eq!(refinement.iterations, 1);
    }

    #[test]
    fn a_map_farther_than_the_pairing_distance_is_refused() {
        let gt = room();
        let far = Sim3 {
            translation: Vec3::new(0.0, 0.0, 50.0),
            ..Sim3::identity()
        };
        let error = refine_onto(&tilted(&gt, &far), &gt, 0.5).unwrap_err();
        assert!(matches!(error, Error::Failed(_)), "{error}");
        assert!(error.to_string().contains("--refine-icp 0.5"), "{error}");
    }
}
