//! Windows: the temporal window schedule (paper eq. 1) and the window prediction a model makes
//! for one window, with its `.npz` file format (DESIGN.md §3.2, `schemas/predictions.md`), which is
//! also the run folder's cache (there in a compact layout of its confident pixels), and the truth
//! the simulated model records about its predictions.

mod npz;
mod pixels;
mod schedule;
mod sparse;
mod truth;

pub use npz::{
    ARRAYS, ROTATION_TOLERANCE, WindowFile, read_layout, read_poses, read_poses_hashed,
    read_prediction, read_sparse_window, read_window, read_window_file, window_file_name,
    write_confident, write_prediction,
};
pub use pixels::DROPPED_CONFIDENCE;
pub use schedule::{
    DEFAULT_WINDOW_NEW, DEFAULT_WINDOW_OVERLAP, FrameRange, ImageId, Schedule, ScheduleOptions,
    Window,
};
pub use sparse::{SparseImage, SparsePixels, SparseWindow, confidence_threshold, set_bits};
pub use truth::{
    CameraTruth, DepthBias, DistortionWave, ImageTruth, SimulationTruth, WindowDistortion,
};

use serde::{Deserialize, Serialize};

use crate::geom::{Mat3, Rigid3, Vec3};

/// The units a model's predictions are in, which decides whether the alignment estimates a scale
/// per window.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ScaleKind {
    /// Normalised per window, e.g. VGGT's mean point distance of 1 from the first camera.
    Normalised,
    /// An unknown scale per window (π³, the simulated model, imported predictions).
    UpToScale,
    /// Metres (MapAnything, π³X, `--metric`): no scale step.
    Metric,
}

impl ScaleKind {
    /// `metric` if the predictions are declared metric (`--metric`), else `up-to-scale`.
    pub fn declared(metric: bool) -> Self {
        if metric {
            ScaleKind::Metric
        } else {
            ScaleKind::UpToScale
        }
    }

    /// Whether the predictions are in metres.
    pub fn is_metric(self) -> bool {
        self == ScaleKind::Metric
    }
}

/// What a model predicts for one window of `S` images (time-major, then camera) at a network
/// resolution of `height × width` pixels. Arrays are flattened row-major in the `.npz` order.
#[derive(Clone, Debug, PartialEq)]
pub struct WindowPrediction {
    /// Scene frame index of each image, `[S]`.
    pub frame: Vec<u32>,
    /// Index into the scene's `cameras` of each image, `[S]`.
    pub camera: Vec<u32>,
    /// Pinhole intrinsics of each image in network pixels, `[S]`.
    pub K: Vec<Mat3>,
    /// Pose of each image in the window frame (OpenCV axes); the window's first reference-camera
    /// image is the identity, `[S]`.
    pub T_window_from_camera: Vec<Rigid3>,
    /// Network resolution, pixels.
    pub height: usize,
    /// See [`WindowPrediction::height`].
    pub width: usize,
    /// Pointmap in the window frame, `[S, H, W, 3]`, model units.
    pub points: Vec<f32>,
    /// Confidence, `[S, H, W]`; 0 = invalid or sky.
    pub conf: Vec<f32>,
    /// Colour of each pixel, `[S, H, W, 3]`, if the model's input images were kept.
    pub rgb: Option<Vec<u8>>,
}

impl WindowPrediction {
    /// Number of images.
    pub fn len(&self) -> usize {
        self.frame.len()
    }

    /// Whether the prediction has no images.
    pub fn is_empty(&self) -> bool {
        self.frame.is_empty()
    }

    /// Pixels per image, `H · W`.
    pub fn pixels(&self) -> usize {
        self.height * self.width
    }

    /// The colour of pixel `i` (`s·H·W + v·W + u`): its image's, or grey where the prediction was
    /// made without its images.
    pub fn colour(&self, i: usize) -> [u8; 3] {
        self.rgb.as_ref().map_or([160, 160, 160], |rgb| {
            [rgb[3 * i], rgb[3 * i + 1], rgb[3 * i + 2]]
        })
    }

    /// Frees the pixel arrays, keeping the images, their poses and the resolution: what is left
    /// of a prediction once its [`SparsePixels`] hold what is read of its pixels.
    pub fn drop_pixels(&mut self) {
        self.points = Vec::new();
        self.conf = Vec::new();
        self.rgb = None;
    }

    /// The pointmap of image `s`, `[H, W, 3]` flattened.
    pub fn image_points(&self, s: usize) -> &[f32] {
        let n = 3 * self.pixels();
        &self.points[s * n..(s + 1) * n]
    }

    /// The confidences of image `s`, `[H, W]` flattened.
    pub fn image_conf(&self, s: usize) -> &[f32] {
        let n = self.pixels();
        &self.conf[s * n..(s + 1) * n]
    }

    /// Whether the array sizes agree with `S`, `H` and `W`; the reason if not.
    pub fn check_sizes(&self) -> std::result::Result<(), String> {
        let (s, n) = (self.len(), self.pixels());
        let sizes = [
            ("camera", self.camera.len(), s),
            ("K", self.K.len(), s),
            ("T_window_from_camera", self.T_window_from_camera.len(), s),
            ("points", self.points.len(), 3 * s * n),
            ("conf", self.conf.len(), s * n),
            (
                "rgb",
                self.rgb.as_ref().map_or(3 * s * n, Vec::len),
                3 * s * n,
            ),
        ];
        for (name, found, expected) in sizes {
            if found != expected {
                return Err(format!(
                    "array `{name}` has {found} values (expected {expected} for S = {s}, H × W = {} × {})",
                    self.height, self.width
                ));
            }
        }
        if s == 0 || n == 0 {
            return Err("no images or no pixels (expected S, H, W ≥ 1)".into());
        }
        Ok(())
    }

    /// Whether this prediction is of the images of `window`, in its order; the array and the
    /// first difference if not.
    pub fn check_images(&self, window: &Window) -> std::result::Result<(), String> {
        let found: Vec<ImageId> = self
            .frame
            .iter()
            .zip(&self.camera)
            .map(|(&frame, &camera)| ImageId { frame, camera })
            .collect();
        if found == window.images {
            return Ok(());
        }
        let expected_frames: Vec<u32> = window.images.iter().map(|i| i.frame).collect();
        let expected_cameras: Vec<u32> = window.images.iter().map(|i| i.camera).collect();
        let (name, found, expected) = if self.frame != expected_frames {
            ("frame", &self.frame, expected_frames)
        } else {
            ("camera", &self.camera, expected_cameras)
        };
        Err(format!(
            "array `{name}` is {found:?} (expected {expected:?} for window {} of the schedule: frames {:?}, time-major then camera)",
            window.index, window.frames
        ))
    }

    /// The predicted point of image `s` at pixel `(u, v)`, in the window frame.
    pub fn point(&self, s: usize, v: usize, u: usize) -> Vec3 {
        let i = 3 * ((s * self.height + v) * self.width + u);
        Vec3::new(
            self.points[i] as f64,
            self.points[i + 1] as f64,
            self.points[i + 2] as f64,
        )
    }

    /// The confidence of image `s` at pixel `(u, v)`.
    pub fn confidence(&self, s: usize, v: usize, u: usize) -> f32 {
        self.conf[(s * self.height + v) * self.width + u]
    }
}
