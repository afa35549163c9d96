//! The per-submap deformation (paper §3.5, eq. 6–7): aggregate the submap's control points into
//! canonical positions, smooth the displacement field, fit the thin-plate spline. The exact fit
//! puts a centre at every control point; by default a farthest-point sample of centres is fitted
//! in least squares to all of them, which is what keeps online refits cheap.

use rayon::prelude::*;

use super::TaloConfig;
use super::aggregation::{canonical_position, consistent_among, pooled_mad};
use super::propagation::{ControlPool, Observation};
use super::smoothing::smooth_among;
use crate::geom::{KdTree, Neighbour, ThinPlateSpline, TpsError, Vec3};

/// A submap's control points: where the submap puts them and where they should be.
pub struct SubmapControl {
    pub sources: Vec<Vec3>,
    pub canonical: Vec<Vec3>,
    /// Each source's Q nearest sources (indices into `sources`, nearest first, itself included):
    /// the neighbourhoods of the Gaussian smoothing.
    pub neighbourhoods: Vec<Vec<Neighbour>>,
}

/// Extra neighbours queried for the spatial MAD filter, so that the smoothing's Q nearest among the
/// points it keeps are, for nearly every point, already in the list.
const SPARE_NEIGHBOURS: usize = 8;

/// The control points of submap `window` that have a canonical position and move like their
/// neighbours (§3.5 and the spatial MAD filter of [`super::aggregation`]).
pub fn submap_control(pool: &ControlPool, window: usize, config: &TaloConfig) -> SubmapControl {
    let observed: Vec<(u32, Vec3)> = pool
        .observations_in(window)
        .map(|(track, observation)| (track, observation.position))
        .collect();
    let tracks: Vec<&[Observation]> = observed
        .iter()
        .map(|&(track, _)| pool.track(track).observations.as_slice())
        .collect();
    // Eq. (5): each track's canonical position, a MAD-filtered mean of its observations (weighted
    // by their ranges); tracks of two observations are scored against the MAD pooled over the
    // submap's longer tracks, and a track whose observation in this submap the filter rejects
    // gives it no control point.
    let pooled = pooled_mad(&tracks);
    let (sources, canonical): (Vec<Vec3>, Vec<Vec3>) = observed
        .par_iter()
        .zip(&tracks)
        .filter_map(|(&(_, source), observations)| {
            canonical_position(observations, window as u32, config.mad_threshold, pooled)
                .map(|c| (source, c))
        })
        .unzip();
    let q = config.smoothing_neighbours;
    let Some(tree) = KdTree::new(&sources) else {
        return SubmapControl {
            sources,
            canonical,
            neighbourhoods: Vec::new(),
        };
    };
    let around = tree.nearest_k_batch(&sources, q + SPARE_NEIGHBOURS);
    let kept = consistent_among(&sources, &canonical, &around, q, config.mad_threshold);

    let keep = |points: &[Vec3]| -> Vec<Vec3> {
        points
            .iter()
            .zip(&kept)
            .filter(|(_, k)| **k)
            .map(|(p, _)| *p)
            .collect()
    };
    let (sources, canonical) = (keep(&sources), keep(&canonical));
    let neighbourhoods = kept_neighbourhoods(around, &kept, &sources, q);
    SubmapControl {
        sources,
        canonical,
        neighbourhoods,
    }
}

/// The `q` nearest of the kept points (`kept_sources`, in order) to each kept point, from each
/// point's longer list of nearest points among all (`around`, nearest first): its kept entries when
/// it holds `q` of them (or every kept point), else a query of the kept points' tree.
fn kept_neighbourhoods(
    around: Vec<Vec<Neighbour>>,
    kept: &[bool],
    kept_sources: &[Vec3],
    q: usize,
) -> Vec<Vec<Neighbour>> {
    let mut renumbered = vec![usize::MAX; kept.len()];
    let mut count = 0;
    for (i, &k) in kept.iter().enumerate() {
        if k {
            renumbered[i] = count;
            count += 1;
        }
    }
    let wanted = q.min(count);
    // Each kept point's list, filtered in place.
    let mut neighbourhoods: Vec<Vec<Neighbour>> = around
        .into_iter()
        .zip(kept)
        .filter_map(|(list, &k)| k.then_some(list))
        .collect();
    let complete: Vec<bool> = neighbourhoods
        .par_iter_mut()
        .map(|list| {
            list.retain(|n| kept[n.index]);
            list.truncate(wanted);
            for n in list.iter_mut() {
                n.index = renumbered[n.index];
            }
            list.len() == wanted
        })
        .collect();
    if complete.contains(&false)
        && let Some(tree) = KdTree::new(kept_sources)
    {
        neighbourhoods
            .par_iter_mut()
            .zip(kept_sources)
            .zip(&complete)
            .filter(|(_, complete)| !**complete)
            .for_each(|((n, p), _)| *n = tree.nearest_k(p, q));
    }
    neighbourhoods
}

/// Fits the submap's spline from its control points (smoothing, then eq. 7).
pub fn fit_submap(
    control: &SubmapControl,
    config: &TaloConfig,
) -> Result<ThinPlateSpline, TpsError> {
    if control.sources.len() < crate::geom::MIN_CONTROL_POINTS {
        return Err(TpsError::TooFew(control.sources.len()));
    }
    let centres = config.tps_centres.filter(|&m| m < control.sources.len());
    // The sample, one sequential pass per centre, is taken on one thread while the smoothing runs
    // on the other.
    let (targets, centres) = rayon::join(
        || {
            smooth_among(
                &control.sources,
                &control.canonical,
                &control.neighbourhoods,
            )
        },
        || centres.map(|m| farthest_point_sample(&control.sources, m)),
    );
    match centres {
        Some(centres) => {
            ThinPlateSpline::fit_reduced(&control.sources, &targets, &centres, config.tps_lambda)
        }
        None => ThinPlateSpline::fit_exact(&control.sources, &targets, config.tps_lambda),
    }
}

/// `count` of `points` spread over them: start at the point nearest their mean, then repeatedly
/// take the point farthest from those taken (the last of equally far ones).
pub fn farthest_point_sample(points: &[Vec3], count: usize) -> Vec<Vec3> {
    let mean = points.iter().sum::<Vec3>() / points.len() as f64;
    let first = (0..points.len())
        .min_by(|&a, &b| {
            (points[a] - mean)
                .norm_squared()
                .total_cmp(&(points[b] - mean).norm_squared())
        })
        .unwrap_or(0);
    let axis = |a: usize| points.iter().map(|p| p[a]).collect::<Vec<f64>>();
    let (x, y, z) = (axis(0), axis(1), axis(2));
    let mut nearest = vec![f64::INFINITY; points.len()];
    let mut taken = vec![points[first]];
    let mut last = first;
    while taken.len() < count.min(points.len()) {
        // The distance to the newest point taken lowers each point's distance to the sample, then
        // the largest distance and the last point at it are found: three passes without a branch
        // carried from one point to the next, which vectorise (twice as fast as one pass that
        // tracks the farthest point on the way).
        let farthest = lower_distances(&mut nearest, [&x, &y, &z], [x[last], y[last], z[last]]);
        let next = nearest.iter().rposition(|&d| d == farthest).unwrap_or(0);
        taken.push(points[next]);
        last = next;
    }
    taken
}

crate::geom::with_avx2! {
    baseline lower_distances_baseline;
    /// Lowers each squared distance `nearest[i]` to the squared distance from point `i`
    /// (coordinates `axes`) to `taken` where that is smaller, and returns the largest.
    fn lower_distances(nearest: &mut [f64], axes: [&[f64]; 3], taken: [f64; 3]) -> f64 {
        let ([x, y, z], [cx, cy, cz]) = (axes, taken);
        for (((d, &px), &py), &pz) in nearest.iter_mut().zip(x).zip(y).zip(z) {
            let (dx, dy, dz) = (px - cx, py - cy, pz - cz);
            *d = d.min(dx * dx + dy * dy + dz * dz);
        }
        nearest
            .iter()
            .fold(f64::NEG_INFINITY, |m, &d| if d > m { d } else { m })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn neighbourhoods_among_the_kept_points_are_those_of_their_own_tree() {
        let points: Vec<Vec3> = (0..600)
            .map(|i| {
                let t = i as f64;
                Vec3::new(
                    (t * 0.37).sin() * 5.0,
                    (t * 0.11).cos() * 4.0,
                    (t * 0.07).sin(),
                )
            })
            .collect();
        // Drop every 7th point and a dense run, so that some lists run out of kept entries.
        let kept: Vec<bool> = (0..points.len())
            .map(|i| i % 7 != 3 && !(100..160).contains(&i))
            .collect();
        let kept_points: Vec<Vec3> = points
            .iter()
            .zip(&kept)
            .filter(|(_, k)| **k)
            .map(|(p, _)| *p)
            .collect();
        let q = 32;
        let around = KdTree::new(&points)
            .unwrap()
            .nearest_k_batch(&points, q + SPARE_NEIGHBOURS);
        let found = kept_neighbourhoods(around, &kept, &kept_points, q);
        let expected = KdTree::new(&kept_points)
            .unwrap()
            .nearest_k_batch(&kept_points, q);
        assert_eq!(found.len(), kept_points.len());
        for (f, e) in found.iter().zip(&expected) {
            assert_eq!(f.len(), q);
            for (a, b) in f.iter().zip(e) {
                assert!((a.distance - b.distance).abs() < 1e-12);
                assert!(a.index == b.index || (a.distance - b.distance).abs() < 1e-12);
            }
        }
    }

    /// A submap gets no control point from a track whose observation in it is an outlier (one
    /// window's gross error: its spline would have to carry the point metres to the consensus,
    /// bending its neighbours); the other submaps keep the track, at the consensus of its other
    /// observations. Outliers near each other (here a patch of them, moved alike) agree with
    /// their neighbourhood, so the spatial filter does not catch them.
    #[test]
    fn outlier_observations_are_no_control_points_of_their_own_submap() {
        let observation = |window: u32, position: Vec3| Observation {
            window,
            image: 0,
            pixel: 0,
            position,
            camera: Vec3::new(0.0, 0.0, -20.0),
        };
        // A 20 × 20 grid of control points seen in windows 0, 1 and 2, each window's positions
        // scattered by a few millimetres; window 1 puts an 8 × 8 patch of them 5 away.
        let scatter = |i: usize, w: u32| {
            let t = (i * 3 + w as usize) as f64;
            0.003 * Vec3::new((1.7 * t).sin(), (2.3 * t).cos(), (0.9 * t).sin())
        };
        let grid = |i: usize| Vec3::new((i % 20) as f64, (i / 20) as f64, 0.0);
        let in_patch = |i: usize| (6..14).contains(&(i % 20)) && (6..14).contains(&(i / 20));
        let mut pool = ControlPool::default();
        for i in 0..400 {
            let observations: Vec<Observation> = (0..3)
                .map(|w| {
                    let off = if in_patch(i) && w == 1 { 5.0 } else { 0.0 };
                    observation(w, grid(i) + scatter(i, w) + Vec3::new(0.0, 0.0, off))
                })
                .collect();
            pool.add_track(&observations);
        }
        let config = TaloConfig::default();
        for window in 0..3 {
            let control = submap_control(&pool, window, &config);
            let patch: Vec<usize> = (0..control.sources.len())
                .filter(|&j| {
                    in_patch(
                        control.sources[j].x.round() as usize
                            + 20 * control.sources[j].y.round() as usize,
                    )
                })
                .collect();
            if window == 1 {
                assert!(
                    patch.is_empty(),
                    "window 1 keeps {} outliers as sources",
                    patch.len()
                );
            } else {
                assert!(patch.len() >= 60, "{} of the patch's 64 kept", patch.len());
                for j in patch {
                    assert!(
                        (control.canonical[j] - control.sources[j]).norm() < 0.01,
                        "the patch's canonical positions are the other windows' consensus"
                    );
                }
            }
        }
    }

    #[test]
    fn the_avx2_build_of_the_sampling_pass_gives_the_baseline_bits() {
        let axis = |a: usize| -> Vec<f64> {
            (0..999)
                .map(|i| ((i * (a + 3)) as f64 * 0.37).sin() * 20.0)
                .collect()
        };
        let (x, y, z) = (axis(0), axis(1), axis(2));
        let mut built: Vec<f64> = x.iter().map(|v| v.abs() * 3.0).collect();
        let mut baseline = built.clone();
        let taken = [1.5, -2.0, 0.25];
        let farthest = lower_distances(&mut built, [&x, &y, &z], taken);
        assert_eq!(
            farthest,
            lower_distances_baseline(&mut baseline, [&x, &y, &z], taken)
        );
        assert_eq!(built, baseline);
    }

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
