//! LAS 1.4 output with the `las` crate: point format 7 (x y z, GPS time, 16-bit RGB), millimetre
//! precision (scale 0.001 m on every axis; an export's offset the whole metre nearest the centre
//! of its trajectory), the GPS time of each point the scene time of its frame in seconds, its
//! point source id the scene camera index, and the coordinate system described in a `talo` VLR.
//! Points are written as they come; the `las` writer completes the header (bounds, counts) last.

use std::collections::HashMap;
use std::io::{Cursor, Seek, Write};

use las::point::Format;
use las::{Builder, Color, Point, Transform, Vector, Vlr, Writer};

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
pub fn run_las<W: 'static + Write + Seek + Send + Sync>(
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

/// A LAS 1.4 file written point by point; the `las` writer completes the header (bounds, counts)
/// when the file is finished.
pub struct LasStream<W: 'static + Write + Seek + Send + Sync> {
    writer: Writer<W>,
    offset: [f64; 3],
    /// GPS time of each frame seen.
    times: HashMap<u32, f64>,
    count: usize,
}

impl<W: 'static + Write + Seek + Send + Sync> LasStream<W> {
    /// Writes the header with millimetre integers about `offset` and `note` as the
    /// coordinate-system VLR.
    pub fn create(out: W, offset: [f64; 3], note: &str) -> std::result::Result<Self, String> {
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
        Ok(LasStream {
            writer: Writer::new(out, header).map_err(|e| format!("LAS: {e}"))?,
            offset,
            times: HashMap::new(),
            count: 0,
        })
    }

    /// Appends `points`, with GPS times `time_s(frame)`. A point farther from the offset than
    /// millimetre integers reach is refused.
    pub fn add(
        &mut self,
        points: &ExportCloud,
        time_s: &dyn Fn(u32) -> Result<f64>,
    ) -> std::result::Result<(), String> {
        for (i, p) in points.cloud.positions.iter().enumerate() {
            let index = self.count;
            self.count += 1;
            let reach = |a: usize| (p[a] - self.offset[a]).abs();
            if let Some(a) = (0..3).find(|&a| {
                let steps = reach(a) / LAS_SCALE_M;
                steps.is_nan() || steps > i32::MAX as f64
            }) {
                return Err(format!(
                    "LAS: point {index} lies {} m from the file's offset {} on axis {a}, more than millimetre integers hold",
                    reach(a),
                    self.offset[a]
                ));
            }
            let frame = points.frame[i];
            let time_s = match self.times.get(&frame) {
                Some(&t) => t,
                None => {
                    let t = time_s(frame).map_err(|e| e.to_string())?;
                    self.times.insert(frame, t);
                    t
                }
            };
            let rgb = points.cloud.rgb.as_ref().map_or([0; 3], |c| c[i]);
            let point = Point {
                x: p.x,
                y: p.y,
                z: p.z,
                gps_time: Some(time_s),
                color: Some(Color::new(
                    rgb[0] as u16 * 257,
                    rgb[1] as u16 * 257,
                    rgb[2] as u16 * 257,
                )),
                point_source_id: points.camera[i].min(u16::MAX as u32) as u16,
                return_number: 1,
                number_of_returns: 1,
                ..Point::default()
            };
            self.writer
                .write_point(point)
                .map_err(|e| format!("LAS: cannot write point {index}: {e}"))?;
        }
        Ok(())
    }

    /// Completes the header and gives the output back.
    pub fn finish(self) -> std::result::Result<W, String> {
        self.writer
            .into_inner()
            .map_err(|e| format!("LAS: cannot finish the file: {e}"))
    }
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
    }

    #[test]
    fn a_point_beyond_millimetre_integers_of_the_offset_is_refused() {
        let mut cloud = ExportCloud::with_capacity(2);
        cloud.push(Vec3::new(1.0, 2.0, 3.0), [0; 3], 1.0, 0, 0);
        cloud.push(Vec3::new(1.0, 3.0e6, 3.0), [0; 3], 1.0, 0, 0);
        let mut las = LasStream::create(Cursor::new(Vec::new()), [0.0; 3], "note").unwrap();
        let message = las.add(&cloud, &|_| Ok(0.0)).unwrap_err();
        assert!(
            message.contains("point 1") && message.contains("axis 1"),
            "{message}"
        );
    }
}
