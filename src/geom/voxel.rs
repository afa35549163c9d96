//! Voxel-grid indexing: a regular grid of cubic cells of edge `cell` with its corner at `origin`,
//! and the hash maps and sets keyed by cell index.

use std::collections::{HashMap, HashSet};
use std::hash::{BuildHasherDefault, Hasher};

use super::Vec3;

/// A map keyed by cell index, hashed by [`CellHasher`].
pub type CellMap<V> = HashMap<[i64; 3], V, BuildHasherDefault<CellHasher>>;
/// A set of cell indices, hashed by [`CellHasher`].
pub type CellSet = HashSet<[i64; 3], BuildHasherDefault<CellHasher>>;

/// A multiply-and-rotate hash of integer words, several times cheaper than the standard library's
/// SipHash, which is made to resist keys chosen by an attacker. Cell indices are computed from the
/// points, not chosen, and hashing them was most of the time of the control-point and voxel steps.
#[derive(Clone, Copy, Debug, Default)]
pub struct CellHasher(u64);

impl CellHasher {
    /// An odd constant with its bits well spread (2^64 divided by the golden ratio).
    const K: u64 = 0x9e37_79b9_7f4a_7c15;

    fn add(&mut self, word: u64) {
        self.0 = (self.0.rotate_left(5) ^ word).wrapping_mul(Self::K);
    }
}

impl Hasher for CellHasher {
    fn write(&mut self, bytes: &[u8]) {
        for chunk in bytes.chunks(8) {
            let mut word = [0; 8];
            word[..chunk.len()].copy_from_slice(chunk);
            self.add(u64::from_le_bytes(word));
        }
    }

    fn write_i64(&mut self, x: i64) {
        self.add(x as u64);
    }

    fn write_usize(&mut self, x: usize) {
        self.add(x as u64);
    }

    fn finish(&self) -> u64 {
        self.0
    }
}

/// `t.floor() as i64` (saturating, NaN to 0), by a conversion, which truncates toward zero: far
/// cheaper than `f64::floor` on baseline x86-64, which calls libm for it.
pub fn floor_i64(t: f64) -> i64 {
    let truncated = t as i64;
    truncated.saturating_sub(i64::from((truncated as f64) > t))
}

/// A regular grid of cubic cells; cell `[i, j, k]` spans `origin + [i, j, k]·cell` to
/// `origin + [i+1, j+1, k+1]·cell`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VoxelGrid {
    pub origin: Vec3,
    /// Edge length of a cell, in the units of the points.
    pub cell: f64,
}

impl VoxelGrid {
    /// The integer index of the cell holding `point`.
    pub fn index(&self, point: &Vec3) -> [i64; 3] {
        std::array::from_fn(|a| floor_i64((point[a] - self.origin[a]) / self.cell))
    }

    /// The centre of cell `index`.
    pub fn centre(&self, index: [i64; 3]) -> Vec3 {
        Vec3::from_fn(|a, _| self.origin[a] + (index[a] as f64 + 0.5) * self.cell)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floor_is_the_standard_librarys() {
        let mut values = vec![
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.0,
            -1.0,
            -1.0 - f64::EPSILON,
            1e30,
            -1e30,
            9.2e18,
            -9.2e18,
            i64::MAX as f64,
            i64::MIN as f64,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
        ];
        values.extend((0..1000).map(|i| (i as f64 - 500.0) * 0.137));
        for t in values {
            assert_eq!(floor_i64(t), t.floor() as i64, "{t}");
        }
    }

    #[test]
    fn points_fall_in_the_cell_whose_centre_is_nearest() {
        let grid = VoxelGrid {
            origin: Vec3::new(-1.0, 0.5, 2.0),
            cell: 0.25,
        };
        for step in 0..200 {
            let t = step as f64 * 0.037;
            let p = Vec3::new(t.sin() * 3.0, t.cos() * 2.0, t);
            let centre = grid.centre(grid.index(&p));
            assert!((p - centre).abs().max() <= 0.125 + 1e-12);
        }
        assert_eq!(grid.index(&Vec3::new(-1.0, 0.5, 2.0)), [0, 0, 0]);
        assert_eq!(grid.index(&Vec3::new(-1.01, 0.5, 2.0)), [-1, 0, 0]);
    }

    /// The cells of a block hash to distinct values, spread over both the high bits (hashbrown's
    /// tags) and the low bits (its buckets).
    #[test]
    fn neighbouring_cells_hash_apart() {
        use std::hash::BuildHasher;
        let build = BuildHasherDefault::<CellHasher>::default();
        let hashes: Vec<u64> = (-16..16)
            .flat_map(|i| (-16..16).flat_map(move |j| (-16..16).map(move |k| [i, j, k])))
            .map(|cell: [i64; 3]| build.hash_one(cell))
            .collect();
        let distinct: HashSet<u64> = hashes.iter().copied().collect();
        assert_eq!(distinct.len(), hashes.len());
        let low: HashSet<u64> = hashes.iter().map(|h| h & 0xfff).collect();
        let high: HashSet<u64> = hashes.iter().map(|h| h >> 57).collect();
        assert!(low.len() > 3500, "{} of 4096 low values", low.len());
        assert_eq!(high.len(), 128);
    }
}
