//! The per-submap deformation (paper §3.5, eq. 6–7): aggregate the submap's control points into
//! canonical positions, smooth the displacement field, fit the thin-plate spline. The exact fit
//! puts a centre at every control point; by default a farthest-point sample of centres is fitted
//! in least squares to all of them, which is what keeps online refits cheap.

use super::TaloConfig;
use super::aggregation::{canonical_position, consistent_displacements};
use super::propagation::ControlPool;
use super::smoothing::smooth_targets;
use crate::geom::{ThinPlateSpline, TpsError, Vec3};

/// A submap's control points: where the submap puts them and where they should be.
pub struct SubmapControl {
    pub sources: Vec<Vec3>,
    pub canonical: Vec<Vec3>,
}

/// The control points of submap `window` that have a canonical position and move like their
/// neighbours (§3.5 and the spatial MAD filter of [`super::aggregation`]).
pub fn submap_control(pool: &ControlPool, window: usize, config: &TaloConfig) -> SubmapControl {
    let (mut sources, mut canonical) = (Vec::new(), Vec::new());
    for (track, observation) in pool.observations_in(window) {
        let positions: Vec<Vec3> = pool.tracks[track as usize]
            .observations
            .iter()
            .map(|o| o.position)
            .collect();
        if let Some(position) = canonical_position(&positions, config.mad_threshold) {
            sources.push(observation.position);
            canonical.push(position);
        }
    }
    let kept = consistent_displacements(
        &sources,
        &canonical,
        config.smoothing_neighbours,
        config.mad_threshold,
    );
    let keep = |points: Vec<Vec3>| {
        points
            .into_iter()
            .zip(&kept)
            .filter(|(_, k)| **k)
            .map(|(p, _)| p)
            .collect()
    };
    SubmapControl {
        sources: keep(sources),
        canonical: keep(canonical),
    }
}

/// Fits the submap's spline from its control points (smoothing, then eq. 7).
pub fn fit_submap(
    control: &SubmapControl,
    config: &TaloConfig,
) -> Result<ThinPlateSpline, TpsError> {
    if control.sources.len() < crate::geom::MIN_CONTROL_POINTS {
        return Err(TpsError::TooFew(control.sources.len()));
    }
    let targets = smooth_targets(
        &control.sources,
        &control.canonical,
        config.smoothing_neighbours,
    );
    match config.tps_centres {
        Some(m) if m < control.sources.len() => {
            let centres = farthest_point_sample(&control.sources, m);
            ThinPlateSpline::fit_reduced(&control.sources, &targets, &centres, config.tps_lambda)
        }
        _ => ThinPlateSpline::fit_exact(&control.sources, &targets, config.tps_lambda),
    }
}

/// `count` of `points` spread over them: start at the point nearest their mean, then repeatedly
/// take the point farthest from those taken.
pub fn farthest_point_sample(points: &[Vec3], count: usize) -> Vec<Vec3> {
    let mean = points.iter().sum::<Vec3>() / points.len() as f64;
    let first = (0..points.len())
        .min_by(|&a, &b| {
            (points[a] - mean)
                .norm_squared()
                .total_cmp(&(points[b] - mean).norm_squared())
        })
        .unwrap_or(0);
    let mut nearest: Vec<f64> = points
        .iter()
        .map(|p| (p - points[first]).norm_squared())
        .collect();
    let mut taken = vec![points[first]];
    while taken.len() < count.min(points.len()) {
        let (next, _) = nearest
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .expect("points");
        taken.push(points[next]);
        for (d, p) in nearest.iter_mut().zip(points) {
            *d = d.min((p - points[next]).norm_squared());
        }
    }
    taken
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn farthest_points_cover_the_cloud() {
        let points: Vec<Vec3> = (0..1000)
            .map(|i| Vec3::new((i % 10) as f64, (i / 10 % 10) as f64, (i / 100) as f64))
            .collect();
        let sample = farthest_point_sample(&points, 8);
        assert_eq!(sample.len(), 8);
        assert_eq!(
            sample[1],
            Vec3::new(9.0, 9.0, 9.0),
            "the farthest point from the centre comes next"
        );
        for (i, a) in sample.iter().enumerate() {
            for b in &sample[i + 1..] {
                assert!(
                    (a - b).norm() > 4.0,
                    "{a} and {b} are too close for a spread sample"
                );
            }
        }
    }
}
