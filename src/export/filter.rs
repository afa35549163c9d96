//! The filters shared by the point outputs: a frame range, a camera subset, a maximum depth, a
//! confidence percentile, and the voxel grid (one point per voxel, position, colour and confidence
//! averaged).

use std::str::FromStr;

use super::{CameraSelection, ExportCloud};
use crate::error::{Error, Result};
use crate::geom::{CellMap, Vec3, floor_i64};
use crate::scene::Scene;

/// A half-open range of scene frame indices, `A..B` (`A..`, `..B` and `..` leave an end open).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FrameRange {
    pub start: Option<u32>,
    /// Exclusive.
    pub end: Option<u32>,
}

impl FrameRange {
    pub fn contains(&self, frame: u32) -> bool {
        self.start.is_none_or(|a| frame >= a) && self.end.is_none_or(|b| frame < b)
    }
}

impl FromStr for FrameRange {
    type Err = String;

    fn from_str(text: &str) -> std::result::Result<FrameRange, String> {
        let Some((a, b)) = text.split_once("..") else {
            return Err(format!(
                "expected a frame range A..B (e.g. 10..30, 10.., ..), got `{text}`"
            ));
        };
        let end = |t: &str| -> std::result::Result<Option<u32>, String> {
            if t.is_empty() {
                Ok(None)
            } else {
                t.parse()
                    .map(Some)
                    .map_err(|_| format!("expected a frame index, got `{t}` in `{text}`"))
            }
        };
        let range = FrameRange {
            start: end(a)?,
            end: end(b)?,
        };
        if let (Some(a), Some(b)) = (range.start, range.end)
            && b <= a
        {
            return Err(format!(
                "`{text}` selects no frames (expected A..B with A < B; B is exclusive)"
            ));
        }
        Ok(range)
    }
}

/// The point filters, all off by default.
#[derive(Clone, Debug, Default)]
pub struct PointFilter {
    /// One point per voxel of this size, metres (world units).
    pub voxel_m: Option<f64>,
    /// Keep the points at or above this percentile (0–100) of each window's confidences instead of
    /// the run's own threshold.
    pub min_conf_percentile: Option<f64>,
    pub frames: FrameRange,
    /// Cameras whose points are kept (`Reference` = every camera here).
    pub cameras: CameraSelection,
    /// Drop points farther than this along the camera's optical axis, metres (after the window's
    /// scale).
    pub max_depth_m: Option<f64>,
}

impl PointFilter {
    /// Scene camera indices whose points are kept, out of the run's `cameras`.
    pub fn camera_indices(&self, scene: &Scene, cameras: &[u32]) -> Result<Vec<u32>> {
        match &self.cameras {
            CameraSelection::Reference | CameraSelection::All => Ok(cameras.to_vec()),
            CameraSelection::Named(names) => named_cameras(scene, cameras, names),
        }
    }
}

/// The scene indices of the cameras called `names`, which must be among the run's `cameras`.
pub fn named_cameras(scene: &Scene, cameras: &[u32], names: &[String]) -> Result<Vec<u32>> {
    let used = || {
        cameras
            .iter()
            .map(|&c| scene.cameras[c as usize].name.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    };
    names
        .iter()
        .map(|name| {
            cameras
                .iter()
                .copied()
                .find(|&c| &scene.cameras[c as usize].name == name)
                .ok_or_else(|| {
                    Error::Input(format!(
                        "--cameras: the run has no camera `{name}` (expected one of: all, {})",
                        used()
                    ))
                })
        })
        .collect()
}

/// One point per occupied voxel of size `voxel_m`, taken as the points come: the mean position,
/// colour and confidence of its points, the frame and camera of its first point; voxels in the
/// order of their first point. Memory grows with the voxels, not with the points.
pub struct VoxelGrid {
    voxel_m: f64,
    index: CellMap<usize>,
    sums: Vec<VoxelSum>,
}

struct VoxelSum {
    position: Vec3,
    rgb: [u32; 3],
    confidence: f64,
    count: u32,
    frame: u32,
    camera: u32,
}

impl VoxelGrid {
    /// A grid of voxels of `voxel_m` (positive).
    pub fn new(voxel_m: f64) -> VoxelGrid {
        VoxelGrid {
            voxel_m,
            index: CellMap::default(),
            sums: Vec::new(),
        }
    }

    pub fn add(&mut self, points: &ExportCloud) {
        let rgb = points.cloud.rgb.as_deref();
        let confidence = points.cloud.confidence.as_deref();
        for (i, p) in points.cloud.positions.iter().enumerate() {
            let key = [p.x, p.y, p.z].map(|x| floor_i64(x / self.voxel_m));
            let sums = &mut self.sums;
            let k = *self.index.entry(key).or_insert_with(|| {
                sums.push(VoxelSum {
                    position: Vec3::zeros(),
                    rgb: [0; 3],
                    confidence: 0.0,
                    count: 0,
                    frame: points.frame[i],
                    camera: points.camera[i],
                });
                sums.len() - 1
            });
            let sum = &mut sums[k];
            sum.position += p;
            if let Some(c) = rgb.map(|c| c[i]) {
                for (s, v) in sum.rgb.iter_mut().zip(c) {
                    *s += v as u32;
                }
            }
            sum.confidence += confidence.map_or(0.0, |c| c[i] as f64);
            sum.count += 1;
        }
    }

    /// The voxels' points.
    pub fn finish(self) -> ExportCloud {
        let mut out = ExportCloud::with_capacity(self.sums.len());
        for sum in &self.sums {
            let n = sum.count as f64;
            let mean_rgb = sum.rgb.map(|c| ((c as f64 / n).round()) as u8);
            out.push(
                sum.position / n,
                mean_rgb,
                (sum.confidence / n) as f32,
                sum.frame,
                sum.camera,
            );
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_ranges_parse_with_open_ends() {
        let r: FrameRange = "2..5".parse().unwrap();
        assert!(!r.contains(1) && r.contains(2) && r.contains(4) && !r.contains(5));
        assert!("..".parse::<FrameRange>().unwrap().contains(1_000_000));
        assert!("3..".parse::<FrameRange>().unwrap().contains(3));
        assert!("x..2".parse::<FrameRange>().is_err() && "7".parse::<FrameRange>().is_err());
    }

    #[test]
    fn voxels_average_position_and_colour() {
        let mut cloud = ExportCloud::with_capacity(3);
        cloud.push(Vec3::new(0.1, 0.1, 0.1), [0, 0, 0], 1.0, 0, 0);
        cloud.push(Vec3::new(0.3, 0.3, 0.3), [100, 200, 255], 3.0, 1, 1);
        cloud.push(Vec3::new(1.5, 0.1, 0.1), [9, 9, 9], 1.0, 2, 0);
        let mut grid = VoxelGrid::new(1.0);
        grid.add(&cloud);
        let out = grid.finish();
        assert_eq!(out.len(), 2);
        assert!((out.cloud.positions[0] - Vec3::new(0.2, 0.2, 0.2)).norm() < 1e-12);
        assert_eq!(out.cloud.rgb.as_ref().unwrap()[0], [50, 100, 128]);
        assert_eq!(out.cloud.confidence.as_ref().unwrap()[0], 2.0);
        assert_eq!(
            (out.frame.clone(), out.camera.clone()),
            (vec![0, 2], vec![0, 0])
        );
        // Taken in parts, as the export streams them, the points make the same voxels.
        let mut parts = VoxelGrid::new(1.0);
        for i in 0..cloud.len() {
            let mut one = ExportCloud::with_capacity(1);
            one.push(
                cloud.cloud.positions[i],
                cloud.cloud.rgb.as_ref().unwrap()[i],
                cloud.cloud.confidence.as_ref().unwrap()[i],
                cloud.frame[i],
                cloud.camera[i],
            );
            parts.add(&one);
        }
        let parts = parts.finish();
        assert_eq!(parts.cloud, out.cloud);
        assert_eq!((parts.frame, parts.camera), (out.frame, out.camera));
    }
}
