//! Rotations: projection onto SO(3), the chordal L2 mean (paper §3.2, supplementary rig
//! averaging) and the geodesic angle.

use super::Mat3;

/// The rotation nearest to `m` in the Frobenius norm: `U · diag(1, 1, det(U Vᵀ)) · Vᵀ` from the SVD
/// `m = U Σ Vᵀ`, the determinant fix making the result a proper rotation.
pub fn project_to_so3(m: &Mat3) -> Mat3 {
    let svd = m.svd(true, true);
    let (u, v_t) = (svd.u.expect("requested U"), svd.v_t.expect("requested Vᵀ"));
    let d = (u * v_t).determinant().signum();
    u * Mat3::from_diagonal(&nalgebra::Vector3::new(1.0, 1.0, d)) * v_t
}

/// Chordal L2 mean `argmin_R Σ ‖R − R_i‖²_F`, which is the projection of the sum onto SO(3).
/// `None` for no rotations.
pub fn chordal_mean(rotations: &[Mat3]) -> Option<Mat3> {
    if rotations.is_empty() {
        return None;
    }
    Some(project_to_so3(&rotations.iter().sum()))
}

/// Whether `r` is a rotation: `RᵀR = I` and `det R = 1`, each entry within `tolerance`.
pub fn is_rotation(r: &Mat3, tolerance: f64) -> bool {
    let orthonormal = (r.transpose() * r - Mat3::identity()).abs().max() <= tolerance;
    orthonormal && (r.determinant() - 1.0).abs() <= tolerance
}

/// The geodesic angle of a rotation, in degrees.
pub fn rotation_angle_deg(r: &Mat3) -> f64 {
    ((r.trace() - 1.0) / 2.0)
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees()
}

#[cfg(test)]
mod tests {
    use super::super::testing::*;
    use super::*;
    use nalgebra::{Rotation3, Vector3};

    #[test]
    fn mean_of_identical_rotations_is_that_rotation() {
        let mut rng = rng(10);
        for _ in 0..20 {
            let r = random_rotation(&mut rng);
            let mean = chordal_mean(&[r, r, r, r]).unwrap();
            assert!((mean - r).abs().max() < 1e-12);
        }
    }

    #[test]
    fn mean_of_symmetric_perturbations_is_the_centre() {
        let mut rng = rng(11);
        for _ in 0..20 {
            let centre = random_rotation(&mut rng);
            let mut rotations = Vec::new();
            for _ in 0..3 {
                let axis = nalgebra::Unit::new_normalize(random_vector(&mut rng, 1.0));
                let angle = 0.05;
                for sign in [1.0, -1.0] {
                    rotations.push(
                        centre * Rotation3::from_axis_angle(&axis, sign * angle).into_inner(),
                    );
                }
            }
            let mean = chordal_mean(&rotations).unwrap();
            assert!(rotation_angle_deg(&(mean.transpose() * centre)) < 1e-9);
        }
    }

    #[test]
    fn projection_fixes_reflections_and_noise() {
        let mut rng = rng(12);
        let r = random_rotation(&mut rng);
        let noisy = r + 1e-3 * Mat3::from_fn(|i, j| ((i * 3 + j) as f64).sin());
        let projected = project_to_so3(&noisy);
        assert!(is_rotation(&projected, 1e-12));
        assert!(rotation_angle_deg(&(projected.transpose() * r)) < 0.2);
        let reflection = Mat3::from_diagonal(&Vector3::new(1.0, 1.0, -1.0));
        assert!(is_rotation(&project_to_so3(&reflection), 1e-12));
        assert!(!is_rotation(&reflection, 1e-6));
        assert!(!is_rotation(&(1.01 * r), 1e-6));
    }

    #[test]
    fn angle_of_axis_rotation() {
        let r = Rotation3::from_axis_angle(&Vector3::z_axis(), 30f64.to_radians()).into_inner();
        assert!((rotation_angle_deg(&r) - 30.0).abs() < 1e-10);
        assert_eq!(chordal_mean(&[]), None);
    }
}
