//! Quaternion conversions. Every function states its component order in its name: `wxyz`
//! (Hamilton, scalar first; nuScenes) or `xyzw` (scalar last; TUM, ROS, Foxglove). Returned
//! quaternions are unit and have `w ≥ 0`.

use nalgebra::{Quaternion, Rotation3, UnitQuaternion};

use super::Mat3;

/// The rotation of a quaternion `[w, x, y, z]`, normalised first.
pub fn rotation_from_quat_wxyz(q: [f64; 4]) -> Mat3 {
    let [w, x, y, z] = q;
    UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z))
        .to_rotation_matrix()
        .into_inner()
}

/// The rotation of a quaternion `[x, y, z, w]`, normalised first.
pub fn rotation_from_quat_xyzw(q: [f64; 4]) -> Mat3 {
    let [x, y, z, w] = q;
    rotation_from_quat_wxyz([w, x, y, z])
}

/// The unit quaternion `[w, x, y, z]` (w ≥ 0) of a rotation matrix.
pub fn quat_wxyz_from_rotation(r: &Mat3) -> [f64; 4] {
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*r));
    let sign = if q.w < 0.0 { -1.0 } else { 1.0 };
    [sign * q.w, sign * q.i, sign * q.j, sign * q.k]
}

/// The unit quaternion `[x, y, z, w]` (w ≥ 0) of a rotation matrix.
pub fn quat_xyzw_from_rotation(r: &Mat3) -> [f64; 4] {
    let [w, x, y, z] = quat_wxyz_from_rotation(r);
    [x, y, z, w]
}

#[cfg(test)]
mod tests {
    use super::super::testing::*;
    use super::*;

    #[test]
    fn matrix_quaternion_round_trips() {
        let mut rng = rng(20);
        for _ in 0..100 {
            let r = random_rotation(&mut rng);
            assert!(
                (rotation_from_quat_wxyz(quat_wxyz_from_rotation(&r)) - r)
                    .abs()
                    .max()
                    < 1e-12
            );
            assert!(
                (rotation_from_quat_xyzw(quat_xyzw_from_rotation(&r)) - r)
                    .abs()
                    .max()
                    < 1e-12
            );
            let q = quat_wxyz_from_rotation(&r);
            assert!(q[0] >= 0.0);
            let back = quat_wxyz_from_rotation(&rotation_from_quat_wxyz(q));
            assert!(q.iter().zip(back).all(|(a, b)| (a - b).abs() < 1e-12));
        }
    }

    #[test]
    fn component_order_is_as_named() {
        // A 90° turn about z: w = cos 45°, z = sin 45°.
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let r = rotation_from_quat_wxyz([h, 0.0, 0.0, h]);
        assert!((r * nalgebra::Vector3::x() - nalgebra::Vector3::y()).norm() < 1e-12);
        assert_eq!(rotation_from_quat_xyzw([0.0, 0.0, h, h]), r);
        let q = quat_xyzw_from_rotation(&r);
        assert!((q[2] - h).abs() < 1e-12 && (q[3] - h).abs() < 1e-12);
    }

    #[test]
    fn nuscenes_cam_front_is_the_opencv_axes_permutation() {
        // DESIGN.md §9: the CAM_FRONT rotation (w x y z) maps OpenCV camera axes to the ego axes.
        let r = rotation_from_quat_wxyz([
            0.4998015430569128,
            -0.5030316162024876,
            0.4997798114386805,
            -0.49737083824542755,
        ]);
        let expected = Mat3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0);
        assert!((r - expected).abs().max() < 0.01);
    }
}
