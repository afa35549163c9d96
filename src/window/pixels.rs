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
//! [`crate::align::kept_threshold`] refuses.
//!
//! The array's bytes are zstd frames, each with its content checksum. The first holds a header
//! ([`MAGIC`], `H` and `W` as u32, flags as u32: bit 0 = colours present), a bit per pixel of
//! "confidence > 0" and a bit per pixel of "kept" (`[S, H, W]` order, least significant bit
//! first). Then comes a frame per image, of the `m` pixels of the image kept, in order: their
//! confidences' f32 bit patterns split into four byte planes (every value's lowest byte, then every
//! second byte, …), their points' f32 bit patterns, each XORed with the same coordinate of the
//! image's previous kept point, split likewise into four planes of `3·m` bytes, and their colours.
//! Neighbouring points differ little, so the XOR leaves the high bytes mostly zero, and the planes
//! put them together for zstd: 4.2 bytes a pixel of the window at the default percentile, against
//! 19 as `.npz` arrays (BENCHMARKS.md). A frame per image lets the images be coded in parallel and
//! the images a reader does not want be skipped.

use std::io::Read;

use rayon::prelude::*;

use super::sparse::bits_at;
use super::{SparseImage, WindowPrediction};

/// The first bytes of the decompressed header.
const MAGIC: &[u8; 8] = b"TALOPIX1";

/// The header's bytes: [`MAGIC`], then `H`, `W` and the flags as little-endian u32.
const HEADER: usize = MAGIC.len() + 12;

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
    let keep = |c: f32| c > 0.0 && c >= threshold;
    let mut header = MAGIC.to_vec();
    for word in [p.height as u32, p.width as u32, u32::from(p.rgb.is_some())] {
        header.extend_from_slice(&word.to_le_bytes());
    }
    header.extend(mask(&p.conf, |c| c > 0.0));
    header.extend(mask(&p.conf, keep));
    let mut bytes = compress(&header)?;
    let pixels = p.height * p.width;
    let images: Vec<Vec<u8>> = (0..p.len())
        .into_par_iter()
        .map(|s| {
            let kept: Vec<usize> = (s * pixels..(s + 1) * pixels)
                .filter(|&i| keep(p.conf[i]))
                .collect();
            let mut content = Vec::with_capacity(19 * kept.len());
            push_planes(kept.iter().map(|&i| p.conf[i].to_bits()), &mut content);
            let mut previous = [0u32; 3];
            let deltas = kept.iter().flat_map(|&i| {
                let point = &p.points[3 * i..3 * i + 3];
                std::array::from_fn::<u32, 3, _>(|axis| {
                    let bits = point[axis].to_bits();
                    let delta = bits ^ previous[axis];
                    previous[axis] = bits;
                    delta
                })
            });
            push_planes(deltas, &mut content);
            if let Some(rgb) = &p.rgb {
                content.extend(kept.iter().flat_map(|&i| &rgb[3 * i..3 * i + 3]));
            }
            compress(&content)
        })
        .collect::<std::io::Result<_>>()?;
    for image in images {
        bytes.extend(image);
    }
    Ok(bytes)
}

/// `content` as one zstd frame with its content checksum.
fn compress(content: &[u8]) -> std::io::Result<Vec<u8>> {
    let mut compressor = zstd::bulk::Compressor::new(LEVEL)?;
    compressor.set_parameter(zstd::zstd_safe::CParameter::ChecksumFlag(true))?;
    compressor.compress(content)
}

/// A bit per value of `conf`, set where `test` holds, least significant bit first.
fn mask(conf: &[f32], test: impl Fn(f32) -> bool) -> Vec<u8> {
    let bytes = conf.chunks(8).map(|eight| {
        let bits = eight.iter().enumerate();
        bits.fold(0u8, |byte, (b, &c)| byte | u8::from(test(c)) << b)
    });
    bytes.collect()
}

/// The pixel arrays of a window that [`decode`] decoded, as [`encode`] wrote them.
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

/// Decodes the `pixels` array `bytes` of a window of `images` images into arrays of every pixel;
/// what is wrong is said for the caller to name the file and array with. The values are
/// validated by the caller, as those of `points` and `conf` are.
pub fn decode(bytes: &[u8], images: usize) -> std::result::Result<Pixels, String> {
    let (header, frames) = split(bytes, images)?;
    let (height, width) = (header.height, header.width);
    let pixels = height * width;
    let mut conf = vec![0.0f32; images * pixels];
    let mut points = vec![0.0f32; 3 * conf.len()];
    let mut rgb = header.colours.then(|| vec![0u8; 3 * conf.len()]);
    let mut jobs: Vec<Image<'_>> = (0..images)
        .zip(conf.chunks_mut(pixels))
        .zip(points.chunks_mut(3 * pixels))
        .map(|((s, conf), points)| Image {
            s,
            conf,
            points,
            rgb: None,
        })
        .collect();
    if let Some(rgb) = &mut rgb {
        for (job, rgb) in jobs.iter_mut().zip(rgb.chunks_mut(3 * pixels)) {
            job.rgb = Some(rgb);
        }
    }
    // Each thread decompresses into a buffer of its own, kept from one image to the next.
    jobs.into_par_iter().try_for_each_init(
        || (zstd::bulk::Decompressor::new(), Vec::new(), Vec::new()),
        |(decompressor, content, values), image| {
            let decompressor = decompressor
                .as_mut()
                .map_err(|e| format!("cannot decompress its pixels: {e}"))?;
            let frame = frames[image.s];
            decode_image(image, frame, &header, decompressor, (content, values))
        },
    )?;
    Ok(Pixels {
        height,
        width,
        points,
        conf,
        rgb,
    })
}

/// The pixels of a window that [`decode_sparse`] decoded: of each image picked, the pixels kept
/// whose confidence is positive.
pub struct SparseDecoded {
    pub height: usize,
    pub width: usize,
    pub images: Vec<SparseImage>,
    /// The pixels of positive confidence of those images not kept.
    pub dropped: usize,
}

/// Decodes the `pixels` array `bytes` of a window of `images` images into its kept pixels alone,
/// never into arrays of every pixel, of the images `picks` keeps alone (one flag per image; all
/// where `None`), whose frames alone are decompressed; what is wrong is said as by [`decode`].
/// The values are validated here, as the caller validates those that [`decode`] returns: finite
/// confidences at least 0, finite points where the confidence is positive.
pub fn decode_sparse(
    bytes: &[u8],
    images: usize,
    picks: Option<&[bool]>,
) -> std::result::Result<SparseDecoded, String> {
    assert!(
        picks.is_none_or(|picks| picks.len() == images),
        "a pick per image"
    );
    let (header, frames) = split(bytes, images)?;
    let (height, width) = (header.height, header.width);
    let pixels = height * width;
    let picked: Vec<usize> = (0..images)
        .filter(|&s| picks.is_none_or(|picks| picks[s]))
        .collect();
    let dropped = picked
        .iter()
        .flat_map(|&s| {
            let range = s * pixels..(s + 1) * pixels;
            words(&header.positive, range.clone()).zip(words(&header.kept, range))
        })
        .map(|((_, positive), (_, kept))| (positive & !kept).count_ones() as usize)
        .sum();
    let images = picked
        .into_par_iter()
        .map_init(
            || (zstd::bulk::Decompressor::new(), Vec::new(), Vec::new()),
            |(decompressor, content, values), s| {
                let decompressor = decompressor
                    .as_mut()
                    .map_err(|e| format!("cannot decompress its pixels: {e}"))?;
                sparse_image(s, frames[s], &header, decompressor, (content, values))
            },
        )
        .collect::<std::result::Result<_, String>>()?;
    Ok(SparseDecoded {
        height,
        width,
        images,
        dropped,
    })
}

/// The header and the frame of each image of the `pixels` array `bytes` of a window of `images`
/// images.
fn split(bytes: &[u8], images: usize) -> std::result::Result<(Header, Vec<&[u8]>), String> {
    let frame_at = |at: usize, what: &str| {
        zstd::zstd_safe::find_frame_compressed_size(&bytes[at..]).map_err(|code| {
            format!(
                "{what} are not a zstd frame ({})",
                zstd::zstd_safe::get_error_name(code)
            )
        })
    };
    let header_len = frame_at(0, "its first bytes")?;
    let header = read_header(&bytes[..header_len], images)?;
    let mut frames = Vec::with_capacity(images);
    let mut at = header_len;
    for s in 0..images {
        if at == bytes.len() {
            return Err(format!("it ends before the pixels of image {s}"));
        }
        let len = frame_at(at, &format!("the pixels of image {s}"))?;
        frames.push(&bytes[at..at + len]);
        at += len;
    }
    if at != bytes.len() {
        return Err("it holds bytes after its pixels".into());
    }
    Ok((header, frames))
}

/// Decodes the pixels of `image` from its zstd frame `frame`, into its arrays, through `content`
/// (the frame's bytes) and `values` (its values in order).
fn decode_image(
    Image {
        s,
        conf,
        points,
        mut rgb,
    }: Image<'_>,
    frame: &[u8],
    header: &Header,
    decompressor: &mut zstd::bulk::Decompressor<'_>,
    (content, values): (&mut Vec<u8>, &mut Vec<u32>),
) -> std::result::Result<(), String> {
    let pixels = header.height * header.width;
    let range = s * pixels..(s + 1) * pixels;
    let words = |mask| words(mask, range.clone());
    for ((at, positive), (_, kept)) in words(&header.positive).zip(words(&header.kept)) {
        for i in bits_at(at, positive & !kept) {
            conf[i - range.start] = DROPPED_CONFIDENCE;
        }
    }
    let (m, colours) = kept_values(s, frame, header, decompressor, (content, values))?;
    let (conf_bits, point_bits) = values.split_at(m);
    let kept_pixels = conf_bits.iter().zip(point_bits.chunks_exact(3)).zip(
        colours
            .chunks_exact(3)
            .map(Some)
            .chain(std::iter::repeat(None)),
    );
    let kept = words(&header.kept).flat_map(|(at, bits)| bits_at(at, bits));
    for (i, ((conf_bits, point_bits), colour)) in kept.zip(kept_pixels) {
        let i = i - range.start;
        conf[i] = f32::from_bits(*conf_bits);
        for (axis, bits) in point_bits.iter().enumerate() {
            points[3 * i + axis] = f32::from_bits(*bits);
        }
        if let (Some(rgb), Some(colour)) = (rgb.as_deref_mut(), colour) {
            rgb[3 * i..3 * i + 3].copy_from_slice(colour);
        }
    }
    Ok(())
}

/// Decompresses the kept pixels of image `s` from its zstd frame `frame`: the number `m` of them
/// and their colours (in `content`, empty without colours), with their confidences' then their
/// points' f32 bit patterns in `values` (`m` then `3·m`), in pixel order.
fn kept_values<'b>(
    s: usize,
    frame: &[u8],
    header: &Header,
    decompressor: &mut zstd::bulk::Decompressor<'_>,
    (content, values): (&'b mut Vec<u8>, &mut Vec<u32>),
) -> std::result::Result<(usize, &'b [u8]), String> {
    let pixels = header.height * header.width;
    let m: usize = words(&header.kept, s * pixels..(s + 1) * pixels)
        .map(|(_, bits)| bits.count_ones() as usize)
        .sum();
    let len = if header.colours { 19 * m } else { 16 * m };
    content.clear();
    content.reserve(len);
    decompressor
        .decompress_to_buffer(frame, content)
        .map_err(|e| format!("cannot decompress the pixels of image {s}: {e}"))?;
    if content.len() != len {
        return Err(format!(
            "the pixels of image {s} decompress to {} bytes (expected {len}: {} a kept pixel)",
            content.len(),
            len / m.max(1)
        ));
    }
    let (conf_planes, rest) = content.split_at(4 * m);
    let (point_planes, colours) = rest.split_at(12 * m);
    // The values in order first, in passes that vectorise.
    values.clear();
    push_values(conf_planes, values);
    push_values(point_planes, values);
    let mut previous = [0u32; 3];
    for point in values[m..].chunks_exact_mut(3) {
        for (last, bits) in previous.iter_mut().zip(point) {
            *last ^= *bits;
            *bits = *last;
        }
    }
    Ok((m, colours))
}

/// The kept pixels of image `s` of positive confidence, from its zstd frame `frame`, through
/// `content` and `values` as [`kept_values`] fills them; an error at the first value that a
/// prediction's arrays may not hold. The values are moved in bulk, the image's bits taken from the
/// header's mask, not pixel by pixel.
fn sparse_image(
    s: usize,
    frame: &[u8],
    header: &Header,
    decompressor: &mut zstd::bulk::Decompressor<'_>,
    (content, values): (&mut Vec<u8>, &mut Vec<u32>),
) -> std::result::Result<SparseImage, String> {
    let (height, width) = (header.height, header.width);
    let range = s * height * width..(s + 1) * height * width;
    let (m, colours) = kept_values(s, frame, header, decompressor, (content, values))?;
    let (conf_bits, point_bits) = values.split_at(m);
    let conf: Vec<f32> = conf_bits.iter().map(|&bits| f32::from_bits(bits)).collect();
    let points: Vec<[f32; 3]> = point_bits
        .chunks_exact(3)
        .map(|p| std::array::from_fn(|axis| f32::from_bits(p[axis])))
        .collect();
    let wrong = |(c, point): (&f32, &[f32; 3])| {
        !(0.0..f32::INFINITY).contains(c) || (*c > 0.0 && !point.iter().all(|x| x.is_finite()))
    };
    if let Some(i) = conf.iter().zip(&points).position(wrong) {
        let pixel = words(&header.kept, range.clone())
            .flat_map(|(at, bits)| bits_at(at, bits))
            .nth(i)
            .expect("a kept pixel per value")
            - range.start;
        let at = format!("image {s}, row {}, column {}", pixel / width, pixel % width);
        let (c, point) = (conf[i], points[i]);
        return Err(match (0.0..f32::INFINITY).contains(&c) {
            false => format!("confidence {c} at {at} (expected finite values ≥ 0)"),
            true => format!(
                "non-finite point {point:?} at {at} with confidence {c} (expected finite points wherever conf > 0)"
            ),
        });
    }
    let rgb = colours
        .chunks_exact(3)
        .map(|c| [c[0], c[1], c[2]])
        .collect();
    let image = SparseImage::from_parts(image_bits(&header.kept, range), points, conf, rgb);
    // A kept pixel of confidence 0 (never in a file talo wrote) is not held.
    Ok(match image.conf.contains(&0.0) {
        false => image,
        true => image.at_or_above(f32::from_bits(1)),
    })
}

/// The bits of `range` of `mask` (least significant bit first), as words of their own from the
/// range's first bit.
fn image_bits(mask: &[u8], range: std::ops::Range<usize>) -> Vec<u64> {
    let len = range.len();
    (0..len.div_ceil(64))
        .map(|w| {
            let first = range.start + 64 * w;
            let mut bytes = [0u8; 16];
            let from = (first / 8).min(mask.len());
            let to = (from + 9).min(mask.len());
            bytes[..to - from].copy_from_slice(&mask[from..to]);
            let word = (u128::from_le_bytes(bytes) >> (first % 8)) as u64;
            match len - 64 * w {
                rest if rest < 64 => word & ((1u64 << rest) - 1),
                _ => word,
            }
        })
        .collect()
}

/// The arrays of image `s` of a window, which one thread decodes its pixels into.
struct Image<'a> {
    s: usize,
    conf: &'a mut [f32],
    points: &'a mut [f32],
    rgb: Option<&'a mut [u8]>,
}

/// What the first frame of a `pixels` array holds.
struct Header {
    height: usize,
    width: usize,
    colours: bool,
    positive: Vec<u8>,
    kept: Vec<u8>,
}

/// The header frame `frame` of the `pixels` array of a window of `images` images, decompressed
/// as it comes (not into a buffer of a size it declares) and checked.
fn read_header(frame: &[u8], images: usize) -> std::result::Result<Header, String> {
    let mut decoder = zstd::stream::read::Decoder::with_buffer(frame)
        .map_err(|e| format!("not a zstd stream: {e}"))?;
    let mut read = |len: usize, what: &str| {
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
    let header = read(HEADER, "the header")?;
    let Some([height, width, flags]) = header_words(&header) else {
        return Err("not talo's compact pixels (its header does not start with TALOPIX1)".into());
    };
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
    let mut rest = [0u8; 1];
    match decoder.read(&mut rest) {
        Ok(0) => {}
        Ok(_) => return Err("its header frame holds bytes after its masks".into()),
        Err(e) => return Err(format!("cannot decompress the end of its header: {e}")),
    }
    let not_positive = kept.iter().zip(&positive).map(|(k, p)| k & !p);
    if let Some((at, bits)) = not_positive.enumerate().find(|(_, bits)| *bits != 0) {
        let i = 8 * at + bits.trailing_zeros() as usize;
        return Err(format!(
            "pixel {i} is kept but its confidence is not positive"
        ));
    }
    let beyond = |mask: &[u8]| n % 8 != 0 && mask[n / 8] >> (n % 8) != 0;
    if beyond(&positive) || beyond(&kept) {
        return Err(format!("its masks have bits set beyond its {n} pixels"));
    }
    Ok(Header {
        height,
        width,
        colours: flags == 1,
        positive,
        kept,
    })
}

/// The network resolution `(H, W)` that the `pixels` array whose bytes `reader` gives declares,
/// decompressing its header alone; `None` where it has none.
pub fn resolution(reader: impl Read) -> Option<(usize, usize)> {
    let mut decoder = zstd::stream::read::Decoder::new(reader).ok()?;
    let mut header = [0u8; HEADER];
    decoder.read_exact(&mut header).ok()?;
    let [height, width, _] = header_words(&header)?;
    Some((height, width))
}

/// `H`, `W` and the flags of the `HEADER` bytes `header`, where they start with [`MAGIC`].
fn header_words(header: &[u8]) -> Option<[usize; 3]> {
    let words = header.strip_prefix(&MAGIC[..])?;
    let word = |i: usize| u32::from_le_bytes(words[4 * i..4 * i + 4].try_into().expect("4 bytes"));
    Some(std::array::from_fn(|i| word(i) as usize))
}

/// The words of `mask` (least significant bit first) that hold the bits of `range`, as (the index
/// of their first bit, the word with the bits outside `range` cleared).
fn words(mask: &[u8], range: std::ops::Range<usize>) -> impl Iterator<Item = (usize, u64)> + '_ {
    let (start, end) = (range.start, range.end);
    (start / 64..end.div_ceil(64)).map(move |w| {
        let mut bytes = [0u8; 8];
        let (from, to) = ((8 * w).min(mask.len()), (8 * w + 8).min(mask.len()));
        bytes[..to - from].copy_from_slice(&mask[from..to]);
        let mut bits = u64::from_le_bytes(bytes);
        if w == start / 64 {
            bits &= !0u64 << (start % 64);
        }
        if end < 64 * (w + 1) {
            bits &= (1u64 << (end - 64 * w)) - 1;
        }
        (64 * w, bits)
    })
}

/// Appends the values that [`push_planes`] wrote as the four byte planes `bytes` to `out`.
fn push_values(bytes: &[u8], out: &mut Vec<u32>) {
    let m = bytes.len() / 4;
    let [a, b, c, d]: [&[u8]; 4] = std::array::from_fn(|plane| &bytes[plane * m..(plane + 1) * m]);
    let bytes = a.iter().zip(b).zip(c).zip(d);
    out.extend(bytes.map(|(((&a, &b), &c), &d)| u32::from_le_bytes([a, b, c, d])));
}

/// Appends `values` to `out` as four byte planes: every value's lowest byte, then every second
/// byte, and so on.
fn push_planes(values: impl Iterator<Item = u32>, out: &mut Vec<u8>) {
    let values: Vec<u32> = values.collect();
    for plane in 0..4 {
        out.extend(values.iter().map(|v| (v >> (8 * plane)) as u8));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::{Mat3, Rigid3};
    use crate::window::sparse::set_bits;
    use crate::window::{SparsePixels, confidence_threshold};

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
            // Decoded sparsely: the same pixels, held as the full arrays' would be.
            let sparse = decode_sparse(&encode(&p, threshold).unwrap(), p.len(), None).unwrap();
            assert_eq!(sparse.images, SparsePixels::of(&p, threshold).images);
        }
    }

    #[test]
    fn the_images_picked_are_decoded_alone() {
        let p = window(4);
        let bytes = encode(&p, confidence_threshold(&p.conf, 60.0)).unwrap();
        let all = decode_sparse(&bytes, 4, None).unwrap();
        let some = decode_sparse(&bytes, 4, Some(&[false, true, false, true])).unwrap();
        assert_eq!(some.images, [all.images[1].clone(), all.images[3].clone()]);
        // The pixels dropped are counted of the images picked alone.
        let pixels = p.height * p.width;
        let dropped_in = |s: usize| {
            let conf = &decode(&bytes, 4).unwrap().conf[s * pixels..(s + 1) * pixels];
            conf.iter().filter(|&&c| c == DROPPED_CONFIDENCE).count()
        };
        assert!(dropped_in(1) > 0);
        assert_eq!(some.dropped, dropped_in(1) + dropped_in(3));
        assert_eq!(all.dropped, (0..4).map(dropped_in).sum::<usize>());
        // A damaged image frame is found only where it is decoded.
        let mut damaged = bytes.clone();
        let last = damaged.len() - 20;
        damaged[last] ^= 0x08;
        assert!(decode_sparse(&damaged, 4, Some(&[true, true, true, false])).is_ok());
        assert!(decode_sparse(&damaged, 4, None).is_err());
    }

    #[test]
    fn the_bits_of_a_range_are_found_across_words() {
        let mask: Vec<u8> = (0..40u32)
            .map(|b| (b.wrapping_mul(37) % 256) as u8)
            .collect();
        let bit = |i: usize| mask[i / 8] >> (i % 8) & 1 == 1;
        for (start, end) in [
            (0, 320),
            (3, 64),
            (63, 65),
            (64, 128),
            (100, 101),
            (130, 319),
            (7, 7),
        ] {
            let expected: Vec<usize> = (start..end).filter(|&i| bit(i)).collect();
            let mut found = Vec::new();
            for (at, bits) in words(&mask, start..end) {
                found.extend(bits_at(at, bits));
            }
            assert_eq!(found, expected, "{start}..{end}");
            let own = image_bits(&mask, start..end);
            assert_eq!(own.len(), (end - start).div_ceil(64));
            let found: Vec<usize> = set_bits(&own).map(|i| start + i).collect();
            assert_eq!(found, expected, "{start}..{end}, in words of its own");
        }
    }

    #[test]
    fn damaged_or_hostile_bytes_are_refused_with_what_is_wrong() {
        let p = window(2);
        let bytes = encode(&p, confidence_threshold(&p.conf, 60.0)).unwrap();
        let refused = |bytes: &[u8], images: usize| {
            let sparse = decode_sparse(bytes, images, None).err();
            let why = decode(bytes, images).err().unwrap();
            assert!(sparse.is_some(), "the sparse decode too refuses: {why}");
            why
        };
        // Cut short, or a byte changed: zstd's frame or its content checksum says so.
        assert!(refused(&bytes[..bytes.len() - 9], 2).contains("zstd frame"));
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
        // Pixel 3 kept with a confidence that is not positive; a bit for a fifth pixel of four.
        let masks = [header(2, 2, 0), vec![0b0001], vec![0b1001]].concat();
        assert!(refused(&frame(&masks), 1).contains("pixel 3 is kept"));
        let masks = [header(2, 2, 0), vec![0b1_0001], vec![0b0001]].concat();
        assert!(refused(&frame(&masks), 1).contains("beyond its 4 pixels"));
    }
}
