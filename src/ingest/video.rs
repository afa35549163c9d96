//! `talo ingest video`: a camera's images without calibration or poses — a folder of frames
//! (JPEG or PNG, in natural name order: `frame2` before `frame10`), a video file decoded by the
//! `ffmpeg` program ([`ffmpeg`]), or several synchronised cameras as one folder of frames each —
//! into a scene folder. Frames are kept at `--hz` within `--start`/`--duration`, optionally
//! resized. What the recording does not give is marked in the manifest's `unknown` (DESIGN.md
//! §3.1): the ego poses (identity placeholders), the camera mountings, and the intrinsics unless
//! `--intrinsics` or `--fov-deg` gives them; the model estimates them.

mod ffmpeg;

use std::cmp::Ordering;
use std::io::Cursor;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use image::ImageFormat;
use indicatif::ProgressBar;
use rayon::prelude::*;

use super::output::source;
use super::{Rate, SceneOutput};
use crate::error::{Error, Result};
use crate::geom::Rigid3;
use crate::scene::{
    self, Camera, CameraSample, Distortion, Frame, Intrinsics, MAX_IMAGE_SIDE, SCHEMA_VERSION,
    Scene, T_EGO_FROM_CAMERA_UNKNOWN, Unknown,
};

/// The camera name of a single input when `--camera` does not give one.
pub const DEFAULT_CAMERA: &str = "cam0";

/// What to ingest and how. `Default` is a single input at the paper's 2 Hz.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct VideoOptions {
    /// The input holds one sub-folder of frames per camera, synchronised by position in name order.
    pub multi: bool,
    /// The camera's name (single input; default [`DEFAULT_CAMERA`]), or with `multi` the
    /// reference camera (default: the first sub-folder).
    pub camera: Option<String>,
    /// Rate of the kept frames.
    pub rate: Rate,
    /// Frame rate of a folder of frames, Hz: image `i` (in name order) is at `i / folder_fps` s.
    pub folder_fps: f64,
    /// Start of the kept time range, seconds from the first image.
    pub start_s: f64,
    /// Length of the kept time range, seconds; to the end if `None`.
    pub duration_s: Option<f64>,
    /// Size of the stored images; the input size if `None`.
    pub resize: Option<Resize>,
    /// Intrinsics of the input images (before `resize`), in pixels.
    pub intrinsics: Option<Intrinsics>,
    /// Horizontal field of view, degrees: square pixels, principal point at the image centre.
    pub fov_deg: Option<f64>,
}

impl Default for VideoOptions {
    fn default() -> Self {
        Self {
            multi: false,
            camera: None,
            rate: Rate::Hz(2.0),
            folder_fps: 30.0,
            start_s: 0.0,
            duration_s: None,
            resize: None,
            intrinsics: None,
            fov_deg: None,
        }
    }
}

/// The size of stored images: a width, and a height or (if `None`) the input's aspect ratio.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub struct Resize {
    pub width: u32,
    pub height: Option<u32>,
}

impl Resize {
    /// The stored size of an input image of `width × height`.
    fn apply(&self, width: u32, height: u32) -> (u32, u32) {
        let scaled_height = self.height.unwrap_or_else(|| {
            ((height as f64 * self.width as f64 / width as f64).round() as u32).max(1)
        });
        (self.width, scaled_height)
    }
}

impl FromStr for Resize {
    type Err = String;

    /// `WIDTH` (keeping the aspect ratio) or `WIDTHxHEIGHT`, in pixels.
    fn from_str(text: &str) -> std::result::Result<Self, Self::Err> {
        let bad = || {
            format!(
                "{text:?} is not a size (expected WIDTH or WIDTHxHEIGHT in pixels, each from 1 to {MAX_IMAGE_SIDE})"
            )
        };
        let positive = |part: &str| {
            part.parse::<u32>()
                .ok()
                .filter(|&n| (1..=MAX_IMAGE_SIDE).contains(&n))
        };
        match text.split_once(['x', 'X']) {
            None => Ok(Resize {
                width: positive(text).ok_or_else(bad)?,
                height: None,
            }),
            Some((w, h)) => Ok(Resize {
                width: positive(w).ok_or_else(bad)?,
                height: Some(positive(h).ok_or_else(bad)?),
            }),
        }
    }
}

/// One camera's kept images, in time order, before they are stored.
struct CameraInput {
    name: String,
    images: Vec<InputImage>,
    /// Size of the input images (before `resize`), pixels.
    input_size: (u32, u32),
    /// Whether the images are already at their stored size (ffmpeg resized them).
    resized: bool,
}

struct InputImage {
    path: PathBuf,
    timestamp_ns: i64,
}

/// What an ingest wrote, and how it chose the frames it kept.
pub struct VideoIngest {
    pub scene: Scene,
    /// One line on the sampling: what was assumed (`--input-fps`) and what was dropped (`--hz`).
    pub sampling: String,
}

/// Ingests `input` — a folder of frames, a video file, or with `options.multi` a folder of
/// per-camera frame folders — into the scene folder `scene_dir` and returns its manifest.
/// `progress` counts stored images.
pub fn ingest(
    input: &Path,
    scene_dir: &Path,
    options: &VideoOptions,
    progress: &ProgressBar,
) -> Result<VideoIngest> {
    check_options(options)?;
    let output = SceneOutput::create(scene_dir)?;
    let rate = match options.rate {
        Rate::Hz(hz) => format!("at {hz} Hz (--hz)"),
        Rate::All => "(--hz all)".to_string(),
    };
    let mut sampling = String::new();
    let mut cameras = if options.multi {
        multi_camera_inputs(input, options)?
    } else if input.is_dir() {
        let name = options.camera.as_deref().unwrap_or(DEFAULT_CAMERA);
        check_camera_name(name, input)?;
        let images = folder_images(input)?;
        let selected = select_folder_frames(options, images.len());
        sampling = format!(
            "{} images at {} fps (--input-fps) span {:.2} s; ",
            images.len(),
            options.folder_fps,
            images.len() as f64 / options.folder_fps
        );
        vec![folder_input(input, name, &images, &selected, options)?]
    } else if input.is_file() {
        let name = options.camera.as_deref().unwrap_or(DEFAULT_CAMERA);
        check_camera_name(name, input)?;
        let extracted = ffmpeg::extract(
            input,
            &output.dir().join(".ffmpeg"),
            options.rate,
            options.start_s,
            options.duration_s,
            options.resize,
        )?;
        vec![CameraInput {
            name: name.to_string(),
            images: extracted
                .frames
                .into_iter()
                .map(|f| InputImage {
                    path: f.path,
                    timestamp_ns: f.timestamp_ns,
                })
                .collect(),
            input_size: extracted.input_size,
            resized: true,
        }]
    } else {
        return Err(Error::input(
            input,
            "does not exist (expected a folder of frames or a video file)",
        ));
    };

    progress.set_length(cameras.iter().map(|c| c.images.len() as u64).sum());
    let mut scene_cameras = Vec::with_capacity(cameras.len());
    let mut samples_by_camera = Vec::with_capacity(cameras.len());
    for camera in &mut cameras {
        let (stored, size) = store_images(camera, options.resize, &output, progress)?;
        scene_cameras.push(scene_camera(&camera.name, camera.input_size, size, options));
        samples_by_camera.push(stored);
    }
    let _ = std::fs::remove_dir_all(output.dir().join(".ffmpeg"));

    let frame_count = samples_by_camera.first().map_or(0, Vec::len);
    let frames = (0..frame_count)
        .map(|index| {
            let samples: Vec<CameraSample> = samples_by_camera
                .iter_mut()
                .map(|stored| std::mem::replace(&mut stored[index], placeholder_sample()))
                .collect();
            Frame {
                index: index as u32,
                timestamp_ns: samples[0].timestamp_ns,
                T_world_from_ego: Rigid3::identity().to_rows(),
                samples,
                lidar: None,
            }
        })
        .collect();
    let known_intrinsics = options.intrinsics.is_some() || options.fov_deg.is_some();
    let names: Vec<String> = scene_cameras
        .iter()
        .map(|c: &Camera| c.name.clone())
        .collect();
    let scene = Scene {
        schema_version: SCHEMA_VERSION,
        source: source(
            "video",
            &input
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
            serde_json::to_value(options).map_err(|e| Error::Failed(e.to_string()))?,
        ),
        cameras: scene_cameras,
        frames,
        unknown: Unknown {
            intrinsics: if known_intrinsics {
                Vec::new()
            } else {
                names.clone()
            },
            T_ego_from_camera: names,
            T_world_from_ego: true,
        },
    };
    output.finish(&scene)?;
    let kept = scene.frames.len();
    sampling.push_str(&format!(
        "kept {kept} frame{} {rate}",
        if kept == 1 { "" } else { "s" }
    ));
    Ok(VideoIngest { scene, sampling })
}

fn placeholder_sample() -> CameraSample {
    CameraSample {
        camera: String::new(),
        timestamp_ns: 0,
        image: String::new(),
        T_world_from_ego: None,
        depth: None,
    }
}

fn check_options(options: &VideoOptions) -> Result<()> {
    let bad = |what: String| Err(Error::Input(format!("talo ingest video: {what}")));
    if !(options.folder_fps.is_finite() && options.folder_fps > 0.0) {
        return bad(format!(
            "--input-fps {} (expected a positive frame rate)",
            options.folder_fps
        ));
    }
    if !(options.start_s.is_finite() && options.start_s >= 0.0) {
        return bad(format!(
            "--start {} (expected seconds ≥ 0)",
            options.start_s
        ));
    }
    if let Some(d) = options.duration_s.filter(|d| !(d.is_finite() && *d > 0.0)) {
        return bad(format!("--duration {d} (expected seconds > 0)"));
    }
    if let Some(fov) = options.fov_deg.filter(|f| !(*f > 0.0 && *f < 180.0)) {
        return bad(format!("--fov-deg {fov} (expected degrees in (0, 180))"));
    }
    if let Some(k) = &options.intrinsics
        && !k.is_valid()
    {
        return bad(format!(
            "--intrinsics {},{},{},{} (expected positive focal lengths and finite values)",
            k.fx, k.fy, k.cx, k.cy
        ));
    }
    Ok(())
}

/// Camera names are image sub-folders; the schema allows letters, digits, `_`, `.` and `-`.
fn check_camera_name(name: &str, input: &Path) -> Result<()> {
    let valid = !name.is_empty()
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '.' | '-'));
    if valid {
        Ok(())
    } else {
        Err(Error::input(
            input,
            format!(
                "camera name {name:?} is not allowed (expected letters, digits, '_', '.' or '-')"
            ),
        ))
    }
}

/// The JPEG and PNG files of a folder, in natural name order (other files are ignored).
fn folder_images(folder: &Path) -> Result<Vec<PathBuf>> {
    let entries = std::fs::read_dir(folder)
        .map_err(|e| Error::input(folder, format!("cannot read folder: {e}")))?;
    let mut images = Vec::new();
    for entry in entries {
        let path = entry
            .map_err(|e| Error::input(folder, format!("cannot read folder: {e}")))?
            .path();
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let extension = path
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase())
            .unwrap_or_default();
        if !name.starts_with('.')
            && matches!(extension.as_str(), "jpg" | "jpeg" | "png")
            && path.is_file()
        {
            images.push(path);
        }
    }
    images.sort_by(|a, b| natural_cmp(&a.to_string_lossy(), &b.to_string_lossy()));
    if images.is_empty() {
        return Err(Error::input(
            folder,
            "holds no JPEG or PNG images (expected a folder of frames, or a video file)",
        ));
    }
    Ok(images)
}

/// Name order with runs of digits compared as numbers: `frame2` < `frame10` < `frame10b`.
fn natural_cmp(a: &str, b: &str) -> Ordering {
    let (mut a, mut b) = (a, b);
    loop {
        match (a.chars().next(), b.chars().next()) {
            (None, None) => return Ordering::Equal,
            (None, Some(_)) => return Ordering::Less,
            (Some(_), None) => return Ordering::Greater,
            (Some(ca), Some(cb)) if ca.is_ascii_digit() && cb.is_ascii_digit() => {
                let da = a.len() - a.trim_start_matches(|c: char| c.is_ascii_digit()).len();
                let db = b.len() - b.trim_start_matches(|c: char| c.is_ascii_digit()).len();
                let (na, nb) = (&a[..da], &b[..db]);
                let (va, vb) = (na.trim_start_matches('0'), nb.trim_start_matches('0'));
                let order = va
                    .len()
                    .cmp(&vb.len())
                    .then_with(|| va.cmp(vb))
                    .then_with(|| na.len().cmp(&nb.len()));
                if order != Ordering::Equal {
                    return order;
                }
                (a, b) = (&a[da..], &b[db..]);
            }
            (Some(ca), Some(cb)) => {
                if ca != cb {
                    return ca.cmp(&cb);
                }
                (a, b) = (&a[ca.len_utf8()..], &b[cb.len_utf8()..]);
            }
        }
    }
}

/// Time of image `i` of a folder of frames, ns.
fn folder_timestamp_ns(i: usize, folder_fps: f64) -> i64 {
    (i as f64 * 1e9 / folder_fps).round() as i64
}

/// Positions of the kept images of a folder of `count` frames: within the time range, at the rate.
fn select_folder_frames(options: &VideoOptions, count: usize) -> Vec<usize> {
    let start_ns = (options.start_s * 1e9).round() as i64;
    let end_ns = options
        .duration_s
        .map_or(i64::MAX, |d| start_ns + (d * 1e9).round() as i64);
    let in_range: Vec<usize> = (0..count)
        .filter(|&i| {
            let t = folder_timestamp_ns(i, options.folder_fps);
            t >= start_ns && t < end_ns
        })
        .collect();
    let times: Vec<i64> = in_range
        .iter()
        .map(|&i| folder_timestamp_ns(i, options.folder_fps))
        .collect();
    options
        .rate
        .select(&times)
        .into_iter()
        .map(|k| in_range[k])
        .collect()
}

fn folder_input(
    input: &Path,
    name: &str,
    images: &[PathBuf],
    selected: &[usize],
    options: &VideoOptions,
) -> Result<CameraInput> {
    let first = selected.first().map(|&i| &images[i]).ok_or_else(|| {
        Error::input(
            input,
            format!(
                "no frames between {} s and {} (expected --start/--duration within the {} images at {} Hz)",
                options.start_s,
                options
                    .duration_s
                    .map_or("the end".to_string(), |d| format!("{} s", options.start_s + d)),
                images.len(),
                options.folder_fps
            ),
        )
    })?;
    let input_size = image::image_dimensions(first).map_err(|e| {
        Error::input(
            first,
            format!("not a readable image: {e} (expected JPEG or PNG)"),
        )
    })?;
    Ok(CameraInput {
        name: name.to_string(),
        images: selected
            .iter()
            .map(|&i| InputImage {
                path: images[i].clone(),
                timestamp_ns: folder_timestamp_ns(i, options.folder_fps),
            })
            .collect(),
        input_size,
        resized: false,
    })
}

/// `--multi`: one folder of frames per camera, synchronised by position; the reference first.
fn multi_camera_inputs(root: &Path, options: &VideoOptions) -> Result<Vec<CameraInput>> {
    let entries = std::fs::read_dir(root)
        .map_err(|e| Error::input(root, format!("cannot read folder: {e}")))?;
    let mut folders: Vec<PathBuf> = entries
        .filter_map(|entry| entry.ok().map(|e| e.path()))
        .filter(|p| {
            p.is_dir()
                && !p
                    .file_name()
                    .is_some_and(|n| n.to_string_lossy().starts_with('.'))
        })
        .collect();
    folders.sort_by(|a, b| natural_cmp(&a.to_string_lossy(), &b.to_string_lossy()));
    if folders.is_empty() {
        return Err(Error::input(
            root,
            "holds no sub-folders (expected one folder of frames per camera with --multi)",
        ));
    }
    let mut named: Vec<(String, PathBuf)> = folders
        .into_iter()
        .map(|f| {
            let name = f
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            (name, f)
        })
        .collect();
    if let Some(reference) = &options.camera {
        let position = named
            .iter()
            .position(|(n, _)| n == reference)
            .ok_or_else(|| {
                Error::input(
                    root,
                    format!(
                        "no camera folder {reference:?} (expected one of {})",
                        named
                            .iter()
                            .map(|(n, _)| n.as_str())
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                )
            })?;
        let reference = named.remove(position);
        named.insert(0, reference);
    }
    let mut listed = Vec::with_capacity(named.len());
    for (name, folder) in &named {
        check_camera_name(name, folder)?;
        listed.push(folder_images(folder)?);
    }
    let count = listed[0].len();
    for ((_, folder), images) in named.iter().zip(&listed) {
        if images.len() != count {
            return Err(Error::input(
                folder,
                format!(
                    "holds {} images but {} holds {count} (expected synchronised cameras: one image per frame in each folder)",
                    images.len(),
                    named[0].1.display()
                ),
            ));
        }
    }
    let selected = select_folder_frames(options, count);
    named
        .iter()
        .zip(&listed)
        .map(|((name, _), images)| folder_input(root, name, images, &selected, options))
        .collect()
}

/// Stores a camera's images as `images/<camera>/<frame:06>.<jpg|png>` and returns their samples
/// and the stored size. Every image is decoded, so an unreadable one fails here, naming it.
fn store_images(
    camera: &CameraInput,
    resize: Option<Resize>,
    output: &SceneOutput,
    progress: &ProgressBar,
) -> Result<(Vec<CameraSample>, (u32, u32))> {
    let stored_size = match resize {
        Some(r) if !camera.resized => {
            let (width, height) = r.apply(camera.input_size.0, camera.input_size.1);
            if height > MAX_IMAGE_SIDE {
                return Err(Error::input(
                    &camera.images[0].path,
                    format!(
                        "--resize {} makes the {}×{} images {width}×{height} (expected each side at most {MAX_IMAGE_SIDE} pixels; give WIDTHxHEIGHT)",
                        r.width, camera.input_size.0, camera.input_size.1
                    ),
                ));
            }
            (width, height)
        }
        _ => image::image_dimensions(&camera.images[0].path).map_err(|e| {
            Error::input(
                &camera.images[0].path,
                format!("not a readable image: {e} (expected JPEG or PNG)"),
            )
        })?,
    };
    let expected_input = if camera.resized {
        stored_size
    } else {
        camera.input_size
    };
    let samples = camera
        .images
        .par_iter()
        .enumerate()
        .map(|(index, input)| {
            let unreadable = |e: &dyn std::fmt::Display| {
                Error::input(
                    &input.path,
                    format!("not a readable image: {e} (expected JPEG or PNG)"),
                )
            };
            let bytes = std::fs::read(&input.path).map_err(|e| unreadable(&e))?;
            let format = image::guess_format(&bytes).map_err(|e| unreadable(&e))?;
            let extension = match format {
                ImageFormat::Jpeg => "jpg",
                ImageFormat::Png => "png",
                other => return Err(unreadable(&format!("{other:?} data"))),
            };
            let decoded =
                image::load_from_memory_with_format(&bytes, format).map_err(|e| unreadable(&e))?;
            if (decoded.width(), decoded.height()) != expected_input {
                return Err(Error::input(
                    &input.path,
                    format!(
                        "is {}×{} (expected {}×{} as the camera's first image; a camera's images share one size)",
                        decoded.width(),
                        decoded.height(),
                        expected_input.0,
                        expected_input.1
                    ),
                ));
            }
            let bytes = if stored_size == expected_input {
                bytes
            } else {
                encode(
                    &decoded.resize_exact(
                        stored_size.0,
                        stored_size.1,
                        image::imageops::FilterType::Lanczos3,
                    ),
                    format,
                )
                .map_err(|e| Error::input(&input.path, format!("cannot re-encode: {e}")))?
            };
            let image = scene::image_path(&camera.name, index as u32, extension);
            output.write_bytes(&image, &bytes)?;
            progress.inc(1);
            Ok(CameraSample {
                camera: camera.name.clone(),
                timestamp_ns: input.timestamp_ns,
                image,
                T_world_from_ego: None,
                depth: None,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    Ok((samples, stored_size))
}

fn encode(image: &image::DynamicImage, format: ImageFormat) -> image::ImageResult<Vec<u8>> {
    let mut bytes = Vec::new();
    match format {
        ImageFormat::Jpeg => image::DynamicImage::ImageRgb8(image.to_rgb8()).write_with_encoder(
            image::codecs::jpeg::JpegEncoder::new_with_quality(Cursor::new(&mut bytes), 95),
        )?,
        _ => image.write_to(&mut Cursor::new(&mut bytes), ImageFormat::Png)?,
    }
    Ok(bytes)
}

/// The camera of the manifest: the given intrinsics scaled to the stored size, or those of the
/// field of view, else the prior (and the camera is listed in `unknown.intrinsics`).
fn scene_camera(
    name: &str,
    input_size: (u32, u32),
    stored_size: (u32, u32),
    options: &VideoOptions,
) -> Camera {
    let (width, height) = stored_size;
    let intrinsics = if let Some(k) = options.intrinsics {
        // Pixel centres: the centre of input pixel 0 is at 0, so u_stored = s·(u + ½) − ½.
        let sx = width as f64 / input_size.0 as f64;
        let sy = height as f64 / input_size.1 as f64;
        Intrinsics {
            fx: k.fx * sx,
            fy: k.fy * sy,
            cx: (k.cx + 0.5) * sx - 0.5,
            cy: (k.cy + 0.5) * sy - 0.5,
        }
    } else if let Some(fov_deg) = options.fov_deg {
        let f = (width as f64 / 2.0) / (fov_deg.to_radians() / 2.0).tan();
        Intrinsics {
            fx: f,
            fy: f,
            cx: (width as f64 - 1.0) / 2.0,
            cy: (height as f64 - 1.0) / 2.0,
        }
    } else {
        Intrinsics::prior(width, height)
    };
    Camera {
        name: name.to_string(),
        width,
        height,
        intrinsics,
        distortion: Distortion::none(),
        T_ego_from_camera: T_EGO_FROM_CAMERA_UNKNOWN,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn natural_order_compares_digit_runs_as_numbers() {
        let mut names = vec![
            "frame10.png",
            "frame2.png",
            "frame1.png",
            "frame02b.png",
            "a.png",
        ];
        names.sort_by(|a, b| natural_cmp(a, b));
        assert_eq!(
            names,
            [
                "a.png",
                "frame1.png",
                "frame2.png",
                "frame02b.png",
                "frame10.png"
            ]
        );
        assert_eq!(natural_cmp("img_007", "img_7"), Ordering::Greater);
        assert_eq!(natural_cmp("x9", "x10"), Ordering::Less);
    }

    #[test]
    fn resize_keeps_the_aspect_ratio_without_a_height() {
        assert_eq!(
            "640".parse::<Resize>().unwrap().apply(1920, 1080),
            (640, 360)
        );
        assert_eq!(
            "64x48".parse::<Resize>().unwrap().apply(1920, 1080),
            (64, 48)
        );
        assert!("0".parse::<Resize>().is_err());
        assert!("64x".parse::<Resize>().is_err());
    }

    #[test]
    fn folder_frames_are_selected_within_the_range_at_the_rate() {
        let options = VideoOptions {
            rate: Rate::Hz(5.0),
            folder_fps: 10.0,
            start_s: 0.2,
            duration_s: Some(0.6),
            ..VideoOptions::default()
        };
        assert_eq!(select_folder_frames(&options, 20), vec![2, 4, 6]);
    }

    #[test]
    fn given_intrinsics_follow_the_resize_with_pixel_centres() {
        let options = VideoOptions {
            intrinsics: Some(Intrinsics {
                fx: 100.0,
                fy: 90.0,
                cx: 63.5,
                cy: 47.5,
            }),
            ..VideoOptions::default()
        };
        let camera = scene_camera("cam0", (128, 96), (64, 48), &options);
        assert_eq!(
            camera.intrinsics,
            Intrinsics {
                fx: 50.0,
                fy: 45.0,
                cx: 31.5,
                cy: 23.5
            }
        );
    }
}
