//! The run folder's outputs, derived from the alignment state and the cached window predictions
//! (so `talo reconstruct` and `talo export` make them alike): `trajectory.tum` (the reference
//! camera, each frame's pose from the window that owns it), `cameras/<camera>.tum` (every camera:
//! the reference pose composed with its rig transform) and `map.ply` (the confident points of
//! every window's owned frames, placed and deformed), and the walk over the fused images that
//! defines the map ([`for_each_fused_image`]), which the evaluation's truth error repeats.

use std::path::Path;

use indicatif::ProgressBar;

use super::Alignment;
use super::cache::for_each_prefetched;
use super::ply::{PlyLayout, PlyStream, PlyVertex};
use super::tum::{TumPose, timestamp_s_from_ns, write_tum};
use crate::error::{Error, Result};
use crate::geom::Rigid3;
use crate::scene::Scene;
use crate::window::WindowPrediction;

/// Grey for points of predictions made without their images.
const NO_COLOUR: [u8; 3] = [160, 160, 160];

/// One image's share of the fused map, as [`for_each_fused_image`] hands it out.
pub struct FusedImage<'a> {
    /// Position `k` of the window in the schedule.
    pub window: usize,
    /// The window's own prediction.
    pub prediction: &'a WindowPrediction,
    /// The image's position `s` in the window (an image of a frame the window owns).
    pub image: usize,
    /// The image's fused points in the world (placed and deformed), xyz triples.
    pub points_in_world: &'a [f32],
    /// The network pixel index `v·W + u` of each point.
    pub pixels: &'a [u32],
}

/// Reads the `alignment.windows.len()` windows back through `load` and calls `each` for every
/// image of the frames each window owns, in the order `map.ply` holds their points: the one walk
/// that defines the fused map, for the outputs and for whoever needs each point's origin.
pub fn for_each_fused_image(
    alignment: &Alignment,
    load: impl FnMut(usize) -> Result<WindowPrediction>,
    progress: &ProgressBar,
    mut each: impl FnMut(FusedImage<'_>) -> Result<()> + Send,
) -> Result<()> {
    progress.set_length(alignment.windows.len() as u64);
    // Each window is read while the previous one is warped.
    for_each_prefetched(alignment.windows.len(), load, |k, prediction| {
        let window = &alignment.windows[k];
        let owned: Vec<usize> = (0..prediction.len())
            .filter(|&s| window.owned_frames.contains(&prediction.frame[s]))
            .collect();
        let warped = window.world_points_of(&prediction, &owned, alignment.lattice_spacing);
        for (s, (points, pixels)) in owned.into_iter().zip(warped) {
            each(FusedImage {
                window: k,
                prediction: &prediction,
                image: s,
                points_in_world: &points,
                pixels: &pixels,
            })?;
        }
        progress.inc(1);
        Ok(())
    })
}

/// Writes `trajectory.tum`, `cameras/<camera>.tum` for every camera in `cameras` (scene indices)
/// and `map.ply` into `run_dir`, with the scene's timestamps, reading the `alignment.windows.len()`
/// windows back through `load`. The map goes to its file image by image (memory does not grow
/// with it); the trajectories are written once it is complete, and the map last.
pub fn write_outputs(
    run_dir: &Path,
    scene: &Scene,
    cameras: &[u32],
    alignment: &Alignment,
    load: impl FnMut(usize) -> Result<WindowPrediction>,
    progress: &ProgressBar,
) -> Result<()> {
    let map_path = run_dir.join("map.ply");
    let mut map = PlyStream::beside(&map_path, PlyLayout::MAP)?;
    let mut reference: Vec<(u32, Rigid3)> = Vec::new();
    for_each_fused_image(alignment, load, progress, |image| {
        let (prediction, s) = (image.prediction, image.image);
        if prediction.camera[s] == alignment.reference_camera {
            let window = &alignment.windows[image.window];
            reference.push((
                prediction.frame[s],
                alignment.T_world_from_reference(window, prediction, s),
            ));
        }
        let offset = s * prediction.height * prediction.width;
        map.extend(
            image
                .points_in_world
                .chunks_exact(3)
                .zip(image.pixels)
                .map(|(p, &i)| {
                    let i = offset + i as usize;
                    let rgb = prediction.rgb.as_ref().map_or(NO_COLOUR, |rgb| {
                        [rgb[3 * i], rgb[3 * i + 1], rgb[3 * i + 2]]
                    });
                    PlyVertex {
                        position: [p[0] as f64, p[1] as f64, p[2] as f64],
                        rgb,
                        confidence: prediction.conf[i],
                        ..PlyVertex::default()
                    }
                }),
        )
    })?;
    reference.sort_by_key(|(frame, _)| *frame);

    let timestamp = |frame: u32| {
        scene.frames.iter().find(|f| f.index == frame).map(|f| timestamp_s_from_ns(f.timestamp_ns)).ok_or_else(|| {
            Error::Input(format!("{}: the run has frame {frame}, which the scene does not (expected the run's own scene)", scene.source.id))
        })
    };
    let trajectory = |rig: Rigid3| -> Result<Vec<TumPose>> {
        reference
            .iter()
            .map(|&(frame, T_world_from_reference)| {
                Ok(TumPose::new(
                    timestamp(frame)?,
                    T_world_from_reference * rig,
                ))
            })
            .collect()
    };
    write_tum(
        &run_dir.join("trajectory.tum"),
        &trajectory(Rigid3::identity())?,
    )?;
    for &camera in cameras {
        let name = &scene.cameras[camera as usize].name;
        write_tum(
            &run_dir.join("cameras").join(format!("{name}.tum")),
            &trajectory(alignment.rig_transform(camera))?,
        )?;
    }
    map.stage(&map_path)?.commit()
}
