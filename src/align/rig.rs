//! Rig averaging (supplementary, "Additional Implementation Details"): for each non-reference
//! camera, the chordal L2 mean rotation and the mean translation of its pose relative to the
//! reference camera over all windows and frames; every camera's pose is then the reference
//! camera's composed with this fixed rig transform.

use std::collections::BTreeMap;

use crate::geom::Rigid3;
use crate::run::RigCamera;

/// One window's image poses (scaled): `(frame, camera, T_window_from_camera)`.
pub type WindowPoses = Vec<(u32, u32, Rigid3)>;

/// The alignment state's rig: every camera's averaged transform ([`average_rig`]) when `averaging`,
/// else none (each window keeps its own camera poses).
pub fn rig_cameras(
    windows: &[WindowPoses],
    reference_camera: u32,
    averaging: bool,
) -> Vec<RigCamera> {
    if !averaging {
        return Vec::new();
    }
    average_rig(windows, reference_camera)
        .into_iter()
        .map(|(camera, T)| RigCamera {
            camera,
            T_reference_from_camera: T.to_rows(),
        })
        .collect()
}

/// `T_reference_from_camera` of every camera seen with the reference camera in some frame.
pub fn average_rig(windows: &[WindowPoses], reference_camera: u32) -> BTreeMap<u32, Rigid3> {
    let mut relative: BTreeMap<u32, Vec<Rigid3>> = BTreeMap::new();
    for poses in windows {
        for &(frame, camera, T_window_from_camera) in poses {
            let reference = poses
                .iter()
                .find(|(f, c, _)| *f == frame && *c == reference_camera);
            if let Some(&(_, _, T_window_from_reference)) = reference {
                relative
                    .entry(camera)
                    .or_default()
                    .push(T_window_from_reference.inverse() * T_window_from_camera);
            }
        }
    }
    relative
        .into_iter()
        .filter_map(|(camera, transforms)| {
            let T_reference_from_camera = if camera == reference_camera {
                Some(Rigid3::identity())
            } else {
                Rigid3::mean(&transforms)
            }?;
            Some((camera, T_reference_from_camera))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::{Vec3, rotation_angle_deg};
    use nalgebra::Rotation3;

    #[test]
    fn recovers_a_known_rig_from_noisy_per_window_poses() {
        let rig = Rigid3::new(
            Rotation3::from_euler_angles(0.0, 1.2, 0.1).into_inner(),
            Vec3::new(0.4, -0.1, 0.2),
        );
        let mut windows = Vec::new();
        let mut k = 0.0f64;
        for w in 0..30u32 {
            let mut poses = Vec::new();
            for f in w * 2..w * 2 + 4 {
                k += 1.0;
                let reference = Rigid3::new(
                    Rotation3::from_euler_angles(0.01 * f as f64, 0.2 * f as f64, 0.0).into_inner(),
                    Vec3::new(f as f64, 0.0, 3.0 * f as f64),
                );
                let wobble = Rigid3::new(
                    Rotation3::from_euler_angles(
                        0.01 * k.sin(),
                        0.01 * k.cos(),
                        0.01 * (2.0 * k).sin(),
                    )
                    .into_inner(),
                    0.02 * Vec3::new(k.cos(), (3.0 * k).sin(), k.sin()),
                );
                poses.push((f, 0, reference));
                poses.push((f, 1, reference * rig * wobble));
            }
            windows.push(poses);
        }
        let found = average_rig(&windows, 0);
        assert_eq!(found[&0], Rigid3::identity());
        let estimate = found[&1];
        assert!(rotation_angle_deg(&(estimate.rotation.transpose() * rig.rotation)) < 0.1);
        assert!((estimate.translation - rig.translation).norm() < 0.01);
    }
}
