//! `talo export`: re-derives a run folder's trajectories and fused map from its alignment state and
//! cached window predictions, filters the points, and writes them for downstream tools — TUM and
//! KITTI trajectories, PLY and LAS 1.4 point clouds, a COLMAP model, a nerfstudio
//! `transforms.json` and a Foxglove recording (MCAP). Every output is written under a temporary
//! name and all are renamed into place only when all of them have been made, so a failing export
//! (a missing or corrupted window file) leaves no partial output. Depends on `scene`, `run`,
//! `window` and `geom`, and on the Foxglove SDK for MCAP.

mod colmap;
pub use colmap::ColmapFormat;
mod filter;
mod las;
mod mcap;
mod nerfstudio;
mod trajectory;

pub use filter::{FrameRange, PointFilter, VoxelGrid};
pub use las::{LAS_SCALE_M, las_bytes};
pub use trajectory::{kitti_text, tum_text};

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use indicatif::ProgressBar;
use rayon::prelude::*;

use crate::atomic;
use crate::error::{Error, Result};
use crate::geom::{Rigid3, Sim3, Vec3, align_poses};
use crate::run::ply::{PlyLayout, PlyStream, PointCloud, ply_vertices};
use crate::run::tum::timestamp_s_from_ns;
use crate::run::{Alignment, RunManifest};
use crate::scene::{Intrinsics, Scene, validate_scene};
use crate::window::{SparseImage, SparseWindow};

/// Where an output goes: a file, or stdout (`-`) for the formats that allow it.
#[derive(Clone, Debug, PartialEq)]
pub enum Target {
    File(PathBuf),
    Stdout,
}

impl Target {
    /// `-` is stdout, anything else a path.
    pub fn parse(text: &str) -> Target {
        if text == "-" {
            Target::Stdout
        } else {
            Target::File(PathBuf::from(text))
        }
    }
}

/// Which cameras the trajectories are written for, and which cameras' points are kept.
#[derive(Clone, Debug, Default, PartialEq)]
pub enum CameraSelection {
    /// Trajectories: the reference camera; points: every camera.
    #[default]
    Reference,
    /// Every camera of the run: one trajectory file per camera, into a folder.
    All,
    /// These cameras by name: one file for a single camera, else a folder.
    Named(Vec<String>),
}

/// What to export and how.
#[derive(Clone, Debug, Default)]
pub struct ExportOptions {
    /// TUM trajectory (a folder with `--cameras all` or several cameras).
    pub tum: Option<Target>,
    /// KITTI trajectory, 12 numbers per line (a folder like `tum`).
    pub kitti: Option<Target>,
    /// PLY point cloud.
    pub ply: Option<Target>,
    /// ASCII PLY instead of binary little-endian.
    pub ply_ascii: bool,
    /// Add `frame` and `camera` index properties to the PLY.
    pub ply_indices: bool,
    /// LAS 1.4 point cloud.
    pub las: Option<Target>,
    /// COLMAP model folder.
    pub colmap: Option<PathBuf>,
    /// Text or binary COLMAP files.
    pub colmap_format: ColmapFormat,
    /// nerfstudio folder (`transforms.json` and `sparse_pc.ply`).
    pub nerfstudio: Option<PathBuf>,
    /// Foxglove recording (MCAP).
    pub mcap: Option<Target>,
    pub cameras: CameraSelection,
    pub filter: PointFilter,
    /// Voxel size for COLMAP's `points3D.txt` and nerfstudio's cloud when `filter.voxel_m` is unset.
    pub model_voxel_m: f64,
    /// Map everything into the ground-truth world with the Sim(3) that aligns the reference
    /// camera's poses to the scene's ground truth (the alignment of `talo eval`, with scale).
    pub metric_from_gt: bool,
}

/// What an export wrote.
#[derive(Debug, Default)]
pub struct ExportSummary {
    /// Files written, in order.
    pub files: Vec<PathBuf>,
    /// Whether an output went to the caller's stdout (its target given as `-`).
    pub stdout: bool,
    /// Points in the point outputs after filtering.
    pub points: usize,
    /// Poses in the reference trajectory.
    pub poses: usize,
    /// The similarity applied by `--metric-from-gt`.
    pub metric_from_gt: Option<Sim3>,
}

/// Points with the frame and camera each came from.
#[derive(Clone, Debug, Default)]
pub struct ExportCloud {
    /// Positions (world, or ground-truth world after `--metric-from-gt`), colours, confidences.
    pub cloud: PointCloud,
    /// Scene frame index of each point.
    pub frame: Vec<u32>,
    /// Scene camera index of each point.
    pub camera: Vec<u32>,
}

impl ExportCloud {
    /// An empty cloud with colours and confidences, room for `n` points.
    pub fn with_capacity(n: usize) -> ExportCloud {
        ExportCloud {
            cloud: PointCloud {
                positions: Vec::with_capacity(n),
                rgb: Some(Vec::with_capacity(n)),
                confidence: Some(Vec::with_capacity(n)),
            },
            frame: Vec::with_capacity(n),
            camera: Vec::with_capacity(n),
        }
    }

    pub fn len(&self) -> usize {
        self.frame.len()
    }

    pub fn is_empty(&self) -> bool {
        self.frame.is_empty()
    }

    /// Makes the cloud `n` points long, with colours and confidences, keeping its memory and the
    /// values it holds (which the caller overwrites): only a cloud grown past its last length
    /// is written beyond it.
    fn resize(&mut self, n: usize) {
        let cloud = &mut self.cloud;
        cloud.positions.resize(n, Vec3::zeros());
        cloud.rgb.get_or_insert_with(Vec::new).resize(n, [0; 3]);
        cloud.confidence.get_or_insert_with(Vec::new).resize(n, 0.0);
        self.frame.resize(n, 0);
        self.camera.resize(n, 0);
    }

    /// Appends one point.
    pub fn push(&mut self, position: Vec3, rgb: [u8; 3], confidence: f32, frame: u32, camera: u32) {
        self.cloud.positions.push(position);
        if let Some(c) = self.cloud.rgb.as_mut() {
            c.push(rgb);
        }
        if let Some(c) = self.cloud.confidence.as_mut() {
            c.push(confidence);
        }
        self.frame.push(frame);
        self.camera.push(camera);
    }
}

/// What an export is made from besides the points: the run's scene, alignment and reference
/// trajectory.
pub struct RunData {
    pub scene: Scene,
    /// The scene folder (absolute, from `run.json`).
    pub scene_dir: PathBuf,
    /// Scene camera indices used by the run, reference first.
    pub cameras: Vec<u32>,
    pub alignment: Alignment,
    /// `(scene frame index, T_world_from_reference_camera)` in frame order.
    pub reference: Vec<(u32, Rigid3)>,
    /// `--metric-from-gt`: the similarity from the run's world to the ground-truth world, applied
    /// to the trajectories by [`RunData::camera_trajectory`] and to the points by
    /// [`for_each_window_points`].
    pub T_gt_from_world: Option<Sim3>,
}

impl RunData {
    /// The scene's image of scene camera `camera` at `frame` (relative path), or where talo would
    /// have put it.
    pub fn image_path(&self, camera: u32, frame: u32) -> String {
        let name = &self.scene.cameras[camera as usize].name;
        self.scene
            .frames
            .iter()
            .find(|f| f.index == frame)
            .and_then(|f| f.samples.iter().find(|s| &s.camera == name))
            .map_or_else(
                || crate::scene::image_path(name, frame, "png"),
                |s| s.image.clone(),
            )
    }

    /// `T_world_from_camera` of scene camera `camera` at every frame of the trajectory.
    pub fn camera_trajectory(&self, camera: u32) -> Vec<(u32, Rigid3)> {
        let rig = self.alignment.rig_transform(camera);
        let place = |T_world_from_camera: Rigid3| {
            self.T_gt_from_world
                .as_ref()
                .map_or(T_world_from_camera, |sim| {
                    sim.transform_pose(&T_world_from_camera)
                })
        };
        self.reference
            .iter()
            .map(|&(frame, T_world_from_reference)| (frame, place(T_world_from_reference * rig)))
            .collect()
    }

    /// Frame time in seconds (the scene's clock).
    pub fn timestamp_s(&self, frame: u32) -> Result<f64> {
        self.scene.frames.iter().find(|f| f.index == frame).map(|f| timestamp_s_from_ns(f.timestamp_ns)).ok_or_else(|| {
            Error::Input(format!("{}: the run has frame {frame}, which the scene does not (expected the run's own scene)", self.scene.source.id))
        })
    }
}

/// Reads a run folder and re-derives its reference trajectory from the windows' poses (their
/// pointmaps are not decoded). With `points_follow` (the caller reads every window with
/// [`for_each_window_points`] before it writes anything, which checks each file against the
/// alignment) only the windows' per-image arrays are read.
pub fn open_run(run_dir: &Path, points_follow: bool) -> Result<RunData> {
    let manifest = RunManifest::read(run_dir)?;
    let alignment = Alignment::read(run_dir)?;
    let mut scene = validate_scene(&manifest.scene_dir)?;
    use_predicted_intrinsics(&mut scene, &manifest);
    let cameras = manifest
        .cameras
        .iter()
        .map(|name| {
            scene
                .cameras
                .iter()
                .position(|c| &c.name == name)
                .map(|i| i as u32)
                .ok_or_else(|| {
                    Error::input(
                        &run_dir.join(crate::run::RUN_MANIFEST),
                        format!(
                            "camera `{name}` is not in the scene {}",
                            manifest.scene_dir.display()
                        ),
                    )
                })
        })
        .collect::<Result<Vec<_>>>()?;
    let poses = (0..alignment.windows.len())
        .map(|k| alignment.read_window_poses(run_dir, k, !points_follow))
        .collect::<Result<Vec<_>>>()?;
    let reference = alignment.reference_poses(alignment.windows.iter().zip(&poses));
    Ok(RunData {
        scene,
        scene_dir: manifest.scene_dir.clone(),
        cameras,
        alignment,
        reference,
        T_gt_from_world: None,
    })
}

/// Re-derives the run's points window by window and hands `each` those `filter` admits (all but
/// `voxel_m`, which the point outputs apply), in the ground-truth world after
/// `--metric-from-gt`, with the last frame the window owns: no later window has points of it or
/// of an earlier frame. Three steps overlap: window `k + 1` is read while window `k`'s points are
/// made and window `k − 1`'s are handed to `each` (on a thread of its own); two windows' points
/// are held at a time, in memory kept from one window to the next.
pub fn for_each_window_points(
    run_dir: &Path,
    data: &RunData,
    filter: &PointFilter,
    progress: &ProgressBar,
    mut each: impl FnMut(&ExportCloud, u32) -> Result<()> + Send,
) -> Result<()> {
    let alignment = &data.alignment;
    let keep_camera = filter.camera_indices(&data.scene, &data.cameras)?;
    progress.set_length(alignment.windows.len() as u64);
    crate::run::for_each_prefetched_in_steps(
        alignment.windows.len(),
        |k| {
            // The window's own frames alone, unless `--min-conf` ranks the confidences of all.
            let owned = &alignment.windows[k].owned_frames;
            let own = |frame, _| owned.contains(&frame);
            let wanted: Option<&dyn Fn(u32, u32) -> bool> =
                filter.min_conf_percentile.is_none().then_some(&own);
            alignment.read_sparse_window(run_dir, k, wanted).map(Some)
        },
        |k, read, (points, last_frame): &mut (ExportCloud, u32)| {
            *last_frame = window_points(data, filter, &keep_camera, k, read, points)?;
            Ok(())
        },
        |_, (points, last_frame)| {
            each(points, *last_frame)?;
            progress.inc(1);
            Ok(())
        },
    )
}

/// The points of window `k` (`read` from its cache file) that `filter` admits from the cameras
/// `keep_camera`, into `points`; the last frame the window owns. A `--min-conf` below the
/// percentile the window was cached at is refused ([`crate::align::kept_threshold`]).
fn window_points(
    data: &RunData,
    filter: &PointFilter,
    keep_camera: &[u32],
    k: usize,
    mut read: SparseWindow,
    points: &mut ExportCloud,
) -> Result<u32> {
    let alignment = &data.alignment;
    let window = &alignment.windows[k];
    let threshold = match filter.min_conf_percentile {
        Some(p) => crate::align::kept_threshold(read.threshold(p), p, k)?,
        None => window.confidence_threshold,
    };
    read.pixels.retain_at(threshold);
    let prediction = &read.prediction;
    let owned =
        (0..prediction.len()).filter(|&s| window.owned_frames.contains(&prediction.frame[s]));
    let images: Vec<usize> = owned
        .clone()
        .filter(|&s| {
            filter.frames.contains(prediction.frame[s])
                && keep_camera.contains(&prediction.camera[s])
        })
        .collect();
    let pixels: Vec<&SparseImage> = images.iter().map(|&s| &read.pixels.images[s]).collect();
    let warped = window.world_points_of(&pixels, alignment.lattice_spacing);
    // Of each image, the held pixels admitted (by their place among those held).
    let admitted: Vec<Vec<usize>> = images
        .iter()
        .zip(&pixels)
        .map(|(&s, image)| {
            let held = 0..image.len();
            let Some(max_depth_m) = filter.max_depth_m else {
                return held.collect();
            };
            let T_camera_from_window = prediction.T_window_from_camera[s].inverse();
            let near = |&i: &usize| {
                let q = image.points[i].map(f64::from);
                let depth_m = window.scale
                    * T_camera_from_window
                        .transform_point(&Vec3::new(q[0], q[1], q[2]))
                        .z;
                depth_m <= max_depth_m
            };
            held.filter(near).collect()
        })
        .collect();
    // Each image's points go to their own stretch of the cloud's arrays, the images in parallel.
    let lengths: Vec<usize> = admitted.iter().map(Vec::len).collect();
    points.resize(lengths.iter().sum());
    let cloud = &mut points.cloud;
    let stretches = (
        pieces(&mut cloud.positions, &lengths),
        pieces(cloud.rgb.as_mut().expect("resize's colours"), &lengths),
        pieces(
            cloud.confidence.as_mut().expect("resize's confidences"),
            &lengths,
        ),
        pieces(&mut points.frame, &lengths),
        pieces(&mut points.camera, &lengths),
    );
    (images, pixels, warped, admitted, stretches)
        .into_par_iter()
        .for_each(|(s, image, world, admitted, stretch)| {
            let (positions, rgb, confidence, frame, camera) = stretch;
            for (k, &i) in admitted.iter().enumerate() {
                let p = &world[3 * i..3 * i + 3];
                let position = Vec3::new(p[0] as f64, p[1] as f64, p[2] as f64);
                positions[k] = data
                    .T_gt_from_world
                    .as_ref()
                    .map_or(position, |sim| sim.transform_point(&position));
                rgb[k] = image.colour(i);
                confidence[k] = image.conf[i];
            }
            frame.fill(prediction.frame[s]);
            camera.fill(prediction.camera[s]);
        });
    Ok(owned.map(|s| prediction.frame[s]).max().unwrap_or(0))
}

/// `values` cut into consecutive pieces of `lengths` (which sum to its length at most).
fn pieces<'a, T>(mut values: &'a mut [T], lengths: &[usize]) -> Vec<&'a mut [T]> {
    lengths
        .iter()
        .map(|&n| {
            let (piece, rest) = std::mem::take(&mut values).split_at_mut(n);
            values = rest;
            piece
        })
        .collect()
}

/// Cameras the scene has no calibration for (`unknown.intrinsics`, e.g. an ingested video) get the
/// median of the intrinsics the model predicted for their images (in original pixels, recorded in
/// `run.json` by the ONNX models) instead of the scene's prior.
fn use_predicted_intrinsics(scene: &mut Scene, manifest: &RunManifest) {
    let unknown = scene.unknown.intrinsics.clone();
    for name in &unknown {
        let Some(slot) = manifest.cameras.iter().position(|c| c == name) else {
            continue;
        };
        let predicted: Vec<&Intrinsics> = manifest
            .windows
            .iter()
            .flat_map(|w| {
                w.intrinsics
                    .iter()
                    .skip(slot)
                    .step_by(manifest.cameras.len())
            })
            .collect();
        if predicted.is_empty() {
            continue;
        }
        let median = |value: fn(&Intrinsics) -> f64| {
            let mut values: Vec<f64> = predicted.iter().map(|k| value(k)).collect();
            values.sort_by(f64::total_cmp);
            values[values.len() / 2]
        };
        if let Some(camera) = scene.cameras.iter_mut().find(|c| &c.name == name) {
            camera.intrinsics = Intrinsics {
                fx: median(|k| k.fx),
                fy: median(|k| k.fy),
                cx: median(|k| k.cx),
                cy: median(|k| k.cy),
            };
        }
    }
}

/// The Sim(3) `T_gt_world_from_world` aligning the reference camera's poses to the scene's
/// ground-truth ones (`T_world_from_ego · T_ego_from_camera` of each frame), with scale, by the
/// alignment `talo eval` takes ([`align_poses`]: Umeyama on the centres, the rotation about a
/// straight drive from the orientations).
pub fn similarity_to_ground_truth(data: &RunData) -> Result<Sim3> {
    let camera = &data.scene.cameras[data.alignment.reference_camera as usize];
    let T_ego_from_camera = Rigid3::from_rows(&camera.T_ego_from_camera);
    let mut estimated = Vec::new();
    let mut truth = Vec::new();
    for &(frame, T_world_from_camera) in &data.reference {
        if let Some(f) = data.scene.frames.iter().find(|f| f.index == frame) {
            estimated.push(T_world_from_camera);
            truth.push(Rigid3::from_rows(&f.T_world_from_ego) * T_ego_from_camera);
        }
    }
    align_poses(&estimated, &truth, true)
        .map(|found| found.T_dst_from_src)
        .ok_or_else(|| {
            Error::Input(format!(
                "{}: --metric-from-gt needs at least 3 frames with ground-truth poses and a trajectory that moves (got {})",
                data.scene.source.id,
                estimated.len()
            ))
        })
}

/// The outputs made so far: files staged under their temporary names (put in place together by
/// [`Outputs::commit`], removed if the export fails before), and the one bound for stdout.
#[derive(Default)]
struct Outputs {
    staged: Vec<atomic::Staged>,
    files: Vec<PathBuf>,
    stdout: Option<ToStdout>,
}

/// An output bound for stdout, written there by [`Outputs::commit`]: a trajectory's text, or a
/// map waiting in a temporary file (so that a map bound for a pipe is not held in memory).
enum ToStdout {
    Bytes(Vec<u8>),
    Ply(PlyStream),
    File(atomic::TemporaryFile),
}

/// Where a LAS or MCAP output is written as the points come: the staged temporary of its file,
/// or a temporary file bound for stdout.
enum FileSink {
    Staged(atomic::Staged),
    Stdout(atomic::TemporaryFile),
}

impl FileSink {
    /// The sink of `target` (a file claimed in `outputs`), named `name` in the temporary folder
    /// when bound for stdout.
    fn create(
        target: &Target,
        name: &str,
        outputs: &mut Outputs,
    ) -> Result<(FileSink, BufWriter<File>)> {
        match target {
            Target::File(path) => {
                outputs.claim(path)?;
                let (staged, file) = atomic::Staged::create(path)?;
                Ok((FileSink::Staged(staged), file))
            }
            Target::Stdout => {
                let (temporary, file) = atomic::TemporaryFile::create(name)?;
                Ok((FileSink::Stdout(temporary), file))
            }
        }
    }

    /// What errors name: the output's path, or stdout.
    fn name(&self) -> &Path {
        match self {
            FileSink::Staged(staged) => staged.path(),
            FileSink::Stdout(_) => Path::new("stdout"),
        }
    }

    /// Completes the output written through `file`: staged in `outputs`, or bound for stdout.
    fn finish(self, mut file: BufWriter<File>, outputs: &mut Outputs) -> Result<()> {
        match self {
            FileSink::Staged(mut staged) => {
                staged.seal(file)?;
                outputs.staged.push(staged);
            }
            FileSink::Stdout(temporary) => {
                file.flush()
                    .map_err(|e| Error::io(temporary.path(), "cannot write", &e))?;
                outputs.stdout = Some(ToStdout::File(temporary));
            }
        }
        Ok(())
    }
}

impl Outputs {
    /// Writes one output to `target`, refusing a file another output already went to
    /// ([`Outputs::claim`]).
    fn add(
        &mut self,
        target: &Target,
        write: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
    ) -> Result<()> {
        match target {
            Target::Stdout => {
                let mut bytes = Vec::new();
                write(&mut bytes)
                    .map_err(|e| Error::Failed(format!("cannot render the output: {e}")))?;
                self.stdout = Some(ToStdout::Bytes(bytes));
                Ok(())
            }
            Target::File(path) => {
                self.claim(path)?;
                self.stage(path, write)
            }
        }
    }

    /// Records `path` as an output's, refusing a second output bound for it.
    fn claim(&mut self, path: &Path) -> Result<()> {
        self.refuse_twice(path)?;
        self.files.push(path.to_path_buf());
        Ok(())
    }

    /// Stages the output of a claimed `path`.
    fn stage(
        &mut self,
        path: &Path,
        write: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
    ) -> Result<()> {
        self.staged.push(atomic::stage(path, write)?);
        Ok(())
    }

    /// Refuses a second output bound for `path` (`--ply X --las X`), which would overwrite the
    /// first.
    fn refuse_twice(&self, path: &Path) -> Result<()> {
        let absolute = |p: &Path| std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf());
        if self.files.iter().any(|f| absolute(f) == absolute(path)) {
            return Err(Error::input(
                path,
                "two outputs would be written to this one file (expected a different path for each of --tum, --kitti, --ply, --las, --colmap, --nerfstudio, --mcap)",
            ));
        }
        Ok(())
    }

    fn add_bytes(&mut self, target: &Target, bytes: &[u8]) -> Result<()> {
        self.add(target, |w| w.write_all(bytes))
    }

    /// Puts every staged file in place, then writes the output bound for stdout to `stdout`.
    fn commit(self, summary: &mut ExportSummary, stdout: &mut dyn Write) -> Result<()> {
        for staged in self.staged {
            staged.commit()?;
        }
        summary.files = self.files;
        summary.stdout = self.stdout.is_some();
        match self.stdout {
            None => return Ok(()),
            Some(ToStdout::Bytes(bytes)) => {
                stdout.write_all(&bytes).map_err(cannot_write_stdout)?
            }
            Some(ToStdout::Ply(ply)) => ply.write_to(stdout)?,
            Some(ToStdout::File(temporary)) => {
                let path = temporary.path();
                let mut file =
                    File::open(path).map_err(|e| Error::io(path, "cannot read back", &e))?;
                std::io::copy(&mut file, stdout).map_err(cannot_write_stdout)?;
            }
        }
        stdout.flush().map_err(cannot_write_stdout)
    }
}

/// The point outputs of an export as they are made: PLY, LAS and MCAP take the points window by
/// window as they come (or, with `--voxel`, the voxel grid's points at the end), and the voxel
/// grids of `--voxel` and of the COLMAP and nerfstudio clouds gather them.
struct PointOutputs<'a> {
    ply: Option<(Target, PlyStream)>,
    las: Option<(FileSink, las::LasStream<BufWriter<File>>)>,
    mcap: Option<(FileSink, mcap::McapStream<'a, BufWriter<File>>)>,
    /// `--voxel`: the points of the point outputs, gathered before they are written.
    voxels: Option<VoxelGrid>,
    /// COLMAP's and nerfstudio's cloud, when it is not `voxels`'.
    model: Option<VoxelGrid>,
    /// Points the filters kept.
    selected: usize,
    data: &'a RunData,
}

impl<'a> PointOutputs<'a> {
    /// Starts the point outputs `options` ask for (claiming their files in `outputs`, in the
    /// order they are listed).
    fn create(
        data: &'a RunData,
        options: &ExportOptions,
        point_outputs: bool,
        outputs: &mut Outputs,
    ) -> Result<PointOutputs<'a>> {
        let ply = match &options.ply {
            None => None,
            Some(target) => {
                let layout = PlyLayout {
                    ascii: options.ply_ascii,
                    rgb: true,
                    confidence: true,
                    indices: options.ply_indices,
                };
                let stream = match target {
                    Target::File(path) => {
                        outputs.claim(path)?;
                        PlyStream::beside(path, layout)?
                    }
                    Target::Stdout => PlyStream::in_temporary_file(layout)?,
                };
                Some((target.clone(), stream))
            }
        };
        let las = match &options.las {
            None => None,
            Some(target) => {
                let (sink, file) = FileSink::create(target, "talo-stdout.las", outputs)?;
                let stream = las::run_las(file, data, options.metric_from_gt)
                    .map_err(|why| Error::input(sink.name(), why))?;
                Some((sink, stream))
            }
        };
        let mcap = match &options.mcap {
            None => None,
            Some(target) => {
                let (sink, file) = FileSink::create(target, "talo-stdout.mcap", outputs)?;
                let stream = mcap::McapStream::create(file, data, options.metric_from_gt)?;
                Some((sink, stream))
            }
        };
        let voxel_m = options.filter.voxel_m;
        let points_voxel = voxel_m.filter(|_| point_outputs);
        let model_voxel = (options.colmap.is_some() || options.nerfstudio.is_some())
            .then(|| voxel_m.unwrap_or(options.model_voxel_m));
        let shared = points_voxel.is_some() && points_voxel == model_voxel;
        Ok(PointOutputs {
            ply,
            las,
            mcap,
            voxels: points_voxel.map(VoxelGrid::new),
            model: model_voxel.filter(|_| !shared).map(VoxelGrid::new),
            selected: 0,
            data,
        })
    }

    /// Takes one window's points, whose frames end at `last_frame`.
    fn add(&mut self, batch: &ExportCloud, last_frame: u32) -> Result<()> {
        self.selected += batch.len();
        if let Some(model) = &mut self.model {
            model.add(batch);
        }
        match &mut self.voxels {
            Some(voxels) => voxels.add(batch),
            None => {
                self.write(batch)?;
                if let Some((_, mcap)) = &mut self.mcap {
                    mcap.log_through(last_frame)?;
                }
            }
        }
        Ok(())
    }

    /// Writes `points` to the PLY, LAS and MCAP outputs.
    fn write(&mut self, points: &ExportCloud) -> Result<()> {
        if let Some((_, ply)) = &mut self.ply {
            ply.extend(ply_vertices(
                &points.cloud,
                Some(&points.frame),
                Some(&points.camera),
            ))?;
        }
        if let Some((sink, las)) = &mut self.las {
            let data = self.data;
            las.add(points, &|frame| data.timestamp_s(frame))
                .map_err(|why| Error::input(sink.name(), why))?;
        }
        if let Some((_, mcap)) = &mut self.mcap {
            mcap.add(points);
        }
        Ok(())
    }

    /// Completes the outputs and stages them (COLMAP and nerfstudio too) in `outputs`; the number
    /// of points written.
    fn finish(
        mut self,
        run_dir: &Path,
        options: &ExportOptions,
        outputs: &mut Outputs,
    ) -> Result<usize> {
        let data = self.data;
        let point_outputs = self.ply.is_some() || self.las.is_some() || self.mcap.is_some();
        if point_outputs && self.selected == 0 {
            return Err(Error::Input(format!(
                "{}: no points selected: the filters (--frames, --cameras, --max-depth, --min-conf) keep none of the run's points (expected a selection with points for --ply, --las or --mcap)",
                run_dir.display(),
            )));
        }
        let voxelised = self.voxels.take().map(VoxelGrid::finish);
        if let Some(voxelised) = &voxelised {
            self.write(voxelised)?;
        }
        let written = voxelised.as_ref().map_or(self.selected, ExportCloud::len);
        if let Some((target, ply)) = self.ply {
            match target {
                Target::Stdout => outputs.stdout = Some(ToStdout::Ply(ply)),
                Target::File(_) => outputs.staged.push(ply.stage()?),
            }
        }
        if let Some((sink, las)) = self.las {
            let file = las.finish().map_err(|why| Error::input(sink.name(), why))?;
            sink.finish(file, outputs)?;
        }
        if let Some((sink, mcap)) = self.mcap {
            sink.finish(mcap.finish()?, outputs)?;
        }
        let model = self.model.map(VoxelGrid::finish);
        if let Some(model_points) = model.as_ref().or(voxelised.as_ref()) {
            if let Some(dir) = &options.colmap {
                for (name, bytes) in colmap::colmap_files(data, model_points, options.colmap_format)
                {
                    outputs.add_bytes(&Target::File(dir.join(name)), &bytes)?;
                }
            }
            if let Some(dir) = &options.nerfstudio {
                for (name, bytes) in nerfstudio::nerfstudio_files(data, model_points)? {
                    outputs.add_bytes(&Target::File(dir.join(name)), &bytes)?;
                }
            }
        }
        Ok(written)
    }
}

/// Exports `run_dir` as `options` say, the output given as `-` (one at most) to `stdout`. Nothing
/// is written unless every output could be made.
pub fn export(
    run_dir: &Path,
    options: &ExportOptions,
    progress: &ProgressBar,
    stdout: &mut dyn Write,
) -> Result<ExportSummary> {
    let point_outputs = options.ply.is_some() || options.las.is_some() || options.mcap.is_some();
    let model_outputs = options.colmap.is_some() || options.nerfstudio.is_some();
    let mut data = open_run(run_dir, point_outputs || model_outputs)?;
    let mut summary = ExportSummary {
        poses: data.reference.len(),
        ..ExportSummary::default()
    };
    if options.metric_from_gt {
        let similarity = similarity_to_ground_truth(&data)?;
        data.T_gt_from_world = Some(similarity);
        summary.metric_from_gt = Some(similarity);
    }
    let mut outputs = Outputs::default();
    let trajectory_cameras = trajectory_cameras(&data, &options.cameras)?;
    for (target, render) in [
        (&options.tum, tum_text as TrajectoryRenderer),
        (&options.kitti, kitti_text as TrajectoryRenderer),
    ] {
        let Some(target) = target else { continue };
        let extension = if std::ptr::fn_addr_eq(render, tum_text as TrajectoryRenderer) {
            "tum"
        } else {
            "txt"
        };
        match (&trajectory_cameras, target) {
            (TrajectoryCameras::One(camera), _) => {
                outputs.add_bytes(target, &render(&data, *camera)?)?
            }
            (TrajectoryCameras::Folder(_), Target::Stdout) => {
                return Err(Error::Input(
                    "several cameras' trajectories go into a folder, not to stdout (`-`)".into(),
                ));
            }
            (TrajectoryCameras::Folder(cameras), Target::File(dir)) => {
                for &camera in cameras {
                    let name = &data.scene.cameras[camera as usize].name;
                    outputs.add_bytes(
                        &Target::File(dir.join(format!("{name}.{extension}"))),
                        &render(&data, camera)?,
                    )?;
                }
            }
        }
    }
    if point_outputs || model_outputs {
        let mut points = PointOutputs::create(&data, options, point_outputs, &mut outputs)?;
        for_each_window_points(
            run_dir,
            &data,
            &options.filter,
            progress,
            |batch, last_frame| points.add(batch, last_frame),
        )?;
        summary.points = points.finish(run_dir, options, &mut outputs)?;
    }
    outputs.commit(&mut summary, stdout)?;
    Ok(summary)
}

fn cannot_write_stdout(e: std::io::Error) -> Error {
    Error::Failed(format!("cannot write to stdout: {e}"))
}

type TrajectoryRenderer = fn(&RunData, u32) -> Result<Vec<u8>>;

enum TrajectoryCameras {
    One(u32),
    Folder(Vec<u32>),
}

fn trajectory_cameras(data: &RunData, selection: &CameraSelection) -> Result<TrajectoryCameras> {
    Ok(match selection {
        CameraSelection::Reference => TrajectoryCameras::One(data.alignment.reference_camera),
        CameraSelection::All => TrajectoryCameras::Folder(data.cameras.clone()),
        CameraSelection::Named(names) => {
            let cameras = filter::named_cameras(&data.scene, &data.cameras, names)?;
            match cameras.as_slice() {
                [one] => TrajectoryCameras::One(*one),
                _ => TrajectoryCameras::Folder(cameras),
            }
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pieces_are_consecutive_stretches_of_the_lengths_asked() {
        let mut values: Vec<usize> = (0..10).collect();
        let cut = pieces(&mut values, &[3, 0, 4]);
        let lengths: Vec<usize> = cut.iter().map(|p| p.len()).collect();
        assert_eq!(lengths, [3, 0, 4]);
        assert_eq!(cut[0], [0, 1, 2]);
        assert_eq!(cut[2], [3, 4, 5, 6]);
    }
}
