//! Control points (paper §3.3, eq. 3–4): a voxel grid over the overlap's confident points (the
//! earlier window's pointmap of the shared images, in the world), origin at their minimum, and one
//! control point per occupied voxel, the point nearest the voxel centre; a voxel already holding a
//! propagated control point gets no new one. Each new point is observed in both windows at the
//! same pixel of the shared image.

use rayon::prelude::*;

use super::placed::{BothConfident, Overlap, Placed};
use super::propagation::Observation;
use crate::geom::{CellMap, CellSet, Vec3, VoxelGrid};

/// The control-point cell `δ = max(fraction · r, minimum)`, r the 0.9-quantile distance of the
/// overlap's confident points from their mean (fixed at the first overlap).
pub fn control_cell(previous: &Placed, overlap: &Overlap, fraction: f64, minimum: f64) -> f64 {
    let points = overlap_points(previous, overlap);
    if points.is_empty() {
        return minimum;
    }
    let mean = points.iter().map(|(p, ..)| p).sum::<Vec3>() / points.len() as f64;
    let mut distances: Vec<f64> = points.iter().map(|(p, ..)| (p - mean).norm()).collect();
    let rank = ((distances.len() - 1) as f64 * 0.9).round() as usize;
    let (_, r, _) = distances.select_nth_unstable_by(rank, f64::total_cmp);
    (fraction * *r).max(minimum)
}

/// New control points for the overlap of `previous` and `window`, as their two observations
/// `[in previous, in window]`, skipping voxels that hold a point of `occupied`; in the order of
/// their voxels. The candidates are not gathered: each image pair keeps the best candidate of
/// each voxel it reaches, and the pairs' choices are merged (the voxels are few, the candidates
/// hundreds of thousands).
pub fn generate(
    previous: &Placed,
    window: &Placed,
    overlap: &Overlap,
    cell: f64,
    occupied: &[Vec3],
) -> Vec<[Observation; 2]> {
    // Each pair's candidates in the world, found once for both passes.
    let candidates: Vec<Vec<(usize, Vec3)>> = overlap
        .pairs
        .par_iter()
        .zip(&overlap.confident)
        .map(|(&(a, _), confident)| pair_points(previous, a, confident).collect())
        .collect();
    let Some(origin) = candidates
        .par_iter()
        .filter_map(|points| points.iter().map(|&(_, p)| p).reduce(|a, b| a.inf(&b)))
        .reduce_with(|a, b| a.inf(&b))
    else {
        return Vec::new();
    };
    let grid = VoxelGrid { origin, cell };
    // The candidate nearest each voxel's centre; ties go to the earlier pair, then pixel. The
    // voxels of propagated points are dropped at the end (they are few, the candidates many).
    let best = candidates
        .par_iter()
        .enumerate()
        .map(|(q, points)| {
            let mut best = BestPerVoxel::default();
            for &(pixel, p) in points {
                let voxel = grid.index(&p);
                keep_better(
                    &mut best,
                    voxel,
                    ((p - grid.centre(voxel)).norm_squared(), q, pixel),
                );
            }
            best
        })
        .reduce(BestPerVoxel::default, |mut all, some| {
            for (voxel, candidate) in some {
                keep_better(&mut all, voxel, candidate);
            }
            all
        });
    let taken: CellSet = occupied.iter().map(|p| grid.index(p)).collect();
    let mut chosen: Vec<([i64; 3], Candidate)> = best
        .into_iter()
        .filter(|(voxel, _)| !taken.contains(voxel))
        .collect();
    chosen.sort_unstable_by_key(|(voxel, _)| *voxel);
    chosen
        .into_iter()
        .map(|(_, (_, q, pixel))| {
            let (a, b) = overlap.pairs[q];
            [
                previous.observation(a, pixel, previous.point_in_world(a, pixel)),
                window.observation(b, pixel, window.point_in_world(b, pixel)),
            ]
        })
        .collect()
}

/// A candidate control point: its squared distance from its voxel's centre, the index of its
/// image pair in the overlap, its pixel.
type Candidate = (f64, usize, usize);

type BestPerVoxel = CellMap<Candidate>;

/// Keeps `candidate` for `voxel` if it is nearer the centre than the one kept (or as near and
/// earlier).
fn keep_better(best: &mut BestPerVoxel, voxel: [i64; 3], candidate: Candidate) {
    let order =
        |x: &Candidate, y: &Candidate| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)).then(x.2.cmp(&y.2));
    best.entry(voxel)
        .and_modify(|kept| {
            if order(&candidate, kept).is_lt() {
                *kept = candidate;
            }
        })
        .or_insert(candidate);
}

/// The confident points of the shared images (confident in both windows), in the world as the
/// earlier window predicts them, with their image in each window and their pixel.
fn overlap_points(previous: &Placed, overlap: &Overlap) -> Vec<(Vec3, usize, usize, usize)> {
    overlap
        .pairs
        .par_iter()
        .zip(&overlap.confident)
        .flat_map_iter(|(&(a, b), confident)| {
            pair_points(previous, a, confident).map(move |(pixel, p)| (p, a, b, pixel))
        })
        .collect()
}

/// The pixels of image `a` of `previous` confident in both windows, with their points in the
/// world as `previous` predicts them.
fn pair_points<'a>(
    previous: &'a Placed,
    a: usize,
    confident: &'a BothConfident,
) -> impl Iterator<Item = (usize, Vec3)> + 'a {
    confident
        .iter()
        .map(move |pixel| (pixel, previous.point_in_world(a, pixel)))
}

#[cfg(test)]
mod tests {
    use super::super::testing::two_windows;
    use super::*;

    #[test]
    fn one_point_per_voxel_nearest_its_centre_and_none_in_occupied_voxels() {
        let (previous, mut window, overlap, truth) = two_windows(1.0, 0.0);
        window.T_world_from_window = truth;
        let cell = control_cell(&previous, &overlap, 0.05, 0.05);
        assert!(cell > 0.05, "the corridor's radius sets the cell: {cell}");
        let points = generate(&previous, &window, &overlap, cell, &[]);
        assert!(points.len() > 100);
        let all = overlap_points(&previous, &overlap);
        let origin = all
            .iter()
            .map(|(p, ..)| *p)
            .reduce(|a, b| a.inf(&b))
            .unwrap();
        let grid = VoxelGrid { origin, cell };
        let voxels: std::collections::HashSet<[i64; 3]> = points
            .iter()
            .map(|[o, _]| grid.index(&o.position))
            .collect();
        assert_eq!(voxels.len(), points.len(), "one control point per voxel");
        assert_eq!(
            voxels.len(),
            all.iter()
                .map(|(p, ..)| grid.index(p))
                .collect::<std::collections::HashSet<_>>()
                .len(),
            "every occupied voxel"
        );
        for [o, _] in &points {
            let centre = grid.centre(grid.index(&o.position));
            let best = all
                .iter()
                .filter(|(p, ..)| grid.index(p) == grid.index(&o.position))
                .map(|(p, ..)| (p - centre).norm())
                .fold(f64::MAX, f64::min);
            assert!(((o.position - centre).norm() - best).abs() < 1e-12);
        }
        // Exact windows observe each control point at the same place in both.
        assert!(
            points
                .iter()
                .all(|[a, b]| (a.position - b.position).norm() < 1e-4)
        );
        let occupied: Vec<Vec3> = points.iter().take(10).map(|[o, _]| o.position).collect();
        assert_eq!(
            generate(&previous, &window, &overlap, cell, &occupied).len(),
            points.len() - 10
        );
    }
}
