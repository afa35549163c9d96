//! The per-point truth error of a synthetic scene's map (DESIGN.md §7): each map point against the
//! true surface point of the pixel it came from — that pixel's ground-truth z-depth, unprojected
//! along its ray with the scene's true (pinhole) intrinsics and the true pose of its camera in its
//! frame — after the evaluation's alignment, which carries the map into the ground truth's world.
//! It is what a user of the map wants to know, and unlike the nearest-neighbour metrics it cannot
//! be improved by points that happen to land near some other surface.
//!
//! The map's points are re-derived by the walk over the run's windows that fused `map.ply`
//! ([`crate::run::for_each_fused_image`]), one pass, so that every point keeps its window, image
//! and pixel. Network pixels sit on the scene image as the model's preprocessing put them: for a
//! model that records each image's intrinsics in the image's own pixels (`run.json`'s window
//! `intrinsics`, the ONNX models) through `K_image · K_network⁻¹`, the resize, crop and padding in
//! one affine map; otherwise (the simulated model, imported predictions) as the whole image
//! resized to the network size, pixel centres onto pixel centres. The depth is the nearest image
//! pixel's.

use std::collections::HashMap;
use std::path::Path;

use indicatif::ProgressBar;
use rayon::prelude::*;

use super::geometry::TruthError;
use super::ground_truth;
use crate::error::{Error, Result};
use crate::geom::{Mat3, Rigid3, Sim3, Vec3};
use crate::run::{ALIGNMENT, Alignment, RunManifest, WINDOWS_DIR, for_each_fused_image};
use crate::scene::{Camera, Frame, Scene, read_depth_map};
use crate::window::window_file_name;

/// `image position = image_from_network · (u, v, 1)` for the whole image resized to
/// `network_width × network_height`: pixel centres map onto pixel centres,
/// `x + ½ = (u + ½) · image_width / network_width`.
pub fn resized_image_from_network(
    camera: &Camera,
    network_width: usize,
    network_height: usize,
) -> Mat3 {
    let sx = camera.width as f64 / network_width as f64;
    let sy = camera.height as f64 / network_height as f64;
    Mat3::new(
        sx,
        0.0,
        0.5 * sx - 0.5,
        0.0,
        sy,
        0.5 * sy - 0.5,
        0.0,
        0.0,
        1.0,
    )
}

/// One image's true surface: its ground-truth depth map, camera and pose, and where its network
/// pixels fall on the image.
pub struct TrueSurface<'a> {
    /// The scene camera (true intrinsics, image size).
    pub camera: &'a Camera,
    /// Ground-truth z-depth, metres, `camera.height × camera.width` row by row (0 = nothing).
    pub depth_m: &'a [f32],
    /// The camera's true pose in the ground-truth world at this image.
    pub T_world_from_camera: Rigid3,
    /// Network pixel `(u, v, 1)` to image position (affine).
    pub image_from_network: Mat3,
    /// The network width `W` of the pixel indices `v·W + u`.
    pub network_width: usize,
}

impl TrueSurface<'_> {
    /// The true surface point (ground-truth world, metres) seen by network pixel `pixel`
    /// (`v·W + u`): on the ray of its image position at the depth of the nearest image pixel;
    /// `None` where that pixel lies outside the image or has no valid depth.
    pub fn point(&self, pixel: u32) -> Option<Vec3> {
        let (u, v) = (
            (pixel as usize % self.network_width) as f64,
            (pixel as usize / self.network_width) as f64,
        );
        let position = self.image_from_network * Vec3::new(u, v, 1.0);
        let (x, y) = (position.x, position.y);
        let (column, row) = (x.round(), y.round());
        let (width, height) = (self.camera.width as f64, self.camera.height as f64);
        if !(column >= 0.0 && column < width && row >= 0.0 && row < height) {
            return None;
        }
        let depth_m = *self
            .depth_m
            .get(row as usize * self.camera.width as usize + column as usize)?
            as f64;
        if !(depth_m > 0.0 && depth_m.is_finite()) {
            return None;
        }
        let k = &self.camera.intrinsics;
        let point_in_camera = Vec3::new(
            depth_m * (x - k.cx) / k.fx,
            depth_m * (y - k.cy) / k.fy,
            depth_m,
        );
        Some(self.T_world_from_camera.transform_point(&point_in_camera))
    }
}

/// Distances from map points to their true surface points, accumulated image by image.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TruthErrors {
    /// One distance per scored point, metres.
    pub distances_m: Vec<f64>,
    /// Points whose pixel had no valid true depth.
    pub skipped_points: usize,
}

impl TruthErrors {
    /// Adds the points of one image: `points_in_world` (xyz triples in the run's world) from
    /// `pixels` of `surface`, carried into the ground truth's world by `T_gt_from_world`.
    pub fn add_image(
        &mut self,
        surface: &TrueSurface<'_>,
        T_gt_from_world: &Sim3,
        points_in_world: &[f32],
        pixels: &[u32],
    ) {
        let distances: Vec<Option<f64>> = points_in_world
            .par_chunks_exact(3)
            .zip(pixels.par_iter())
            .map(|(p, &pixel)| {
                let truth = surface.point(pixel)?;
                let point = T_gt_from_world.transform_point(&Vec3::new(
                    p[0] as f64,
                    p[1] as f64,
                    p[2] as f64,
                ));
                Some((point - truth).norm())
            })
            .collect();
        let scored = distances.iter().flatten().count();
        self.skipped_points += distances.len() - scored;
        self.distances_m.extend(distances.into_iter().flatten());
    }

    /// Mean and median of the distances (the median of an even count is the mean of the middle
    /// two); `None` when no point was scored.
    pub fn summary(mut self) -> Option<TruthError> {
        let n = self.distances_m.len();
        if n == 0 {
            return None;
        }
        let mean_m = self.distances_m.iter().sum::<f64>() / n as f64;
        let (below, &mut middle, _) = self
            .distances_m
            .select_nth_unstable_by(n / 2, f64::total_cmp);
        let median_m = if n % 2 == 1 {
            middle
        } else {
            let lower = below.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            0.5 * (lower + middle)
        };
        Some(TruthError {
            mean_m,
            median_m,
            points: n,
            skipped_points: self.skipped_points,
        })
    }
}

/// The truth error of a run's map, its points re-derived from the window cache and carried by
/// `T_gt_from_world` (the evaluation's alignment). `None`, with the reason in `notes`, where it
/// cannot be computed: the scene has no depth maps for the run's images, the run has no alignment
/// state or window cache (not a `talo reconstruct` run), or the windows fuse another number of
/// points than the `map_points` of `map.ply` (a map from elsewhere).
pub fn run_truth_error(
    run_dir: &Path,
    manifest: &RunManifest,
    scene: &Scene,
    scene_dir: &Path,
    T_gt_from_world: &Sim3,
    map_points: usize,
    notes: &mut Vec<String>,
) -> Result<Option<TruthError>> {
    fn skip(notes: &mut Vec<String>, why: String) -> Result<Option<TruthError>> {
        notes.push(format!("{why}: truth error not evaluated"));
        Ok(None)
    }
    let frames: HashMap<u32, &Frame> = scene.frames.iter().map(|f| (f.index, f)).collect();
    let lacking = manifest.frames.iter().find_map(|index| {
        let frame = frames.get(index)?;
        frame
            .samples
            .iter()
            .find(|s| manifest.cameras.contains(&s.camera) && s.depth.is_none())
            .map(|s| (frame.index, s.camera.clone()))
    });
    if let Some((frame, camera)) = lacking {
        return skip(
            notes,
            format!(
                "the scene {} has no ground-truth depth map for frame {frame} camera {camera:?} (synthetic scenes have them)",
                scene_dir.display()
            ),
        );
    }
    if !run_dir.join(ALIGNMENT).exists() {
        return skip(
            notes,
            format!(
                "no {}: the map's points cannot be traced to their pixels",
                run_dir.join(ALIGNMENT).display()
            ),
        );
    }
    let alignment = Alignment::read(run_dir)?;
    let window_path = |k: usize| run_dir.join(WINDOWS_DIR).join(window_file_name(k));
    if let Some(k) = (0..alignment.windows.len()).find(|&k| !window_path(k).exists()) {
        return skip(
            notes,
            format!(
                "no {}: the map's points cannot be traced to their pixels",
                window_path(k).display()
            ),
        );
    }
    let by_intrinsics = manifest.windows.iter().any(|w| !w.intrinsics.is_empty());
    let simulated = manifest
        .model
        .as_ref()
        .is_some_and(|m| m.source == "simulated");
    if !by_intrinsics && !simulated {
        notes.push(
            "truth error: the predictions' network pixels are taken as the whole image resized to the network size, as the simulated model makes them".into(),
        );
    }

    let manifest_path = run_dir.join(crate::run::RUN_MANIFEST);
    let mut errors = TruthErrors::default();
    let mut fused_points = 0;
    for_each_fused_image(
        &alignment,
        |k| alignment.read_sparse_window(run_dir, k, None),
        &ProgressBar::hidden(),
        |image| {
            let (prediction, s) = (image.prediction, image.image);
            let (frame_index, camera_index) = (prediction.frame[s], prediction.camera[s]);
            let no_image = || {
                Error::input(
                    &manifest_path,
                    format!(
                        "window {}: frame {frame_index} camera {camera_index} is not an image of the scene {}",
                        image.window,
                        scene_dir.display()
                    ),
                )
            };
            let camera = scene
                .cameras
                .get(camera_index as usize)
                .ok_or_else(no_image)?;
            let frame = frames.get(&frame_index).ok_or_else(no_image)?;
            let sample = frame
                .samples
                .iter()
                .find(|x| x.camera == camera.name)
                .ok_or_else(no_image)?;
            let Some(depth) = &sample.depth else {
                return Err(no_image());
            };
            let depth_m = read_depth_map(&scene_dir.join(depth), camera)?;
            let K_network = prediction.K[s];
            let recorded = manifest
                .windows
                .get(image.window)
                .and_then(|w| w.intrinsics.get(s));
            let image_from_network = match recorded {
                Some(k) => {
                    let K_image = Mat3::new(k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0);
                    let K_network_inverse = K_network.try_inverse().ok_or_else(|| {
                        Error::input(&window_path(image.window), format!("image {s}: singular K"))
                    })?;
                    K_image * K_network_inverse
                }
                None => resized_image_from_network(camera, prediction.width, prediction.height),
            };
            let surface = TrueSurface {
                camera,
                depth_m: &depth_m,
                T_world_from_camera: ground_truth::T_world_from_camera(frame, camera),
                image_from_network,
                network_width: prediction.width,
            };
            errors.add_image(
                &surface,
                T_gt_from_world,
                image.points_in_world,
                image.pixels,
            );
            fused_points += image.pixels.len();
            Ok(())
        },
    )?;
    if fused_points != map_points {
        return skip(
            notes,
            format!(
                "the run's windows fuse {fused_points} points but map.ply has {map_points} (a map made otherwise)"
            ),
        );
    }
    let skipped_points = errors.skipped_points;
    match errors.summary() {
        Some(summary) => Ok(Some(summary)),
        None => skip(
            notes,
            format!(
                "none of the map's {skipped_points} points has a pixel with a valid true depth"
            ),
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::testing::*;
    use crate::scene::{Distortion, Intrinsics};

    fn camera() -> Camera {
        Camera {
            name: "FRONT".into(),
            width: 8,
            height: 6,
            intrinsics: Intrinsics {
                fx: 7.0,
                fy: 6.5,
                cx: 3.4,
                cy: 2.6,
            },
            distortion: Distortion::none(),
            T_ego_from_camera: Rigid3::identity().to_rows(),
        }
    }

    /// What an exact depth-and-camera model predicts at network pixel (u, v) of an image resized
    /// to `width × height`, the simulated model's way: the network intrinsics of the resize, the
    /// depth of the nearest image pixel, unprojected through the network intrinsics.
    fn exact_prediction(
        camera: &Camera,
        depth_m: &[f32],
        T_world_from_camera: &Rigid3,
        (width, height): (usize, usize),
        (u, v): (usize, usize),
    ) -> Option<Vec3> {
        let (sx, sy) = (
            width as f64 / camera.width as f64,
            height as f64 / camera.height as f64,
        );
        let k = camera.intrinsics;
        let (fx, fy) = (k.fx * sx, k.fy * sy);
        let (cx, cy) = ((k.cx + 0.5) * sx - 0.5, (k.cy + 0.5) * sy - 0.5);
        let nearest = |p: usize, s: f64, limit: u32| {
            (((p as f64 + 0.5) / s - 0.5).round().max(0.0) as usize).min(limit as usize - 1)
        };
        let (column, row) = (nearest(u, sx, camera.width), nearest(v, sy, camera.height));
        let d = depth_m[row * camera.width as usize + column] as f64;
        (d > 0.0).then(|| {
            T_world_from_camera.transform_point(&Vec3::new(
                d * (u as f64 - cx) / fx,
                d * (v as f64 - cy) / fy,
                d,
            ))
        })
    }

    #[test]
    fn true_surface_points_are_what_an_exact_model_predicts_for_down_and_upsampled_networks() {
        let mut rng = rng(60);
        let camera = camera();
        let mut depth_m: Vec<f32> = (0..48).map(|i| 2.0 + 0.25 * i as f32).collect();
        depth_m[13] = 0.0; // sky
        let T_world_from_camera =
            Rigid3::new(random_rotation(&mut rng), random_vector(&mut rng, 5.0));
        for (width, height) in [(4, 3), (16, 12), (5, 4)] {
            let surface = TrueSurface {
                camera: &camera,
                depth_m: &depth_m,
                T_world_from_camera,
                image_from_network: resized_image_from_network(&camera, width, height),
                network_width: width,
            };
            let mut skipped = 0;
            for v in 0..height {
                for u in 0..width {
                    let expected = exact_prediction(
                        &camera,
                        &depth_m,
                        &T_world_from_camera,
                        (width, height),
                        (u, v),
                    );
                    let found = surface.point((v * width + u) as u32);
                    match (found, expected) {
                        (Some(a), Some(b)) => assert!((a - b).norm() < 1e-9, "{a} vs {b}"),
                        (None, None) => skipped += 1,
                        other => panic!("({u}, {v}) at {width}×{height}: {other:?}"),
                    }
                }
            }
            // Only the sky pixel has no depth: at most the 2×2 network pixels of the upsampling.
            assert!(skipped <= 4, "{skipped} at {width}×{height}");
            if (width, height) == (16, 12) {
                assert_eq!(skipped, 4, "the sky is skipped");
            }
        }
    }

    #[test]
    fn truth_errors_equal_brute_force_mean_and_median_and_count_the_skipped() {
        let mut rng = rng(61);
        let camera = camera();
        let depth_m: Vec<f32> = (0..48)
            .map(|i| {
                if i % 7 == 0 {
                    0.0
                } else {
                    3.0 + 0.1 * i as f32
                }
            })
            .collect();
        let T_world_from_camera =
            Rigid3::new(random_rotation(&mut rng), random_vector(&mut rng, 5.0));
        let surface = TrueSurface {
            camera: &camera,
            depth_m: &depth_m,
            T_world_from_camera,
            image_from_network: resized_image_from_network(&camera, 8, 6),
            network_width: 8,
        };
        // The map in another frame: the evaluation's similarity carries it onto the ground truth.
        let T_gt_from_world = Sim3 {
            scale: 2.0,
            rotation: random_rotation(&mut rng),
            translation: random_vector(&mut rng, 3.0),
        };
        let T_world_from_gt = T_gt_from_world.inverse();
        let pixels: Vec<u32> = (0..48).filter(|i| i % 3 != 0).collect();
        let mut expected = Vec::new();
        let mut points = Vec::new();
        for &pixel in &pixels {
            let (u, v) = (pixel as f64 % 8.0, (pixel / 8) as f64);
            let d = depth_m[pixel as usize] as f64;
            let offset = random_vector(&mut rng, 0.2);
            // At the same resolution the true point is the pixel's own unprojection.
            let k = camera.intrinsics;
            let truth = T_world_from_camera.transform_point(&Vec3::new(
                d * (u - k.cx) / k.fx,
                d * (v - k.cy) / k.fy,
                d,
            ));
            let point = T_world_from_gt.transform_point(&(truth + offset));
            points.extend([point.x as f32, point.y as f32, point.z as f32]);
            if d > 0.0 {
                let stored = Vec3::new(
                    point.x as f32 as f64,
                    point.y as f32 as f64,
                    point.z as f32 as f64,
                );
                expected.push((T_gt_from_world.transform_point(&stored) - truth).norm());
            }
        }
        let mut errors = TruthErrors::default();
        errors.add_image(&surface, &T_gt_from_world, &points, &pixels);
        let summary = errors.summary().unwrap();
        let mean = expected.iter().sum::<f64>() / expected.len() as f64;
        let mut sorted = expected.clone();
        sorted.sort_by(f64::total_cmp);
        let n = sorted.len();
        let median = if n % 2 == 1 {
            sorted[n / 2]
        } else {
            0.5 * (sorted[n / 2 - 1] + sorted[n / 2])
        };
        assert_eq!(summary.points, n);
        assert_eq!(summary.skipped_points, pixels.len() - n);
        assert!(summary.skipped_points > 0, "the sky pixels are skipped");
        assert!(
            (summary.mean_m - mean).abs() < 1e-12,
            "{summary:?} vs {mean}"
        );
        assert!(
            (summary.median_m - median).abs() < 1e-12,
            "{summary:?} vs {median}"
        );
        assert!(mean > 0.1, "the offsets are measured");
        // An odd count: the middle value itself.
        let odd = TruthErrors {
            distances_m: vec![3.0, 1.0, 2.0],
            skipped_points: 0,
        };
        assert_eq!(odd.summary().unwrap().median_m, 2.0);
        assert!(TruthErrors::default().summary().is_none());
    }
}
