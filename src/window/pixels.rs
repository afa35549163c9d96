//! The confident pixels of a window, compressed: the `pixels` array that stands for `points`,
//! `conf` and `rgb` in the window files of talo's cache (`schemas/predictions.md`, "The cache's
//! compact layout").
//!
//! Every method of talo, the map and `eval` read only the pixels at or above a window's confidence
//! threshold (the `--confidence-percentile` of its positive confidences). The cache keeps those
//! pixels exactly, bit for bit, and of the others only whether their confidence was positive: a
//! positive confidence not kept reads back as [`DROPPED_CONFIDENCE`], below every kept one, so
//! the threshold at the cache's percentile or any higher one is the same value as before, and the
//! same pixels are trusted. A lower percentile would rank among the pixels not kept, which
//! [`crate::align::confidence_threshold`]'s callers refuse.
//!
//! The array's bytes are one zstd frame (with its content checksum) of, in order: a header
//! ([`MAGIC`], `H` and `W` as u32, flags as u32: bit 0 = colours present), a bit per pixel of
//! "confidence > 0", a bit per pixel of "kept" (`[S, H, W]` order, least significant bit first),
//! then of the kept pixels in that order: the confidences' f32 bit patterns split into four byte
//! planes (every value's lowest byte, then every second byte, …), the points' f32 bit patterns,
//! each XORed with the same coordinate of the previous kept point, split likewise into four planes
//! of `3·n` bytes, and the colours. Neighbouring points differ little, so the XOR leaves the high
//! bytes mostly zero, and the planes put them together for zstd: 4.2 bytes a pixel of the window
//! at the default percentile, against 19 as `.npz` arrays (BENCHMARKS.md).

use std::io::{Read, Write};

use super::WindowPrediction;

/// The first bytes of the decompressed array.
const MAGIC: &[u8; 8] = b"TALOPIX1";

/// zstd's level: its default, 3.
const LEVEL: i32 = 3;

/// The most pixels (`S·H·W`) a window may have: 2²⁸, 1,480 images at 518×350, whose arrays take
/// 4.3 GB. A larger one declared in a few bytes of a hostile file would only exhaust the memory.
const MAX_PIXELS: usize = 1 << 28;

/// The confidence that a pixel whose confidence was positive, but below the cache's threshold,
/// reads back with: the smallest positive f32, below any confidence a model gives.
pub const DROPPED_CONFIDENCE: f32 = f32::from_bits(1);

/// The `pixels` array of `p`, keeping the pixels whose confidence is positive and at least
/// `threshold`.
pub fn encode(p: &WindowPrediction, threshold: f32) -> std::io::Result<Vec<u8>> {
    let n = p.conf.len();
    let keep = |c: f32| c > 0.0 && c >= threshold;
    let mut positive = vec![0u8; n.div_ceil(8)];
    let mut kept = vec![0u8; n.div_ceil(8)];
    for (i, &c) in p.conf.iter().enumerate() {
        positive[i / 8] |= u8::from(c > 0.0) << (i % 8);
        kept[i / 8] |= u8::from(keep(c)) << (i % 8);
    }
    let count = kept.iter().map(|b| b.count_ones() as usize).sum::<usize>();
    let mut conf = vec![0u8; 4 * count];
    let mut points = vec![0u8; 12 * count];
    let mut rgb = Vec::with_capacity(if p.rgb.is_some() { 3 * count } else { 0 });
    let mut previous = [0u32; 3];
    let confident = (0..n).filter(|&i| keep(p.conf[i]));
    for (j, i) in confident.enumerate() {
        for (plane, byte) in p.conf[i].to_bits().to_le_bytes().into_iter().enumerate() {
            conf[plane * count + j] = byte;
        }
        for axis in 0..3 {
            let bits = p.points[3 * i + axis].to_bits();
            let delta = (bits ^ previous[axis]).to_le_bytes();
            previous[axis] = bits;
            for (plane, byte) in delta.into_iter().enumerate() {
                points[plane * 3 * count + 3 * j + axis] = byte;
            }
        }
        if let Some(colours) = &p.rgb {
            rgb.extend_from_slice(&colours[3 * i..3 * i + 3]);
        }
    }
    let mut encoder = zstd::stream::write::Encoder::new(Vec::new(), LEVEL)?;
    encoder.include_checksum(true)?;
    encoder.write_all(MAGIC)?;
    for word in [p.height as u32, p.width as u32, u32::from(p.rgb.is_some())] {
        encoder.write_all(&word.to_le_bytes())?;
    }
    for part in [&positive, &kept, &conf, &points, &rgb] {
        encoder.write_all(part)?;
    }
    encoder.finish()
}

/// The pixel arrays of a window of `images` images as [`encode`] wrote them in `bytes`.
pub struct Pixels {
    pub height: usize,
    pub width: usize,
    /// `[S, H, W, 3]`: the kept points, 0 elsewhere.
    pub points: Vec<f32>,
    /// `[S, H, W]`: the kept confidences, [`DROPPED_CONFIDENCE`] where a positive one was not
    /// kept, 0 elsewhere.
    pub conf: Vec<f32>,
    /// `[S, H, W, 3]`: the kept colours, 0 elsewhere.
    pub rgb: Option<Vec<u8>>,
}

/// Decodes the `pixels` array `bytes` of a window of `images` images; what is wrong is said for
/// the caller to name the file and array with. The values are validated by the caller, as those
/// of `points` and `conf` are.
pub fn decode(bytes: &[u8], images: usize) -> std::result::Result<Pixels, String> {
    let mut decoder = zstd::stream::read::Decoder::with_buffer(bytes)
        .map_err(|e| format!("not a zstd stream: {e}"))?;
    let mut read = |len: usize, what: &str| -> std::result::Result<Vec<u8>, String> {
        // Read as it comes, not allocated from the declared size up front.
        let mut part = Vec::new();
        (&mut decoder)
            .take(len as u64)
            .read_to_end(&mut part)
            .map_err(|e| format!("cannot decompress {what}: {e}"))?;
        if part.len() != len {
            return Err(format!("it ends in {what} ({} of {len} bytes)", part.len()));
        }
        Ok(part)
    };
    let header = read(MAGIC.len() + 12, "the header")?;
    if header[..MAGIC.len()] != MAGIC[..] {
        return Err("not talo's compact pixels (its header does not start with TALOPIX1)".into());
    }
    let word = |i: usize| {
        let at = MAGIC.len() + 4 * i;
        u32::from_le_bytes(header[at..at + 4].try_into().expect("4 bytes")) as usize
    };
    let (height, width, flags) = (word(0), word(1), word(2));
    if height == 0 || width == 0 || flags > 1 {
        return Err(format!(
            "its header declares {height}×{width} pixels (H×W) and flags {flags} (expected H, W ≥ 1 and flags 0 or 1)"
        ));
    }
    let n = images
        .checked_mul(height)
        .and_then(|n| n.checked_mul(width))
        .filter(|&n| n <= MAX_PIXELS)
        .ok_or_else(|| {
            format!("{images} images of {height}×{width} pixels (expected at most {MAX_PIXELS} pixels in all)")
        })?;
    let positive = read(n.div_ceil(8), "the mask of positive confidences")?;
    let kept = read(n.div_ceil(8), "the mask of pixels kept")?;
    let bit = |mask: &[u8], i: usize| mask[i / 8] >> (i % 8) & 1 == 1;
    if let Some(i) = (0..n).find(|&i| bit(&kept, i) && !bit(&positive, i)) {
        return Err(format!(
            "pixel {i} is kept but its confidence is not positive"
        ));
    }
    let count = kept.iter().map(|b| b.count_ones() as usize).sum::<usize>();
    let conf_planes = read(4 * count, "the confidences")?;
    let point_planes = read(12 * count, "the points")?;
    let colours = read(if flags == 1 { 3 * count } else { 0 }, "the colours")?;
    let mut rest = [0u8; 1];
    match decoder.read(&mut rest) {
        Ok(0) => {}
        Ok(_) => return Err("it holds bytes after its pixels".into()),
        Err(e) => return Err(format!("cannot decompress its end: {e}")),
    }

    let mut conf = vec![0.0f32; n];
    let mut points = vec![0.0f32; 3 * n];
    let mut rgb = (flags == 1).then(|| vec![0u8; 3 * n]);
    let mut previous = [0u32; 3];
    let mut j = 0;
    for i in 0..n {
        if !bit(&kept, i) {
            if bit(&positive, i) {
                conf[i] = DROPPED_CONFIDENCE;
            }
            continue;
        }
        let plane = |planes: &[u8], stride: usize, at: usize| {
            u32::from_le_bytes(std::array::from_fn(|b| planes[b * stride + at]))
        };
        conf[i] = f32::from_bits(plane(&conf_planes, count, j));
        for axis in 0..3 {
            previous[axis] ^= plane(&point_planes, 3 * count, 3 * j + axis);
            points[3 * i + axis] = f32::from_bits(previous[axis]);
        }
        if let Some(rgb) = &mut rgb {
            rgb[3 * i..3 * i + 3].copy_from_slice(&colours[3 * j..3 * j + 3]);
        }
        j += 1;
    }
    Ok(Pixels {
        height,
        width,
        points,
        conf,
        rgb,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::align::confidence_threshold;
    use crate::geom::{Mat3, Rigid3};

    /// A window of `s` images of 6×7 pixels whose confidences are 0 for every fifth pixel and
    /// otherwise drawn from eight values (ties), with points on a slope and colours.
    fn window(s: usize) -> WindowPrediction {
        let (height, width) = (6, 7);
        let n = s * height * width;
        let mut draw = 7u64;
        let mut next = move || {
            draw = draw
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (draw >> 33) as usize
        };
        WindowPrediction {
            frame: (0..s as u32).collect(),
            camera: vec![0; s],
            K: vec![Mat3::identity(); s],
            T_window_from_camera: vec![Rigid3::identity(); s],
            height,
            width,
            points: (0..3 * n)
                .map(|i| 0.01 * i as f32 - 2.0 + (next() % 7) as f32)
                .collect(),
            conf: (0..n)
                .map(|i| {
                    if i % 5 == 0 {
                        0.0
                    } else {
                        1.0 + (next() % 8) as f32 * 0.75
                    }
                })
                .collect(),
            rgb: Some((0..3 * n).map(|_| next() as u8).collect()),
        }
    }

    #[test]
    fn the_kept_pixels_read_back_bit_for_bit_and_so_do_the_thresholds_above() {
        for colours in [true, false] {
            let mut p = window(3);
            if !colours {
                p.rgb = None;
            }
            let threshold = confidence_threshold(&p.conf, 60.0);
            let back = decode(&encode(&p, threshold).unwrap(), p.len()).unwrap();
            assert_eq!((back.height, back.width), (p.height, p.width));
            assert_eq!(back.rgb.is_some(), colours);
            let mut kept = 0;
            for i in 0..p.conf.len() {
                let c = p.conf[i];
                let point = |points: &[f32]| points[3 * i..3 * i + 3].to_vec();
                if c > 0.0 && c >= threshold {
                    kept += 1;
                    assert_eq!(back.conf[i].to_bits(), c.to_bits());
                    assert_eq!(point(&back.points), point(&p.points));
                    if let (Some(a), Some(b)) = (&back.rgb, &p.rgb) {
                        assert_eq!(a[3 * i..3 * i + 3], b[3 * i..3 * i + 3]);
                    }
                } else {
                    let expected = if c > 0.0 { DROPPED_CONFIDENCE } else { 0.0 };
                    assert_eq!(back.conf[i].to_bits(), expected.to_bits());
                    assert_eq!(point(&back.points), [0.0; 3]);
                }
            }
            assert!(kept > 0 && kept < p.conf.len() / 2, "{kept} pixels kept");
            for percentile in [60.0, 61.0, 75.0, 99.5, 100.0] {
                assert_eq!(
                    confidence_threshold(&back.conf, percentile).to_bits(),
                    confidence_threshold(&p.conf, percentile).to_bits(),
                    "at the {percentile}th percentile"
                );
            }
            assert_eq!(confidence_threshold(&back.conf, 40.0), DROPPED_CONFIDENCE);
        }
    }

    #[test]
    fn damaged_or_hostile_bytes_are_refused_with_what_is_wrong() {
        let p = window(2);
        let bytes = encode(&p, confidence_threshold(&p.conf, 60.0)).unwrap();
        let refused = |bytes: &[u8], images: usize| decode(bytes, images).err().unwrap();
        // Cut short, or a byte changed: zstd's frame or its content checksum says so.
        assert!(refused(&bytes[..bytes.len() - 9], 2).contains("decompress"));
        let mut changed = bytes.clone();
        let middle = changed.len() / 2;
        changed[middle] ^= 0x10;
        assert!(!refused(&changed, 2).is_empty());
        // Another window's image count: the masks and values do not fit the bytes.
        assert!(!refused(&bytes, 3).is_empty());
        assert!(!refused(&bytes, 1).is_empty());
        // Well-formed frames of a wrong content.
        let frame = |content: &[u8]| zstd::stream::encode_all(content, LEVEL).unwrap();
        let header = |h: u32, w: u32, flags: u32| {
            let words = [h, w, flags].map(u32::to_le_bytes).concat();
            [&MAGIC[..], &words].concat()
        };
        assert!(refused(&frame(b"NOTTALO!"), 1).contains("header"));
        assert!(refused(&frame(&header(0, 5, 0)), 1).contains("expected H, W"));
        assert!(refused(&frame(&header(2, 2, 4)), 1).contains("flags 4"));
        assert!(refused(&frame(&header(65535, 65535, 0)), 100).contains("at most"));
        // Pixel 3 kept with a confidence that is not positive.
        let masks = [header(2, 2, 0), vec![0b0001], vec![0b1001]].concat();
        assert!(refused(&frame(&masks), 1).contains("pixel 3 is kept"));
    }
}
