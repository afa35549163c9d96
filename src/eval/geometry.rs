//! Geometry metrics (DESIGN.md §7, paper §4.1): accuracy is the mean distance from each predicted
//! point to its nearest ground-truth point, completeness the mean distance from each ground-truth
//! point to its nearest predicted point, each distance clamped at `max_dist_m` (10 m in the paper,
//! so that a diverged reconstruction cannot dominate), and Chamfer their mean. Both directions use
//! kd-trees with queries in parallel, bounded by the clamp.

use std::collections::{HashMap, HashSet};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::geom::{KdTree, Vec3, VoxelGrid};

/// The paper's clamp of per-point distances, metres.
pub const DEFAULT_MAX_DIST_M: f64 = 10.0;

/// Accuracy, completeness and Chamfer distance of a predicted cloud against the ground truth.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GeometryMetrics {
    /// Mean clamped distance from predicted points to the ground truth, metres.
    pub accuracy_m: f64,
    /// Mean clamped distance from ground-truth points to the prediction, metres.
    pub completeness_m: f64,
    /// `(accuracy_m + completeness_m) / 2`, metres.
    pub chamfer_m: f64,
    /// The clamp applied to every per-point distance, metres.
    pub max_dist_m: f64,
    /// Voxel edge both clouds were downsampled with, metres, if any.
    pub voxel_m: Option<f64>,
    /// Points of the (aligned, downsampled) prediction.
    pub predicted_points: usize,
    /// Points of the (visible, downsampled) ground truth.
    pub gt_points: usize,
    /// Fraction of predicted points farther than `max_dist_m` from the ground truth.
    pub accuracy_clamped_fraction: f64,
    /// Fraction of ground-truth points farther than `max_dist_m` from the prediction.
    pub completeness_clamped_fraction: f64,
}

/// A cloud prepared for clamped nearest-neighbour distances: its kd-tree, and the cells it
/// occupies in a grid whose edge is the clamp, so that a query with no occupied cell among its 27
/// neighbours (farther than the clamp from everything, as most points of a diverged
/// reconstruction are) is settled without a tree search.
pub struct ClampedReference {
    tree: KdTree,
    grid: VoxelGrid,
    occupied: HashSet<[i64; 3]>,
    max_dist_m: f64,
}

impl ClampedReference {
    /// `None` for an empty cloud or a non-finite coordinate.
    pub fn new(points: &[Vec3], max_dist_m: f64) -> Option<ClampedReference> {
        let grid = VoxelGrid {
            origin: Vec3::zeros(),
            cell: max_dist_m,
        };
        let (tree, occupied) = rayon::join(
            || KdTree::new(points),
            || points.iter().map(|p| grid.index(p)).collect(),
        );
        Some(ClampedReference {
            tree: tree?,
            grid,
            occupied,
            max_dist_m,
        })
    }

    /// The distance from `query` to the nearest point if it is at most the clamp.
    pub fn distance_within_clamp(&self, query: &Vec3) -> Option<f64> {
        let [i, j, k] = self.grid.index(query);
        let near = self.occupied.contains(&[i, j, k])
            || (-1..=1).any(|di| {
                (-1..=1)
                    .any(|dj| (-1..=1).any(|dk| self.occupied.contains(&[i + di, j + dj, k + dk])))
            });
        if !near {
            return None;
        }
        self.tree
            .nearest_within(query, self.max_dist_m)
            .map(|n| n.distance)
    }

    /// The mean of `min(distance to the nearest point, clamp)` over `queries`, in parallel, and
    /// the fraction of queries that were clamped. `queries` must not be empty.
    pub fn mean_clamped_distance(&self, queries: &[Vec3]) -> (f64, f64) {
        // Queries in Z-order visit the tree's nodes in runs, several times faster than in the
        // random order of an arbitrary cloud (the mean does not depend on the order).
        let (sum, clamped) = z_ordered(queries)
            .par_iter()
            .map(|q| match self.distance_within_clamp(q) {
                Some(distance) => (distance, 0usize),
                None => (self.max_dist_m, 1),
            })
            .reduce(|| (0.0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
        let n = queries.len() as f64;
        (sum / n, clamped as f64 / n)
    }
}

/// The points sorted along a Z-order (Morton) curve over their bounding box, 21 bits per axis.
fn z_ordered(points: &[Vec3]) -> Vec<Vec3> {
    let (min, max) = points
        .par_iter()
        .fold(
            || (Vec3::repeat(f64::INFINITY), Vec3::repeat(f64::NEG_INFINITY)),
            |(lo, hi), p| (lo.inf(p), hi.sup(p)),
        )
        .reduce(
            || (Vec3::repeat(f64::INFINITY), Vec3::repeat(f64::NEG_INFINITY)),
            |a, b| (a.0.inf(&b.0), a.1.sup(&b.1)),
        );
    const CELLS: f64 = ((1u64 << 21) - 1) as f64;
    let extent = (max - min).max();
    let per_cell = if extent > 0.0 { CELLS / extent } else { 0.0 };
    let spread = |v: f64| {
        // The 21 bits of v, two zero bits after each.
        let mut x = (v.clamp(0.0, CELLS) as u64) & 0x1f_ffff;
        x = (x | (x << 32)) & 0x1f00000000ffff;
        x = (x | (x << 16)) & 0x1f0000ff0000ff;
        x = (x | (x << 8)) & 0x100f00f00f00f00f;
        x = (x | (x << 4)) & 0x10c30c30c30c30c3;
        (x | (x << 2)) & 0x1249249249249249
    };
    let mut keyed: Vec<(u64, Vec3)> = points
        .par_iter()
        .map(|p| {
            let cell = (p - min) * per_cell;
            (
                spread(cell.x) | spread(cell.y) << 1 | spread(cell.z) << 2,
                *p,
            )
        })
        .collect();
    keyed.par_sort_unstable_by_key(|(key, _)| *key);
    keyed.into_iter().map(|(_, p)| p).collect()
}

/// Accuracy, completeness and Chamfer of `predicted` against `gt`; `None` when either cloud is
/// empty or holds a non-finite coordinate, or the clamp is not positive.
pub fn geometry_metrics(
    predicted: &[Vec3],
    gt: &[Vec3],
    max_dist_m: f64,
) -> Option<GeometryMetrics> {
    if !(max_dist_m > 0.0) || !max_dist_m.is_finite() {
        return None;
    }
    let (gt_reference, predicted_reference) = rayon::join(
        || ClampedReference::new(gt, max_dist_m),
        || ClampedReference::new(predicted, max_dist_m),
    );
    let (gt_reference, predicted_reference) = (gt_reference?, predicted_reference?);
    let ((accuracy_m, accuracy_clamped), (completeness_m, completeness_clamped)) = rayon::join(
        || gt_reference.mean_clamped_distance(predicted),
        || predicted_reference.mean_clamped_distance(gt),
    );
    Some(GeometryMetrics {
        accuracy_m,
        completeness_m,
        chamfer_m: 0.5 * (accuracy_m + completeness_m),
        max_dist_m,
        voxel_m: None,
        predicted_points: predicted.len(),
        gt_points: gt.len(),
        accuracy_clamped_fraction: accuracy_clamped,
        completeness_clamped_fraction: completeness_clamped,
    })
}

/// One point per occupied cell of a grid of edge `voxel_m` with its corner at the origin: the
/// mean of the cell's points. The result is ordered by cell index (deterministic).
pub fn voxel_downsample(points: &[Vec3], voxel_m: f64) -> Vec<Vec3> {
    let grid = VoxelGrid {
        origin: Vec3::zeros(),
        cell: voxel_m,
    };
    let mut cells: HashMap<[i64; 3], (Vec3, usize)> = HashMap::new();
    for p in points {
        let cell = cells.entry(grid.index(p)).or_insert((Vec3::zeros(), 0));
        cell.0 += p;
        cell.1 += 1;
    }
    let mut cells: Vec<([i64; 3], (Vec3, usize))> = cells.into_iter().collect();
    cells.sort_unstable_by_key(|(index, _)| *index);
    cells
        .into_iter()
        .map(|(_, (sum, n))| sum / n as f64)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::testing::*;

    fn brute_force_mean(from: &[Vec3], to: &[Vec3], max_dist_m: f64) -> f64 {
        let total: f64 = from
            .iter()
            .map(|p| {
                to.iter()
                    .map(|q| (p - q).norm())
                    .fold(f64::INFINITY, f64::min)
                    .min(max_dist_m)
            })
            .sum();
        total / from.len() as f64
    }

    #[test]
    fn accuracy_and_completeness_equal_brute_force_with_the_clamp_exercised() {
        let mut rng = rng(50);
        // A prediction spread wider than the ground truth, so that many of its points lie beyond
        // the clamp, and the clamp is a small 1.5 m as well as the default 10 m.
        let gt: Vec<Vec3> = (0..3000).map(|_| random_vector(&mut rng, 4.0)).collect();
        let predicted: Vec<Vec3> = (0..2500)
            .map(|i| random_vector(&mut rng, if i % 3 == 0 { 30.0 } else { 4.0 }))
            .collect();
        for max_dist_m in [1.5, DEFAULT_MAX_DIST_M] {
            let m = geometry_metrics(&predicted, &gt, max_dist_m).unwrap();
            let accuracy = brute_force_mean(&predicted, &gt, max_dist_m);
            let completeness = brute_force_mean(&gt, &predicted, max_dist_m);
            assert!(
                (m.accuracy_m - accuracy).abs() < 1e-9,
                "{} vs {accuracy}",
                m.accuracy_m
            );
            assert!((m.completeness_m - completeness).abs() < 1e-9);
            assert!((m.chamfer_m - 0.5 * (accuracy + completeness)).abs() < 1e-9);
            assert!(
                m.accuracy_clamped_fraction > 0.05,
                "the clamp must be exercised"
            );
            assert_eq!((m.predicted_points, m.gt_points), (2500, 3000));
        }
        let unclamped = brute_force_mean(&predicted, &gt, f64::INFINITY);
        let clamped = geometry_metrics(&predicted, &gt, DEFAULT_MAX_DIST_M).unwrap();
        assert!(
            unclamped > clamped.accuracy_m + 0.1,
            "the clamp changes the result"
        );
    }

    #[test]
    fn z_order_keeps_every_point_and_orders_a_grid_along_the_curve() {
        let mut rng = rng(52);
        let points: Vec<Vec3> = (0..1000).map(|_| random_vector(&mut rng, 5.0)).collect();
        let mut sorted = z_ordered(&points);
        assert_eq!(sorted.len(), points.len());
        let key = |p: &Vec3| (p.x.to_bits(), p.y.to_bits(), p.z.to_bits());
        let mut original = points.clone();
        original.sort_by_key(key);
        sorted.sort_by_key(key);
        assert_eq!(original, sorted);
        // The corners of a unit cube come in Morton order: x varies fastest, then y, then z.
        let cube: Vec<Vec3> = (0..8)
            .rev()
            .map(|i| Vec3::new((i & 1) as f64, ((i >> 1) & 1) as f64, (i >> 2) as f64))
            .collect();
        let ordered = z_ordered(&cube);
        let expected: Vec<Vec3> = cube.into_iter().rev().collect();
        assert_eq!(ordered, expected);
    }

    #[test]
    fn identical_clouds_have_zero_chamfer() {
        let mut rng = rng(51);
        let cloud: Vec<Vec3> = (0..500).map(|_| random_vector(&mut rng, 3.0)).collect();
        let m = geometry_metrics(&cloud, &cloud, DEFAULT_MAX_DIST_M).unwrap();
        assert_eq!(
            (m.accuracy_m, m.completeness_m, m.chamfer_m),
            (0.0, 0.0, 0.0)
        );
        assert!(geometry_metrics(&[], &cloud, 10.0).is_none());
    }

    #[test]
    fn voxel_downsampling_keeps_one_mean_point_per_cell() {
        let points = [
            Vec3::new(0.1, 0.1, 0.1),
            Vec3::new(0.3, 0.3, 0.3),
            Vec3::new(1.5, 0.2, 0.2),
            Vec3::new(-0.2, 0.1, 0.1),
        ];
        let down = voxel_downsample(&points, 1.0);
        let expected = [
            Vec3::new(-0.2, 0.1, 0.1),
            Vec3::new(0.2, 0.2, 0.2),
            Vec3::new(1.5, 0.2, 0.2),
        ];
        assert_eq!(down.len(), 3);
        for (a, b) in down.iter().zip(&expected) {
            assert!((a - b).norm() < 1e-15, "{a} vs {b}");
        }
    }
}
