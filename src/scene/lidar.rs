//! LiDAR sweep files: `num_points` records of little-endian f32 fields, no header (the manifest's
//! `LidarSample` says what the fields are).

use std::path::Path;

use crate::atomic;
use crate::error::{Error, Result};

/// Writes records of `fields` f32 values each.
pub fn write_lidar(path: &Path, records: &[f32]) -> Result<()> {
    let bytes: Vec<u8> = records.iter().flat_map(|v| v.to_le_bytes()).collect();
    atomic::write_bytes(path, &bytes)
}

/// Reads a sweep of `fields` f32 values per record, checking the file holds whole records.
pub fn read_lidar(path: &Path, fields: usize) -> Result<Vec<f32>> {
    let bytes = std::fs::read(path)
        .map_err(|e| Error::input(path, format!("cannot read the LiDAR sweep: {e}")))?;
    let record = 4 * fields;
    if fields == 0 || bytes.len() % record != 0 {
        return Err(Error::input(
            path,
            format!(
                "{} bytes is not a whole number of {fields}-field f32 records",
                bytes.len()
            ),
        ));
    }
    Ok(bytes
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect())
}
