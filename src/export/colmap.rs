//! COLMAP text model (`cameras.txt`, `images.txt`, `points3D.txt`, as COLMAP's documentation
//! describes them): one PINHOLE camera per scene camera at the stored images' resolution (COLMAP
//! puts the centre of the top-left pixel at (0.5, 0.5), so its `cx`, `cy` are OpenCV's plus 0.5),
//! one image per (frame, camera) of the trajectory with its world-to-camera quaternion and
//! translation and the scene's image path, and the voxelised map as points without tracks.

use std::fmt::Write as _;

use super::{ExportCloud, RunData};
use crate::error::Result;
use crate::geom::quat_wxyz_from_rotation;

/// The three files of the model, `(file name, bytes)`.
pub fn colmap_text(data: &RunData, points: &ExportCloud) -> Result<Vec<(&'static str, Vec<u8>)>> {
    let mut cameras = String::from(
        "# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n",
    );
    let _ = writeln!(cameras, "# Number of cameras: {}", data.cameras.len());
    for &c in &data.cameras {
        let camera = &data.scene.cameras[c as usize];
        let k = camera.intrinsics;
        let _ = writeln!(
            cameras,
            "{} PINHOLE {} {} {} {} {} {}",
            c + 1,
            camera.width,
            camera.height,
            k.fx,
            k.fy,
            k.cx + 0.5,
            k.cy + 0.5
        );
    }
    let mut lines = Vec::new();
    for &c in &data.cameras {
        for (frame, T_world_from_camera) in data.camera_trajectory(c) {
            let name = data.image_path(c, frame);
            lines.push((frame, c, T_world_from_camera.inverse(), name));
        }
    }
    lines.sort_by_key(|&(frame, c, _, _)| (frame, c));
    let mut images = String::from(
        "# Image list with two lines of data per image:\n#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n#   POINTS2D[] as (X, Y, POINT3D_ID)\n",
    );
    let _ = writeln!(
        images,
        "# Number of images: {}, mean observations per image: 0",
        lines.len()
    );
    for (id, (_, c, T_camera_from_world, name)) in lines.iter().enumerate() {
        let [qw, qx, qy, qz] = quat_wxyz_from_rotation(&T_camera_from_world.rotation);
        let t = T_camera_from_world.translation;
        let _ = writeln!(
            images,
            "{} {qw} {qx} {qy} {qz} {} {} {} {} {name}\n",
            id + 1,
            t.x,
            t.y,
            t.z,
            c + 1
        );
    }
    let mut points3d = String::from(
        "# 3D point list with one line of data per point:\n#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n",
    );
    let _ = writeln!(
        points3d,
        "# Number of points: {}, mean track length: 0",
        points.len()
    );
    for (i, p) in points.cloud.positions.iter().enumerate() {
        let [r, g, b] = points.cloud.rgb.as_ref().map_or([0; 3], |c| c[i]);
        let _ = writeln!(points3d, "{} {} {} {} {r} {g} {b} 0", i + 1, p.x, p.y, p.z);
    }
    Ok(vec![
        ("cameras.txt", cameras.into_bytes()),
        ("images.txt", images.into_bytes()),
        ("points3D.txt", points3d.into_bytes()),
    ])
}
