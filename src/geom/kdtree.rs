//! Nearest-neighbour queries over a fixed set of 3D points: a thin wrapper around kiddo's
//! immutable kd-tree that speaks [`Vec3`], returns Euclidean distances (not squared) with the
//! index of the neighbour in the input slice, and runs batches of queries in parallel (rayon).

use std::num::NonZeroUsize;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;

use super::Vec3;

/// One neighbour of a query point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Neighbour {
    /// Index of the neighbour in the slice the tree was built from.
    pub index: usize,
    /// Euclidean distance from the query point, in the units of the points.
    pub distance: f64,
}

/// A kd-tree over a non-empty set of 3D points, built once and then queried.
pub struct KdTree {
    tree: ImmutableKdTree<f64, 3>,
    len: usize,
}

impl std::fmt::Debug for KdTree {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("KdTree").field("len", &self.len).finish()
    }
}

impl KdTree {
    /// A tree over `points`; `None` when there are none (or more than `u32::MAX`) or a coordinate
    /// is not finite.
    pub fn new(points: &[Vec3]) -> Option<KdTree> {
        let arrays: Vec<[f64; 3]> = points.iter().map(|p| [p.x, p.y, p.z]).collect();
        Self::from_arrays(&arrays)
    }

    /// [`KdTree::new`] from `[x, y, z]` arrays.
    pub fn from_arrays(points: &[[f64; 3]]) -> Option<KdTree> {
        if points.is_empty() || points.iter().flatten().any(|c| !c.is_finite()) {
            return None;
        }
        let tree = ImmutableKdTree::<f64, 3>::new_from_slice(points).ok()?;
        Some(KdTree {
            tree,
            len: points.len(),
        })
    }

    /// Number of points in the tree (at least 1).
    pub fn len(&self) -> usize {
        self.len
    }

    /// Always false: a tree holds at least one point.
    pub fn is_empty(&self) -> bool {
        false
    }

    /// The nearest point to `query`.
    pub fn nearest(&self, query: &Vec3) -> Neighbour {
        let found = self
            .tree
            .query(&[query.x, query.y, query.z])
            .nearest_one::<SquaredEuclidean<f64>>()
            .execute();
        Neighbour {
            index: found.item as usize,
            distance: found.distance.sqrt(),
        }
    }

    /// The nearest point to `query` if one lies within `max_distance` (inclusive). Much faster
    /// than [`KdTree::nearest`] for queries far from every point, whose unbounded search visits
    /// most of the tree.
    pub fn nearest_within(&self, query: &Vec3, max_distance: f64) -> Option<Neighbour> {
        let one = NonZeroUsize::MIN;
        self.tree
            .query(&[query.x, query.y, query.z])
            .nearest_n::<SquaredEuclidean<f64>>(one)
            .within(max_distance * max_distance)
            .execute()
            .first()
            .map(|found| Neighbour {
                index: found.item as usize,
                distance: found.distance.sqrt(),
            })
    }

    /// The `k` nearest points to `query`, nearest first (fewer when the tree holds fewer than
    /// `k`; none for `k = 0`).
    pub fn nearest_k(&self, query: &Vec3, k: usize) -> Vec<Neighbour> {
        let Some(k) = NonZeroUsize::new(k.min(self.len)) else {
            return Vec::new();
        };
        self.tree
            .query(&[query.x, query.y, query.z])
            .nearest_n::<SquaredEuclidean<f64>>(k)
            .execute()
            .into_iter()
            .map(|found| Neighbour {
                index: found.item as usize,
                distance: found.distance.sqrt(),
            })
            .collect()
    }

    /// [`KdTree::nearest`] for every query, in parallel; results in the order of `queries`.
    pub fn nearest_batch(&self, queries: &[Vec3]) -> Vec<Neighbour> {
        queries.par_iter().map(|q| self.nearest(q)).collect()
    }

    /// The distance from every query to its nearest point, in parallel.
    pub fn nearest_distances(&self, queries: &[Vec3]) -> Vec<f64> {
        queries
            .par_iter()
            .map(|q| self.nearest(q).distance)
            .collect()
    }

    /// [`KdTree::nearest_k`] for every query, in parallel; results in the order of `queries`.
    pub fn nearest_k_batch(&self, queries: &[Vec3], k: usize) -> Vec<Vec<Neighbour>> {
        queries.par_iter().map(|q| self.nearest_k(q, k)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::super::testing::*;
    use super::*;

    fn brute_force(points: &[Vec3], query: &Vec3) -> Vec<Neighbour> {
        let mut all: Vec<Neighbour> = points
            .iter()
            .enumerate()
            .map(|(index, p)| Neighbour {
                index,
                distance: (p - query).norm(),
            })
            .collect();
        all.sort_by(|a, b| a.distance.total_cmp(&b.distance));
        all
    }

    #[test]
    fn nearest_matches_brute_force() {
        let mut rng = rng(40);
        let points: Vec<Vec3> = (0..2000).map(|_| random_vector(&mut rng, 10.0)).collect();
        let queries: Vec<Vec3> = (0..300).map(|_| random_vector(&mut rng, 12.0)).collect();
        let tree = KdTree::new(&points).unwrap();
        assert_eq!(tree.len(), 2000);
        let found = tree.nearest_batch(&queries);
        let distances = tree.nearest_distances(&queries);
        for ((q, f), d) in queries.iter().zip(&found).zip(&distances) {
            let truth = brute_force(&points, q)[0];
            assert_eq!(f.index, truth.index);
            assert!((f.distance - truth.distance).abs() < 1e-12);
            assert_eq!(*d, f.distance);
        }
    }

    #[test]
    fn k_nearest_are_sorted_and_match_brute_force() {
        let mut rng = rng(41);
        let points: Vec<Vec3> = (0..1000).map(|_| random_vector(&mut rng, 5.0)).collect();
        let queries: Vec<Vec3> = (0..50).map(|_| random_vector(&mut rng, 5.0)).collect();
        let tree = KdTree::new(&points).unwrap();
        for (q, found) in queries.iter().zip(tree.nearest_k_batch(&queries, 32)) {
            let truth = brute_force(&points, q);
            assert_eq!(found.len(), 32);
            for (f, t) in found.iter().zip(&truth) {
                assert!((f.distance - t.distance).abs() < 1e-12);
                assert!((points[f.index] - q).norm() - f.distance < 1e-12);
            }
            assert!(found.windows(2).all(|w| w[0].distance <= w[1].distance));
        }
    }

    #[test]
    fn bounded_nearest_matches_brute_force_inside_the_bound() {
        let mut rng = rng(42);
        let points: Vec<Vec3> = (0..2000).map(|_| random_vector(&mut rng, 3.0)).collect();
        let tree = KdTree::new(&points).unwrap();
        for _ in 0..300 {
            let q = random_vector(&mut rng, 8.0);
            let truth = brute_force(&points, &q)[0];
            match tree.nearest_within(&q, 2.0) {
                Some(found) => {
                    assert_eq!(found.index, truth.index);
                    assert!((found.distance - truth.distance).abs() < 1e-12);
                }
                None => assert!(truth.distance > 2.0),
            }
        }
        let far = Vec3::new(100.0, 0.0, 0.0);
        assert!(tree.nearest_within(&far, 10.0).is_none());
        assert_eq!(
            tree.nearest_within(&points[5], 0.0).map(|n| n.index),
            Some(5)
        );
    }

    #[test]
    fn k_beyond_the_tree_size_returns_every_point() {
        let points = [Vec3::zeros(), Vec3::x(), Vec3::y()];
        let tree = KdTree::new(&points).unwrap();
        assert_eq!(tree.nearest_k(&Vec3::zeros(), 10).len(), 3);
        assert!(tree.nearest_k(&Vec3::zeros(), 0).is_empty());
        assert_eq!(tree.nearest(&Vec3::new(0.9, 0.0, 0.0)).index, 1);
    }

    #[test]
    fn many_duplicate_points_build_a_tree() {
        let points = vec![Vec3::new(1.0, 2.0, 3.0); 5000];
        let tree = KdTree::new(&points).unwrap();
        assert_eq!(tree.nearest(&Vec3::zeros()).distance, 14f64.sqrt());
    }

    #[test]
    fn empty_or_non_finite_input_gives_none() {
        assert!(KdTree::new(&[]).is_none());
        assert!(KdTree::new(&[Vec3::new(f64::NAN, 0.0, 0.0)]).is_none());
    }
}
