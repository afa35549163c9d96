//! Camera rigs modelled on real vehicles: Waymo's five cameras, nuScenes' six-camera ring and a
//! single dash camera. Mountings are in the ego frame (x forward, y left, z up); each camera looks
//! horizontally at its yaw (left positive) and has the named horizontal field of view.

use crate::geom::{Mat3, Rigid3, Vec3, rotation_from_quat_wxyz};
use crate::scene::{Camera, Distortion, Intrinsics};

/// Which rig to build.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum Rig {
    /// Waymo: FRONT, FRONT_LEFT, FRONT_RIGHT, SIDE_LEFT, SIDE_RIGHT (the paper's order).
    Waymo5,
    /// nuScenes: the six-camera ring, CAM_FRONT first, clockwise.
    Nuscenes6,
    /// One forward camera.
    Mono,
}

struct Mount {
    name: &'static str,
    position_m: [f64; 3],
    yaw_deg: f64,
    hfov_deg: f64,
}

const WAYMO5: [Mount; 5] = [
    Mount {
        name: "FRONT",
        position_m: [1.54, -0.02, 2.12],
        yaw_deg: 0.0,
        hfov_deg: 50.4,
    },
    Mount {
        name: "FRONT_LEFT",
        position_m: [1.50, 0.10, 2.12],
        yaw_deg: 45.0,
        hfov_deg: 50.4,
    },
    Mount {
        name: "FRONT_RIGHT",
        position_m: [1.50, -0.10, 2.12],
        yaw_deg: -45.0,
        hfov_deg: 50.4,
    },
    Mount {
        name: "SIDE_LEFT",
        position_m: [1.40, 0.15, 2.11],
        yaw_deg: 90.0,
        hfov_deg: 50.4,
    },
    Mount {
        name: "SIDE_RIGHT",
        position_m: [1.40, -0.15, 2.11],
        yaw_deg: -90.0,
        hfov_deg: 50.4,
    },
];

/// nuScenes: CAM_FRONT uses the public calibration of DESIGN.md §9 (fx = 1266.4 at 1600 px wide,
/// a 64.6° field of view); the others are laid out as on the nuScenes vehicle.
const NUSCENES6: [Mount; 6] = [
    Mount {
        name: "CAM_FRONT",
        position_m: [1.70079118954, 0.0159456324149, 1.51095763913],
        yaw_deg: 0.0,
        hfov_deg: 64.56,
    },
    Mount {
        name: "CAM_FRONT_RIGHT",
        position_m: [1.55, -0.49, 1.50],
        yaw_deg: -55.0,
        hfov_deg: 64.56,
    },
    Mount {
        name: "CAM_BACK_RIGHT",
        position_m: [1.05, -0.48, 1.56],
        yaw_deg: -110.0,
        hfov_deg: 64.56,
    },
    Mount {
        name: "CAM_BACK",
        position_m: [0.03, 0.0, 1.57],
        yaw_deg: 180.0,
        hfov_deg: 89.4,
    },
    Mount {
        name: "CAM_BACK_LEFT",
        position_m: [1.04, 0.48, 1.56],
        yaw_deg: 110.0,
        hfov_deg: 64.56,
    },
    Mount {
        name: "CAM_FRONT_LEFT",
        position_m: [1.52, 0.49, 1.51],
        yaw_deg: 55.0,
        hfov_deg: 64.56,
    },
];

const MONO: [Mount; 1] = [Mount {
    name: "FRONT",
    position_m: [1.8, 0.0, 1.4],
    yaw_deg: 0.0,
    hfov_deg: 60.0,
}];

/// The public nuScenes CAM_FRONT rotation (w x y z), DESIGN.md §9.
const NUSCENES_CAM_FRONT_WXYZ: [f64; 4] = [
    0.4998015430569128,
    -0.5030316162024876,
    0.4997798114386805,
    -0.49737083824542755,
];

/// The rig's cameras for images of `width × height` pixels.
pub fn cameras(rig: Rig, width: u32, height: u32) -> Vec<Camera> {
    let mounts: &[Mount] = match rig {
        Rig::Waymo5 => &WAYMO5,
        Rig::Nuscenes6 => &NUSCENES6,
        Rig::Mono => &MONO,
    };
    mounts
        .iter()
        .map(|m| {
            let fx = (width as f64 / 2.0) / (m.hfov_deg.to_radians() / 2.0).tan();
            let rotation = if m.name == "CAM_FRONT" {
                rotation_from_quat_wxyz(NUSCENES_CAM_FRONT_WXYZ)
            } else {
                looking_at_yaw(m.yaw_deg)
            };
            Camera {
                name: m.name.to_string(),
                width,
                height,
                intrinsics: Intrinsics {
                    fx,
                    fy: fx,
                    cx: (width as f64 - 1.0) / 2.0,
                    cy: (height as f64 - 1.0) / 2.0,
                },
                distortion: Distortion::none(),
                T_ego_from_camera: Rigid3::new(rotation, Vec3::from(m.position_m)).to_rows(),
            }
        })
        .collect()
}

/// `R_ego_from_camera` of a level OpenCV camera (x right, y down, z forward) turned `yaw_deg` to
/// the left of the ego's x axis: its columns are the camera axes in ego coordinates.
fn looking_at_yaw(yaw_deg: f64) -> Mat3 {
    let (s, c) = yaw_deg.to_radians().sin_cos();
    let forward = Vec3::new(c, s, 0.0);
    let right = Vec3::new(s, -c, 0.0);
    let down = Vec3::new(0.0, 0.0, -1.0);
    Mat3::from_columns(&[right, down, forward])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::is_rotation;

    #[test]
    fn mountings_are_rigid_and_point_where_named() {
        for rig in [Rig::Waymo5, Rig::Nuscenes6, Rig::Mono] {
            for camera in cameras(rig, 320, 192) {
                let T = camera.T_ego_from_camera();
                assert!(is_rotation(&T.rotation, 1e-9), "{}", camera.name);
                let forward = T.rotation * Vec3::z();
                let name = camera.name.as_str();
                if name.ends_with("FRONT") {
                    assert!(forward.x > 0.99, "{name}");
                }
                if name.contains("LEFT") {
                    assert!(forward.y > 0.5, "{name} looks left");
                }
                if name.contains("RIGHT") {
                    assert!(forward.y < -0.5, "{name} looks right");
                }
                if name == "CAM_BACK" {
                    assert!(forward.x < -0.99);
                }
            }
        }
        // The nuScenes front camera matches the level-camera construction within its calibration error.
        assert!(
            (looking_at_yaw(0.0) - rotation_from_quat_wxyz(NUSCENES_CAM_FRONT_WXYZ))
                .abs()
                .max()
                < 0.01
        );
    }
}
