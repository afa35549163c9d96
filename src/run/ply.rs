//! The point-cloud PLY format, the one place talo reads and writes it. talo writes binary
//! little-endian PLY with one `vertex` element: `x y z` float (f32), then `red green blue` uchar
//! and `confidence` float where the cloud has them (the run folder's `map.ply`, DESIGN.md §3.3).
//! It reads ascii and binary (either byte order) PLY whose `vertex` element has `x y z` as float or
//! double and optionally `red green blue` uchar and `confidence` float; other properties and
//! elements (faces) are skipped.

use std::io::{BufReader, Seek, SeekFrom, Write};
use std::path::Path;

use ply_rs_bw::parser::{Parser, Reader};
use ply_rs_bw::ply::{
    Addable, DefaultElement, ElementDef, Encoding, Header, PropertyAccess, PropertyDef,
    PropertyType, ScalarType,
};
use ply_rs_bw::writer::Writer;

use crate::atomic;
use crate::error::{Error, Result};
use crate::geom::Vec3;

/// A point cloud with optional per-point colour and confidence.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PointCloud {
    /// Point positions (world coordinates for a run's map); stored as f32 in the files talo writes.
    pub positions: Vec<Vec3>,
    /// Colour of each point, sRGB 0–255, if known.
    pub rgb: Option<Vec<[u8; 3]>>,
    /// Model confidence of each point, if known.
    pub confidence: Option<Vec<f32>>,
}

impl PointCloud {
    /// A cloud of positions only.
    pub fn from_positions(positions: Vec<Vec3>) -> PointCloud {
        PointCloud {
            positions,
            rgb: None,
            confidence: None,
        }
    }

    pub fn len(&self) -> usize {
        self.positions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }
}

/// How [`write_ply_with`] writes a cloud: the encoding and the optional per-point indices
/// (`talo export --ply`).
#[derive(Clone, Copy, Debug, Default)]
pub struct PlyOptions<'a> {
    /// ASCII instead of binary little-endian.
    pub ascii: bool,
    /// A `frame` uint property: the scene frame index of each point.
    pub frame: Option<&'a [u32]>,
    /// A `camera` uint property: the scene camera index of each point.
    pub camera: Option<&'a [u32]>,
}

/// One vertex, as [`PlyStream`] takes it and ply-rs-bw reads and writes it.
#[derive(Clone, Copy, Debug, Default)]
pub struct PlyVertex {
    pub position: [f64; 3],
    pub rgb: [u8; 3],
    pub confidence: f32,
    pub frame: u32,
    pub camera: u32,
}

impl PropertyAccess for PlyVertex {
    fn new() -> Self {
        PlyVertex::default()
    }

    fn set_float(&mut self, name: &str, value: f32) -> ply_rs_bw::ply::PropertyAccessResult {
        self.set_double(name, value as f64)
    }

    fn set_double(&mut self, name: &str, value: f64) -> ply_rs_bw::ply::PropertyAccessResult {
        use ply_rs_bw::ply::PropertyAccessResult::{Ignored, Set};
        match name {
            "x" => self.position[0] = value,
            "y" => self.position[1] = value,
            "z" => self.position[2] = value,
            "confidence" => self.confidence = value as f32,
            _ => return Ignored,
        }
        Set
    }

    fn set_uchar(&mut self, name: &str, value: u8) -> ply_rs_bw::ply::PropertyAccessResult {
        use ply_rs_bw::ply::PropertyAccessResult::{Ignored, Set};
        match name {
            "red" => self.rgb[0] = value,
            "green" => self.rgb[1] = value,
            "blue" => self.rgb[2] = value,
            _ => return Ignored,
        }
        Set
    }

    fn get_float(&self, name: &str) -> Option<f32> {
        match name {
            "x" => Some(self.position[0] as f32),
            "y" => Some(self.position[1] as f32),
            "z" => Some(self.position[2] as f32),
            "confidence" => Some(self.confidence),
            _ => None,
        }
    }

    fn get_uchar(&self, name: &str) -> Option<u8> {
        match name {
            "red" => Some(self.rgb[0]),
            "green" => Some(self.rgb[1]),
            "blue" => Some(self.rgb[2]),
            _ => None,
        }
    }

    fn get_uint(&self, name: &str) -> Option<u32> {
        match name {
            "frame" => Some(self.frame),
            "camera" => Some(self.camera),
            _ => None,
        }
    }
}

fn scalar(name: &str, kind: ScalarType) -> PropertyDef {
    PropertyDef::new(name.to_string(), PropertyType::Scalar(kind))
}

/// Writes `cloud` as binary little-endian PLY to `out`.
pub fn write_ply_to(out: &mut dyn Write, cloud: &PointCloud) -> Result<()> {
    write_ply_with(out, cloud, &PlyOptions::default())
}

/// Writes `cloud` as PLY to `out` as `options` say: binary little-endian or ASCII, with optional
/// `frame` and `camera` uint properties after the others.
pub fn write_ply_with(out: &mut dyn Write, cloud: &PointCloud, options: &PlyOptions) -> Result<()> {
    let n = cloud.len();
    let lengths_agree = cloud.rgb.as_ref().is_none_or(|c| c.len() == n)
        && cloud.confidence.as_ref().is_none_or(|c| c.len() == n)
        && options.frame.is_none_or(|c| c.len() == n)
        && options.camera.is_none_or(|c| c.len() == n);
    if !lengths_agree {
        return Err(Error::Failed(format!(
            "PLY: a cloud of {n} points has colours or confidences for a different number of points"
        )));
    }
    let layout = PlyLayout {
        ascii: options.ascii,
        rgb: cloud.rgb.is_some(),
        confidence: cloud.confidence.is_some(),
        indices: options.frame.is_some() || options.camera.is_some(),
    };
    let mut stream = PlyStream::in_memory(layout);
    stream.extend(ply_vertices(cloud, options.frame, options.camera))?;
    stream.write_to(out)
}

/// The vertices of `cloud`, with the frame and camera index of each point where given (0 where
/// not, and for what the cloud lacks).
pub fn ply_vertices<'a>(
    cloud: &'a PointCloud,
    frame: Option<&'a [u32]>,
    camera: Option<&'a [u32]>,
) -> impl Iterator<Item = PlyVertex> + 'a {
    cloud
        .positions
        .iter()
        .enumerate()
        .map(move |(i, p)| PlyVertex {
            position: [p.x, p.y, p.z],
            rgb: cloud.rgb.as_ref().map_or([0; 3], |c| c[i]),
            confidence: cloud.confidence.as_ref().map_or(0.0, |c| c[i]),
            frame: frame.map_or(0, |c| c[i]),
            camera: camera.map_or(0, |c| c[i]),
        })
}

fn cannot_write(e: std::io::Error) -> Error {
    Error::Failed(format!("PLY: cannot write: {e}"))
}

/// The encoding and the vertex properties of a PLY file talo writes: `x y z` float, then
/// `red green blue` uchar, `confidence` float and `frame camera` uint where present.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PlyLayout {
    /// ASCII instead of binary little-endian.
    pub ascii: bool,
    pub rgb: bool,
    pub confidence: bool,
    /// The `frame` and `camera` uint properties.
    pub indices: bool,
}

impl PlyLayout {
    /// A run's `map.ply`: binary, with colours and confidences.
    pub const MAP: PlyLayout = PlyLayout {
        ascii: false,
        rgb: true,
        confidence: true,
        indices: false,
    };
}

/// The header of a PLY file of `n` vertices in `layout`, and its vertex element.
fn header(n: usize, layout: PlyLayout) -> (Header, ElementDef) {
    let mut vertex = ElementDef::new("vertex".to_string());
    vertex.count = n;
    for axis in ["x", "y", "z"] {
        vertex.properties.add(scalar(axis, ScalarType::Float));
    }
    if layout.rgb {
        for channel in ["red", "green", "blue"] {
            vertex.properties.add(scalar(channel, ScalarType::UChar));
        }
    }
    if layout.confidence {
        vertex
            .properties
            .add(scalar("confidence", ScalarType::Float));
    }
    if layout.indices {
        for name in ["frame", "camera"] {
            vertex.properties.add(scalar(name, ScalarType::UInt));
        }
    }
    let mut header = Header::new();
    header.encoding = if layout.ascii {
        Encoding::Ascii
    } else {
        Encoding::BinaryLittleEndian
    };
    // Padded so that the header's length does not depend on `n`: a stream's file gets its header
    // with the final count in place of the one it started with.
    let digits = n.checked_ilog10().map_or(1, |d| d as usize + 1);
    header.comments.push(format!(
        "written by talo {}{}",
        env!("CARGO_PKG_VERSION"),
        " ".repeat(COUNT_DIGITS - digits)
    ));
    header.elements.add(vertex.clone());
    (header, vertex)
}

/// The most decimal digits of a vertex count (`u64::MAX` has 20).
const COUNT_DIGITS: usize = 20;

/// The bytes of [`header`].
fn header_bytes(n: usize, layout: PlyLayout) -> Result<Vec<u8>> {
    let mut bytes = Vec::new();
    Writer::<PlyVertex>::new()
        .write_header(&mut bytes, &header(n, layout).0)
        .map_err(cannot_write)?;
    Ok(bytes)
}

/// A PLY file written as its points come, so that a map is never held whole: the vertices go to
/// the file's staged temporary, after a header (of a length that does not depend on the count),
/// or, for output bound for a writer, to memory, as they are added. [`PlyStream::stage`] puts the
/// header with the final count in place of the first; [`PlyStream::write_to`] writes the header
/// followed by the vertices. Dropped, it removes its temporary file.
pub struct PlyStream {
    layout: PlyLayout,
    vertices: Vertices,
    count: usize,
    buffer: Vec<u8>,
}

/// Where a [`PlyStream`] keeps its encoded vertices.
enum Vertices {
    /// In a file, after `header` bytes of header.
    File {
        file: VertexFile,
        writer: std::io::BufWriter<std::fs::File>,
        header: u64,
    },
    Memory(Vec<u8>),
}

/// The file of a stream's vertices: the staged temporary of the file the stream becomes, or a
/// temporary file of its own, removed when dropped.
enum VertexFile {
    Staged(atomic::Staged),
    Temporary(atomic::TemporaryFile),
}

impl VertexFile {
    fn path(&self) -> &Path {
        match self {
            VertexFile::Staged(staged) => staged.temporary(),
            VertexFile::Temporary(temporary) => temporary.path(),
        }
    }
}

/// Vertices [`PlyStream::extend`] formats before it writes them: a buffer that stays in the
/// processor's cache (442 KB of binary vertices with colours, confidences and indices).
const VERTICES_AT_A_TIME: usize = 16_384;

impl PlyStream {
    /// A stream that becomes the file `path`: its vertices wait in `path`'s staged temporary.
    pub fn beside(path: &Path, layout: PlyLayout) -> Result<PlyStream> {
        let (staged, writer) = atomic::Staged::create(path)?;
        PlyStream::in_file(VertexFile::Staged(staged), writer, layout)
    }

    /// A stream bound for a writer whose vertices wait in a temporary file in the system's
    /// temporary folder (so that a map bound for a pipe is not held in memory either).
    pub fn in_temporary_file(layout: PlyLayout) -> Result<PlyStream> {
        let (temporary, writer) = atomic::TemporaryFile::create("talo-stdout.ply")?;
        PlyStream::in_file(VertexFile::Temporary(temporary), writer, layout)
    }

    fn in_file(
        file: VertexFile,
        mut writer: std::io::BufWriter<std::fs::File>,
        layout: PlyLayout,
    ) -> Result<PlyStream> {
        let header = header_bytes(0, layout)?;
        writer
            .write_all(&header)
            .map_err(|e| Error::io(file.path(), "cannot write", &e))?;
        Ok(PlyStream::new(
            layout,
            Vertices::File {
                file,
                writer,
                header: header.len() as u64,
            },
        ))
    }

    /// A stream whose vertices wait in memory.
    pub fn in_memory(layout: PlyLayout) -> PlyStream {
        PlyStream::new(layout, Vertices::Memory(Vec::new()))
    }

    fn new(layout: PlyLayout, vertices: Vertices) -> PlyStream {
        PlyStream {
            layout,
            vertices,
            count: 0,
            buffer: Vec::new(),
        }
    }

    /// Appends `points` (the properties the layout lacks are ignored), formatted and written
    /// [`VERTICES_AT_A_TIME`] at a time.
    pub fn extend(&mut self, points: impl Iterator<Item = PlyVertex>) -> Result<()> {
        let layout = self.layout;
        let ascii = layout
            .ascii
            .then(|| (Writer::<PlyVertex>::new(), header(0, layout).1));
        let mut points = points.peekable();
        while points.peek().is_some() {
            self.buffer.clear();
            for point in points.by_ref().take(VERTICES_AT_A_TIME) {
                self.count += 1;
                if let Some((writer, element)) = &ascii {
                    writer
                        .write_ascii_element(&mut self.buffer, &point, element)
                        .map_err(cannot_write)?;
                    continue;
                }
                for x in point.position {
                    self.buffer.extend_from_slice(&(x as f32).to_le_bytes());
                }
                if layout.rgb {
                    self.buffer.extend_from_slice(&point.rgb);
                }
                if layout.confidence {
                    self.buffer
                        .extend_from_slice(&point.confidence.to_le_bytes());
                }
                if layout.indices {
                    self.buffer.extend_from_slice(&point.frame.to_le_bytes());
                    self.buffer.extend_from_slice(&point.camera.to_le_bytes());
                }
            }
            match &mut self.vertices {
                Vertices::File { file, writer, .. } => writer
                    .write_all(&self.buffer)
                    .map_err(|e| Error::io(file.path(), "cannot write", &e))?,
                Vertices::Memory(bytes) => bytes.extend_from_slice(&self.buffer),
            }
        }
        Ok(())
    }

    /// Writes the file to `out`: the header, then the vertices. From their temporary file into a
    /// file's writer, the kernel copies them (`copy_file_range` on Linux) rather than this process.
    pub fn write_to<W: Write + ?Sized>(self, out: &mut W) -> Result<()> {
        out.write_all(&header_bytes(self.count, self.layout)?)
            .map_err(cannot_write)?;
        match self.vertices {
            Vertices::File {
                file,
                mut writer,
                header,
            } => {
                let cannot_read =
                    |e: std::io::Error| Error::input(file.path(), format!("cannot read back: {e}"));
                writer.flush().map_err(cannot_read)?;
                let mut vertices = std::fs::File::open(file.path()).map_err(cannot_read)?;
                vertices
                    .seek(SeekFrom::Start(header))
                    .map_err(cannot_read)?;
                std::io::copy(&mut vertices, out).map_err(cannot_write)?;
            }
            Vertices::Memory(bytes) => out.write_all(&bytes).map_err(cannot_write)?,
        }
        Ok(())
    }

    /// The file [`PlyStream::beside`] was made for, staged: its header with the final count put
    /// in place, flushed and synced, not yet renamed into place. The vertices are not copied.
    pub fn stage(self) -> Result<atomic::Staged> {
        let Vertices::File {
            file: VertexFile::Staged(mut staged),
            mut writer,
            header,
        } = self.vertices
        else {
            return Err(Error::Failed(
                "PLY: only a stream made for a file can be staged".into(),
            ));
        };
        let final_header = header_bytes(self.count, self.layout)?;
        debug_assert_eq!(final_header.len() as u64, header);
        writer
            .seek(SeekFrom::Start(0))
            .and_then(|_| writer.write_all(&final_header))
            .map_err(|e| Error::io(staged.path(), "cannot write", &e))?;
        staged.seal(writer)?;
        Ok(staged)
    }
}

/// Writes `cloud` to `path` atomically as binary little-endian PLY.
pub fn write_ply(path: &Path, cloud: &PointCloud) -> Result<()> {
    let mut bytes = Vec::with_capacity(cloud.len() * 16 + 256);
    write_ply_to(&mut bytes, cloud).map_err(|e| Error::input(path, e))?;
    atomic::write_bytes(path, &bytes)
}

/// Reads the `vertex` element of a PLY file. Errors name the file and say what was expected.
pub fn read_ply(path: &Path) -> Result<PointCloud> {
    read_cloud(path, true)
}

/// Reads the positions of a PLY file's vertices, as [`read_ply`] does, without keeping their
/// colours and confidences (98 of the 438 MB that reading a run's map of 14 million points took).
pub fn read_ply_positions(path: &Path) -> Result<Vec<Vec3>> {
    read_cloud(path, false).map(|cloud| cloud.positions)
}

/// [`read_ply`], keeping the colours and confidences the file has only if `attributes`.
fn read_cloud(path: &Path, attributes: bool) -> Result<PointCloud> {
    let file = std::fs::File::open(path)
        .map_err(|e| Error::input(path, format!("cannot read the PLY file: {e}")))?;
    let file_len = file.metadata().map_or(0, |m| m.len()) as usize;
    let mut reader = Reader::new(BufReader::new(file));
    let not_ply =
        |e: &dyn std::fmt::Display| Error::input(path, format!("not a readable PLY file: {e}"));
    let parser = Parser::<PlyVertex>::new();
    let header = parser.read_header(&mut reader).map_err(|e| not_ply(&e))?;
    let Some(vertex) = header.elements.get("vertex") else {
        return Err(Error::input(path, "the PLY file has no `vertex` element"));
    };
    let kind = |name: &str| match vertex.properties.get(name).map(|p| &p.data_type) {
        Some(PropertyType::Scalar(kind)) => Some(kind.clone()),
        _ => None,
    };
    for axis in ["x", "y", "z"] {
        if !matches!(kind(axis), Some(ScalarType::Float | ScalarType::Double)) {
            return Err(Error::input(
                path,
                format!("the `vertex` element needs a float or double property `{axis}`"),
            ));
        }
    }
    let has_rgb = attributes
        && ["red", "green", "blue"]
            .iter()
            .all(|c| kind(c) == Some(ScalarType::UChar));
    let has_confidence = attributes
        && matches!(
            kind("confidence"),
            Some(ScalarType::Float | ScalarType::Double)
        );

    // Every declared element is read, one record at a time, so that one the file lacks (a
    // declared `element face` without its faces) is refused rather than ignored. The vertices go
    // straight into the cloud's arrays, never held whole as ply-rs-bw's records.
    let mut cloud = PointCloud {
        positions: Vec::new(),
        rgb: has_rgb.then(Vec::new),
        confidence: has_confidence.then(Vec::new),
    };
    let skip = Parser::<DefaultElement>::new();
    for (name, element) in &header.elements {
        let read = if name == "vertex" {
            reserve_vertices(&mut cloud, element.count.min(file_len / 6));
            read_elements(&parser, reader.get_mut(), element, header.encoding, |v| {
                push_vertex(&mut cloud, v);
            })
        } else {
            read_elements(&skip, reader.get_mut(), element, header.encoding, |_| ())
        };
        read.map_err(|e| not_ply(&e))?;
    }
    let ascii = header.encoding == Encoding::Ascii;
    if has_data_left(reader.get_mut(), ascii)
        .map_err(|e| Error::input(path, format!("cannot read the PLY file: {e}")))?
    {
        let declared = header
            .elements
            .iter()
            .map(|(name, e)| format!("{} {name}", e.count))
            .collect::<Vec<_>>()
            .join(", ");
        return Err(Error::input(
            path,
            format!(
                "data after the elements the header declares ({declared}): a header that understates its counts (expected exactly the declared elements)"
            ),
        ));
    }
    if let Some(bad) = cloud
        .positions
        .iter()
        .position(|p| !p.iter().all(|c| c.is_finite()))
    {
        return Err(Error::input(
            path,
            format!("vertex {bad} has a coordinate that is not a finite number"),
        ));
    }
    Ok(cloud)
}

/// Reserves room for `n` more vertices in `cloud`'s arrays: the header's count, capped by what the
/// file's bytes could hold (a vertex takes at least 6 bytes, `0 0 0` and a line end in ASCII, 12
/// in binary), since the count is only the file's claim.
fn reserve_vertices(cloud: &mut PointCloud, n: usize) {
    cloud.positions.reserve(n);
    if let Some(rgb) = &mut cloud.rgb {
        rgb.reserve(n);
    }
    if let Some(confidence) = &mut cloud.confidence {
        confidence.reserve(n);
    }
}

/// Appends `vertex` to `cloud`: its position, and its colour and confidence where they are kept.
fn push_vertex(cloud: &mut PointCloud, vertex: PlyVertex) {
    cloud.positions.push(Vec3::from(vertex.position));
    if let Some(rgb) = &mut cloud.rgb {
        rgb.push(vertex.rgb);
    }
    if let Some(confidence) = &mut cloud.confidence {
        confidence.push(vertex.confidence);
    }
}

/// Reads the `element` records that `reader` holds next, in `encoding`, one at a time, handing
/// each to `each`. The error names the element and which of its records failed, counted from 0
/// (ply-rs-bw's own line numbers would not count the lines read here).
fn read_elements<E: PropertyAccess>(
    parser: &Parser<E>,
    reader: &mut impl std::io::BufRead,
    element: &ElementDef,
    encoding: Encoding,
    mut each: impl FnMut(E),
) -> std::result::Result<(), String> {
    let (name, count) = (&element.name, element.count);
    let mut line = String::new();
    for i in 0..count {
        let read = match encoding {
            Encoding::BinaryLittleEndian => parser.read_little_endian_element(reader, element),
            Encoding::BinaryBigEndian => parser.read_big_endian_element(reader, element),
            Encoding::Ascii => {
                line.clear();
                match reader.read_line(&mut line) {
                    Ok(0) => return Err(format!("the file ends at {name} {i} of {count}")),
                    Ok(_) => parser.read_ascii_element(&line, element),
                    Err(e) => Err(e.into()),
                }
            }
        };
        each(read.map_err(|e| format!("{name} {i} of {count}: {e}"))?);
    }
    Ok(())
}

/// Whether `reader` holds more than the end of the file: any byte of a binary file, anything but
/// white space after an ASCII one's last line.
fn has_data_left(reader: &mut impl std::io::BufRead, ascii: bool) -> std::io::Result<bool> {
    loop {
        let buffer = reader.fill_buf()?;
        if buffer.is_empty() {
            return Ok(false);
        }
        if !ascii || buffer.iter().any(|b| !b.is_ascii_whitespace()) {
            return Ok(true);
        }
        let n = buffer.len();
        reader.consume(n);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("talo-ply-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn example() -> PointCloud {
        PointCloud {
            positions: (0..50)
                .map(|i| Vec3::new(i as f64 * 0.5, -(i as f64) * 0.25, 1.0 + i as f64 / 8.0))
                .collect(),
            rgb: Some((0..50).map(|i| [i as u8, 255 - i as u8, 7]).collect()),
            confidence: Some((0..50).map(|i| i as f32 / 50.0).collect()),
        }
    }

    #[test]
    fn map_files_round_trip() {
        let dir = scratch("round-trip");
        let path = dir.join("map.ply");
        let cloud = example();
        write_ply(&path, &cloud).unwrap();
        assert_eq!(read_ply(&path).unwrap(), cloud);
        assert!(cloud.rgb.is_some() && cloud.confidence.is_some());
        assert_eq!(read_ply_positions(&path).unwrap(), cloud.positions);
        let plain = PointCloud::from_positions(cloud.positions.clone());
        write_ply(&path, &plain).unwrap();
        assert_eq!(read_ply(&path).unwrap(), plain);
        let _ = std::fs::remove_dir_all(&dir);
    }

    fn vertices() -> Vec<PlyVertex> {
        (0..50)
            .map(|i| PlyVertex {
                position: [i as f64 * 0.5, -(i as f64) * 0.25, 1.0 + i as f64 / 8.0],
                rgb: [i as u8, 255 - i as u8, 7],
                confidence: i as f32 / 50.0,
                frame: i / 7,
                camera: i % 5,
            })
            .collect()
    }

    /// Every layout's binary vertices are those ply-rs-bw's own writer encodes, and a stream
    /// through a temporary file writes the bytes of one in memory, to a writer or staged as a
    /// file, then removes its temporary file.
    #[test]
    fn streamed_vertices_equal_ply_rs_and_leave_no_temporary() {
        let dir = scratch("stream");
        let path = dir.join("cloud.ply");
        for (ascii, rgb, confidence, indices) in [
            (false, true, true, false),
            (false, false, false, false),
            (false, true, true, true),
            (false, false, true, true),
            (true, true, true, true),
        ] {
            let layout = PlyLayout {
                ascii,
                rgb,
                confidence,
                indices,
            };
            let mut memory = PlyStream::in_memory(layout);
            memory.extend(vertices().into_iter()).unwrap();
            let mut expected = Vec::new();
            let (header, element) = header(50, layout);
            let writer = Writer::<PlyVertex>::new();
            writer.write_header(&mut expected, &header).unwrap();
            for v in vertices() {
                if ascii {
                    writer
                        .write_ascii_element(&mut expected, &v, &element)
                        .unwrap();
                } else {
                    writer
                        .write_little_endian_element(&mut expected, &v, &element)
                        .unwrap();
                }
            }
            let mut from_memory = Vec::new();
            memory.write_to(&mut from_memory).unwrap();
            assert!(from_memory == expected, "{layout:?}");

            let mut filed = PlyStream::beside(&path, layout).unwrap();
            for half in vertices().chunks(25) {
                filed.extend(half.iter().copied()).unwrap();
            }
            assert_eq!(
                std::fs::read_dir(&dir).unwrap().count(),
                1,
                "the vertices wait in a file"
            );
            let mut from_file = Vec::new();
            filed.write_to(&mut from_file).unwrap();
            assert!(from_file == expected, "{layout:?}");
            assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 0, "{layout:?}");

            let mut staged = PlyStream::beside(&path, layout).unwrap();
            staged.extend(vertices().into_iter()).unwrap();
            staged.stage().unwrap().commit().unwrap();
            assert!(std::fs::read(&path).unwrap() == expected, "{layout:?}");
            std::fs::remove_file(&path).unwrap();
            assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 0, "{layout:?}");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn golden_header() {
        let mut bytes = Vec::new();
        write_ply_to(&mut bytes, &example()).unwrap();
        let header_end = bytes
            .windows(11)
            .position(|w| w == b"end_header\n")
            .unwrap()
            + 11;
        let header = std::str::from_utf8(&bytes[..header_end]).unwrap();
        // The comment is padded to 20 − 2 digits of the count, so that the header's length does
        // not depend on it.
        let expected = format!(
            "ply\nformat binary_little_endian 1.0\ncomment written by talo {}{}\nelement vertex 50\n\
             property float x\nproperty float y\nproperty float z\nproperty uchar red\n\
             property uchar green\nproperty uchar blue\nproperty float confidence\nend_header\n",
            env!("CARGO_PKG_VERSION"),
            " ".repeat(18)
        );
        assert_eq!(header, expected);
        for n in [0, 9, 10, 14_062_487, usize::MAX] {
            assert_eq!(
                header_bytes(n, PlyLayout::MAP).unwrap().len(),
                header_end,
                "{n} vertices"
            );
        }
        assert_eq!(bytes.len() - header_end, 50 * (3 * 4 + 3 + 4));
        assert_eq!(
            &bytes[header_end + 4..header_end + 8],
            &(-0.0f32).to_le_bytes()
        );
    }

    #[test]
    fn reads_ascii_double_and_skips_other_properties_and_faces() {
        let dir = scratch("ascii");
        let path = dir.join("cloud.ply");
        std::fs::write(
            &path,
            "ply\nformat ascii 1.0\nelement vertex 2\nproperty double x\nproperty double y\n\
             property double z\nproperty float nx\nelement face 1\nproperty list uchar int vertex_indices\n\
             end_header\n1.5 2 3 0\n-4 5e1 0.000001 1\n3 0 1 1\n",
        )
        .unwrap();
        let cloud = read_ply(&path).unwrap();
        assert_eq!(
            cloud.positions,
            vec![Vec3::new(1.5, 2.0, 3.0), Vec3::new(-4.0, 50.0, 1e-6)]
        );
        assert!(cloud.rgb.is_none() && cloud.confidence.is_none());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn reads_big_endian_binary() {
        let dir = scratch("big-endian");
        let path = dir.join("cloud.ply");
        let mut bytes = b"ply\nformat binary_big_endian 1.0\nelement vertex 2\nproperty float x\n\
            property float y\nproperty float z\nproperty uchar red\nproperty uchar green\n\
            property uchar blue\nend_header\n"
            .to_vec();
        for (p, rgb) in [
            ([1.5f32, -2.0, 3.25], [1u8, 2, 3]),
            ([0.0, 1e-3, -7.0], [250, 0, 9]),
        ] {
            p.iter().for_each(|c| bytes.extend(c.to_be_bytes()));
            bytes.extend(rgb);
        }
        std::fs::write(&path, &bytes).unwrap();
        let cloud = read_ply(&path).unwrap();
        assert_eq!(
            cloud.positions,
            vec![
                Vec3::new(1.5, -2.0, 3.25),
                Vec3::new(0.0, f64::from(1e-3f32), -7.0)
            ]
        );
        assert_eq!(cloud.rgb, Some(vec![[1, 2, 3], [250, 0, 9]]));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn bad_files_name_the_file() {
        let dir = scratch("bad");
        let path = dir.join("broken.ply");
        std::fs::write(
            &path,
            "ply\nformat ascii 1.0\nelement vertex 1\nproperty int x\nend_header\n1\n",
        )
        .unwrap();
        let message = read_ply(&path).unwrap_err().to_string();
        assert!(
            message.contains("broken.ply") && message.contains("`x`"),
            "{message}"
        );
        std::fs::write(&path, "not a ply\n").unwrap();
        let error = read_ply(&path).unwrap_err();
        assert_eq!(error.exit_code(), 2);
        assert!(error.to_string().contains("broken.ply"));
        let mut bytes = Vec::new();
        write_ply_to(&mut bytes, &example()).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() - 5]).unwrap();
        let last = example().len() - 1;
        let message = read_ply(&path).unwrap_err().to_string();
        assert!(
            message.contains("broken.ply") && message.contains(&format!("vertex {last} of")),
            "{message}"
        );
        std::fs::write(
            &path,
            "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
             property float z\nend_header\n1 2 3\n4 5 6\n",
        )
        .unwrap();
        let message = read_ply(&path).unwrap_err().to_string();
        assert!(message.contains("ends at vertex 2 of 3"), "{message}");
        std::fs::write(
            &path,
            "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n\
             property float z\nelement face 2\nproperty list uchar int vertex_indices\n\
             end_header\n1 2 3\n3 0 0 0\n3 0 x 0\n",
        )
        .unwrap();
        let message = read_ply_positions(&path).unwrap_err().to_string();
        assert!(message.contains("face 1 of 2"), "{message}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
