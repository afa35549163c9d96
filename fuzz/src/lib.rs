//! What the fuzz targets share: a scratch folder of their own (one per process, reused by every
//! input) for the readers that only take a path, and the fixed parts of a nuScenes data root.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use indicatif::ProgressBar;

/// The tables of `talo ingest nuscenes`, in the order the `nuscenes` target's input holds them.
pub const NUSCENES_TABLES: [&str; 7] = [
    "scene",
    "sample",
    "sample_data",
    "calibrated_sensor",
    "ego_pose",
    "sensor",
    "log",
];

/// The files every fuzzed nuScenes data root holds, for the tables to name.
pub const NUSCENES_IMAGE: &str = "samples/CAM_FRONT/front.jpg";
pub const NUSCENES_SWEEP: &str = "samples/LIDAR_TOP/top.pcd.bin";

/// This process's scratch folder under the system's temp folder, created on first use.
pub fn scratch_dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("talo-fuzz-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("cannot create the fuzz scratch folder");
        dir
    })
}

/// Writes `data` to `name` in the scratch folder (replacing the last input) and returns its path.
pub fn input_file(name: &str, data: &[u8]) -> PathBuf {
    let path = scratch_dir().join(name);
    std::fs::write(&path, data).expect("cannot write the fuzz input");
    path
}

/// A scratch folder `name` holding exactly `files` (name, contents); returns its path.
pub fn input_folder(name: &str, files: &[(&str, &[u8])]) -> PathBuf {
    let dir = output_folder(name);
    std::fs::create_dir_all(&dir).expect("cannot create the fuzz input folder");
    for (file, data) in files {
        std::fs::write(dir.join(file), data).expect("cannot write the fuzz input");
    }
    dir
}

/// The path of a scratch output folder `name`, removed (with what the last input wrote there).
pub fn output_folder(name: &str) -> PathBuf {
    let dir = scratch_dir().join(name);
    if dir.exists() {
        std::fs::remove_dir_all(&dir).expect("cannot clear the fuzz scratch folder");
    }
    dir
}

/// A progress bar that draws nothing.
pub fn progress() -> ProgressBar {
    ProgressBar::hidden()
}

/// A nuScenes data root (version `v1.0-mini`) whose tables are `data` split at NUL bytes, in the
/// order of [`NUSCENES_TABLES`] (a missing table is `[]`), beside a 16×16 JPEG at
/// [`NUSCENES_IMAGE`] and a one-point sweep at [`NUSCENES_SWEEP`].
pub fn nuscenes_dataroot(data: &[u8]) -> PathBuf {
    let root = scratch_dir().join("nuscenes");
    let tables = root.join("v1.0-mini");
    std::fs::create_dir_all(&tables).expect("cannot create the fuzz data root");
    let mut parts = data.split(|&b| b == 0);
    for table in NUSCENES_TABLES {
        let json = parts.next().unwrap_or(b"[]");
        std::fs::write(tables.join(format!("{table}.json")), json)
            .expect("cannot write the fuzz input");
    }
    static FILES: OnceLock<()> = OnceLock::new();
    FILES.get_or_init(|| {
        for (file, bytes) in [(NUSCENES_IMAGE, jpeg()), (NUSCENES_SWEEP, sweep())] {
            let path = root.join(file);
            std::fs::create_dir_all(path.parent().unwrap()).expect("cannot create the data root");
            std::fs::write(path, bytes).expect("cannot write the data root");
        }
    });
    root
}

fn jpeg() -> Vec<u8> {
    let pixels = vec![128u8; 16 * 16 * 3];
    let mut bytes = Vec::new();
    image::codecs::jpeg::JpegEncoder::new(&mut bytes)
        .encode(&pixels, 16, 16, image::ExtendedColorType::Rgb8)
        .expect("cannot encode the fuzz JPEG");
    bytes
}

/// One LIDAR_TOP return (x, y, z, intensity, ring) as `.pcd.bin` float32s.
fn sweep() -> Vec<u8> {
    [5.0f32, 0.0, 0.0, 10.0, 0.0]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect()
}
