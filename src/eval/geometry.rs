//! Geometry metrics (DESIGN.md §7, paper §4.1): accuracy is the mean distance from each predicted
//! point to its nearest ground-truth point, completeness the mean distance from each ground-truth
//! point to its nearest predicted point, each distance clamped at `max_dist_m` (10 m in the paper,
//! so that a diverged reconstruction cannot dominate), and Chamfer their mean. Both directions use
//! kd-trees with queries in parallel, bounded by the clamp.
//!
//! Beside them, from the same nearest-neighbour distances, precision, recall and F-score at
//! distance thresholds τ as Tanks and Temples (Knapitsch et al., SIGGRAPH 2017, §4) and ETH3D
//! (Schöps et al., CVPR 2017) define them: precision is the fraction of predicted points closer
//! than τ to the ground truth, recall the fraction of ground-truth points closer than τ to the
//! prediction, and F = 2PR / (P + R). Completeness rewards stray points (a random outlier far
//! from the rest lowers the distance of the ground truth around it); in the F-score it only adds to
//! precision's denominator. Completeness and recall can be limited to the ground truth within a
//! range of the trajectory ([`TrajectoryRange`]), so that regions no camera reconstructs do not
//! decide a comparison.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::geom::{CellMap, CellSet, KdTree, Vec3, VoxelGrid};

/// The paper's clamp of per-point distances, metres.
pub const DEFAULT_MAX_DIST_M: f64 = 10.0;

/// The F-score's distance thresholds τ by default, metres (`--fscore-at`).
pub const DEFAULT_FSCORE_AT_M: [f64; 2] = [0.2, 0.5];

/// How a predicted cloud is scored; `Default` is the paper's clamp, the default thresholds and
/// every ground-truth point counted.
#[derive(Clone, Debug, PartialEq)]
pub struct GeometrySettings {
    /// The clamp of every per-point distance, metres (`--max-dist`).
    pub max_dist_m: f64,
    /// The F-score's thresholds τ, metres, each in (0, `max_dist_m`] (`--fscore-at`).
    pub fscore_at_m: Vec<f64>,
    /// Count only the ground truth near the trajectory in completeness and recall
    /// (`--max-range`); `None` = all of it.
    pub range: Option<TrajectoryRange>,
}

impl Default for GeometrySettings {
    fn default() -> Self {
        GeometrySettings {
            max_dist_m: DEFAULT_MAX_DIST_M,
            fscore_at_m: DEFAULT_FSCORE_AT_M.to_vec(),
            range: None,
        }
    }
}

impl GeometrySettings {
    /// An input error (exit 2) naming the option of the first invalid value.
    pub fn validate(&self) -> Result<()> {
        if !(self.max_dist_m > 0.0 && self.max_dist_m.is_finite()) {
            return Err(Error::Input(format!(
                "eval: --max-dist must be positive, got {}",
                self.max_dist_m
            )));
        }
        if let Some(tau_m) = self
            .fscore_at_m
            .iter()
            .find(|&&tau_m| !(tau_m > 0.0 && tau_m <= self.max_dist_m))
        {
            return Err(Error::Input(format!(
                "eval: --fscore-at {tau_m}: every threshold must be positive and at most --max-dist ({} m), beyond which distances are clamped",
                self.max_dist_m
            )));
        }
        if let Some(range) = &self.range
            && !(range.max_range_m > 0.0 && range.max_range_m.is_finite())
        {
            return Err(Error::Input(format!(
                "eval: --max-range must be a positive length in metres, got {}",
                range.max_range_m
            )));
        }
        Ok(())
    }
}

/// The ground truth that counts for completeness and recall: the points within `max_range_m` of
/// the nearest of `camera_centres`.
#[derive(Clone, Debug, PartialEq)]
pub struct TrajectoryRange {
    /// Ground-truth camera centres of the reference trajectory, world metres.
    pub camera_centres: Vec<Vec3>,
    /// Largest distance of a counted ground-truth point from the nearest centre, metres.
    pub max_range_m: f64,
}

impl TrajectoryRange {
    /// The points of `points` within range, in their order; `None` without camera centres.
    pub fn points_within(&self, points: &[Vec3]) -> Option<Vec<Vec3>> {
        let centres = KdTree::new(&self.camera_centres)?;
        Some(
            points
                .par_iter()
                .filter(|p| centres.nearest_within(p, self.max_range_m).is_some())
                .copied()
                .collect(),
        )
    }
}

/// Precision, recall and F-score at one distance threshold.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FScore {
    /// The threshold τ, metres.
    pub tau_m: f64,
    /// Fraction of predicted points closer than τ to the ground truth.
    pub precision: f64,
    /// Fraction of (counted) ground-truth points closer than τ to the prediction.
    pub recall: f64,
    /// `2·precision·recall / (precision + recall)`, 0 when both are 0.
    pub fscore: f64,
}

impl FScore {
    fn new(tau_m: f64, precision: f64, recall: f64) -> FScore {
        let sum = precision + recall;
        FScore {
            tau_m,
            precision,
            recall,
            fscore: if sum > 0.0 {
                2.0 * precision * recall / sum
            } else {
                0.0
            },
        }
    }
}

/// The per-point truth error of a synthetic scene's map: each map point against the true surface
/// point of the pixel it came from (see `eval::truth`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TruthError {
    /// Mean distance from a map point to its pixel's true surface point, metres.
    #[serde(rename = "truth_error_mean_m")]
    pub mean_m: f64,
    /// Median of the same distances, metres.
    #[serde(rename = "truth_error_median_m")]
    pub median_m: f64,
    /// Map points scored.
    #[serde(rename = "truth_error_points")]
    pub points: usize,
    /// Map points whose pixel has no valid true depth (sky, outside the image), not scored.
    #[serde(rename = "truth_error_skipped_points")]
    pub skipped_points: usize,
}

/// The geometry of a predicted cloud against the ground truth: the paper's accuracy, completeness
/// and Chamfer distance, and the F-score, the range limit and the truth error beside them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GeometryMetrics {
    /// Mean clamped distance from predicted points to the ground truth, metres.
    pub accuracy_m: f64,
    /// Mean clamped distance from (counted) ground-truth points to the prediction, metres.
    pub completeness_m: f64,
    /// `(accuracy_m + completeness_m) / 2`, metres.
    pub chamfer_m: f64,
    /// The clamp applied to every per-point distance, metres.
    pub max_dist_m: f64,
    /// Voxel edge both clouds were downsampled with, metres, if any.
    pub voxel_m: Option<f64>,
    /// Points of the (aligned, downsampled) prediction.
    pub predicted_points: usize,
    /// Points of the (visible, downsampled) ground truth, all of them (accuracy and precision are
    /// measured against all).
    pub gt_points: usize,
    /// Fraction of predicted points farther than `max_dist_m` from the ground truth.
    pub accuracy_clamped_fraction: f64,
    /// Fraction of (counted) ground-truth points farther than `max_dist_m` from the prediction.
    pub completeness_clamped_fraction: f64,
    /// Precision, recall and F-score at each threshold of `--fscore-at`, in its order.
    #[serde(default)]
    pub fscore: Vec<FScore>,
    /// With `--max-range`: completeness and recall count only the ground-truth points within
    /// this distance of the nearest ground-truth camera centre of the reference trajectory, metres.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_range_m: Option<f64>,
    /// Ground-truth points that count for completeness and recall (`gt_points` without a range).
    #[serde(default)]
    pub gt_points_in_range: usize,
    /// The per-point truth error (synthetic scenes with depth maps; run folders only).
    #[serde(flatten, default, skip_serializing_if = "Option::is_none")]
    pub truth_error: Option<TruthError>,
    /// With `--refine-icp`: how the map was moved after the trajectory's alignment, before all of
    /// the above was measured.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub refinement: Option<super::refine::Refinement>,
}

/// One direction's nearest-neighbour distances, summarised.
#[derive(Clone, Debug, PartialEq)]
pub struct DistanceSummary {
    /// Mean of `min(distance, clamp)`, metres.
    pub mean_m: f64,
    /// Fraction of queries farther than the clamp.
    pub clamped_fraction: f64,
    /// Fraction of queries closer than each threshold, in the thresholds' order.
    pub within_fraction: Vec<f64>,
}

/// A cloud prepared for clamped nearest-neighbour distances: its kd-tree, and the cells it
/// occupies in a grid whose edge is the clamp, so that a query with no occupied cell among its 27
/// neighbours (farther than the clamp from everything, as most points of a diverged
/// reconstruction are) is settled without a tree search.
pub struct ClampedReference {
    tree: KdTree,
    grid: VoxelGrid,
    occupied: CellSet,
    max_dist_m: f64,
}

impl ClampedReference {
    /// `None` for an empty cloud or a non-finite coordinate. The tree takes the points, ordered
    /// in place: the cloud is never held twice.
    pub fn new(points: Vec<Vec3>, max_dist_m: f64) -> Option<ClampedReference> {
        let grid = VoxelGrid {
            origin: Vec3::zeros(),
            cell: max_dist_m,
        };
        let tree = KdTree::from_vec(points)?;
        // The cells are inserted one by one: `collect` would reserve a slot for every point
        // (hundreds of MB on a map of millions), though the cells are far fewer.
        let mut occupied = CellSet::default();
        for p in tree.points_in_order() {
            occupied.insert(grid.index(p));
        }
        Some(ClampedReference {
            tree,
            grid,
            occupied,
            max_dist_m,
        })
    }

    /// The distance from `query` to the nearest point if it is at most the clamp.
    pub fn distance_within_clamp(&self, query: &Vec3) -> Option<f64> {
        self.distance_within_clamp_from(query, &mut 0)
    }

    /// The distance from `query` to the nearest point if it is at most the clamp, searched from
    /// the bound of the point at `hint` (a position in the tree's order, which the nearest point's
    /// replaces).
    fn distance_within_clamp_from(&self, query: &Vec3, hint: &mut usize) -> Option<f64> {
        if !self.near(query) {
            return None;
        }
        let (distance, at) = self
            .tree
            .nearest_within_from(query, self.max_dist_m, *hint)?;
        *hint = at;
        Some(distance)
    }

    /// Whether a point can be within the clamp of `query`: one is in its cell or a neighbour.
    fn near(&self, query: &Vec3) -> bool {
        let [i, j, k] = self.grid.index(query);
        self.occupied.contains(&[i, j, k])
            || (-1..=1).any(|di| {
                (-1..=1)
                    .any(|dj| (-1..=1).any(|dk| self.occupied.contains(&[i + di, j + dj, k + dk])))
            })
    }

    /// The cloud's points in its tree's order (nearby points together): the order to query
    /// another cloud with them in ([`KdTree::points_in_order`]).
    pub fn points_in_order(&self) -> &[Vec3] {
        self.tree.points_in_order()
    }

    /// One pass over `queries`, in parallel: the mean of `min(distance to the nearest point,
    /// clamp)`, the fraction of queries that were clamped, and the fraction closer than each of
    /// `thresholds_m` (each at most the clamp). `queries` must not be empty; in an order that keeps
    /// nearby points together (a tree's, [`Self::points_in_order`]) they are answered several
    /// times faster than in an arbitrary one.
    pub fn summarise(&self, queries: &[Vec3], thresholds_m: &[f64]) -> DistanceSummary {
        // The sums are taken over fixed runs of queries, and the runs' sums in order, so that they
        // do not depend on how the runs were shared out among threads: a run evaluated twice gives
        // the same bits.
        let zero = || (0.0, 0usize, vec![0usize; thresholds_m.len()]);
        let runs: Vec<(f64, usize, Vec<usize>)> = queries
            .par_chunks(SUMMARY_RUN)
            .map(|run| {
                // Queries in a run are mostly near each other: each searches from the bound the
                // nearest point of the one before sets.
                let mut hint = 0;
                run.iter()
                    .fold(zero(), |(mut sum, mut clamped, mut within), q| {
                        match self.distance_within_clamp_from(q, &mut hint) {
                            Some(distance) => {
                                sum += distance;
                                for (count, tau_m) in within.iter_mut().zip(thresholds_m) {
                                    *count += usize::from(distance < *tau_m);
                                }
                            }
                            None => {
                                sum += self.max_dist_m;
                                clamped += 1;
                            }
                        }
                        (sum, clamped, within)
                    })
            })
            .collect();
        let (sum, clamped, within) = runs.into_iter().fold(zero(), |a, b| {
            let within = a.2.iter().zip(&b.2).map(|(x, y)| x + y).collect();
            (a.0 + b.0, a.1 + b.1, within)
        });
        let n = queries.len() as f64;
        DistanceSummary {
            mean_m: sum / n,
            clamped_fraction: clamped as f64 / n,
            within_fraction: within.into_iter().map(|c| c as f64 / n).collect(),
        }
    }
}

/// The queries each term of [`DistanceSummary`]'s sums is taken over in turn.
const SUMMARY_RUN: usize = 4096;

/// The geometry metrics of `predicted` against `gt` with `settings` (without the truth error,
/// which needs the run's windows). An empty cloud or a non-finite coordinate fails (exit 1); bad
/// settings, or no ground-truth point within the range, are input errors (exit 2).
pub fn geometry_metrics(
    predicted: Vec<Vec3>,
    gt: Vec<Vec3>,
    settings: &GeometrySettings,
) -> Result<GeometryMetrics> {
    settings.validate()?;
    let max_dist_m = settings.max_dist_m;
    let (predicted_points, gt_points) = (predicted.len(), gt.len());
    let empty =
        || Error::Failed("eval: a point cloud is empty or not finite after alignment".into());
    let (gt_reference, predicted_reference) = rayon::join(
        || ClampedReference::new(gt, max_dist_m),
        || ClampedReference::new(predicted, max_dist_m),
    );
    let (gt_reference, predicted_reference) = (
        gt_reference.ok_or_else(empty)?,
        predicted_reference.ok_or_else(empty)?,
    );
    // Each cloud queries the other in its own tree's order.
    let counted = match &settings.range {
        Some(range) => {
            let counted = range
                .points_within(gt_reference.points_in_order())
                .ok_or_else(|| {
                    Error::Input("eval: --max-range needs the ground-truth trajectory".into())
                })?;
            if counted.is_empty() {
                return Err(Error::Input(format!(
                    "eval: none of the {} ground-truth points lies within --max-range {} m of the trajectory",
                    gt_points, range.max_range_m
                )));
            }
            Some(counted)
        }
        None => None,
    };
    let counted = counted.as_deref().unwrap_or(gt_reference.points_in_order());
    let taus = &settings.fscore_at_m;
    let (accuracy, completeness) = rayon::join(
        || gt_reference.summarise(predicted_reference.points_in_order(), taus),
        || predicted_reference.summarise(counted, taus),
    );
    let fscore = taus
        .iter()
        .zip(
            accuracy
                .within_fraction
                .iter()
                .zip(&completeness.within_fraction),
        )
        .map(|(&tau_m, (&precision, &recall))| FScore::new(tau_m, precision, recall))
        .collect();
    Ok(GeometryMetrics {
        accuracy_m: accuracy.mean_m,
        completeness_m: completeness.mean_m,
        chamfer_m: 0.5 * (accuracy.mean_m + completeness.mean_m),
        max_dist_m,
        voxel_m: None,
        predicted_points,
        gt_points,
        accuracy_clamped_fraction: accuracy.clamped_fraction,
        completeness_clamped_fraction: completeness.clamped_fraction,
        fscore,
        max_range_m: settings.range.as_ref().map(|r| r.max_range_m),
        gt_points_in_range: counted.len(),
        truth_error: None,
        refinement: None,
    })
}

/// One point per occupied cell of a grid of edge `voxel_m` with its corner at the origin: the
/// mean of the cell's points. The result is ordered by cell index (deterministic).
pub fn voxel_downsample(points: &[Vec3], voxel_m: f64) -> Vec<Vec3> {
    let grid = VoxelGrid {
        origin: Vec3::zeros(),
        cell: voxel_m,
    };
    let mut cells: CellMap<(Vec3, usize)> = CellMap::default();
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

    fn clamped_at(max_dist_m: f64) -> GeometrySettings {
        GeometrySettings {
            max_dist_m,
            fscore_at_m: vec![0.3, max_dist_m],
            range: None,
        }
    }

    #[test]
    fn summaries_do_not_depend_on_the_threads() {
        // Points on a coarse lattice, many of them equal, and a reference cloud.
        let mut rng = rng(71);
        let queries: Vec<Vec3> = (0..60_000)
            .map(|_| random_vector(&mut rng, 2.0).map(|v| (v * 8.0).round() / 8.0))
            .collect();
        let reference = ClampedReference::new(cloud_near(&queries, 72), 0.5).unwrap();
        let summary = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| reference.summarise(&queries, &[0.05, 0.2]))
        };
        let one = summary(1);
        for threads in [2, 3, 7] {
            let many = summary(threads);
            assert_eq!(
                one.mean_m.to_bits(),
                many.mean_m.to_bits(),
                "{threads} threads"
            );
            assert_eq!(one, many);
        }
    }

    /// Points scattered around `points`' first few thousand.
    fn cloud_near(points: &[Vec3], seed: u64) -> Vec<Vec3> {
        let mut rng = rng(seed);
        points
            .iter()
            .take(5_000)
            .map(|p| p + random_vector(&mut rng, 0.3))
            .collect()
    }

    fn brute_force_nearest(p: &Vec3, to: &[Vec3]) -> f64 {
        to.iter()
            .map(|q| (p - q).norm())
            .fold(f64::INFINITY, f64::min)
    }

    /// The fraction of `from` closer than `tau_m` to a point of `to`, by trying every pair.
    fn brute_force_within(from: &[Vec3], to: &[Vec3], tau_m: f64) -> f64 {
        let within = from
            .iter()
            .filter(|p| brute_force_nearest(p, to) < tau_m)
            .count();
        within as f64 / from.len() as f64
    }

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
            let m =
                geometry_metrics(predicted.clone(), gt.clone(), &clamped_at(max_dist_m)).unwrap();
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
        let clamped =
            geometry_metrics(predicted.clone(), gt.clone(), &GeometrySettings::default()).unwrap();
        assert!(
            unclamped > clamped.accuracy_m + 0.1,
            "the clamp changes the result"
        );
    }

    #[test]
    fn precision_recall_and_fscore_equal_brute_force_at_every_threshold() {
        let mut rng = rng(53);
        let gt: Vec<Vec3> = (0..1500).map(|_| random_vector(&mut rng, 2.0)).collect();
        let predicted: Vec<Vec3> = (0..1200)
            .map(|i| random_vector(&mut rng, if i % 4 == 0 { 20.0 } else { 2.0 }))
            .collect();
        let settings = GeometrySettings {
            max_dist_m: 2.0,
            // A threshold at the clamp itself, where the grid shortcut settles the far queries.
            fscore_at_m: vec![0.2, 0.5, 2.0],
            range: None,
        };
        let m = geometry_metrics(predicted.clone(), gt.clone(), &settings).unwrap();
        assert_eq!(m.fscore.len(), 3);
        for (f, &tau_m) in m.fscore.iter().zip(&settings.fscore_at_m) {
            let precision = brute_force_within(&predicted, &gt, tau_m);
            let recall = brute_force_within(&gt, &predicted, tau_m);
            let fscore = 2.0 * precision * recall / (precision + recall);
            assert_eq!(f.tau_m, tau_m);
            assert!(
                (f.precision - precision).abs() < 1e-12,
                "{f:?} vs {precision}"
            );
            assert!((f.recall - recall).abs() < 1e-12, "{f:?} vs {recall}");
            assert!((f.fscore - fscore).abs() < 1e-12, "{f:?} vs {fscore}");
            // Neither trivially 0 nor 1, so that the agreement means something.
            assert!(precision > 0.01 && precision < 0.99 && recall > 0.01);
        }
        assert_eq!(m.gt_points_in_range, gt.len());
        assert_eq!(m.max_range_m, None);
    }

    /// Why the F-score exists: the paper's completeness is a mean distance from every ground-truth
    /// point to the nearest predicted point, so predicted points thrown a few metres off, where the
    /// prediction covers nothing, bring the nearest prediction closer to the ground truth there
    /// and *lower* (improve) completeness, though the map got worse. In the F-score each stray
    /// point farther than τ from the ground truth only adds to precision's denominator, so the
    /// same points lower it.
    #[test]
    fn stray_points_beyond_tau_lower_the_fscore_while_they_improve_completeness() {
        let mut rng = rng(54);
        // Ground truth: two walls 10 m apart; the prediction covers only the first, well.
        let wall = |rng: &mut rand_chacha::ChaCha8Rng, x: f64| -> Vec3 {
            let r = random_vector(rng, 1.0);
            Vec3::new(x + 0.01 * r.x, 4.0 * r.y, 2.0 * r.z)
        };
        let gt: Vec<Vec3> = (0..2000)
            .map(|i| wall(&mut rng, if i % 2 == 0 { 0.0 } else { 10.0 }))
            .collect();
        let predicted: Vec<Vec3> = gt
            .iter()
            .step_by(2)
            .map(|p| p + random_vector(&mut rng, 0.005))
            .collect();
        // Strays: 2 to 3 m in front of the uncovered wall, far beyond τ = 0.5 m from every
        // ground-truth point.
        let strays: Vec<Vec3> = (0..200)
            .map(|_| {
                let p = wall(&mut rng, 10.0);
                Vec3::new(
                    7.0 + random_vector(&mut rng, 0.1).x.abs().min(0.9),
                    p.y,
                    p.z,
                )
            })
            .collect();
        assert!(strays.iter().all(|p| brute_force_nearest(p, &gt) > 2.0));
        let with_strays: Vec<Vec3> = predicted.iter().chain(&strays).copied().collect();
        let settings = GeometrySettings {
            fscore_at_m: vec![0.2, 0.5],
            ..GeometrySettings::default()
        };
        let clean = geometry_metrics(predicted.clone(), gt.clone(), &settings).unwrap();
        let noisy = geometry_metrics(with_strays.clone(), gt.clone(), &settings).unwrap();
        assert!(
            noisy.completeness_m < clean.completeness_m - 1.0,
            "the strays improve completeness: {} → {}",
            clean.completeness_m,
            noisy.completeness_m
        );
        for (c, n) in clean.fscore.iter().zip(&noisy.fscore) {
            assert!(
                n.fscore < c.fscore - 0.02,
                "F@{}: {} → {}",
                c.tau_m,
                c.fscore,
                n.fscore
            );
            assert!(n.precision < c.precision, "they lower precision");
            assert_eq!(n.recall, c.recall, "and leave recall alone");
        }
    }

    #[test]
    fn max_range_counts_only_the_ground_truth_near_the_trajectory() {
        // A trajectory along x at the origin; ground truth: 100 points on the trajectory's line
        // within 5 m, and 50 points 40 m off it. The prediction is the near points exactly.
        let near: Vec<Vec3> = (0..100)
            .map(|i| Vec3::new(0.1 * i as f64, 3.0, 0.0))
            .collect();
        let far: Vec<Vec3> = (0..50)
            .map(|i| Vec3::new(0.1 * i as f64, 43.0, 0.0))
            .collect();
        let gt: Vec<Vec3> = near.iter().chain(&far).copied().collect();
        let centres: Vec<Vec3> = (0..11).map(|i| Vec3::new(i as f64, 0.0, 0.0)).collect();
        let settings = |range: Option<f64>| GeometrySettings {
            fscore_at_m: vec![0.5],
            range: range.map(|max_range_m| TrajectoryRange {
                camera_centres: centres.clone(),
                max_range_m,
            }),
            ..GeometrySettings::default()
        };
        // All points: the far third is 40 m from the prediction, clamped at 10 m.
        let all = geometry_metrics(near.clone(), gt.clone(), &settings(None)).unwrap();
        assert!((all.completeness_m - 10.0 / 3.0).abs() < 1e-12, "{all:?}");
        assert!((all.fscore[0].recall - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!(all.gt_points_in_range, 150);
        // Within 20 m of the trajectory: only the near points count, and they are covered.
        let ranged = geometry_metrics(near.clone(), gt.clone(), &settings(Some(20.0))).unwrap();
        assert_eq!(ranged.completeness_m, 0.0);
        assert_eq!(ranged.fscore[0].recall, 1.0);
        assert_eq!((ranged.gt_points_in_range, ranged.gt_points), (100, 150));
        assert_eq!(ranged.max_range_m, Some(20.0));
        // Accuracy and precision are measured against all of the ground truth either way.
        assert_eq!(ranged.accuracy_m, all.accuracy_m);
        assert_eq!(ranged.fscore[0].precision, all.fscore[0].precision);
        // A range that holds no ground truth is the user's mistake.
        assert!(matches!(
            geometry_metrics(near.clone(), gt.clone(), &settings(Some(1.0))),
            Err(Error::Input(_))
        ));
    }

    #[test]
    fn thresholds_beyond_the_clamp_are_refused() {
        let cloud = vec![Vec3::zeros()];
        let settings = GeometrySettings {
            max_dist_m: 1.0,
            fscore_at_m: vec![0.5, 2.0],
            range: None,
        };
        assert!(matches!(
            geometry_metrics(cloud.clone(), cloud.clone(), &settings),
            Err(Error::Input(message)) if message.contains("--fscore-at 2")
        ));
    }

    #[test]
    fn identical_clouds_have_zero_chamfer() {
        let mut rng = rng(51);
        let cloud: Vec<Vec3> = (0..500).map(|_| random_vector(&mut rng, 3.0)).collect();
        let m =
            geometry_metrics(cloud.clone(), cloud.clone(), &GeometrySettings::default()).unwrap();
        assert_eq!(
            (m.accuracy_m, m.completeness_m, m.chamfer_m),
            (0.0, 0.0, 0.0)
        );
        assert!(m.fscore.iter().all(|f| f.fscore == 1.0));
        assert!(geometry_metrics(Vec::new(), cloud.clone(), &GeometrySettings::default()).is_err());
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
