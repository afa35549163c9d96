//! Nearest-neighbour queries over a fixed set of 3D points: a kd-tree built once, then queried
//! (batches in parallel, rayon), returning Euclidean distances (not squared) with the index of the
//! neighbour in the input slice.
//!
//! The points are split at the median of their widest axis, level after level, into `2^depth`
//! leaves of at most [`LEAF`] points, stored in leaf order. Each node keeps the bounding box of its
//! points, and a search enters a node only while its box is nearer than the farthest neighbour
//! still wanted. On the clouds `talo eval` compares (the 14 million points of a 40-frame map and
//! the 2.6 million LiDAR points of its scene) a nearest-point query took 0.44 µs against 4.4 µs
//! (map to LiDAR) and 12.6 µs (LiDAR to map) in kiddo's immutable kd-tree, which this replaced.
//! A k-nearest search gathers its candidates unordered and selects the k least only when it holds
//! 2k of them, rather than keeping them sorted as it goes: the 48-nearest of every control point
//! of the 40-frame run's submaps (6,260 points on average) took 17.9–20.0 ms a submap against
//! 21.3–24.8 ms, alternated.

use rayon::prelude::*;

use super::Vec3;

/// One neighbour of a query point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Neighbour {
    /// Index of the neighbour in the slice the tree was built from (for a tree that took its
    /// points, [`KdTree::from_vec`], its position in [`KdTree::points_in_order`]).
    pub index: usize,
    /// Euclidean distance from the query point, in the units of the points.
    pub distance: f64,
}

/// The most points in a leaf.
const LEAF: usize = 32;

/// Ranges longer than this are split on two threads while the tree is built.
const SPLIT_IN_PARALLEL: usize = 1 << 15;

/// An axis-aligned box: its lowest and highest corner.
#[derive(Clone, Copy, Debug)]
struct Bounds {
    lo: [f64; 3],
    hi: [f64; 3],
}

impl Bounds {
    const EMPTY: Bounds = Bounds {
        lo: [f64::INFINITY; 3],
        hi: [f64::NEG_INFINITY; 3],
    };

    fn of<'a>(points: impl IntoIterator<Item = &'a Vec3>) -> Bounds {
        points.into_iter().fold(Bounds::EMPTY, |b, p| Bounds {
            lo: std::array::from_fn(|a| b.lo[a].min(p[a])),
            hi: std::array::from_fn(|a| b.hi[a].max(p[a])),
        })
    }

    fn union(&self, other: &Bounds) -> Bounds {
        Bounds {
            lo: std::array::from_fn(|a| self.lo[a].min(other.lo[a])),
            hi: std::array::from_fn(|a| self.hi[a].max(other.hi[a])),
        }
    }

    /// The squared distance from `q` to the box (0 inside it).
    fn squared_distance(&self, q: &Vec3) -> f64 {
        (0..3)
            .map(|a| {
                let outside = (self.lo[a] - q[a]).max(q[a] - self.hi[a]).max(0.0);
                outside * outside
            })
            .sum()
    }

    fn widest_axis(&self) -> usize {
        let extent = |a: usize| self.hi[a] - self.lo[a];
        (1..3).fold(0, |widest, a| {
            if extent(a) > extent(widest) {
                a
            } else {
                widest
            }
        })
    }
}

/// A kd-tree over a non-empty set of 3D points, built once and then queried.
pub struct KdTree {
    /// The points in leaf order, and each one's index in the input (`None`: the points were the
    /// input, [`KdTree::from_vec`]).
    points: Vec<Vec3>,
    index: Option<Vec<u32>>,
    /// The bounding box of every node's points, in heap order: node `i`'s children are `2i + 1`
    /// and `2i + 2`, and the leaves are the last `2^depth` nodes.
    bounds: Vec<Bounds>,
    /// Where each leaf's points start in `points`, and the end of the last.
    leaf_start: Vec<u32>,
}

impl std::fmt::Debug for KdTree {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("KdTree").field("len", &self.len()).finish()
    }
}

/// A k-nearest candidate as one integer key, its squared distance's bits above its index: keys
/// order as (distance, index) pairs, since squared distances are never negative and so their
/// bits order as they do, and a selection and sort of integers takes about 15% less time than of
/// pairs (the 40-nearest of every control point of 20 submaps, alternated).
fn candidate(squared_distance: f64, index: u32) -> u128 {
    (squared_distance.to_bits() as u128) << 32 | index as u128
}

/// The squared distance of a [`candidate`] key.
fn candidate_distance(key: u128) -> f64 {
    f64::from_bits((key >> 32) as u64)
}

/// Squared distance between two points.
fn squared_distance(p: &Vec3, q: &Vec3) -> f64 {
    let (dx, dy, dz) = (p[0] - q[0], p[1] - q[1], p[2] - q[2]);
    dx * dx + dy * dy + dz * dz
}

impl KdTree {
    /// A tree over `points`; `None` when there are none (or more than `u32::MAX`) or a coordinate
    /// is not finite.
    pub fn new(points: &[Vec3]) -> Option<KdTree> {
        let depth = depth_for(points)?;
        let mut items: Vec<(Vec3, u32)> = points
            .par_iter()
            .enumerate()
            .map(|(i, p)| (*p, i as u32))
            .collect();
        split(&mut items, depth);
        // The points taken out of `items` in place (a vector's iterator collected into a vector
        // of smaller items reuses its memory), so that they are never held twice.
        let index: Vec<u32> = items.par_iter().map(|&(_, i)| i).collect();
        let mut points: Vec<Vec3> = items.into_iter().map(|(p, _)| p).collect();
        points.shrink_to_fit();
        Some(KdTree::over_leaves(points, Some(index), depth))
    }

    /// A tree that takes `points` and orders them in place, for the callers that need no index
    /// into their own input: a neighbour's index is its position in
    /// [`KdTree::points_in_order`]. It needs no memory beyond the points' own (a tree from a
    /// slice holds a copy, an index, and while it is built a third copy beside them: on a map of
    /// 14 million points, 0.8 GB). `None` as for [`KdTree::new`].
    pub fn from_vec(mut points: Vec<Vec3>) -> Option<KdTree> {
        let depth = depth_for(&points)?;
        split(&mut points, depth);
        Some(KdTree::over_leaves(points, None, depth))
    }

    /// The tree over `points`, already in the leaf order of `depth` levels ([`split`]), with
    /// each one's index in the input where it was not the input itself.
    fn over_leaves(points: Vec<Vec3>, index: Option<Vec<u32>>, depth: usize) -> KdTree {
        let n = points.len();

        // A range splits into its first half (rounded down) and the rest, down to the leaves.
        let mut leaf_start = vec![0u32];
        let mut ends = vec![n as u32];
        for _ in 0..depth {
            let mut next = Vec::with_capacity(2 * ends.len());
            let mut start = 0;
            for &end in &ends {
                next.extend([start + (end - start) / 2, end]);
                start = end;
            }
            ends = next;
        }
        leaf_start.extend(&ends);

        let leaves = 1usize << depth;
        let mut bounds = vec![Bounds::EMPTY; 2 * leaves - 1];
        bounds[leaves - 1..]
            .par_iter_mut()
            .enumerate()
            .for_each(|(j, b)| {
                *b = Bounds::of(&points[leaf_start[j] as usize..leaf_start[j + 1] as usize]);
            });
        for level in (0..depth).rev() {
            let (upper, lower) = bounds.split_at_mut((1 << (level + 1)) - 1);
            let first = (1 << level) - 1;
            upper[first..]
                .par_iter_mut()
                .enumerate()
                .for_each(|(j, b)| {
                    *b = lower[2 * j].union(&lower[2 * j + 1]);
                });
        }
        KdTree {
            points,
            index,
            bounds,
            leaf_start,
        }
    }

    /// The tree's points in its own order, leaf after leaf: nearby points together. Queries made
    /// in this order find the nodes they need still in the cache, several times faster than in an
    /// arbitrary order.
    pub fn points_in_order(&self) -> &[Vec3] {
        &self.points
    }

    /// Number of points in the tree (at least 1).
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Always false: a tree holds at least one point.
    pub fn is_empty(&self) -> bool {
        false
    }

    /// The index in the input of the point at `at` in the tree's order.
    fn input_index(&self, at: usize) -> u32 {
        self.index.as_ref().map_or(at as u32, |index| index[at])
    }

    /// The index of the first leaf among the nodes.
    fn first_leaf(&self) -> usize {
        self.leaf_start.len() - 2
    }

    /// The leaf `node`'s points, from `start` on in `points`.
    fn leaf(&self, node: usize) -> (usize, &[Vec3]) {
        let j = node - self.first_leaf();
        let (start, end) = (self.leaf_start[j] as usize, self.leaf_start[j + 1] as usize);
        (start, &self.points[start..end])
    }

    /// Visits the leaves whose boxes are nearer `q` than the current `limit` (a squared distance),
    /// the nearer child first; `visit` scans a leaf and returns the new limit.
    fn search(&self, q: &Vec3, mut limit: f64, mut visit: impl FnMut(usize, f64) -> f64) {
        let first_leaf = self.first_leaf();
        // Depth-first: each level entered leaves at most one sibling waiting, and a tree of at
        // most `u32::MAX` points has at most 28 levels.
        let mut stack = [(0usize, 0.0f64); 64];
        stack[0] = (0, self.bounds[0].squared_distance(q));
        let mut waiting = 1;
        while waiting > 0 {
            waiting -= 1;
            let (node, distance) = stack[waiting];
            if distance >= limit {
                continue;
            }
            if node >= first_leaf {
                limit = visit(node, limit);
                continue;
            }
            let (a, b) = (2 * node + 1, 2 * node + 2);
            let (da, db) = (
                self.bounds[a].squared_distance(q),
                self.bounds[b].squared_distance(q),
            );
            let (near, far) = if da <= db {
                ((a, da), (b, db))
            } else {
                ((b, db), (a, da))
            };
            stack[waiting] = far;
            stack[waiting + 1] = near;
            waiting += 2;
        }
    }

    /// The nearest point strictly nearer `query` than `limit` (a squared distance), if any; of
    /// points equally near, the first the search meets (the same in every run).
    fn nearest_below(&self, query: &Vec3, limit: f64) -> Option<Neighbour> {
        self.nearest_position_below(query, limit)
            .map(|at| Neighbour {
                index: self.input_index(at) as usize,
                distance: squared_distance(&self.points[at], query).sqrt(),
            })
    }

    /// [`KdTree::nearest_below`]'s point, as its position in the tree's order.
    fn nearest_position_below(&self, query: &Vec3, limit: f64) -> Option<usize> {
        let mut best = None;
        self.search(query, limit, |node, mut limit| {
            let (start, points) = self.leaf(node);
            for (i, p) in points.iter().enumerate() {
                let d = squared_distance(p, query);
                if d < limit {
                    limit = d;
                    best = Some(start + i);
                }
            }
            limit
        });
        best
    }

    /// The nearest point to `query` if one lies within `max_distance` (inclusive), searched from
    /// the bound that the point at `hint` (a position in [`KdTree::points_in_order`], e.g. the
    /// nearest of the query before, nearby) sets: its distance and position in the tree's order.
    /// The distance is [`KdTree::nearest_within`]'s to the bit; of points equally near, the one
    /// found may differ.
    pub fn nearest_within_from(
        &self,
        query: &Vec3,
        max_distance: f64,
        hint: usize,
    ) -> Option<(f64, usize)> {
        let limit = (max_distance * max_distance)
            .next_up()
            .min(squared_distance(&self.points[hint], query).next_up());
        self.nearest_position_below(query, limit)
            .map(|at| (squared_distance(&self.points[at], query).sqrt(), at))
    }

    /// The nearest point to `query`.
    pub fn nearest(&self, query: &Vec3) -> Neighbour {
        self.nearest_below(query, f64::INFINITY)
            .expect("a tree holds a point, at a finite distance from a finite query")
    }

    /// The nearest point to `query` if one lies within `max_distance` (inclusive). Faster than
    /// [`KdTree::nearest`] for queries far from every point.
    pub fn nearest_within(&self, query: &Vec3, max_distance: f64) -> Option<Neighbour> {
        self.nearest_below(query, (max_distance * max_distance).next_up())
    }

    /// The `k` nearest points to `query`, nearest first (fewer when the tree holds fewer than
    /// `k`; none for `k = 0`): the `k` least by distance, then index, so that points equally
    /// near come in the order of their indices and, of those at the `k`-th distance, the lowest
    /// indices are kept.
    pub fn nearest_k(&self, query: &Vec3, k: usize) -> Vec<Neighbour> {
        let k = k.min(self.len());
        if k == 0 {
            return Vec::new();
        }
        // The keys (see [`candidate`]) of the points met nearer than the k-th of those kept, in
        // no order: whenever there are 2k, the k least are kept and the k-th bounds the rest of
        // the search (its ties still taken).
        let mut found: Vec<u128> = Vec::with_capacity(2 * k);
        self.search(query, f64::INFINITY, |node, mut limit| {
            let (start, points) = self.leaf(node);
            for (i, p) in points.iter().enumerate() {
                let d = squared_distance(p, query);
                if d >= limit {
                    continue;
                }
                found.push(candidate(d, self.input_index(start + i)));
                if found.len() == 2 * k {
                    found.select_nth_unstable(k - 1);
                    found.truncate(k);
                    limit = candidate_distance(found[k - 1]).next_up();
                }
            }
            limit
        });
        if found.len() > k {
            found.select_nth_unstable(k - 1);
            found.truncate(k);
        }
        found.sort_unstable();
        found
            .into_iter()
            .map(|key| Neighbour {
                index: key as u32 as usize,
                distance: candidate_distance(key).sqrt(),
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

/// The levels below the leaves of a tree over `points`, so that a leaf holds at most [`LEAF`];
/// `None` when there are no points (or more than `u32::MAX`) or a coordinate is not finite.
fn depth_for(points: &[Vec3]) -> Option<usize> {
    if points.is_empty()
        || points.len() > u32::MAX as usize
        || points.iter().any(|p| !p.iter().all(|c| c.is_finite()))
    {
        return None;
    }
    let mut depth = 0;
    while points.len().div_ceil(1 << depth) > LEAF {
        depth += 1;
    }
    Some(depth)
}

/// What a tree is built from: a point, alone or with its index in the input.
trait Item: Send {
    fn position(&self) -> &Vec3;
    /// The order of two items at the same coordinate along an axis, so that which of them go
    /// into each half does not depend on the input's order: by index, or by the whole point
    /// (equal points are alike).
    fn tie(&self, other: &Self) -> std::cmp::Ordering;
}

impl Item for (Vec3, u32) {
    fn position(&self) -> &Vec3 {
        &self.0
    }
    fn tie(&self, other: &Self) -> std::cmp::Ordering {
        self.1.cmp(&other.1)
    }
}

impl Item for Vec3 {
    fn position(&self) -> &Vec3 {
        self
    }
    fn tie(&self, other: &Self) -> std::cmp::Ordering {
        (0..3).fold(std::cmp::Ordering::Equal, |order, a| {
            order.then(self[a].total_cmp(&other[a]))
        })
    }
}

/// Orders `items` into the leaves of a tree of `depth` levels below them: the first half (rounded
/// down) holds the points lowest along the widest axis of their box (ties by [`Item::tie`]), each
/// half is split the same way, and so on.
fn split<T: Item>(items: &mut [T], depth: usize) {
    if depth == 0 || items.len() < 2 {
        return;
    }
    let axis = Bounds::of(items.iter().map(Item::position)).widest_axis();
    let half = items.len() / 2;
    items.select_nth_unstable_by(half, |a, b| {
        a.position()[axis]
            .total_cmp(&b.position()[axis])
            .then_with(|| a.tie(b))
    });
    let (low, high) = items.split_at_mut(half);
    if low.len() + high.len() > SPLIT_IN_PARALLEL {
        rayon::join(|| split(low, depth - 1), || split(high, depth - 1));
    } else {
        split(low, depth - 1);
        split(high, depth - 1);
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

    /// A tree that took its points (with duplicates, whose ties the points themselves break)
    /// holds them all, finds what a tree over a copy finds, and names each neighbour by its
    /// place in its order.
    #[test]
    fn a_tree_that_takes_its_points_finds_the_same_neighbours() {
        let mut rng = rng(44);
        let mut points: Vec<Vec3> = (0..3000).map(|_| random_vector(&mut rng, 4.0)).collect();
        points.extend_from_within(..500);
        let copied = KdTree::new(&points).unwrap();
        let taken = KdTree::from_vec(points.clone()).unwrap();
        let sorted = |points: &[Vec3]| {
            let mut points = points.to_vec();
            points.sort_by(|a, b| a.tie(b));
            points
        };
        assert_eq!(sorted(taken.points_in_order()), sorted(&points));
        for _ in 0..300 {
            let q = random_vector(&mut rng, 6.0);
            let (a, b) = (copied.nearest(&q), taken.nearest(&q));
            assert_eq!(a.distance, b.distance);
            assert_eq!(taken.points_in_order()[b.index], points[a.index]);
            let (ka, kb) = (copied.nearest_k(&q, 16), taken.nearest_k(&q, 16));
            let distances = |k: &[Neighbour]| k.iter().map(|n| n.distance).collect::<Vec<_>>();
            assert_eq!(distances(&ka), distances(&kb));
        }
        assert!(KdTree::from_vec(Vec::new()).is_none());
        assert!(KdTree::from_vec(vec![Vec3::new(f64::NAN, 0.0, 0.0)]).is_none());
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

    /// From any hint, near the query or far from it, within the bound or beyond it, the
    /// distance is the bounded search's to the bit, and the position holds a point that far.
    #[test]
    fn a_search_from_a_hint_finds_the_bounded_nearest_distance() {
        let mut rng = rng(43);
        let points: Vec<Vec3> = (0..2000).map(|_| random_vector(&mut rng, 3.0)).collect();
        let tree = KdTree::new(&points).unwrap();
        let mut hint = 0;
        for i in 0..600 {
            let q = random_vector(&mut rng, 8.0);
            if i % 3 == 0 {
                hint = (i * 7919) % points.len();
            }
            let bounded = tree.nearest_within(&q, 2.0).map(|n| n.distance);
            let from = tree.nearest_within_from(&q, 2.0, hint);
            assert_eq!(from.map(|(d, _)| d.to_bits()), bounded.map(f64::to_bits));
            if let Some((distance, at)) = from {
                let found = tree.points_in_order()[at];
                assert_eq!((found - q).norm(), distance);
                hint = at;
            }
        }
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
    fn neighbours_equally_near_are_in_the_order_of_their_indices() {
        // Six points at distance 1 from the origin, each twice, among points farther off.
        let mut points: Vec<Vec3> = (0..200)
            .map(|i| Vec3::new(5.0 + i as f64, 0.0, 0.0))
            .collect();
        let units = [
            Vec3::x(),
            -Vec3::y(),
            Vec3::z(),
            -Vec3::x(),
            Vec3::y(),
            -Vec3::z(),
        ];
        for (k, unit) in units.iter().chain(&units).enumerate() {
            points.insert(17 * k + 3, *unit);
        }
        let tree = KdTree::new(&points).unwrap();
        let found = tree.nearest_k(&Vec3::zeros(), 12);
        let mut expected: Vec<usize> = (0..points.len())
            .filter(|&i| points[i].norm() == 1.0)
            .collect();
        expected.sort_unstable();
        assert_eq!(found.iter().map(|n| n.index).collect::<Vec<_>>(), expected);
        assert!(found.iter().all(|n| n.distance == 1.0));
    }

    #[test]
    fn of_the_points_at_the_kth_distance_the_lowest_indices_are_kept() {
        // Ten points at +x (indices 0–9) and ten at −x (10–19), all 1 from the origin, among
        // points farther off on both sides: the search enters the −x half first, yet the five
        // kept are those of the lowest indices.
        let mut points = vec![Vec3::x(); 10];
        points.extend(vec![-Vec3::x(); 10]);
        points.extend((0..100).flat_map(|i| {
            let x = 3.0 + i as f64;
            [Vec3::new(x, 0.0, 0.0), Vec3::new(-x, 0.0, 0.0)]
        }));
        let tree = KdTree::new(&points).unwrap();
        let found = tree.nearest_k(&Vec3::zeros(), 5);
        assert_eq!(
            found.iter().map(|n| n.index).collect::<Vec<_>>(),
            [0, 1, 2, 3, 4]
        );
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
