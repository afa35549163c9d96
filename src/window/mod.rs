//! Windows: the temporal window schedule (paper eq. 1) and the window prediction a model makes
//! for one window, with its `.npz` file format (DESIGN.md §3.2, `schemas/predictions.md`), which is
//! also the run folder's cache.

use crate::geom::{Mat3, Rigid3, Vec3};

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
    /// Network resolution.
    pub height: usize,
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

    pub fn is_empty(&self) -> bool {
        self.frame.is_empty()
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
