//! COLMAP models (`cameras`, `images`, `points3D`, as COLMAP's documentation describes them), as
//! text (`.txt`) or binary (`.bin`, little-endian): one PINHOLE camera per scene camera at the
//! stored images' resolution (COLMAP puts the centre of the top-left pixel at (0.5, 0.5), so its
//! `cx`, `cy` are OpenCV's plus 0.5), one image per (frame, camera) of the trajectory with its
//! world-to-camera quaternion and translation and the scene's image path, and the voxelised map as
//! points without tracks. Both formats hold the same model, number for number.

use std::fmt::Write as _;

use super::{ExportCloud, RunData};
use crate::geom::quat_wxyz_from_rotation;

/// COLMAP's model id of PINHOLE (`fx fy cx cy`).
const PINHOLE: i32 = 1;

/// Which files `talo export --colmap` writes (`--colmap-format`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum ColmapFormat {
    /// cameras.txt, images.txt, points3D.txt.
    #[default]
    Txt,
    /// cameras.bin, images.bin, points3D.bin.
    Bin,
}

struct Camera {
    id: u32,
    width: u64,
    height: u64,
    /// `fx fy cx cy` in COLMAP's pixel convention.
    params: [f64; 4],
}

struct Image {
    id: u32,
    /// `qw qx qy qz` of `R_camera_from_world`.
    q: [f64; 4],
    /// `t_camera_from_world`.
    t: [f64; 3],
    camera: u32,
    name: String,
}

/// The model both formats write.
struct Model<'a> {
    cameras: Vec<Camera>,
    images: Vec<Image>,
    points: &'a ExportCloud,
}

fn model<'a>(data: &RunData, points: &'a ExportCloud) -> Model<'a> {
    let cameras = data
        .cameras
        .iter()
        .map(|&c| {
            let camera = &data.scene.cameras[c as usize];
            let k = camera.intrinsics;
            Camera {
                id: c + 1,
                width: camera.width as u64,
                height: camera.height as u64,
                params: [k.fx, k.fy, k.cx + 0.5, k.cy + 0.5],
            }
        })
        .collect();
    let mut views = Vec::new();
    for &c in &data.cameras {
        for (frame, T_world_from_camera) in data.camera_trajectory(c) {
            views.push((frame, c, T_world_from_camera.inverse()));
        }
    }
    views.sort_by_key(|&(frame, c, _)| (frame, c));
    let images = views
        .into_iter()
        .enumerate()
        .map(|(i, (frame, c, T_camera_from_world))| {
            let t = T_camera_from_world.translation;
            Image {
                id: i as u32 + 1,
                q: quat_wxyz_from_rotation(&T_camera_from_world.rotation),
                t: [t.x, t.y, t.z],
                camera: c + 1,
                name: data.image_path(c, frame),
            }
        })
        .collect();
    Model {
        cameras,
        images,
        points,
    }
}

/// The three files of the model in `format`, `(file name, bytes)`.
pub fn colmap_files(
    data: &RunData,
    points: &ExportCloud,
    format: ColmapFormat,
) -> Vec<(&'static str, Vec<u8>)> {
    let model = model(data, points);
    match format {
        ColmapFormat::Txt => text(&model),
        ColmapFormat::Bin => binary(&model),
    }
}

fn rgb(points: &ExportCloud, i: usize) -> [u8; 3] {
    points.cloud.rgb.as_ref().map_or([0; 3], |c| c[i])
}

fn text(model: &Model) -> Vec<(&'static str, Vec<u8>)> {
    let mut cameras = String::from(
        "# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n",
    );
    let _ = writeln!(cameras, "# Number of cameras: {}", model.cameras.len());
    for c in &model.cameras {
        let [fx, fy, cx, cy] = c.params;
        let _ = writeln!(
            cameras,
            "{} PINHOLE {} {} {fx} {fy} {cx} {cy}",
            c.id, c.width, c.height
        );
    }
    let mut images = String::from(
        "# Image list with two lines of data per image:\n#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n#   POINTS2D[] as (X, Y, POINT3D_ID)\n",
    );
    let _ = writeln!(
        images,
        "# Number of images: {}, mean observations per image: 0",
        model.images.len()
    );
    for image in &model.images {
        let ([qw, qx, qy, qz], [tx, ty, tz]) = (image.q, image.t);
        let _ = writeln!(
            images,
            "{} {qw} {qx} {qy} {qz} {tx} {ty} {tz} {} {}\n",
            image.id, image.camera, image.name
        );
    }
    let mut points3d = String::from(
        "# 3D point list with one line of data per point:\n#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n",
    );
    let _ = writeln!(
        points3d,
        "# Number of points: {}, mean track length: 0",
        model.points.len()
    );
    for (i, p) in model.points.cloud.positions.iter().enumerate() {
        let [r, g, b] = rgb(model.points, i);
        let _ = writeln!(points3d, "{} {} {} {} {r} {g} {b} 0", i + 1, p.x, p.y, p.z);
    }
    vec![
        ("cameras.txt", cameras.into_bytes()),
        ("images.txt", images.into_bytes()),
        ("points3D.txt", points3d.into_bytes()),
    ]
}

/// COLMAP's binary files: counts `uint64`, camera and image ids `uint32`, model id `int32`,
/// sizes `uint64`, every real `float64`, names NUL-terminated, point ids `uint64`.
fn binary(model: &Model) -> Vec<(&'static str, Vec<u8>)> {
    let f64s = |out: &mut Vec<u8>, values: &[f64]| {
        values
            .iter()
            .for_each(|v| out.extend_from_slice(&v.to_le_bytes()))
    };
    let mut cameras = (model.cameras.len() as u64).to_le_bytes().to_vec();
    for c in &model.cameras {
        cameras.extend_from_slice(&c.id.to_le_bytes());
        cameras.extend_from_slice(&PINHOLE.to_le_bytes());
        cameras.extend_from_slice(&c.width.to_le_bytes());
        cameras.extend_from_slice(&c.height.to_le_bytes());
        f64s(&mut cameras, &c.params);
    }
    let mut images = (model.images.len() as u64).to_le_bytes().to_vec();
    for image in &model.images {
        images.extend_from_slice(&image.id.to_le_bytes());
        f64s(&mut images, &image.q);
        f64s(&mut images, &image.t);
        images.extend_from_slice(&image.camera.to_le_bytes());
        images.extend_from_slice(image.name.as_bytes());
        images.push(0);
        images.extend_from_slice(&0u64.to_le_bytes()); // no 2D points
    }
    let positions = &model.points.cloud.positions;
    let mut points3d = Vec::with_capacity(8 + positions.len() * 51);
    points3d.extend_from_slice(&(positions.len() as u64).to_le_bytes());
    for (i, p) in positions.iter().enumerate() {
        points3d.extend_from_slice(&(i as u64 + 1).to_le_bytes());
        f64s(&mut points3d, &[p.x, p.y, p.z]);
        points3d.extend_from_slice(&rgb(model.points, i));
        f64s(&mut points3d, &[0.0]); // reprojection error
        points3d.extend_from_slice(&0u64.to_le_bytes()); // no track
    }
    vec![
        ("cameras.bin", cameras),
        ("images.bin", images),
        ("points3D.bin", points3d),
    ]
}
