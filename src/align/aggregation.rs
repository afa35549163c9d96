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
//! talo also applies the same modified z-score spatially, to each control point's displacement
//! `p̄ − p` against the displacements of its Q nearest control points in the submap, and drops the
//! points that disagree with their neighbourhood.

use rayon::prelude::*;

use crate::geom::{Neighbour, Vec3};

/// The canonical position of a control point from its observed positions; `pooled` is the MAD that
/// scores a track of two observations ([`pooled_mad`]; 0 keeps every such track).
pub fn canonical_position(observations: &[Vec3], threshold: f64, pooled: f64) -> Option<Vec3> {
    if observations.len() < 2 {
        return None;
    }
    let median = coordinate_median(observations);
    let distances: Vec<f64> = observations.iter().map(|p| (p - median).norm()).collect();
    if observations.len() == 2 && pooled > 0.0 && 0.6745 * distances[0] / pooled >= threshold {
        return None;
    }
    let mad = median_of(&distances);
    let kept: Vec<&Vec3> = observations
        .iter()
        .zip(&distances)
        .filter(|(_, d)| mad == 0.0 || 0.6745 * **d / mad < threshold)
        .map(|(p, _)| p)
        .collect();
    Some(kept.iter().copied().sum::<Vec3>() / kept.len() as f64)
}

/// The MAD pooled over `tracks` (each a track's observed positions): the median distance of an
/// observation to its track's coordinate-wise median, over the tracks with 3 or more observations
/// (those whose own median resists one outlier); 0 when there are none.
pub fn pooled_mad<'a>(tracks: impl IntoIterator<Item = &'a [Vec3]>) -> f64 {
    let mut distances = Vec::new();
    for positions in tracks.into_iter().filter(|p| p.len() >= 3) {
        let median = coordinate_median(positions);
        distances.extend(positions.iter().map(|p| (p - median).norm()));
    }
    if distances.is_empty() {
        0.0
    } else {
        median_in_place(&mut distances)
    }
}

fn coordinate_median(points: &[Vec3]) -> Vec3 {
    Vec3::from_fn(|axis, _| median(points.iter().map(|p| p[axis]).collect()))
}

/// Which of a submap's control points (observed at `sources`, canonical at `targets`) move like
/// their neighbourhood (`neighbourhoods`: indices into `sources`, the point itself included; the
/// pipeline queries them once and shares them with the smoothing): `0.6745 · ‖d_i − m_i‖ / MAD_i <
/// threshold`, with m_i the coordinate-wise median displacement of the neighbourhood and MAD_i the
/// median of its distances to it.
pub fn consistent_among(
    sources: &[Vec3],
    targets: &[Vec3],
    neighbourhoods: &[Vec<Neighbour>],
    threshold: f64,
) -> Vec<bool> {
    let displacement: Vec<Vec3> = sources.iter().zip(targets).map(|(p, q)| q - p).collect();
    neighbourhoods
        .par_iter()
        .enumerate()
        .map(|(i, neighbourhood)| {
            let around: Vec<Vec3> = neighbourhood
                .iter()
                .map(|n| displacement[n.index])
                .collect();
            let mut values: Vec<f64> = Vec::with_capacity(around.len());
            let mut median_by = |f: &dyn Fn(&Vec3) -> f64| {
                values.clear();
                values.extend(around.iter().map(f));
                median_in_place(&mut values)
            };
            let m = Vec3::new(
                median_by(&|d| d.x),
                median_by(&|d| d.y),
                median_by(&|d| d.z),
            );
            let mad = median_by(&|d| (d - m).norm());
            let deviation = (displacement[i] - m).norm();
            mad == 0.0 && deviation == 0.0 || mad > 0.0 && 0.6745 * deviation / mad < threshold
        })
        .collect()
}

fn median_of(values: &[f64]) -> f64 {
    median(values.to_vec())
}

fn median(mut values: Vec<f64>) -> f64 {
    median_in_place(&mut values)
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
            threshold,
        )
    }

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
        let found = canonical_position(&observations, 3.5, 0.0).unwrap();
        assert!((found - clean).norm() < 1e-12, "{found} vs {clean}");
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
    fn the_median_by_selection_is_the_sorted_median() {
        for values in [
            vec![3.0],
            vec![2.0, -1.0],
            vec![5.0, 1.0, 4.0, 4.0, -2.0, 9.0],
            vec![7.0, 0.5, 3.0, 1.0, 2.0],
        ] {
            let mut sorted = values.clone();
            sorted.sort_by(f64::total_cmp);
            let n = sorted.len();
            let expected = if n % 2 == 1 {
                sorted[n / 2]
            } else {
                (sorted[n / 2 - 1] + sorted[n / 2]) / 2.0
            };
            assert_eq!(median(values), expected);
        }
    }

    #[test]
    fn two_observations_average_and_one_is_dropped() {
        let (a, b) = (Vec3::new(0.0, 0.0, 0.0), Vec3::new(1.0, 0.0, 0.0));
        assert_eq!(
            canonical_position(&[a, b], 3.5, 0.0),
            Some(Vec3::new(0.5, 0.0, 0.0))
        );
        assert_eq!(canonical_position(&[a], 3.5, 0.0), None);
        assert_eq!(canonical_position(&[a, a, a], 3.5, 0.0), Some(a));
    }

    #[test]
    fn two_observations_that_disagree_beyond_the_pooled_mad_are_dropped() {
        // Tracks of 4 observations scattered by ~0.1 about their centres set the pooled MAD.
        let tracks: Vec<Vec<Vec3>> = (0..50)
            .map(|t| {
                let centre = Vec3::new(t as f64, 0.0, 0.0);
                (0..4)
                    .map(|i| {
                        let angle = 1.3 * (t * 4 + i) as f64;
                        centre + 0.1 * Vec3::new(angle.cos(), angle.sin(), 0.0)
                    })
                    .collect()
            })
            .collect();
        let pooled = pooled_mad(tracks.iter().map(Vec::as_slice));
        assert!((pooled - 0.1).abs() < 0.03, "pooled MAD {pooled}");
        let a = Vec3::new(0.0, 0.0, 0.0);
        let near = Vec3::new(0.3, 0.0, 0.0);
        let outlier = Vec3::new(2.0, 0.0, 0.0);
        assert_eq!(
            canonical_position(&[a, near], 3.5, pooled),
            Some(Vec3::new(0.15, 0.0, 0.0)),
            "a gap within the pooled spread is averaged"
        );
        assert_eq!(
            canonical_position(&[a, outlier], 3.5, pooled),
            None,
            "one of the two is an outlier, and which cannot be told"
        );
        let (b, c) = (Vec3::new(0.01, 0.0, 0.0), Vec3::new(0.0, 0.01, 0.0));
        let longer = canonical_position(&[a, b, c, outlier], 3.5, pooled).unwrap();
        assert!(
            (longer - (a + b + c) / 3.0).norm() < 1e-12,
            "longer tracks keep their own MAD: {longer}"
        );
        assert_eq!(
            pooled_mad([&[a, outlier][..]]),
            0.0,
            "two-observation tracks do not set the pooled MAD"
        );
    }
}
