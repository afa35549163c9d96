//! Trajectory outputs: TUM (through `run::tum`, the one TUM writer) and KITTI odometry poses
//! (`r11 r12 r13 tx r21 … tz`, the 3×4 `T_world_from_camera` row by row, one frame per line, no
//! times: KITTI keeps them in a separate `times.txt`, which the TUM output carries instead).

use std::io::Write;

use super::RunData;
use crate::error::{Error, Result};
use crate::run::tum::{TumPose, write_tum_to};

/// The TUM text of scene camera `camera`'s trajectory, with the scene's frame times.
pub fn tum_text(data: &RunData, camera: u32) -> Result<Vec<u8>> {
    let poses = data
        .camera_trajectory(camera)
        .into_iter()
        .map(|(frame, T_world_from_camera)| {
            Ok(TumPose::new(data.timestamp_s(frame)?, T_world_from_camera))
        })
        .collect::<Result<Vec<_>>>()?;
    let mut bytes = Vec::new();
    write_tum_to(&mut bytes, &poses)
        .map_err(|e| Error::Failed(format!("TUM: cannot write: {e}")))?;
    Ok(bytes)
}

/// The KITTI text of scene camera `camera`'s trajectory: 12 numbers per line.
pub fn kitti_text(data: &RunData, camera: u32) -> Result<Vec<u8>> {
    let mut bytes = Vec::new();
    for (_, T_world_from_camera) in data.camera_trajectory(camera) {
        let m = T_world_from_camera.to_matrix();
        let line = (0..3)
            .flat_map(|r| (0..4).map(move |c| (r, c)))
            .map(|(r, c)| format!("{}", m[(r, c)]))
            .collect::<Vec<_>>()
            .join(" ");
        writeln!(bytes, "{line}")
            .map_err(|e| Error::Failed(format!("KITTI: cannot write: {e}")))?;
    }
    Ok(bytes)
}
