//! A window prediction placed in the world: its images and poses, its confidence threshold, the
//! pixels trusted at it (the only ones any stage reads, so the window holds them alone from the
//! moment it is placed), its scale and `T_world_from_window`, with the per-pixel queries the
//! stages share, and the overlap between two consecutive windows (the images they both contain).

use rayon::prelude::*;

use super::propagation::Observation;
use super::rig::WindowPoses;
use crate::error::{Error, Result};
use crate::geom::{Rigid3, Vec3};
use crate::run::WINDOWS_DIR;
use crate::window::{
    DROPPED_CONFIDENCE, SparseImage, SparsePixels, SparseWindow, WindowPrediction, set_bits,
    window_file_name,
};

pub struct Placed {
    /// Position of the window in the sequence.
    pub index: usize,
    /// The prediction's images and poses as the model made them, its pose translations read
    /// multiplied by `scale` ([`Self::camera_pose`]); its pixel arrays are dropped
    /// ([`WindowPrediction::drop_pixels`]), what is read of them is in `trusted`.
    pub prediction: WindowPrediction,
    /// The pixels at or above `threshold`, their points read multiplied by `scale`
    /// ([`Self::point_in_window`]).
    pub trusted: SparsePixels,
    pub scale: f64,
    pub threshold: f32,
    pub T_world_from_window: Rigid3,
}

impl Placed {
    /// Window `index`, read as `window`, trusted at and above its confidence `percentile`
    /// ([`kept_threshold`]), unscaled and not yet placed. Its other pixels are dropped.
    pub fn new(index: usize, window: SparseWindow, percentile: f64) -> Result<Self> {
        let threshold = kept_threshold(window.threshold(percentile), percentile, index)?;
        let SparseWindow {
            prediction,
            pixels: mut trusted,
            ..
        } = window;
        trusted.retain_at(threshold);
        Ok(Placed {
            index,
            prediction,
            trusted,
            scale: 1.0,
            threshold,
            T_world_from_window: Rigid3::identity(),
        })
    }

    /// Multiplies the scale the window's points and pose translations are read at by `factor`.
    pub fn rescale(&mut self, factor: f64) {
        self.scale *= factor;
    }

    /// The confidence of image `s`'s confident `pixel`.
    pub fn confidence(&self, s: usize, pixel: usize) -> f32 {
        let image = &self.trusted.images[s];
        image.conf[trusted_rank(image, pixel)]
    }

    /// The mean distance of the window's confident points from its origin (the first reference
    /// camera): the unit VGGT's training normalises every window to (1), so thresholds stated in
    /// VGGT's units become this window's by multiplying with it. 1 when no point is confident.
    pub fn normalisation(&self) -> f64 {
        let (mut sum, mut count) = (0.0, 0usize);
        for s in 0..self.prediction.len() {
            for point in self.confident_points_in_window(s) {
                sum += point.norm();
                count += 1;
            }
        }
        if count > 0 && sum > 0.0 {
            sum / count as f64
        } else {
            1.0
        }
    }

    /// The point of image `s` at its confident `pixel`, in the window frame: the predicted point
    /// scaled in single precision, `p · (scale as f32)`, as the map's writer scales it
    /// ([`crate::run::WindowAlignment::placed_points`]), so both see the same bits.
    pub fn point_in_window(&self, s: usize, pixel: usize) -> Vec3 {
        let image = &self.trusted.images[s];
        scaled(&image.points[trusted_rank(image, pixel)], self.scale)
    }

    /// [`Self::point_in_window`] of each confident pixel of image `s`, in pixel order.
    pub fn confident_points_in_window(&self, s: usize) -> impl Iterator<Item = Vec3> + '_ {
        let image = &self.trusted.images[s];
        image.points.iter().map(|p| scaled(p, self.scale))
    }

    /// `T_window_from_camera` of image `s`, its translation scaled.
    pub fn camera_pose(&self, s: usize) -> Rigid3 {
        let T = &self.prediction.T_window_from_camera[s];
        Rigid3::new(T.rotation, self.camera_centre(s))
    }

    /// The centre of image `s`'s camera, in the window frame.
    pub fn camera_centre(&self, s: usize) -> Vec3 {
        self.scale * self.prediction.T_window_from_camera[s].translation
    }

    /// `(frame, camera, T_window_from_camera)` of every image, their translations scaled.
    pub fn image_poses(&self) -> WindowPoses {
        (0..self.prediction.len())
            .map(|s| {
                (
                    self.prediction.frame[s],
                    self.prediction.camera[s],
                    self.camera_pose(s),
                )
            })
            .collect()
    }

    /// A control point's observation in this window at image `s`'s `pixel`, at `position` in the
    /// world.
    pub fn observation(&self, s: usize, pixel: usize, position: Vec3) -> Observation {
        Observation {
            window: self.index as u32,
            image: s as u16,
            pixel: pixel as u32,
            position,
            camera: self
                .T_world_from_window
                .transform_point(&self.camera_centre(s)),
        }
    }

    /// The point of image `s` at `pixel`, in the world.
    pub fn point_in_world(&self, s: usize, pixel: usize) -> Vec3 {
        self.T_world_from_window
            .transform_point(&self.point_in_window(s, pixel))
    }

    /// Image `s` as the propagation searches it.
    pub fn view(&self, s: usize) -> View<'_> {
        View {
            placed: self,
            s,
            T_camera_from_world: (self.T_world_from_window * self.camera_pose(s)).inverse(),
        }
    }
}

/// `p · (scale as f32)`, in double precision.
fn scaled(p: &[f32; 3], scale: f64) -> Vec3 {
    let f = scale as f32;
    Vec3::new((p[0] * f) as f64, (p[1] * f) as f64, (p[2] * f) as f64)
}

/// The place of `pixel` among `image`'s confident pixels; the stages ask for confident pixels
/// only.
fn trusted_rank(image: &SparseImage, pixel: usize) -> usize {
    image
        .rank(pixel)
        .expect("the stages read the points of confident pixels only")
}

/// One image of a placed window with its camera placed in the world, once for every point
/// searched in it.
pub struct View<'a> {
    placed: &'a Placed,
    s: usize,
    T_camera_from_world: Rigid3,
}

impl View<'_> {
    /// The pixel `(u, v)` (continuous, OpenCV convention) where the image sees `point_in_world`,
    /// if it is in front of the camera.
    pub fn project(&self, point_in_world: &Vec3) -> Option<(f64, f64)> {
        let p = self.T_camera_from_world.transform_point(point_in_world);
        if p.z <= 0.0 {
            return None;
        }
        let K = &self.placed.prediction.K[self.s];
        Some((
            K[(0, 0)] * p.x / p.z + K[(0, 1)] * p.y / p.z + K[(0, 2)],
            K[(1, 1)] * p.y / p.z + K[(1, 2)],
        ))
    }

    /// The pixel of `confident` within the `side × side` neighbourhood of `(u, v)` (the part of
    /// it inside the image) whose point is nearest to `point_in_world`, with its distance.
    pub fn nearest_in_neighbourhood(
        &self,
        (u, v): (f64, f64),
        side: usize,
        point_in_world: &Vec3,
        confident: &BothConfident,
    ) -> Option<(usize, f64)> {
        let prediction = &self.placed.prediction;
        let (width, height) = (prediction.width as i64, prediction.height as i64);
        let half = (side / 2) as i64;
        let within = |centre: f64, size: i64| {
            let c = centre.round() as i64;
            c.saturating_sub(half).max(0)..c.saturating_add(half + 1).min(size)
        };
        let (columns, rows) = (within(u, width), within(v, height));
        let mut best: Option<(usize, f64)> = None;
        for y in rows {
            for x in columns.clone() {
                let pixel = (y * width + x) as usize;
                if !confident.contains(pixel) {
                    continue;
                }
                let distance = (self.placed.point_in_world(self.s, pixel) - point_in_world).norm();
                if best.is_none_or(|(_, d)| distance < d) {
                    best = Some((pixel, distance));
                }
            }
        }
        best
    }
}

/// The confidence `threshold` of window `k` at `percentile`, refused (exit 2) where the
/// `percentile` ranks among the pixels that the window's file, in the cache's compact layout, did
/// not keep ([`DROPPED_CONFIDENCE`]): their points are not in it.
pub fn kept_threshold(threshold: f32, percentile: f64, k: usize) -> Result<f32> {
    if threshold != DROPPED_CONFIDENCE {
        return Ok(threshold);
    }
    Err(Error::Input(format!(
        "{WINDOWS_DIR}/{}: the confidence percentile {percentile} is below the one the window's pixels were cached at (expected that percentile or a higher one: talo's cache keeps only the pixels a run trusts; reconstruct again at the lower percentile, which predicts the window again)",
        window_file_name(k)
    )))
}

/// The images two consecutive windows share, `(image in the earlier, image in the later)`, and
/// of each the pixels confident in both windows: what the scale, the control points and both
/// propagations walk, found once for all of them.
pub struct Overlap {
    pub pairs: Vec<(usize, usize)>,
    /// Of each pair, in the same order.
    pub confident: Vec<BothConfident>,
}

impl Overlap {
    pub fn between(earlier: &Placed, later: &Placed) -> Overlap {
        let (e, l) = (&earlier.prediction, &later.prediction);
        let pairs: Vec<(usize, usize)> = (0..e.len())
            .filter_map(|a| {
                (0..l.len())
                    .find(|&b| l.frame[b] == e.frame[a] && l.camera[b] == e.camera[a])
                    .map(|b| (a, b))
            })
            .collect();
        let confident = pairs
            .par_iter()
            .map(|&(a, b)| BothConfident::of(earlier, a, later, b))
            .collect();
        Overlap { pairs, confident }
    }

    /// The shared images with their confident pixels: `((a, b), pixels)`.
    pub fn images(&self) -> impl Iterator<Item = ((usize, usize), &BothConfident)> {
        self.pairs.iter().copied().zip(&self.confident)
    }

    /// The pairs of reference-camera images.
    pub fn reference_pairs<'a>(
        &'a self,
        earlier: &'a WindowPrediction,
        reference_camera: u32,
    ) -> impl Iterator<Item = (usize, usize)> + 'a {
        self.pairs
            .iter()
            .copied()
            .filter(move |(a, _)| earlier.camera[*a] == reference_camera)
    }
}

/// The pixels of one image two windows share that are confident in both, one bit per pixel
/// (`v·W + u`).
pub struct BothConfident {
    bits: Vec<u64>,
}

impl BothConfident {
    /// Image `a` of `earlier` and image `b` of `later`, the same image.
    fn of(earlier: &Placed, a: usize, later: &Placed, b: usize) -> BothConfident {
        let (ours, theirs) = (
            earlier.trusted.images[a].bits(),
            later.trusted.images[b].bits(),
        );
        let bits = ours.iter().zip(theirs).map(|(x, y)| x & y).collect();
        BothConfident { bits }
    }

    pub fn contains(&self, pixel: usize) -> bool {
        self.bits[pixel / 64] >> (pixel % 64) & 1 == 1
    }

    /// The pixels, in increasing order.
    pub fn iter(&self) -> impl Iterator<Item = usize> + '_ {
        set_bits(&self.bits)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_confident_holds_the_pixels_trusted_by_both_windows_in_order() {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        // The test windows have 40 × 30 pixels, not a multiple of the 64 bits of a word.
        let mut placed = |index, frames: std::ops::Range<u32>| {
            let mut prediction = crate::align::testing::window(frames, 1.0, 0.0);
            prediction.conf = (0..prediction.conf.len())
                .map(|_| {
                    if rng.random::<f64>() < 0.1 {
                        0.0
                    } else {
                        rng.random::<f32>()
                    }
                })
                .collect();
            let (conf, pixels) = (prediction.conf.clone(), prediction.pixels());
            let window = Placed::new(index, SparseWindow::of(prediction), 60.0).unwrap();
            let trusted = |s: usize, pixel: usize| {
                let c = conf[s * pixels + pixel];
                c > 0.0 && c >= window.threshold
            };
            let trusted: Vec<Vec<bool>> = (0..window.prediction.len())
                .map(|s| (0..pixels).map(|pixel| trusted(s, pixel)).collect())
                .collect();
            (window, trusted)
        };
        let ((earlier, trusted_earlier), (later, trusted_later)) =
            (placed(0, 0..4), placed(1, 2..6));
        let overlap = Overlap::between(&earlier, &later);
        assert!(!overlap.pairs.is_empty());
        for ((a, b), confident) in overlap.images() {
            let pixels = trusted_earlier[a].len();
            let expected: Vec<usize> = (0..pixels)
                .filter(|&pixel| trusted_earlier[a][pixel] && trusted_later[b][pixel])
                .collect();
            assert!(!expected.is_empty() && expected.len() < pixels);
            assert_eq!(confident.iter().collect::<Vec<_>>(), expected);
            for pixel in 0..pixels {
                assert_eq!(confident.contains(pixel), expected.contains(&pixel));
            }
        }
    }
}
