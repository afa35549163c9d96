//! `talo validate`: the manifest against `schemas/scene.schema.json`, then what a schema cannot
//! say: files exist with the declared sizes and stay inside the folder (links followed),
//! transforms are rigid, camera names are unique, every frame has one sample per camera, indices
//! and timestamps increase. Every problem is one line,
//! `path.to.field: what is wrong (expected …)`, and all of them are reported at once.

use std::collections::HashSet;
use std::path::Path;

use jsonschema::paths::LocationSegment;

use super::{MANIFEST, Scene};
use crate::error::{Error, Result};
use crate::geom::{Mat3, Rows4, is_rotation};

/// The scene schema, embedded so that the binary validates without the source tree.
pub const SCENE_SCHEMA: &str = include_str!("../../schemas/scene.schema.json");

/// Tolerance on `RᵀR = I`, `det R = 1` and the last row `0 0 0 1` of a rigid transform.
const RIGID_TOLERANCE: f64 = 1e-6;

/// Validates the scene folder and returns its manifest, or [`Error::Invalid`] with every problem.
pub fn validate_scene(scene_dir: &Path) -> Result<Scene> {
    let path = scene_dir.join(MANIFEST);
    let text = std::fs::read_to_string(&path)
        .map_err(|e| Error::input(&path, format!("cannot read the scene manifest: {e}")))?;
    let json: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| Error::input(&path, format!("not JSON: {e}")))?;
    let schema_problems = schema_problems(&json);
    if !schema_problems.is_empty() {
        return Err(Error::Invalid(schema_problems));
    }
    let scene: Scene = serde_json::from_value(json)
        .map_err(|e| Error::input(&path, format!("not a talo scene manifest: {e}")))?;
    // Links are followed from the folder's own real path, so that a scene reached through a link
    // is still itself.
    let root = scene_dir
        .canonicalize()
        .map_err(|e| Error::input(scene_dir, format!("cannot resolve the scene folder: {e}")))?;
    let problems = content_problems(&scene, &root);
    if problems.is_empty() {
        Ok(scene)
    } else {
        Err(Error::Invalid(problems))
    }
}

/// The JSON Schema's verdict, one line per violation.
pub(crate) fn schema_problems(json: &serde_json::Value) -> Vec<String> {
    let schema: serde_json::Value =
        serde_json::from_str(SCENE_SCHEMA).expect("the embedded schema is JSON");
    let validator =
        jsonschema::validator_for(&schema).expect("the embedded schema is a valid JSON Schema");
    validator
        .iter_errors(json)
        .map(|error| {
            let field = field_path(error.instance_path().iter());
            format!("{field}: {error} (expected by schemas/scene.schema.json)")
        })
        .collect()
}

fn field_path<'a>(segments: impl Iterator<Item = LocationSegment<'a>>) -> String {
    let mut path = String::new();
    for segment in segments {
        match segment {
            LocationSegment::Property(name) => {
                if !path.is_empty() {
                    path.push('.');
                }
                path.push_str(&name);
            }
            LocationSegment::Index(i) => path.push_str(&format!("[{i}]")),
        }
    }
    if path.is_empty() {
        "(manifest)".to_string()
    } else {
        path
    }
}

fn content_problems(scene: &Scene, scene_dir: &Path) -> Vec<String> {
    let mut problems = Vec::new();
    let mut names = HashSet::new();
    for (c, camera) in scene.cameras.iter().enumerate() {
        if let Some(why) = super::bad_camera_name(&camera.name) {
            problems.push(format!(
                "cameras[{c}].name: {:?} {why} (expected a plain name: it is a folder and a file name in scene and run folders)",
                camera.name
            ));
        }
        if !names.insert(camera.name.as_str()) {
            problems.push(format!(
                "cameras[{c}].name: duplicate camera name {:?} (expected unique names)",
                camera.name
            ));
        }
        check_rigid(
            &mut problems,
            &format!("cameras[{c}].T_ego_from_camera"),
            &camera.T_ego_from_camera,
        );
    }
    for (field, cameras) in [
        ("intrinsics", &scene.unknown.intrinsics),
        ("T_ego_from_camera", &scene.unknown.T_ego_from_camera),
    ] {
        for (i, name) in cameras.iter().enumerate() {
            if scene.camera(name).is_none() {
                problems.push(format!(
                    "unknown.{field}[{i}]: unknown camera {name:?} (expected one of the manifest's cameras)"
                ));
            }
        }
    }
    for (f, frame) in scene.frames.iter().enumerate() {
        let at = format!("frames[{f}]");
        if let Some(previous) = f.checked_sub(1).map(|p| &scene.frames[p]) {
            if frame.index <= previous.index {
                problems.push(format!(
                    "{at}.index: {} after {} (expected increasing frame indices)",
                    frame.index, previous.index
                ));
            }
            if frame.timestamp_ns <= previous.timestamp_ns {
                problems.push(format!(
                    "{at}.timestamp_ns: {} after {} (expected increasing timestamps)",
                    frame.timestamp_ns, previous.timestamp_ns
                ));
            }
        }
        check_rigid(
            &mut problems,
            &format!("{at}.T_world_from_ego"),
            &frame.T_world_from_ego,
        );
        check_samples(&mut problems, scene, scene_dir, f);
        if let Some(lidar) = &frame.lidar {
            let at = format!("{at}.lidar");
            check_rigid(
                &mut problems,
                &format!("{at}.T_world_from_ego"),
                &lidar.T_world_from_ego,
            );
            if lidar.fields.len() < 3 || lidar.fields[..3] != ["x", "y", "z"] {
                problems.push(format!(
                    "{at}.fields: {:?} (expected the first three fields x, y, z)",
                    lidar.fields
                ));
            }
            if let Some(why) = leaves_folder(scene_dir, &lidar.path) {
                problems.push(outside(&format!("{at}.path"), &lidar.path, &why));
                continue;
            }
            let expected = lidar.num_points.checked_mul(4 * lidar.fields.len() as u64);
            match std::fs::metadata(scene_dir.join(&lidar.path)) {
                _ if expected.is_none() => problems.push(format!(
                    "{at}.num_points: {} points × {} f32 fields is more bytes than a file can hold (expected the sweep's point count)",
                    lidar.num_points,
                    lidar.fields.len()
                )),
                Ok(meta) if Some(meta.len()) == expected => {}
                Ok(meta) => problems.push(format!(
                    "{at}.path: {} has {} bytes (expected {}: {} points × {} f32 fields)",
                    lidar.path,
                    meta.len(),
                    expected.unwrap_or_default(),
                    lidar.num_points,
                    lidar.fields.len()
                )),
                Err(_) => problems.push(format!(
                    "{at}.path: {} does not exist (expected a LiDAR sweep file)",
                    lidar.path
                )),
            }
        }
    }
    problems
}

fn check_samples(problems: &mut Vec<String>, scene: &Scene, scene_dir: &Path, f: usize) {
    let frame = &scene.frames[f];
    let mut seen = HashSet::new();
    for (s, sample) in frame.samples.iter().enumerate() {
        let at = format!("frames[{f}].samples[{s}]");
        let Some(camera) = scene.camera(&sample.camera) else {
            problems.push(format!(
                "{at}.camera: unknown camera {:?} (expected one of the manifest's cameras)",
                sample.camera
            ));
            continue;
        };
        if !seen.insert(sample.camera.as_str()) {
            problems.push(format!(
                "{at}.camera: a second sample of camera {:?} (expected one sample per camera)",
                sample.camera
            ));
        }
        if let Some(T) = &sample.T_world_from_ego {
            check_rigid(problems, &format!("{at}.T_world_from_ego"), T);
        }
        if let Some(why) = leaves_folder(scene_dir, &sample.image) {
            problems.push(outside(&format!("{at}.image"), &sample.image, &why));
            continue;
        }
        if let Some(depth) = &sample.depth
            && let Some(why) = leaves_folder(scene_dir, depth)
        {
            problems.push(outside(&format!("{at}.depth"), depth, &why));
            continue;
        }
        match image::ImageReader::open(scene_dir.join(&sample.image))
            .and_then(|r| r.with_guessed_format())
        {
            Err(_) => problems.push(format!(
                "{at}.image: {} does not exist (expected an image file)",
                sample.image
            )),
            Ok(reader) => match reader.into_dimensions() {
                Ok((w, h)) if (w, h) == (camera.width, camera.height) => {}
                Ok((w, h)) => problems.push(format!(
                    "{at}.image: {} is {w}×{h} (expected {}×{} as camera {:?} declares)",
                    sample.image, camera.width, camera.height, camera.name
                )),
                Err(e) => problems.push(format!(
                    "{at}.image: {} is not a readable image: {e} (expected JPEG or PNG)",
                    sample.image
                )),
            },
        }
        if let Some(depth) = &sample.depth
            && let Err(why) = check_depth_map(&scene_dir.join(depth), camera.height, camera.width)
        {
            problems.push(format!("{at}.depth: {depth} {why}"));
        }
    }
    for camera in &scene.cameras {
        if !seen.contains(camera.name.as_str()) {
            problems.push(format!(
                "frames[{f}].samples: no sample of camera {:?} (expected one sample per camera)",
                camera.name
            ));
        }
    }
}

/// The problem of a path that leaves the scene folder; the file is not looked at.
/// Why the scene file `relative` is not inside the scene folder `root` (a real path, links
/// resolved): absolute or with `..` ([`super::escapes_folder`]), or reached through a symbolic
/// link (the file's or a folder's on the way) that leads out of it. A missing file is not this
/// check's to report.
fn leaves_folder(root: &Path, relative: &str) -> Option<String> {
    if let Some(why) = super::escapes_folder(relative) {
        return Some(why.to_string());
    }
    let resolved = root.join(relative).canonicalize().ok()?;
    (!resolved.starts_with(root))
        .then(|| format!("leads to {} through a symbolic link", resolved.display()))
}

fn outside(at: &str, path: &str, why: &str) -> String {
    format!(
        "{at}: {path:?} {why} (expected a path relative to the scene folder and inside it; talo reads nothing outside the folders it is given)"
    )
}

fn check_depth_map(path: &Path, height: u32, width: u32) -> std::result::Result<(), String> {
    let file = std::fs::File::open(path)
        .map_err(|_| "does not exist (expected a .npy depth map)".to_string())?;
    let npy = npyz::NpyFile::new(std::io::BufReader::new(file))
        .map_err(|e| format!("is not a .npy file: {e}"))?;
    let expected_type = npyz::DType::Plain("<f4".parse().expect("a valid type string"));
    if npy.shape() != [height as u64, width as u64] || npy.dtype() != expected_type {
        return Err(format!(
            "has shape {:?} and type {} (expected f32 [{height}, {width}])",
            npy.shape(),
            npy.dtype().descr()
        ));
    }
    Ok(())
}

fn check_rigid(problems: &mut Vec<String>, at: &str, rows: &Rows4) {
    let rotation = Mat3::from_fn(|r, c| rows[r][c]);
    if !is_rotation(&rotation, RIGID_TOLERANCE) {
        problems.push(format!(
            "{at}: rotation block is not orthonormal with determinant 1 (expected a rigid transform, tolerance {RIGID_TOLERANCE:e})"
        ));
    }
    let last = rows[3];
    if last
        .iter()
        .zip([0.0, 0.0, 0.0, 1.0])
        .any(|(a, b)| (a - b).abs() > RIGID_TOLERANCE)
    {
        problems.push(format!(
            "{at}: last row is {last:?} (expected [0, 0, 0, 1])"
        ));
    }
}
