//! Control-point aggregation (paper §3.5): a control point's canonical position is the mean of its
//! observations in world coordinates after a MAD filter — an observation is kept when its modified
//! z-score `0.6745 · d / MAD` is below the threshold, d its distance to the coordinate-wise median
//! and MAD the median of those distances; tracks with fewer than 2 observations have none.
//!
//! A track observed in only two windows gives that filter nothing to reject: both observations are
//! equally far from their median, so each scores 0.6745, and an outlier pixel in one window moves
//! the canonical position by half its error. Such a track is scored against the submap's pooled
//! MAD instead ([`pooled_mad`], from its tracks with 3 or more observations), and has no canonical
//! position when its observations disagree: which of the two is wrong cannot be told. On a
//! 40-frame Waymo scene, a quarter of the two-observation tracks were off by more than 2 m.
//!
//! The mean is weighted by the inverse square of each observation's range, the distance from the
//! camera that saw it to the track's coordinate-wise median (the observations' consensus, so that
//! an outlier predicted too near does not weigh itself up), where the paper's eq. 5 takes a plain
//! mean: every error of a predicted pointmap grows with the distance (a depth error is a fraction
//! of the depth, a rotation error moves a point in proportion to its distance), so an observation
//! made from twice as far is about twice as uncertain and counts a quarter as much, the
//! inverse-variance mean. Observations made at the same pixel of a shared image (every track's
//! first two) are about equally far and keep about equal weights; a track propagated into later
//! images is seen from other distances, and there the plain mean let the far views, with their
//! larger errors, pull the near ones: on a six-camera rig whose side cameras see a point at 15 m
//! and then at 3 m as the vehicle passes, the deformation moved the map's points nearer than 5 m
//! by 0.19 m on average, against their own error of 0.18 m and nearly uncorrelated with it
//! (RESULTS.md).
//!
//! A submap whose own observation of a control point the filter rejects gets no control point
//! from that track, where the paper would fit its spline to carry that observation to the
//! consensus: a gross error of one pixel in one window (an outlier pixel, a wrong surface), which
//! no smooth deformation follows without bending everything around it. Outlier pixels are few
//! (0.5% of the simulator's), but each lands in a voxel of its own, off the surfaces, and so
//! becomes a control point: on the simulated six- and five-camera rigs 6–8% of a submap's control
//! points were such observations (0.7–2.2% on one camera), each to be moved 1.4–2.7 model units
//! in median, and on windows that agreed to centimetres they bent the splines' affine parts by up
//! to 0.35 (RESULTS.md).
//!
//! talo also applies the same modified z-score spatially, to each control point's displacement
//! `p̄ − p` against the displacements of its Q nearest control points in the submap, and drops the
//! points that disagree with their neighbourhood.

use rayon::prelude::*;

use super::propagation::Observation;
use crate::geom::{Neighbour, Vec3};

/// The canonical position of a control point from its observations, for the submap of `window`
/// (the window of one of them); `pooled` is the MAD that scores a track of two observations
/// ([`pooled_mad`]; 0 keeps every such track). None also when the filter rejects the submap's own
/// observation: the spline would be asked to carry that one pixel's gross error to the consensus,
/// which no smooth deformation does without bending its neighbours.
pub fn canonical_position(
    observations: &[Observation],
    window: u32,
    threshold: f64,
    pooled: f64,
) -> Option<Vec3> {
    if observations.len() < 2 {
        return None;
    }
    let median = coordinate_median(observations);
    let distance = |o: &Observation| (o.position - median).norm();
    if observations.len() == 2
        && pooled > 0.0
        && 0.6745 * distance(&observations[0]) / pooled >= threshold
    {
        return None;
    }
    let mad = median_by(observations, distance);
    let inlier = |o: &Observation| mad == 0.0 || 0.6745 * distance(o) / mad < threshold;
    if observations
        .iter()
        .any(|o| o.window == window && !inlier(o))
    {
        return None;
    }
    let (mut sum, mut total) = (Vec3::zeros(), 0.0);
    for (o, w) in observations.iter().zip(weights(observations, &median)) {
        if inlier(o) {
            sum += o.position * w;
            total += w;
        }
    }
    Some(sum / total)
}

/// Each observation's weight in the mean: the inverse square of its range, its camera's distance
/// to `median`, relative to the farthest camera's (which weighs 1), a range under a millionth of
/// that counted as a millionth; all 1 where every camera is at the median.
fn weights<'a>(
    observations: &'a [Observation],
    median: &'a Vec3,
) -> impl Iterator<Item = f64> + 'a {
    let range = move |o: &Observation| (o.camera - median).norm();
    let farthest = observations.iter().map(range).fold(0.0, f64::max);
    observations.iter().map(move |o| {
        if farthest > 0.0 {
            (farthest / range(o).max(1e-6 * farthest)).powi(2)
        } else {
            1.0
        }
    })
}

/// The MAD pooled over `tracks` (each a track's observations): the median distance of an
/// observation to its track's coordinate-wise median, over the tracks with 3 or more observations
/// (those whose own median resists one outlier); 0 when there are none.
pub fn pooled_mad(tracks: &[&[Observation]]) -> f64 {
    // Collected in parallel: the median does not depend on the distances' order.
    let mut distances: Vec<f64> = tracks
        .par_iter()
        .filter(|t| t.len() >= 3)
        .flat_map_iter(|track| {
            let median = coordinate_median(track);
            track.iter().map(move |o| (o.position - median).norm())
        })
        .collect();
    if distances.is_empty() {
        0.0
    } else {
        median_in_place(&mut distances)
    }
}

/// The coordinate-wise median of the observations' positions.
fn coordinate_median(observations: &[Observation]) -> Vec3 {
    Vec3::from_fn(|axis, _| median_by(observations, |o| o.position[axis]))
}

/// The median of `value` over `items`, gathered on the stack when there are at most
/// [`ON_THE_STACK`] (nearly every track): a canonical position needs four medians, and their
/// buffers from the heap were a third of the step's time.
fn median_by<T>(items: &[T], value: impl Fn(&T) -> f64) -> f64 {
    if items.len() <= ON_THE_STACK {
        let mut buffer = [0.0; ON_THE_STACK];
        let values = &mut buffer[..items.len()];
        values
            .iter_mut()
            .zip(items)
            .for_each(|(v, item)| *v = value(item));
        median_in_place(values)
    } else {
        median_in_place(&mut items.iter().map(value).collect::<Vec<f64>>())
    }
}

/// The most values a median gathers on the stack.
const ON_THE_STACK: usize = 32;

/// Which of a submap's control points (observed at `sources`, canonical at `targets`) move like
/// their neighbourhood (the first `size` of each list of `neighbourhoods`: indices into `sources`,
/// nearest first, the point itself included; the pipeline queries them once and shares them with
/// the smoothing): `0.6745 · ‖d_i − m_i‖ / MAD_i < threshold`, with m_i the coordinate-wise median
/// displacement of the neighbourhood and MAD_i the median of its distances to it.
///
/// The neighbourhoods are scored [`LANES`] at a time, one to a lane of [`lane_medians`]: four
/// small medians per point, which a selection per neighbourhood made a tenth of a refit.
pub fn consistent_among(
    sources: &[Vec3],
    targets: &[Vec3],
    neighbourhoods: &[Vec<Neighbour>],
    size: usize,
    threshold: f64,
) -> Vec<bool> {
    let displacement: Vec<Vec3> = sources.iter().zip(targets).map(|(p, q)| q - p).collect();
    let rows = neighbourhoods
        .iter()
        .map(|n| n.len().min(size))
        .max()
        .unwrap_or(0)
        .next_power_of_two();
    let network = sorting_network(rows);
    let mut kept: Vec<bool> = neighbourhoods
        .par_chunks(LANES)
        .enumerate()
        .map_init(
            || (vec![[Vec3::zeros(); LANES]; rows], vec![[0.0; LANES]; rows]),
            |(around, values), (group, lists)| {
                let counts: [usize; LANES] =
                    std::array::from_fn(|l| lists.get(l).map_or(0, |n| n.len().min(size)));
                for (j, row) in around.iter_mut().enumerate() {
                    for (l, d) in row.iter_mut().enumerate() {
                        if j < counts[l] {
                            *d = displacement[lists[l][j].index];
                        }
                    }
                }
                let mut median_by = |f: &dyn Fn(usize, &Vec3) -> f64| {
                    for (row, neighbours) in values.iter_mut().zip(around.iter()) {
                        *row = std::array::from_fn(|l| f(l, &neighbours[l]));
                    }
                    lane_medians(values, counts, &network)
                };
                let [mx, my, mz] = [0, 1, 2].map(|a| median_by(&|_, d| d[a]));
                let m: [Vec3; LANES] = std::array::from_fn(|l| Vec3::new(mx[l], my[l], mz[l]));
                let mad = median_by(&|l, d| (d - m[l]).norm());
                std::array::from_fn::<bool, LANES, _>(|l| {
                    let Some(&own) = displacement.get(group * LANES + l) else {
                        return false;
                    };
                    let deviation = (own - m[l]).norm();
                    mad[l] == 0.0 && deviation == 0.0
                        || mad[l] > 0.0 && 0.6745 * deviation / mad[l] < threshold
                })
            },
        )
        .flat_map_iter(|lanes| lanes)
        .collect();
    kept.truncate(neighbourhoods.len());
    kept
}

/// Neighbourhoods whose medians are found together, one to a lane (an AVX2 register of f64).
const LANES: usize = 4;

/// The median of each lane `l`'s first `counts[l]` values in `rows` (a power-of-two number of
/// rows), sorting them with `network` (the [`sorting_network`] of as many rows): the mean of the
/// two middle values for an even count, as [`median_in_place`]; NaN for an empty lane. The rows
/// past a lane's count are set to +∞ first, so that they sort last.
fn lane_medians(
    rows: &mut [[f64; LANES]],
    counts: [usize; LANES],
    network: &[(usize, usize)],
) -> [f64; LANES] {
    for (j, row) in rows.iter_mut().enumerate() {
        for (value, &count) in row.iter_mut().zip(&counts) {
            if j >= count {
                *value = f64::INFINITY;
            }
        }
    }
    sort_lanes(rows, network);
    std::array::from_fn(|l| match counts[l] {
        0 => f64::NAN,
        c if c % 2 == 1 => rows[c / 2][l],
        c => (rows[c / 2 - 1][l] + rows[c / 2][l]) / 2.0,
    })
}

/// The compare-exchanges of a bitonic sorting network of `rows` values (a power of two), in
/// order: each pair `(low, high)` takes the lesser value to `low`, the greater to `high`.
fn sorting_network(rows: usize) -> Vec<(usize, usize)> {
    let mut network = Vec::new();
    let mut block = 2;
    while block <= rows {
        let mut stride = block / 2;
        while stride > 0 {
            for i in 0..rows {
                let partner = i ^ stride;
                // Ascending in the blocks of even index, descending in the others: each pair of
                // blocks is then a bitonic sequence for the next round.
                if partner > i {
                    network.push(if i & block == 0 {
                        (i, partner)
                    } else {
                        (partner, i)
                    });
                }
            }
            stride /= 2;
        }
        block *= 2;
    }
    network
}

crate::geom::with_avx2! {
    baseline sort_lanes_baseline;
    /// Sorts each lane of `rows` ascending through `network`, its compare-exchanges lane-wise
    /// minima and maxima: no branch on the values, and all lanes at once. (Written as selections,
    /// `if a < b { a } else { b }`, the compiler stores each minimum with a masked store, which
    /// made the sort twice as slow.)
    fn sort_lanes(rows: &mut [[f64; LANES]], network: &[(usize, usize)]) -> () {
        for &(low, high) in network {
            let (a, b) = (rows[low], rows[high]);
            rows[low] = std::array::from_fn(|l| a[l].min(b[l]));
            rows[high] = std::array::from_fn(|l| a[l].max(b[l]));
        }
    }
}

/// The median of `values` (the mean of the two middle ones for an even count), reordering them:
/// a selection, not a sort.
fn median_in_place(values: &mut [f64]) -> f64 {
    let n = values.len();
    let (below, middle, _) = values.select_nth_unstable_by(n / 2, f64::total_cmp);
    let middle = *middle;
    if n % 2 == 1 {
        middle
    } else {
        let lower = below
            .iter()
            .copied()
            .max_by(f64::total_cmp)
            .unwrap_or(middle);
        (lower + middle) / 2.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Observations at `positions`, all seen by one camera, the `i`-th in window `i`.
    fn seen(positions: &[Vec3]) -> Vec<Observation> {
        positions
            .iter()
            .enumerate()
            .map(|(i, &p)| Observation {
                window: i as u32,
                ..seen_by(p, Vec3::new(0.0, 0.0, -50.0))
            })
            .collect()
    }

    /// A window none of a test track's observations is in: its canonical position alone.
    const ELSEWHERE: u32 = u32::MAX;

    fn seen_by(position: Vec3, camera: Vec3) -> Observation {
        Observation {
            window: 0,
            image: 0,
            pixel: 0,
            position,
            camera,
        }
    }

    /// [`consistent_among`] over each source's `neighbours` nearest sources.
    fn consistent_displacements(
        sources: &[Vec3],
        targets: &[Vec3],
        neighbours: usize,
        threshold: f64,
    ) -> Vec<bool> {
        let tree = crate::geom::KdTree::new(sources).expect("sources");
        consistent_among(
            sources,
            targets,
            &tree.nearest_k_batch(sources, neighbours),
            neighbours,
            threshold,
        )
    }

    /// Eight windows agree; the ninth (an outlier pixel there) predicts the point 8 away. The
    /// canonical position is the eight's mean for their submaps, and the outlier's own submap
    /// gets none: its spline would have to carry the point 8 to the consensus.
    #[test]
    fn mad_filter_removes_a_planted_outlier() {
        let mut observations: Vec<Vec3> = (0..8)
            .map(|i| {
                Vec3::new(
                    1.0 + 0.01 * (i as f64).sin(),
                    2.0 + 0.01 * (i as f64).cos(),
                    3.0,
                )
            })
            .collect();
        let clean = observations.iter().sum::<Vec3>() / 8.0;
        observations.push(Vec3::new(9.0, 2.0, 3.0));
        let track = seen(&observations);
        for window in 0..8 {
            let found = canonical_position(&track, window, 3.5, 0.0).unwrap();
            assert!(
                (found - clean).norm() < 1e-12,
                "window {window}: {found} vs {clean}"
            );
        }
        assert_eq!(
            canonical_position(&track, 8, 3.5, 0.0),
            None,
            "the outlier's own submap gets no control point"
        );
        let naive = observations.iter().sum::<Vec3>() / 9.0;
        assert!(
            (naive - clean).norm() > 0.5,
            "the outlier would have moved a plain mean"
        );
    }

    #[test]
    fn a_control_point_moving_against_its_neighbourhood_is_dropped() {
        let sources: Vec<Vec3> = (0..200)
            .map(|i| Vec3::new((i % 20) as f64, (i / 20) as f64, 0.1 * (i % 7) as f64))
            .collect();
        let mut targets: Vec<Vec3> = sources
            .iter()
            .map(|p| p + Vec3::new(0.1 + 0.01 * p.x, 0.02 * p.y.sin(), 0.0))
            .collect();
        targets[45] += Vec3::new(0.0, 0.0, 3.0);
        let kept = consistent_displacements(&sources, &targets, 32, 3.5);
        assert!(!kept[45], "the planted outlier");
        assert!(
            kept.iter().enumerate().all(|(i, k)| *k || i == 45),
            "only the outlier is dropped"
        );
    }

    #[test]
    fn lane_medians_are_the_medians_by_selection() {
        use rand::RngExt;
        let mut rng = crate::geom::testing::rng(7);
        for rows in [1, 2, 8, 32, 64] {
            for _ in 0..50 {
                let counts: [usize; LANES] = std::array::from_fn(|_| rng.random_range(1..=rows));
                // Few distinct values, so that ties are common.
                let lanes: Vec<Vec<f64>> = counts
                    .iter()
                    .map(|&c| {
                        (0..c)
                            .map(|_| rng.random_range(-4..4) as f64 * 0.5)
                            .collect()
                    })
                    .collect();
                let mut table: Vec<[f64; LANES]> = (0..rows)
                    .map(|j| {
                        std::array::from_fn(|l| lanes[l].get(j).copied().unwrap_or(f64::INFINITY))
                    })
                    .collect();
                let found = lane_medians(&mut table, counts, &sorting_network(rows));
                for (l, values) in lanes.iter().enumerate() {
                    assert_eq!(found[l], median_in_place(&mut values.clone()), "{values:?}");
                    let mut sorted = values.clone();
                    sorted.sort_by(f64::total_cmp);
                    let column: Vec<f64> = table[..counts[l]].iter().map(|row| row[l]).collect();
                    assert_eq!(column, sorted, "each lane sorted");
                }
            }
        }
    }

    #[test]
    fn the_median_by_selection_is_the_sorted_median() {
        // The last two are longer than the stack's buffer.
        let long = |n: usize| {
            (0..n)
                .map(|i| ((i * 37) % 101) as f64 - 50.0)
                .collect::<Vec<_>>()
        };
        for values in [
            vec![3.0],
            vec![2.0, -1.0],
            vec![5.0, 1.0, 4.0, 4.0, -2.0, 9.0],
            vec![7.0, 0.5, 3.0, 1.0, 2.0],
            long(ON_THE_STACK),
            long(ON_THE_STACK + 1),
            long(ON_THE_STACK + 8),
        ] {
            let mut sorted = values.clone();
            sorted.sort_by(f64::total_cmp);
            let n = sorted.len();
            let expected = if n % 2 == 1 {
                sorted[n / 2]
            } else {
                (sorted[n / 2 - 1] + sorted[n / 2]) / 2.0
            };
            assert_eq!(median_by(&values, |&v| v), expected);
        }
    }

    #[test]
    fn two_observations_average_and_one_is_dropped() {
        let (a, b) = (Vec3::new(0.0, 0.0, 0.0), Vec3::new(1.0, 0.0, 0.0));
        assert_eq!(
            canonical_position(&seen(&[a, b]), 0, 3.5, 0.0),
            Some(Vec3::new(0.5, 0.0, 0.0))
        );
        assert_eq!(canonical_position(&seen(&[a]), 0, 3.5, 0.0), None);
        assert_eq!(canonical_position(&seen(&[a, a, a]), 0, 3.5, 0.0), Some(a));
    }

    #[test]
    fn two_observations_that_disagree_beyond_the_pooled_mad_are_dropped() {
        // Tracks of 4 observations scattered by ~0.1 about their centres set the pooled MAD.
        let tracks: Vec<Vec<Observation>> = (0..50)
            .map(|t| {
                let centre = Vec3::new(t as f64, 0.0, 0.0);
                (0..4)
                    .map(|i| {
                        let angle = 1.3 * (t * 4 + i) as f64;
                        seen(&[centre + 0.1 * Vec3::new(angle.cos(), angle.sin(), 0.0)])[0]
                    })
                    .collect()
            })
            .collect();
        let pooled = pooled_mad(&tracks.iter().map(Vec::as_slice).collect::<Vec<_>>());
        assert!((pooled - 0.1).abs() < 0.03, "pooled MAD {pooled}");
        let a = Vec3::new(0.0, 0.0, 0.0);
        let near = Vec3::new(0.3, 0.0, 0.0);
        let outlier = Vec3::new(2.0, 0.0, 0.0);
        assert_eq!(
            canonical_position(&seen(&[a, near]), 0, 3.5, pooled),
            Some(Vec3::new(0.15, 0.0, 0.0)),
            "a gap within the pooled spread is averaged"
        );
        assert_eq!(
            canonical_position(&seen(&[a, outlier]), 0, 3.5, pooled),
            None,
            "one of the two is an outlier, and which cannot be told"
        );
        let (b, c) = (Vec3::new(0.01, 0.0, 0.0), Vec3::new(0.0, 0.01, 0.0));
        let longer = canonical_position(&seen(&[a, b, c, outlier]), 0, 3.5, pooled).unwrap();
        assert!(
            (longer - (a + b + c) / 3.0).norm() < 1e-12,
            "longer tracks keep their own MAD: {longer}"
        );
        assert_eq!(
            pooled_mad(&[&seen(&[a, outlier])[..]]),
            0.0,
            "two-observation tracks do not set the pooled MAD"
        );
    }

    #[test]
    fn observations_count_by_the_inverse_square_of_their_range() {
        let (near, far) = (Vec3::new(0.0, 0.0, 0.0), Vec3::new(1.0, 0.0, 0.0));
        let median = (near + far) / 2.0;
        let camera_at = |range: f64| median + Vec3::new(0.0, range, 0.0);
        // Cameras 2 and 4 from the median, weights 1/4 and 1/16: the mean lies a fifth of the way.
        let two = [seen_by(near, camera_at(2.0)), seen_by(far, camera_at(4.0))];
        let mean = canonical_position(&two, ELSEWHERE, 3.5, 0.0).unwrap();
        assert!((mean - Vec3::new(0.2, 0.0, 0.0)).norm() < 1e-12, "{mean}");
        for range in [0.01, 7.0, 3e4] {
            let equal = [
                seen_by(near, camera_at(range)),
                seen_by(far, camera_at(-range)),
            ];
            let mean = canonical_position(&equal, ELSEWHERE, 3.5, 0.0).unwrap();
            assert!((mean - median).norm() < 1e-12, "equal ranges: {mean}");
        }
        let at_the_median = [seen_by(near, median), seen_by(far, camera_at(5.0))];
        let mean = canonical_position(&at_the_median, ELSEWHERE, 3.5, 0.0).unwrap();
        assert!(
            mean.iter().all(|v| v.is_finite()) && mean.x < 1e-9,
            "range 0: {mean}"
        );
        let both_at_the_median = [seen_by(near, median), seen_by(far, median)];
        assert_eq!(
            canonical_position(&both_at_the_median, ELSEWHERE, 3.5, 0.0),
            Some(median)
        );
    }

    #[test]
    fn the_range_is_the_cameras_distance_to_the_consensus_not_to_the_observation() {
        // Three cameras 10 from a point at the origin; one predicts it a third as far, an outlier
        // that weighs no more than the others (the MAD filter is off, threshold 1e9, as it rejects
        // nothing in a track too short for it).
        let cameras = [
            Vec3::new(-10.0, 0.0, 0.0),
            Vec3::new(0.0, -10.0, 0.0),
            Vec3::new(0.0, 0.0, -10.0),
        ];
        let positions = [
            Vec3::new(0.02, 0.0, 0.0),
            Vec3::new(0.0, 0.03, 0.0),
            Vec3::new(0.0, 0.0, -6.7),
        ];
        let track: Vec<Observation> = positions
            .iter()
            .zip(&cameras)
            .map(|(&p, &c)| seen_by(p, c))
            .collect();
        let mean = canonical_position(&track, ELSEWHERE, 1e9, 0.0).unwrap();
        let plain = positions.iter().sum::<Vec3>() / 3.0;
        assert!(
            (mean - plain).norm() < 1e-12,
            "equal weights: {mean} against {plain}"
        );
    }

    #[test]
    fn with_errors_growing_with_the_range_the_weighted_mean_is_nearer_the_truth() {
        use rand::{RngExt, SeedableRng};
        use rand_distr::StandardNormal;
        // Tracks of 2–5 observations of the origin, each by a camera 2 to 30 units away in a random
        // direction, with an error of 2% of that distance in every axis, as a predicted point errs.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let (mut weighted, mut plain) = (0.0, 0.0);
        for _ in 0..2000 {
            let count = rng.random_range(2..=5);
            let track: Vec<Observation> = (0..count)
                .map(|_| {
                    let range: f64 = rng.random_range(2.0..30.0);
                    let mut normal = || rng.sample::<f64, _>(StandardNormal);
                    let direction = Vec3::new(normal(), normal(), normal()).normalize();
                    let error = Vec3::new(normal(), normal(), normal()) * 0.02 * range;
                    seen_by(error, direction * range)
                })
                .collect();
            let positions: Vec<Vec3> = track.iter().map(|o| o.position).collect();
            weighted += canonical_position(&track, ELSEWHERE, 3.5, 0.0)
                .unwrap()
                .norm_squared();
            plain += canonical_position(&seen(&positions), ELSEWHERE, 3.5, 0.0)
                .unwrap()
                .norm_squared();
        }
        assert!(
            weighted < 0.7 * plain,
            "RMS error weighted {:.4} against plain {:.4}",
            (weighted / 2000.0).sqrt(),
            (plain / 2000.0).sqrt()
        );
    }
}
