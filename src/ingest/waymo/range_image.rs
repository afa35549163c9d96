//! Waymo range images to points in the vehicle frame, the maths of the official
//! `range_image_utils` (v1 `frame_utils`, v2 `lidar_utils`):
//!
//! - row `i` of an `H`-row image has the inclination of beam `H − 1 − i` (row 0 is the highest
//!   beam): the calibration's per-beam inclinations, or `min + (j + ½)/H · (max − min)` for uniform
//!   beams;
//! - column `c` of a `W`-column image has the sensor azimuth `((W − c − ½)/W · 2 − 1) · π − yaw`,
//!   `yaw = atan2(E[1][0], E[0][0])` of the extrinsic `E` (LiDAR → vehicle), so that column 0 looks
//!   backwards over the left (+π in the vehicle frame) and the middle column forwards;
//! - a pixel of range `r > 0` is the sensor point `r·(cos inc cos az, cos inc sin az, sin inc)`,
//!   taken to the vehicle frame by `E`;
//! - motion compensation (TOP, first return): the pixel's own pose `[roll, pitch, yaw, x, y, z]`
//!   (vehicle → world at the pixel's firing time, `R = Rz(yaw)·Ry(pitch)·Rx(roll)`) takes the point
//!   to the world, and the inverse frame pose brings it back to the vehicle frame of the frame.

use rayon::prelude::*;

use crate::geom::{Mat3, Rigid3, Vec3};

/// The fields of every LiDAR record talo writes for Waymo: the point in the ego frame (m), the
/// return's intensity and elongation as Waymo gives them, and the `LaserName` value (TOP = 1 …).
pub const LIDAR_FIELDS: [&str; 6] = ["x", "y", "z", "intensity", "elongation", "laser"];

/// A row-major `[height, width, channels]` f32 tensor (a range image, or a per-pixel pose image).
#[derive(Clone, Debug, PartialEq)]
pub struct RangeImage {
    pub height: usize,
    pub width: usize,
    pub channels: usize,
    pub values: Vec<f32>,
}

impl RangeImage {
    /// Checks `dims` (`[H, W, C]`) against the number of values and that there are at least
    /// `min_channels` channels.
    pub fn new(values: Vec<f32>, dims: &[i64], min_channels: usize) -> Result<Self, String> {
        let [height, width, channels] = match dims {
            &[h, w, c] if h >= 0 && w >= 0 && c >= 0 => [h as usize, w as usize, c as usize],
            _ => {
                return Err(format!(
                    "shape {dims:?} (expected three non-negative dimensions [H, W, C])"
                ));
            }
        };
        if channels < min_channels {
            return Err(format!(
                "shape {dims:?} has {channels} channels (expected at least {min_channels})"
            ));
        }
        let expected = height
            .checked_mul(width)
            .and_then(|n| n.checked_mul(channels));
        if expected != Some(values.len()) {
            return Err(format!(
                "{} values for shape {dims:?} (expected H·W·C values)",
                values.len()
            ));
        }
        Ok(Self {
            height,
            width,
            channels,
            values,
        })
    }
}

/// A LiDAR's calibration as the range-image maths needs it.
#[derive(Clone, Debug, PartialEq)]
pub struct LaserCalibration {
    /// `LaserName` value: TOP = 1, FRONT = 2, SIDE_LEFT = 3, SIDE_RIGHT = 4, REAR = 5.
    pub laser: i64,
    /// Per-beam inclinations in radians, lowest beam first, where the sensor's beams are not
    /// uniform; `None` for uniform beams between the min and the max.
    pub beam_inclinations_rad: Option<Vec<f64>>,
    pub beam_inclination_min_rad: f64,
    pub beam_inclination_max_rad: f64,
    /// LiDAR to vehicle.
    pub T_vehicle_from_laser: Rigid3,
}

/// The `LaserName` value of the TOP LiDAR, the only one with per-pixel poses.
pub const TOP_LASER: i64 = 1;

/// The name of a `LaserName` value.
pub fn laser_name(laser: i64) -> String {
    match laser {
        1 => "TOP".into(),
        2 => "FRONT".into(),
        3 => "SIDE_LEFT".into(),
        4 => "SIDE_RIGHT".into(),
        5 => "REAR".into(),
        other => format!("laser {other}"),
    }
}

/// Per-pixel motion compensation of one range image.
pub struct Motion<'a> {
    /// `[H, W, 6]`: roll, pitch, yaw (rad), x, y, z (m) of vehicle → world per pixel.
    pub pixel_pose: &'a RangeImage,
    /// The inverse of the frame's vehicle pose.
    pub T_vehicle_from_world: Rigid3,
}

/// Row inclinations in radians, row 0 first (the highest beam).
pub fn row_inclinations_rad(
    calibration: &LaserCalibration,
    height: usize,
) -> Result<Vec<f64>, String> {
    let mut inclinations = match &calibration.beam_inclinations_rad {
        Some(values) if !values.is_empty() => {
            if values.len() != height {
                return Err(format!(
                    "{} beam inclinations for a range image of {height} rows (expected one per row)",
                    values.len()
                ));
            }
            values.clone()
        }
        _ => {
            let (min, max) = (
                calibration.beam_inclination_min_rad,
                calibration.beam_inclination_max_rad,
            );
            (0..height)
                .map(|j| min + (j as f64 + 0.5) / height as f64 * (max - min))
                .collect()
        }
    };
    inclinations.reverse();
    Ok(inclinations)
}

/// Sensor azimuth of every column in radians.
pub fn column_azimuths_rad(calibration: &LaserCalibration, width: usize) -> Vec<f64> {
    let rotation = &calibration.T_vehicle_from_laser.rotation;
    let yaw = rotation[(1, 0)].atan2(rotation[(0, 0)]);
    (0..width)
        .map(|c| {
            let ratio = (width as f64 - c as f64 - 0.5) / width as f64;
            (ratio * 2.0 - 1.0) * std::f64::consts::PI - yaw
        })
        .collect()
}

/// Appends one record per valid pixel (`range > 0`) of `range` to `records`, fields
/// [`LIDAR_FIELDS`], the point in the vehicle frame (of the frame, when `motion` is given).
pub fn append_points(
    range: &RangeImage,
    calibration: &LaserCalibration,
    motion: Option<&Motion<'_>>,
    records: &mut Vec<f32>,
) -> Result<(), String> {
    if range.channels < 3 {
        return Err(format!(
            "{} channels (expected range, intensity, elongation, …)",
            range.channels
        ));
    }
    if let Some(motion) = motion {
        let pose = motion.pixel_pose;
        if (pose.height, pose.width) != (range.height, range.width) || pose.channels < 6 {
            return Err(format!(
                "pixel pose image is {}×{}×{} (expected {}×{}×6 as the range image)",
                pose.height, pose.width, pose.channels, range.height, range.width
            ));
        }
    }
    let inclinations = row_inclinations_rad(calibration, range.height)?;
    let azimuths: Vec<(f64, f64)> = column_azimuths_rad(calibration, range.width)
        .into_iter()
        .map(f64::sin_cos)
        .collect();
    let E = &calibration.T_vehicle_from_laser;
    let laser = calibration.laser as f32;
    let rows: Vec<Vec<f32>> = (0..range.height)
        .into_par_iter()
        .map(|row| {
            let (sin_inc, cos_inc) = inclinations[row].sin_cos();
            let mut out = Vec::new();
            for (col, &(sin_az, cos_az)) in azimuths.iter().enumerate() {
                let pixel = row * range.width + col;
                let channels = &range.values[pixel * range.channels..][..range.channels];
                let r = channels[0] as f64;
                if r.is_nan() || r <= 0.0 {
                    continue;
                }
                let in_sensor = Vec3::new(r * cos_inc * cos_az, r * cos_inc * sin_az, r * sin_inc);
                let mut point = E.transform_point(&in_sensor);
                if let Some(motion) = motion {
                    let pose = &motion.pixel_pose.values[pixel * motion.pixel_pose.channels..];
                    let [roll, pitch, yaw, x, y, z] = std::array::from_fn(|k| pose[k] as f64);
                    let in_world =
                        rotation_from_roll_pitch_yaw(roll, pitch, yaw) * point + Vec3::new(x, y, z);
                    point = motion.T_vehicle_from_world.transform_point(&in_world);
                }
                out.extend_from_slice(&[
                    point.x as f32,
                    point.y as f32,
                    point.z as f32,
                    channels[1],
                    channels[2],
                    laser,
                ]);
            }
            out
        })
        .collect();
    records.reserve(rows.iter().map(Vec::len).sum());
    for row in rows {
        records.extend_from_slice(&row);
    }
    Ok(())
}

/// `Rz(yaw)·Ry(pitch)·Rx(roll)`: Waymo's 3-2-1 Euler angles of vehicle → world.
pub fn rotation_from_roll_pitch_yaw(roll: f64, pitch: f64, yaw: f64) -> Mat3 {
    let (sr, cr) = roll.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    let (sy, cy) = yaw.sin_cos();
    Mat3::new(
        cy * cp,
        cy * sp * sr - sy * cr,
        cy * sp * cr + sy * sr,
        sy * cp,
        sy * sp * sr + cy * cr,
        sy * sp * cr - cy * sr,
        -sp,
        cp * sr,
        cp * cr,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn calibration(yaw: f64) -> LaserCalibration {
        let rotation = nalgebra::Rotation3::from_euler_angles(0.0, 0.0, yaw).into_inner();
        LaserCalibration {
            laser: TOP_LASER,
            beam_inclinations_rad: None,
            beam_inclination_min_rad: -0.2,
            beam_inclination_max_rad: 0.2,
            T_vehicle_from_laser: Rigid3::new(rotation, Vec3::new(1.0, 0.0, 2.0)),
        }
    }

    #[test]
    fn the_vehicle_azimuth_of_a_column_does_not_depend_on_the_sensor_yaw() {
        // Column c looks along π·(1 − (2c + 1)/W) in the vehicle frame whatever the mounting yaw.
        let (height, width) = (1, 8);
        for yaw in [0.0, 0.3, -2.0] {
            let mut values = vec![0.0f32; height * width * 4];
            values[2 * 4] = 10.0;
            let range = RangeImage::new(values, &[1, 8, 4], 4).unwrap();
            let mut records = Vec::new();
            append_points(&range, &calibration(yaw), None, &mut records).unwrap();
            assert_eq!(records.len(), 6);
            let expected = std::f64::consts::PI * (1.0 - 5.0 / 8.0);
            let azimuth = ((records[1] as f64) - 0.0).atan2(records[0] as f64 - 1.0);
            assert!((azimuth - expected).abs() < 1e-5, "yaw {yaw}: {azimuth}");
        }
    }

    #[test]
    fn rows_run_from_the_highest_beam_down() {
        let calibration = calibration(0.0);
        let inclinations = row_inclinations_rad(&calibration, 4).unwrap();
        assert!((inclinations[0] - 0.15).abs() < 1e-12);
        assert!((inclinations[3] + 0.15).abs() < 1e-12);
        let mut explicit = calibration.clone();
        explicit.beam_inclinations_rad = Some(vec![-0.3, -0.1, 0.0, 0.2]);
        assert_eq!(
            row_inclinations_rad(&explicit, 4).unwrap(),
            vec![0.2, 0.0, -0.1, -0.3]
        );
        assert!(row_inclinations_rad(&explicit, 5).is_err());
    }

    #[test]
    fn roll_pitch_yaw_is_z_then_y_then_x() {
        let (roll, pitch, yaw) = (0.1, -0.2, 0.7);
        let expected = nalgebra::Rotation3::from_axis_angle(&Vec3::z_axis(), yaw)
            * nalgebra::Rotation3::from_axis_angle(&Vec3::y_axis(), pitch)
            * nalgebra::Rotation3::from_axis_angle(&Vec3::x_axis(), roll);
        let got = rotation_from_roll_pitch_yaw(roll, pitch, yaw);
        assert!((got - expected.into_inner()).norm() < 1e-12);
    }
}
