//! Preprocessing: a window's images turned into the network's input tensor the way each model's
//! own loader does it (DESIGN.md §8, `shared/notes/models.md` §1.1, §2.1, §3.1), with the
//! [`Placement`] of every image in the network's pixels so that intrinsics can be mapped back to
//! the original image and padding masked out.
//!
//! - VGGT, crop mode: 518 wide, the height keeping the aspect ratio rounded to a multiple of 14,
//!   centre-cropped to 518 if taller (bicubic). Pad mode: the long side 518, padded with white to
//!   518×518.
//! - π³: resized to a pixel budget (255,000 by default) with both sides multiples of 14 (Lanczos).
//! - MapAnything: the entry of its aspect-ratio table closest to the window's mean aspect ratio,
//!   each image resized to cover it and centre-cropped (Lanczos down, bicubic up), then ImageNet
//!   normalisation unless the export does it itself.
//!
//! A window whose images differ in size (Waymo's side cameras are shorter) is never stretched:
//! each image keeps its own aspect ratio and is centred on a white canvas of the window's largest
//! size, as VGGT's loader pads a batch; the padding has confidence 0 in the prediction.

use image::imageops::FilterType;
use image::{ImageBuffer, Rgb};
use rayon::prelude::*;

use super::{ImageMode, ModelKind};
use crate::geom::Mat3;
use crate::model::{PATCH_PX, RgbImage};

/// VGGT's and MapAnything's long side, pixels.
pub const LONG_SIDE_PX: usize = 518;
/// π³'s default pixel budget (`PIXEL_LIMIT` of its loader).
pub const DEFAULT_PIXEL_LIMIT: usize = 255_000;
/// ImageNet mean and standard deviation of the RGB channels (MapAnything's `dinov2` norm).
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// See [`IMAGENET_MEAN`].
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// How the preprocessing is set up for one model.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Preprocess {
    /// Which model's loader to reproduce.
    pub kind: ModelKind,
    /// VGGT's crop or pad mode (the other kinds ignore it).
    pub mode: ImageMode,
    /// π³'s pixel budget.
    pub pixel_limit: usize,
    /// Whether talo applies the ImageNet normalisation (MapAnything exports that do not fold it in).
    pub normalise: bool,
}

/// Where one image sits in the network input: a pixel centre `(u, v)` of the original image lands
/// at `(sx·(u + ½) − ½ + ox, sy·(v + ½) − ½ + oy)`, and only the network pixels of `covered` show
/// the image (the rest is padding).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Placement {
    /// Resize factors `(sx, sy)`, network pixels per image pixel.
    pub scale: [f64; 2],
    /// Offsets `(ox, oy)` of the crop and the padding, network pixels.
    pub offset: [f64; 2],
    /// Network pixels showing the image: columns `x0..x1`, rows `y0..y1`.
    pub covered: [usize; 4],
}

impl Placement {
    /// The network pixel of the original image's pixel `(u, v)`.
    pub fn to_network(&self, u: f64, v: f64) -> (f64, f64) {
        (
            self.scale[0] * (u + 0.5) - 0.5 + self.offset[0],
            self.scale[1] * (v + 0.5) - 0.5 + self.offset[1],
        )
    }

    /// The original image's pixel of the network pixel `(u, v)`.
    pub fn to_image(&self, u: f64, v: f64) -> (f64, f64) {
        (
            (u + 0.5 - self.offset[0]) / self.scale[0] - 0.5,
            (v + 0.5 - self.offset[1]) / self.scale[1] - 0.5,
        )
    }

    /// Whether network pixel `(u, v)` shows the image (not padding).
    pub fn covers(&self, u: usize, v: usize) -> bool {
        let [x0, y0, x1, y1] = self.covered;
        (x0..x1).contains(&u) && (y0..y1).contains(&v)
    }

    /// Intrinsics in the original image's pixels of a camera whose intrinsics in network pixels are
    /// `K_network`: `A⁻¹·K_network` with `A` the image-to-network pixel map.
    #[allow(non_snake_case)]
    pub fn K_image(&self, K_network: &Mat3) -> Mat3 {
        let [sx, sy] = self.scale;
        let [ox, oy] = self.offset;
        let image_from_network = Mat3::new(
            1.0 / sx,
            0.0,
            (0.5 - ox) / sx - 0.5,
            0.0,
            1.0 / sy,
            (0.5 - oy) / sy - 0.5,
            0.0,
            0.0,
            1.0,
        );
        image_from_network * K_network
    }
}

/// A window's network input.
#[derive(Clone, Debug, PartialEq)]
pub struct Prepared {
    /// Network resolution, pixels.
    pub width: usize,
    /// See [`Prepared::width`].
    pub height: usize,
    /// `[S, 3, H, W]`, RGB in [0, 1] or ImageNet-normalised.
    pub tensor: Vec<f32>,
    /// The resized images' colours, `[S, H, W, 3]`, padding white.
    pub rgb: Vec<u8>,
    /// Where each image sits in the network input.
    pub placements: Vec<Placement>,
}

/// Python's `round`, which rounds halves to even, as the models' loaders use it.
fn round_half_even(x: f64) -> usize {
    x.round_ties_even().max(0.0) as usize
}

/// A side rounded to whole patches, at least one patch.
fn patches(x: f64) -> usize {
    round_half_even(x / PATCH_PX as f64).max(1) * PATCH_PX
}

/// The resized size of a `width × height` image and the canvas it is cropped or padded to, for
/// the VGGT loader in `mode`.
fn vggt_sizes(width: u32, height: u32, mode: ImageMode) -> ((usize, usize), (usize, usize)) {
    let (w, h) = (width as f64, height as f64);
    let long = LONG_SIDE_PX as f64;
    match mode {
        ImageMode::Crop => {
            let resized = (LONG_SIDE_PX, patches(h * long / w));
            (resized, (LONG_SIDE_PX, resized.1.min(LONG_SIDE_PX)))
        }
        ImageMode::Pad => {
            let resized = if w >= h {
                (LONG_SIDE_PX, patches(h * long / w))
            } else {
                (patches(w * long / h), LONG_SIDE_PX)
            };
            (resized, (LONG_SIDE_PX, LONG_SIDE_PX))
        }
    }
}

/// π³'s size for a `width × height` image: the pixel budget `limit`, both sides multiples of 14.
pub fn pi3_size(width: u32, height: u32, limit: usize) -> (usize, usize) {
    let (w, h) = (width as f64, height as f64);
    let scale = (limit as f64 / (w * h)).sqrt();
    let (target_w, target_h) = (w * scale, h * scale);
    let p = PATCH_PX as f64;
    let (mut k, mut m) = (
        round_half_even(target_w / p).max(1),
        round_half_even(target_h / p).max(1),
    );
    while k * m * PATCH_PX * PATCH_PX > limit && k + m > 2 {
        if (k as f64 / m as f64 > target_w / target_h && k > 1) || m == 1 {
            k -= 1;
        } else {
            m -= 1;
        }
    }
    (k * PATCH_PX, m * PATCH_PX)
}

/// MapAnything's aspect-ratio table at resolution 518, `(width, height)`, landscape; portrait
/// images use the transposes.
const MAPANYTHING_SIZES: [(usize, usize); 6] = [
    (518, 518),
    (518, 392),
    (518, 336),
    (518, 294),
    (518, 252),
    (518, 168),
];

/// MapAnything's network size for images whose mean aspect ratio (width / height) is `aspect`.
pub fn mapanything_size(aspect: f64) -> (usize, usize) {
    let candidates = MAPANYTHING_SIZES
        .iter()
        .flat_map(|&(w, h)| [(w, h), (h, w)])
        .collect::<Vec<_>>();
    let error = |&(w, h): &(usize, usize)| (w as f64 / h as f64 - aspect).abs();
    *candidates
        .iter()
        .min_by(|a, b| error(a).total_cmp(&error(b)))
        .expect("the table is not empty")
}

/// One image's resize: the resized size, the filter, the part of the resized image kept (its
/// top-left corner and size) and the smallest network input it fits (the content, or VGGT's
/// 518×518 in pad mode); the content is centred in the window's input.
struct Plan {
    resized: (usize, usize),
    filter: FilterType,
    crop: (usize, usize),
    content: (usize, usize),
    frame: (usize, usize),
}

/// The smallest network input every plan fits.
fn largest_frame(plans: &[Plan]) -> (usize, usize) {
    (
        plans.iter().map(|p| p.frame.0).max().unwrap_or(0),
        plans.iter().map(|p| p.frame.1).max().unwrap_or(0),
    )
}

impl Preprocess {
    /// The resize plan of every image.
    fn plans(&self, images: &[RgbImage]) -> Vec<Plan> {
        let centred = |resized: (usize, usize), canvas: (usize, usize)| {
            (
                resized.0.saturating_sub(canvas.0) / 2,
                resized.1.saturating_sub(canvas.1) / 2,
            )
        };
        match self.kind {
            ModelKind::Vggt => images
                .iter()
                .map(|image| {
                    let (resized, canvas) = vggt_sizes(image.width, image.height, self.mode);
                    Plan {
                        resized,
                        filter: FilterType::CatmullRom,
                        crop: centred(resized, canvas),
                        content: (canvas.0.min(resized.0), canvas.1.min(resized.1)),
                        frame: canvas,
                    }
                })
                .collect(),
            ModelKind::Pi3 => images
                .iter()
                .map(|image| {
                    let resized = pi3_size(image.width, image.height, self.pixel_limit);
                    Plan {
                        resized,
                        filter: FilterType::Lanczos3,
                        crop: (0, 0),
                        content: resized,
                        frame: resized,
                    }
                })
                .collect(),
            ModelKind::MapAnything => {
                let aspect = images
                    .iter()
                    .map(|i| i.width as f64 / i.height as f64)
                    .sum::<f64>()
                    / images.len().max(1) as f64;
                let target = mapanything_size(aspect);
                images
                    .iter()
                    .map(|image| {
                        let (w, h) = (image.width as f64, image.height as f64);
                        let scale = (target.0 as f64 / w).max(target.1 as f64 / h);
                        let resized = (
                            ((w * scale).round() as usize).max(target.0),
                            ((h * scale).round() as usize).max(target.1),
                        );
                        Plan {
                            resized,
                            filter: if scale < 1.0 {
                                FilterType::Lanczos3
                            } else {
                                FilterType::CatmullRom
                            },
                            crop: centred(resized, target),
                            content: target,
                            frame: target,
                        }
                    })
                    .collect()
            }
        }
    }

    /// The network size the window's images give (the largest canvas), before any image is resized.
    pub fn network_size(&self, images: &[RgbImage]) -> (usize, usize) {
        largest_frame(&self.plans(images))
    }

    /// Resizes, crops, pads and normalises the window's images into the network input.
    pub fn prepare(&self, images: &[RgbImage]) -> Prepared {
        let plans = self.plans(images);
        let (width, height) = largest_frame(&plans);
        let pixels = width * height;
        let mut tensor = vec![0.0f32; images.len() * 3 * pixels];
        let mut rgb = vec![255u8; images.len() * 3 * pixels];
        let mut placements = Vec::with_capacity(images.len());
        let value = |c: usize, byte: u8| {
            let x = byte as f32 / 255.0;
            if self.normalise {
                (x - IMAGENET_MEAN[c]) / IMAGENET_STD[c]
            } else {
                x
            }
        };
        let resized: Vec<_> = images
            .par_iter()
            .zip(&plans)
            .map(|(image, plan)| {
                let source: ImageBuffer<Rgb<u8>, &[u8]> =
                    ImageBuffer::from_raw(image.width, image.height, &image.data[..])
                        .expect("an RgbImage holds width × height × 3 bytes");
                image::imageops::resize(
                    &source,
                    plan.resized.0 as u32,
                    plan.resized.1 as u32,
                    plan.filter,
                )
            })
            .collect();
        for (s, ((image, plan), resized)) in images.iter().zip(&plans).zip(&resized).enumerate() {
            let pad = ((width - plan.content.0) / 2, (height - plan.content.1) / 2);
            for y in 0..plan.content.1 {
                for x in 0..plan.content.0 {
                    let pixel =
                        resized.get_pixel((x + plan.crop.0) as u32, (y + plan.crop.1) as u32);
                    let i = (y + pad.1) * width + x + pad.0;
                    rgb[3 * (s * pixels + i)..3 * (s * pixels + i) + 3].copy_from_slice(&pixel.0);
                }
            }
            let image_rgb = &rgb[3 * s * pixels..3 * (s + 1) * pixels];
            for c in 0..3 {
                let plane = &mut tensor[(3 * s + c) * pixels..(3 * s + c + 1) * pixels];
                for (i, x) in plane.iter_mut().enumerate() {
                    *x = value(c, image_rgb[3 * i + c]);
                }
            }
            placements.push(Placement {
                scale: [
                    plan.resized.0 as f64 / image.width as f64,
                    plan.resized.1 as f64 / image.height as f64,
                ],
                offset: [
                    pad.0 as f64 - plan.crop.0 as f64,
                    pad.1 as f64 - plan.crop.1 as f64,
                ],
                covered: [pad.0, pad.1, pad.0 + plan.content.0, pad.1 + plan.content.1],
            });
        }
        Prepared {
            width,
            height,
            tensor,
            rgb,
            placements,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::Vec3;

    fn setup(kind: ModelKind, mode: ImageMode) -> Preprocess {
        Preprocess {
            kind,
            mode,
            pixel_limit: DEFAULT_PIXEL_LIMIT,
            normalise: false,
        }
    }

    /// An image whose red channel rises with the column and green with the row, blue constant.
    fn gradient(width: u32, height: u32) -> RgbImage {
        let mut data = Vec::with_capacity((3 * width * height) as usize);
        for v in 0..height {
            for u in 0..width {
                data.push(((u as f64 + 0.5) / width as f64 * 255.0).round() as u8);
                data.push(((v as f64 + 0.5) / height as f64 * 255.0).round() as u8);
                data.push(64);
            }
        }
        RgbImage {
            width,
            height,
            data,
        }
    }

    #[test]
    fn sizes_follow_the_models_loaders() {
        // VGGT crop mode: 518 wide, the height rounded to patches (4:3 → 518×392, 16:9 → 518×294).
        assert_eq!(
            vggt_sizes(640, 480, ImageMode::Crop),
            ((518, 392), (518, 392))
        );
        assert_eq!(
            vggt_sizes(1920, 1080, ImageMode::Crop),
            ((518, 294), (518, 294))
        );
        // Portrait images are cropped to 518 rows.
        assert_eq!(
            vggt_sizes(480, 640, ImageMode::Crop),
            ((518, 686), (518, 518))
        );
        // Pad mode keeps the long side at 518 on a 518×518 canvas.
        assert_eq!(
            vggt_sizes(480, 640, ImageMode::Pad),
            ((392, 518), (518, 518))
        );
        // π³'s pixel budget (the examples of its loader).
        assert_eq!(pi3_size(1920, 1080, DEFAULT_PIXEL_LIMIT), (672, 378));
        assert_eq!(pi3_size(640, 480, DEFAULT_PIXEL_LIMIT), (574, 434));
        let (w, h) = pi3_size(1920, 886, DEFAULT_PIXEL_LIMIT);
        assert!(w * h <= DEFAULT_PIXEL_LIMIT && w % 14 == 0 && h % 14 == 0);
        // MapAnything's table.
        assert_eq!(mapanything_size(4.0 / 3.0), (518, 392));
        assert_eq!(mapanything_size(1920.0 / 1080.0), (518, 294));
        assert_eq!(mapanything_size(0.75), (392, 518));
        // Python rounds halves to even: 2.5 patches → 2.
        assert_eq!(patches(35.0), 28);
    }

    #[test]
    fn a_resized_gradient_lands_where_the_placement_says() {
        for (kind, mode) in [
            (ModelKind::Vggt, ImageMode::Crop),
            (ModelKind::Vggt, ImageMode::Pad),
            (ModelKind::Pi3, ImageMode::Crop),
            (ModelKind::MapAnything, ImageMode::Crop),
        ] {
            let image = gradient(300, 400);
            let prepared = setup(kind, mode).prepare(std::slice::from_ref(&image));
            let (w, h) = (prepared.width, prepared.height);
            let placement = prepared.placements[0];
            let pixels = w * h;
            let mut checked = 0;
            for v in (0..h).step_by(7) {
                for u in (0..w).step_by(5) {
                    let red = prepared.tensor[v * w + u];
                    let green = prepared.tensor[pixels + v * w + u];
                    let blue = prepared.tensor[2 * pixels + v * w + u];
                    if !placement.covers(u, v) {
                        assert_eq!((red, green, blue), (1.0, 1.0, 1.0), "{kind:?} padding");
                        continue;
                    }
                    let (x, y) = placement.to_image(u as f64, v as f64);
                    // Away from the borders a resampled linear ramp is the ramp itself.
                    if x < 3.0 || y < 3.0 || x > 296.0 || y > 396.0 {
                        continue;
                    }
                    let expected_red = (x + 0.5) / 300.0;
                    let expected_green = (y + 0.5) / 400.0;
                    assert!(
                        (red as f64 - expected_red).abs() < 2.5 / 255.0,
                        "{kind:?} {mode:?} red at ({u}, {v}): {red} vs {expected_red}"
                    );
                    assert!(
                        (green as f64 - expected_green).abs() < 2.5 / 255.0,
                        "{kind:?} {mode:?} green at ({u}, {v}): {green} vs {expected_green}"
                    );
                    assert!((blue - 64.0 / 255.0).abs() < 1e-6);
                    checked += 1;
                }
            }
            assert!(checked > 100, "{kind:?}: only {checked} pixels checked");
        }
    }

    #[test]
    fn images_of_other_sizes_are_padded_not_stretched() {
        // Waymo: 1920×1280 front cameras and 1920×886 side cameras in one window.
        let images = [gradient(192, 128), gradient(192, 89)];
        let prepared = setup(ModelKind::Vggt, ImageMode::Crop).prepare(&images);
        assert_eq!((prepared.width, prepared.height), (518, 350));
        let [tall, short] = [prepared.placements[0], prepared.placements[1]];
        // Both keep their aspect ratio (within the rounding to patches).
        for p in [tall, short] {
            assert!((p.scale[0] / p.scale[1] - 1.0).abs() < 0.03, "{p:?}");
        }
        assert_eq!(short.covered, [0, 56, 518, 294]);
        assert!(!short.covers(10, 20) && short.covers(10, 60));
    }

    #[test]
    fn intrinsics_mapped_back_reproject_a_point_to_its_original_pixel() {
        let image = gradient(640, 360);
        let point = Vec3::new(0.7, -0.4, 5.0);
        // A camera of the original image, and the same camera seen in network pixels.
        let K = Mat3::new(500.0, 0.0, 321.0, 0.0, 498.0, 179.0, 0.0, 0.0, 1.0);
        let project = |K: &Mat3| {
            let p = K * point;
            (p.x / p.z, p.y / p.z)
        };
        let (u, v) = project(&K);
        for (kind, mode) in [
            (ModelKind::Vggt, ImageMode::Crop),
            (ModelKind::Vggt, ImageMode::Pad),
            (ModelKind::Pi3, ImageMode::Crop),
            (ModelKind::MapAnything, ImageMode::Crop),
        ] {
            let placement = setup(kind, mode)
                .prepare(std::slice::from_ref(&image))
                .placements[0];
            let (un, vn) = placement.to_network(u, v);
            let [sx, sy] = placement.scale;
            let [ox, oy] = placement.offset;
            let K_network = Mat3::new(
                K[(0, 0)] * sx,
                0.0,
                sx * (K[(0, 2)] + 0.5) - 0.5 + ox,
                0.0,
                K[(1, 1)] * sy,
                sy * (K[(1, 2)] + 0.5) - 0.5 + oy,
                0.0,
                0.0,
                1.0,
            );
            let (pu, pv) = project(&K_network);
            assert!((pu - un).abs() < 1e-9 && (pv - vn).abs() < 1e-9);
            let (bu, bv) = project(&placement.K_image(&K_network));
            assert!(
                (bu - u).abs() < 1e-9 && (bv - v).abs() < 1e-9,
                "{kind:?} {mode:?}: ({bu}, {bv}) vs ({u}, {v})"
            );
            let (iu, iv) = placement.to_image(un, vn);
            assert!((iu - u).abs() < 1e-9 && (iv - v).abs() < 1e-9);
        }
    }

    #[test]
    fn mapanything_input_is_imagenet_normalised_unless_folded() {
        let image = RgbImage {
            width: 28,
            height: 28,
            data: vec![255; 28 * 28 * 3],
        };
        let mut p = setup(ModelKind::MapAnything, ImageMode::Crop);
        p.normalise = true;
        let normalised = p.prepare(std::slice::from_ref(&image));
        let pixels = normalised.width * normalised.height;
        for c in 0..3 {
            let expected = (1.0 - IMAGENET_MEAN[c]) / IMAGENET_STD[c];
            assert!((normalised.tensor[c * pixels + 5] - expected).abs() < 1e-5);
        }
        p.normalise = false;
        assert!(p.prepare(&[image]).tensor.iter().all(|&x| x == 1.0));
    }
}
