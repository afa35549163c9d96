//! LAS 1.4 output with the `las` crate: point format 7 (x y z, GPS time, 16-bit RGB), millimetre
//! precision (scale 0.001 m on every axis, offset the whole metre nearest the cloud's centre), the
//! GPS time of each point the scene time of its frame in seconds, its point source id the scene
//! camera index, and the coordinate system described in a `talo` VLR.

use std::io::{Cursor, Seek, Write};

use las::point::Format;
use las::{Builder, Color, Point, Transform, Vector, Vlr, Writer};

use super::{ExportCloud, RunData};
use crate::error::Result;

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

/// Writes the LAS 1.4 file of `points` of `data`'s run to `out`.
pub fn write_run_las<W: 'static + Write + Seek + Send + Sync>(
    out: W,
    data: &RunData,
    points: &ExportCloud,
    metric_from_gt: bool,
) -> std::result::Result<W, String> {
    let note = coordinate_system_note(data, metric_from_gt);
    write_las(out, points, &|frame| data.timestamp_s(frame), &note)
}

/// The LAS 1.4 bytes of `points` ([`write_las`] to memory).
pub fn las_bytes(
    points: &ExportCloud,
    time_s: &dyn Fn(u32) -> Result<f64>,
    note: &str,
) -> std::result::Result<Vec<u8>, String> {
    write_las(Cursor::new(Vec::new()), points, time_s, note).map(Cursor::into_inner)
}

/// Writes the LAS 1.4 file of `points` to `out`, with GPS times `time_s(frame)` and `note` as the
/// coordinate-system VLR.
pub fn write_las<W: 'static + Write + Seek + Send + Sync>(
    out: W,
    points: &ExportCloud,
    time_s: &dyn Fn(u32) -> Result<f64>,
    note: &str,
) -> std::result::Result<W, String> {
    let positions = &points.cloud.positions;
    let mut min = [f64::INFINITY; 3];
    let mut max = [f64::NEG_INFINITY; 3];
    for p in positions {
        for a in 0..3 {
            min[a] = min[a].min(p[a]);
            max[a] = max[a].max(p[a]);
        }
    }
    let offset = |a: usize| {
        if positions.is_empty() {
            0.0
        } else {
            ((min[a] + max[a]) / 2.0).round()
        }
    };
    let transform = |a: usize| Transform {
        scale: LAS_SCALE_M,
        offset: offset(a),
    };
    for a in 0..3 {
        let reach = (max[a] - offset(a)).abs().max((min[a] - offset(a)).abs());
        if reach / LAS_SCALE_M > i32::MAX as f64 {
            return Err(format!(
                "LAS: the cloud spans {reach} m from its centre on an axis, more than millimetre integers hold"
            ));
        }
    }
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
    let mut writer = Writer::new(out, header).map_err(|e| format!("LAS: {e}"))?;
    let mut times = std::collections::HashMap::new();
    for (i, p) in positions.iter().enumerate() {
        let frame = points.frame[i];
        let time_s = match times.get(&frame) {
            Some(&t) => t,
            None => {
                let t = time_s(frame).map_err(|e| e.to_string())?;
                times.insert(frame, t);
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
        writer
            .write_point(point)
            .map_err(|e| format!("LAS: cannot write point {i}: {e}"))?;
    }
    writer
        .into_inner()
        .map_err(|e| format!("LAS: cannot finish the file: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::Vec3;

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
}
