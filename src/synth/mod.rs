//! `talo synth`: synthetic driving scenes with exact ground truth, the test bed of every later
//! stage and the embedded default of `talo demo`. A seeded procedural street ([`street`]), a drive
//! through it ([`route`]), a camera rig ([`rig`]), and ray-cast images, z-depth maps and LiDAR
//! sweeps ([`render`]) written as a scene folder. The same options give byte-identical files.

mod render;
mod rig;
mod route;
mod street;
mod world;

pub use rig::Rig;

use std::path::Path;

use image::ImageEncoder as _;
use indicatif::ProgressBar;
use npyz::WriterBuilder as _;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::atomic;
use crate::error::{Error, Result};
use crate::scene::{self, CameraSample, Frame, LidarSample, SCHEMA_VERSION, Scene, Source};

/// What to synthesise. `Default` is the demo's scene.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct SynthOptions {
    pub rig: Rig,
    pub frames: u32,
    /// Frame rate, Hz.
    pub hz: f64,
    pub seed: u64,
    /// Image size in pixels (all cameras).
    pub width: u32,
    pub height: u32,
    /// Write a LiDAR sweep per frame.
    pub lidar: bool,
}

impl Default for SynthOptions {
    fn default() -> Self {
        SynthOptions {
            rig: Rig::Waymo5,
            frames: 40,
            hz: 2.0,
            seed: 0,
            width: 320,
            height: 192,
            lidar: true,
        }
    }
}

/// Sensors see the world up to this distance, m; blocks beyond it are not generated.
const VISIBLE_RANGE_M: f64 = 150.0;

/// Writes a synthetic scene into `scene_dir` and returns its manifest. `progress` counts frames.
pub fn synthesize(
    options: &SynthOptions,
    scene_dir: &Path,
    progress: &ProgressBar,
) -> Result<Scene> {
    let side = 16..=crate::scene::MAX_IMAGE_SIDE;
    if options.frames == 0
        || !(options.hz > 0.0)
        || !side.contains(&options.width)
        || !side.contains(&options.height)
    {
        return Err(Error::Input(format!(
            "synth: need at least 1 frame, a positive rate and images of 16 to 8192 pixels a side (got {} frames at {} Hz, {}×{})",
            options.frames, options.hz, options.width, options.height
        )));
    }
    let duration_s = (options.frames - 1) as f64 / options.hz;
    let route = route::Route::generate(
        duration_s * route::SPEED_M_PER_S + 10.0,
        &mut ChaCha8Rng::seed_from_u64(options.seed),
    );
    let samples_along: Vec<[f64; 2]> = (0..=(route.length() / 5.0) as usize)
        .map(|k| route.at(k as f64 * 5.0).0)
        .collect();
    let driven: Vec<[f64; 2]> = samples_along
        .into_iter()
        .take(((duration_s * route::SPEED_M_PER_S) / 5.0) as usize + 2)
        .collect();
    let objects = street::blocks_near(&driven, VISIBLE_RANGE_M)
        .into_iter()
        .flat_map(|(i, j)| street::block_objects(options.seed, i, j))
        .collect();
    let world = world::World::new(objects, VISIBLE_RANGE_M * 2.0);
    let cameras = rig::cameras(options.rig, options.width, options.height);
    let lidar = render::LidarModel::roof_64();

    progress.set_length(options.frames as u64);
    let frames = (0..options.frames)
        .into_par_iter()
        .map(|index| {
            let timestamp_ns = (index as f64 * 1e9 / options.hz).round() as i64;
            let T_world_from_ego = route.T_world_from_ego(timestamp_ns as f64 * 1e-9);
            let mut samples = Vec::with_capacity(cameras.len());
            for camera in &cameras {
                let T_world_from_camera = T_world_from_ego * camera.T_ego_from_camera();
                let rendering = render::render(&world, camera, &T_world_from_camera);
                let image = scene::image_path(&camera.name, index, "png");
                write_png(
                    &scene_dir.join(&image),
                    &rendering.rgb,
                    camera.width,
                    camera.height,
                )?;
                let depth = scene::depth_path(&camera.name, index);
                write_depth(
                    &scene_dir.join(&depth),
                    &rendering.depth_m,
                    camera.width,
                    camera.height,
                )?;
                samples.push(CameraSample {
                    camera: camera.name.clone(),
                    timestamp_ns,
                    image,
                    T_world_from_ego: None,
                    depth: Some(depth),
                });
            }
            let lidar = if options.lidar {
                let records = lidar.sweep(&world, &T_world_from_ego);
                let path = scene::lidar_path(index);
                scene::write_lidar(&scene_dir.join(&path), &records)?;
                Some(LidarSample {
                    path,
                    fields: ["x", "y", "z", "intensity"].map(String::from).to_vec(),
                    num_points: (records.len() / 4) as u64,
                    timestamp_ns,
                    T_world_from_ego: T_world_from_ego.to_rows(),
                })
            } else {
                None
            };
            progress.inc(1);
            Ok(Frame {
                index,
                timestamp_ns,
                T_world_from_ego: T_world_from_ego.to_rows(),
                samples,
                lidar,
            })
        })
        .collect::<Result<Vec<_>>>()?;

    let scene = Scene {
        schema_version: SCHEMA_VERSION,
        source: Source {
            dataset: "synthetic".into(),
            id: format!(
                "{}-seed{}",
                serde_json::to_value(options.rig)
                    .ok()
                    .and_then(|v| v.as_str().map(String::from))
                    .unwrap_or_default(),
                options.seed
            ),
            tool: format!("talo {}", env!("CARGO_PKG_VERSION")),
            parameters: Some(
                serde_json::to_value(options).map_err(|e| Error::Failed(e.to_string()))?,
            ),
        },
        cameras,
        frames,
        unknown: Default::default(),
    };
    scene.write(scene_dir)?;
    Ok(scene)
}

fn write_png(path: &Path, rgb: &[u8], width: u32, height: u32) -> Result<()> {
    atomic::write_file(path, |w| {
        image::codecs::png::PngEncoder::new(w)
            .write_image(rgb, width, height, image::ExtendedColorType::Rgb8)
            .map_err(std::io::Error::other)
    })
}

fn write_depth(path: &Path, depth_m: &[f32], width: u32, height: u32) -> Result<()> {
    atomic::write_file(path, |w| {
        let mut writer = npyz::WriteOptions::<f32>::new()
            .default_dtype()
            .shape(&[height as u64, width as u64])
            .writer(w)
            .begin_nd()?;
        writer.extend(depth_m.iter().copied())?;
        writer.finish()
    })
}
