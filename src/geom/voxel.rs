//! Voxel-grid indexing: a regular grid of cubic cells of edge `cell` with its corner at `origin`.

use super::Vec3;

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
        std::array::from_fn(|a| ((point[a] - self.origin[a]) / self.cell).floor() as i64)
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
}
