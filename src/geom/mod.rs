//! Geometry: rigid and similarity transforms named by their frames, quaternion conversions,
//! chordal L2 rotation averaging, Umeyama alignment, voxel-grid indexing and kd-tree
//! nearest-neighbour queries. Depends on nothing else of talo's.

mod kdtree;
mod projective;
mod quaternion;
mod rotation;
mod tps;
mod transform;
mod umeyama;
mod voxel;

pub use kdtree::{KdTree, Neighbour};
pub use projective::{apply_projective, decompose_projection, normalise_determinant};
pub use quaternion::{
    quat_wxyz_from_rotation, quat_xyzw_from_rotation, rotation_from_quat_wxyz,
    rotation_from_quat_xyzw,
};
pub use rotation::{chordal_mean, is_rotation, project_to_so3, rotation_angle_deg};
pub use tps::{MIN_CONTROL_POINTS, ThinPlateSpline, TpsError};
pub use transform::{Rigid3, Sim3};
pub use umeyama::{COLLINEAR_RATIO, PoseAlignment, align_poses, umeyama, umeyama_weighted};
pub use voxel::{CellHasher, CellMap, CellSet, VoxelGrid, floor_i64};

pub type Vec3 = nalgebra::Vector3<f64>;
pub type Mat3 = nalgebra::Matrix3<f64>;
pub type Mat4 = nalgebra::Matrix4<f64>;
/// A 4×4 matrix as it is stored in files: row-major, `rows[r][c]`.
pub type Rows4 = [[f64; 4]; 4];

/// Whether the processor runs AVX2 (four doubles an instruction, against SSE2's two), for the few
/// hot loops compiled a second time for it: a release build targets baseline x86-64, so that it
/// runs on every x86-64 machine. The two builds of a loop give the same bits (no operation is
/// fused or reordered).
#[cfg(target_arch = "x86_64")]
pub fn avx2() -> bool {
    std::arch::is_x86_feature_detected!("avx2")
}

/// Defines `fn name(args) -> output { body }` compiled twice, for baseline x86-64 and for AVX2,
/// the second called where the processor runs it ([`avx2`]); the body is also the function
/// `baseline`, as a release build compiles it, for the tests that compare the two.
macro_rules! with_avx2 {
    (
        baseline $baseline:ident;
        $(#[$doc:meta])*
        fn $name:ident($($arg:ident: $type:ty),* $(,)?) -> $output:ty $body:block
    ) => {
        #[inline(always)]
        fn $baseline($($arg: $type),*) -> $output $body

        $(#[$doc])*
        fn $name($($arg: $type),*) -> $output {
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx2")]
            fn avx2($($arg: $type),*) -> $output {
                $baseline($($arg),*)
            }
            #[cfg(target_arch = "x86_64")]
            if $crate::geom::avx2() {
                // SAFETY: the processor runs AVX2, which `avx2` is compiled for.
                return unsafe { avx2($($arg),*) };
            }
            $baseline($($arg),*)
        }
    };
}
pub(crate) use with_avx2;

#[cfg(test)]
pub(crate) mod testing {
    //! Seeded random rotations and points for the property tests.
    use super::{Mat3, Vec3, rotation_from_quat_wxyz};
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::StandardNormal;

    pub fn rng(seed: u64) -> ChaCha8Rng {
        ChaCha8Rng::seed_from_u64(seed)
    }

    /// A uniformly distributed rotation (normalised Gaussian quaternion).
    pub fn random_rotation(rng: &mut ChaCha8Rng) -> Mat3 {
        let q: [f64; 4] = std::array::from_fn(|_| rng.sample(StandardNormal));
        rotation_from_quat_wxyz(q)
    }

    pub fn random_vector(rng: &mut ChaCha8Rng, scale: f64) -> Vec3 {
        Vec3::from_fn(|_, _| scale * rng.sample::<f64, _>(StandardNormal))
    }
}
