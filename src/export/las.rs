//! LAS 1.4 output with the `las` crate: point format 7 (x y z, GPS time, 16-bit RGB), millimetre
//! precision (scale 0.001 m on every axis; an export's offset the whole metre nearest the centre
//! of its trajectory), the GPS time of each point the scene time of its frame in seconds, its
//! point source id the scene camera index, and the coordinate system described in a `talo` VLR.
//! Points are written as they come, a window's at a time, and the header's bounds and counts
//! completed last.

use std::io::{Cursor, Seek, SeekFrom, Write};

use las::point::Format;
use las::raw::header::LargeFile;
use las::{Builder, Header, Transform, Vector, Vlr};

use super::{ExportCloud, RunData};
use crate::error::Result;
use crate::geom::Vec3;

/// Scale of the stored integer coordinates, metres: millimetres.
pub const LAS_SCALE_M: f64 = 0.001;

/// User id and record id of the VLR that describes the coordinate system.
pub const LAS_VLR_USER_ID: &str = "talo";
pub const LAS_VLR_RECORD_ID: u16 = 1;

/// The text of the coordinate-system VLR.
pub fn coordinate_system_note(data: &RunData, metric_from_gt: bool) -> String {
    let frame = if metric_from_gt {
        "the scene's ground-truth world frame (metres), reached by the Sim(3) that aligns the reference camera's centres to the ground truth"
    } else {
        "the run's world frame: the reference camera (OpenCV axes: x right, y down, z forward) of the first window's first frame; units those of the first window's predictions (metric only if the model is)"
    };
    format!(
        "talo export of scene `{}`: local Cartesian coordinates, no geographic CRS. Frame: {frame}. GPS time: the scene's frame time in seconds. Point source id: scene camera index.",
        data.scene.source.id
    )
}

/// The LAS 1.4 file of `data`'s run, written as its points come ([`LasStream`]), with its offset
/// the whole metre nearest the centre of the reference camera's trajectory: the points are not
/// all known when the header is written.
pub fn run_las<W: Write + Seek>(
    out: W,
    data: &RunData,
    metric_from_gt: bool,
) -> std::result::Result<LasStream<W>, String> {
    let centres: Vec<Vec3> = data
        .camera_trajectory(data.alignment.reference_camera)
        .iter()
        .map(|(_, T)| T.translation)
        .collect();
    let note = coordinate_system_note(data, metric_from_gt);
    LasStream::create(out, nearest_metre_to_centre(&centres), &note)
}

/// The LAS 1.4 bytes of `points`, with the offset the whole metre nearest their centre.
pub fn las_bytes(
    points: &ExportCloud,
    time_s: &dyn Fn(u32) -> Result<f64>,
    note: &str,
) -> std::result::Result<Vec<u8>, String> {
    let offset = nearest_metre_to_centre(&points.cloud.positions);
    let mut las = LasStream::create(Cursor::new(Vec::new()), offset, note)?;
    las.add(points, time_s)?;
    las.finish().map(Cursor::into_inner)
}

/// The whole metre nearest the centre of the bounds of `points` on each axis (0 without points).
fn nearest_metre_to_centre(points: &[Vec3]) -> [f64; 3] {
    let mut min = [f64::INFINITY; 3];
    let mut max = [f64::NEG_INFINITY; 3];
    for p in points {
        for a in 0..3 {
            min[a] = min[a].min(p[a]);
            max[a] = max[a].max(p[a]);
        }
    }
    std::array::from_fn(|a| {
        if points.is_empty() {
            0.0
        } else {
            ((min[a] + max[a]) / 2.0).round()
        }
    })
}

/// A LAS 1.4 file written a batch of points at a time. The `las` crate makes the header; the
/// point records are encoded here, [`CHUNK_POINTS`] at a time on the caller's thread, and
/// written as they are, and the header's counts and bounds (taken from the stored integers) are
/// filled in when the file is finished. The crate's own writer kept these statistics with a
/// hash-map entry per point, a sixth of the export's time; encoding on rayon's pool, beside the
/// next window's warp there, took a fifth more time than on the caller's thread.
pub struct LasStream<W: Write + Seek> {
    out: W,
    /// The header as written first, without points.
    header: Header,
    /// Where the header starts in `out`.
    start: u64,
    offset: [f64; 3],
    /// GPS time of each frame seen, by frame index (NaN for a frame not seen yet).
    times: Vec<f64>,
    count: u64,
    /// The least and greatest stored integer of every axis.
    bounds: IntegerBounds,
    /// The records of a chunk of [`CHUNK_POINTS`], kept from one chunk to the next.
    records: Vec<u8>,
}

/// Bytes of a point record of format 7 (LAS 1.4 R15, tables 16 and 17).
const RECORD_BYTES: usize = 36;

/// Points encoded and written at a time: their records (576 KiB) stay in the processor's cache
/// until the kernel copies them into the file's pages (a window's 25 MB written at once cost 60%
/// more system time, and 50 MB of memory).
const CHUNK_POINTS: usize = 16384;

impl<W: Write + Seek> LasStream<W> {
    /// Writes the header with millimetre integers about `offset` and `note` as the
    /// coordinate-system VLR.
    pub fn create(mut out: W, offset: [f64; 3], note: &str) -> std::result::Result<Self, String> {
        let transform = |a: usize| Transform {
            scale: LAS_SCALE_M,
            offset: offset[a],
        };
        let mut builder = Builder::from((1, 4));
        builder.point_format = Format::new(7).map_err(|e| format!("LAS: {e}"))?;
        builder.transforms = Vector {
            x: transform(0),
            y: transform(1),
            z: transform(2),
        };
        builder.system_identifier = "talo export".into();
        builder.generating_software = format!("talo {}", env!("CARGO_PKG_VERSION"));
        builder.vlrs.push(Vlr {
            user_id: LAS_VLR_USER_ID.into(),
            record_id: LAS_VLR_RECORD_ID,
            description: "coordinate system".into(),
            data: note.as_bytes().to_vec(),
        });
        let header = builder
            .into_header()
            .map_err(|e| format!("LAS: cannot make the header: {e}"))?;
        debug_assert_eq!(header.point_format().len() as usize, RECORD_BYTES);
        let start = out.stream_position().map_err(cannot_write)?;
        header.write_to(&mut out).map_err(|e| format!("LAS: {e}"))?;
        Ok(LasStream {
            out,
            header,
            start,
            offset,
            times: Vec::new(),
            count: 0,
            bounds: IntegerBounds::EMPTY,
            records: Vec::new(),
        })
    }

    /// Appends `points`, with GPS times `time_s(frame)`. A point farther from the offset than
    /// millimetre integers reach is refused.
    pub fn add(
        &mut self,
        points: &ExportCloud,
        time_s: &dyn Fn(u32) -> Result<f64>,
    ) -> std::result::Result<(), String> {
        let mut previous = None;
        for &frame in &points.frame {
            if previous == Some(frame) {
                continue;
            }
            previous = Some(frame);
            let at = frame as usize;
            if self.times.len() <= at {
                self.times.resize(at + 1, f64::NAN);
            }
            if self.times[at].is_nan() {
                self.times[at] = time_s(frame).map_err(|e| e.to_string())?;
            }
        }
        let positions = &points.cloud.positions;
        let (offset, count) = (self.offset, self.count);
        let chunk_bytes = CHUNK_POINTS * RECORD_BYTES;
        if self.records.len() < chunk_bytes {
            self.records.resize(chunk_bytes, 0);
        }
        for first in (0..positions.len()).step_by(CHUNK_POINTS) {
            let n = CHUNK_POINTS.min(positions.len() - first);
            let records = &mut self.records[..n * RECORD_BYTES];
            for (record, i) in records.chunks_exact_mut(RECORD_BYTES).zip(first..) {
                let steps = millimetre_steps(positions[i], offset).map_err(|a| {
                    format!(
                        "LAS: point {} lies {} m from the file's offset {} on axis {a}, more than millimetre integers hold",
                        count + i as u64,
                        (positions[i][a] - offset[a]).abs(),
                        offset[a]
                    )
                })?;
                let rgb = points.cloud.rgb.as_ref().map_or([0; 3], |c| c[i]);
                let camera = points.camera[i].min(u16::MAX as u32) as u16;
                encode(
                    record,
                    steps,
                    self.times[points.frame[i] as usize],
                    rgb,
                    camera,
                );
                self.bounds = self.bounds.with(steps);
            }
            self.out.write_all(records).map_err(|e| {
                format!(
                    "LAS: cannot write points from {}: {e}",
                    count + first as u64
                )
            })?;
        }
        self.count += positions.len() as u64;
        Ok(())
    }

    /// Completes the header and gives the output back.
    pub fn finish(mut self) -> std::result::Result<W, String> {
        let mut raw = self
            .header
            .into_raw()
            .map_err(|e| format!("LAS: cannot finish the header: {e}"))?;
        // Every point a single, first return. The legacy 32-bit counts stay zero, as LAS 1.4
        // R15 requires for point formats 6–10 (the `las` crate's writer fills them in).
        let mut by_return = [0; 15];
        by_return[0] = self.count;
        raw.large_file = Some(LargeFile {
            number_of_point_records: self.count,
            number_of_points_by_return: by_return,
        });
        if self.count > 0 {
            let stored = |a: usize, steps: i32| steps as f64 * LAS_SCALE_M + self.offset[a];
            let (min, max) = (self.bounds.min, self.bounds.max);
            (raw.min_x, raw.min_y, raw.min_z) =
                (stored(0, min[0]), stored(1, min[1]), stored(2, min[2]));
            (raw.max_x, raw.max_y, raw.max_z) =
                (stored(0, max[0]), stored(1, max[1]), stored(2, max[2]));
        }
        self.out
            .seek(SeekFrom::Start(self.start))
            .map_err(cannot_write)?;
        raw.write_to(&mut self.out)
            .map_err(|e| format!("LAS: cannot finish the header: {e}"))?;
        Ok(self.out)
    }
}

fn cannot_write(e: std::io::Error) -> String {
    format!("LAS: cannot write: {e}")
}

/// The least and greatest stored integer coordinate of each axis.
#[derive(Clone, Copy, Debug)]
struct IntegerBounds {
    min: [i32; 3],
    max: [i32; 3],
}

impl IntegerBounds {
    const EMPTY: IntegerBounds = IntegerBounds {
        min: [i32::MAX; 3],
        max: [i32::MIN; 3],
    };

    fn with(self, steps: [i32; 3]) -> IntegerBounds {
        IntegerBounds {
            min: std::array::from_fn(|a| self.min[a].min(steps[a])),
            max: std::array::from_fn(|a| self.max[a].max(steps[a])),
        }
    }
}

/// The millimetre integers of `position` about `offset`, rounded half away from zero as the `las`
/// crate's transform; or the first axis on which the integer is beyond `i32` (or not a number).
fn millimetre_steps(position: Vec3, offset: [f64; 3]) -> std::result::Result<[i32; 3], usize> {
    let mut steps = [0; 3];
    for a in 0..3 {
        let x = (position[a] - offset[a]) / LAS_SCALE_M;
        if !(x.abs() <= i32::MAX as f64) {
            return Err(a);
        }
        steps[a] = round_half_away(x);
    }
    Ok(steps)
}

/// One point record of format 7 into `record`: the coordinates as the millimetre integers
/// `steps`, intensity 0, a single return, no classification or flags, scan angle 0, `camera` as
/// the point source id, the GPS time, and the colour widened to 16 bits (× 257, so that 255 is
/// 65535).
fn encode(record: &mut [u8], steps: [i32; 3], gps_time: f64, rgb: [u8; 3], camera: u16) {
    for a in 0..3 {
        record[4 * a..4 * a + 4].copy_from_slice(&steps[a].to_le_bytes());
    }
    // Bytes 12–13 intensity, then return number 1 of 1 (4 bits each).
    record[14] = 1 | 1 << 4;
    // Bytes 15–19: flags, classification, user data, scan angle.
    record[20..22].copy_from_slice(&camera.to_le_bytes());
    record[22..30].copy_from_slice(&gps_time.to_le_bytes());
    for (k, &c) in rgb.iter().enumerate() {
        record[30 + 2 * k..32 + 2 * k].copy_from_slice(&(c as u16 * 257).to_le_bytes());
    }
}

/// `x.round() as i32` for `|x|` within `i32`'s range, without `round`'s call into libm (a tenth
/// of the encoding's time): the truncation is exact there, and so is the fraction left.
fn round_half_away(x: f64) -> i32 {
    let whole = x as i32;
    let fraction = x - whole as f64;
    whole + (fraction >= 0.5) as i32 - (fraction <= -0.5) as i32
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Pins the public header block of LAS 1.4 (offsets from the ASPRS LAS 1.4 R15 table 3).
    #[test]
    fn golden_header() {
        let mut cloud = ExportCloud::with_capacity(2);
        cloud.push(Vec3::new(10.2, -3.0, 0.25), [255, 0, 10], 1.0, 0, 1);
        cloud.push(Vec3::new(12.0, -1.0, 0.75), [0, 128, 0], 1.0, 1, 0);
        let bytes = las_bytes(&cloud, &|frame| Ok(frame as f64 * 0.5), "note").unwrap();
        let f64_at = |o: usize| f64::from_le_bytes(bytes[o..o + 8].try_into().unwrap());
        let u16_at = |o: usize| u16::from_le_bytes(bytes[o..o + 2].try_into().unwrap());
        assert_eq!(&bytes[0..4], b"LASF");
        assert_eq!((bytes[24], bytes[25]), (1, 4));
        assert_eq!(&bytes[26..37], b"talo export");
        assert!(bytes[37..58].iter().all(|&b| b == 0));
        assert_eq!(
            std::str::from_utf8(&bytes[58..90])
                .unwrap()
                .trim_end_matches('\0'),
            format!("talo {}", env!("CARGO_PKG_VERSION"))
        );
        assert_eq!(u16_at(94), 375, "LAS 1.4 header size");
        assert_eq!(bytes[104] & 0x3f, 7, "point format 7");
        assert_eq!(u16_at(105), 36, "point record length");
        assert_eq!(
            (f64_at(131), f64_at(139), f64_at(147)),
            (0.001, 0.001, 0.001)
        );
        assert_eq!((f64_at(155), f64_at(163), f64_at(171)), (11.0, -2.0, 1.0));
        assert_eq!(
            u64::from_le_bytes(bytes[247..255].try_into().unwrap()),
            2,
            "point count"
        );
        assert_eq!(
            u64::from_le_bytes(bytes[255..263].try_into().unwrap()),
            2,
            "first returns"
        );
        assert!(
            bytes[107..131].iter().all(|&b| b == 0),
            "legacy counts zero for point format 7"
        );
    }

    /// The file is the `las` crate's own writer's, point by point, except two header fields: the
    /// legacy counts, zero as format 7 requires, and the bounds, the least and greatest stored
    /// coordinates (read back by the crate's reader), within a millimetre step of the crate's,
    /// which it takes from the unrounded points.
    #[test]
    fn the_file_is_the_las_crates_own_but_for_legacy_counts_and_exact_bounds() {
        use las::{Color, Point, Reader, Writer};
        let point = |i: usize| {
            let t = i as f64;
            // Some coordinates half a millimetre past the offset, where the rounding is tested.
            let p = Vec3::new(
                3.0005 * (i % 3) as f64,
                -20.0 + 0.37 * t,
                (0.1 * t).sin() * 7.0,
            );
            let rgb = [(i * 7 % 256) as u8, (i * 13 % 256) as u8, 255];
            let camera = if i == 5 { 70_000 } else { (i % 6) as u32 };
            (p, rgb, (i / 40) as u32, camera)
        };
        let time = |frame: u32| Ok(100.0 + frame as f64 * 0.1);
        let offset = [1.0, -2.0, 0.0];
        let mut ours = LasStream::create(Cursor::new(Vec::new()), offset, "note").unwrap();
        let header = ours.header.clone();
        // Two batches, the second smaller than the first, as windows come; the first spans
        // three chunks of records.
        let n = 2 * CHUNK_POINTS + 300;
        for batch in [0..n - 100, n - 100..n] {
            let mut cloud = ExportCloud::with_capacity(batch.len());
            for (p, rgb, frame, camera) in batch.map(point) {
                cloud.push(p, rgb, 1.0, frame, camera);
            }
            ours.add(&cloud, &time).unwrap();
        }
        let ours = ours.finish().unwrap().into_inner();

        let mut writer = Writer::new(Cursor::new(Vec::new()), header).unwrap();
        for (p, rgb, frame, camera) in (0..n).map(point) {
            let wide = |c: u8| c as u16 * 257;
            writer
                .write_point(Point {
                    x: p.x,
                    y: p.y,
                    z: p.z,
                    gps_time: Some(time(frame).unwrap()),
                    color: Some(Color::new(wide(rgb[0]), wide(rgb[1]), wide(rgb[2]))),
                    point_source_id: camera.min(u16::MAX as u32) as u16,
                    return_number: 1,
                    number_of_returns: 1,
                    ..Point::default()
                })
                .unwrap();
        }
        let theirs = writer.into_inner().unwrap().into_inner();

        assert_eq!(ours.len(), theirs.len());
        let records = ours.len() - n * RECORD_BYTES;
        assert_eq!(ours[records..], theirs[records..], "the point records");
        // The legacy point counts (header bytes 107–130) are zero in ours, as point format 7
        // requires, and the count in the crate's.
        let legacy = 107..131;
        assert!(ours[legacy.clone()].iter().all(|&b| b == 0));
        assert_eq!(theirs[107..111], (n as u32).to_le_bytes());
        // Max and min x, y, z: header bytes 179–226.
        let bounds = 179..227;
        assert_eq!(ours[..legacy.start], theirs[..legacy.start]);
        assert_eq!(
            ours[legacy.end..bounds.start],
            theirs[legacy.end..bounds.start]
        );
        assert_eq!(ours[bounds.end..records], theirs[bounds.end..records]);
        for o in bounds.clone().step_by(8) {
            let at = |b: &[u8]| f64::from_le_bytes(b[o..o + 8].try_into().unwrap());
            assert!(
                (at(&ours) - at(&theirs)).abs() <= LAS_SCALE_M * 1.000001,
                "bound at byte {o}"
            );
        }
        let mut reader = Reader::new(Cursor::new(ours)).unwrap();
        let stored = reader.read_all().unwrap();
        let header_bounds = reader.header().bounds();
        let axes: [Vec<f64>; 3] = [
            stored.x().collect(),
            stored.y().collect(),
            stored.z().collect(),
        ];
        for (a, values) in axes.iter().enumerate() {
            assert_eq!(values.len(), n);
            let least = values.iter().copied().fold(f64::INFINITY, f64::min);
            let greatest = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            assert_eq!(
                coordinate_of(&header_bounds.min, a),
                least,
                "min on axis {a}"
            );
            assert_eq!(
                coordinate_of(&header_bounds.max, a),
                greatest,
                "max on axis {a}"
            );
        }
    }

    fn coordinate_of(v: &Vector<f64>, a: usize) -> f64 {
        [v.x, v.y, v.z][a]
    }

    #[test]
    fn rounding_is_half_away_from_zero_as_rounds() {
        let halves = [
            0.5,
            1.5,
            2.5,
            -0.5,
            -1.5,
            0.49999999999999994,
            -0.49999999999999994,
        ];
        let spread = (0..10_000).map(|i| (i as f64 * 0.618_033_988_749).sin() * 1.0e6);
        for x in halves.into_iter().chain(spread) {
            assert_eq!(round_half_away(x), x.round() as i32, "{x}");
        }
        assert_eq!(round_half_away(i32::MAX as f64 - 0.4), i32::MAX);
    }

    /// A file that takes `room` bytes, then refuses to grow: a full disk.
    struct Full {
        written: Cursor<Vec<u8>>,
        room: usize,
    }

    impl Write for Full {
        fn write(&mut self, bytes: &[u8]) -> std::io::Result<usize> {
            let left = self.room.saturating_sub(self.written.get_ref().len());
            if left == 0 {
                return Err(std::io::Error::other("no space left on the device"));
            }
            self.written.write(&bytes[..bytes.len().min(left)])
        }

        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    impl Seek for Full {
        fn seek(&mut self, to: SeekFrom) -> std::io::Result<u64> {
            self.written.seek(to)
        }
    }

    #[test]
    fn a_failed_write_is_an_error_with_its_cause() {
        let cloud = cloud_of(1000, None);
        let full = Full {
            written: Cursor::new(Vec::new()),
            room: 4096,
        };
        let mut las = LasStream::create(full, [0.0; 3], "note").unwrap();
        let message = las.add(&cloud, &|_| Ok(0.0)).unwrap_err();
        assert!(
            message.contains("cannot write points from 0") && message.contains("no space left"),
            "{message}"
        );
    }

    #[test]
    fn a_point_beyond_millimetre_integers_of_the_offset_is_refused() {
        let mut cloud = ExportCloud::with_capacity(2);
        cloud.push(Vec3::new(1.0, 2.0, 3.0), [0; 3], 1.0, 0, 0);
        cloud.push(Vec3::new(1.0, 3.0e6, 3.0), [0; 3], 1.0, 0, 0);
        let mut las = LasStream::create(Cursor::new(Vec::new()), [0.0; 3], "note").unwrap();
        let message = las.add(&cloud, &|_| Ok(0.0)).unwrap_err();
        assert!(
            message.contains("point 1 ") && message.contains("axis 1"),
            "{message}"
        );
        // Counted over the batches and chunks before it; not a number is refused too.
        let mut las = LasStream::create(Cursor::new(Vec::new()), [0.0; 3], "note").unwrap();
        las.add(&cloud_of(3, None), &|_| Ok(0.0)).unwrap();
        let message = las
            .add(&cloud_of(CHUNK_POINTS + 2, Some(f64::NAN)), &|_| Ok(0.0))
            .unwrap_err();
        let expected = format!("point {} ", 3 + CHUNK_POINTS + 1);
        assert!(
            message.contains(&expected) && message.contains("axis 2"),
            "{message}"
        );
    }

    /// `n` points near the origin, the last with `z` `last_z` if given.
    fn cloud_of(n: usize, last_z: Option<f64>) -> ExportCloud {
        let mut cloud = ExportCloud::with_capacity(n);
        for i in 0..n {
            let z = last_z.filter(|_| i + 1 == n).unwrap_or(1.0);
            cloud.push(Vec3::new(i as f64 * 0.01, 0.0, z), [0; 3], 1.0, 0, 0);
        }
        cloud
    }
}
