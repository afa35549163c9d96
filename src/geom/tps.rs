//! The 3D thin-plate spline of the paper's eq. (6)–(7): `F(x) = A·x + b + Σ_i w_i φ(‖x − c_i‖)`
//! with the biharmonic kernel `φ(r) = r`. Fitted in f64 with faer, either exactly (one centre per
//! control point, the dense `(n+4)²` system) or in least squares with fewer centres (all control
//! points still constrain the fit); applied point by point or through a lattice of its values.

use faer::linalg::matmul::triangular::{self, BlockStructure};
use faer::prelude::*;
use faer::{Accum, Mat, MatRef};
use rayon::prelude::*;

use super::{CellMap, Vec3, floor_i64};

/// A fitted thin-plate spline in the frame of its control points.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ThinPlateSpline {
    /// Kernel centres `c_i`.
    pub centres: Vec<[f64; 3]>,
    /// Kernel weights `w_i`, one 3-vector per centre.
    pub weights: Vec<[f64; 3]>,
    /// Affine part, rows `b, A_x, A_y, A_z` so that `F(x) = [1 x y z] · affine + Σ …`.
    pub affine: [[f64; 3]; 4],
}

/// Why a spline could not be fitted; the caller falls back to no deformation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum TpsError {
    #[error("{0} control points (need at least 5)")]
    TooFew(usize),
    #[error("the control points are coplanar or collinear")]
    Coplanar,
    #[error("the linear system is singular")]
    Singular,
}

/// Minimum number of control points for a fit: 4 fix the affine part, one more bends.
pub const MIN_CONTROL_POINTS: usize = 5;

fn phi(r: f64) -> f64 {
    r
}

impl ThinPlateSpline {
    /// The spline mapping every point to itself.
    pub fn identity() -> Self {
        Self {
            centres: Vec::new(),
            weights: Vec::new(),
            affine: [[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        }
    }

    /// Exact fit (eq. 7): minimises `Σ ‖F(p_i) − q_i‖² + λ E(W)` with a centre at every control
    /// point, by solving `[K − λI, P; Pᵀ, 0] [W; a] = [Q; 0]`. `E(W) = −tr(Wᵀ K W)` is the bending
    /// energy of the kernel φ(r) = r: for weights orthogonal to the affine functions (`Pᵀ W = 0`)
    /// `tr(Wᵀ K W)` is never positive (|x| is conditionally negative definite), so eq. 7's
    /// `+λ tr(Wᵀ K W)` would reward bending; its sign is taken so that λ smooths, the spline
    /// tending to the affine least-squares fit as λ grows. At the default λ = 1e-3 the two signs
    /// give fits within about λ/|K| of each other.
    pub fn fit_exact(sources: &[Vec3], targets: &[Vec3], lambda: f64) -> Result<Self, TpsError> {
        check_spread(sources)?;
        let n = sources.len();
        let origin = centroid(sources);
        let p: Vec<Vec3> = sources.iter().map(|s| s - origin).collect();
        let system = Mat::<f64>::from_fn(n + 4, n + 4, |i, j| match (i < n, j < n) {
            (true, true) => phi((p[i] - p[j]).norm()) - if i == j { lambda } else { 0.0 },
            (true, false) => affine_basis(&p[i], j - n),
            (false, true) => affine_basis(&p[j], i - n),
            (false, false) => 0.0,
        });
        let rhs = Mat::<f64>::from_fn(n + 4, 3, |i, c| if i < n { targets[i][c] } else { 0.0 });
        let solution = system.lblt(faer::Side::Lower).solve(&rhs);
        Self::from_solution(&p, origin, &solution, n)
    }

    /// Least-squares fit with the kernel centres at `centres` (a subset of the sources, say): the
    /// same energy with `W` restricted to those centres, `Pᵀ_c W = 0`, solved from the normal
    /// equations `[ΦᵀΦ − λ K_c …]` (the bending energy `−tr(Wᵀ K_c W)`, as in
    /// [`Self::fit_exact`]). Equal to [`Self::fit_exact`] when every source is a centre.
    pub fn fit_reduced(
        sources: &[Vec3],
        targets: &[Vec3],
        centres: &[Vec3],
        lambda: f64,
    ) -> Result<Self, TpsError> {
        check_spread(sources)?;
        check_spread(centres)?;
        let (n, m) = (sources.len(), centres.len());
        let origin = centroid(sources);
        let p: Vec<Vec3> = sources.iter().map(|s| s - origin).collect();
        let c: Vec<Vec3> = centres.iter().map(|s| s - origin).collect();
        // The normal equations' Gram matrix [Φ | P]ᵀ[Φ | P] is symmetric: only its lower half is
        // formed (half the flops of the full product, which dominates the fit). The targets ride
        // along as three more columns, so that the same product gives the right-hand side
        // [Φ | P]ᵀ Q in its last rows. The design matrix is made and multiplied a block of rows at
        // a time, so that it is never held whole (33 MB for 8,000 control points).
        let par = faer::get_global_parallelism();
        let mut gram = Mat::<f64>::zeros(m + 7, m + 7);
        let mut block = Vec::new();
        for start in (0..n).step_by(DESIGN_ROWS) {
            let rows = DESIGN_ROWS.min(n - start);
            let range = start..start + rows;
            design_matrix(&p[range.clone()], &c, &targets[range], &mut block);
            let design = MatRef::from_column_major_slice(&block, rows, m + 7);
            triangular::matmul(
                gram.as_mut(),
                BlockStructure::TriangularLower,
                Accum::Add,
                design.transpose(),
                BlockStructure::Rectangular,
                design,
                BlockStructure::Rectangular,
                1.0,
                par,
            );
        }
        // The lower triangle, column by column as stored, then mirrored for the residual below.
        let size = m + 8;
        let mut system = Mat::<f64>::zeros(size, size);
        for j in 0..m + 4 {
            for i in j..m + 4 {
                let bending = if i < m && j < m {
                    lambda * phi((c[i] - c[j]).norm())
                } else {
                    0.0
                };
                system[(i, j)] = gram[(i, j)] - bending;
            }
            if j < m {
                for k in 0..4 {
                    system[(m + 4 + k, j)] = affine_basis(&c[j], k);
                }
            }
        }
        for j in 0..size {
            for i in 0..j {
                system[(i, j)] = system[(j, i)];
            }
        }
        let rhs = Mat::<f64>::from_fn(
            size,
            3,
            |i, k| {
                if i < m + 4 { gram[(m + 4 + k, i)] } else { 0.0 }
            },
        );
        let solution = solve_saddle_point(&system, &rhs);
        Self::from_solution(&c, origin, &solution, m)
    }

    /// Unpacks `[W; a]` solved in coordinates centred at `origin` back into the original frame.
    fn from_solution(
        centred: &[Vec3],
        origin: Vec3,
        solution: &Mat<f64>,
        m: usize,
    ) -> Result<Self, TpsError> {
        if (0..solution.nrows()).any(|i| (0..3).any(|k| !solution[(i, k)].is_finite())) {
            return Err(TpsError::Singular);
        }
        let weights = (0..m)
            .map(|i| [solution[(i, 0)], solution[(i, 1)], solution[(i, 2)]])
            .collect();
        let centres = centred.iter().map(|c| (c + origin).into()).collect();
        // F(x) = a0 + A (x − o) + …  ⇒  b = a0 − A o.
        let row = |r: usize| {
            Vec3::new(
                solution[(m + r, 0)],
                solution[(m + r, 1)],
                solution[(m + r, 2)],
            )
        };
        let linear = [row(1), row(2), row(3)];
        let offset = row(0) - linear[0] * origin.x - linear[1] * origin.y - linear[2] * origin.z;
        let spline = Self {
            centres,
            weights,
            affine: [
                offset.into(),
                linear[0].into(),
                linear[1].into(),
                linear[2].into(),
            ],
        };
        Ok(spline)
    }

    /// `F(x)`.
    pub fn apply(&self, x: &Vec3) -> Vec3 {
        let a = &self.affine;
        let mut y = Vec3::from(a[0])
            + Vec3::from(a[1]) * x.x
            + Vec3::from(a[2]) * x.y
            + Vec3::from(a[3]) * x.z;
        for (c, w) in self.centres.iter().zip(&self.weights) {
            let r = phi((x - Vec3::from(*c)).norm());
            y += Vec3::from(*w) * r;
        }
        y
    }

    /// Applies the spline to every cloud of `clouds` (xyz triples, in place) through its values on
    /// a lattice of spacing `spacing` anchored at the origin (nodes `spacing·[i, j, k]`): the
    /// spline is evaluated at the corners of the cells that hold a point, once for each such node
    /// however many clouds need it, and interpolated trilinearly (exact for the affine part). A
    /// point's move depends on the point and its own cloud's lattice only, never on the clouds
    /// deformed with it. A cloud whose bounding box would span more than `max_nodes` nodes gets a
    /// coarser lattice: its spacing grows by a quarter until it fits.
    pub fn apply_on_lattice(&self, clouds: &mut [&mut [f32]], spacing: f64, max_nodes: usize) {
        // On a thread of rayon's pool, so that a caller outside it (the map's writer, beside the
        // alignment) queues for the pool once, not at each of the parallel steps below.
        rayon::scope(|_| self.apply_on_lattice_in_pool(clouds, spacing, max_nodes));
    }

    fn apply_on_lattice_in_pool(&self, clouds: &mut [&mut [f32]], spacing: f64, max_nodes: usize) {
        let kernel = Kernel::new(self);
        // The displacement at each node evaluated so far, by lattice level.
        let mut evaluated: Vec<CellMap<[f32; 3]>> = Vec::new();
        for points in clouds.iter_mut() {
            let lattice = Lattice::covering(points, spacing, max_nodes);
            // Each point's cell (the index of its first node) and position in it.
            let located: Vec<(usize, [f32; 3])> = points
                .par_chunks_exact(3)
                .with_min_len(1024)
                .map(|p| {
                    let (cell, fraction) = lattice.locate(p);
                    (lattice.index(cell, 0), fraction.map(|f| f as f32))
                })
                .collect();
            let corners = lattice.corner_offsets();
            let mut needed = vec![false; lattice.nodes()];
            // Neighbouring points mostly share a cell: its corners are marked once per run.
            let mut previous = None;
            for &(first, _) in &located {
                if previous != Some(first) {
                    for offset in corners {
                        needed[first + offset] = true;
                    }
                    previous = Some(first);
                }
            }
            if evaluated.len() <= lattice.level {
                evaluated.resize_with(lattice.level + 1, CellMap::default);
            }
            let known = &mut evaluated[lattice.level];
            let new: Vec<[i64; 3]> = (0..needed.len())
                .into_par_iter()
                .with_min_len(4096)
                .filter(|&i| needed[i])
                .map(|i| lattice.node(i))
                .filter(|node| !known.contains_key(node))
                .collect();
            let values: Vec<[f32; 3]> = new
                .par_iter()
                .with_min_len(64)
                .map(|&node| {
                    let x = lattice.position(node);
                    (kernel.apply(&x) - x).map(|v| v as f32).into()
                })
                .collect();
            known.extend(new.into_iter().zip(values));
            let displacement: Vec<[f32; 3]> = (0..needed.len())
                .into_par_iter()
                .with_min_len(4096)
                .map(|i| match needed[i] {
                    true => known[&lattice.node(i)],
                    false => [0.0; 3],
                })
                .collect();
            points
                .par_chunks_exact_mut(3)
                .with_min_len(1024)
                .zip(&located)
                .for_each(|(p, &(first, [fx, fy, fz]))| {
                    let d: [[f32; 3]; 8] =
                        std::array::from_fn(|corner| displacement[first + corners[corner]]);
                    let lerp = |a: [f32; 3], b: [f32; 3], t: f32| -> [f32; 3] {
                        std::array::from_fn(|k| a[k] + t * (b[k] - a[k]))
                    };
                    // Along x (corner bit 0), then y (bit 1), then z (bit 2).
                    let x: [[f32; 3]; 4] =
                        std::array::from_fn(|c| lerp(d[2 * c], d[2 * c + 1], fx));
                    let y = [lerp(x[0], x[1], fy), lerp(x[2], x[3], fy)];
                    let moved = lerp(y[0], y[1], fz);
                    for k in 0..3 {
                        p[k] += moved[k];
                    }
                });
        }
    }

    /// Applies the spline exactly to every point (xyz triples, in place).
    pub fn apply_exact(&self, points: &mut [f32]) {
        let kernel = Kernel::new(self);
        points
            .par_chunks_exact_mut(3)
            .with_min_len(256)
            .for_each(|p| {
                let y = kernel.apply(&Vec3::new(p[0] as f64, p[1] as f64, p[2] as f64));
                p.copy_from_slice(&[y.x as f32, y.y as f32, y.z as f32]);
            });
    }
}

/// A spline laid out for evaluation at many points: centres and weights axis by axis, the kernel
/// sum accumulated in `LANES` independent lanes so that it vectorises (eq. 6).
struct Kernel<'a> {
    spline: &'a ThinPlateSpline,
    centre: [Vec<f64>; 3],
    weight: [Vec<f64>; 3],
}

const LANES: usize = 8;

impl<'a> Kernel<'a> {
    fn new(spline: &'a ThinPlateSpline) -> Self {
        let axis = |v: &[[f64; 3]], a: usize| v.iter().map(|x| x[a]).collect::<Vec<f64>>();
        let (c, w) = (&spline.centres, &spline.weights);
        Kernel {
            spline,
            centre: [axis(c, 0), axis(c, 1), axis(c, 2)],
            weight: [axis(w, 0), axis(w, 1), axis(w, 2)],
        }
    }

    /// `F(x)`, equal to [`ThinPlateSpline::apply`] up to the order of the kernel sum.
    fn apply(&self, x: &Vec3) -> Vec3 {
        kernel_sum(self, x)
    }
}

/// [`Kernel::apply`]: the affine part plus the kernel sum, its first `LANES · ⌊m / LANES⌋` terms
/// accumulated lane by lane ([`lane_sums`]), the lanes then added in order, then the rest.
fn kernel_sum(kernel: &Kernel<'_>, x: &Vec3) -> Vec3 {
    let a = &kernel.spline.affine;
    let affine =
        Vec3::from(a[0]) + Vec3::from(a[1]) * x.x + Vec3::from(a[2]) * x.y + Vec3::from(a[3]) * x.z;
    let [cx, cy, cz] = &kernel.centre;
    let [wx, wy, wz] = &kernel.weight;
    let split = cx.len() / LANES * LANES;
    let sum = lane_sums(kernel, x, split);
    let mut bent = Vec3::from_fn(|k, _| sum[k].iter().sum());
    for j in split..cx.len() {
        let (dx, dy, dz) = (x.x - cx[j], x.y - cy[j], x.z - cz[j]);
        let r = phi((dx * dx + dy * dy + dz * dz).sqrt());
        bent += Vec3::new(wx[j], wy[j], wz[j]) * r;
    }
    affine + bent
}

/// The kernel sum's terms of the centres before `split` (a multiple of `LANES`), centre `j` in
/// lane `j mod LANES`, per axis of the weights: with AVX2 where the processor has it (the same
/// operations in the same order, so the same bits; the compiler's own vectorisation of this loop
/// shuffles the lanes and runs at less than half the speed of the square roots).
fn lane_sums(kernel: &Kernel<'_>, x: &Vec3, split: usize) -> [[f64; LANES]; 3] {
    #[cfg(target_arch = "x86_64")]
    if super::avx2() {
        // SAFETY: the processor runs AVX2.
        return unsafe { lane_sums_avx2(kernel, x, split) };
    }
    lane_sums_portable(kernel, x, split)
}

fn lane_sums_portable(kernel: &Kernel<'_>, x: &Vec3, split: usize) -> [[f64; LANES]; 3] {
    let [cx, cy, cz] = &kernel.centre;
    let [wx, wy, wz] = &kernel.weight;
    let mut sum = [[0.0f64; LANES]; 3];
    for start in (0..split).step_by(LANES) {
        let range = start..start + LANES;
        let (cx, cy, cz) = (&cx[range.clone()], &cy[range.clone()], &cz[range.clone()]);
        let (wx, wy, wz) = (&wx[range.clone()], &wy[range.clone()], &wz[range]);
        for l in 0..LANES {
            let (dx, dy, dz) = (x.x - cx[l], x.y - cy[l], x.z - cz[l]);
            let r = phi((dx * dx + dy * dy + dz * dz).sqrt());
            sum[0][l] += wx[l] * r;
            sum[1][l] += wy[l] * r;
            sum[2][l] += wz[l] * r;
        }
    }
    sum
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn lane_sums_avx2(kernel: &Kernel<'_>, x: &Vec3, split: usize) -> [[f64; LANES]; 3] {
    use std::arch::x86_64::*;
    const HALF: usize = LANES / 2;
    let [cx, cy, cz] = &kernel.centre;
    let [wx, wy, wz] = &kernel.weight;
    let n = cx.len();
    assert!(split <= n && [cy, cz, wx, wy, wz].iter().all(|v| v.len() == n));
    let load = |values: &[f64], i: usize| {
        // SAFETY: i + HALF ≤ split ≤ the slice's length (asserted above).
        unsafe { _mm256_loadu_pd(values.as_ptr().add(i)) }
    };
    let (px, py, pz) = (
        _mm256_set1_pd(x.x),
        _mm256_set1_pd(x.y),
        _mm256_set1_pd(x.z),
    );
    let mut sum = [[_mm256_setzero_pd(); 2]; 3];
    for start in (0..split).step_by(LANES) {
        for (h, i) in [start, start + HALF].into_iter().enumerate() {
            let dx = _mm256_sub_pd(px, load(cx, i));
            let dy = _mm256_sub_pd(py, load(cy, i));
            let dz = _mm256_sub_pd(pz, load(cz, i));
            let squared = _mm256_add_pd(
                _mm256_add_pd(_mm256_mul_pd(dx, dx), _mm256_mul_pd(dy, dy)),
                _mm256_mul_pd(dz, dz),
            );
            // φ(r) = r.
            let r = _mm256_sqrt_pd(squared);
            for (k, w) in [wx, wy, wz].into_iter().enumerate() {
                sum[k][h] = _mm256_add_pd(sum[k][h], _mm256_mul_pd(load(w, i), r));
            }
        }
    }
    let mut lanes = [[0.0f64; LANES]; 3];
    for (out, halves) in lanes.iter_mut().zip(sum) {
        let (low, high) = out.split_at_mut(HALF);
        // SAFETY: each half holds HALF = 4 doubles.
        unsafe {
            _mm256_storeu_pd(low.as_mut_ptr(), halves[0]);
            _mm256_storeu_pd(high.as_mut_ptr(), halves[1]);
        }
    }
    lanes
}

/// Solves the reduced fit's system `[G, Pᵀ; P, 0] x = b`, its leading block `G` the nearly
/// positive definite normal matrix: by LDLᵀ without pivoting, which `G` allows and which takes
/// two thirds of the time of the Bunch–Kaufman LBLᵀ, kept when its backward error is as small as
/// a stable solver's; else (a pivot of nothing, or growth) by LBLᵀ.
fn solve_saddle_point(system: &Mat<f64>, rhs: &Mat<f64>) -> Mat<f64> {
    let side = faer::Side::Lower;
    if let Ok(ldlt) = system.ldlt(side) {
        let solution = ldlt.solve(rhs);
        let residual = system * &solution - rhs;
        if residual.norm_l2() <= BACKWARD_ERROR * system.norm_l2() * solution.norm_l2() {
            return solution;
        }
    }
    system.lblt(side).solve(rhs)
}

/// The largest relative backward error `‖A x − b‖ / (‖A‖ ‖x‖)` accepted from the solve without
/// pivoting: a few hundred rounding errors, where a backward stable solve gives about one.
const BACKWARD_ERROR: f64 = 1e-13;

/// Rows of the design matrix made and multiplied at a time in [`ThinPlateSpline::fit_reduced`]:
/// 8.5 MB for 519 columns, and enough rows for the product to run at the speed of a whole one.
const DESIGN_ROWS: usize = 2048;

/// The design matrix `[Φ | P]` of eq. (7) restricted to the centres `c`, followed by the targets
/// `q` of its points (`n × (m + 7)`), into `data`: `Φ_ij = φ(‖p_i − c_j‖)` and the affine basis
/// `[1 x y z]` of every point, built column by column in parallel from the coordinates laid out
/// axis by axis (so that the distance loop vectorises), in column-major order.
fn design_matrix(p: &[Vec3], c: &[Vec3], q: &[Vec3], data: &mut Vec<f64>) {
    let (n, m) = (p.len(), c.len());
    let axis = |points: &[Vec3], a: usize| points.iter().map(|x| x[a]).collect::<Vec<f64>>();
    let (x, y, z) = (axis(p, 0), axis(p, 1), axis(p, 2));
    data.resize(n * (m + 7), 0.0);
    data.par_chunks_mut(n.max(1))
        .enumerate()
        .for_each(|(j, column)| match j.checked_sub(m) {
            None => kernel_column(column, [&x, &y, &z], &c[j]),
            Some(0) => column.fill(1.0),
            Some(a @ 1..=3) => column.copy_from_slice([&x, &y, &z][a - 1]),
            Some(a) => column.copy_from_slice(&axis(q, a - 4)),
        });
}

super::with_avx2! {
    baseline kernel_column_baseline;
    /// `φ(‖p_i − centre‖)` of every point `p_i`, its coordinates `axes`, into `column`.
    fn kernel_column(column: &mut [f64], axes: [&[f64]; 3], centre: &Vec3) -> () {
        let [x, y, z] = axes;
        for (((value, &px), &py), &pz) in column.iter_mut().zip(x).zip(y).zip(z) {
            let (dx, dy, dz) = (px - centre.x, py - centre.y, pz - centre.z);
            *value = phi((dx * dx + dy * dy + dz * dz).sqrt());
        }
    }
}

/// `[1, x, y, z]` component `k`.
fn affine_basis(p: &Vec3, k: usize) -> f64 {
    if k == 0 { 1.0 } else { p[k - 1] }
}

fn centroid(points: &[Vec3]) -> Vec3 {
    points.iter().sum::<Vec3>() / points.len() as f64
}

/// Enough points, and not all on one plane (which leaves the affine part undetermined).
fn check_spread(points: &[Vec3]) -> Result<(), TpsError> {
    if points.len() < MIN_CONTROL_POINTS {
        return Err(TpsError::TooFew(points.len()));
    }
    let mean = centroid(points);
    let covariance = points
        .iter()
        .map(|p| (p - mean) * (p - mean).transpose())
        .sum::<super::Mat3>();
    let spread = covariance.symmetric_eigenvalues();
    if !(spread.min() > 1e-12 * spread.max().max(f64::MIN_POSITIVE)) {
        return Err(TpsError::Coplanar);
    }
    Ok(())
}

/// The nodes `spacing·[i, j, k]` over a cloud's bounding box: `counts` of them along each axis
/// from node `first`, so that every point lies in a cell of the box.
struct Lattice {
    first: [i64; 3],
    counts: [usize; 3],
    spacing: f64,
    /// `1 / spacing`.
    per_spacing: f64,
    /// How many times the spacing asked for grew by a quarter to fit the node budget.
    level: usize,
}

impl Lattice {
    fn covering(points: &[f32], spacing: f64, max_nodes: usize) -> Self {
        let (mut lo, mut hi) = (Vec3::repeat(f64::MAX), Vec3::repeat(f64::MIN));
        for p in points.chunks_exact(3) {
            let p = Vec3::new(p[0] as f64, p[1] as f64, p[2] as f64);
            lo = lo.inf(&p);
            hi = hi.sup(&p);
        }
        if points.is_empty() {
            (lo, hi) = (Vec3::zeros(), Vec3::zeros());
        }
        // Node counts in floating point, so that a box far too fine for the budget cannot
        // overflow them.
        let counts_for = |per_spacing: f64| {
            Vec3::from_fn(|a, _| {
                (hi[a] * per_spacing).floor() - (lo[a] * per_spacing).floor() + 2.0
            })
        };
        let (mut spacing, mut level) = (spacing.max(f64::MIN_POSITIVE), 0);
        while counts_for(1.0 / spacing).product() > max_nodes.max(8) as f64 {
            spacing *= 1.25;
            level += 1;
        }
        let per_spacing = 1.0 / spacing;
        let counts = counts_for(per_spacing);
        Lattice {
            first: std::array::from_fn(|a| (lo[a] * per_spacing).floor() as i64),
            counts: std::array::from_fn(|a| counts[a] as usize),
            spacing,
            per_spacing,
            level,
        }
    }

    fn nodes(&self) -> usize {
        self.counts.iter().product()
    }

    /// The cell holding `p` (its first node, counted from [`Self::first`]) and the position of
    /// `p` in it, each coordinate in [0, 1]: both from `p / spacing` alone, so that a point has
    /// the same fractions in every lattice of one spacing.
    fn locate(&self, p: &[f32]) -> ([usize; 3], [f64; 3]) {
        let mut cell = [0usize; 3];
        let mut fraction = [0f64; 3];
        for a in 0..3 {
            let t = p[a] as f64 * self.per_spacing;
            let node = floor_i64(t);
            // The clamp keeps the cell in the box.
            cell[a] = (node - self.first[a]).clamp(0, self.counts[a] as i64 - 2) as usize;
            fraction[a] = (t - node as f64).clamp(0.0, 1.0);
        }
        (cell, fraction)
    }

    /// Node index of corner `corner` (bit a = +1 along axis a) of the cell at `cell`.
    fn index(&self, cell: [usize; 3], corner: usize) -> usize {
        let [i, j, k] = std::array::from_fn(|a| cell[a] + (corner >> a & 1));
        (k * self.counts[1] + j) * self.counts[0] + i
    }

    /// The offset of each of a cell's eight corners from its first node's index.
    fn corner_offsets(&self) -> [usize; 8] {
        std::array::from_fn(|corner| self.index([0; 3], corner))
    }

    /// Node `index`'s integer coordinates `[i, j, k]`, the same in every lattice of its spacing.
    fn node(&self, index: usize) -> [i64; 3] {
        let local = [
            index % self.counts[0],
            index / self.counts[0] % self.counts[1],
            index / (self.counts[0] * self.counts[1]),
        ];
        std::array::from_fn(|a| self.first[a] + local[a] as i64)
    }

    fn position(&self, node: [i64; 3]) -> Vec3 {
        Vec3::new(node[0] as f64, node[1] as f64, node[2] as f64) * self.spacing
    }
}

#[cfg(test)]
mod tests {
    use super::super::testing::*;
    use super::*;

    fn cloud(seed: u64, n: usize) -> Vec<Vec3> {
        let mut rng = rng(seed);
        (0..n).map(|_| random_vector(&mut rng, 3.0)).collect()
    }

    fn smooth_warp(p: &Vec3) -> Vec3 {
        p + Vec3::new(
            0.1 * (0.5 * p.y).sin(),
            0.05 * p.x * p.z / 10.0,
            0.08 * (0.3 * p.x).cos(),
        )
    }

    #[test]
    fn identity_when_targets_equal_sources() {
        let sources = cloud(40, 60);
        let spline = ThinPlateSpline::fit_exact(&sources, &sources, 1e-3).unwrap();
        for p in cloud(41, 50) {
            assert!((spline.apply(&p) - p).norm() < 1e-9);
        }
        assert!(
            spline
                .weights
                .iter()
                .all(|w| w.iter().all(|v| v.abs() < 1e-9))
        );
    }

    #[test]
    fn interpolates_control_points_without_smoothing() {
        let sources = cloud(42, 80);
        let targets: Vec<Vec3> = sources.iter().map(smooth_warp).collect();
        let spline = ThinPlateSpline::fit_exact(&sources, &targets, 0.0).unwrap();
        for (s, t) in sources.iter().zip(&targets) {
            assert!((spline.apply(s) - t).norm() < 1e-6);
        }
        let reduced = ThinPlateSpline::fit_reduced(&sources, &targets, &sources, 0.0).unwrap();
        for (s, t) in sources.iter().zip(&targets) {
            assert!(
                (reduced.apply(s) - t).norm() < 1e-6,
                "the reduced fit with every centre interpolates too"
            );
        }
    }

    #[test]
    fn reproduces_an_affine_map_exactly() {
        let mut rng = rng(43);
        let linear = random_rotation(&mut rng) * 1.7
            + super::super::Mat3::from_fn(|i, j| 0.1 * (i as f64 - j as f64));
        let offset = random_vector(&mut rng, 5.0);
        let sources = cloud(44, 40);
        let targets: Vec<Vec3> = sources.iter().map(|p| linear * p + offset).collect();
        for spline in [
            ThinPlateSpline::fit_exact(&sources, &targets, 1e-3).unwrap(),
            ThinPlateSpline::fit_reduced(&sources, &targets, &sources[..10], 1e-3).unwrap(),
        ] {
            for p in cloud(45, 30) {
                assert!((spline.apply(&p) - (linear * p + offset)).norm() < 1e-8);
            }
        }
    }

    #[test]
    fn saddle_point_systems_are_solved_with_and_without_pivoting() {
        // A positive definite block bordered by a constraint, as the reduced fit's: no pivoting
        // needed. Then one whose first pivot is zero, which LDLᵀ refuses, and one whose first
        // pivot is tiny, which LDLᵀ takes with a growth that its backward error shows.
        let bordered = [[4.0, 1.0, 1.0], [1.0, 3.0, 2.0], [1.0, 2.0, 0.0]];
        let zero_pivot = [[0.0, 1.0, 2.0], [1.0, 0.0, 1.0], [2.0, 1.0, 5.0]];
        let tiny_pivot = [[1e-12, 1.0, 2.0], [1.0, 0.0, 1.0], [2.0, 1.0, 5.0]];
        for a in [bordered, zero_pivot, tiny_pivot] {
            let system = Mat::<f64>::from_fn(3, 3, |i, j| a[i][j]);
            let rhs = Mat::<f64>::from_fn(3, 2, |i, k| (i + 2 * k) as f64 - 1.5);
            let solution = solve_saddle_point(&system, &rhs);
            let residual = &system * &solution - &rhs;
            assert!(residual.norm_max() < 1e-12, "{a:?}: residual {residual:?}");
        }
    }

    #[test]
    fn reduced_fit_converges_to_the_exact_one_as_centres_are_added() {
        let sources = cloud(46, 400);
        let targets: Vec<Vec3> = sources.iter().map(smooth_warp).collect();
        let exact = ThinPlateSpline::fit_exact(&sources, &targets, 1e-3).unwrap();
        let rms = |f: &dyn Fn(&Vec3) -> f64| {
            (sources.iter().map(|p| f(p).powi(2)).sum::<f64>() / sources.len() as f64).sqrt()
        };
        let displacement = rms(&|p| (smooth_warp(p) - p).norm());
        let deviation = |m: usize| {
            let reduced =
                ThinPlateSpline::fit_reduced(&sources, &targets, &sources[..m], 1e-3).unwrap();
            rms(&|p| (exact.apply(p) - reduced.apply(p)).norm())
        };
        let (few, more, all) = (deviation(60), deviation(200), deviation(400));
        assert!(few > more && more > all, "{few} {more} {all}");
        assert!(
            more < 0.15 * displacement,
            "200 of 400 centres deviate by {more} (RMS displacement {displacement})"
        );
        assert!(all < 1e-3 * displacement, "every centre: {all}");
    }

    /// The bending energy `−tr(Wᵀ K W)` of a fit's weights at its centres.
    fn bending(spline: &ThinPlateSpline) -> f64 {
        let c = &spline.centres;
        let mut energy = 0.0;
        for (i, wi) in spline.weights.iter().enumerate() {
            for (j, wj) in spline.weights.iter().enumerate() {
                let r = phi((Vec3::from(c[i]) - Vec3::from(c[j])).norm());
                energy -= r * (wi[0] * wj[0] + wi[1] * wj[1] + wi[2] * wj[2]);
            }
        }
        energy
    }

    #[test]
    fn smoothing_trades_bending_for_residual_and_tends_to_the_affine_fit() {
        let sources = cloud(49, 300);
        let targets: Vec<Vec3> = sources.iter().map(smooth_warp).collect();
        let residual = |spline: &ThinPlateSpline| -> f64 {
            sources
                .iter()
                .zip(&targets)
                .map(|(s, t)| (spline.apply(s) - t).norm_squared())
                .sum()
        };
        // The affine least-squares fit, from its own normal equations.
        let basis = |p: &Vec3| nalgebra::Vector4::new(1.0, p.x, p.y, p.z);
        let gram: nalgebra::Matrix4<f64> = sources
            .iter()
            .map(|p| basis(p) * basis(p).transpose())
            .sum();
        let affine: Vec<nalgebra::Vector4<f64>> = (0..3)
            .map(|k| {
                let b: nalgebra::Vector4<f64> = sources
                    .iter()
                    .zip(&targets)
                    .map(|(p, t)| basis(p) * t[k])
                    .sum();
                gram.lu().solve(&b).unwrap()
            })
            .collect();
        let affine_residual: f64 = sources
            .iter()
            .zip(&targets)
            .map(|(p, t)| (Vec3::from_fn(|k, _| affine[k].dot(&basis(p))) - t).norm_squared())
            .sum();
        let centres = sources[..60].to_vec();
        for fit in [
            &(|l| ThinPlateSpline::fit_exact(&sources, &targets, l).unwrap())
                as &dyn Fn(f64) -> ThinPlateSpline,
            &|l| ThinPlateSpline::fit_reduced(&sources, &targets, &centres, l).unwrap(),
        ] {
            let fits: Vec<ThinPlateSpline> = [1e-3, 1e-1, 1e1, 1e3, 1e5, 1e8]
                .into_iter()
                .map(fit)
                .collect();
            for pair in fits.windows(2) {
                let (a, b) = (&pair[0], &pair[1]);
                assert!(bending(a) >= -1e-9 && bending(b) >= -1e-9);
                assert!(
                    bending(b) <= bending(a) * (1.0 + 1e-9) + 1e-12,
                    "{} → {}",
                    bending(a),
                    bending(b)
                );
                assert!(
                    residual(b) >= residual(a) * (1.0 - 1e-9),
                    "{} → {}",
                    residual(a),
                    residual(b)
                );
            }
            let stiff = fits.last().unwrap();
            assert!(
                (residual(stiff) - affine_residual).abs() < 1e-3 * affine_residual,
                "{} against the affine fit's {affine_residual}",
                residual(stiff)
            );
        }
    }

    #[test]
    fn lattice_application_is_close_to_exact_and_exact_for_affine_parts() {
        let sources = cloud(48, 100);
        let targets: Vec<Vec3> = sources.iter().map(smooth_warp).collect();
        let spline = ThinPlateSpline::fit_exact(&sources, &targets, 1e-3).unwrap();
        let points: Vec<f32> = cloud(49, 2000)
            .iter()
            .flat_map(|p| [p.x as f32, p.y as f32, p.z as f32])
            .collect();
        let (mut on_lattice, mut exact) = (points.clone(), points.clone());
        spline.apply_on_lattice(&mut [&mut on_lattice], 0.1, 1 << 22);
        spline.apply_exact(&mut exact);
        let worst = on_lattice
            .iter()
            .zip(&exact)
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        assert!(worst < 2e-3, "lattice error {worst}");
        let mut shifted = points.clone();
        let affine = ThinPlateSpline {
            affine: [
                [1.0, 2.0, 3.0],
                [1.0, 0.0, 0.0],
                [0.0, 2.0, 0.0],
                [0.0, 0.0, 1.0],
            ],
            ..ThinPlateSpline::identity()
        };
        affine.apply_on_lattice(&mut [&mut shifted], 0.7, 1 << 20);
        for (p, q) in points.chunks_exact(3).zip(shifted.chunks_exact(3)) {
            assert!(
                (q[0] - p[0] - 1.0).abs() < 1e-4
                    && (q[1] - 2.0 * p[1] - 2.0).abs() < 1e-4
                    && (q[2] - p[2] - 3.0).abs() < 1e-4
            );
        }
    }

    #[test]
    fn a_cloud_moves_on_the_lattice_as_it_would_alone() {
        let sources = cloud(51, 100);
        let targets: Vec<Vec3> = sources.iter().map(smooth_warp).collect();
        let spline = ThinPlateSpline::fit_exact(&sources, &targets, 1e-3).unwrap();
        let flat = |seed, n, offset: f64| -> Vec<f32> {
            cloud(seed, n)
                .iter()
                .flat_map(|p| [(p.x + offset) as f32, p.y as f32, p.z as f32])
                .collect()
        };
        // Overlapping clouds, and one so large for the budget that its lattice is coarser.
        let (a, b, wide) = (flat(52, 500, 0.0), flat(53, 500, 0.3), flat(54, 50, 0.0));
        let mut wide = wide;
        wide.extend([40.0, 40.0, 40.0]);
        let budget = 1 << 16;
        let alone: Vec<Vec<f32>> = [&a, &b, &wide]
            .iter()
            .map(|points| {
                let mut points = points.to_vec();
                spline.apply_on_lattice(&mut [&mut points], 0.1, budget);
                points
            })
            .collect();
        let (mut a, mut b, mut wide) = (a, b, wide);
        spline.apply_on_lattice(&mut [&mut a, &mut b, &mut wide], 0.1, budget);
        assert_eq!([a, b, wide].to_vec(), alone);
        assert!(Lattice::covering(&alone[2], 0.1, budget).level > 0);
    }

    /// The kernel sum of every build: the vectorised one equals the plain sum up to its order, and
    /// its AVX2 build gives the baseline build's bits, as do the design matrix's columns.
    #[test]
    fn the_vectorised_kernel_sum_equals_the_plain_one_in_every_build() {
        let sources = cloud(50, 203);
        let targets: Vec<Vec3> = sources.iter().map(smooth_warp).collect();
        let spline = ThinPlateSpline::fit_exact(&sources, &targets, 1e-3).unwrap();
        let kernel = Kernel::new(&spline);
        for p in cloud(51, 100) {
            assert!((kernel.apply(&p) - spline.apply(&p)).norm() < 1e-10);
            let split = spline.centres.len() / LANES * LANES;
            assert_eq!(
                lane_sums(&kernel, &p, split),
                lane_sums_portable(&kernel, &p, split)
            );
        }
        let axis = |a: usize| sources.iter().map(|p| p[a]).collect::<Vec<f64>>();
        let (x, y, z) = (axis(0), axis(1), axis(2));
        let (mut baseline, mut built) = (vec![0.0; x.len()], vec![0.0; x.len()]);
        kernel_column(&mut built, [&x, &y, &z], &sources[7]);
        kernel_column_baseline(&mut baseline, [&x, &y, &z], &sources[7]);
        assert_eq!(built, baseline);
    }

    #[test]
    fn degenerate_control_points_are_refused() {
        let flat: Vec<Vec3> = (0..20)
            .map(|i| Vec3::new(i as f64, (i * i) as f64 % 7.0, 0.0))
            .collect();
        assert_eq!(
            ThinPlateSpline::fit_exact(&flat, &flat, 1e-3),
            Err(TpsError::Coplanar)
        );
        assert_eq!(
            ThinPlateSpline::fit_exact(&flat[..3], &flat[..3], 1e-3),
            Err(TpsError::TooFew(3))
        );
    }
}
