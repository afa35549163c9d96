//! The run folder's outputs: `trajectory.tum` (the reference camera, each frame's pose from the
//! windows that predicted it, [`Alignment::reference_poses`]), `cameras/<camera>.tum` (every
//! camera: the reference pose composed with its rig transform) and `map.ply` (the confident points of every window's owned frames, placed and
//! deformed), written by `talo reconstruct` as the alignment goes ([`RunOutputs`]); and the walk
//! over the fused images that defines the map ([`for_each_fused_image`]), which re-derives it from
//! the alignment state and the cached predictions for `talo export` and the evaluation's truth
//! error, point for point as `talo reconstruct` wrote it.

use std::collections::VecDeque;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use indicatif::ProgressBar;
use rayon::prelude::*;

use super::alignment::deform;
use super::cache::for_each_prefetched;
use super::ply::{PlyLayout, PlyStream, PlyVertex};
use super::tum::{TumPose, timestamp_s_from_ns, write_tum};
use super::{Alignment, WindowAlignment};
use crate::atomic;
use crate::error::{Error, Result};
use crate::geom::{Rigid3, ThinPlateSpline};
use crate::scene::Scene;
use crate::window::{SparsePixels, SparseWindow, WindowPrediction};

/// One image's share of the fused map, as [`for_each_fused_image`] hands it out.
pub struct FusedImage<'a> {
    /// Position `k` of the window in the schedule.
    pub window: usize,
    /// The window's images and poses (without pixel arrays).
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
    mut load: impl FnMut(usize) -> Result<SparseWindow>,
    progress: &ProgressBar,
    mut each: impl FnMut(FusedImage<'_>) -> Result<()> + Send,
) -> Result<()> {
    progress.set_length(alignment.windows.len() as u64);
    // Each window is read while the previous one is warped.
    let load = |k| load(k).map(Some);
    for_each_prefetched(alignment.windows.len(), load, |k, mut read, read_next| {
        read_next();
        let window = &alignment.windows[k];
        read.pixels.retain_at(window.confidence_threshold);
        let prediction = &read.prediction;
        let owned: Vec<usize> = (0..prediction.len())
            .filter(|&s| window.owned_frames.contains(&prediction.frame[s]))
            .collect();
        let images: Vec<_> = owned.iter().map(|&s| &read.pixels.images[s]).collect();
        let warped = window.world_points_of(&images, alignment.lattice_spacing);
        for ((s, image), points) in owned.into_iter().zip(images).zip(warped) {
            let pixels: Vec<u32> = image.pixels().map(|i| i as u32).collect();
            each(FusedImage {
                window: k,
                prediction,
                image: s,
                points_in_world: &points,
                pixels: &pixels,
            })?;
        }
        progress.inc(1);
        Ok(())
    })
}

/// The run folder's outputs as the alignment makes them: `map.ply` window by window, each as
/// soon as it is final (`align::Event::Final`), and the trajectories once the alignment is
/// complete. From its placement until it is final (several windows later), a window's points wait
/// in a temporary file of their own beside the map (in the page cache, for the second or so they
/// live), not in memory, and are never read back from the cache; the map's vertices wait in a
/// temporary file too. So memory does not grow with the map, nor with how long windows take to
/// become final.
pub struct RunOutputs {
    run_dir: PathBuf,
    map: PlyStream,
    pending: Pending,
    /// Each window's alignment as it applies to the prediction it was placed with, and that
    /// prediction's images (without pixels): what its trajectory poses are made of.
    placed: Vec<(WindowAlignment, WindowPrediction)>,
}

/// One owned image of a placed window: its points before the deformation (xyz triples), with the
/// colour and confidence of each.
struct PlacedImage {
    points: Vec<f32>,
    rgb: Vec<[u8; 3]>,
    conf: Vec<f32>,
}

impl PlacedImage {
    /// Writes `images` to a new file `path`, as they lie in memory (the file is this process's
    /// own): their count, then each one's point count, points, colours and confidences.
    fn save(images: &[PlacedImage], path: &Path) -> std::io::Result<()> {
        let mut file = std::io::BufWriter::new(std::fs::File::create(path)?);
        file.write_all(&images.len().to_ne_bytes())?;
        for image in images {
            file.write_all(&image.conf.len().to_ne_bytes())?;
            file.write_all(bytemuck::cast_slice(&image.points))?;
            file.write_all(image.rgb.as_flattened())?;
            file.write_all(bytemuck::cast_slice(&image.conf))?;
        }
        file.flush()
    }

    /// The images [`Self::save`] wrote to `path`; an error, not an allocation, for a count the
    /// file is too short to hold (a file changed behind talo's back).
    fn load(path: &Path) -> std::io::Result<Vec<PlacedImage>> {
        let file = std::fs::File::open(path)?;
        let length = file.metadata()?.len() as usize;
        let mut file = std::io::BufReader::new(file);
        let mut count = [0u8; std::mem::size_of::<usize>()];
        file.read_exact(&mut count)?;
        (0..usize::from_ne_bytes(count))
            .map(|_| {
                let mut n = [0u8; std::mem::size_of::<usize>()];
                file.read_exact(&mut n)?;
                let n = usize::from_ne_bytes(n);
                if n.checked_mul(19).is_none_or(|bytes| bytes > length) {
                    return Err(std::io::ErrorKind::UnexpectedEof.into());
                }
                let mut image = PlacedImage {
                    points: vec![0.0; 3 * n],
                    rgb: vec![[0; 3]; n],
                    conf: vec![0.0; n],
                };
                file.read_exact(bytemuck::cast_slice_mut(&mut image.points))?;
                file.read_exact(image.rgb.as_flattened_mut())?;
                file.read_exact(bytemuck::cast_slice_mut(&mut image.conf))?;
                Ok(image)
            })
            .collect()
    }
}

impl RunOutputs {
    /// Outputs for `run_dir`, nothing written yet.
    pub fn new(run_dir: &Path) -> Result<RunOutputs> {
        Ok(RunOutputs {
            map: PlyStream::beside(&run_dir.join("map.ply"), PlyLayout::MAP)?,
            run_dir: run_dir.to_path_buf(),
            pending: Pending::default(),
            placed: Vec::new(),
        })
    }

    /// Takes in window `k`, just placed: its images and poses `prediction` and its `trusted`
    /// pixels (those at or above its confidence threshold) under `window`, its alignment as it
    /// applies to that prediction. Windows are placed in order.
    pub fn place(
        &mut self,
        k: usize,
        window: &WindowAlignment,
        prediction: &WindowPrediction,
        trusted: &SparsePixels,
    ) -> Result<()> {
        let owned: Vec<usize> = (0..prediction.len())
            .filter(|&s| window.owned_frames.contains(&prediction.frame[s]))
            .collect();
        let images: Vec<PlacedImage> = owned
            .par_iter()
            .map(|&s| {
                let image = &trusted.images[s];
                PlacedImage {
                    points: window.placed_points(image),
                    rgb: (0..image.len()).map(|i| image.colour(i)).collect(),
                    conf: image.conf.clone(),
                }
            })
            .collect();
        let path = atomic::temporary_sibling(&self.run_dir.join(format!("map.w{k:05}")));
        PlacedImage::save(&images, &path).map_err(|e| Error::io(&path, "cannot write", &e))?;
        self.pending.0.push_back((k, path));
        self.placed.push((window.clone(), images_of(prediction)));
        Ok(())
    }

    /// Writes the points of window `window`, placed earlier, now final: deformed by `tps` through
    /// a lattice of spacing `lattice_spacing` (0: exactly). Windows become final in order.
    pub fn write_final(
        &mut self,
        window: usize,
        tps: Option<&ThinPlateSpline>,
        lattice_spacing: f64,
    ) -> Result<()> {
        let path = match self.pending.0.front() {
            Some((k, _)) if *k == window => self.pending.0.pop_front().map(|(_, path)| path),
            _ => None,
        }
        .ok_or_else(|| Error::Failed(format!("window {window} became final out of order")))?;
        let images = PlacedImage::load(&path);
        let _ = std::fs::remove_file(&path);
        let mut images = images.map_err(|e| Error::input(&path, format!("cannot read: {e}")))?;
        let mut clouds: Vec<&mut [f32]> =
            images.iter_mut().map(|i| i.points.as_mut_slice()).collect();
        deform(&mut clouds, tps, lattice_spacing);
        for image in &images {
            self.map.extend(
                image
                    .points
                    .chunks_exact(3)
                    .zip(&image.rgb)
                    .zip(&image.conf)
                    .map(|((p, &rgb), &confidence)| PlyVertex {
                        position: [p[0] as f64, p[1] as f64, p[2] as f64],
                        rgb,
                        confidence,
                        ..PlyVertex::default()
                    }),
            )?;
        }
        Ok(())
    }

    /// Writes `trajectory.tum` and `cameras/<camera>.tum` for every camera in `cameras` (scene
    /// indices), with the scene's timestamps and `alignment`'s rig, then `map.ply`, last. Every
    /// window must be final.
    pub fn finish(self, scene: &Scene, cameras: &[u32], alignment: &Alignment) -> Result<()> {
        if let Some((k, _)) = self.pending.0.front() {
            return Err(Error::Failed(format!("window {k} never became final")));
        }
        let run_dir = &self.run_dir;
        let reference =
            alignment.reference_poses(self.placed.iter().map(|(window, images)| (window, images)));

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
        self.map.stage()?.commit()
    }
}

/// Placed windows not yet final, oldest first, with the file of their points; the files of those
/// never written (a failed run's) are removed with it.
#[derive(Default)]
struct Pending(VecDeque<(usize, PathBuf)>);

impl Drop for Pending {
    fn drop(&mut self) {
        for (_, path) in &self.0 {
            let _ = std::fs::remove_file(path);
        }
    }
}

/// `prediction`'s images and poses, without its pixels.
fn images_of(prediction: &WindowPrediction) -> WindowPrediction {
    WindowPrediction {
        frame: prediction.frame.clone(),
        camera: prediction.camera.clone(),
        K: prediction.K.clone(),
        T_window_from_camera: prediction.T_window_from_camera.clone(),
        height: 0,
        width: 0,
        points: Vec::new(),
        conf: Vec::new(),
        rgb: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::{Mat3, Vec3};

    /// Window `k` of a toy run: 2 images (frames 2k and 2k + 1, the second owned) of 4×5 pixels,
    /// every third pixel unconfident; its alignment at scale 1.3.
    fn window(k: usize) -> (WindowAlignment, WindowPrediction) {
        let (images, pixels) = (2, 20);
        let prediction = WindowPrediction {
            frame: vec![2 * k as u32, 2 * k as u32 + 1],
            camera: vec![0, 0],
            K: vec![Mat3::identity(); images],
            T_window_from_camera: vec![Rigid3::identity(); images],
            height: 4,
            width: 5,
            points: (0..3 * images * pixels)
                .map(|i| (i as f32 * 0.37 + k as f32).sin() * 4.0)
                .collect(),
            conf: (0..images * pixels)
                .map(|i| if i % 3 == 0 { 0.0 } else { 1.0 + i as f32 })
                .collect(),
            rgb: Some((0..3 * images * pixels).map(|i| i as u8).collect()),
        };
        let mut T = Rigid3::identity().to_rows();
        T[0][3] = k as f64;
        let alignment = WindowAlignment {
            scale: 1.3,
            T_world_from_window: T,
            confidence_threshold: 2.0,
            owned_frames: vec![2 * k as u32 + 1],
            tps: None,
            file: None,
        };
        (alignment, prediction)
    }

    /// Places window `k`'s `prediction` under `alignment`: its pixels at the alignment's
    /// threshold, as the alignment hands them on.
    fn place(
        outputs: &mut RunOutputs,
        k: usize,
        alignment: &WindowAlignment,
        prediction: &WindowPrediction,
    ) {
        let trusted = SparsePixels::of(prediction, alignment.confidence_threshold);
        outputs.place(k, alignment, prediction, &trusted).unwrap();
    }

    /// A bending spline, fitted to points displaced by a smooth field.
    fn spline() -> ThinPlateSpline {
        let sources: Vec<Vec3> = (0..40)
            .map(|i| {
                let t = i as f64;
                Vec3::new(
                    (t * 0.7).sin() * 5.0,
                    (t * 0.3).cos() * 5.0,
                    (t * 0.11).sin() * 3.0,
                )
            })
            .collect();
        let targets: Vec<Vec3> = sources
            .iter()
            .map(|p| p + Vec3::new(0.1 * (p.y * 0.5).sin(), 0.05 * p.x, 0.0))
            .collect();
        ThinPlateSpline::fit_exact(&sources, &targets, 1e-3).unwrap()
    }

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("talo-outputs-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn points_written_as_windows_become_final_are_those_the_cache_re_derives() {
        let dir = scratch("final");
        let mut outputs = RunOutputs::new(&dir).unwrap();
        for k in 0..3 {
            let (alignment, prediction) = window(k);
            place(&mut outputs, k, &alignment, &prediction);
        }
        assert_eq!(
            std::fs::read_dir(&dir).unwrap().count(),
            4,
            "the map's vertices and each window's points wait in files"
        );
        let tps = spline();
        for k in 0..3 {
            outputs.write_final(k, Some(&tps), 0.5).unwrap();
        }
        let mut written = Vec::new();
        outputs.map.write_to(&mut written).unwrap();
        let left: Vec<_> = std::fs::read_dir(&dir).unwrap().collect();
        assert!(
            left.is_empty(),
            "no file of waiting points is left: {left:?}"
        );
        std::fs::remove_dir_all(&dir).unwrap();

        // What `talo export` and the truth error re-derive from the cached prediction.
        let mut expected = PlyStream::in_memory(PlyLayout::MAP);
        for k in 0..3 {
            let (mut alignment, prediction) = window(k);
            alignment.tps = Some(tps.clone());
            let mut pixels = SparsePixels::of(&prediction, 0.0);
            pixels.retain_at(alignment.confidence_threshold);
            let image = &pixels.images[1];
            for points in alignment.world_points_of(&[image], 0.5) {
                let offset = prediction.height * prediction.width;
                let rgb = prediction.rgb.as_ref().unwrap();
                expected
                    .extend(points.chunks_exact(3).zip(image.pixels()).map(|(p, i)| {
                        let i = offset + i;
                        PlyVertex {
                            position: [p[0] as f64, p[1] as f64, p[2] as f64],
                            rgb: [rgb[3 * i], rgb[3 * i + 1], rgb[3 * i + 2]],
                            confidence: prediction.conf[i],
                            ..PlyVertex::default()
                        }
                    }))
                    .unwrap();
            }
        }
        let mut bytes = Vec::new();
        expected.write_to(&mut bytes).unwrap();
        assert!(written == bytes);
    }

    #[test]
    fn waiting_points_of_a_failed_run_are_removed() {
        let dir = scratch("failed");
        let mut outputs = RunOutputs::new(&dir).unwrap();
        let (alignment, prediction) = window(0);
        place(&mut outputs, 0, &alignment, &prediction);
        assert!(outputs.write_final(1, None, 0.0).is_err(), "out of order");
        place(&mut outputs, 1, &alignment, &prediction);
        assert_eq!(
            std::fs::read_dir(&dir).unwrap().count(),
            3,
            "the map's vertices and both windows' points"
        );
        drop(outputs);
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 0);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_waiting_file_changed_behind_talos_back_is_an_error_naming_it() {
        let dir = scratch("changed");
        let mut outputs = RunOutputs::new(&dir).unwrap();
        let (alignment, prediction) = window(0);
        place(&mut outputs, 0, &alignment, &prediction);
        let path = outputs.pending.0[0].1.clone();
        // A point count of 2⁶⁰ in place of the first image's: refused, not allocated.
        let mut bytes = std::fs::read(&path).unwrap();
        bytes[8..16].copy_from_slice(&(1usize << 60).to_ne_bytes());
        std::fs::write(&path, &bytes).unwrap();
        let error = outputs.write_final(0, None, 0.0).unwrap_err().to_string();
        assert!(error.contains(&path.display().to_string()), "{error}");
        drop(outputs);
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 0);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
