//! nerfstudio `transforms.json`: per frame the camera-to-world matrix in nerfstudio's OpenGL axes
//! (x right, y up, z back: talo's OpenCV camera with its y and z axes negated), that image's
//! intrinsics (`fl_x fl_y cx cy w h`) and absolute image path; and the voxelised map as
//! `sparse_pc.ply`, named by `ply_file_path`. nerfstudio casts the ray of pixel `(row i, column j)`
//! through `(j + 0.5, i + 0.5)` (`Cameras.get_image_coords`, `pixel_offset = 0.5`), COLMAP's
//! convention, whose values its COLMAP importer copies unchanged: so `cx`, `cy` are talo's (OpenCV:
//! pixel centres at integers) plus 0.5, as in the COLMAP export.

use serde_json::{Value, json};

use super::{ExportCloud, RunData};
use crate::error::{Error, Result};
use crate::geom::Mat4;
use crate::run::ply::write_ply_to;

/// The point cloud's file name beside `transforms.json`.
pub const SPARSE_PLY: &str = "sparse_pc.ply";

/// `transforms.json` and the cloud, `(file name, bytes)`.
pub fn nerfstudio_files(
    data: &RunData,
    points: &ExportCloud,
) -> Result<Vec<(&'static str, Vec<u8>)>> {
    let opengl_from_opencv = Mat4::from_diagonal(&nalgebra::Vector4::new(1.0, -1.0, -1.0, 1.0));
    let scene_dir = data.scene_dir.clone();
    let mut frames = Vec::new();
    for &c in &data.cameras {
        let camera = &data.scene.cameras[c as usize];
        for (frame, T_world_from_camera) in data.camera_trajectory(c) {
            let image = data.image_path(c, frame);
            let M = T_world_from_camera.to_matrix() * opengl_from_opencv;
            let rows: Vec<Value> = (0..4)
                .map(|r| json!((0..4).map(|col| M[(r, col)]).collect::<Vec<_>>()))
                .collect();
            let k = camera.intrinsics;
            frames.push((
                frame,
                c,
                json!({
                    "file_path": scene_dir.join(&image).to_string_lossy(),
                    "transform_matrix": rows,
                    "fl_x": k.fx, "fl_y": k.fy, "cx": k.cx + 0.5, "cy": k.cy + 0.5,
                    "w": camera.width, "h": camera.height,
                    "camera_model": "OPENCV",
                    "k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0,
                }),
            ));
        }
    }
    frames.sort_by_key(|&(frame, c, _)| (frame, c));
    let transforms = json!({
        "camera_model": "OPENCV",
        "ply_file_path": SPARSE_PLY,
        "frames": frames.into_iter().map(|(_, _, v)| v).collect::<Vec<_>>(),
    });
    let mut text = serde_json::to_vec_pretty(&transforms)
        .map_err(|e| Error::Failed(format!("cannot serialise transforms.json: {e}")))?;
    text.push(b'\n');
    let mut ply = Vec::new();
    write_ply_to(&mut ply, &points.cloud)?;
    Ok(vec![("transforms.json", text), (SPARSE_PLY, ply)])
}
