//! The TUM trajectory format, the one place talo reads and writes it: one pose per line,
//! `t tx ty tz qx qy qz qw` separated by spaces, `t` in seconds, the pose `T_world_from_camera`
//! (camera centre and Hamilton quaternion, scalar last). Lines that are empty or start with `#`
//! are skipped. This is what evo, the TUM RGB-D tools and most SLAM systems read and write.

use std::io::Write;
use std::path::Path;

use crate::atomic;
use crate::error::{Error, Result};
use crate::geom::{Rigid3, Vec3, quat_xyzw_from_rotation, rotation_from_quat_xyzw};

/// One pose of a TUM trajectory.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TumPose {
    /// Time of the pose, seconds.
    pub timestamp_s: f64,
    /// The camera's pose in the world (OpenCV axes for talo's cameras).
    pub T_world_from_camera: Rigid3,
    /// The 1-based line the pose was read from; 0 for a pose that was not read from a file.
    pub line: usize,
}

impl TumPose {
    pub fn new(timestamp_s: f64, T_world_from_camera: Rigid3) -> TumPose {
        TumPose {
            timestamp_s,
            T_world_from_camera,
            line: 0,
        }
    }
}

/// Seconds from nanoseconds, the TUM time of a scene timestamp.
pub fn timestamp_s_from_ns(timestamp_ns: i64) -> f64 {
    timestamp_ns as f64 * 1e-9
}

/// Reads a TUM file. Errors name the file and the line and say what was expected.
pub fn read_tum(path: &Path) -> Result<Vec<TumPose>> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| Error::input(path, format!("cannot read the TUM trajectory: {e}")))?;
    parse_tum(&text, path)
}

/// Parses the text of a TUM file; `path` is only named in errors.
pub fn parse_tum(text: &str, path: &Path) -> Result<Vec<TumPose>> {
    let mut poses = Vec::new();
    for (number, raw) in text.lines().enumerate() {
        let line = number + 1;
        let content = raw.trim();
        if content.is_empty() || content.starts_with('#') {
            continue;
        }
        let at = |message: String| Error::input(path, format!("line {line}: {message}"));
        let fields: Vec<&str> = content.split_whitespace().collect();
        if fields.len() != 8 {
            return Err(at(format!(
                "expected 8 numbers `t tx ty tz qx qy qz qw`, found {} fields",
                fields.len()
            )));
        }
        let mut values = [0.0; 8];
        for (value, (field, name)) in values.iter_mut().zip(fields.iter().zip(FIELD_NAMES)) {
            *value = field
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| at(format!("{name} is `{field}`, expected a finite number")))?;
        }
        let [t, tx, ty, tz, qx, qy, qz, qw] = values;
        let norm = (qx * qx + qy * qy + qz * qz + qw * qw).sqrt();
        if !(norm > 1e-9) {
            return Err(at(
                "the quaternion qx qy qz qw is zero, expected a unit quaternion".into(),
            ));
        }
        poses.push(TumPose {
            timestamp_s: t,
            T_world_from_camera: Rigid3::new(
                rotation_from_quat_xyzw([qx, qy, qz, qw]),
                Vec3::new(tx, ty, tz),
            ),
            line,
        });
    }
    Ok(poses)
}

const FIELD_NAMES: [&str; 8] = ["t", "tx", "ty", "tz", "qx", "qy", "qz", "qw"];

/// Writes `poses` as TUM text: a `#` header line, then one line per pose. Times get 9 decimals
/// (nanoseconds); positions and quaternions the shortest decimals that read back exactly.
pub fn write_tum_to(out: &mut dyn Write, poses: &[TumPose]) -> std::io::Result<()> {
    writeln!(
        out,
        "# timestamp_s tx ty tz qx qy qz qw (T_world_from_camera)"
    )?;
    for pose in poses {
        let p = pose.T_world_from_camera.translation;
        let [qx, qy, qz, qw] = quat_xyzw_from_rotation(&pose.T_world_from_camera.rotation);
        writeln!(
            out,
            "{:.9} {} {} {} {} {} {} {}",
            pose.timestamp_s, p.x, p.y, p.z, qx, qy, qz, qw
        )?;
    }
    Ok(())
}

/// Writes a TUM file atomically; `-` writes to stdout instead (the data stream of the command).
pub fn write_tum(path: &Path, poses: &[TumPose]) -> Result<()> {
    if path == Path::new("-") {
        let mut stdout = std::io::stdout().lock();
        return write_tum_to(&mut stdout, poses)
            .and_then(|()| stdout.flush())
            .map_err(|e| Error::input(path, format!("cannot write to stdout: {e}")));
    }
    atomic::write_file(path, |out| write_tum_to(out, poses))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::rotation_from_quat_wxyz;

    fn example() -> Vec<TumPose> {
        (0..5)
            .map(|i| {
                let angle = 0.3 * i as f64;
                TumPose::new(
                    timestamp_s_from_ns(1_500_000_000 + i * 500_000_000),
                    Rigid3::new(
                        rotation_from_quat_wxyz([angle.cos(), 0.1, angle.sin(), -0.2]),
                        Vec3::new(i as f64 * 1.25, -3.0 + 0.1 * i as f64, 1.0 / 3.0),
                    ),
                )
            })
            .collect()
    }

    #[test]
    fn written_trajectories_read_back_exactly() {
        let poses = example();
        let mut text = Vec::new();
        write_tum_to(&mut text, &poses).unwrap();
        let text = String::from_utf8(text).unwrap();
        let back = parse_tum(&text, Path::new("t.tum")).unwrap();
        assert_eq!(back.len(), poses.len());
        for (a, b) in poses.iter().zip(&back) {
            assert!((a.timestamp_s - b.timestamp_s).abs() < 1e-12);
            assert_eq!(
                a.T_world_from_camera.translation,
                b.T_world_from_camera.translation
            );
            let r = a.T_world_from_camera.rotation - b.T_world_from_camera.rotation;
            assert!(r.abs().max() < 1e-15);
        }
        assert_eq!(back[0].line, 2, "the header line comes first");
    }

    #[test]
    fn golden_line_format() {
        let pose = TumPose::new(
            1.5,
            Rigid3::new(
                rotation_from_quat_xyzw([0.0, 0.0, 0.0, 1.0]),
                Vec3::new(1.0, -2.5, 0.125),
            ),
        );
        let mut text = Vec::new();
        write_tum_to(&mut text, &[pose]).unwrap();
        assert_eq!(
            String::from_utf8(text).unwrap(),
            "# timestamp_s tx ty tz qx qy qz qw (T_world_from_camera)\n1.500000000 1 -2.5 0.125 0 0 0 1\n"
        );
    }

    #[test]
    fn comments_blank_lines_and_unnormalised_quaternions_are_accepted() {
        let text = "# comment\n\n  0.0 1 2 3 0 0 0 2\n1.0\t1 2 3 0 0 0.7071 0.7071\n";
        let poses = parse_tum(text, Path::new("a.tum")).unwrap();
        assert_eq!(poses.len(), 2);
        assert_eq!(poses[0].line, 3);
        assert_eq!(
            poses[0].T_world_from_camera.rotation,
            crate::geom::Mat3::identity()
        );
        assert_eq!(poses[1].line, 4);
    }

    #[test]
    fn malformed_lines_name_the_file_and_line() {
        let cases = [
            (
                "0 1 2 3 0 0 0 1\n0.5 1 2 3 0 0 1\n",
                "line 2",
                "found 7 fields",
            ),
            ("0 1 2 x 0 0 0 1\n", "line 1", "tz is `x`"),
            ("# h\n0 1 2 3 0 0 0 0\n", "line 2", "quaternion"),
            ("0 1 2 3 0 0 0 nan\n", "line 1", "qw is `nan`"),
        ];
        for (text, line, what) in cases {
            let error = parse_tum(text, Path::new("dir/est.tum")).unwrap_err();
            let message = error.to_string();
            assert_eq!(error.exit_code(), 2);
            assert!(message.starts_with("dir/est.tum: "), "{message}");
            assert!(
                message.contains(line) && message.contains(what),
                "{message}"
            );
        }
    }

    #[test]
    fn nanosecond_timestamps_survive_the_text_form() {
        let poses = [TumPose::new(
            timestamp_s_from_ns(123_456_789_123),
            Rigid3::identity(),
        )];
        let mut text = Vec::new();
        write_tum_to(&mut text, &poses).unwrap();
        let back = parse_tum(std::str::from_utf8(&text).unwrap(), Path::new("x")).unwrap();
        assert_eq!((back[0].timestamp_s * 1e9).round() as i64, 123_456_789_123);
    }
}
