//! The Waymo v2 reader: one parquet file per component and segment,
//! `DIR/<component>/<segment>.parquet` (the release layout) or `DIR/<component>.parquet`.
//! Column names contain dots and brackets and are single top-level columns, so columns are
//! selected by root index ([`ProjectionMask::roots`]); cells are read through [`Column`], which
//! accepts the type variants of real files. The small components (`vehicle_pose`,
//! `camera_calibration`, `lidar_calibration`) are read whole; the large ones (`camera_image`,
//! `lidar`, `lidar_pose`) are streamed a few rows at a time, with a row filter on their key columns
//! so that only the kept frames and cameras are decoded. Images are written as they arrive;
//! LiDAR points are gathered per frame until all lasers of the frame are in. The TOP laser's
//! per-pixel poses (`lidar_pose`) are read alongside and held only until their frame's TOP
//! range image arrives (the two files share their row order in the release, so few are held).

use std::collections::{HashMap, HashSet};
use std::fs::File;
use std::path::{Path, PathBuf};

use arrow_array::{BooleanArray, RecordBatch};
use indicatif::ProgressBar;
use parquet::arrow::ProjectionMask;
use parquet::arrow::arrow_reader::{
    ArrowPredicateFn, ParquetRecordBatchReader, ParquetRecordBatchReaderBuilder, RowFilter,
};
use parquet::file::metadata::ParquetMetaData;

use super::columns::Column;
use super::range_image::{self, Motion, TOP_LASER};
use super::{
    CameraCalibration, Ingested, LaserCalibration, RangeImage, WaymoCamera, WaymoOptions,
    check_intrinsic, check_jpeg, frame_step, ns_from_micros, ns_from_seconds, rigid_from_row_major,
    scene_camera, write_lidar_sample, write_sample,
};
use crate::error::{Error, Result};
use crate::geom::Rigid3;
use crate::ingest::SceneOutput;
use crate::scene::{CameraSample, Frame, LidarSample};

const SEGMENT: &str = "key.segment_context_name";
const TIMESTAMP: &str = "key.frame_timestamp_micros";
const CAMERA: &str = "key.camera_name";
const LASER: &str = "key.laser_name";

const IMAGE: &str = "[CameraImageComponent].image";
const IMAGE_POSE: &str = "[CameraImageComponent].pose.transform";
const IMAGE_TIMESTAMP: &str = "[CameraImageComponent].pose_timestamp";

const INTRINSIC: [&str; 9] = [
    "[CameraCalibrationComponent].intrinsic.f_u",
    "[CameraCalibrationComponent].intrinsic.f_v",
    "[CameraCalibrationComponent].intrinsic.c_u",
    "[CameraCalibrationComponent].intrinsic.c_v",
    "[CameraCalibrationComponent].intrinsic.k1",
    "[CameraCalibrationComponent].intrinsic.k2",
    "[CameraCalibrationComponent].intrinsic.p1",
    "[CameraCalibrationComponent].intrinsic.p2",
    "[CameraCalibrationComponent].intrinsic.k3",
];
const CAMERA_EXTRINSIC: &str = "[CameraCalibrationComponent].extrinsic.transform";
const CAMERA_WIDTH: &str = "[CameraCalibrationComponent].width";
const CAMERA_HEIGHT: &str = "[CameraCalibrationComponent].height";

const VEHICLE_POSE: &str = "[VehiclePoseComponent].world_from_vehicle.transform";

const LIDAR_VALUES: &str = "[LiDARComponent].range_image_return1.values";
const LIDAR_SHAPE: &str = "[LiDARComponent].range_image_return1.shape";
const LIDAR_EXTRINSIC: &str = "[LiDARCalibrationComponent].extrinsic.transform";
const BEAM_MIN: &str = "[LiDARCalibrationComponent].beam_inclination.min";
const BEAM_MAX: &str = "[LiDARCalibrationComponent].beam_inclination.max";
const BEAM_VALUES: &str = "[LiDARCalibrationComponent].beam_inclination.values";
const POSE_VALUES: &str = "[LiDARPoseComponent].range_image_return1.values";
const POSE_SHAPE: &str = "[LiDARPoseComponent].range_image_return1.shape";

/// Rows per batch of the streamed components: a camera image row is a few hundred kB, a TOP
/// range image row about 2.7 MB (pose rows 4 MB).
const IMAGE_BATCH_ROWS: usize = 4;
const LIDAR_BATCH_ROWS: usize = 1;

/// The component files of one segment.
#[derive(Clone, Debug, PartialEq)]
pub struct Components {
    /// The segment's name, for the manifest.
    pub segment: String,
    /// Rows of other segments are skipped where this is set (a file holding several segments).
    pub segment_filter: Option<String>,
    pub camera_image: PathBuf,
    pub camera_calibration: PathBuf,
    pub vehicle_pose: PathBuf,
    pub lidar: Option<PathBuf>,
    pub lidar_calibration: Option<PathBuf>,
    pub lidar_pose: Option<PathBuf>,
}

/// Finds the component files of `segment` (or of the only segment) under `dir`.
pub fn locate(dir: &Path, segment: Option<&str>) -> Result<Components> {
    let folder_layout = dir.join("camera_image").is_dir();
    let segment_name = match (segment, folder_layout) {
        (Some(segment), _) => Some(segment.to_string()),
        (None, true) => {
            let folder = dir.join("camera_image");
            let mut stems: Vec<String> = std::fs::read_dir(&folder)
                .map_err(|e| Error::input(&folder, format!("cannot read folder: {e}")))?
                .filter_map(|entry| entry.ok())
                .map(|entry| entry.path())
                .filter(|p| p.extension().is_some_and(|e| e == "parquet"))
                .filter_map(|p| p.file_stem().map(|s| s.to_string_lossy().into_owned()))
                .collect();
            stems.sort();
            match stems.len() {
                1 => stems.pop(),
                0 => {
                    return Err(Error::input(
                        &folder,
                        "holds no .parquet file (expected <segment>.parquet)",
                    ));
                }
                _ => {
                    return Err(Error::input(
                        &folder,
                        format!(
                            "holds {} segments (expected --segment NAME, one of: {})",
                            stems.len(),
                            stems.join(", ")
                        ),
                    ));
                }
            }
        }
        (None, false) => None,
    };
    let file = |component: &str| -> Option<PathBuf> {
        let in_folder = segment_name
            .as_ref()
            .map(|s| dir.join(component).join(format!("{s}.parquet")));
        let flat = dir.join(format!("{component}.parquet"));
        in_folder
            .filter(|p| p.is_file())
            .or(flat.is_file().then_some(flat))
    };
    let required = |component: &str| -> Result<PathBuf> {
        file(component).ok_or_else(|| {
            Error::input(
                dir,
                format!(
                    "no {component} component{} (expected {component}/<segment>.parquet or {component}.parquet: a Waymo v2 folder holds camera_image/, camera_calibration/, vehicle_pose/ and optionally lidar/, lidar_calibration/, lidar_pose/)",
                    segment_name
                        .as_ref()
                        .map(|s| format!(" for segment {s}"))
                        .unwrap_or_default()
                ),
            )
        })
    };
    let camera_image = required("camera_image")?;
    let camera_calibration = required("camera_calibration")?;
    let vehicle_pose = required("vehicle_pose")?;
    let (segment, segment_filter) = match (segment, segment_name.clone()) {
        (Some(given), _) => (given.to_string(), Some(given.to_string())),
        (None, Some(stem)) => (stem, None),
        (None, None) => {
            let names = segment_names(&vehicle_pose)?;
            match names.as_slice() {
                [one] => (one.clone(), Some(one.clone())),
                [] => (String::new(), None),
                _ => {
                    return Err(Error::input(
                        &vehicle_pose,
                        format!(
                            "holds {} segments (expected --segment NAME, one of: {})",
                            names.len(),
                            names.join(", ")
                        ),
                    ));
                }
            }
        }
    };
    Ok(Components {
        segment,
        segment_filter,
        camera_image,
        camera_calibration,
        vehicle_pose,
        lidar: file("lidar"),
        lidar_calibration: file("lidar_calibration"),
        lidar_pose: file("lidar_pose"),
    })
}

/// Reads the segment in `dir`, writing images and sweeps into `output`.
pub(crate) fn read(
    dir: &Path,
    output: &SceneOutput,
    options: &WaymoOptions,
    progress: &ProgressBar,
) -> Result<Ingested> {
    let step = frame_step(options.hz)?;
    let components = locate(dir, options.segment.as_deref())?;
    let filter = components.segment_filter.as_deref();
    let mut notes = Vec::new();

    let poses = read_vehicle_poses(&components.vehicle_pose, filter)?;
    if poses.is_empty() {
        return Err(Error::input(
            &components.vehicle_pose,
            format!(
                "no rows of segment {:?} (expected one vehicle pose per frame)",
                components.segment
            ),
        ));
    }
    let kept: Vec<(i64, Rigid3)> = poses.into_iter().step_by(step).collect();
    let index_of: HashMap<i64, u32> = kept
        .iter()
        .enumerate()
        .map(|(i, (micros, _))| (*micros, i as u32))
        .collect();

    let (calibrations, calibration_notes) =
        read_camera_calibrations(&components.camera_calibration, filter)?;
    notes.extend(calibration_notes);
    let mut cameras = Vec::new();
    for &camera in &options.cameras {
        let calibration = calibrations
            .iter()
            .find(|c| c.camera == camera)
            .ok_or_else(|| {
                Error::input(
                    &components.camera_calibration,
                    format!("no calibration of camera {camera} (expected one row per camera)"),
                )
            })?;
        cameras.push(scene_camera(calibration));
    }

    let lidar = if options.lidar {
        match (&components.lidar, &components.lidar_calibration) {
            (Some(lidar), Some(calibration)) => Some((lidar, calibration)),
            (Some(lidar), None) => {
                return Err(Error::input(
                    lidar,
                    "has no lidar_calibration component beside it (expected lidar_calibration/<segment>.parquet)",
                ));
            }
            (None, _) => {
                notes.push("no lidar component: the scene has no LiDAR".into());
                None
            }
        }
    } else {
        None
    };
    let laser_calibrations = match lidar {
        Some((_, calibration)) => read_lidar_calibrations(calibration, filter)?,
        None => Vec::new(),
    };
    progress.set_length((kept.len() * (options.cameras.len() + laser_calibrations.len())) as u64);

    let samples = read_images(&components, &index_of, output, options, progress)?;
    let mut frames_lidar: Vec<Option<LidarSample>> = vec![None; kept.len()];
    let mut motion_compensated = false;
    if let Some((lidar_path, _)) = lidar {
        if components.lidar_pose.is_none() {
            notes.push("no lidar_pose component: TOP points are not motion-compensated".into());
        }
        let mut sweeps = Sweeps {
            path: lidar_path,
            kept: &kept,
            index_of: &index_of,
            calibrations: &laser_calibrations,
            output,
            progress,
            pending: HashMap::new(),
            written: &mut frames_lidar,
        };
        motion_compensated = sweeps.read(components.lidar_pose.as_deref(), filter)?;
    }

    let mut frames = Vec::with_capacity(kept.len());
    for ((index, (micros, T_world_from_vehicle)), (samples, lidar)) in kept
        .iter()
        .enumerate()
        .zip(samples.into_iter().zip(frames_lidar))
    {
        let samples = samples
            .into_iter()
            .zip(&options.cameras)
            .map(|(sample, camera)| {
                sample.ok_or_else(|| {
                    Error::input(
                        &components.camera_image,
                        format!(
                            "no {camera} image of frame {micros} µs (expected one row per frame and camera)"
                        ),
                    )
                })
            })
            .collect::<Result<Vec<_>>>()?;
        frames.push(Frame {
            index: index as u32,
            timestamp_ns: ns_from_micros(*micros)
                .map_err(|e| Error::input(&components.vehicle_pose, e))?,
            T_world_from_ego: T_world_from_vehicle.to_rows(),
            samples,
            lidar,
        });
    }
    Ok(Ingested {
        segment: components.segment,
        format: "v2",
        cameras,
        frames,
        notes,
        lidar_motion_compensated: motion_compensated,
    })
}

/// The vehicle poses of a `vehicle_pose` file in time order: `(frame_timestamp_micros,
/// T_world_from_vehicle)`. Rows of other segments than `segment` (where given) are skipped.
pub fn read_vehicle_poses(path: &Path, segment: Option<&str>) -> Result<Vec<(i64, Rigid3)>> {
    let mut poses = Vec::new();
    for_each_row(
        path,
        &[TIMESTAMP, VEHICLE_POSE],
        &[SEGMENT],
        |batch, row| {
            if !in_segment(batch, row, segment)? {
                return Ok(());
            }
            let micros = Column::get(batch, TIMESTAMP)?.int(row)?;
            let T = rigid_from_row_major(&Column::get(batch, VEHICLE_POSE)?.floats(row)?)
                .map_err(|e| format!("column `{VEHICLE_POSE}` row {row}: {e}"))?;
            poses.push((micros, T));
            Ok(())
        },
    )?;
    poses.sort_by_key(|(micros, _)| *micros);
    if let Some(pair) = poses.windows(2).find(|w| w[0].0 == w[1].0) {
        return Err(Error::input(
            path,
            format!(
                "two rows for frame {} µs (expected one vehicle pose per frame)",
                pair[0].0
            ),
        ));
    }
    Ok(poses)
}

/// The camera calibrations of a `camera_calibration` file, and notes on the columns it lacks:
/// without `c_u`/`c_v` the principal point is taken at the image centre, missing distortion
/// coefficients are taken as 0.
pub fn read_camera_calibrations(
    path: &Path,
    segment: Option<&str>,
) -> Result<(Vec<CameraCalibration>, Vec<String>)> {
    let mut calibrations: Vec<CameraCalibration> = Vec::new();
    let mut optional = vec![SEGMENT];
    optional.extend_from_slice(&INTRINSIC[2..]);
    let mut absent = HashSet::new();
    for_each_row(
        path,
        &[
            CAMERA,
            INTRINSIC[0],
            INTRINSIC[1],
            CAMERA_EXTRINSIC,
            CAMERA_WIDTH,
            CAMERA_HEIGHT,
        ],
        &optional,
        |batch, row| {
            if !in_segment(batch, row, segment)? {
                return Ok(());
            }
            let id = Column::get(batch, CAMERA)?.enum_value(row, camera_id)?;
            let camera = WaymoCamera::from_id(id).ok_or_else(|| {
                format!("column `{CAMERA}` row {row}: camera {id} (expected 1 … 8)")
            })?;
            let size = |name: &str| -> std::result::Result<u32, String> {
                let value = Column::get(batch, name)?.int(row)?;
                u32::try_from(value).ok().filter(|&v| v > 0).ok_or_else(|| {
                    format!("column `{name}` row {row}: {value} (expected a positive image size)")
                })
            };
            let (width, height) = (size(CAMERA_WIDTH)?, size(CAMERA_HEIGHT)?);
            let mut intrinsic = [0.0; 9];
            for (k, name) in INTRINSIC.iter().enumerate() {
                match Column::find(batch, name) {
                    Some(column) => intrinsic[k] = column.float(row)?,
                    None => {
                        absent.insert(k);
                        intrinsic[k] = match k {
                            2 => (width as f64 - 1.0) / 2.0,
                            3 => (height as f64 - 1.0) / 2.0,
                            _ => 0.0,
                        };
                    }
                }
            }
            check_intrinsic(&intrinsic).map_err(|e| {
                format!(
                    "columns `{}` … `{}` row {row}: {e}",
                    INTRINSIC[0], INTRINSIC[8]
                )
            })?;
            let T_vehicle_from_camera =
                rigid_from_row_major(&Column::get(batch, CAMERA_EXTRINSIC)?.floats(row)?)
                    .map_err(|e| format!("column `{CAMERA_EXTRINSIC}` row {row}: {e}"))?;
            if calibrations.iter().any(|c| c.camera == camera) {
                return Err(format!(
                    "row {row}: a second calibration of camera {camera} (expected one per camera)"
                ));
            }
            calibrations.push(CameraCalibration {
                camera,
                intrinsic,
                T_vehicle_from_camera,
                width,
                height,
            });
            Ok(())
        },
    )?;
    let file = path.display();
    let mut notes = Vec::new();
    if absent.contains(&2) || absent.contains(&3) {
        notes.push(format!(
            "{file}: no c_u/c_v columns; the principal point is taken at the image centre"
        ));
    }
    if (4..9).any(|k| absent.contains(&k)) {
        notes.push(format!(
            "{file}: missing distortion columns; their coefficients are taken as 0"
        ));
    }
    Ok((calibrations, notes))
}

/// The LiDAR calibrations of a `lidar_calibration` file.
pub fn read_lidar_calibrations(
    path: &Path,
    segment: Option<&str>,
) -> Result<Vec<LaserCalibration>> {
    let mut calibrations: Vec<LaserCalibration> = Vec::new();
    for_each_row(
        path,
        &[LASER, LIDAR_EXTRINSIC, BEAM_MIN, BEAM_MAX],
        &[SEGMENT, BEAM_VALUES],
        |batch, row| {
            if !in_segment(batch, row, segment)? {
                return Ok(());
            }
            let laser = Column::get(batch, LASER)?.enum_value(row, laser_id)?;
            let T_vehicle_from_laser =
                rigid_from_row_major(&Column::get(batch, LIDAR_EXTRINSIC)?.floats(row)?)
                    .map_err(|e| format!("column `{LIDAR_EXTRINSIC}` row {row}: {e}"))?;
            let beam_inclinations_rad = match Column::find(batch, BEAM_VALUES) {
                Some(column) if !column.is_null(row) => Some(column.floats(row)?),
                _ => None,
            };
            if calibrations.iter().any(|c| c.laser == laser) {
                return Err(format!(
                    "row {row}: a second calibration of laser {} (expected one per laser)",
                    range_image::laser_name(laser)
                ));
            }
            calibrations.push(LaserCalibration {
                laser,
                beam_inclinations_rad,
                beam_inclination_min_rad: Column::get(batch, BEAM_MIN)?.float(row)?,
                beam_inclination_max_rad: Column::get(batch, BEAM_MAX)?.float(row)?,
                T_vehicle_from_laser,
            });
            Ok(())
        },
    )?;
    calibrations.sort_by_key(|c| c.laser);
    Ok(calibrations)
}

fn camera_id(name: &str) -> Option<i64> {
    name.parse::<WaymoCamera>().ok().map(WaymoCamera::id)
}

fn laser_id(name: &str) -> Option<i64> {
    (1..=5).find(|&id| range_image::laser_name(id).eq_ignore_ascii_case(name.trim()))
}

fn in_segment(
    batch: &RecordBatch,
    row: usize,
    segment: Option<&str>,
) -> std::result::Result<bool, String> {
    match (segment, Column::find(batch, SEGMENT)) {
        (Some(segment), Some(column)) => Ok(column.string(row)? == segment),
        _ => Ok(true),
    }
}

/// The distinct segment names of a component file, sorted.
fn segment_names(path: &Path) -> Result<Vec<String>> {
    let mut names = std::collections::BTreeSet::new();
    for_each_row(path, &[], &[SEGMENT], |batch, row| {
        if let Some(column) = Column::find(batch, SEGMENT) {
            names.insert(column.string(row)?);
        }
        Ok(())
    })?;
    Ok(names.into_iter().collect())
}

/// Opens a parquet file projected onto the `required` columns (an error names the first one
/// missing) and those of `optional` it has, `batch_rows` rows per batch, with an optional row
/// filter built from the projection of `filter_columns`.
fn open(
    path: &Path,
    required: &[&str],
    optional: &[&str],
    batch_rows: usize,
    filter: Option<(&[&str], KeyFilter)>,
) -> Result<Batches> {
    let file = File::open(path).map_err(|e| Error::input(path, format!("cannot open: {e}")))?;
    let size = file.metadata().map(|m| m.len()).unwrap_or(0);
    let builder = ParquetRecordBatchReaderBuilder::try_new(file)
        .map_err(|e| Error::input(path, format!("not a readable parquet file: {e}")))?;
    check_column_chunks(builder.metadata(), size).map_err(|e| Error::input(path, e))?;
    check_page_headers(path).map_err(|e| Error::input(path, e))?;
    let schema = builder.schema().clone();
    let mut roots = Vec::new();
    for name in required {
        let index = schema.index_of(name).map_err(|_| {
            let names: Vec<&str> = schema.fields().iter().map(|f| f.name().as_str()).collect();
            Error::input(
                path,
                format!(
                    "missing column `{name}` (expected the Waymo v2 schema; the file has {})",
                    names.join(", ")
                ),
            )
        })?;
        roots.push(index);
    }
    roots.extend(
        optional
            .iter()
            .filter_map(|name| schema.index_of(name).ok()),
    );
    let mask = ProjectionMask::roots(builder.parquet_schema(), roots);
    let mut builder = builder.with_projection(mask).with_batch_size(batch_rows);
    if let Some((columns, key_filter)) = filter {
        let indices = columns.iter().filter_map(|name| schema.index_of(name).ok());
        let mask = ProjectionMask::roots(builder.parquet_schema(), indices);
        let predicate = ArrowPredicateFn::new(mask, move |batch: RecordBatch| {
            Ok(BooleanArray::from(
                (0..batch.num_rows())
                    .map(|row| key_filter.keeps(&batch, row))
                    .collect::<Vec<bool>>(),
            ))
        });
        builder = builder.with_row_filter(RowFilter::new(vec![Box::new(predicate)]));
    }
    let reader = builder
        .build()
        .map_err(|e| Error::input(path, format!("cannot read: {e}")))?;
    Ok(Batches {
        reader,
        failed: false,
    })
}

/// The record batches of a component file. The parquet crate panics on some corrupt page data
/// (an over-long run-length integer, for one) rather than returning an error; such a panic ends
/// the iteration with an error instead of the process.
struct Batches {
    reader: ParquetRecordBatchReader,
    failed: bool,
}

impl Iterator for Batches {
    type Item = std::result::Result<RecordBatch, String>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        let reader = &mut self.reader;
        match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| reader.next())) {
            Ok(batch) => batch.map(|b| b.map_err(|e| e.to_string())),
            Err(panic) => {
                self.failed = true;
                let why = panic
                    .downcast_ref::<String>()
                    .map(String::as_str)
                    .or_else(|| panic.downcast_ref::<&str>().copied())
                    .unwrap_or("no message");
                Some(Err(format!(
                    "corrupt page data the parquet reader cannot decode ({why})"
                )))
            }
        }
    }
}

/// Checks that every column chunk the footer declares lies inside the file: the parquet crate
/// trusts these offsets and sizes (it panics on a negative one and allocates what a size says).
fn check_column_chunks(
    metadata: &ParquetMetaData,
    file_size: u64,
) -> std::result::Result<(), String> {
    for (g, group) in metadata.row_groups().iter().enumerate() {
        for column in group.columns() {
            let start = column
                .dictionary_page_offset()
                .unwrap_or(column.data_page_offset());
            let length = column.compressed_size();
            let inside = u64::try_from(start)
                .ok()
                .zip(u64::try_from(length).ok())
                .and_then(|(start, length)| start.checked_add(length))
                .is_some_and(|end| end <= file_size);
            if !inside {
                return Err(format!(
                    "row group {g}, column `{}`: a chunk of {length} bytes at offset {start} (expected one inside the file's {file_size} bytes; the footer is corrupt)",
                    column.column_path()
                ));
            }
        }
    }
    Ok(())
}

/// Reads every page header of every column chunk (headers only: the pages are skipped) and
/// checks that each data page holds no more values than its chunk declares: the arrow reader
/// decodes what a corrupt header says before it notices, which can take gigabytes for a file of
/// kilobytes.
fn check_page_headers(path: &Path) -> std::result::Result<(), String> {
    use parquet::file::reader::{FileReader, SerializedFileReader};
    let walk = || -> std::result::Result<(), String> {
        let file = File::open(path).map_err(|e| format!("cannot open: {e}"))?;
        let reader = SerializedFileReader::new(file).map_err(|e| e.to_string())?;
        let metadata = reader.metadata();
        for g in 0..metadata.num_row_groups() {
            let group = reader.get_row_group(g).map_err(|e| e.to_string())?;
            for (c, column) in metadata.row_group(g).columns().iter().enumerate() {
                let at = || format!("row group {g}, column `{}`", column.column_path());
                let mut pages = group
                    .get_column_page_reader(c)
                    .map_err(|e| format!("{}: {e}", at()))?;
                let declared = u64::try_from(column.num_values()).unwrap_or(0);
                let mut values = 0u64;
                while let Some(page) = pages
                    .peek_next_page()
                    .map_err(|e| format!("{}: a corrupt page header: {e}", at()))?
                {
                    values += page.num_levels.unwrap_or(0) as u64;
                    if values > declared {
                        return Err(format!(
                            "{}: its pages hold more values than the {declared} the chunk declares (the file is corrupt)",
                            at()
                        ));
                    }
                    pages
                        .skip_next_page()
                        .map_err(|e| format!("{}: a corrupt page: {e}", at()))?;
                }
            }
        }
        Ok(())
    };
    std::panic::catch_unwind(walk)
        .unwrap_or_else(|_| Err("corrupt page headers the parquet reader cannot read".into()))
}

/// Calls `visit(batch, row)` for every row of a whole (small) component file.
fn for_each_row(
    path: &Path,
    required: &[&str],
    optional: &[&str],
    mut visit: impl FnMut(&RecordBatch, usize) -> std::result::Result<(), String>,
) -> Result<()> {
    let reader = open(path, required, optional, 1024, None)?;
    let mut offset = 0;
    for batch in reader {
        let batch = batch.map_err(|e| Error::input(path, format!("cannot read: {e}")))?;
        for row in 0..batch.num_rows() {
            visit(&batch, row).map_err(|e| {
                // Rows are numbered within the batch by the visitor; give the file's row too.
                Error::input(path, format!("{e} (file row {})", offset + row))
            })?;
        }
        offset += batch.num_rows();
    }
    Ok(())
}

/// Which rows of a streamed component to decode, judged from its key columns. A row whose keys
/// cannot be read is kept, so that the main pass reports the problem with its column and row.
struct KeyFilter {
    timestamps: HashSet<i64>,
    /// Camera or laser values to keep, all when `None`.
    names: Option<NameFilter>,
    segment: Option<String>,
}

/// The enum values of `column` to keep; `lookup` turns names into values.
struct NameFilter {
    column: &'static str,
    ids: HashSet<i64>,
    lookup: fn(&str) -> Option<i64>,
}

impl KeyFilter {
    fn keeps(&self, batch: &RecordBatch, row: usize) -> bool {
        let timestamp_ok = Column::find(batch, TIMESTAMP)
            .and_then(|c| c.int(row).ok())
            .is_none_or(|t| self.timestamps.contains(&t));
        let name_ok = self.names.as_ref().is_none_or(|names| {
            Column::find(batch, names.column)
                .and_then(|c| c.enum_value(row, names.lookup).ok())
                .is_none_or(|id| names.ids.contains(&id))
        });
        let segment_ok = self.segment.as_ref().is_none_or(|segment| {
            Column::find(batch, SEGMENT)
                .and_then(|c| c.string(row).ok())
                .is_none_or(|s| s == *segment)
        });
        timestamp_ok && name_ok && segment_ok
    }
}

/// Streams `camera_image`, writing the kept images; returns per kept frame one optional sample
/// per selected camera.
fn read_images(
    components: &Components,
    index_of: &HashMap<i64, u32>,
    output: &SceneOutput,
    options: &WaymoOptions,
    progress: &ProgressBar,
) -> Result<Vec<Vec<Option<CameraSample>>>> {
    let path = &components.camera_image;
    let key_filter = KeyFilter {
        timestamps: index_of.keys().copied().collect(),
        names: Some(NameFilter {
            column: CAMERA,
            ids: options.cameras.iter().map(|c| c.id()).collect(),
            lookup: camera_id,
        }),
        segment: components.segment_filter.clone(),
    };
    let reader = open(
        path,
        &[TIMESTAMP, CAMERA, IMAGE, IMAGE_POSE, IMAGE_TIMESTAMP],
        &[SEGMENT],
        IMAGE_BATCH_ROWS,
        Some((&[TIMESTAMP, CAMERA, SEGMENT], key_filter)),
    )?;
    let mut samples = vec![vec![None; options.cameras.len()]; index_of.len()];
    for batch in reader {
        let batch = batch.map_err(|e| Error::input(path, format!("cannot read: {e}")))?;
        for row in 0..batch.num_rows() {
            let at = |e: String| Error::input(path, e);
            if !in_segment(&batch, row, components.segment_filter.as_deref()).map_err(at)? {
                continue;
            }
            let micros = Column::get(&batch, TIMESTAMP)
                .and_then(|c| c.int(row))
                .map_err(at)?;
            let id = Column::get(&batch, CAMERA)
                .and_then(|c| c.enum_value(row, camera_id))
                .map_err(at)?;
            let (Some(&index), Some(slot)) = (
                index_of.get(&micros),
                options.cameras.iter().position(|c| c.id() == id),
            ) else {
                continue;
            };
            let camera = options.cameras[slot];
            let at =
                |e: String| Error::input(path, format!("frame {micros} µs, camera {camera}: {e}"));
            let jpeg = Column::get(&batch, IMAGE)
                .and_then(|c| c.binary(row))
                .map_err(at)?;
            check_jpeg(jpeg).map_err(|e| at(format!("column `{IMAGE}`: {e}")))?;
            let T_world_from_vehicle = Column::get(&batch, IMAGE_POSE)
                .and_then(|c| c.floats(row))
                .and_then(|v| {
                    rigid_from_row_major(&v).map_err(|e| format!("column `{IMAGE_POSE}`: {e}"))
                })
                .map_err(at)?;
            let timestamp_ns = Column::get(&batch, IMAGE_TIMESTAMP)
                .and_then(|c| c.float(row))
                .and_then(ns_from_seconds)
                .map_err(at)?;
            if samples[index as usize][slot].is_some() {
                return Err(at(
                    "a second image (expected one per frame and camera)".into()
                ));
            }
            samples[index as usize][slot] = Some(write_sample(
                output,
                index,
                camera,
                jpeg,
                timestamp_ns,
                Some(T_world_from_vehicle),
            )?);
            progress.inc(1);
        }
    }
    Ok(samples)
}

/// The LiDAR pass: range images of the kept frames to points, gathered per frame.
struct Sweeps<'a> {
    path: &'a Path,
    kept: &'a [(i64, Rigid3)],
    index_of: &'a HashMap<i64, u32>,
    calibrations: &'a [LaserCalibration],
    output: &'a SceneOutput,
    progress: &'a ProgressBar,
    /// Records and the number of lasers so far, per frame timestamp.
    pending: HashMap<i64, (Vec<f32>, usize)>,
    written: &'a mut Vec<Option<LidarSample>>,
}

impl Sweeps<'_> {
    /// Streams `lidar` (and `lidar_pose` beside it); returns whether TOP points were
    /// motion-compensated.
    fn read(&mut self, lidar_pose: Option<&Path>, segment: Option<&str>) -> Result<bool> {
        let path = self.path;
        let timestamps: HashSet<i64> = self.index_of.keys().copied().collect();
        let reader = open(
            path,
            &[TIMESTAMP, LASER, LIDAR_VALUES, LIDAR_SHAPE],
            &[SEGMENT],
            LIDAR_BATCH_ROWS,
            Some((
                &[TIMESTAMP, LASER, SEGMENT],
                KeyFilter {
                    timestamps: timestamps.clone(),
                    names: None,
                    segment: segment.map(String::from),
                },
            )),
        )?;
        let mut poses = match lidar_pose {
            Some(pose_path) => Some(PixelPoses::open(pose_path, timestamps, segment)?),
            None => None,
        };
        let mut compensated = false;
        for batch in reader {
            let batch = batch.map_err(|e| Error::input(path, format!("cannot read: {e}")))?;
            for row in 0..batch.num_rows() {
                let at = |e: String| Error::input(path, e);
                if !in_segment(&batch, row, segment).map_err(at)? {
                    continue;
                }
                let micros = Column::get(&batch, TIMESTAMP)
                    .and_then(|c| c.int(row))
                    .map_err(at)?;
                let laser = Column::get(&batch, LASER)
                    .and_then(|c| c.enum_value(row, laser_id))
                    .map_err(at)?;
                let Some(&index) = self.index_of.get(&micros) else {
                    continue;
                };
                let name = range_image::laser_name(laser);
                let at =
                    |e: String| Error::input(path, format!("frame {micros} µs, laser {name}: {e}"));
                let calibration = self
                    .calibrations
                    .iter()
                    .find(|c| c.laser == laser)
                    .ok_or_else(|| at("no calibration of this laser in lidar_calibration (expected one per laser)".into()))?;
                let values = Column::get(&batch, LIDAR_VALUES)
                    .and_then(|c| c.floats_f32(row))
                    .map_err(at)?;
                let shape = Column::get(&batch, LIDAR_SHAPE)
                    .and_then(|c| c.ints(row))
                    .map_err(at)?;
                let range = RangeImage::new(values, &shape, 3)
                    .map_err(|e| at(format!("column `{LIDAR_SHAPE}`: {e}")))?;
                let pixel_pose = match (&mut poses, laser == TOP_LASER) {
                    (Some(poses), true) => Some(poses.take(micros)?),
                    _ => None,
                };
                let T_world_from_vehicle = &self.kept[index as usize].1;
                let motion = pixel_pose.as_ref().map(|pixel_pose| Motion {
                    pixel_pose,
                    T_vehicle_from_world: T_world_from_vehicle.inverse(),
                });
                compensated |= motion.is_some();
                let entry = self.pending.entry(micros).or_default();
                range_image::append_points(&range, calibration, motion.as_ref(), &mut entry.0)
                    .map_err(at)?;
                entry.1 += 1;
                self.progress.inc(1);
                if entry.1 >= self.calibrations.len() {
                    self.flush(micros)?;
                }
            }
        }
        let left: Vec<i64> = self.pending.keys().copied().collect();
        for micros in left {
            self.flush(micros)?;
        }
        Ok(compensated)
    }

    fn flush(&mut self, micros: i64) -> Result<()> {
        let Some((records, _)) = self.pending.remove(&micros) else {
            return Ok(());
        };
        let Some(&index) = self.index_of.get(&micros) else {
            return Ok(());
        };
        let timestamp_ns = ns_from_micros(micros).map_err(|e| Error::input(self.path, e))?;
        let T_world_from_vehicle = &self.kept[index as usize].1;
        self.written[index as usize] = Some(write_lidar_sample(
            self.output,
            index,
            &records,
            timestamp_ns,
            T_world_from_vehicle,
        )?);
        Ok(())
    }
}

/// The TOP laser's per-pixel poses from `lidar_pose`, read on demand: rows up to the wanted
/// frame are held, so that files in the same row order as `lidar` hold only one at a time.
struct PixelPoses {
    path: PathBuf,
    reader: Batches,
    held: HashMap<i64, RangeImage>,
    done: bool,
    segment: Option<String>,
}

impl PixelPoses {
    fn open(path: &Path, timestamps: HashSet<i64>, segment: Option<&str>) -> Result<Self> {
        let reader = open(
            path,
            &[TIMESTAMP, LASER, POSE_VALUES, POSE_SHAPE],
            &[SEGMENT],
            LIDAR_BATCH_ROWS,
            Some((
                &[TIMESTAMP, LASER, SEGMENT],
                KeyFilter {
                    timestamps,
                    names: Some(NameFilter {
                        column: LASER,
                        ids: HashSet::from([TOP_LASER]),
                        lookup: laser_id,
                    }),
                    segment: segment.map(String::from),
                },
            )),
        )?;
        Ok(Self {
            path: path.to_path_buf(),
            reader,
            held: HashMap::new(),
            done: false,
            segment: segment.map(String::from),
        })
    }

    /// The pose image of frame `micros`; an error if the file has none.
    fn take(&mut self, micros: i64) -> Result<RangeImage> {
        loop {
            if let Some(pose) = self.held.remove(&micros) {
                return Ok(pose);
            }
            if self.done {
                return Err(Error::input(
                    &self.path,
                    format!(
                        "no TOP pixel pose of frame {micros} µs (expected one row per frame of the lidar component)"
                    ),
                ));
            }
            match self.reader.next() {
                None => self.done = true,
                Some(batch) => {
                    let batch =
                        batch.map_err(|e| Error::input(&self.path, format!("cannot read: {e}")))?;
                    self.hold(&batch)?;
                }
            }
        }
    }

    fn hold(&mut self, batch: &RecordBatch) -> Result<()> {
        for row in 0..batch.num_rows() {
            let at = |e: String| Error::input(&self.path, e);
            if !in_segment(batch, row, self.segment.as_deref()).map_err(at)? {
                continue;
            }
            let laser = Column::get(batch, LASER)
                .and_then(|c| c.enum_value(row, laser_id))
                .map_err(at)?;
            if laser != TOP_LASER {
                continue;
            }
            let micros = Column::get(batch, TIMESTAMP)
                .and_then(|c| c.int(row))
                .map_err(at)?;
            let at =
                |e: String| Error::input(&self.path, format!("frame {micros} µs, laser TOP: {e}"));
            let values = Column::get(batch, POSE_VALUES)
                .and_then(|c| c.floats_f32(row))
                .map_err(at)?;
            let shape = Column::get(batch, POSE_SHAPE)
                .and_then(|c| c.ints(row))
                .map_err(at)?;
            let pose = RangeImage::new(values, &shape, 6)
                .map_err(|e| at(format!("column `{POSE_SHAPE}`: {e}")))?;
            if self.held.insert(micros, pose).is_some() {
                return Err(at("a second pixel pose (expected one per frame)".into()));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const HKP: &str =
        "../shared/data/waymo/v2/camera_hkp/10023947602400723454_1120_000_1140_000.parquet";

    #[test]
    fn string_camera_names_of_the_real_camera_hkp_file_read_as_cameras() {
        let path = Path::new(HKP);
        if !path.exists() {
            eprintln!("skipped: {HKP} is absent (the shared real sample files)");
            return;
        }
        let mut seen = std::collections::BTreeSet::new();
        for_each_row(path, &[CAMERA], &[], |batch, row| {
            let id = Column::get(batch, CAMERA)?.enum_value(row, camera_id)?;
            seen.insert(WaymoCamera::from_id(id).ok_or("not a camera")?);
            Ok(())
        })
        .unwrap();
        assert!(!seen.is_empty());
        assert!(
            seen.iter().all(|c| WaymoCamera::PAPER_ORDER.contains(c)),
            "{seen:?}"
        );
    }
}
