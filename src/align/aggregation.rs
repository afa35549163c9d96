//! Control-point aggregation (paper §3.5): a control point's canonical position is the mean of its
//! observations in world coordinates after a MAD filter — an observation is kept when its modified
//! z-score `0.6745 · d / MAD` is below the threshold, d its distance to the coordinate-wise median
//! and MAD the median of those distances; tracks with fewer than 2 observations have none.

use crate::geom::Vec3;

/// The canonical position of a control point from its observed positions.
pub fn canonical_position(observations: &[Vec3], threshold: f64) -> Option<Vec3> {
    if observations.len() < 2 {
        return None;
    }
    let median = Vec3::from_fn(|axis, _| median(observations.iter().map(|p| p[axis]).collect()));
    let distances: Vec<f64> = observations.iter().map(|p| (p - median).norm()).collect();
    let mad = median_of(&distances);
    let kept: Vec<&Vec3> = observations.iter().zip(&distances).filter(|(_, d)| mad == 0.0 || 0.6745 * **d / mad < threshold).map(|(p, _)| p).collect();
    Some(kept.iter().copied().sum::<Vec3>() / kept.len() as f64)
}

fn median_of(values: &[f64]) -> f64 {
    median(values.to_vec())
}

fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    if n % 2 == 1 { values[n / 2] } else { (values[n / 2 - 1] + values[n / 2]) / 2.0 }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mad_filter_removes_a_planted_outlier() {
        let mut observations: Vec<Vec3> = (0..8).map(|i| Vec3::new(1.0 + 0.01 * (i as f64).sin(), 2.0 + 0.01 * (i as f64).cos(), 3.0)).collect();
        let clean = observations.iter().sum::<Vec3>() / 8.0;
        observations.push(Vec3::new(9.0, 2.0, 3.0));
        let found = canonical_position(&observations, 3.5).unwrap();
        assert!((found - clean).norm() < 1e-12, "{found} vs {clean}");
        let naive = observations.iter().sum::<Vec3>() / 9.0;
        assert!((naive - clean).norm() > 0.5, "the outlier would have moved a plain mean");
    }

    #[test]
    fn two_observations_average_and_one_is_dropped() {
        let (a, b) = (Vec3::new(0.0, 0.0, 0.0), Vec3::new(1.0, 0.0, 0.0));
        assert_eq!(canonical_position(&[a, b], 3.5), Some(Vec3::new(0.5, 0.0, 0.0)));
        assert_eq!(canonical_position(&[a], 3.5), None);
        assert_eq!(canonical_position(&[a, a, a], 3.5), Some(a));
    }
}
