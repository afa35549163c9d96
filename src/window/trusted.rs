//! The pixels of a window that its alignment trusts (those at or above its confidence threshold),
//! held apart from the rest: a bit per pixel saying which, and the trusted pixels' points,
//! confidences and colours packed in pixel order. Every stage of the alignment and the map read
//! only these, so a window being aligned holds them alone, not its full arrays: at the default
//! percentile about two fifths of the bytes.

use rayon::prelude::*;

use super::WindowPrediction;

/// The trusted pixels of each image of a window, in the order of its images.
#[derive(Clone, Debug, PartialEq)]
pub struct TrustedPixels {
    pub images: Vec<TrustedImage>,
}

/// The trusted pixels of one image of `H × W` pixels (`v·W + u`).
#[derive(Clone, Debug, PartialEq)]
pub struct TrustedImage {
    /// A bit per pixel, set where it is trusted, least significant bit first.
    bits: Vec<u64>,
    /// The number of trusted pixels before each word of `bits`.
    before: Vec<u32>,
    /// Of each trusted pixel in order: its point, in model units.
    pub points: Vec<[f32; 3]>,
    /// Its confidence.
    pub conf: Vec<f32>,
    /// Its colour; empty where the prediction was made without its images.
    pub rgb: Vec<[u8; 3]>,
}

impl TrustedPixels {
    /// The pixels of `prediction` whose confidence is positive and at least `threshold`.
    pub fn of(prediction: &WindowPrediction, threshold: f32) -> TrustedPixels {
        let images = (0..prediction.len())
            .into_par_iter()
            .map(|s| TrustedImage::of(prediction, s, threshold))
            .collect();
        TrustedPixels { images }
    }
}

impl TrustedImage {
    fn of(prediction: &WindowPrediction, s: usize, threshold: f32) -> TrustedImage {
        let pixels = prediction.pixels();
        let offset = s * pixels;
        let conf = prediction.image_conf(s);
        let trusted = |c: f32| c > 0.0 && c >= threshold;
        let bits: Vec<u64> = conf
            .chunks(64)
            .map(|chunk| {
                chunk
                    .iter()
                    .enumerate()
                    .fold(0u64, |word, (i, &c)| word | u64::from(trusted(c)) << i)
            })
            .collect();
        let mut before = Vec::with_capacity(bits.len());
        let mut count = 0u32;
        for word in &bits {
            before.push(count);
            count += word.count_ones();
        }
        let (values, colours) = (prediction.image_points(s), prediction.rgb.as_ref());
        let count = count as usize;
        let mut points = Vec::with_capacity(count);
        let mut confidences = Vec::with_capacity(count);
        let mut rgb = Vec::with_capacity(if colours.is_some() { count } else { 0 });
        for pixel in set_bits(&bits) {
            points.push([
                values[3 * pixel],
                values[3 * pixel + 1],
                values[3 * pixel + 2],
            ]);
            confidences.push(conf[pixel]);
            if let Some(colours) = colours {
                let i = 3 * (offset + pixel);
                rgb.push([colours[i], colours[i + 1], colours[i + 2]]);
            }
        }
        TrustedImage {
            bits,
            before,
            points,
            conf: confidences,
            rgb,
        }
    }

    /// The number of trusted pixels.
    pub fn len(&self) -> usize {
        self.conf.len()
    }

    /// Whether no pixel is trusted.
    pub fn is_empty(&self) -> bool {
        self.conf.is_empty()
    }

    /// The bits of the trusted pixels, 64 pixels a word.
    pub fn bits(&self) -> &[u64] {
        &self.bits
    }

    /// Whether `pixel` is trusted.
    pub fn contains(&self, pixel: usize) -> bool {
        self.bits[pixel / 64] >> (pixel % 64) & 1 == 1
    }

    /// The place of `pixel` among the trusted pixels (its index into `points`, `conf`, `rgb`),
    /// if it is one.
    pub fn rank(&self, pixel: usize) -> Option<usize> {
        let (w, b) = (pixel / 64, pixel % 64);
        let word = self.bits[w];
        (word >> b & 1 == 1)
            .then(|| self.before[w] as usize + (word & ((1u64 << b) - 1)).count_ones() as usize)
    }

    /// The trusted pixels, in increasing order.
    pub fn pixels(&self) -> impl Iterator<Item = usize> + '_ {
        set_bits(&self.bits)
    }

    /// The colour of the `i`-th trusted pixel, or grey where the prediction was made without its
    /// images (as [`WindowPrediction::colour`]).
    pub fn colour(&self, i: usize) -> [u8; 3] {
        self.rgb.get(i).copied().unwrap_or([160, 160, 160])
    }
}

/// The indices of the set bits of `bits` (64 a word, least significant first), in increasing
/// order.
pub fn set_bits(bits: &[u64]) -> impl Iterator<Item = usize> + '_ {
    bits.iter().enumerate().flat_map(|(w, &word)| {
        let mut rest = word;
        std::iter::from_fn(move || {
            (rest != 0).then(|| {
                let bit = rest.trailing_zeros() as usize;
                rest &= rest - 1;
                64 * w + bit
            })
        })
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A prediction of 3 images of 13 × 11 pixels (not a multiple of a word's 64), a tenth of
    /// them with no confidence, the others uniform in (0, 1).
    fn prediction(rgb: bool) -> WindowPrediction {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let (s, height, width) = (3, 11, 13);
        let n = s * height * width;
        WindowPrediction {
            frame: vec![0, 1, 2],
            camera: vec![0; s],
            K: vec![crate::geom::Mat3::identity(); s],
            T_window_from_camera: vec![crate::geom::Rigid3::identity(); s],
            height,
            width,
            points: (0..3 * n).map(|_| rng.random::<f32>() * 10.0).collect(),
            conf: (0..n)
                .map(|_| match rng.random::<f64>() {
                    x if x < 0.1 => 0.0,
                    _ => rng.random::<f32>(),
                })
                .collect(),
            rgb: rgb.then(|| (0..3 * n).map(|_| rng.random::<u8>()).collect()),
        }
    }

    #[test]
    fn trusted_pixels_are_those_at_or_above_the_threshold_with_their_values_in_order() {
        let prediction = prediction(true);
        let threshold = 0.4;
        let trusted = TrustedPixels::of(&prediction, threshold);
        assert_eq!(trusted.images.len(), prediction.len());
        for (s, image) in trusted.images.iter().enumerate() {
            let expected: Vec<usize> = (0..prediction.pixels())
                .filter(|&p| prediction.image_conf(s)[p] >= threshold)
                .collect();
            assert!(!expected.is_empty() && expected.len() < prediction.pixels());
            assert_eq!(image.pixels().collect::<Vec<_>>(), expected);
            assert_eq!(image.len(), expected.len());
            for pixel in 0..prediction.pixels() {
                let Some(i) = image.rank(pixel) else {
                    assert!(!expected.contains(&pixel) && !image.contains(pixel));
                    continue;
                };
                assert!(image.contains(pixel));
                assert_eq!(expected[i], pixel);
                let q = &prediction.image_points(s)[3 * pixel..3 * pixel + 3];
                assert_eq!(image.points[i], [q[0], q[1], q[2]]);
                assert_eq!(image.conf[i], prediction.image_conf(s)[pixel]);
                let full = s * prediction.pixels() + pixel;
                assert_eq!(image.colour(i), prediction.colour(full));
            }
        }
    }

    #[test]
    fn a_prediction_without_colours_reads_grey() {
        let prediction = prediction(false);
        let trusted = TrustedPixels::of(&prediction, 0.5);
        let image = &trusted.images[0];
        assert!(!image.is_empty() && image.rgb.is_empty());
        assert_eq!(image.colour(0), [160, 160, 160]);
    }
}
