//! Projective maps of P³ (SL(4), as VGGT-SLAM aligns windows): homogeneous application, the
//! determinant normalisation, and the decomposition of a projected camera `P = K·[R | t]` back into
//! intrinsics and a rigid pose (RQ decomposition of the left 3×3 block).

use nalgebra::{Matrix3x4, Vector4};

use super::{Mat3, Mat4, Rigid3, Vec3};

/// `H·[x; 1]` dehomogenised; `None` when the homogeneous coordinate is (nearly) zero.
pub fn apply_projective(H: &Mat4, x: &Vec3) -> Option<Vec3> {
    let y = H * Vector4::new(x.x, x.y, x.z, 1.0);
    (y.w.abs() > 1e-12 * y.xyz().norm().max(1.0)).then(|| y.xyz() / y.w)
}

/// `H` scaled so that `|det H| = 1`; `None` if singular.
pub fn normalise_determinant(H: &Mat4) -> Option<Mat4> {
    let det = H.determinant();
    if !det.is_finite() || det.abs() < 1e-300 {
        return None;
    }
    // det(c·H) = c⁴ det H: the sign of a 4×4's determinant cannot be changed by scaling, so an
    // orientation-reversing map keeps det = −1.
    Some(H / det.abs().powf(0.25))
}

/// Splits a 3×4 projection `P = K·[R | t]` into upper-triangular `K` (positive diagonal, `K₂₂ = 1`)
/// and the camera-from-world rigid transform `[R | t]`; `None` if the left block is singular.
pub fn decompose_projection(P: &Matrix3x4<f64>) -> Option<(Mat3, Rigid3)> {
    let M: Mat3 = P.fixed_view::<3, 3>(0, 0).into();
    if M.determinant().abs() < 1e-300 {
        return None;
    }
    // Orient P so that det M > 0 (a projection is defined up to scale, sign included).
    let sign = M.determinant().signum();
    let (M, p4) = (M * sign, P.column(3) * sign);
    let (K, R) = rq(&M);
    let scale = K[(2, 2)];
    let K = K / scale;
    let t = K.try_inverse()? * p4 / scale;
    Some((K, Rigid3::new(R, t)))
}

/// RQ decomposition `M = K·R` with K upper triangular with a positive diagonal and R a rotation
/// (det M > 0), from the QR decomposition of the flipped transpose.
fn rq(M: &Mat3) -> (Mat3, Mat3) {
    let flip = Mat3::new(0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0);
    let qr = (flip * M).transpose().qr();
    let (q, r) = (qr.q(), qr.r());
    let mut K = flip * r.transpose() * flip;
    let mut R = flip * q.transpose();
    for i in 0..3 {
        if K[(i, i)] < 0.0 {
            let d = Mat3::from_diagonal(&Vec3::from_fn(|j, _| if j == i { -1.0 } else { 1.0 }));
            K *= d;
            R = d * R;
        }
    }
    (K, R)
}

#[cfg(test)]
mod tests {
    use super::super::testing::*;
    use super::*;

    #[test]
    fn decomposition_recovers_intrinsics_and_pose() {
        let mut rng = rng(60);
        for _ in 0..20 {
            let K = Mat3::new(500.0, 0.3, 320.0, 0.0, 480.0, 240.0, 0.0, 0.0, 1.0);
            let T = Rigid3::new(random_rotation(&mut rng), random_vector(&mut rng, 5.0));
            let mut P = Matrix3x4::zeros();
            P.fixed_view_mut::<3, 3>(0, 0).copy_from(&(K * T.rotation));
            P.set_column(3, &(K * T.translation));
            for scale in [1.0, -2.5] {
                let (K_found, T_found) = decompose_projection(&(P * scale)).unwrap();
                assert!((K_found - K).abs().max() < 1e-6, "{K_found}");
                assert!((T_found.to_matrix() - T.to_matrix()).abs().max() < 1e-9);
            }
        }
    }

    #[test]
    fn projective_application_and_normalisation() {
        let H = Mat4::new(
            2.0, 0.0, 0.0, 1.0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.0, 2.0,
        );
        assert_eq!(
            apply_projective(&H, &Vec3::new(1.0, 2.0, 3.0)),
            Some(Vec3::new(1.5, 2.0, 3.0))
        );
        let N = normalise_determinant(&H).unwrap();
        assert!((N.determinant() - 1.0).abs() < 1e-12);
        assert_eq!(
            apply_projective(&N, &Vec3::new(1.0, 2.0, 3.0)),
            Some(Vec3::new(1.5, 2.0, 3.0)),
            "the same map"
        );
        let at_infinity = Mat4::new(
            1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0, -1.0,
        );
        assert_eq!(
            apply_projective(&at_infinity, &Vec3::new(1.0, 0.0, 0.0)),
            None
        );
    }
}
