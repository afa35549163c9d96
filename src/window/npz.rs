//! The `.npz` file of one window prediction (DESIGN.md §3.2, `schemas/predictions.md`): a zip of
//! `.npy` arrays `frame`, `camera`, `K`, `T_window_from_camera`, `points`, `conf` and optionally
//! `rgb`, written with `npyz` (stored, uncompressed, as `numpy.savez` does) and read back with every
//! shape, dtype and value checked, so that predictions made elsewhere can be imported safely. The
//! files talo caches the predictions it makes in hold, for `points`, `conf` and `rgb`, one `pixels`
//! array of their confident pixels compressed ([`write_confident`], `super::pixels`).

use std::borrow::Cow;
use std::fs::File;
use std::hash::Hasher as _;
use std::io::{BufReader, Cursor, Read, Seek, SeekFrom, Write};
use std::path::Path;

use npyz::WriterBuilder as _;
use npyz::zip::write::FileOptions;
use npyz::zip::{CompressionMethod, DateTime, ZipArchive, ZipWriter};
use npyz::{DType, Endianness, NpyFile, Order, TypeChar};
use serde::{Deserialize, Serialize};
use twox_hash::XxHash3_64;

use super::{SparsePixels, SparseWindow, WindowPrediction, pixels};
use crate::atomic;
use crate::error::{Error, Result};
use crate::geom::{Mat3, Mat4, Rigid3, is_rotation};

/// Largest deviation of a pose's rotation block from orthonormality (and of its determinant from
/// 1) that reading accepts; f32 round-off of a rotation stays far below it.
pub const ROTATION_TOLERANCE: f64 = 1e-4;

/// The bytes a window file is read and hashed by at a time: small enough that a piece just read is
/// still in the core's own cache (512 KiB of L2 here) when it is hashed. A mebibyte, twice that,
/// made the hashing in an export about twice as costly.
const PIECE: usize = 1 << 17;

/// What an array whose CRC-32 does not match its bytes is refused with.
const DAMAGED: &str = "cannot read: its CRC-32 does not match its data (a damaged file)";

/// The names of the arrays, in file order.
pub const ARRAYS: [&str; 7] = [
    "frame",
    "camera",
    "K",
    "T_window_from_camera",
    "points",
    "conf",
    "rgb",
];

/// The file name of window `k` in a run's `windows/` folder: `w00000.npz`.
pub fn window_file_name(k: usize) -> String {
    format!("w{k:05}.npz")
}

/// Writes `prediction` to `path` atomically, streamed into the file. A prediction whose arrays
/// disagree in size, or with an index beyond int32, is a bug of the model that made it (exit 1).
pub fn write_prediction(path: &Path, prediction: &WindowPrediction) -> Result<()> {
    write(path, prediction, None)
}

/// [`write_prediction`] in the cache's compact layout: the pixels whose confidence is positive and
/// at least `threshold`, exactly, and of the others only whether their confidence was positive
/// (`super::pixels`). Read back, the prediction has the same threshold at every confidence
/// percentile at or above the one `threshold` is at, with the same pixels, points, confidences
/// and colours above it.
pub fn write_confident(path: &Path, prediction: &WindowPrediction, threshold: f32) -> Result<()> {
    write(path, prediction, Some(threshold))
}

/// Writes `prediction` to `path` atomically, streamed into the file: every pixel, or in the
/// compact layout those at and above `threshold`.
fn write(path: &Path, prediction: &WindowPrediction, threshold: Option<f32>) -> Result<()> {
    let not_written =
        |why: String| Error::Failed(format!("{}: not written: {why}", path.display()));
    prediction.check_sizes().map_err(not_written)?;
    let indices = Indices::of(prediction).map_err(not_written)?;
    let pixels = threshold
        .map(|threshold| pixels::encode(prediction, threshold))
        .transpose()
        .map_err(|e| not_written(format!("cannot compress its pixels: {e}")))?;
    let pixels = pixels.as_deref();
    atomic::stage_owned(path, |file| encode(prediction, &indices, pixels, file))?.commit()
}

/// Reads and validates a window prediction. Every problem is an input error (exit 2) naming the
/// file and the array: a missing array, a wrong dtype or shape, a non-finite or non-rigid pose,
/// non-positive focal lengths, negative or non-finite confidences, non-finite confident points.
/// Points of pixels with confidence 0 are not used by talo; non-finite ones are set to 0.
pub fn read_prediction(path: &Path) -> Result<WindowPrediction> {
    read_window_file(path, None).map(|(prediction, _)| prediction)
}

/// The identity of a window file: what `alignment.json` records of the file each window was
/// aligned from, so that re-deriving the outputs from another file is refused.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct WindowFile {
    /// Its size, bytes.
    pub bytes: u64,
    /// XXH3-64 of its bytes, 16 lowercase hex digits; empty in the files of talos that hashed
    /// with FNV-1a, which are refused.
    #[serde(default)]
    pub xxh3_64: String,
}

impl WindowFile {
    /// The identity of a file's `bytes`.
    pub fn of(bytes: &[u8]) -> WindowFile {
        WindowFile::hashed(bytes.len() as u64, XxHash3_64::oneshot(bytes))
    }

    fn hashed(bytes: u64, xxh3_64: u64) -> WindowFile {
        WindowFile {
            bytes,
            xxh3_64: format!("{xxh3_64:016x}"),
        }
    }
}

/// [`read_prediction`] with the identity of the file read. The arrays' CRC-32s are checked unless
/// the file is `known` (read and checked before: the same size and hash).
pub fn read_window_file(
    path: &Path,
    known: Option<&WindowFile>,
) -> Result<(WindowPrediction, WindowFile)> {
    let file = File::open(path).map_err(|e| Error::input(path, format!("cannot read: {e}")))?;
    read_window(path, file, known)
}

/// [`read_window_file`] of the window file `path` (named in the errors) as `reader` gives it.
///
/// The file is read once, front to back, and hashed as it is read. The values of the pixel arrays
/// (`points`, `conf`, `rgb`), where they are stored as talo and `numpy.savez` write them
/// (uncompressed, little-endian, C order), are read straight into the prediction's arrays: the
/// file's bytes are never in memory whole beside them. Any other file is read whole and decoded by
/// [`decode_prediction`].
pub fn read_window(
    path: &Path,
    reader: impl Read + Seek,
    known: Option<&WindowFile>,
) -> Result<(WindowPrediction, WindowFile)> {
    read_window_images(path, reader, known, None)
}

/// [`read_window_images`] for the alignment and the map: the window with its pixels of positive
/// confidence held sparsely ([`SparseWindow`]), of the images `wanted(frame, camera)` picks alone
/// (all where `None`). A file in the cache's compact layout is decoded straight into that form,
/// the pixels of the images picked alone, never spread into full arrays; any other is read by
/// [`read_window_images`] and then packed. The checks and their errors are [`read_window`]'s.
pub fn read_sparse_window(
    path: &Path,
    mut reader: impl Read + Seek,
    known: Option<&WindowFile>,
    wanted: Wanted<'_>,
) -> Result<(SparseWindow, WindowFile)> {
    let cannot = |e: std::io::Error| Error::input(path, format!("cannot read: {e}"));
    let size = reader.seek(SeekFrom::End(0)).map_err(cannot)?;
    reader.rewind().map_err(cannot)?;
    let whole = |(prediction, found)| Ok((SparseWindow::of(prediction), found));
    if locate_values(BufReader::new(&mut reader), size).is_some() {
        reader.rewind().map_err(cannot)?;
        return whole(read_window_images(path, reader, known, wanted)?);
    }
    reader.rewind().map_err(cannot)?;
    let mut bytes = Vec::new();
    reader.read_to_end(&mut bytes).map_err(cannot)?;
    let found = WindowFile::of(&bytes);
    let file = InPlace {
        bytes: &bytes,
        check_crc: known != Some(&found),
    };
    let mut archive = open_archive(path, Cursor::new(file.bytes))?;
    if has(&archive, "points") || !has(&archive, "pixels") {
        return whole((picked(decode(path, file)?, wanted), found));
    }
    let images = decode_images(path, &mut archive)?;
    let bad = |why: String| Error::input(path, format!("array `pixels`: {why}"));
    let (shape, pixels) = read_bytes(&mut archive, file, "pixels").map_err(bad)?;
    expect_shape("pixels", &shape, &[pixels.len()]).map_err(bad)?;
    let picks = picks_of(&images, wanted);
    let decoded =
        pixels::decode_sparse(&pixels, images.frame.len(), picks.as_deref()).map_err(bad)?;
    let images = match &picks {
        Some(picks) => picked_images(images, picks),
        None => images,
    };
    let prediction = WindowPrediction {
        height: decoded.height,
        width: decoded.width,
        ..without_pixels(images)
    };
    let window = SparseWindow {
        prediction,
        pixels: SparsePixels {
            images: decoded.images,
        },
        dropped: decoded.dropped,
    };
    Ok((window, found))
}

/// [`read_window`] of the images `wanted(frame, camera)` picks alone (all where `None`): the file
/// is still read and hashed whole, but only those images' pixels are kept. Where the file is
/// `known`, its per-image arrays are read first and the other images' values go through a small
/// buffer, never into memory whole; otherwise (and where the file turns out not to be the one
/// known) every array is read and checked, and the images picked afterwards.
fn read_window_images(
    path: &Path,
    mut reader: impl Read + Seek,
    known: Option<&WindowFile>,
    wanted: Wanted<'_>,
) -> Result<(WindowPrediction, WindowFile)> {
    let cannot = |e: std::io::Error| Error::input(path, format!("cannot read: {e}"));
    let size = reader.seek(SeekFrom::End(0)).map_err(cannot)?;
    reader.rewind().map_err(cannot)?;
    let Some(values) = locate_values(BufReader::new(&mut reader), size) else {
        reader.rewind().map_err(cannot)?;
        let mut bytes = Vec::new();
        reader.read_to_end(&mut bytes).map_err(cannot)?;
        let found = WindowFile::of(&bytes);
        let prediction = if known == Some(&found) {
            decode_known_prediction(path, &bytes)?
        } else {
            decode_prediction(path, &bytes)?
        };
        return Ok((picked(prediction, wanted), found));
    };
    // The images picked, from the per-image arrays (a few kilobytes), where the file is known and
    // every pixel array is split by image; `None` keeps them all.
    let picks = match (known, wanted) {
        (Some(_), Some(_)) => {
            reader.rewind().map_err(cannot)?;
            let mut archive = open_archive(path, BufReader::new(&mut reader))?;
            let images = decode_images(path, &mut archive)?;
            let s = images.frame.len();
            let split = values.iter().all(|v| v.shape.first() == Some(&s));
            picks_of(&images, wanted).filter(|picks| split && picks.contains(&false))
        }
        _ => None,
    };

    let mut arrays = ValueArrays::for_values(&values, picks.as_deref());
    reader.rewind().map_err(cannot)?;
    let (mut rest, hash) =
        read_through(&mut reader, &values, &mut arrays, picks.as_deref()).map_err(cannot)?;
    let found = WindowFile::hashed(rest.len, hash);
    // Where the arrays lie was found before this pass: the bytes read in it must say the same.
    let size = rest.len;
    if locate_values(&mut rest, size).as_ref() != Some(&values) {
        return Err(Error::input(
            path,
            "the file changed while it was read (read it again)",
        ));
    }
    if picks.is_some() && known != Some(&found) {
        // Not the file known: its arrays' CRC-32s cannot be checked from the images kept.
        drop(arrays);
        reader.rewind().map_err(cannot)?;
        let (prediction, found) = read_window(path, reader, None)?;
        return Ok((picked(prediction, wanted), found));
    }
    if known != Some(&found) {
        for v in &values {
            let mut crc = crc32fast::Hasher::new();
            crc.update(rest.slice(v.member_start, v.start));
            crc.update(arrays.bytes_of(v.name));
            if crc.finalize() != v.crc32 {
                return Err(Error::input(path, format!("array `{}`: {DAMAGED}", v.name)));
            }
        }
    }
    let mut archive = open_archive(path, rest)?;
    let images = decode_images(path, &mut archive)?;
    let shape = |name: &str| {
        values
            .iter()
            .find(|v| v.name == name)
            .map(|v| v.shape.clone())
    };
    let ValueArrays { points, conf, rgb } = arrays;
    let points = (shape("points").unwrap_or_default(), points);
    let conf = (shape("conf").unwrap_or_default(), conf);
    let rgb = shape("rgb").map(|shape| (shape, rgb));
    let Some(picks) = picks else {
        let prediction = checked_pixels(path, images, points, conf, rgb)?;
        return Ok((picked(prediction, wanted), found));
    };
    // The arrays hold the images picked alone: their shapes say so.
    fn fewer<T>(kept: usize, (mut shape, values): (Vec<usize>, Vec<T>)) -> (Vec<usize>, Vec<T>) {
        shape[0] = kept;
        (shape, values)
    }
    let kept = picks.iter().filter(|&&p| p).count();
    let images = picked_images(images, &picks);
    let (points, conf) = (fewer(kept, points), fewer(kept, conf));
    let rgb = rgb.map(|rgb| fewer(kept, rgb));
    let prediction = checked_pixels(path, images, points, conf, rgb)?;
    Ok((prediction, found))
}

/// `images` of the images `picks` keeps.
fn picked_images(images: Images, picks: &[bool]) -> Images {
    fn keep<T>(values: Vec<T>, picks: &[bool]) -> Vec<T> {
        values
            .into_iter()
            .zip(picks)
            .filter_map(|(v, &p)| p.then_some(v))
            .collect()
    }
    Images {
        frame: keep(images.frame, picks),
        camera: keep(images.camera, picks),
        K: keep(images.K, picks),
        T_window_from_camera: keep(images.T_window_from_camera, picks),
    }
}

/// A flag per image of `images`, whether `wanted` picks it; `None` where it is `None`.
fn picks_of(images: &Images, wanted: Wanted<'_>) -> Option<Vec<bool>> {
    let wanted = wanted?;
    let image = images.frame.iter().zip(&images.camera);
    Some(
        image
            .map(|(&frame, &camera)| wanted(frame, camera))
            .collect(),
    )
}

/// `prediction` of the images `wanted(frame, camera)` picks (the same prediction when it picks
/// every image, or is `None`).
fn picked(prediction: WindowPrediction, wanted: Wanted<'_>) -> WindowPrediction {
    let Some(wanted) = wanted else {
        return prediction;
    };
    let picks: Vec<bool> = (0..prediction.len())
        .map(|i| wanted(prediction.frame[i], prediction.camera[i]))
        .collect();
    if !picks.contains(&false) {
        return prediction;
    }
    fn of_picked<T: Copy>(values: &[T], per_image: usize, picks: &[bool]) -> Vec<T> {
        let images = values.chunks_exact(per_image).zip(picks);
        images
            .filter(|(_, p)| **p)
            .flat_map(|(v, _)| v)
            .copied()
            .collect()
    }
    let WindowPrediction {
        frame,
        camera,
        K,
        T_window_from_camera,
        height,
        width,
        points,
        conf,
        rgb,
    } = prediction;
    let pixels = height * width;
    let images = picked_images(
        Images {
            frame,
            camera,
            K,
            T_window_from_camera,
        },
        &picks,
    );
    WindowPrediction {
        frame: images.frame,
        camera: images.camera,
        K: images.K,
        T_window_from_camera: images.T_window_from_camera,
        height,
        width,
        points: of_picked(&points, 3 * pixels, &picks),
        conf: of_picked(&conf, pixels, &picks),
        rgb: rgb.map(|rgb| of_picked(&rgb, 3 * pixels, &picks)),
    }
}

/// Where the values of a pixel array lie in its window file, stored uncompressed, little-endian
/// and in C order; its `.npy` header before them is read as the rest of the file is.
#[derive(Clone, Debug, PartialEq)]
struct Values {
    name: &'static str,
    /// Where the array's `.npy` bytes start, and their CRC-32.
    member_start: u64,
    crc32: u32,
    /// Where its values start, and their bytes.
    start: u64,
    len: u64,
    shape: Vec<usize>,
}

/// The pixel arrays' values in the zip file `reader` of `size` bytes, in file order; `None` where
/// one of them is missing or not stored as [`Values`] says (then the whole file is decoded, which
/// reads any such array or names what is wrong with it).
fn locate_values(reader: impl Read + Seek, size: u64) -> Option<Vec<Values>> {
    let little_endian_host = cfg!(target_endian = "little");
    let mut archive = ZipArchive::new(reader).ok()?;
    let mut values = Vec::new();
    for (name, type_char, bytes) in [
        ("points", TypeChar::Float, 4),
        ("conf", TypeChar::Float, 4),
        ("rgb", TypeChar::Uint, 1),
    ] {
        let member = npyz::npz::file_name_from_array_name(name);
        if name == "rgb" && !archive.file_names().any(|n| n == member) {
            continue;
        }
        let mut entry = archive.by_name(&member).ok()?;
        if entry.compression() != CompressionMethod::Stored {
            return None;
        }
        let header = npy_header(&mut entry)?;
        let npy = NpyFile::new(header.as_slice()).ok()?;
        let DType::Plain(dtype) = npy.dtype() else {
            return None;
        };
        let little = bytes == 1 || (dtype.endianness() != Endianness::Big && little_endian_host);
        let start = entry.data_start() + header.len() as u64;
        let len = entry.size().checked_sub(header.len() as u64)?;
        let fits = (dtype.type_char(), dtype.size_field()) == (type_char, bytes)
            && little
            && npy.order() == Order::C
            && npy.len().checked_mul(bytes) == Some(len)
            && start.checked_add(len).is_some_and(|end| end <= size);
        if !fits {
            return None;
        }
        values.push(Values {
            name,
            member_start: entry.data_start(),
            crc32: entry.crc32(),
            start,
            len,
            shape: dims(&npy),
        });
    }
    values.sort_by_key(|v| v.start);
    let apart = values
        .windows(2)
        .all(|w| w[0].start + w[0].len <= w[1].start);
    apart.then_some(values)
}

/// The `.npy` header at the start of `reader` (magic string, version, length, header text).
fn npy_header(reader: &mut impl Read) -> Option<Vec<u8>> {
    let mut header = vec![0u8; 8];
    reader.read_exact(&mut header).ok()?;
    if &header[..6] != b"\x93NUMPY" {
        return None;
    }
    let length_bytes = if header[6] == 1 { 2 } else { 4 };
    let mut length = [0u8; 4];
    reader.read_exact(&mut length[..length_bytes]).ok()?;
    header.extend_from_slice(&length[..length_bytes]);
    let length = u32::from_le_bytes(length) as u64;
    let before = header.len();
    reader.take(length).read_to_end(&mut header).ok()?;
    (header.len() - before == length as usize).then_some(header)
}

/// The pixel arrays a window file's values are read into.
struct ValueArrays {
    points: Vec<f32>,
    conf: Vec<f32>,
    rgb: Vec<u8>,
}

impl ValueArrays {
    /// Zeroed arrays of the sizes of `values`, or of the images `picks` keeps of them.
    fn for_values(values: &[Values], picks: Option<&[bool]>) -> ValueArrays {
        let len = |name: &str| {
            let len = values.iter().find(|v| v.name == name).map_or(0, |v| v.len);
            match picks {
                Some(picks) => {
                    let kept = picks.iter().filter(|&&p| p).count() as u64;
                    len / picks.len() as u64 * kept
                }
                None => len,
            }
        };
        ValueArrays {
            points: vec![0.0; len("points") as usize / 4],
            conf: vec![0.0; len("conf") as usize / 4],
            rgb: vec![0; len("rgb") as usize],
        }
    }

    /// The bytes of the array named `name`.
    fn bytes_of(&self, name: &str) -> &[u8] {
        match name {
            "points" => bytemuck::cast_slice(&self.points),
            "conf" => bytemuck::cast_slice(&self.conf),
            _ => &self.rgb,
        }
    }

    fn bytes_of_mut(&mut self, name: &str) -> &mut [u8] {
        match name {
            "points" => bytemuck::cast_slice_mut(&mut self.points),
            "conf" => bytemuck::cast_slice_mut(&mut self.conf),
            _ => &mut self.rgb,
        }
    }
}

/// A file's bytes other than its pixel arrays' values, each part at its offset: what the zip
/// reader needs of the file, read through [`Read`] and [`Seek`]. Reading the values left out is
/// an error.
#[derive(Default)]
struct KeptBytes {
    /// The file's length so far.
    len: u64,
    /// Each part's offset and bytes, in file order.
    parts: Vec<(u64, Vec<u8>)>,
    /// The reading position.
    at: u64,
}

impl KeptBytes {
    fn push(&mut self, bytes: Vec<u8>) {
        let len = bytes.len() as u64;
        self.parts.push((self.len, bytes));
        self.len += len;
    }

    fn skip(&mut self, len: u64) {
        self.len += len;
    }

    /// The part holding the byte at `at`, and where `at` is in it.
    fn part(&self, at: u64) -> Option<(&[u8], usize)> {
        let k = self
            .parts
            .partition_point(|(start, _)| *start <= at)
            .checked_sub(1)?;
        let (start, bytes) = &self.parts[k];
        let i = (at - start) as usize;
        (i < bytes.len()).then_some((bytes.as_slice(), i))
    }

    /// The bytes from `start` to `end`, when one part holds them all (else none).
    fn slice(&self, start: u64, end: u64) -> &[u8] {
        self.part(start)
            .and_then(|(bytes, i)| bytes.get(i..i + (end - start) as usize))
            .unwrap_or_default()
    }
}

impl Read for KeptBytes {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        if self.at >= self.len || buf.is_empty() {
            return Ok(0);
        }
        let Some((bytes, i)) = self.part(self.at) else {
            return Err(std::io::Error::other(
                "reads the values of a pixel array, which are read apart",
            ));
        };
        let n = buf.len().min(bytes.len() - i);
        buf[..n].copy_from_slice(&bytes[i..i + n]);
        self.at += n as u64;
        Ok(n)
    }
}

impl Seek for KeptBytes {
    fn seek(&mut self, to: SeekFrom) -> std::io::Result<u64> {
        let at = match to {
            SeekFrom::Start(at) => Some(at),
            SeekFrom::End(by) => self.len.checked_add_signed(by),
            SeekFrom::Current(by) => self.at.checked_add_signed(by),
        };
        self.at = at.ok_or_else(|| std::io::Error::other("seeks before the start"))?;
        Ok(self.at)
    }
}

/// Reads `file` to its end, hashing every byte (XXH3-64): the `values` straight into `arrays`, a
/// [`PIECE`] at a time (hashed while they are in the cache), those of the images `picks` leaves
/// out (each array split into equal parts, one per image) through a buffer of that size, and
/// everything else kept.
fn read_through(
    file: &mut impl Read,
    values: &[Values],
    arrays: &mut ValueArrays,
    picks: Option<&[bool]>,
) -> std::io::Result<(KeptBytes, u64)> {
    let mut hasher = XxHash3_64::with_seed(0);
    let mut kept = KeptBytes::default();
    let mut passing = Vec::new();
    for v in values {
        let mut gap = vec![0u8; (v.start - kept.len) as usize];
        file.read_exact(&mut gap)?;
        hasher.write(&gap);
        kept.push(gap);
        let mut into = arrays.bytes_of_mut(v.name);
        let parts = picks.map_or(1, <[bool]>::len);
        let per_part = v.len as usize / parts;
        for part in 0..parts {
            if picks.is_none_or(|p| p[part]) {
                let (this, later) = into.split_at_mut(per_part);
                into = later;
                for chunk in this.chunks_mut(PIECE) {
                    file.read_exact(chunk)?;
                    hasher.write(chunk);
                }
            } else {
                passing.resize(PIECE.min(per_part), 0);
                let mut left = per_part;
                while left > 0 {
                    let chunk = &mut passing[..PIECE.min(left)];
                    file.read_exact(chunk)?;
                    hasher.write(chunk);
                    left -= chunk.len();
                }
            }
        }
        kept.skip(v.len);
    }
    let mut tail = Vec::new();
    file.read_to_end(&mut tail)?;
    hasher.write(&tail);
    kept.push(tail);
    Ok((kept, hasher.finish()))
}

/// [`read_prediction`] of the bytes of the file `path` (named in the errors), already read.
fn decode_prediction(path: &Path, bytes: &[u8]) -> Result<WindowPrediction> {
    let file = InPlace {
        bytes,
        check_crc: true,
    };
    decode(path, file)
}

/// [`decode_prediction`] of bytes known to be those of a file decoded before, by a hash of the
/// whole file that matched: the arrays' CRC-32s are not computed again (their values are still
/// validated).
fn decode_known_prediction(path: &Path, bytes: &[u8]) -> Result<WindowPrediction> {
    let file = InPlace {
        bytes,
        check_crc: false,
    };
    decode(path, file)
}

/// Which images of a window to keep, by `(frame, camera)`; `None` keeps them all.
type Wanted<'a> = Option<&'a dyn Fn(u32, u32) -> bool>;

fn decode(path: &Path, file: InPlace<'_>) -> Result<WindowPrediction> {
    let mut archive = open_archive(path, Cursor::new(file.bytes))?;
    let images = decode_images(path, &mut archive)?;
    decode_pixels(path, &mut archive, file, images)
}

/// A window file's bytes in memory, where its large arrays are parsed in place.
#[derive(Clone, Copy)]
struct InPlace<'a> {
    bytes: &'a [u8],
    /// Whether each array's CRC-32 is checked.
    check_crc: bool,
}

/// The window's images and poses in the file `path` without its pixels: the prediction at no
/// resolution (`height = width = 0`, no points, confidences or colours), checked as
/// [`read_prediction`] checks them. What the trajectories need, reading only the file's per-image
/// arrays (a few kilobytes), not the pointmaps.
pub fn read_poses(path: &Path) -> Result<WindowPrediction> {
    let file = File::open(path).map_err(|e| Error::input(path, format!("cannot read: {e}")))?;
    poses_of(path, file)
}

/// [`read_poses`] with the identity of the whole file, which is hashed in one pass through it
/// (never held in memory whole).
pub fn read_poses_hashed(path: &Path) -> Result<(WindowPrediction, WindowFile)> {
    let cannot = |e: std::io::Error| Error::input(path, format!("cannot read: {e}"));
    let mut file = File::open(path).map_err(cannot)?;
    let mut hasher = XxHash3_64::with_seed(0);
    let mut piece = vec![0u8; PIECE];
    let mut bytes = 0;
    loop {
        let read = file.read(&mut piece).map_err(cannot)?;
        if read == 0 {
            break;
        }
        hasher.write(&piece[..read]);
        bytes += read as u64;
    }
    file.rewind().map_err(cannot)?;
    let found = WindowFile::hashed(bytes, hasher.finish());
    Ok((poses_of(path, file)?, found))
}

fn poses_of(path: &Path, file: File) -> Result<WindowPrediction> {
    let mut archive = open_archive(path, BufReader::new(file))?;
    Ok(without_pixels(decode_images(path, &mut archive)?))
}

/// [`read_poses`] with the network resolution `[H, W]` that the file's `points` array declares in
/// its `.npy` header (or the header of its compact `pixels`), reading no pixel: what an import
/// needs to place the file in the schedule before the alignment reads it whole, checking every
/// value. A file whose header does not declare `[S, H, W, 3]` (or `H, W ≥ 1`) is read whole here,
/// for the error that names what is wrong with it.
pub fn read_layout(path: &Path) -> Result<(WindowPrediction, [usize; 2])> {
    let file = File::open(path).map_err(|e| Error::input(path, format!("cannot read: {e}")))?;
    let mut archive = open_archive(path, BufReader::new(file))?;
    let images = decode_images(path, &mut archive)?;
    let s = images.frame.len();
    let declared = if has(&archive, "points") {
        archive
            .by_name(&npyz::npz::file_name_from_array_name("points"))
            .ok()
            .and_then(|mut entry| npy_header(&mut entry))
            .and_then(|header| NpyFile::new(header.as_slice()).ok().map(|npy| dims(&npy)))
    } else {
        archive
            .by_name(&npyz::npz::file_name_from_array_name("pixels"))
            .ok()
            .and_then(|mut entry| {
                npy_header(&mut entry)?;
                pixels::resolution(entry).map(|(h, w)| vec![s, h, w, 3])
            })
    };
    match declared.as_deref() {
        Some(&[n, h, w, 3]) if n == s && h > 0 && w > 0 => Ok((without_pixels(images), [h, w])),
        _ => {
            let (prediction, _) = read_window_file(path, None)?;
            let size = [prediction.height, prediction.width];
            let poses = WindowPrediction {
                height: 0,
                width: 0,
                points: Vec::new(),
                conf: Vec::new(),
                rgb: None,
                ..prediction
            };
            Ok((poses, size))
        }
    }
}

fn without_pixels(images: Images) -> WindowPrediction {
    let Images {
        frame,
        camera,
        K,
        T_window_from_camera,
    } = images;
    WindowPrediction {
        frame,
        camera,
        K,
        T_window_from_camera,
        height: 0,
        width: 0,
        points: Vec::new(),
        conf: Vec::new(),
        rgb: None,
    }
}

/// The zip archive that `reader` gives of the window file `path` (named in the error).
fn open_archive<R: Read + Seek>(path: &Path, reader: R) -> Result<ZipArchive<R>> {
    ZipArchive::new(reader).map_err(|e| Error::input(path, format!("not an .npz (zip) file: {e}")))
}

/// The per-image arrays of a window file.
struct Images {
    frame: Vec<u32>,
    camera: Vec<u32>,
    K: Vec<Mat3>,
    T_window_from_camera: Vec<Rigid3>,
}

fn decode_images(path: &Path, archive: &mut ZipArchive<impl Read + Seek>) -> Result<Images> {
    let bad = |name: &str, why: String| Error::input(path, format!("array `{name}`: {why}"));

    let (shape, frame) = read_ints(archive, None, "frame").map_err(|why| bad("frame", why))?;
    let s = match shape[..] {
        [s] if s > 0 => s,
        _ => {
            return Err(bad(
                "frame",
                format!("shape {shape:?} (expected [S] with S ≥ 1 images)"),
            ));
        }
    };
    let (shape, camera) = read_ints(archive, None, "camera").map_err(|why| bad("camera", why))?;
    expect_shape("camera", &shape, &[s]).map_err(|why| bad("camera", why))?;
    let frame = to_u32(&frame).map_err(|why| bad("frame", why))?;
    let camera = to_u32(&camera).map_err(|why| bad("camera", why))?;

    let (shape, k) = read_f64(archive, None, "K").map_err(|why| bad("K", why))?;
    expect_shape("K", &shape, &[s, 3, 3]).map_err(|why| bad("K", why))?;
    let K = (0..s)
        .map(|i| {
            let m = Mat3::from_fn(|r, c| k[9 * i + 3 * r + c]);
            check_intrinsics(&m).map_err(|why| bad("K", format!("image {i}: {why}")))?;
            Ok(m)
        })
        .collect::<Result<Vec<_>>>()?;

    let name = "T_window_from_camera";
    let (shape, t) = read_f64(archive, None, name).map_err(|why| bad(name, why))?;
    expect_shape(name, &shape, &[s, 4, 4]).map_err(|why| bad(name, why))?;
    let T_window_from_camera = (0..s)
        .map(|i| {
            let m = Mat4::from_fn(|r, c| t[16 * i + 4 * r + c]);
            check_rigid(&m).map_err(|why| bad(name, format!("image {i}: {why}")))?;
            Ok(Rigid3::from_matrix(&m))
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(Images {
        frame,
        camera,
        K,
        T_window_from_camera,
    })
}

/// The pixel arrays of the archive read from `file`, checked against `images`.
fn decode_pixels(
    path: &Path,
    archive: &mut ZipArchive<impl Read + Seek>,
    file: InPlace<'_>,
    images: Images,
) -> Result<WindowPrediction> {
    let bad = |name: &str, why: String| Error::input(path, format!("array `{name}`: {why}"));
    if !has(archive, "points") && has(archive, "pixels") {
        let (shape, bytes) =
            read_bytes(archive, file, "pixels").map_err(|why| bad("pixels", why))?;
        expect_shape("pixels", &shape, &[bytes.len()]).map_err(|why| bad("pixels", why))?;
        let p = pixels::decode(&bytes, images.frame.len()).map_err(|why| bad("pixels", why))?;
        let s = images.frame.len();
        let (h, w) = (p.height, p.width);
        let rgb = p.rgb.map(|rgb| (vec![s, h, w, 3], rgb));
        return checked_pixels(
            path,
            images,
            (vec![s, h, w, 3], p.points),
            (vec![s, h, w], p.conf),
            rgb,
        );
    }
    let points = read_f32(archive, Some(file), "points").map_err(|why| bad("points", why))?;
    let conf = read_f32(archive, Some(file), "conf").map_err(|why| bad("conf", why))?;
    let rgb = if has(archive, "rgb") {
        Some(read_u8(archive, Some(file), "rgb").map_err(|why| bad("rgb", why))?)
    } else {
        None
    };
    checked_pixels(path, images, points, conf, rgb)
}

/// Whether the archive holds the array `name`.
fn has(archive: &ZipArchive<impl Read + Seek>, name: &str) -> bool {
    let file_name = npyz::npz::file_name_from_array_name(name);
    archive.file_names().any(|n| n == file_name)
}

/// The prediction of `images` with the pixel arrays read from the file `path`, each (shape,
/// values), their shapes and values checked.
fn checked_pixels(
    path: &Path,
    images: Images,
    (shape, mut points): (Vec<usize>, Vec<f32>),
    (conf_shape, conf): (Vec<usize>, Vec<f32>),
    rgb: Option<(Vec<usize>, Vec<u8>)>,
) -> Result<WindowPrediction> {
    let bad = |name: &str, why: String| Error::input(path, format!("array `{name}`: {why}"));
    let s = images.frame.len();
    let (height, width) = match shape[..] {
        [n, h, w, 3] if n == s && h > 0 && w > 0 => (h, w),
        _ => {
            return Err(bad(
                "points",
                format!("shape {shape:?} (expected [{s}, H, W, 3] with H, W ≥ 1)"),
            ));
        }
    };
    expect_shape("conf", &conf_shape, &[s, height, width]).map_err(|why| bad("conf", why))?;
    // Branch-free passes that vectorise; the pixel at fault is searched only when there is one.
    let admissible = |c: &f32| (*c >= 0.0) & (*c < f32::INFINITY);
    if !all_of(&conf, admissible)
        && let Some(i) = conf.iter().position(|c| !admissible(c))
    {
        return Err(bad(
            "conf",
            format!(
                "value {} at {} (expected finite values ≥ 0)",
                conf[i],
                pixel(i, height, width)
            ),
        ));
    }
    if !all_of(&points, |x| x.abs() < f32::INFINITY) {
        for (i, c) in conf.iter().enumerate() {
            let point = &mut points[3 * i..3 * i + 3];
            if point.iter().all(|x| x.is_finite()) {
                continue;
            }
            if *c > 0.0 {
                return Err(bad(
                    "points",
                    format!(
                        "non-finite point {point:?} at {} with confidence {c} (expected finite points wherever conf > 0)",
                        pixel(i, height, width)
                    ),
                ));
            }
            point.fill(0.0);
        }
    }

    let rgb = match rgb {
        Some((shape, rgb)) => {
            expect_shape("rgb", &shape, &[s, height, width, 3]).map_err(|why| bad("rgb", why))?;
            Some(rgb)
        }
        None => None,
    };

    let Images {
        frame,
        camera,
        K,
        T_window_from_camera,
    } = images;
    Ok(WindowPrediction {
        frame,
        camera,
        K,
        T_window_from_camera,
        height,
        width,
        points,
        conf,
        rgb,
    })
}

/// The image indices of a prediction as a window file holds them (int32).
struct Indices {
    frame: Vec<i32>,
    camera: Vec<i32>,
}

impl Indices {
    fn of(p: &WindowPrediction) -> std::result::Result<Indices, String> {
        let int32 = |name: &str, values: &[u32]| {
            values
                .iter()
                .map(|&v| {
                    i32::try_from(v).map_err(|_| {
                        format!("array `{name}` has the value {v} (expected at most {MAX_INDEX}, as int32)")
                    })
                })
                .collect::<std::result::Result<Vec<i32>, String>>()
        };
        Ok(Indices {
            frame: int32("frame", &p.frame)?,
            camera: int32("camera", &p.camera)?,
        })
    }
}

/// Writes the window file of `p` (with its `indices`) to `out`; with the `pixels` array given in
/// place of `points`, `conf` and `rgb` ([`write_confident`]).
fn encode<W: Write + Seek>(
    p: &WindowPrediction,
    indices: &Indices,
    pixels: Option<&[u8]>,
    out: W,
) -> std::io::Result<W> {
    let s = p.len() as u64;
    let (h, w) = (p.height as u64, p.width as u64);
    let mut zip = ZipWriter::new(out);
    let k: Vec<f64> =
        p.K.iter()
            .flat_map(|m| (0..9).map(move |i| m[(i / 3, i % 3)]))
            .collect();
    let t: Vec<f64> = p
        .T_window_from_camera
        .iter()
        .flat_map(|pose| {
            let m = pose.to_matrix();
            (0..16).map(move |i| m[(i / 4, i % 4)])
        })
        .collect();
    add_array(&mut zip, "frame", &[s], &indices.frame)?;
    add_array(&mut zip, "camera", &[s], &indices.camera)?;
    add_array(&mut zip, "K", &[s, 3, 3], &k)?;
    add_array(&mut zip, "T_window_from_camera", &[s, 4, 4], &t)?;
    if let Some(pixels) = pixels {
        add_array(&mut zip, "pixels", &[pixels.len() as u64], pixels)?;
        return Ok(zip.finish()?);
    }
    add_array(&mut zip, "points", &[s, h, w, 3], &p.points)?;
    add_array(&mut zip, "conf", &[s, h, w], &p.conf)?;
    if let Some(rgb) = &p.rgb {
        add_array(&mut zip, "rgb", &[s, h, w, 3], rgb)?;
    }
    Ok(zip.finish()?)
}

fn add_array<T: Element, W: Write + Seek>(
    zip: &mut ZipWriter<W>,
    name: &str,
    shape: &[u64],
    data: &[T],
) -> std::io::Result<()> {
    // npyz writes the header; the values follow as one little-endian block, a piece at a time.
    let mut header = Vec::new();
    let dtype = DType::Plain(T::DTYPE.parse().map_err(std::io::Error::other)?);
    npyz::WriteOptions::new_header_only()
        .dtype(dtype)
        .shape(shape)
        .writer(&mut header)
        .write_header_only()?;
    let len = header.len() + std::mem::size_of_val(data);
    // A fixed entry time (zip's epoch, 1980-01-01), not the clock: the same prediction is the same
    // bytes, so `alignment.json`'s hashes of the cache files do not change when a rerun rewrites
    // a window.
    let options = FileOptions::default()
        .compression_method(CompressionMethod::Stored)
        .last_modified_time(DateTime::default())
        .large_file(len as u64 >= u32::MAX as u64);
    zip.start_file(npyz::npz::file_name_from_array_name(name), options)?;
    zip.write_all(&header)?;
    let mut piece = Vec::with_capacity(1 << 16);
    for values in data.chunks((1 << 16) / std::mem::size_of::<T>()) {
        piece.clear();
        for &value in values {
            value.put_le(&mut piece);
        }
        zip.write_all(&piece)?;
    }
    Ok(())
}

/// The element types of the arrays, with their little-endian numpy type strings.
trait Element: Copy + npyz::Deserialize {
    const DTYPE: &'static str;
    fn put_le(self, out: &mut Vec<u8>);
    fn from_le(bytes: &[u8]) -> Self;
}

macro_rules! element {
    ($($t:ty => $dtype:literal),*) => {$(
        impl Element for $t {
            const DTYPE: &'static str = $dtype;
            fn put_le(self, out: &mut Vec<u8>) {
                out.extend_from_slice(&self.to_le_bytes());
            }
            fn from_le(bytes: &[u8]) -> Self {
                let mut raw = [0u8; std::mem::size_of::<$t>()];
                raw.copy_from_slice(bytes);
                <$t>::from_le_bytes(raw)
            }
        }
    )*};
}

element!(i8 => "|i1", i16 => "<i2", i32 => "<i4", i64 => "<i8", u8 => "|u1", u16 => "<u2",
    u32 => "<u4", u64 => "<u8", f32 => "<f4", f64 => "<f8");

/// An `.npy` array of a window file: its header parsed, its bytes borrowed from the file where it
/// is stored uncompressed in memory, else copied out of the archive.
type Npy<'a> = NpyFile<Cursor<Cow<'a, [u8]>>>;

/// The `.npy` bytes of array `name`, parsed to a header; a missing array or an unreadable one is
/// a message for the caller to attach the file and array name to. `file` is the archive's bytes
/// when it is read from memory: an array stored in it uncompressed (as talo and `numpy.savez`
/// write them) is then parsed in place, its CRC-32 checked as the zip reader checks it (unless
/// the file is known), instead of being copied.
fn open_array<'a>(
    archive: &mut ZipArchive<impl Read + Seek>,
    file: Option<InPlace<'a>>,
    name: &str,
) -> std::result::Result<Npy<'a>, String> {
    let mut entry = archive
        .by_name(&npyz::npz::file_name_from_array_name(name))
        .map_err(|_| {
            "missing (expected it in every window file, see schemas/predictions.md)".to_string()
        })?;
    let stored = match file {
        Some(file) if entry.compression() == CompressionMethod::Stored => {
            let start = entry.data_start() as usize;
            let data = start
                .checked_add(entry.size() as usize)
                .and_then(|end| file.bytes.get(start..end))
                .ok_or("cannot read: its data runs past the end of the file")?;
            if file.check_crc && crc32fast::hash(data) != entry.crc32() {
                return Err(DAMAGED.into());
            }
            Some(data)
        }
        _ => None,
    };
    let bytes = match stored {
        Some(data) => Cow::Borrowed(data),
        None => {
            let mut bytes = Vec::with_capacity(entry.size() as usize);
            entry
                .read_to_end(&mut bytes)
                .map_err(|e| format!("cannot read: {e}"))?;
            Cow::Owned(bytes)
        }
    };
    let npy = NpyFile::new(Cursor::new(bytes)).map_err(|e| format!("not a .npy array: {e}"))?;
    if npy.uses_pickled_array() {
        return Err("holds Python objects (expected a plain numeric array)".into());
    }
    Ok(npy)
}

fn type_of(npy: &Npy<'_>) -> Option<(TypeChar, u64)> {
    match npy.dtype() {
        DType::Plain(t) => Some((t.type_char(), t.size_field())),
        _ => None,
    }
}

fn dims<R: Read>(npy: &NpyFile<R>) -> Vec<usize> {
    npy.shape().iter().map(|&d| d as usize).collect()
}

fn values<T: Element>(npy: Npy<'_>) -> std::result::Result<Vec<T>, String> {
    let shape = dims(&npy);
    let fortran = npy.order() == Order::Fortran;
    let little = match npy.dtype() {
        DType::Plain(t) => t.endianness() != Endianness::Big,
        _ => false,
    };
    let data = if little {
        // One pass over the little-endian block after the header.
        let size = std::mem::size_of::<T>();
        let (bytes, start) = value_block(npy, size)?;
        bytes[start..].chunks_exact(size).map(T::from_le).collect()
    } else {
        npy.into_vec::<T>()
            .map_err(|e| format!("cannot read the values: {e}"))?
    };
    Ok(if fortran { c_order(data, &shape) } else { data })
}

/// The bytes of `npy` and where its values start in them, after the header, checked to be as
/// many as its shape asks for, of `size` bytes each.
fn value_block(npy: Npy<'_>, size: usize) -> std::result::Result<(Cow<'_, [u8]>, usize), String> {
    let count = npy.len() as usize;
    let cursor = npy.into_inner();
    let start = cursor.position() as usize;
    let held = cursor.get_ref().len() - start;
    if held != count * size {
        return Err(format!(
            "holds {held} bytes of values (expected {count} values of {size} bytes for its shape)"
        ));
    }
    Ok((cursor.into_inner(), start))
}

/// Fortran-order data (first index fastest) rearranged to C order (last index fastest).
fn c_order<T: Copy>(data: Vec<T>, shape: &[usize]) -> Vec<T> {
    if shape.len() < 2 {
        return data;
    }
    let mut out = Vec::with_capacity(data.len());
    let mut index = vec![0usize; shape.len()];
    for _ in 0..data.len() {
        let mut offset = 0;
        let mut stride = 1;
        for (i, &d) in index.iter().zip(shape) {
            offset += i * stride;
            stride *= d;
        }
        out.push(data[offset]);
        for axis in (0..shape.len()).rev() {
            index[axis] += 1;
            if index[axis] < shape[axis] {
                break;
            }
            index[axis] = 0;
        }
    }
    out
}

type Array<T> = std::result::Result<(Vec<usize>, Vec<T>), String>;

fn wrong_type(npy: &Npy<'_>, expected: &str) -> String {
    format!("dtype {} (expected {expected})", npy.dtype().descr())
}

fn read_ints(
    archive: &mut ZipArchive<impl Read + Seek>,
    file: Option<InPlace<'_>>,
    name: &str,
) -> Array<i64> {
    let npy = open_array(archive, file, name)?;
    let shape = dims(&npy);
    let data: Vec<i64> = match type_of(&npy) {
        Some((TypeChar::Int, 1)) => values::<i8>(npy)?.into_iter().map(i64::from).collect(),
        Some((TypeChar::Int, 2)) => values::<i16>(npy)?.into_iter().map(i64::from).collect(),
        Some((TypeChar::Int, 4)) => values::<i32>(npy)?.into_iter().map(i64::from).collect(),
        Some((TypeChar::Int, 8)) => values::<i64>(npy)?,
        Some((TypeChar::Uint, 1)) => values::<u8>(npy)?.into_iter().map(i64::from).collect(),
        Some((TypeChar::Uint, 2)) => values::<u16>(npy)?.into_iter().map(i64::from).collect(),
        Some((TypeChar::Uint, 4)) => values::<u32>(npy)?.into_iter().map(i64::from).collect(),
        Some((TypeChar::Uint, 8)) => values::<u64>(npy)?
            .into_iter()
            .map(|v| i64::try_from(v).unwrap_or(i64::MAX))
            .collect(),
        _ => return Err(wrong_type(&npy, "an integer type, canonically int32")),
    };
    Ok((shape, data))
}

fn read_f64(
    archive: &mut ZipArchive<impl Read + Seek>,
    file: Option<InPlace<'_>>,
    name: &str,
) -> Array<f64> {
    let npy = open_array(archive, file, name)?;
    let shape = dims(&npy);
    let data = match type_of(&npy) {
        Some((TypeChar::Float, 8)) => values::<f64>(npy)?,
        Some((TypeChar::Float, 4)) => values::<f32>(npy)?.into_iter().map(f64::from).collect(),
        _ => return Err(wrong_type(&npy, "float64 (or float32)")),
    };
    Ok((shape, data))
}

fn read_f32(
    archive: &mut ZipArchive<impl Read + Seek>,
    file: Option<InPlace<'_>>,
    name: &str,
) -> Array<f32> {
    let npy = open_array(archive, file, name)?;
    let shape = dims(&npy);
    let data = match type_of(&npy) {
        Some((TypeChar::Float, 4)) => values::<f32>(npy)?,
        Some((TypeChar::Float, 8)) => values::<f64>(npy)?.into_iter().map(|v| v as f32).collect(),
        _ => return Err(wrong_type(&npy, "float32 (or float64)")),
    };
    Ok((shape, data))
}

fn read_u8(
    archive: &mut ZipArchive<impl Read + Seek>,
    file: Option<InPlace<'_>>,
    name: &str,
) -> Array<u8> {
    let npy = open_array(archive, file, name)?;
    let shape = dims(&npy);
    match type_of(&npy) {
        Some((TypeChar::Uint, 1)) => Ok((shape, values::<u8>(npy)?)),
        _ => Err(wrong_type(&npy, "uint8")),
    }
}

/// The one-dimensional uint8 array `name` (the compact layout's `pixels`): its values where they
/// lie in the file's bytes when it is stored in them uncompressed, as talo writes it, instead of
/// copied out as [`read_u8`] copies them; inflated where it is compressed. Its shape is returned
/// for the caller to check: another shape's values are not reordered from Fortran order.
fn read_bytes<'a>(
    archive: &mut ZipArchive<impl Read + Seek>,
    file: InPlace<'a>,
    name: &str,
) -> std::result::Result<(Vec<usize>, Cow<'a, [u8]>), String> {
    let npy = open_array(archive, Some(file), name)?;
    let shape = dims(&npy);
    if type_of(&npy) != Some((TypeChar::Uint, 1)) {
        return Err(wrong_type(&npy, "uint8"));
    }
    let (bytes, start) = value_block(npy, 1)?;
    let values = match bytes {
        Cow::Borrowed(bytes) => Cow::Borrowed(&bytes[start..]),
        Cow::Owned(mut bytes) => Cow::Owned(bytes.split_off(start)),
    };
    Ok((shape, values))
}

fn expect_shape(
    name: &str,
    shape: &[usize],
    expected: &[usize],
) -> std::result::Result<(), String> {
    if shape == expected {
        Ok(())
    } else {
        Err(format!(
            "shape {shape:?} (expected {expected:?}, S = the length of `frame`{})",
            if name == "conf" || name == "rgb" {
                ", H and W those of `points`"
            } else {
                ""
            }
        ))
    }
}

/// The largest frame or camera index: the `.npz` files hold them as int32, the scene schema and
/// every reader bound them to it, so an index means the same everywhere.
pub const MAX_INDEX: u32 = i32::MAX as u32;

fn to_u32(values: &[i64]) -> std::result::Result<Vec<u32>, String> {
    values
        .iter()
        .enumerate()
        .map(|(i, &v)| {
            u32::try_from(v)
                .ok()
                .filter(|&v| v <= MAX_INDEX)
                .ok_or_else(|| {
                    format!("value {v} at image {i} (expected an index from 0 to {MAX_INDEX})")
                })
        })
        .collect()
}

/// Whether `test` holds for every value, tested without branching (so that it vectorises).
fn all_of(values: &[f32], test: impl Fn(&f32) -> bool) -> bool {
    values
        .chunks(4096)
        .all(|chunk| chunk.iter().fold(true, |all, v| all & test(v)))
}

fn pixel(i: usize, height: usize, width: usize) -> String {
    let (s, rest) = (i / (height * width), i % (height * width));
    format!("image {s}, row {}, column {}", rest / width, rest % width)
}

fn check_intrinsics(k: &Mat3) -> std::result::Result<(), String> {
    if k.iter().any(|v| !v.is_finite()) {
        return Err("non-finite intrinsics (expected finite values)".into());
    }
    if !(k[(0, 0)] > 0.0 && k[(1, 1)] > 0.0) {
        return Err(format!(
            "focal lengths fx = {}, fy = {} (expected positive values in network pixels)",
            k[(0, 0)],
            k[(1, 1)]
        ));
    }
    if k[(1, 0)] != 0.0 || k[(2, 0)] != 0.0 || k[(2, 1)] != 0.0 || k[(2, 2)] != 1.0 {
        return Err(format!(
            "not upper triangular with K[2,2] = 1: {:?} (expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]])",
            k.transpose().as_slice()
        ));
    }
    Ok(())
}

fn check_rigid(m: &Mat4) -> std::result::Result<(), String> {
    if m.iter().any(|v| !v.is_finite()) {
        return Err("non-finite pose (expected a finite rigid 4×4 transform)".into());
    }
    let rotation: Mat3 = m.fixed_view::<3, 3>(0, 0).into();
    if !is_rotation(&rotation, ROTATION_TOLERANCE) {
        return Err(format!(
            "rotation block is not a rotation (expected orthonormal with determinant 1 within {ROTATION_TOLERANCE:e}; det = {:.6})",
            rotation.determinant()
        ));
    }
    let last = [m[(3, 0)], m[(3, 1)], m[(3, 2)], m[(3, 3)]];
    if last != [0.0, 0.0, 0.0, 1.0] {
        return Err(format!("last row {last:?} (expected [0, 0, 0, 1])"));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::{Vec3, rotation_from_quat_wxyz};

    fn example(s: usize, height: usize, width: usize) -> WindowPrediction {
        let n = s * height * width;
        WindowPrediction {
            frame: (0..s as u32).map(|i| i / 2).collect(),
            camera: (0..s as u32).map(|i| i % 2).collect(),
            K: (0..s)
                .map(|i| Mat3::new(50.0 + i as f64, 0.0, 16.0, 0.0, 51.0, 12.0, 0.0, 0.0, 1.0))
                .collect(),
            T_window_from_camera: (0..s)
                .map(|i| {
                    Rigid3::new(
                        rotation_from_quat_wxyz([1.0, 0.1 * i as f64, -0.2, 0.3]),
                        Vec3::new(i as f64, -0.5, 2.0),
                    )
                })
                .collect(),
            height,
            width,
            points: (0..3 * n).map(|i| i as f32 * 0.25 - 7.0).collect(),
            conf: (0..n).map(|i| (i % 5) as f32 * 0.5).collect(),
            rgb: Some((0..3 * n).map(|i| (i % 251) as u8).collect()),
        }
    }

    fn encoded(p: &WindowPrediction) -> Vec<u8> {
        let indices = Indices::of(p).unwrap();
        encode(p, &indices, None, Cursor::new(Vec::new()))
            .unwrap()
            .into_inner()
    }

    fn scratch(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("talo-npz-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn a_prediction_round_trips_through_its_file() {
        let dir = scratch("round-trip");
        let path = dir.join(window_file_name(3));
        let mut prediction = example(4, 3, 5);
        write_prediction(&path, &prediction).unwrap();
        let back = read_prediction(&path).unwrap();
        // Poses round-trip through the 4×4 matrix exactly; everything else bit for bit.
        assert_eq!(back, prediction);
        prediction.rgb = None;
        write_prediction(&path, &prediction).unwrap();
        assert_eq!(read_prediction(&path).unwrap().rgb, None);
        // The poses alone: the same images and poses, no pixels.
        let (poses, identity) = read_poses_hashed(&path).unwrap();
        assert_eq!(identity, WindowFile::of(&std::fs::read(&path).unwrap()));
        assert_eq!(read_poses(&path).unwrap(), poses);
        let no_pixels = WindowPrediction {
            height: 0,
            width: 0,
            points: Vec::new(),
            conf: Vec::new(),
            ..prediction
        };
        assert_eq!(poses, no_pixels);
        // With the resolution its `points` header declares.
        assert_eq!(read_layout(&path).unwrap(), (no_pixels, [3, 5]));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_compact_file_reads_back_the_pixels_it_keeps() {
        let dir = scratch("compact");
        let path = dir.join(window_file_name(0));
        let prediction = example(3, 20, 25);
        // Confidences 0, 0.5, 1, 1.5, 2 in turn: 1.5 keeps the pixels at 1.5 and 2.
        write_confident(&path, &prediction, 1.5).unwrap();
        let back = read_prediction(&path).unwrap();
        for (i, (&c, &read)) in prediction.conf.iter().zip(&back.conf).enumerate() {
            let kept = c >= 1.5;
            let expected = match (kept, c > 0.0) {
                (true, _) => c,
                (false, true) => crate::window::DROPPED_CONFIDENCE,
                (false, false) => 0.0,
            };
            assert_eq!(read, expected, "pixel {i}");
            let point = |p: &WindowPrediction| p.points[3 * i..3 * i + 3].to_vec();
            let colour = |p: &WindowPrediction| p.rgb.as_ref().unwrap()[3 * i..3 * i + 3].to_vec();
            if kept {
                assert_eq!(
                    (point(&back), colour(&back)),
                    (point(&prediction), colour(&prediction))
                );
            } else {
                assert_eq!((point(&back), colour(&back)), (vec![0.0; 3], vec![0; 3]));
            }
        }
        let images = |p: &WindowPrediction| {
            (
                p.frame.clone(),
                p.camera.clone(),
                p.K.clone(),
                p.T_window_from_camera.clone(),
            )
        };
        assert_eq!(images(&back), images(&prediction));
        assert_eq!(read_layout(&path).unwrap().1, [20, 25]);
        // The same file with its arrays deflated (as `np.savez_compressed` would write them):
        // its `pixels` read from the inflated bytes instead of in place, to the same prediction.
        let bytes = std::fs::read(&path).unwrap();
        let mut zip = ZipWriter::new(Cursor::new(Vec::new()));
        let options = FileOptions::default().compression_method(CompressionMethod::Deflated);
        for name in ["frame", "camera", "K", "T_window_from_camera", "pixels"] {
            let (member, data) = member_of(&bytes, name);
            zip.start_file(member, options).unwrap();
            zip.write_all(&data).unwrap();
        }
        let deflated = dir.join(window_file_name(2));
        std::fs::write(&deflated, zip.finish().unwrap().into_inner()).unwrap();
        assert_eq!(read_prediction(&deflated).unwrap(), back);
        let full = dir.join(window_file_name(1));
        write_prediction(&full, &prediction).unwrap();
        let size = |path: &Path| std::fs::metadata(path).unwrap().len();
        assert!(
            size(&path) < size(&full) / 2,
            "{} against {} bytes",
            size(&path),
            size(&full)
        );
        // A damaged `pixels` array is refused by its CRC-32, and where the file is known (its
        // CRC-32s not checked) by zstd's checksum.
        let mut bytes = std::fs::read(&path).unwrap();
        let frame = bytes
            .windows(4)
            .position(|b| b == [0x28, 0xb5, 0x2f, 0xfd])
            .unwrap();
        bytes[frame + 40] ^= 0x40;
        std::fs::write(&path, &bytes).unwrap();
        let error = read_prediction(&path).unwrap_err().to_string();
        assert!(
            error.contains("array `pixels`") && error.contains("CRC-32"),
            "{error}"
        );
        let known = WindowFile::of(&bytes);
        let error = read_window_file(&path, Some(&known))
            .unwrap_err()
            .to_string();
        assert!(
            error.contains("w00000.npz") && error.contains("array `pixels`"),
            "{error}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn the_alignment_reads_a_compact_file_as_the_kept_pixels_of_the_whole_one() {
        let dir = scratch("sparse");
        let prediction = example(3, 20, 25);
        let sparse = |path: &Path, known| {
            let file = File::open(path).unwrap();
            read_sparse_window(path, file, known, None).map_err(|e| e.to_string())
        };
        // Images 0 and 2 alone, in a file of either layout: those images of the whole read.
        let wanted = |_, camera: u32| camera == 0;
        let picked_of = |path: &Path, all: &SparseWindow| {
            let file = File::open(path).unwrap();
            let (some, _) = read_sparse_window(path, file, None, Some(&wanted)).unwrap();
            assert_eq!(
                some.prediction.frame,
                [all.prediction.frame[0], all.prediction.frame[2]]
            );
            assert_eq!(
                some.prediction.K,
                [all.prediction.K[0], all.prediction.K[2]]
            );
            let images = &all.pixels.images;
            assert_eq!(some.pixels.images, [images[0].clone(), images[2].clone()]);
            some.dropped
        };
        // Confidences 0, 0.5, 1, 1.5, 2 in turn: 1.5 keeps the pixels at 1.5 and 2, and counts
        // those at 0.5 and 1.
        let compact = dir.join(window_file_name(0));
        write_confident(&compact, &prediction, 1.5).unwrap();
        let (read, identity) = sparse(&compact, None).unwrap();
        assert_eq!(identity, WindowFile::of(&std::fs::read(&compact).unwrap()));
        assert_eq!(read.dropped, prediction.conf.len() / 5 * 2);
        let whole = read_prediction(&compact).unwrap();
        let above_dropped = f32::from_bits(crate::window::DROPPED_CONFIDENCE.to_bits() + 1);
        assert_eq!(read.pixels, SparsePixels::of(&whole, above_dropped));
        assert_eq!(read.pixels, SparsePixels::of(&prediction, 1.5));
        let mut images = whole.clone();
        images.drop_pixels();
        assert_eq!(read.prediction, images);
        for percentile in [0.0, 30.0, 60.0, 75.0, 100.0] {
            assert_eq!(
                read.threshold(percentile).to_bits(),
                crate::window::confidence_threshold(&whole.conf, percentile).to_bits()
            );
        }
        assert_eq!(sparse(&compact, Some(&identity)).unwrap().0, read);
        assert_eq!(picked_of(&compact, &read), read.dropped / 3 * 2);
        // A file of full arrays, stored or deflated, is read whole and then packed.
        let full = dir.join(window_file_name(1));
        write_prediction(&full, &prediction).unwrap();
        let (read, _) = sparse(&full, None).unwrap();
        assert_eq!(read, SparseWindow::of(prediction.clone()));
        assert_eq!(picked_of(&full, &read), 0);
        let bytes = std::fs::read(&full).unwrap();
        let mut zip = ZipWriter::new(Cursor::new(Vec::new()));
        let options = FileOptions::default().compression_method(CompressionMethod::Deflated);
        for name in ARRAYS {
            let (member, data) = member_of(&bytes, name);
            zip.start_file(member, options).unwrap();
            zip.write_all(&data).unwrap();
        }
        std::fs::write(&full, zip.finish().unwrap().into_inner()).unwrap();
        assert_eq!(sparse(&full, None).unwrap().0, read);
        // A kept value no prediction may hold is refused at its pixel (image 1, row 2, column 4),
        // as the whole read refuses it.
        let at = 500 + 2 * 25 + 4;
        let mut bad = prediction.clone();
        bad.conf[at] = f32::INFINITY;
        write_confident(&compact, &bad, 1.5).unwrap();
        let error = sparse(&compact, None).unwrap_err();
        assert!(
            error.contains("w00000.npz")
                && error.contains("array `pixels`")
                && error.contains("confidence inf at image 1, row 2, column 4"),
            "{error}"
        );
        let mut bad = prediction.clone();
        bad.conf[at] = 2.0;
        bad.points[3 * at + 2] = f32::NAN;
        write_confident(&compact, &bad, 1.5).unwrap();
        let error = sparse(&compact, None).unwrap_err();
        assert!(
            error.contains("non-finite point") && error.contains("image 1, row 2, column 4"),
            "{error}"
        );
        assert!(read_prediction(&compact).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_damaged_array_is_refused_by_its_checksum() {
        let prediction = example(2, 3, 5);
        let mut bytes = encoded(&prediction);
        let path = Path::new("w00000.npz");
        assert_eq!(decode_prediction(path, &bytes).unwrap(), prediction);
        // Points are 0.25 apart from -7: the value 0.5 (the 31st) exists in the file once.
        let value = 0.5f32.to_le_bytes();
        let at = bytes.windows(4).position(|w| w == value).unwrap();
        bytes[at + 3] ^= 0x01;
        let error = decode_prediction(path, &bytes).unwrap_err().to_string();
        assert!(
            error.contains("array `points`") && error.contains("CRC-32"),
            "{error}"
        );
        // Bytes known by their hash are not checked again: the changed value is read as it is.
        let known = decode_known_prediction(path, &bytes).unwrap();
        assert_ne!(known.points, prediction.points);
        assert_eq!(known.conf, prediction.conf);
        // Read from the file in one pass: the same, the hash as of the whole file.
        let dir = scratch("damaged");
        let file = dir.join("w00000.npz");
        std::fs::write(&file, &bytes).unwrap();
        let error = read_window_file(&file, None).unwrap_err().to_string();
        assert!(
            error.contains("array `points`") && error.contains("CRC-32"),
            "{error}"
        );
        let damaged = WindowFile::of(&bytes);
        let (read, identity) = read_window_file(&file, Some(&damaged)).unwrap();
        assert_eq!((read, identity), (known, damaged));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_window_file_read_in_one_pass_is_what_decoding_it_whole_gives() {
        let dir = scratch("one-pass");
        let path = dir.join(window_file_name(0));
        let mut prediction = example(3, 4, 7);
        for rgb in [true, false] {
            if !rgb {
                prediction.rgb = None;
            }
            write_prediction(&path, &prediction).unwrap();
            let bytes = std::fs::read(&path).unwrap();
            let whole = (
                decode_prediction(&path, &bytes).unwrap(),
                WindowFile::of(&bytes),
            );
            assert_eq!(read_window_file(&path, None).unwrap(), whole);
            assert_eq!(read_window_file(&path, Some(&whole.1)).unwrap(), whole);
            assert_eq!(whole.0, prediction);
        }
        // An array stored otherwise (float64 confidences here) is decoded from the whole file.
        let mut zip = ZipWriter::new(Cursor::new(Vec::new()));
        let options = FileOptions::default().compression_method(CompressionMethod::Stored);
        for name in ["frame", "camera", "K", "T_window_from_camera", "points"] {
            let (member, data) = member_of(&encoded(&prediction), name);
            zip.start_file(member, options).unwrap();
            zip.write_all(&data).unwrap();
        }
        let conf: Vec<f64> = prediction.conf.iter().map(|&c| c as f64).collect();
        add_array(&mut zip, "conf", &[3, 4, 7], &conf).unwrap();
        let bytes = zip.finish().unwrap().into_inner();
        std::fs::write(&path, &bytes).unwrap();
        assert!(locate_values(Cursor::new(bytes.as_slice()), bytes.len() as u64).is_none());
        let (read, identity) = read_window_file(&path, None).unwrap();
        assert_eq!((read, identity), (prediction, WindowFile::of(&bytes)));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn the_images_picked_are_read_alone_and_are_those_of_the_whole_prediction() {
        let path = Path::new("w00000.npz");
        let prediction = example(6, 4, 7);
        let bytes = encoded(&prediction);
        let file = WindowFile::of(&bytes);
        // Frames 0, 0, 1, 1, 2, 2 of cameras 0, 1, 0, 1, 0, 1: images 0, 1 and 5 picked.
        let wanted = |frame: u32, camera: u32| frame == 0 || (frame, camera) == (2, 1);
        let per_image = 4 * 7;
        let of = |values: &[f32], per_pixel: usize| -> Vec<f32> {
            let n = per_image * per_pixel;
            [0, 1, 5]
                .iter()
                .flat_map(|&s| values[s * n..(s + 1) * n].to_vec())
                .collect()
        };
        let rgb = prediction.rgb.as_ref().unwrap();
        let n = 3 * per_image;
        let expected = WindowPrediction {
            frame: vec![0, 0, 2],
            camera: vec![0, 1, 1],
            K: [0, 1, 5].map(|s| prediction.K[s]).to_vec(),
            T_window_from_camera: [0, 1, 5]
                .map(|s| prediction.T_window_from_camera[s])
                .to_vec(),
            points: of(&prediction.points, 3),
            conf: of(&prediction.conf, 1),
            rgb: Some(
                [0, 1, 5]
                    .iter()
                    .flat_map(|&s| rgb[s * n..(s + 1) * n].to_vec())
                    .collect(),
            ),
            ..prediction.clone()
        };
        let wanted: Wanted<'_> = Some(&wanted);
        assert_eq!(picked(prediction.clone(), wanted), expected);
        for known in [Some(&file), None] {
            let read = read_window_images(path, Cursor::new(&bytes), known, wanted).unwrap();
            assert_eq!(read, (expected.clone(), file.clone()));
        }
        // A value of image 3, which is not picked, damaged: still refused by its array's CRC-32
        // unless the file is known by its own hash (then read as it is).
        let value = (3.0 * n as f32 + 5.0) * 0.25 - 7.0;
        let at: Vec<usize> = (0..bytes.len() - 3)
            .filter(|&i| bytes[i..i + 4] == value.to_le_bytes())
            .collect();
        assert_eq!(at.len(), 1, "the value {value} is in the file once");
        let mut damaged = bytes.clone();
        damaged[at[0] + 3] ^= 0x01;
        for known in [Some(&file), None] {
            let error = read_window_images(path, Cursor::new(&damaged), known, wanted)
                .unwrap_err()
                .to_string();
            assert!(
                error.contains("array `points`") && error.contains("CRC-32"),
                "{error}"
            );
        }
        let itself = WindowFile::of(&damaged);
        let read = read_window_images(path, Cursor::new(&damaged), Some(&itself), wanted);
        assert_eq!(read.unwrap(), (expected, itself));

        // A compact file keeping every positive confidence: the same images picked, decoded alone.
        let dir = scratch("picked-compact");
        let compact = dir.join("w00000.npz");
        write_confident(&compact, &prediction, f32::MIN_POSITIVE).unwrap();
        let bytes = std::fs::read(&compact).unwrap();
        let whole = read_prediction(&compact).unwrap();
        let zero_where_not_positive = |p: &WindowPrediction| {
            let mut points = p.points.clone();
            for (i, &c) in p.conf.iter().enumerate() {
                if c == 0.0 {
                    points[3 * i..3 * i + 3].fill(0.0);
                }
            }
            points
        };
        assert_eq!(whole.points, zero_where_not_positive(&prediction));
        let file = WindowFile::of(&bytes);
        for known in [Some(&file), None] {
            let read = read_window_images(path, Cursor::new(&bytes), known, wanted).unwrap();
            assert_eq!(read, (picked(whole.clone(), wanted), file.clone()));
            assert_eq!(read.0.frame, [0, 0, 2]);
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// The name and `.npy` bytes of array `name` in the window file `bytes`.
    fn member_of(bytes: &[u8], name: &str) -> (String, Vec<u8>) {
        let mut archive = ZipArchive::new(Cursor::new(bytes)).unwrap();
        let member = npyz::npz::file_name_from_array_name(name);
        let mut data = Vec::new();
        archive
            .by_name(&member)
            .unwrap()
            .read_to_end(&mut data)
            .unwrap();
        (member, data)
    }

    #[test]
    fn bad_values_are_refused_at_their_pixel_and_unused_non_finite_points_zeroed() {
        let path = Path::new("w00000.npz");
        let decode = |prediction: &WindowPrediction| {
            decode_prediction(path, &encoded(prediction)).map_err(|e| e.to_string())
        };
        // Image 1, row 2, column 4 of 2 images of 3×5 pixels.
        let at = 15 + 2 * 5 + 4;
        for bad in [-0.5, f32::NAN, f32::INFINITY] {
            let mut prediction = example(2, 3, 5);
            prediction.conf[at] = bad;
            let error = decode(&prediction).unwrap_err();
            assert!(
                error.contains("array `conf`") && error.contains("image 1, row 2, column 4"),
                "{bad}: {error}"
            );
        }
        let mut prediction = example(2, 3, 5);
        prediction.points[3 * at + 1] = f32::NEG_INFINITY;
        let error = decode(&prediction).unwrap_err();
        assert!(
            error.contains("array `points`") && error.contains("image 1, row 2, column 4"),
            "{error}"
        );
        prediction.conf[at] = 0.0;
        let decoded = decode(&prediction).unwrap();
        assert_eq!(decoded.points[3 * at..3 * at + 3], [0.0; 3]);
        prediction.points[3 * at..3 * at + 3].fill(0.0);
        assert_eq!(decoded, prediction, "every other value as written");
    }

    #[test]
    fn inconsistent_sizes_are_not_written() {
        let dir = scratch("sizes");
        let mut prediction = example(2, 3, 5);
        prediction.conf.pop();
        let error = write_prediction(&dir.join("w.npz"), &prediction).unwrap_err();
        assert_eq!(error.exit_code(), 1);
        assert!(!dir.join("w.npz").exists());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn fortran_order_is_rearranged() {
        // A 2×3 array [[0, 1, 2], [3, 4, 5]] stored column by column.
        assert_eq!(
            c_order(vec![0, 3, 1, 4, 2, 5], &[2, 3]),
            vec![0, 1, 2, 3, 4, 5]
        );
        let data: Vec<u32> = (0..24).collect();
        let f: Vec<u32> = (0..24)
            .map(|i| {
                let (a, b, c) = (i % 2, (i / 2) % 3, i / 6);
                (a * 12 + b * 4 + c) as u32
            })
            .collect();
        assert_eq!(c_order(f, &[2, 3, 4]), data);
    }

    #[test]
    fn intrinsics_and_poses_are_checked() {
        assert!(
            check_intrinsics(&Mat3::new(10.0, 0.0, 1.0, 0.0, 10.0, 1.0, 0.0, 0.0, 1.0)).is_ok()
        );
        assert!(
            check_intrinsics(&Mat3::new(-10.0, 0.0, 1.0, 0.0, 10.0, 1.0, 0.0, 0.0, 1.0)).is_err()
        );
        assert!(
            check_intrinsics(&Mat3::new(10.0, 0.0, 1.0, 0.0, 10.0, 1.0, 0.0, 0.0, 2.0)).is_err()
        );
        let mut m = Mat4::identity();
        assert!(check_rigid(&m).is_ok());
        m[(0, 0)] = 1.1;
        assert!(check_rigid(&m).unwrap_err().contains("rotation"));
        m[(0, 0)] = f64::NAN;
        assert!(check_rigid(&m).unwrap_err().contains("non-finite"));
    }
}
