//! Each model's ONNX contract (input and output names and shapes) and the decoding of its outputs
//! into a window prediction's intrinsics (network pixels), poses and pointmaps, re-anchored so
//! that the window's first image is the identity (DESIGN.md §8, `shared/notes/models.md` §1–§3, §7).
//!
//! - VGGT: `pose_enc` = (t, quaternion x y z w, fov_h, fov_w), camera-from-world; intrinsics from
//!   the field of view with the principal point at the centre; points unprojected from `depth`
//!   (more accurate than its point head); confidence `depth_conf` (≥ 1).
//! - π³: `local_points` (camera frame), `conf` logits through a sigmoid, `camera_poses`
//!   camera-to-world; intrinsics by least squares from the local points.
//! - MapAnything: `ray_directions` × `depth_along_ray` in the camera frame, `cam_trans` and
//!   `cam_quats` (x y z w) camera-to-world, optional `conf`; intrinsics by least squares from the
//!   rays; metric.

#![allow(non_snake_case)]

use std::collections::HashMap;

use super::ModelKind;
use crate::geom::{Mat3, Rigid3, Vec3, project_to_so3, rotation_from_quat_xyzw};

/// One dimension of a contract's tensor, after any leading batch dimension of 1.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Dim {
    /// The window's image count `S`.
    Images,
    /// The network height `H`.
    Height,
    /// The network width `W`.
    Width,
    /// A fixed size.
    Fixed(usize),
}

/// A tensor of a contract: its name, its dimensions and whether the adapter needs it.
#[derive(Clone, Copy, Debug)]
pub struct TensorSpec {
    /// The name an export must give it.
    pub name: &'static str,
    /// Its dimensions without the optional leading batch dimension of 1.
    pub dims: &'static [Dim],
    /// Whether the model must have it.
    pub required: bool,
}

impl TensorSpec {
    /// `name [S, H, W, 3]`, as error messages show it.
    pub fn describe(&self) -> String {
        let dims: Vec<String> = self
            .dims
            .iter()
            .map(|d| match d {
                Dim::Images => "S".to_string(),
                Dim::Height => "H".to_string(),
                Dim::Width => "W".to_string(),
                Dim::Fixed(n) => n.to_string(),
            })
            .collect();
        format!("{} [{}]", self.name, dims.join(", "))
    }
}

use Dim::{Fixed, Height, Images, Width};

const IMAGE: &[Dim] = &[Images, Fixed(3), Height, Width];

/// The input tensor of a kind (float32 RGB, `[S, 3, H, W]`, optionally `[1, S, 3, H, W]`).
pub fn input(kind: ModelKind) -> TensorSpec {
    let name = match kind {
        ModelKind::Vggt => "input_images",
        ModelKind::Pi3 => "imgs",
        ModelKind::MapAnything => "img",
    };
    TensorSpec {
        name,
        dims: IMAGE,
        required: true,
    }
}

/// The output tensors of a kind the adapter reads (others are ignored).
pub fn outputs(kind: ModelKind) -> &'static [TensorSpec] {
    const fn spec(name: &'static str, dims: &'static [Dim], required: bool) -> TensorSpec {
        TensorSpec {
            name,
            dims,
            required,
        }
    }
    const VGGT: &[TensorSpec] = &[
        spec("pose_enc", &[Images, Fixed(9)], true),
        spec("depth", &[Images, Height, Width, Fixed(1)], true),
        spec("depth_conf", &[Images, Height, Width], true),
    ];
    const PI3: &[TensorSpec] = &[
        spec("local_points", &[Images, Height, Width, Fixed(3)], true),
        spec("conf", &[Images, Height, Width, Fixed(1)], true),
        spec("camera_poses", &[Images, Fixed(4), Fixed(4)], true),
    ];
    const MAPANYTHING: &[TensorSpec] = &[
        spec("ray_directions", &[Images, Height, Width, Fixed(3)], true),
        spec("depth_along_ray", &[Images, Height, Width, Fixed(1)], true),
        spec("cam_trans", &[Images, Fixed(3)], true),
        spec("cam_quats", &[Images, Fixed(4)], true),
        spec("conf", &[Images, Height, Width], false),
    ];
    match kind {
        ModelKind::Vggt => VGGT,
        ModelKind::Pi3 => PI3,
        ModelKind::MapAnything => MAPANYTHING,
    }
}

/// A model output as float32 values, in row-major order.
#[derive(Clone, Debug, PartialEq)]
pub struct Tensor {
    /// Its shape as the model returned it.
    pub shape: Vec<usize>,
    /// Its values.
    pub data: Vec<f32>,
}

/// The decoded window: per image intrinsics in network pixels and the pose in the window frame
/// (the first image the identity), per pixel points in the window frame and confidences.
#[derive(Clone, Debug, PartialEq)]
pub struct Decoded {
    /// Intrinsics in network pixels, `[S]`.
    pub K: Vec<Mat3>,
    /// Poses in the window frame, `[S]`.
    pub T_window_from_camera: Vec<Rigid3>,
    /// `[S, H, W, 3]`.
    pub points: Vec<f32>,
    /// `[S, H, W]`; 0 where a value was not finite and in the padding.
    pub conf: Vec<f32>,
}

/// The window's size and which network pixels show an image (the rest is padding).
#[derive(Clone, Copy, Debug)]
pub struct Layout<'a> {
    /// Images.
    pub images: usize,
    /// Network height, pixels.
    pub height: usize,
    /// Network width, pixels.
    pub width: usize,
    /// Per image, the network pixels showing it: columns `x0..x1`, rows `y0..y1`.
    pub covered: &'a [[usize; 4]],
}

impl Layout<'_> {
    fn pixels(&self) -> usize {
        self.height * self.width
    }

    fn covers(&self, s: usize, u: usize, v: usize) -> bool {
        let [x0, y0, x1, y1] = self.covered[s];
        (x0..x1).contains(&u) && (y0..y1).contains(&v)
    }
}

/// The values of output `name`, checked to hold `per_image` values for each image.
fn values<'a>(
    outputs: &'a HashMap<String, Tensor>,
    name: &str,
    layout: &Layout,
    per_image: usize,
) -> Result<&'a [f32], String> {
    let tensor = outputs
        .get(name)
        .ok_or_else(|| format!("the model returned no output `{name}`"))?;
    let expected = layout.images * per_image;
    if tensor.data.len() != expected {
        return Err(format!(
            "output `{name}` has shape {:?} ({} values; expected {expected} for S = {}, H × W = {} × {})",
            tensor.shape,
            tensor.data.len(),
            layout.images,
            layout.height,
            layout.width
        ));
    }
    Ok(&tensor.data)
}

fn vec3(values: &[f32]) -> Vec3 {
    Vec3::new(values[0] as f64, values[1] as f64, values[2] as f64)
}

/// VGGT's pose encoding `(t, q x y z w, fov_h, fov_w)` of an `width × height` network input:
/// the camera's pose in the model's world frame and its intrinsics (`models.md` §1.3). The
/// quaternion need not be unit (VGGT's head does not normalise it).
pub fn decode_vggt_pose(encoding: &[f32; 9], width: usize, height: usize) -> (Rigid3, Mat3) {
    let e = encoding.map(|x| x as f64);
    let R_camera_from_world = rotation_from_quat_xyzw([e[3], e[4], e[5], e[6]]);
    let T_camera_from_world = Rigid3::new(R_camera_from_world, Vec3::new(e[0], e[1], e[2]));
    let (w, h) = (width as f64, height as f64);
    let fy = (h / 2.0) / (e[7] / 2.0).tan();
    let fx = (w / 2.0) / (e[8] / 2.0).tan();
    let K = Mat3::new(fx, 0.0, w / 2.0, 0.0, fy, h / 2.0, 0.0, 0.0, 1.0);
    (T_camera_from_world.inverse(), K)
}

/// Pinhole intrinsics fitted by weighted least squares to camera-frame points: `u = fx·x/z + cx`
/// and `v = fy·y/z + cy` over the pixels with `z > 0` and positive weight (`models.md` §2.4).
pub fn fit_intrinsics(
    points: &[f32],
    weights: &[f32],
    width: usize,
    covers: impl Fn(usize, usize) -> bool,
) -> Option<Mat3> {
    // Accumulated Σw, Σw·a, Σw·a², Σw·p, Σw·a·p for the columns and the rows.
    let mut sums = [[0.0f64; 5]; 2];
    for (i, w) in weights.iter().enumerate() {
        let (u, v) = (i % width, i / width);
        let p = &points[3 * i..3 * i + 3];
        let w = *w as f64;
        let usable = w > 0.0 && p[2] > 0.0 && covers(u, v) && p.iter().all(|x| x.is_finite());
        if !usable {
            continue;
        }
        for (axis, pixel) in [(0, u as f64), (1, v as f64)] {
            let a = p[axis] as f64 / p[2] as f64;
            let s = &mut sums[axis];
            s[0] += w;
            s[1] += w * a;
            s[2] += w * a * a;
            s[3] += w * pixel;
            s[4] += w * a * pixel;
        }
    }
    let fit = |s: [f64; 5]| {
        let variance = s[0] * s[2] - s[1] * s[1];
        (variance > 1e-12 * s[0] * s[0]).then(|| {
            let f = (s[0] * s[4] - s[1] * s[3]) / variance;
            (f, (s[3] - f * s[1]) / s[0])
        })
    };
    let (fx, cx) = fit(sums[0])?;
    let (fy, cy) = fit(sums[1])?;
    Some(Mat3::new(fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0))
}

/// Decodes the outputs of a `kind` model into the window prediction's geometry.
pub fn decode(
    kind: ModelKind,
    outputs: &HashMap<String, Tensor>,
    layout: &Layout,
) -> Result<Decoded, String> {
    let (s_count, pixels, width) = (layout.images, layout.pixels(), layout.width);
    let mut K = Vec::with_capacity(s_count);
    let mut poses = Vec::with_capacity(s_count);
    let mut points = vec![0.0f32; 3 * s_count * pixels];
    let mut conf = vec![0.0f32; s_count * pixels];
    match kind {
        ModelKind::Vggt => {
            let encodings = values(outputs, "pose_enc", layout, 9)?;
            let depth = values(outputs, "depth", layout, pixels)?;
            conf.copy_from_slice(values(outputs, "depth_conf", layout, pixels)?);
            for s in 0..s_count {
                let encoding: [f32; 9] = encodings[9 * s..9 * s + 9].try_into().expect("9 values");
                let (T_world_from_camera, K_s) =
                    decode_vggt_pose(&encoding, layout.width, layout.height);
                for i in 0..pixels {
                    let d = depth[s * pixels + i] as f64;
                    let (u, v) = ((i % width) as f64, (i / width) as f64);
                    let camera = Vec3::new(
                        (u - K_s[(0, 2)]) * d / K_s[(0, 0)],
                        (v - K_s[(1, 2)]) * d / K_s[(1, 1)],
                        d,
                    );
                    let p = T_world_from_camera.transform_point(&camera);
                    points[3 * (s * pixels + i)..3 * (s * pixels + i) + 3]
                        .copy_from_slice(&[p.x as f32, p.y as f32, p.z as f32]);
                }
                K.push(K_s);
                poses.push(T_world_from_camera);
            }
        }
        ModelKind::Pi3 | ModelKind::MapAnything => {
            let camera_points: Vec<f32>;
            if kind == ModelKind::Pi3 {
                camera_points = values(outputs, "local_points", layout, 3 * pixels)?.to_vec();
                let logits = values(outputs, "conf", layout, pixels)?;
                for (c, &x) in conf.iter_mut().zip(logits) {
                    *c = 1.0 / (1.0 + (-x).exp());
                }
                let matrices = values(outputs, "camera_poses", layout, 16)?;
                for s in 0..s_count {
                    let m = &matrices[16 * s..16 * s + 16];
                    let rotation = Mat3::from_fn(|r, c| m[4 * r + c] as f64);
                    let translation = Vec3::new(m[3] as f64, m[7] as f64, m[11] as f64);
                    poses.push(Rigid3::new(project_to_so3(&rotation), translation));
                }
            } else {
                let rays = values(outputs, "ray_directions", layout, 3 * pixels)?;
                let along = values(outputs, "depth_along_ray", layout, pixels)?;
                camera_points = rays
                    .chunks_exact(3)
                    .zip(along)
                    .flat_map(|(ray, &d)| [ray[0] * d, ray[1] * d, ray[2] * d])
                    .collect();
                match outputs.get("conf") {
                    Some(_) => conf.copy_from_slice(values(outputs, "conf", layout, pixels)?),
                    None => conf.fill(1.0),
                }
                let translations = values(outputs, "cam_trans", layout, 3)?;
                let quaternions = values(outputs, "cam_quats", layout, 4)?;
                for s in 0..s_count {
                    let q = &quaternions[4 * s..4 * s + 4];
                    let rotation = rotation_from_quat_xyzw([q[0], q[1], q[2], q[3]].map(f64::from));
                    poses.push(Rigid3::new(rotation, vec3(&translations[3 * s..])));
                }
            }
            for s in 0..s_count {
                let image = 3 * s * pixels..3 * (s + 1) * pixels;
                let K_s = fit_intrinsics(
                    &camera_points[image.clone()],
                    &conf[s * pixels..(s + 1) * pixels],
                    width,
                    |u, v| layout.covers(s, u, v),
                )
                .ok_or_else(|| {
                    format!("image {s}: too few valid points to fit the intrinsics to")
                })?;
                K.push(K_s);
                for (i, p) in camera_points[image].chunks_exact(3).enumerate() {
                    let world = poses[s].transform_point(&vec3(p));
                    points[3 * (s * pixels + i)..3 * (s * pixels + i) + 3].copy_from_slice(&[
                        world.x as f32,
                        world.y as f32,
                        world.z as f32,
                    ]);
                }
            }
        }
    }
    // Re-anchor to the first image, mask padding and non-finite values.
    let T_window_from_world = poses[0].inverse();
    for s in 0..s_count {
        poses[s] = T_window_from_world * poses[s];
        for i in 0..pixels {
            let p = &mut points[3 * (s * pixels + i)..3 * (s * pixels + i) + 3];
            let c = &mut conf[s * pixels + i];
            let finite = p.iter().all(|x| x.is_finite()) && c.is_finite();
            if !finite || !layout.covers(s, i % width, i / width) {
                p.fill(0.0);
                *c = 0.0;
                continue;
            }
            let q = T_window_from_world.transform_point(&vec3(p));
            p.copy_from_slice(&[q.x as f32, q.y as f32, q.z as f32]);
        }
    }
    poses[0] = Rigid3::identity();
    Ok(Decoded {
        K,
        T_window_from_camera: poses,
        points,
        conf,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::quat_xyzw_from_rotation;
    use crate::geom::testing::*;

    #[test]
    fn a_known_vggt_pose_encoding_decodes_to_its_camera() {
        // A camera at centre c looking along world +x, with fx = fy = 420 on a 518×294 input.
        let (width, height) = (518usize, 294usize);
        let R_world_from_camera = Mat3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0);
        let centre = Vec3::new(2.0, -1.0, 0.5);
        let R_camera_from_world = R_world_from_camera.transpose();
        let t = -(R_camera_from_world * centre);
        let q = quat_xyzw_from_rotation(&R_camera_from_world).map(|x| 1.3 * x);
        let fov_w = 2.0 * (259.0f64 / 420.0).atan();
        let fov_h = 2.0 * (147.0f64 / 420.0).atan();
        let encoding = [t.x, t.y, t.z, q[0], q[1], q[2], q[3], fov_h, fov_w].map(|x| x as f32);
        let (T_world_from_camera, K) = decode_vggt_pose(&encoding, width, height);
        assert!((T_world_from_camera.translation - centre).norm() < 1e-5);
        assert!(
            (T_world_from_camera.rotation - R_world_from_camera)
                .abs()
                .max()
                < 1e-6
        );
        assert!((K[(0, 0)] - 420.0).abs() < 1e-3 && (K[(1, 1)] - 420.0).abs() < 1e-3);
        assert_eq!((K[(0, 2)], K[(1, 2)]), (259.0, 147.0));
        // The camera looks along world +x: a point ahead projects to the principal point.
        let ahead = T_world_from_camera
            .inverse()
            .transform_point(&(centre + Vec3::new(5.0, 0.0, 0.0)));
        assert!(ahead.x.abs() < 1e-5 && ahead.y.abs() < 1e-5 && (ahead.z - 5.0).abs() < 1e-5);
    }

    #[test]
    fn intrinsics_are_recovered_from_camera_points() {
        let mut rng = rng(4);
        let (width, height) = (40, 30);
        let K = Mat3::new(35.0, 0.0, 21.5, 0.0, 33.0, 13.0, 0.0, 0.0, 1.0);
        let mut points = Vec::new();
        for v in 0..height {
            for u in 0..width {
                let z = 1.0 + random_vector(&mut rng, 1.0).x.abs();
                let x = (u as f64 - K[(0, 2)]) * z / K[(0, 0)];
                let y = (v as f64 - K[(1, 2)]) * z / K[(1, 1)];
                points.extend([x as f32, y as f32, z as f32]);
            }
        }
        let weights = vec![1.0; width * height];
        let fitted = fit_intrinsics(&points, &weights, width, |_, _| true).unwrap();
        assert!((fitted - K).abs().max() < 1e-3, "{fitted}");
        // Nothing to fit to: no answer.
        assert!(fit_intrinsics(&points, &vec![0.0; width * height], width, |_, _| true).is_none());
    }
}
