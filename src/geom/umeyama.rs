//! Umeyama's closed-form least-squares alignment (Umeyama 1991): the similarity (or, without
//! scale, the rigid transform) minimising `Σ w_i ‖dst_i − (s R src_i + t)‖²`; and the alignment of
//! one trajectory's camera poses to another's built on it, which also settles the rotation about a
//! straight path that the centres leave free.

use super::{Mat3, Rigid3, Sim3, Vec3};

/// Unweighted [`umeyama_weighted`].
pub fn umeyama(src: &[Vec3], dst: &[Vec3], with_scale: bool) -> Option<Sim3> {
    umeyama_weighted(src, dst, &vec![1.0; src.len()], with_scale)
}

/// The transform `T_dst_from_src` with `dst ≈ s·R·src + t`, `s = 1` unless `with_scale`.
/// `None` when there are fewer than 3 pairs, the lengths differ, the weights sum to zero or the
/// source points coincide.
pub fn umeyama_weighted(
    src: &[Vec3],
    dst: &[Vec3],
    weights: &[f64],
    with_scale: bool,
) -> Option<Sim3> {
    if src.len() < 3 || src.len() != dst.len() || src.len() != weights.len() {
        return None;
    }
    let total: f64 = weights.iter().sum();
    if !(total > 0.0) {
        return None;
    }
    let weighted_mean = |points: &[Vec3]| {
        points
            .iter()
            .zip(weights)
            .map(|(p, w)| *w * p)
            .sum::<Vec3>()
            / total
    };
    let (mean_src, mean_dst) = (weighted_mean(src), weighted_mean(dst));
    let mut covariance = Mat3::zeros();
    let mut variance_src = 0.0;
    for ((s, d), w) in src.iter().zip(dst).zip(weights) {
        let (s, d) = (s - mean_src, d - mean_dst);
        covariance += *w * d * s.transpose();
        variance_src += *w * s.norm_squared();
    }
    covariance /= total;
    variance_src /= total;
    if !(variance_src > 0.0) {
        return None;
    }
    let svd = covariance.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let mut signs = Vec3::new(1.0, 1.0, 1.0);
    if u.determinant() * v_t.determinant() < 0.0 {
        signs.z = -1.0;
    }
    let rotation = u * Mat3::from_diagonal(&signs) * v_t;
    let scale = if with_scale {
        svd.singular_values.dot(&signs) / variance_src
    } else {
        1.0
    };
    let translation = mean_dst - scale * (rotation * mean_src);
    Some(Sim3 {
        scale,
        rotation,
        translation,
    })
}

/// Ratio of the second to the first singular value of the centres' cross-covariance below which
/// they count as collinear (a lateral spread of about 0.1% of the path's length).
pub const COLLINEAR_RATIO: f64 = 1e-6;

/// An alignment of one trajectory's camera poses to another's.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseAlignment {
    /// Maps the source trajectory's world into the destination's.
    pub T_dst_from_src: Sim3,
    /// The centres lie on a line, which leaves Umeyama's rotation about it free; it was then
    /// taken from the camera orientations instead (see [`align_poses`]).
    pub collinear: bool,
}

/// The alignment of the paired camera poses `src` (`T_src_world_from_camera`) to `dst`
/// (`T_dst_world_from_camera`) by Umeyama on the camera centres, with scale if `with_scale`;
/// `None` when it is undetermined (fewer than 3 pairs, or centres that all coincide). Centres on a
/// straight line (a straight drive) fix every degree of freedom but the rotation about that line;
/// then the rotation about it is the one that best aligns the camera orientations (least squares
/// in the chordal metric), so that a map carried by the alignment is not spun around the road.
/// `talo eval` and `talo export --metric-from-gt` both align with this.
pub fn align_poses(src: &[Rigid3], dst: &[Rigid3], with_scale: bool) -> Option<PoseAlignment> {
    if src.len() != dst.len() {
        return None;
    }
    let centres = |poses: &[Rigid3]| poses.iter().map(|p| p.translation).collect::<Vec<_>>();
    let (src_centres, dst_centres) = (centres(src), centres(dst));
    let found = umeyama(&src_centres, &dst_centres, with_scale)?;
    let n = src_centres.len() as f64;
    let mean_src = src_centres.iter().sum::<Vec3>() / n;
    let mean_dst = dst_centres.iter().sum::<Vec3>() / n;
    let covariance: Mat3 = src_centres
        .iter()
        .zip(&dst_centres)
        .map(|(s, d)| (d - mean_dst) * (s - mean_src).transpose())
        .sum();
    let svd = covariance.svd(true, false);
    let mut order = [0, 1, 2];
    order.sort_by(|&a, &b| svd.singular_values[b].total_cmp(&svd.singular_values[a]));
    let (first, second) = (svd.singular_values[order[0]], svd.singular_values[order[1]]);
    let Some(u) = svd.u.filter(|_| second <= COLLINEAR_RATIO * first) else {
        return Some(PoseAlignment {
            T_dst_from_src: found,
            collinear: false,
        });
    };
    // Rotations Rot(a, θ)·R₀ about the destination's line direction a all fit the centres
    // equally; θ maximises tr(Rot(a, θ)·B), B = Σ R₀·R_src_i·R_dst_iᵀ (Rodrigues' formula, closed
    // form).
    let axis: Vec3 = u.column(order[0]).into();
    let b: Mat3 = src
        .iter()
        .zip(dst)
        .map(|(s, d)| found.rotation * s.rotation * d.rotation.transpose())
        .sum();
    let along = axis.dot(&(b * axis));
    let theta = (axis.cross_matrix() * b).trace().atan2(b.trace() - along);
    let spin = nalgebra::Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), theta);
    let rotation = spin.into_inner() * found.rotation;
    Some(PoseAlignment {
        T_dst_from_src: Sim3 {
            scale: found.scale,
            rotation,
            translation: mean_dst - found.scale * (rotation * mean_src),
        },
        collinear: true,
    })
}

#[cfg(test)]
mod tests {
    use super::super::testing::*;
    use super::super::{is_rotation, rotation_angle_deg};
    use super::*;

    #[test]
    fn recovers_a_known_similarity_from_noiseless_points() {
        let mut rng = rng(30);
        for trial in 0..50 {
            let truth = Sim3 {
                scale: 0.2 + trial as f64 * 0.1,
                rotation: random_rotation(&mut rng),
                translation: random_vector(&mut rng, 20.0),
            };
            let src: Vec<Vec3> = (0..40).map(|_| random_vector(&mut rng, 5.0)).collect();
            let dst: Vec<Vec3> = src.iter().map(|p| truth.transform_point(p)).collect();
            let found = umeyama(&src, &dst, true).unwrap();
            assert!((found.scale - truth.scale).abs() < 1e-9);
            assert!((found.rotation - truth.rotation).abs().max() < 1e-9);
            assert!((found.translation - truth.translation).norm() < 1e-9);
        }
    }

    #[test]
    fn without_scale_recovers_a_rigid_transform() {
        let mut rng = rng(31);
        let truth = Sim3 {
            scale: 1.0,
            rotation: random_rotation(&mut rng),
            translation: random_vector(&mut rng, 3.0),
        };
        let src: Vec<Vec3> = (0..10).map(|_| random_vector(&mut rng, 2.0)).collect();
        let dst: Vec<Vec3> = src.iter().map(|p| truth.transform_point(p)).collect();
        let found = umeyama(&src, &dst, false).unwrap();
        assert_eq!(found.scale, 1.0);
        assert!(is_rotation(&found.rotation, 1e-12));
        assert!((found.translation - truth.translation).norm() < 1e-9);
    }

    #[test]
    fn weights_ignore_a_zero_weight_outlier() {
        let mut rng = rng(32);
        let truth = Sim3 {
            scale: 2.0,
            rotation: random_rotation(&mut rng),
            translation: random_vector(&mut rng, 1.0),
        };
        let src: Vec<Vec3> = (0..12).map(|_| random_vector(&mut rng, 2.0)).collect();
        let mut dst: Vec<Vec3> = src.iter().map(|p| truth.transform_point(p)).collect();
        dst[0] += Vec3::new(100.0, 0.0, 0.0);
        let mut weights = vec![1.0; src.len()];
        weights[0] = 0.0;
        let found = umeyama_weighted(&src, &dst, &weights, true).unwrap();
        assert!(rotation_angle_deg(&(found.rotation.transpose() * truth.rotation)) < 1e-7);
        assert!((found.scale - 2.0).abs() < 1e-9);
    }

    #[test]
    fn degenerate_inputs_give_none() {
        let p = Vec3::new(1.0, 2.0, 3.0);
        assert!(umeyama(&[p, p, p], &[p, p, p], true).is_none());
        assert!(umeyama(&[p, p], &[p, p], true).is_none());
    }
}
