//! Umeyama's closed-form least-squares alignment (Umeyama 1991): the similarity (or, without
//! scale, the rigid transform) minimising `Σ w_i ‖dst_i − (s R src_i + t)‖²`.

use super::{Mat3, Sim3, Vec3};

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
