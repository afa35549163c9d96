//! The `.npz` file of one window prediction (DESIGN.md §3.2, `schemas/predictions.md`): a zip of
//! `.npy` arrays `frame`, `camera`, `K`, `T_window_from_camera`, `points`, `conf` and optionally
//! `rgb`, written with `npyz` (stored, uncompressed, as `numpy.savez` does) and read back with every
//! shape, dtype and value checked, so that predictions made elsewhere can be imported safely.

use std::borrow::Cow;
use std::io::{Cursor, Read, Seek, Write};
use std::path::Path;

use npyz::WriterBuilder as _;
use npyz::zip::write::FileOptions;
use npyz::zip::{CompressionMethod, DateTime, ZipArchive, ZipWriter};
use npyz::{DType, Endianness, NpyFile, Order, TypeChar};

use super::WindowPrediction;
use crate::atomic;
use crate::error::{Error, Result};
use crate::geom::{Mat3, Mat4, Rigid3, is_rotation};

/// Largest deviation of a pose's rotation block from orthonormality (and of its determinant from
/// 1) that reading accepts; f32 round-off of a rotation stays far below it.
pub const ROTATION_TOLERANCE: f64 = 1e-4;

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

/// Writes `prediction` to `path` atomically. A prediction whose arrays disagree in size is a bug
/// of the model that made it (exit 1).
pub fn write_prediction(path: &Path, prediction: &WindowPrediction) -> Result<()> {
    atomic::write_bytes(path, &encode_prediction(path, prediction)?)
}

/// The bytes [`write_prediction`] writes to `path` (named in the errors).
fn encode_prediction(path: &Path, prediction: &WindowPrediction) -> Result<Vec<u8>> {
    prediction
        .check_sizes()
        .map_err(|why| Error::Failed(format!("{}: not written: {why}", path.display())))?;
    encode(prediction).map_err(|e| Error::Failed(format!("{}: cannot encode: {e}", path.display())))
}

/// Reads and validates a window prediction. Every problem is an input error (exit 2) naming the
/// file and the array: a missing array, a wrong dtype or shape, a non-finite or non-rigid pose,
/// non-positive focal lengths, negative or non-finite confidences, non-finite confident points.
/// Points of pixels with confidence 0 are not used by talo; non-finite ones are set to 0.
pub fn read_prediction(path: &Path) -> Result<WindowPrediction> {
    let bytes = std::fs::read(path).map_err(|e| Error::input(path, format!("cannot read: {e}")))?;
    decode_prediction(path, &bytes)
}

/// [`read_prediction`] of the bytes of the file `path` (named in the errors), already read.
pub fn decode_prediction(path: &Path, bytes: &[u8]) -> Result<WindowPrediction> {
    decode(
        path,
        InPlace {
            bytes,
            check_crc: true,
        },
    )
}

/// [`decode_prediction`] of bytes known to be those of a file decoded before, by a hash of the
/// whole file that matched: the arrays' CRC-32s are not computed again (their values are still
/// validated).
pub fn decode_known_prediction(path: &Path, bytes: &[u8]) -> Result<WindowPrediction> {
    decode(
        path,
        InPlace {
            bytes,
            check_crc: false,
        },
    )
}

fn decode(path: &Path, file: InPlace<'_>) -> Result<WindowPrediction> {
    let mut archive = open_archive(path, file.bytes)?;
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

/// The window's images and poses without its pixels: the prediction at no resolution
/// (`height = width = 0`, no points, confidences or colours), checked as [`decode_prediction`]
/// checks them. What the trajectories need, without decoding the pointmaps.
pub fn decode_poses(path: &Path, bytes: &[u8]) -> Result<WindowPrediction> {
    Ok(without_pixels(decode_images(
        path,
        &mut open_archive(path, bytes)?,
    )?))
}

/// [`decode_poses`] of the file `path`, reading only its per-image arrays (a few kilobytes), not
/// the whole file.
pub fn read_poses(path: &Path) -> Result<WindowPrediction> {
    let file =
        std::fs::File::open(path).map_err(|e| Error::input(path, format!("cannot read: {e}")))?;
    let mut archive = ZipArchive::new(std::io::BufReader::new(file))
        .map_err(|e| Error::input(path, format!("not an .npz (zip) file: {e}")))?;
    Ok(without_pixels(decode_images(path, &mut archive)?))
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

fn open_archive<'a>(path: &Path, bytes: &'a [u8]) -> Result<ZipArchive<Cursor<&'a [u8]>>> {
    ZipArchive::new(Cursor::new(bytes))
        .map_err(|e| Error::input(path, format!("not an .npz (zip) file: {e}")))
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
    let s = images.frame.len();
    let (shape, mut points) =
        read_f32(archive, Some(file), "points").map_err(|why| bad("points", why))?;
    let (height, width) = match shape[..] {
        [n, h, w, 3] if n == s && h > 0 && w > 0 => (h, w),
        _ => {
            return Err(bad(
                "points",
                format!("shape {shape:?} (expected [{s}, H, W, 3] with H, W ≥ 1)"),
            ));
        }
    };
    let (shape, conf) = read_f32(archive, Some(file), "conf").map_err(|why| bad("conf", why))?;
    expect_shape("conf", &shape, &[s, height, width]).map_err(|why| bad("conf", why))?;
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

    let rgb = if archive.file_names().any(|n| n == "rgb.npy") {
        let (shape, rgb) = read_u8(archive, Some(file), "rgb").map_err(|why| bad("rgb", why))?;
        expect_shape("rgb", &shape, &[s, height, width, 3]).map_err(|why| bad("rgb", why))?;
        Some(rgb)
    } else {
        None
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

fn encode(p: &WindowPrediction) -> std::io::Result<Vec<u8>> {
    let s = p.len() as u64;
    let (h, w) = (p.height as u64, p.width as u64);
    let mut zip = ZipWriter::new(Cursor::new(Vec::new()));
    let int32 = |name: &str, values: &[u32]| {
        values
            .iter()
            .map(|&v| {
                i32::try_from(v).map_err(|_| {
                    std::io::Error::new(
                        std::io::ErrorKind::InvalidInput,
                        format!("array `{name}` has the value {v} (expected at most {MAX_INDEX}, as int32)"),
                    )
                })
            })
            .collect::<std::io::Result<Vec<i32>>>()
    };
    let frame = int32("frame", &p.frame)?;
    let camera = int32("camera", &p.camera)?;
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
    add_array(&mut zip, "frame", &[s], &frame)?;
    add_array(&mut zip, "camera", &[s], &camera)?;
    add_array(&mut zip, "K", &[s, 3, 3], &k)?;
    add_array(&mut zip, "T_window_from_camera", &[s, 4, 4], &t)?;
    add_array(&mut zip, "points", &[s, h, w, 3], &p.points)?;
    add_array(&mut zip, "conf", &[s, h, w], &p.conf)?;
    if let Some(rgb) = &p.rgb {
        add_array(&mut zip, "rgb", &[s, h, w, 3], rgb)?;
    }
    Ok(zip.finish()?.into_inner())
}

fn add_array<T: Element>(
    zip: &mut ZipWriter<Cursor<Vec<u8>>>,
    name: &str,
    shape: &[u64],
    data: &[T],
) -> std::io::Result<()> {
    // npyz writes the header; the values follow as one little-endian block.
    let mut npy = Vec::with_capacity(128 + std::mem::size_of_val(data));
    let dtype = DType::Plain(T::DTYPE.parse().map_err(std::io::Error::other)?);
    npyz::WriteOptions::new_header_only()
        .dtype(dtype)
        .shape(shape)
        .writer(&mut npy)
        .write_header_only()?;
    for &value in data {
        value.put_le(&mut npy);
    }
    // A fixed entry time (zip's epoch, 1980-01-01), not the clock: the same prediction is the same
    // bytes, so `alignment.json`'s hashes of the cache files do not change when a rerun rewrites
    // a window.
    let options = FileOptions::default()
        .compression_method(CompressionMethod::Stored)
        .last_modified_time(DateTime::default())
        .large_file(npy.len() as u64 >= u32::MAX as u64);
    zip.start_file(npyz::npz::file_name_from_array_name(name), options)?;
    zip.write_all(&npy)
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
                return Err(
                    "cannot read: its CRC-32 does not match its data (a damaged file)".into(),
                );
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

fn dims(npy: &Npy<'_>) -> Vec<usize> {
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
        let count = npy.len() as usize;
        let cursor = npy.into_inner();
        let start = cursor.position() as usize;
        let bytes = &cursor.get_ref()[start..];
        let size = std::mem::size_of::<T>();
        if bytes.len() != count * size {
            return Err(format!(
                "holds {} bytes of values (expected {count} values of {size} bytes for its shape)",
                bytes.len()
            ));
        }
        bytes.chunks_exact(size).map(T::from_le).collect()
    } else {
        npy.into_vec::<T>()
            .map_err(|e| format!("cannot read the values: {e}"))?
    };
    Ok(if fortran { c_order(data, &shape) } else { data })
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
        let poses = decode_poses(&path, &std::fs::read(&path).unwrap()).unwrap();
        assert_eq!(read_poses(&path).unwrap(), poses);
        let no_pixels = WindowPrediction {
            height: 0,
            width: 0,
            points: Vec::new(),
            conf: Vec::new(),
            ..prediction
        };
        assert_eq!(poses, no_pixels);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_damaged_array_is_refused_by_its_checksum() {
        let prediction = example(2, 3, 5);
        let mut bytes = encode(&prediction).unwrap();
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
    }

    #[test]
    fn bad_values_are_refused_at_their_pixel_and_unused_non_finite_points_zeroed() {
        let path = Path::new("w00000.npz");
        let decode = |prediction: &WindowPrediction| {
            decode_prediction(path, &encode(prediction).unwrap()).map_err(|e| e.to_string())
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
