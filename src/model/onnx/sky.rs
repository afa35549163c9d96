//! Sky masking (`--sky-model`), with a segmentation model of the public sky-segmentation export's
//! contract (U²-Net `skyseg.onnx`, as VGGT's demos use it): the image resized to 320×320,
//! ImageNet-normalised, `[1, 3, 320, 320]` in; one sky score map `[1, 1, 320, 320]` out, higher
//! for sky. The scores are min-max normalised to 0–255 over the map, resized to the image and
//! thresholded at 32: the sky pixels get confidence 0. Masks are cached in the run folder as
//! `sky/<camera>/<frame>.png` (255 = sky) at the image's resolution.

use std::path::{Path, PathBuf};

use image::imageops::FilterType;
use image::{GrayImage, ImageBuffer, Luma, Rgb};

use super::preprocess::{IMAGENET_MEAN, IMAGENET_STD, Placement};
use crate::atomic;
use crate::error::{Error, Result};
use crate::model::RgbImage;

/// The segmentation model's input side, pixels.
pub const SKY_INPUT_PX: usize = 320;
/// Normalised scores (0–255) at or above this are sky.
pub const SKY_THRESHOLD: f32 = 32.0;
/// The masks' folder inside the run folder.
pub const SKY_DIR: &str = "sky";

/// The segmentation model's input for `image`: `[1, 3, 320, 320]`, ImageNet-normalised RGB.
pub fn sky_input(image: &RgbImage) -> Vec<f32> {
    let source: ImageBuffer<Rgb<u8>, &[u8]> =
        ImageBuffer::from_raw(image.width, image.height, &image.data[..])
            .expect("an RgbImage holds width × height × 3 bytes");
    let side = SKY_INPUT_PX as u32;
    let resized = image::imageops::resize(&source, side, side, FilterType::Triangle);
    let pixels = SKY_INPUT_PX * SKY_INPUT_PX;
    let mut tensor = vec![0.0f32; 3 * pixels];
    for (i, pixel) in resized.pixels().enumerate() {
        for c in 0..3 {
            tensor[c * pixels + i] =
                (pixel.0[c] as f32 / 255.0 - IMAGENET_MEAN[c]) / IMAGENET_STD[c];
        }
    }
    tensor
}

/// The sky mask of a `width × height` image from the model's 320×320 scores (255 = sky).
pub fn sky_mask(scores: &[f32], width: u32, height: u32) -> GrayImage {
    let (low, high) = scores
        .iter()
        .filter(|s| s.is_finite())
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(l, h), &s| {
            (l.min(s), h.max(s))
        });
    let range = high - low;
    let normalised: Vec<f32> = scores
        .iter()
        .map(|&s| {
            if range > 0.0 && s.is_finite() {
                (s - low) / range * 255.0
            } else {
                0.0
            }
        })
        .collect();
    let side = SKY_INPUT_PX as f64;
    let at = |x: usize, y: usize| normalised[y * SKY_INPUT_PX + x];
    GrayImage::from_fn(width, height, |u, v| {
        // Bilinear sample at the pixel centre's position in the 320×320 map.
        let x = ((u as f64 + 0.5) * side / width as f64 - 0.5).clamp(0.0, side - 1.0);
        let y = ((v as f64 + 0.5) * side / height as f64 - 0.5).clamp(0.0, side - 1.0);
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (x1, y1) = (
            (x0 + 1).min(SKY_INPUT_PX - 1),
            (y0 + 1).min(SKY_INPUT_PX - 1),
        );
        let (fx, fy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
        let top = at(x0, y0) * (1.0 - fx) + at(x1, y0) * fx;
        let bottom = at(x0, y1) * (1.0 - fx) + at(x1, y1) * fx;
        let score = top * (1.0 - fy) + bottom * fy;
        Luma([if score >= SKY_THRESHOLD { 255 } else { 0 }])
    })
}

/// Zeroes the confidence of the network pixels of image `s` whose original pixel is sky.
pub fn mask_confidence(conf: &mut [f32], width: usize, placement: &Placement, mask: &GrayImage) {
    for (i, c) in conf.iter_mut().enumerate() {
        let (u, v) = placement.to_image((i % width) as f64, (i / width) as f64);
        let (u, v) = (u.round(), v.round());
        if u < 0.0 || v < 0.0 || u >= mask.width() as f64 || v >= mask.height() as f64 {
            continue;
        }
        if mask.get_pixel(u as u32, v as u32).0[0] > 127 {
            *c = 0.0;
        }
    }
}

/// Where the mask of `camera`'s image of `frame` is cached.
pub fn mask_path(cache: &Path, camera: &str, frame: u32) -> PathBuf {
    cache.join(camera).join(format!("{frame:06}.png"))
}

/// Reads a cached mask, if there is one of the image's size.
pub fn read_mask(path: &Path, width: u32, height: u32) -> Option<GrayImage> {
    let mask = image::open(path).ok()?.to_luma8();
    (mask.dimensions() == (width, height)).then_some(mask)
}

/// Caches a mask (written to a temporary file, then renamed).
pub fn write_mask(path: &Path, mask: &GrayImage) -> Result<()> {
    let mut png = Vec::new();
    mask.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .map_err(|e| {
            Error::Failed(format!(
                "{}: cannot encode the sky mask: {e}",
                path.display()
            ))
        })?;
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, "cannot create the folder", &e))?;
    }
    atomic::write_bytes(path, &png)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_top_half_scored_as_sky_is_masked() {
        // Scores rise towards the top of the map: the upper part is sky.
        let scores: Vec<f32> = (0..SKY_INPUT_PX * SKY_INPUT_PX)
            .map(|i| if i / SKY_INPUT_PX < 160 { 5.0 } else { -3.0 })
            .collect();
        let mask = sky_mask(&scores, 64, 40);
        assert_eq!(mask.get_pixel(10, 5).0[0], 255);
        assert_eq!(mask.get_pixel(10, 35).0[0], 0);
        // A constant map has no sky.
        let flat = sky_mask(&vec![1.0; SKY_INPUT_PX * SKY_INPUT_PX], 64, 40);
        assert!(flat.pixels().all(|p| p.0[0] == 0));

        let placement = Placement {
            scale: [0.5, 0.5],
            offset: [0.0, 0.0],
            covered: [0, 0, 32, 20],
        };
        let mut conf = vec![1.0f32; 32 * 20];
        mask_confidence(&mut conf, 32, &placement, &mask);
        assert_eq!(conf[2 * 32 + 5], 0.0);
        assert_eq!(conf[18 * 32 + 5], 1.0);
    }
}
