//! Waymo fixtures written by the tests: one segment description ([`Segment`]) written either as a
//! v1 TFRecord of prost-encoded `Frame`s with zlib range images ([`write_v1`]) or as v2 parquet
//! components in the official schema ([`write_v2`]), and the known-answer geometry the tests
//! check against: a wall in the world, a LiDAR pixel whose beam hits it, and the FRONT camera
//! pixel the hit projects to, all computed here from Waymo's documented conventions (not from
//! talo's code).
#![allow(dead_code, non_snake_case)]

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;
use std::sync::Arc;

use arrow_array::builder::{
    BinaryBuilder, FixedSizeListBuilder, Float32Builder, Float64Builder, Int32Builder, ListBuilder,
};
use arrow_array::{
    ArrayRef, BinaryArray, Float32Array, Float64Array, Int8Array, Int32Array, Int64Array,
    RecordBatch, StringArray,
};
use arrow_schema::{Field, Schema};
use flate2::Compression as Zlib;
use nalgebra::{Matrix4, Rotation3, Vector3};
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;
use prost::Message;
use talo::ingest::waymo::{proto, tfrecord};

pub type Mat4 = Matrix4<f64>;
pub type Vec3 = Vector3<f64>;

/// A camera of the fixture rig.
#[derive(Clone, Debug)]
pub struct CameraSpec {
    pub id: i8,
    pub name: &'static str,
    pub width: u32,
    pub height: u32,
    /// f_u f_v c_u c_v k1 k2 p1 p2 k3.
    pub intrinsic: [f64; 9],
    /// Camera (Waymo axes) → vehicle.
    pub T_vehicle_from_camera: Mat4,
}

/// A LiDAR of the fixture rig.
#[derive(Clone, Debug)]
pub struct LaserSpec {
    pub id: i8,
    pub height: usize,
    pub width: usize,
    /// Lowest beam first; `None` for uniform beams.
    pub inclinations: Option<Vec<f64>>,
    pub min: f64,
    pub max: f64,
    /// LiDAR → vehicle; a pure yaw rotation in these fixtures.
    pub T_vehicle_from_laser: Mat4,
}

/// One camera image of a frame.
#[derive(Clone, Debug)]
pub struct ImageSpec {
    pub camera: i8,
    pub jpeg: Vec<u8>,
    pub T_world_from_vehicle: Mat4,
    pub pose_timestamp_s: f64,
}

/// One laser's first return in a frame.
#[derive(Clone, Debug)]
pub struct LaserData {
    pub laser: i8,
    /// `[H, W, 4]` range, intensity, elongation, no-label-zone.
    pub range: Vec<f32>,
    /// `[H, W, 6]` roll pitch yaw x y z (TOP only).
    pub pixel_pose: Option<Vec<f32>>,
}

#[derive(Clone, Debug)]
pub struct FrameSpec {
    pub timestamp_micros: i64,
    pub T_world_from_vehicle: Mat4,
    pub images: Vec<ImageSpec>,
    pub lasers: Vec<LaserData>,
}

#[derive(Clone, Debug)]
pub struct Segment {
    pub name: String,
    pub cameras: Vec<CameraSpec>,
    pub lasers: Vec<LaserSpec>,
    pub frames: Vec<FrameSpec>,
}

pub fn rigid(yaw: f64, pitch: f64, roll: f64, t: [f64; 3]) -> Mat4 {
    let R = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw)
        * Rotation3::from_axis_angle(&Vector3::y_axis(), pitch)
        * Rotation3::from_axis_angle(&Vector3::x_axis(), roll);
    let mut m = Mat4::identity();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(R.matrix());
    m.fixed_view_mut::<3, 1>(0, 3).copy_from(&Vector3::from(t));
    m
}

pub fn row_major(m: &Mat4) -> Vec<f64> {
    (0..4)
        .flat_map(|r| (0..4).map(move |c| m[(r, c)]))
        .collect()
}

pub fn apply(m: &Mat4, p: &Vec3) -> Vec3 {
    (m * p.push(1.0)).xyz()
}

/// A JPEG of `width`×`height` filled with a colour derived from `seed`.
pub fn jpeg(width: u32, height: u32, seed: u32) -> Vec<u8> {
    let mut rgb = Vec::with_capacity((width * height * 3) as usize);
    for y in 0..height {
        for x in 0..width {
            rgb.extend_from_slice(&[
                (seed.wrapping_mul(37) % 256) as u8,
                ((x * 4 + seed) % 256) as u8,
                ((y * 4 + seed * 3) % 256) as u8,
            ]);
        }
    }
    let mut bytes = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, 85)
        .encode(&rgb, width, height, image::ExtendedColorType::Rgb8)
        .expect("encode a JPEG");
    bytes
}

// ---------------------------------------------------------------------------------------------
// The known-answer scene.

/// The wall: world points `p` with `WALL_NORMAL · p = WALL_OFFSET_M`.
pub const WALL_NORMAL: [f64; 3] = [-0.8660254037844387, -0.5, 0.0];
pub const WALL_OFFSET_M: f64 = -175.0;
/// Intensity marking the known-answer point of each laser.
pub const MARK_TOP: f32 = 0.777;
pub const MARK_FRONT: f32 = 0.555;
/// The TOP pixel whose beam hits the wall.
pub const TOP_PIXEL: (usize, usize) = (3, 15);
/// The FRONT-laser pixel whose beam hits the wall.
pub const FRONT_LASER_PIXEL: (usize, usize) = (1, 7);
pub const SEGMENT_NAME: &str = "1234567890123456789_1000_000_1020_000";

/// Vehicle pose of the fixture drive at time `t_s`: heading 30° (towards the wall), 8 m/s.
pub fn T_world_from_vehicle_at(t_s: f64) -> Mat4 {
    let heading = 30f64.to_radians();
    let distance = 8.0 * t_s;
    rigid(
        heading + 0.01 * t_s,
        0.002,
        -0.001,
        [
            100.0 + distance * heading.cos(),
            40.0 + distance * heading.sin(),
            0.3,
        ],
    )
}

/// Waymo's vehicle-frame direction of range-image pixel (row, col) for a laser mounted with a pure
/// yaw rotation (dataset docs: column c looks along azimuth π(1 − (2c+1)/W); row 0 is the highest
/// beam).
pub fn beam_direction(laser: &LaserSpec, row: usize, col: usize) -> Vec3 {
    let azimuth = std::f64::consts::PI * (1.0 - (2 * col + 1) as f64 / laser.width as f64);
    let beam = laser.height - 1 - row;
    let inclination = match &laser.inclinations {
        Some(values) => values[beam],
        None => laser.min + (beam as f64 + 0.5) / laser.height as f64 * (laser.max - laser.min),
    };
    Vec3::new(
        inclination.cos() * azimuth.cos(),
        inclination.cos() * azimuth.sin(),
        inclination.sin(),
    )
}

/// Range along the beam of (row, col) from the laser, seen from vehicle pose `T_world_from_vehicle`,
/// to the wall, rounded to f32 as stored.
pub fn range_to_wall(
    laser: &LaserSpec,
    row: usize,
    col: usize,
    T_world_from_vehicle: &Mat4,
) -> f32 {
    let origin = apply(
        T_world_from_vehicle,
        &laser.T_vehicle_from_laser.fixed_view::<3, 1>(0, 3).into(),
    );
    let R = T_world_from_vehicle.fixed_view::<3, 3>(0, 0).into_owned();
    let direction = R * beam_direction(laser, row, col);
    let n = Vec3::from(WALL_NORMAL);
    ((WALL_OFFSET_M - n.dot(&origin)) / n.dot(&direction)) as f32
}

/// The world position of the hit of (row, col) at `range` from vehicle pose `T_world_from_vehicle`.
pub fn hit(
    laser: &LaserSpec,
    row: usize,
    col: usize,
    range: f32,
    T_world_from_vehicle: &Mat4,
) -> Vec3 {
    let in_vehicle = laser
        .T_vehicle_from_laser
        .fixed_view::<3, 1>(0, 3)
        .into_owned()
        + range as f64 * beam_direction(laser, row, col);
    apply(T_world_from_vehicle, &in_vehicle)
}

/// The pixel of a world point in a camera, by Waymo's camera model (camera x forward, y left,
/// z up; `u = f_u·(−y/x) + c_u`, `v = f_v·(−z/x) + c_v`, no distortion in the fixtures).
pub fn waymo_pixel(
    camera: &CameraSpec,
    T_world_from_vehicle: &Mat4,
    point_in_world: &Vec3,
) -> (f64, f64) {
    let T_camera_from_world = (T_world_from_vehicle * camera.T_vehicle_from_camera)
        .try_inverse()
        .expect("invertible");
    let p = apply(&T_camera_from_world, point_in_world);
    assert!(p.x > 0.0, "the point is behind the camera");
    let [f_u, f_v, c_u, c_v, ..] = camera.intrinsic;
    (f_u * (-p.y / p.x) + c_u, f_v * (-p.z / p.x) + c_v)
}

/// The per-pixel pose of a TOP pixel: the vehicle 0.05 s after the frame time (the scan sweeps
/// while the car drives).
pub fn T_world_from_vehicle_of_pixel(frame_t_s: f64) -> Mat4 {
    T_world_from_vehicle_at(frame_t_s + 0.05)
}

fn roll_pitch_yaw_xyz(m: &Mat4) -> [f32; 6] {
    let R = Rotation3::from_matrix_unchecked(m.fixed_view::<3, 3>(0, 0).into_owned());
    // nalgebra's euler_angles: R = Rz(yaw)·Ry(pitch)·Rx(roll), as Waymo's.
    let (roll, pitch, yaw) = R.euler_angles();
    [
        roll as f32,
        pitch as f32,
        yaw as f32,
        m[(0, 3)] as f32,
        m[(1, 3)] as f32,
        m[(2, 3)] as f32,
    ]
}

pub fn cameras() -> Vec<CameraSpec> {
    let spec = |id, name, width, height, yaw: f64, t| CameraSpec {
        id,
        name,
        width,
        height,
        intrinsic: [
            60.0,
            61.0,
            width as f64 / 2.0 + 0.3,
            height as f64 / 2.0 - 0.2,
            -0.01,
            0.002,
            0.0001,
            -0.0002,
            0.0,
        ],
        T_vehicle_from_camera: rigid(yaw, 0.03, 0.01, t),
    };
    vec![
        spec(1, "FRONT", 64, 48, 0.02, [1.5, 0.1, 2.0]),
        spec(2, "FRONT_LEFT", 64, 48, 0.8, [1.4, 0.5, 2.0]),
        spec(3, "FRONT_RIGHT", 64, 48, -0.8, [1.4, -0.5, 2.0]),
        spec(4, "SIDE_LEFT", 64, 32, 1.6, [1.0, 0.9, 1.9]),
        spec(5, "SIDE_RIGHT", 64, 32, -1.6, [1.0, -0.9, 1.9]),
    ]
}

pub fn lasers() -> Vec<LaserSpec> {
    vec![
        LaserSpec {
            id: 1,
            height: 8,
            width: 32,
            inclinations: Some(vec![-0.30, -0.22, -0.15, -0.09, -0.04, 0.0, 0.03, 0.05]),
            min: -0.30,
            max: 0.05,
            T_vehicle_from_laser: rigid(0.05, 0.0, 0.0, [1.43, 0.0, 2.18]),
        },
        LaserSpec {
            id: 2,
            height: 4,
            width: 16,
            inclinations: None,
            min: -0.4,
            max: 0.4,
            T_vehicle_from_laser: rigid(-0.1, 0.0, 0.0, [4.07, 0.0, 0.69]),
        },
    ]
}

/// The fixture segment: `frames` frames at 10 Hz, five cameras, TOP and FRONT lasers, the
/// known-answer pixels set in every frame plus a few other returns.
pub fn segment(frames: usize) -> Segment {
    let cameras = cameras();
    let lasers = lasers();
    let t0_micros = 1_550_000_000_000_000i64;
    let frames = (0..frames)
        .map(|k| {
            let t_s = k as f64 * 0.1;
            let T_frame = T_world_from_vehicle_at(t_s);
            let images = cameras
                .iter()
                .map(|c| ImageSpec {
                    camera: c.id,
                    jpeg: jpeg(c.width, c.height, k as u32 * 10 + c.id as u32),
                    T_world_from_vehicle: T_world_from_vehicle_at(t_s + 0.03 + 0.01 * c.id as f64),
                    pose_timestamp_s: t0_micros as f64 * 1e-6 + t_s + 0.03 + 0.01 * c.id as f64,
                })
                .collect();
            let lasers = lasers
                .iter()
                .map(|laser| {
                    let (h, w) = (laser.height, laser.width);
                    let mut range = vec![0f32; h * w * 4];
                    // A few ordinary returns, to be converted without being checked one by one.
                    for (i, pixel) in [(0usize, 3usize), (h - 1, w - 2), (h / 2, w / 3)]
                        .into_iter()
                        .enumerate()
                    {
                        let at = (pixel.0 * w + pixel.1) * 4;
                        range[at..at + 4].copy_from_slice(&[5.0 + i as f32, 0.1, 0.2, 0.0]);
                    }
                    let (pixel, mark, T_pose) = if laser.id == 1 {
                        (TOP_PIXEL, MARK_TOP, T_world_from_vehicle_of_pixel(t_s))
                    } else {
                        (FRONT_LASER_PIXEL, MARK_FRONT, T_frame)
                    };
                    let r = range_to_wall(laser, pixel.0, pixel.1, &T_pose);
                    let at = (pixel.0 * w + pixel.1) * 4;
                    range[at..at + 4].copy_from_slice(&[r, mark, 0.5, 0.0]);
                    let pixel_pose = (laser.id == 1).then(|| {
                        let pose = roll_pitch_yaw_xyz(&T_world_from_vehicle_of_pixel(t_s));
                        (0..h * w).flat_map(|_| pose).collect()
                    });
                    LaserData {
                        laser: laser.id,
                        range,
                        pixel_pose,
                    }
                })
                .collect();
            FrameSpec {
                timestamp_micros: t0_micros + k as i64 * 100_000,
                T_world_from_vehicle: T_frame,
                images,
                lasers,
            }
        })
        .collect();
    Segment {
        name: SEGMENT_NAME.to_string(),
        cameras,
        lasers,
        frames,
    }
}

// ---------------------------------------------------------------------------------------------
// v1: TFRecord of Frame protos.

fn zlib(bytes: &[u8]) -> Vec<u8> {
    let mut encoder = flate2::write::ZlibEncoder::new(Vec::new(), Zlib::fast());
    encoder.write_all(bytes).expect("zlib");
    encoder.finish().expect("zlib")
}

fn matrix(values: &[f32], dims: [i32; 3]) -> Vec<u8> {
    proto::MatrixFloat {
        data: values.to_vec(),
        shape: Some(proto::MatrixShape {
            dims: dims.to_vec(),
        }),
    }
    .encode_to_vec()
}

fn transform(m: &Mat4) -> Option<proto::Transform> {
    Some(proto::Transform {
        transform: row_major(m),
    })
}

/// The `Frame` proto of frame `k`.
pub fn v1_frame(segment: &Segment, k: usize) -> proto::Frame {
    let frame = &segment.frames[k];
    let context = proto::Context {
        name: Some(segment.name.clone()),
        camera_calibrations: segment
            .cameras
            .iter()
            .map(|c| proto::CameraCalibration {
                name: Some(c.id as i32),
                intrinsic: c.intrinsic.to_vec(),
                extrinsic: transform(&c.T_vehicle_from_camera),
                width: Some(c.width as i32),
                height: Some(c.height as i32),
                rolling_shutter_direction: Some(2),
            })
            .collect(),
        laser_calibrations: segment
            .lasers
            .iter()
            .map(|l| proto::LaserCalibration {
                name: Some(l.id as i32),
                beam_inclinations: l.inclinations.clone().unwrap_or_default(),
                beam_inclination_min: Some(l.min),
                beam_inclination_max: Some(l.max),
                extrinsic: transform(&l.T_vehicle_from_laser),
            })
            .collect(),
    };
    proto::Frame {
        context: Some(context),
        timestamp_micros: Some(frame.timestamp_micros),
        pose: transform(&frame.T_world_from_vehicle),
        images: frame
            .images
            .iter()
            .map(|i| proto::CameraImage {
                name: Some(i.camera as i32),
                image: Some(i.jpeg.clone()),
                pose: transform(&i.T_world_from_vehicle),
                pose_timestamp: Some(i.pose_timestamp_s),
                shutter: Some(0.005),
                camera_trigger_time: Some(i.pose_timestamp_s - 0.02),
                camera_readout_done_time: Some(i.pose_timestamp_s + 0.02),
            })
            .collect(),
        lasers: frame
            .lasers
            .iter()
            .map(|l| {
                let spec = segment
                    .lasers
                    .iter()
                    .find(|s| s.id == l.laser)
                    .expect("laser");
                let (h, w) = (spec.height as i32, spec.width as i32);
                proto::Laser {
                    name: Some(l.laser as i32),
                    ri_return1: Some(proto::RangeImage {
                        range_image_compressed: Some(zlib(&matrix(&l.range, [h, w, 4]))),
                        camera_projection_compressed: None,
                        range_image_pose_compressed: l
                            .pixel_pose
                            .as_ref()
                            .map(|p| zlib(&matrix(p, [h, w, 6]))),
                    }),
                    ri_return2: Some(proto::RangeImage {
                        range_image_compressed: Some(zlib(&matrix(
                            &vec![0.0; l.range.len()],
                            [h, w, 4],
                        ))),
                        camera_projection_compressed: None,
                        range_image_pose_compressed: None,
                    }),
                }
            })
            .collect(),
    }
}

/// Writes the segment as a v1 TFRecord.
pub fn write_v1(segment: &Segment, path: &Path) {
    let mut out = BufWriter::new(File::create(path).expect("create the tfrecord"));
    for k in 0..segment.frames.len() {
        tfrecord::write_record(&mut out, &v1_frame(segment, k).encode_to_vec()).expect("write");
    }
    out.flush().expect("flush");
}

// ---------------------------------------------------------------------------------------------
// v2: parquet components.

/// Variations of the v2 files, as real files differ from the declared schema.
#[derive(Clone, Debug, Default)]
pub struct V2Style {
    /// Transforms as `fixed_size_list<float32>[16]` (as in the real test vehicle_pose file).
    pub f32_transforms: bool,
    /// `key.camera_name` as a string ("FRONT"), as in the real test camera_hkp file.
    pub string_camera_names: bool,
    /// A column left out of its component: (component, column name).
    pub omit: Option<(&'static str, &'static str)>,
    /// Rows per row group (several row groups exercise the streaming).
    pub row_group_rows: usize,
    /// Parquet compression of every column.
    pub compression: Option<Compression>,
    /// Leave out the lidar, lidar_calibration and lidar_pose components.
    pub no_lidar: bool,
    /// Write lidar_pose rows in reverse time order (the release writes them in lidar's order), so
    /// that the reader may not rely on the order.
    pub reversed_lidar_pose: bool,
}

fn transform_array(values: &[Vec<f64>], f32_values: bool) -> ArrayRef {
    if f32_values {
        let mut builder = FixedSizeListBuilder::new(Float32Builder::new(), 16);
        for v in values {
            for &x in v {
                builder.values().append_value(x as f32);
            }
            builder.append(true);
        }
        Arc::new(builder.finish())
    } else {
        let mut builder = FixedSizeListBuilder::new(Float64Builder::new(), 16);
        for v in values {
            builder.values().append_slice(v);
            builder.append(true);
        }
        Arc::new(builder.finish())
    }
}

fn f32_list(values: &[&[f32]]) -> ArrayRef {
    let mut builder = ListBuilder::new(Float32Builder::new());
    for v in values {
        builder.values().append_slice(v);
        builder.append(true);
    }
    Arc::new(builder.finish())
}

fn shape_array(shapes: &[[i32; 3]]) -> ArrayRef {
    let mut builder = FixedSizeListBuilder::new(Int32Builder::new(), 3);
    for s in shapes {
        builder.values().append_slice(s);
        builder.append(true);
    }
    Arc::new(builder.finish())
}

fn camera_names(ids: &[i8], style: &V2Style, names: &[CameraSpec]) -> ArrayRef {
    if style.string_camera_names {
        Arc::new(StringArray::from(
            ids.iter()
                .map(|id| {
                    names
                        .iter()
                        .find(|c| c.id == *id)
                        .map(|c| c.name)
                        .unwrap_or("UNKNOWN")
                })
                .collect::<Vec<_>>(),
        ))
    } else {
        Arc::new(Int8Array::from(ids.to_vec()))
    }
}

fn write_component(
    dir: &Path,
    component: &str,
    segment: &str,
    columns: Vec<(&str, ArrayRef)>,
    style: &V2Style,
) {
    let columns: Vec<(&str, ArrayRef)> = columns
        .into_iter()
        .filter(|(name, _)| {
            !style
                .omit
                .is_some_and(|(c, n)| c == component && n == *name)
        })
        .collect();
    let schema = Arc::new(Schema::new(
        columns
            .iter()
            .map(|(name, array)| Field::new(*name, array.data_type().clone(), true))
            .collect::<Vec<_>>(),
    ));
    let batch = RecordBatch::try_new(
        schema.clone(),
        columns.into_iter().map(|(_, a)| a).collect(),
    )
    .expect("a record batch");
    let folder = dir.join(component);
    std::fs::create_dir_all(&folder).expect("component folder");
    let file = File::create(folder.join(format!("{segment}.parquet"))).expect("create parquet");
    let properties = WriterProperties::builder()
        .set_max_row_group_row_count(Some(style.row_group_rows.max(1)))
        .set_compression(style.compression.unwrap_or(Compression::UNCOMPRESSED))
        .build();
    let mut writer = ArrowWriter::try_new(file, schema, Some(properties)).expect("parquet writer");
    writer.write(&batch).expect("write the batch");
    writer.close().expect("close the parquet file");
}

fn strings(n: usize, value: &str) -> ArrayRef {
    Arc::new(StringArray::from(vec![value; n]))
}

/// Writes the segment as v2 components under `dir/<component>/<segment>.parquet`. Camera rows
/// are written camera-major (not frame-major), so the reader may not rely on row order; see
/// also [`V2Style::reversed_lidar_pose`].
pub fn write_v2(segment: &Segment, dir: &Path, style: &V2Style) {
    let name = segment.name.as_str();
    // camera_calibration
    let n = segment.cameras.len();
    let ids: Vec<i8> = segment.cameras.iter().map(|c| c.id).collect();
    let mut columns: Vec<(&str, ArrayRef)> = vec![
        ("key.segment_context_name", strings(n, name)),
        (
            "key.camera_name",
            camera_names(&ids, style, &segment.cameras),
        ),
    ];
    let intrinsic_names = [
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
    for (k, column) in intrinsic_names.into_iter().enumerate() {
        columns.push((
            column,
            Arc::new(Float64Array::from(
                segment
                    .cameras
                    .iter()
                    .map(|c| c.intrinsic[k])
                    .collect::<Vec<_>>(),
            )),
        ));
    }
    columns.push((
        "[CameraCalibrationComponent].extrinsic.transform",
        transform_array(
            &segment
                .cameras
                .iter()
                .map(|c| row_major(&c.T_vehicle_from_camera))
                .collect::<Vec<_>>(),
            style.f32_transforms,
        ),
    ));
    columns.push((
        "[CameraCalibrationComponent].width",
        Arc::new(Int32Array::from(
            segment
                .cameras
                .iter()
                .map(|c| c.width as i32)
                .collect::<Vec<_>>(),
        )),
    ));
    columns.push((
        "[CameraCalibrationComponent].height",
        Arc::new(Int32Array::from(
            segment
                .cameras
                .iter()
                .map(|c| c.height as i32)
                .collect::<Vec<_>>(),
        )),
    ));
    columns.push((
        "[CameraCalibrationComponent].rolling_shutter_direction",
        Arc::new(Int8Array::from(vec![2i8; n])),
    ));
    write_component(dir, "camera_calibration", name, columns, style);

    // vehicle_pose
    let n = segment.frames.len();
    write_component(
        dir,
        "vehicle_pose",
        name,
        vec![
            ("key.segment_context_name", strings(n, name)),
            (
                "key.frame_timestamp_micros",
                Arc::new(Int64Array::from(
                    segment
                        .frames
                        .iter()
                        .map(|f| f.timestamp_micros)
                        .collect::<Vec<_>>(),
                )),
            ),
            (
                "[VehiclePoseComponent].world_from_vehicle.transform",
                transform_array(
                    &segment
                        .frames
                        .iter()
                        .map(|f| row_major(&f.T_world_from_vehicle))
                        .collect::<Vec<_>>(),
                    style.f32_transforms,
                ),
            ),
        ],
        style,
    );

    // camera_image, camera-major
    let rows: Vec<(&FrameSpec, &ImageSpec)> = segment
        .cameras
        .iter()
        .flat_map(|c| {
            segment.frames.iter().map(move |f| {
                (
                    f,
                    f.images.iter().find(|i| i.camera == c.id).expect("image"),
                )
            })
        })
        .collect();
    let n = rows.len();
    let mut images = BinaryBuilder::new();
    for (_, image) in &rows {
        images.append_value(&image.jpeg);
    }
    let images: BinaryArray = images.finish();
    let zeros32 = || -> ArrayRef { Arc::new(Float32Array::from(vec![0f32; n])) };
    let zeros64 = || -> ArrayRef { Arc::new(Float64Array::from(vec![0f64; n])) };
    write_component(
        dir,
        "camera_image",
        name,
        vec![
            ("key.segment_context_name", strings(n, name)),
            (
                "key.frame_timestamp_micros",
                Arc::new(Int64Array::from(
                    rows.iter()
                        .map(|(f, _)| f.timestamp_micros)
                        .collect::<Vec<_>>(),
                )),
            ),
            (
                "key.camera_name",
                camera_names(
                    &rows.iter().map(|(_, i)| i.camera).collect::<Vec<_>>(),
                    style,
                    &segment.cameras,
                ),
            ),
            ("[CameraImageComponent].image", Arc::new(images)),
            (
                "[CameraImageComponent].pose.transform",
                transform_array(
                    &rows
                        .iter()
                        .map(|(_, i)| row_major(&i.T_world_from_vehicle))
                        .collect::<Vec<_>>(),
                    style.f32_transforms,
                ),
            ),
            (
                "[CameraImageComponent].velocity.linear_velocity.x",
                zeros32(),
            ),
            (
                "[CameraImageComponent].velocity.linear_velocity.y",
                zeros32(),
            ),
            (
                "[CameraImageComponent].velocity.linear_velocity.z",
                zeros32(),
            ),
            (
                "[CameraImageComponent].velocity.angular_velocity.x",
                zeros64(),
            ),
            (
                "[CameraImageComponent].velocity.angular_velocity.y",
                zeros64(),
            ),
            (
                "[CameraImageComponent].velocity.angular_velocity.z",
                zeros64(),
            ),
            (
                "[CameraImageComponent].pose_timestamp",
                Arc::new(Float64Array::from(
                    rows.iter()
                        .map(|(_, i)| i.pose_timestamp_s)
                        .collect::<Vec<_>>(),
                )),
            ),
            (
                "[CameraImageComponent].rolling_shutter_params.shutter",
                zeros64(),
            ),
            (
                "[CameraImageComponent].rolling_shutter_params.camera_trigger_time",
                zeros64(),
            ),
            (
                "[CameraImageComponent].rolling_shutter_params.camera_readout_done_time",
                zeros64(),
            ),
        ],
        style,
    );
    if style.no_lidar {
        return;
    }

    // lidar_calibration
    let n = segment.lasers.len();
    let mut inclinations = ListBuilder::new(Float64Builder::new());
    for laser in &segment.lasers {
        match &laser.inclinations {
            Some(values) => {
                inclinations.values().append_slice(values);
                inclinations.append(true);
            }
            None => inclinations.append(false),
        }
    }
    write_component(
        dir,
        "lidar_calibration",
        name,
        vec![
            ("key.segment_context_name", strings(n, name)),
            (
                "key.laser_name",
                Arc::new(Int8Array::from(
                    segment.lasers.iter().map(|l| l.id).collect::<Vec<_>>(),
                )),
            ),
            (
                "[LiDARCalibrationComponent].extrinsic.transform",
                transform_array(
                    &segment
                        .lasers
                        .iter()
                        .map(|l| row_major(&l.T_vehicle_from_laser))
                        .collect::<Vec<_>>(),
                    style.f32_transforms,
                ),
            ),
            (
                "[LiDARCalibrationComponent].beam_inclination.min",
                Arc::new(Float64Array::from(
                    segment.lasers.iter().map(|l| l.min).collect::<Vec<_>>(),
                )),
            ),
            (
                "[LiDARCalibrationComponent].beam_inclination.max",
                Arc::new(Float64Array::from(
                    segment.lasers.iter().map(|l| l.max).collect::<Vec<_>>(),
                )),
            ),
            (
                "[LiDARCalibrationComponent].beam_inclination.values",
                Arc::new(inclinations.finish()),
            ),
        ],
        style,
    );

    // lidar, frame-major
    let rows: Vec<(&FrameSpec, &LaserData)> = segment
        .frames
        .iter()
        .flat_map(|f| f.lasers.iter().map(move |l| (f, l)))
        .collect();
    let n = rows.len();
    let shape = |l: &LaserData| {
        let spec = segment
            .lasers
            .iter()
            .find(|s| s.id == l.laser)
            .expect("laser");
        [spec.height as i32, spec.width as i32]
    };
    let zeros: Vec<Vec<f32>> = rows
        .iter()
        .map(|(_, l)| vec![0f32; l.range.len()])
        .collect();
    write_component(
        dir,
        "lidar",
        name,
        vec![
            ("key.segment_context_name", strings(n, name)),
            (
                "key.frame_timestamp_micros",
                Arc::new(Int64Array::from(
                    rows.iter()
                        .map(|(f, _)| f.timestamp_micros)
                        .collect::<Vec<_>>(),
                )),
            ),
            (
                "key.laser_name",
                Arc::new(Int8Array::from(
                    rows.iter().map(|(_, l)| l.laser).collect::<Vec<_>>(),
                )),
            ),
            (
                "[LiDARComponent].range_image_return1.values",
                f32_list(
                    &rows
                        .iter()
                        .map(|(_, l)| l.range.as_slice())
                        .collect::<Vec<_>>(),
                ),
            ),
            (
                "[LiDARComponent].range_image_return1.shape",
                shape_array(
                    &rows
                        .iter()
                        .map(|(_, l)| {
                            let [h, w] = shape(l);
                            [h, w, 4]
                        })
                        .collect::<Vec<_>>(),
                ),
            ),
            (
                "[LiDARComponent].range_image_return2.values",
                f32_list(&zeros.iter().map(Vec::as_slice).collect::<Vec<_>>()),
            ),
            (
                "[LiDARComponent].range_image_return2.shape",
                shape_array(
                    &rows
                        .iter()
                        .map(|(_, l)| {
                            let [h, w] = shape(l);
                            [h, w, 4]
                        })
                        .collect::<Vec<_>>(),
                ),
            ),
        ],
        style,
    );

    // lidar_pose, TOP only
    let mut frames: Vec<&FrameSpec> = segment.frames.iter().collect();
    if style.reversed_lidar_pose {
        frames.reverse();
    }
    let rows: Vec<(&FrameSpec, &LaserData)> = frames
        .into_iter()
        .flat_map(|f| {
            f.lasers
                .iter()
                .filter(|l| l.pixel_pose.is_some())
                .map(move |l| (f, l))
        })
        .collect();
    let n = rows.len();
    write_component(
        dir,
        "lidar_pose",
        name,
        vec![
            ("key.segment_context_name", strings(n, name)),
            (
                "key.frame_timestamp_micros",
                Arc::new(Int64Array::from(
                    rows.iter()
                        .map(|(f, _)| f.timestamp_micros)
                        .collect::<Vec<_>>(),
                )),
            ),
            (
                "key.laser_name",
                Arc::new(Int8Array::from(
                    rows.iter().map(|(_, l)| l.laser).collect::<Vec<_>>(),
                )),
            ),
            (
                "[LiDARPoseComponent].range_image_return1.values",
                f32_list(
                    &rows
                        .iter()
                        .map(|(_, l)| l.pixel_pose.as_deref().unwrap_or_default())
                        .collect::<Vec<_>>(),
                ),
            ),
            (
                "[LiDARPoseComponent].range_image_return1.shape",
                shape_array(
                    &rows
                        .iter()
                        .map(|(_, l)| {
                            let [h, w] = shape(l);
                            [h, w, 6]
                        })
                        .collect::<Vec<_>>(),
                ),
            ),
        ],
        style,
    );
}

// ---------------------------------------------------------------------------------------------
// Benchmark input: full-size cameras and LiDARs.

/// A noisy JPEG of realistic size (a few hundred kB at 1920×1280).
fn textured_jpeg(width: u32, height: u32, seed: u32) -> Vec<u8> {
    let mut state = seed.wrapping_mul(2_654_435_761).max(1);
    let mut rgb = Vec::with_capacity((width * height * 3) as usize);
    for y in 0..height {
        for x in 0..width {
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            let noise = (state % 48) as u8;
            rgb.extend_from_slice(&[
                ((x / 8) % 200) as u8 + noise,
                ((y / 8) % 200) as u8 + noise / 2,
                ((x + y) / 16 % 200) as u8 + noise / 3,
            ]);
        }
    }
    let mut bytes = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, 80)
        .encode(&rgb, width, height, image::ExtendedColorType::Rgb8)
        .expect("encode a JPEG");
    bytes
}

/// `jpeg` with a comment segment naming frame `k` after its start marker: the same picture, other
/// bytes, as consecutive frames are.
fn unique_jpeg(jpeg: &[u8], k: usize) -> Vec<u8> {
    let comment = format!("talo benchmark frame {k:06}");
    let length = (comment.len() + 2) as u16;
    let mut bytes = Vec::with_capacity(jpeg.len() + comment.len() + 4);
    bytes.extend_from_slice(&jpeg[..2]);
    bytes.extend_from_slice(&[0xff, 0xfe]);
    bytes.extend_from_slice(&length.to_be_bytes());
    bytes.extend_from_slice(comment.as_bytes());
    bytes.extend_from_slice(&jpeg[2..]);
    bytes
}

/// A segment with the real sensor sizes: five cameras at 1920×1280 / 1920×886, TOP 64×2650 with
/// per-pixel poses, four 200×600 lasers, about two thirds of the pixels with a return.
pub fn full_size_segment(frames: usize) -> Segment {
    let mut cameras = cameras();
    for camera in &mut cameras {
        camera.width = 1920;
        camera.height = if camera.id <= 3 { 1280 } else { 886 };
        camera.intrinsic[0] = 2000.0;
        camera.intrinsic[1] = 2000.0;
        camera.intrinsic[2] = 960.0;
        camera.intrinsic[3] = camera.height as f64 / 2.0;
    }
    let jpegs: Vec<Vec<u8>> = cameras
        .iter()
        .map(|c| textured_jpeg(c.width, c.height, c.id as u32))
        .collect();
    let mut lasers = vec![LaserSpec {
        id: 1,
        height: 64,
        width: 2650,
        inclinations: Some((0..64).map(|j| -0.31 + j as f64 * 0.0055).collect()),
        min: -0.31,
        max: 0.04,
        T_vehicle_from_laser: rigid(0.02, 0.0, 0.0, [1.43, 0.0, 2.18]),
    }];
    for (id, yaw, x, y) in [
        (2i8, 0.0, 4.07, 0.0),
        (3, 1.57, 3.2, 1.0),
        (4, -1.57, 3.2, -1.0),
        (5, std::f64::consts::PI, -1.1, 0.0),
    ] {
        lasers.push(LaserSpec {
            id,
            height: 200,
            width: 600,
            inclinations: None,
            min: -1.57,
            max: 0.52,
            T_vehicle_from_laser: rigid(yaw, 0.0, 0.0, [x, y, 0.7]),
        });
    }
    // Ranges in millimetre steps that differ from frame to frame, so that neither zlib nor
    // parquet's dictionaries find more repetition than in real scans.
    let range_image = |laser: &LaserSpec, k: usize| {
        let mut range = vec![0f32; laser.height * laser.width * 4];
        for row in 0..laser.height {
            for col in 0..laser.width {
                if (row * 7 + col * 3 + k).is_multiple_of(3) {
                    continue;
                }
                let hash = (row * 2_654_435_761 + col * 40_503 + k * 97) % 60_000;
                let at = (row * laser.width + col) * 4;
                range[at..at + 4].copy_from_slice(&[
                    5.0 + hash as f32 * 0.001,
                    (hash % 255) as f32,
                    0.1,
                    0.0,
                ]);
            }
        }
        range
    };
    let t0_micros = 1_550_000_000_000_000i64;
    let frames = (0..frames)
        .map(|k| {
            let t_s = k as f64 * 0.1;
            let pose = roll_pitch_yaw_xyz(&T_world_from_vehicle_of_pixel(t_s));
            FrameSpec {
                timestamp_micros: t0_micros + k as i64 * 100_000,
                T_world_from_vehicle: T_world_from_vehicle_at(t_s),
                images: cameras
                    .iter()
                    .zip(&jpegs)
                    .map(|(c, jpeg)| ImageSpec {
                        camera: c.id,
                        jpeg: unique_jpeg(jpeg, k),
                        T_world_from_vehicle: T_world_from_vehicle_at(t_s + 0.04),
                        pose_timestamp_s: t0_micros as f64 * 1e-6 + t_s + 0.04,
                    })
                    .collect(),
                lasers: lasers
                    .iter()
                    .map(|laser| LaserData {
                        laser: laser.id,
                        range: range_image(laser, k),
                        pixel_pose: (laser.id == 1)
                            .then(|| (0..laser.height * laser.width).flat_map(|_| pose).collect()),
                    })
                    .collect(),
            }
        })
        .collect();
    Segment {
        name: SEGMENT_NAME.to_string(),
        cameras,
        lasers,
        frames,
    }
}
