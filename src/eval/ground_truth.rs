//! Ground truth for the evaluation: camera poses from the scene manifest, the LiDAR cloud of the
//! used frames in world coordinates keeping the points seen by at least one used camera (projected
//! with the ground-truth calibration into the used frames' images: positive depth, inside the
//! image), and point clouds read from PLY or LAS files.

use std::path::Path;

use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::geom::{Rigid3, Vec3};
use crate::run::ply::read_ply_positions;
use crate::scene::{Camera, DistortionModel, Frame, read_lidar};

/// The ground-truth pose of `camera` in `frame`: the ego pose at that camera's image (its own
/// where the dataset gives one) composed with the camera's mounting.
pub fn T_world_from_camera(frame: &Frame, camera: &Camera) -> Rigid3 {
    let T_world_from_ego = frame
        .samples
        .iter()
        .find(|s| s.camera == camera.name)
        .map_or_else(
            || frame.T_world_from_ego(),
            |s| frame.T_world_from_ego_at(s),
        );
    T_world_from_ego * camera.T_ego_from_camera()
}

/// One image a point may be seen in.
struct View<'a> {
    T_camera_from_world: Rigid3,
    camera: &'a Camera,
}

impl View<'_> {
    /// Whether `point_in_world` projects inside this image with positive depth.
    fn sees(&self, point_in_world: &Vec3) -> bool {
        let p = self.T_camera_from_world.transform_point(point_in_world);
        if !(p.z > 0.0) {
            return false;
        }
        let (x, y) = (p.x / p.z, p.y / p.z);
        let Some((x, y)) = distort(self.camera, x, y) else {
            return false;
        };
        let k = &self.camera.intrinsics;
        let (u, v) = (k.fx * x + k.cx, k.fy * y + k.cy);
        // OpenCV pixel convention: pixel (0, 0) is centred at (0, 0) and spans ±0.5.
        u >= -0.5
            && u < self.camera.width as f64 - 0.5
            && v >= -0.5
            && v < self.camera.height as f64 - 0.5
    }
}

/// OpenCV's radial-tangential model `k1 k2 p1 p2 [k3 [k4 k5 k6]]` applied to normalised image
/// coordinates; `None` beyond the radius where the radial mapping stops increasing (there the
/// polynomial folds far-off points back into the image).
fn distort(camera: &Camera, x: f64, y: f64) -> Option<(f64, f64)> {
    if camera.distortion.model == DistortionModel::None {
        return Some((x, y));
    }
    let c = |i: usize| {
        camera
            .distortion
            .coefficients
            .get(i)
            .copied()
            .unwrap_or(0.0)
    };
    let (k1, k2, p1, p2, k3, k4, k5, k6) = (c(0), c(1), c(2), c(3), c(4), c(5), c(6), c(7));
    let radial =
        |r2: f64| (1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1.0 + r2 * (k4 + r2 * (k5 + r2 * k6)));
    let r2 = x * x + y * y;
    let r = r2.sqrt();
    let outward = 1.001 * r + 1e-6;
    if outward * radial(outward * outward) <= r * radial(r2) || radial(r2) <= 0.0 {
        return None;
    }
    let f = radial(r2);
    Some((
        x * f + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
        y * f + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
    ))
}

/// The LiDAR points of `frames` in world coordinates that at least one of `cameras` sees in at
/// least one of `frames`. Frames without a LiDAR sweep contribute none. Each point is tested
/// against the images nearest in time first, so that most points are decided at once.
pub fn visible_lidar_points(
    scene_dir: &Path,
    cameras: &[&Camera],
    frames: &[&Frame],
) -> Result<Vec<Vec3>> {
    let views: Vec<Vec<View>> = frames
        .iter()
        .map(|frame| {
            cameras
                .iter()
                .map(|camera| View {
                    T_camera_from_world: T_world_from_camera(frame, camera).inverse(),
                    camera,
                })
                .collect()
        })
        .collect();
    let manifest = scene_dir.join(crate::scene::MANIFEST);
    let mut kept = Vec::new();
    for (position, frame) in frames.iter().enumerate() {
        let Some(lidar) = &frame.lidar else { continue };
        let fields = lidar.fields.len();
        if fields < 3 || lidar.fields[..3] != ["x", "y", "z"] {
            return Err(Error::input(
                &manifest,
                format!(
                    "frame {}: the LiDAR fields are {:?}, expected x y z first",
                    frame.index, lidar.fields
                ),
            ));
        }
        let records = read_lidar(&scene_dir.join(&lidar.path), fields)?;
        let T_world_from_ego = lidar.T_world_from_ego();
        let order = nearest_first(position, frames.len());
        let visible: Vec<Vec3> = records
            .par_chunks_exact(fields)
            .filter_map(|r| {
                let point_in_ego = Vec3::new(r[0] as f64, r[1] as f64, r[2] as f64);
                let point_in_world = T_world_from_ego.transform_point(&point_in_ego);
                let seen = order
                    .iter()
                    .any(|&f| views[f].iter().any(|view| view.sees(&point_in_world)));
                (seen && point_in_world.iter().all(|c| c.is_finite())).then_some(point_in_world)
            })
            .collect();
        kept.extend(visible);
    }
    Ok(kept)
}

/// `0..n` ordered by distance from `centre`: centre, centre−1, centre+1, centre−2, …
fn nearest_first(centre: usize, n: usize) -> Vec<usize> {
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by_key(|&i| (i.abs_diff(centre), i));
    order
}

/// The positions of a point cloud file: PLY (ascii or binary) or uncompressed LAS. Errors name
/// the file.
pub fn read_cloud_positions(path: &Path) -> Result<Vec<Vec3>> {
    let extension = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    match extension.as_str() {
        "ply" => read_ply_positions(path),
        "las" | "laz" => read_las_positions(path),
        _ => Err(Error::input(
            path,
            "unknown point-cloud format, expected a .ply or .las file",
        )),
    }
}

fn read_las_positions(path: &Path) -> Result<Vec<Vec3>> {
    check_las_header(path)?;
    let mut reader = las::Reader::from_path(path).map_err(|e| match e {
        las::Error::LaszipNotEnabled => laz_refused(path),
        e => Error::input(path, format!("not a readable LAS file: {e}")),
    })?;
    let data = reader
        .read_all()
        .map_err(|e| Error::input(path, format!("cannot read the LAS points: {e}")))?;
    let positions: Vec<Vec3> = data
        .x()
        .zip(data.y())
        .zip(data.z())
        .map(|((x, y), z)| Vec3::new(x, y, z))
        .collect();
    if let Some(bad) = positions
        .iter()
        .position(|p| !p.iter().all(|c| c.is_finite()))
    {
        return Err(Error::input(
            path,
            format!("point {bad} has a coordinate that is not a finite number"),
        ));
    }
    Ok(positions)
}

fn laz_refused(path: &Path) -> Error {
    Error::input(
        path,
        "LAZ (compressed LAS) is not supported; decompress it to .las first (e.g. `pdal translate`)",
    )
}

/// Checks what the `las` crate trusts in a LAS public header block before it reads the file: the
/// point count times the point record length must fit in the bytes after the header (a lying
/// count would make it allocate for points the file does not hold), and the scale factors must be
/// finite and non-zero (a zero scale maps every point to the offset). Compressed (LAZ) points are
/// refused.
fn check_las_header(path: &Path) -> Result<()> {
    use std::io::Read;
    let mut file =
        std::fs::File::open(path).map_err(|e| Error::input(path, format!("cannot open: {e}")))?;
    let file_len = file
        .metadata()
        .map_err(|e| Error::input(path, format!("cannot read: {e}")))?
        .len();
    let mut header = Vec::with_capacity(375);
    file.by_ref()
        .take(375)
        .read_to_end(&mut header)
        .map_err(|e| Error::input(path, format!("cannot read: {e}")))?;
    if header.len() < 227 || &header[..4] != b"LASF" {
        return Err(Error::input(
            path,
            "not a LAS file (expected the signature LASF and a public header block of at least 227 bytes)",
        ));
    }
    let u16_at = |at: usize| u16::from_le_bytes([header[at], header[at + 1]]);
    let u32_at = |at: usize| u32::from_le_bytes(header[at..at + 4].try_into().unwrap_or_default());
    let u64_at = |at: usize| u64::from_le_bytes(header[at..at + 8].try_into().unwrap_or_default());
    let f64_at = |at: usize| f64::from_le_bytes(header[at..at + 8].try_into().unwrap_or_default());
    for (axis, at) in [("x", 131), ("y", 139), ("z", 147)] {
        let scale = f64_at(at);
        if !scale.is_finite() || scale == 0.0 {
            return Err(Error::input(
                path,
                format!(
                    "header field {axis} scale factor is {scale} (expected a finite, non-zero scale, e.g. 0.001)"
                ),
            ));
        }
        let offset = f64_at(at + 24);
        if !offset.is_finite() {
            return Err(Error::input(
                path,
                format!("header field {axis} offset is {offset} (expected a finite offset)"),
            ));
        }
    }
    // The crate (without its laszip feature) refuses compressed points, but only after multiplying
    // their unchecked count by the record length: refuse them here.
    let compressed = header[104] & 0x80 != 0;
    if compressed {
        return Err(laz_refused(path));
    }
    let point_data_offset = u64::from(u32_at(96));
    let record_length = u64::from(u16_at(105));
    let mut counts = vec![("legacy number of point records", u64::from(u32_at(107)))];
    if header.len() >= 255 && (header[24], header[25]) >= (1, 4) {
        counts.push(("number of point records", u64_at(247)));
    }
    let room = file_len.saturating_sub(point_data_offset);
    for (field, count) in counts {
        if count
            .checked_mul(record_length)
            .is_none_or(|bytes| bytes > room)
        {
            return Err(Error::input(
                path,
                format!(
                    "header field {field} is {count}, but {count} records of {record_length} bytes do not fit in the {room} bytes after the point data offset {point_data_offset} (expected the count of the points the file holds)"
                ),
            ));
        }
    }
    // LAS 1.4: the crate reads the first extended VLR and allocates the length it declares.
    if header.len() >= 247 && (header[24], header[25]) >= (1, 4) {
        let (start, count) = (u64_at(235), u32_at(243));
        if start > 0 && count > 0 {
            check_evlr(path, &mut file, start, file_len)?;
        }
    }
    Ok(())
}

/// Checks that the extended VLR at byte `start` (a 60-byte header whose length field is at byte
/// 20 of it, then that many bytes) lies inside the file.
fn check_evlr(path: &Path, file: &mut std::fs::File, start: u64, file_len: u64) -> Result<()> {
    use std::io::{Read, Seek, SeekFrom};
    const EVLR_HEADER: u64 = 60;
    let outside = |what: String| {
        Error::input(
            path,
            format!(
                "header field start of first extended VLR is {start}, but {what} (expected an extended VLR inside the file)"
            ),
        )
    };
    if start
        .checked_add(EVLR_HEADER)
        .is_none_or(|end| end > file_len)
    {
        return Err(outside(format!(
            "its {EVLR_HEADER}-byte header does not fit in the file's {file_len} bytes"
        )));
    }
    let mut length = [0u8; 8];
    file.seek(SeekFrom::Start(start + 20))
        .and_then(|_| file.read_exact(&mut length))
        .map_err(|e| Error::input(path, format!("cannot read: {e}")))?;
    let length = u64::from_le_bytes(length);
    if length > file_len - start - EVLR_HEADER {
        return Err(outside(format!(
            "it declares {length} bytes of data where {} follow",
            file_len - start - EVLR_HEADER
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{Distortion, Intrinsics};

    fn camera(distortion: Distortion) -> Camera {
        Camera {
            name: "C".into(),
            width: 64,
            height: 48,
            intrinsics: Intrinsics {
                fx: 50.0,
                fy: 50.0,
                cx: 31.5,
                cy: 23.5,
            },
            distortion,
            T_ego_from_camera: Rigid3::identity().to_rows(),
        }
    }

    #[test]
    fn a_view_sees_points_inside_its_image_in_front_of_it() {
        let camera = camera(Distortion::none());
        let view = View {
            T_camera_from_world: Rigid3::identity(),
            camera: &camera,
        };
        assert!(view.sees(&Vec3::new(0.0, 0.0, 5.0)));
        assert!(!view.sees(&Vec3::new(0.0, 0.0, -5.0)), "behind the camera");
        // u = 50·x/z + 31.5 reaches the right edge 63.5 at x/z = 0.64.
        assert!(view.sees(&Vec3::new(0.639 * 10.0, 0.0, 10.0)));
        assert!(!view.sees(&Vec3::new(0.641 * 10.0, 0.0, 10.0)));
        // and the left edge −0.5 at x/z = −0.64.
        assert!(view.sees(&Vec3::new(-0.639 * 10.0, 0.0, 10.0)));
        assert!(!view.sees(&Vec3::new(-0.641 * 10.0, 0.0, 10.0)));
    }

    #[test]
    fn distortion_moves_points_and_never_folds_far_points_back() {
        let barrel = camera(Distortion {
            model: DistortionModel::Opencv,
            coefficients: vec![-0.3, 0.0, 0.0, 0.0],
        });
        let (x, _) = distort(&barrel, 0.5, 0.0).unwrap();
        assert!((x - 0.5 * (1.0 - 0.3 * 0.25)).abs() < 1e-15);
        let view = View {
            T_camera_from_world: Rigid3::identity(),
            camera: &barrel,
        };
        assert!(view.sees(&Vec3::new(0.5, 0.0, 1.0)));
        // At x/z = 1.5 the polynomial has folded: 1.5·(1 − 0.3·2.25) = 0.49 would land inside.
        assert!(!view.sees(&Vec3::new(1.5, 0.0, 1.0)));
        assert!(!view.sees(&Vec3::new(3.0, 0.0, 1.0)));
        assert_eq!(nearest_first(2, 5), vec![2, 1, 3, 0, 4]);
    }
}
