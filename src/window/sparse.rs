//! A window's pixels held sparsely: of each image, a bit per pixel saying which pixels are held
//! and their points, confidences and colours packed in pixel order. The alignment and the map read
//! only the pixels at or above a window's confidence threshold, so a window being aligned holds
//! those alone ([`SparseWindow`]), never its full arrays: read from a cache file in the compact
//! layout, they are decoded straight into this form (`super::pixels`), and at the default
//! percentile they take about two fifths of the full arrays' bytes. Here too is the threshold
//! itself, the percentile of a window's positive confidences.

use rayon::prelude::*;

use super::{DROPPED_CONFIDENCE, WindowPrediction};

/// A window as the alignment reads it: its images and poses, and of its pixels only those with a
/// positive confidence that its file holds (all of them, or those a cache file in the compact
/// layout kept), with the number of positive ones it did not keep.
#[derive(Clone, Debug, PartialEq)]
pub struct SparseWindow {
    /// The images, their intrinsics and poses, and the resolution; no pixel arrays
    /// ([`WindowPrediction::drop_pixels`]).
    pub prediction: WindowPrediction,
    pub pixels: SparsePixels,
    /// Pixels of positive confidence not held, each below every one held
    /// ([`DROPPED_CONFIDENCE`]).
    pub dropped: usize,
}

impl SparseWindow {
    /// `prediction` with its pixels of positive confidence held sparsely, its arrays dropped.
    pub fn of(mut prediction: WindowPrediction) -> SparseWindow {
        let pixels = SparsePixels::of(&prediction, 0.0);
        prediction.drop_pixels();
        SparseWindow {
            prediction,
            pixels,
            dropped: 0,
        }
    }

    /// [`confidence_threshold`] of all the window's positive confidences, those not held
    /// included.
    pub fn threshold(&self, percentile: f64) -> f32 {
        let parts: Vec<&[f32]> = self.pixels.images.iter().map(|i| &i.conf[..]).collect();
        threshold_of(&parts, self.dropped, percentile)
    }
}

/// The held pixels of each image of a window, in the order of its images.
#[derive(Clone, Debug, PartialEq)]
pub struct SparsePixels {
    pub images: Vec<SparseImage>,
}

impl SparsePixels {
    /// The pixels of `prediction` whose confidence is positive and at least `threshold`.
    pub fn of(prediction: &WindowPrediction, threshold: f32) -> SparsePixels {
        let images = (0..prediction.len())
            .into_par_iter()
            .map(|s| SparseImage::of(prediction, s, threshold))
            .collect();
        SparsePixels { images }
    }

    /// Keeps the pixels whose confidence is at least `threshold`.
    pub fn retain_at(&mut self, threshold: f32) {
        self.images
            .par_iter_mut()
            .filter(|image| image.conf.iter().any(|&c| c < threshold))
            .for_each(|image| *image = image.at_or_above(threshold));
    }
}

/// The held pixels of one image of `H × W` pixels (`v·W + u`).
#[derive(Clone, Debug, PartialEq)]
pub struct SparseImage {
    /// A bit per pixel, set where it is held, least significant bit first.
    bits: Vec<u64>,
    /// The number of held pixels before each word of `bits`.
    before: Vec<u32>,
    /// Of each held pixel in order: its point, in model units.
    pub points: Vec<[f32; 3]>,
    /// Its confidence, positive.
    pub conf: Vec<f32>,
    /// Its colour; empty where the prediction was made without its images.
    pub rgb: Vec<[u8; 3]>,
}

/// One held pixel: its index, point, confidence and colour.
pub(super) type SparsePixel = (usize, [f32; 3], f32, [u8; 3]);

impl SparseImage {
    /// The held pixels `held`, in increasing pixel order, of an image of `pixels` pixels, with
    /// room for `capacity` of them reserved; their colours are kept where the image has
    /// `colours`.
    pub(super) fn collect(
        pixels: usize,
        capacity: usize,
        colours: bool,
        held: impl Iterator<Item = SparsePixel>,
    ) -> SparseImage {
        let mut bits = vec![0u64; pixels.div_ceil(64)];
        let mut points = Vec::with_capacity(capacity);
        let mut conf = Vec::with_capacity(capacity);
        let mut rgb = Vec::with_capacity(if colours { capacity } else { 0 });
        for (pixel, point, c, colour) in held {
            bits[pixel / 64] |= 1 << (pixel % 64);
            points.push(point);
            conf.push(c);
            if colours {
                rgb.push(colour);
            }
        }
        SparseImage::from_parts(bits, points, conf, rgb)
    }

    /// The image of the held pixels whose bits are `bits`, with their `points`, `conf` and `rgb`
    /// (empty without colours) in pixel order.
    pub(super) fn from_parts(
        bits: Vec<u64>,
        points: Vec<[f32; 3]>,
        conf: Vec<f32>,
        rgb: Vec<[u8; 3]>,
    ) -> SparseImage {
        let mut before = Vec::with_capacity(bits.len());
        let mut count = 0u32;
        for word in &bits {
            before.push(count);
            count += word.count_ones();
        }
        assert!(
            count as usize == conf.len()
                && points.len() == conf.len()
                && (rgb.is_empty() || rgb.len() == conf.len()),
            "a point and a confidence (and a colour, if any) per held pixel"
        );
        SparseImage {
            bits,
            before,
            points,
            conf,
            rgb,
        }
    }

    fn of(prediction: &WindowPrediction, s: usize, threshold: f32) -> SparseImage {
        let (conf, points) = (prediction.image_conf(s), prediction.image_points(s));
        let held = |c: f32| c > 0.0 && c >= threshold;
        let count = conf.iter().filter(|&&c| held(c)).count();
        let colours = prediction.rgb.as_ref().map(|rgb| {
            let n = 3 * prediction.pixels();
            &rgb[s * n..(s + 1) * n]
        });
        let pixels = conf.iter().enumerate().filter(|(_, c)| held(**c));
        SparseImage::collect(
            conf.len(),
            count,
            colours.is_some(),
            pixels.map(|(i, &c)| {
                let point = [points[3 * i], points[3 * i + 1], points[3 * i + 2]];
                let colour =
                    colours.map_or([0; 3], |rgb| [rgb[3 * i], rgb[3 * i + 1], rgb[3 * i + 2]]);
                (i, point, c, colour)
            }),
        )
    }

    /// This image's pixels of confidence at least `threshold`.
    pub(super) fn at_or_above(&self, threshold: f32) -> SparseImage {
        let count = self.conf.iter().filter(|&&c| c >= threshold).count();
        let held = self
            .pixels()
            .enumerate()
            .filter(|&(i, _)| self.conf[i] >= threshold);
        let pixels = 64 * self.bits.len();
        SparseImage::collect(
            pixels,
            count,
            !self.rgb.is_empty(),
            held.map(|(i, pixel)| {
                let colour = self.rgb.get(i).copied().unwrap_or_default();
                (pixel, self.points[i], self.conf[i], colour)
            }),
        )
    }

    /// The number of held pixels.
    pub fn len(&self) -> usize {
        self.conf.len()
    }

    /// Whether no pixel is held.
    pub fn is_empty(&self) -> bool {
        self.conf.is_empty()
    }

    /// The bits of the held pixels, 64 pixels a word.
    pub fn bits(&self) -> &[u64] {
        &self.bits
    }

    /// Whether `pixel` is held.
    pub fn contains(&self, pixel: usize) -> bool {
        self.bits[pixel / 64] >> (pixel % 64) & 1 == 1
    }

    /// The place of `pixel` among the held pixels (its index into `points`, `conf`, `rgb`), if
    /// it is one.
    pub fn rank(&self, pixel: usize) -> Option<usize> {
        let (w, b) = (pixel / 64, pixel % 64);
        let word = self.bits[w];
        (word >> b & 1 == 1)
            .then(|| self.before[w] as usize + (word & ((1u64 << b) - 1)).count_ones() as usize)
    }

    /// The held pixels, in increasing order.
    pub fn pixels(&self) -> impl Iterator<Item = usize> + '_ {
        set_bits(&self.bits)
    }

    /// The colour of the `i`-th held pixel, or grey where the prediction was made without its
    /// images (as [`WindowPrediction::colour`]).
    pub fn colour(&self, i: usize) -> [u8; 3] {
        self.rgb.get(i).copied().unwrap_or([160, 160, 160])
    }
}

/// The indices of the set bits of `bits` (64 a word, least significant first), in increasing
/// order.
pub fn set_bits(bits: &[u64]) -> impl Iterator<Item = usize> + '_ {
    bits.iter()
        .enumerate()
        .flat_map(|(w, &word)| bits_at(64 * w, word))
}

/// `at + b` for each bit `b` set in `word`, lowest first.
pub(super) fn bits_at(at: usize, mut word: u64) -> impl Iterator<Item = usize> {
    std::iter::from_fn(move || {
        (word != 0).then(|| {
            let bit = word.trailing_zeros() as usize;
            word &= word - 1;
            at + bit
        })
    })
}

/// The value at `percentile` (0–100, nearest rank) of the positive confidences (0 when there are
/// none): the threshold a window's pixels are trusted above, and `export --min-conf`'s.
pub fn confidence_threshold(conf: &[f32], percentile: f64) -> f32 {
    threshold_of(&[conf], 0, percentile)
}

/// [`confidence_threshold`] of the positive values of `parts` and `dropped` more at
/// [`DROPPED_CONFIDENCE`].
///
/// Found without sorting or copying them all: positive f32 values order as their bit patterns do,
/// so a count of the values by their 16 high bits gives the group holding the rank, and only that
/// group (a 1/128 range of values) is searched.
fn threshold_of(parts: &[&[f32]], dropped: usize, percentile: f64) -> f32 {
    let group = |c: f32| (c.to_bits() >> 16) as usize;
    let positive = || {
        parts
            .iter()
            .flat_map(|part| part.iter().copied().filter(|&c| c > 0.0))
    };
    let mut counts = vec![0usize; 1 << 16];
    for c in positive() {
        counts[group(c)] += 1;
    }
    counts[group(DROPPED_CONFIDENCE)] += dropped;
    let total: usize = counts.iter().sum();
    if total == 0 {
        return 0.0;
    }
    let last = total - 1;
    let rank = (((percentile.clamp(0.0, 100.0) / 100.0) * last as f64).round() as usize).min(last);
    let (mut below, mut wanted) = (0, 0);
    for (g, &n) in counts.iter().enumerate() {
        if below + n > rank {
            wanted = g;
            break;
        }
        below += n;
    }
    let mut inside: Vec<f32> = positive().filter(|&c| group(c) == wanted).collect();
    if wanted == group(DROPPED_CONFIDENCE) {
        inside.extend(std::iter::repeat_n(DROPPED_CONFIDENCE, dropped));
    }
    *inside
        .select_nth_unstable_by(rank - below, f32::total_cmp)
        .1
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

    /// Whether `sparse` holds exactly the pixels of `prediction` whose confidence is positive and
    /// at least `threshold`, with their values.
    fn assert_holds(sparse: &SparsePixels, prediction: &WindowPrediction, threshold: f32) {
        assert_eq!(sparse.images.len(), prediction.len());
        for (s, image) in sparse.images.iter().enumerate() {
            let conf = prediction.image_conf(s);
            let expected: Vec<usize> = (0..prediction.pixels())
                .filter(|&p| conf[p] > 0.0 && conf[p] >= threshold)
                .collect();
            assert!(!expected.is_empty() && expected.len() < prediction.pixels());
            assert_eq!(image.pixels().collect::<Vec<_>>(), expected);
            assert_eq!(image.len(), expected.len());
            for (pixel, &c) in conf.iter().enumerate() {
                let Some(i) = image.rank(pixel) else {
                    assert!(!expected.contains(&pixel) && !image.contains(pixel));
                    continue;
                };
                assert!(image.contains(pixel));
                assert_eq!(expected[i], pixel);
                let q = &prediction.image_points(s)[3 * pixel..3 * pixel + 3];
                assert_eq!(image.points[i], [q[0], q[1], q[2]]);
                assert_eq!(image.conf[i], c);
                let full = s * prediction.pixels() + pixel;
                assert_eq!(image.colour(i), prediction.colour(full));
            }
        }
    }

    #[test]
    fn held_pixels_are_those_at_or_above_the_threshold_with_their_values_in_order() {
        let prediction = prediction(true);
        assert_holds(&SparsePixels::of(&prediction, 0.4), &prediction, 0.4);
        let all = SparseWindow::of(prediction.clone());
        assert!(all.prediction.conf.is_empty() && all.dropped == 0);
        assert_holds(&all.pixels, &prediction, 0.0);
        for threshold in [0.0, 0.4, 0.9] {
            let mut retained = all.pixels.clone();
            retained.retain_at(threshold);
            assert_eq!(retained, SparsePixels::of(&prediction, threshold));
        }
    }

    #[test]
    fn a_prediction_without_colours_reads_grey() {
        let prediction = prediction(false);
        let sparse = SparsePixels::of(&prediction, 0.5);
        let image = &sparse.images[0];
        assert!(!image.is_empty() && image.rgb.is_empty());
        assert_eq!(image.colour(0), [160, 160, 160]);
    }

    #[test]
    fn a_sparse_windows_threshold_is_that_of_its_full_confidences() {
        // The pixels below 0.3 dropped as a compact cache file drops them: their confidences
        // read back as the smallest positive value, and the sparse window only counts them.
        let mut prediction = prediction(false);
        let mut sparse = SparseWindow::of(prediction.clone());
        sparse.pixels.retain_at(0.3);
        sparse.dropped = prediction
            .conf
            .iter()
            .filter(|&&c| c > 0.0 && c < 0.3)
            .count();
        for c in prediction
            .conf
            .iter_mut()
            .filter(|c| **c > 0.0 && **c < 0.3)
        {
            *c = DROPPED_CONFIDENCE;
        }
        assert!(sparse.dropped > 0);
        for p in [0.0, 10.0, 25.0, 31.0, 60.0, 99.9, 100.0] {
            assert_eq!(
                sparse.threshold(p).to_bits(),
                confidence_threshold(&prediction.conf, p).to_bits(),
                "p = {p}"
            );
        }
        assert_eq!(sparse.threshold(10.0), DROPPED_CONFIDENCE);
    }

    /// The threshold by sorting every positive value.
    fn sorted_percentile(values: &[f32], p: f64) -> f32 {
        let mut positive: Vec<f32> = values.iter().copied().filter(|&v| v > 0.0).collect();
        if positive.is_empty() {
            return 0.0;
        }
        positive.sort_unstable_by(f32::total_cmp);
        let rank = ((p.clamp(0.0, 100.0) / 100.0) * (positive.len() - 1) as f64).round() as usize;
        positive[rank.min(positive.len() - 1)]
    }

    #[test]
    fn threshold_equals_the_sorted_nearest_rank() {
        // VGGT-like confidences (≥ 1, long-tailed), sigmoid-like ones in (0, 1), repeated values,
        // subnormal and huge ones, zeros for the sky.
        let mut state = 12345u64;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let vggt: Vec<f32> = (0..20000)
            .map(|i| {
                if i % 9 == 0 {
                    0.0
                } else {
                    (1.0 + 40.0 * next().powi(4)) as f32
                }
            })
            .collect();
        let sigmoid: Vec<f32> = (0..5000).map(|_| next() as f32).collect();
        let repeated: Vec<f32> = (0..999).map(|i| [0.0, 2.0, 2.0, 3.5][i % 4]).collect();
        let extremes = vec![f32::from_bits(1), 1e-30, 0.5, 1.0, 3e38, f32::MAX, 0.0];
        for values in [vggt, sigmoid, repeated, extremes] {
            for p in [0.0, 0.1, 25.0, 50.0, 60.0, 99.9, 100.0, 150.0] {
                assert_eq!(
                    confidence_threshold(&values, p).to_bits(),
                    sorted_percentile(&values, p).to_bits(),
                    "p = {p}"
                );
            }
        }
    }

    #[test]
    fn threshold_is_the_percentile_of_positive_confidences() {
        let conf: Vec<f32> = (0..=100).map(|i| i as f32).chain([0.0; 50]).collect();
        assert_eq!(confidence_threshold(&conf, 60.0), 60.0);
        assert_eq!(confidence_threshold(&conf, 0.0), 1.0);
        assert_eq!(confidence_threshold(&[0.0, 0.0], 60.0), 0.0);
    }
}
