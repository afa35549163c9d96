//! `talo ingest nuscenes`: a nuScenes scene into a scene folder. The JSON tables of a version
//! (`DATAROOT/<version>/{scene,sample,sample_data,calibrated_sensor,ego_pose,sensor,log}.json`)
//! are loaded with serde, tokens kept as 128-bit numbers. A frame is a key frame (`sample`, 2 Hz)
//! and its key-frame `sample_data` per channel; the channel of a `sample_data` comes through
//! `calibrated_sensor → sensor`. Each camera image keeps its own timestamp and its own ego pose
//! (nuScenes gives one per `sample_data`); the frame's pose and time are those of its LIDAR_TOP
//! sweep (the sample's time), else of its reference camera's image.
//!
//! Conventions converted once, here: quaternions are `w x y z`; `calibrated_sensor` is sensor →
//! ego and `ego_pose` ego → global; camera frames are already OpenCV and images undistorted and
//! rectified (JPEG bytes copied as they are); times are microseconds. `LIDAR_TOP` `.pcd.bin` files
//! are raw little-endian f32 × 5 (`x y z intensity ring`) in the sensor frame and are written in the
//! ego frame of the key frame, optionally with the previous sweeps (`lidar_sweeps`) moved there
//! through their own ego poses, as the devkit's `from_file_multisweep` does.

use std::collections::HashMap;
use std::fmt;
use std::path::{Path, PathBuf};

use indicatif::ProgressBar;
use serde::Deserialize;
use serde::de::{self, Deserializer, Visitor};

use super::SceneOutput;
use crate::error::{Error, Result};
use crate::geom::{Mat3, Rigid3, Vec3, rotation_from_quat_wxyz};
use crate::scene::{
    self, Camera, CameraSample, Distortion, Frame, Intrinsics, LidarSample, SCHEMA_VERSION, Scene,
};

/// The six cameras in the paper's ring order, the default selection.
pub const RING_CAMERAS: [&str; 6] = [
    "CAM_FRONT",
    "CAM_FRONT_LEFT",
    "CAM_BACK_LEFT",
    "CAM_BACK",
    "CAM_BACK_RIGHT",
    "CAM_FRONT_RIGHT",
];

/// The LiDAR channel written as ground truth.
pub const LIDAR_CHANNEL: &str = "LIDAR_TOP";

/// Fields of a `.pcd.bin` record.
const PCD_FIELDS: usize = 5;

/// What to ingest. `Default`: the six ring cameras, the key-frame LiDAR sweep alone.
#[derive(Clone, Debug, PartialEq)]
pub struct NuscenesOptions {
    /// Camera channels in the scene's order; the first is the reference camera.
    pub cameras: Vec<String>,
    /// Write the LIDAR_TOP sweeps.
    pub lidar: bool,
    /// Sweeps per frame: the key frame's and the `lidar_sweeps − 1` before it.
    pub lidar_sweeps: u32,
}

impl Default for NuscenesOptions {
    fn default() -> Self {
        Self {
            cameras: RING_CAMERAS.map(String::from).to_vec(),
            lidar: true,
            lidar_sweeps: 1,
        }
    }
}

/// A record token: 32 hexadecimal digits.
#[derive(Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Token(u128);

impl fmt::Display for Token {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:032x}", self.0)
    }
}

impl fmt::Debug for Token {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Display::fmt(self, f)
    }
}

/// A token or `""` (the ends of `next`/`prev` chains).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Link(Option<Token>);

fn parse_token(text: &str) -> Option<Token> {
    (text.len() == 32 && text.bytes().all(|b| b.is_ascii_hexdigit()))
        .then(|| u128::from_str_radix(text, 16).ok().map(Token))
        .flatten()
}

struct TokenVisitor {
    empty_allowed: bool,
}

impl Visitor<'_> for TokenVisitor {
    type Value = Option<Token>;
    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a token of 32 hexadecimal digits")?;
        if self.empty_allowed {
            f.write_str(" or \"\"")?;
        }
        Ok(())
    }
    fn visit_str<E: de::Error>(self, text: &str) -> std::result::Result<Option<Token>, E> {
        if text.is_empty() && self.empty_allowed {
            return Ok(None);
        }
        parse_token(text)
            .map(Some)
            .ok_or_else(|| E::invalid_value(de::Unexpected::Str(text), &self))
    }
}

impl<'de> Deserialize<'de> for Token {
    fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        d.deserialize_str(TokenVisitor {
            empty_allowed: false,
        })?
        .ok_or_else(|| de::Error::custom("empty token"))
    }
}

impl<'de> Deserialize<'de> for Link {
    fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        d.deserialize_str(TokenVisitor {
            empty_allowed: true,
        })
        .map(Link)
    }
}

#[derive(Debug, Deserialize)]
struct SceneRecord {
    token: Token,
    name: String,
    #[serde(default)]
    description: String,
    log_token: Token,
    #[serde(default)]
    nbr_samples: u32,
    first_sample_token: Token,
}

#[derive(Debug, Deserialize)]
struct SampleRecord {
    token: Token,
    /// Microseconds.
    timestamp: i64,
    scene_token: Token,
    next: Link,
}

#[derive(Debug, Deserialize)]
struct SampleDataRecord {
    token: Token,
    sample_token: Token,
    ego_pose_token: Token,
    calibrated_sensor_token: Token,
    filename: String,
    #[serde(default)]
    width: u32,
    #[serde(default)]
    height: u32,
    /// Microseconds.
    timestamp: i64,
    is_key_frame: bool,
    prev: Link,
}

#[derive(Debug, Deserialize)]
struct CalibratedSensorRecord {
    token: Token,
    sensor_token: Token,
    translation: [f64; 3],
    /// w x y z.
    rotation: [f64; 4],
    #[serde(default)]
    camera_intrinsic: Vec<Vec<f64>>,
}

#[derive(Debug, Deserialize)]
struct EgoPoseRecord {
    token: Token,
    translation: [f64; 3],
    /// w x y z.
    rotation: [f64; 4],
}

#[derive(Debug, Deserialize)]
struct SensorRecord {
    token: Token,
    channel: String,
}

#[derive(Debug, Deserialize)]
struct LogRecord {
    token: Token,
    #[serde(default)]
    logfile: String,
    #[serde(default)]
    vehicle: String,
    #[serde(default)]
    date_captured: String,
    #[serde(default)]
    location: String,
}

/// One scene of a version, for `--list`.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct SceneSummary {
    pub name: String,
    pub description: String,
    pub samples: u32,
    /// The log's location (`singapore-onenorth`, …), empty when the log is unknown.
    pub location: String,
}

fn tables_dir(dataroot: &Path, version: &str) -> Result<PathBuf> {
    let dir = dataroot.join(version);
    if dir.is_dir() {
        Ok(dir)
    } else {
        Err(Error::input(
            &dir,
            format!(
                "no such folder (expected the nuScenes tables of --version {version} under {})",
                dataroot.display()
            ),
        ))
    }
}

fn load_table<T: for<'de> Deserialize<'de>>(dir: &Path, table: &str) -> Result<Vec<T>> {
    let path = dir.join(format!("{table}.json"));
    let bytes = std::fs::read(&path)
        .map_err(|e| Error::input(&path, format!("cannot read the {table} table: {e}")))?;
    serde_json::from_slice(&bytes).map_err(|e| {
        Error::input(
            &path,
            format!("not a nuScenes {table} table: {e} (expected a JSON array of {table} records)"),
        )
    })
}

fn by_token<T>(records: Vec<T>, token: impl Fn(&T) -> Token) -> HashMap<Token, T> {
    records.into_iter().map(|r| (token(&r), r)).collect()
}

/// The scenes of a version (from `scene.json` and `log.json` only), in table order.
pub fn list_scenes(dataroot: &Path, version: &str) -> Result<Vec<SceneSummary>> {
    let dir = tables_dir(dataroot, version)?;
    let scenes: Vec<SceneRecord> = load_table(&dir, "scene")?;
    let logs = by_token(load_table::<LogRecord>(&dir, "log")?, |l| l.token);
    Ok(scenes
        .into_iter()
        .map(|s| SceneSummary {
            location: logs
                .get(&s.log_token)
                .map(|l| l.location.clone())
                .unwrap_or_default(),
            name: s.name,
            description: s.description,
            samples: s.nbr_samples,
        })
        .collect())
}

/// The tables of one version, loaded once for any number of scenes.
pub struct Database {
    dataroot: PathBuf,
    dir: PathBuf,
    version: String,
    scenes: Vec<SceneRecord>,
    samples: HashMap<Token, SampleRecord>,
    sample_data: HashMap<Token, SampleDataRecord>,
    /// Key-frame sample_data tokens of each sample.
    key_frames: HashMap<Token, Vec<Token>>,
    calibrated_sensors: HashMap<Token, CalibratedSensorRecord>,
    ego_poses: HashMap<Token, EgoPoseRecord>,
    sensors: HashMap<Token, SensorRecord>,
    logs: HashMap<Token, LogRecord>,
}

impl Database {
    /// Loads the seven tables of `DATAROOT/<version>/`.
    pub fn load(dataroot: &Path, version: &str) -> Result<Self> {
        let dir = tables_dir(dataroot, version)?;
        let sample_data: Vec<SampleDataRecord> = load_table(&dir, "sample_data")?;
        let mut key_frames: HashMap<Token, Vec<Token>> = HashMap::new();
        for record in sample_data.iter().filter(|r| r.is_key_frame) {
            key_frames
                .entry(record.sample_token)
                .or_default()
                .push(record.token);
        }
        Ok(Self {
            dataroot: dataroot.to_path_buf(),
            version: version.to_string(),
            scenes: load_table(&dir, "scene")?,
            samples: by_token(load_table(&dir, "sample")?, |r: &SampleRecord| r.token),
            sample_data: by_token(sample_data, |r| r.token),
            key_frames,
            calibrated_sensors: by_token(
                load_table(&dir, "calibrated_sensor")?,
                |r: &CalibratedSensorRecord| r.token,
            ),
            ego_poses: by_token(load_table(&dir, "ego_pose")?, |r: &EgoPoseRecord| r.token),
            sensors: by_token(load_table(&dir, "sensor")?, |r: &SensorRecord| r.token),
            logs: by_token(load_table(&dir, "log")?, |r: &LogRecord| r.token),
            dir,
        })
    }

    /// The scene names, in table order.
    pub fn scene_names(&self) -> Vec<String> {
        self.scenes.iter().map(|s| s.name.clone()).collect()
    }

    fn table(&self, name: &str) -> PathBuf {
        self.dir.join(format!("{name}.json"))
    }

    /// An error about the record `token` of `table`.
    fn record_error(&self, table: &str, token: Token, what: impl fmt::Display) -> Error {
        Error::input(&self.table(table), format!("record {token}: {what}"))
    }

    /// A dangling reference: field `field` of record `token` of `table` names no record of
    /// `target`.
    fn dangling(
        &self,
        table: &str,
        token: Token,
        field: &str,
        value: Token,
        target: &str,
    ) -> Error {
        self.record_error(
            table,
            token,
            format!(
                "{field} {value} is not in {target}.json (expected a token of a {target} record)"
            ),
        )
    }

    fn calibrated_sensor(&self, sd: &SampleDataRecord) -> Result<&CalibratedSensorRecord> {
        self.calibrated_sensors
            .get(&sd.calibrated_sensor_token)
            .ok_or_else(|| {
                self.dangling(
                    "sample_data",
                    sd.token,
                    "calibrated_sensor_token",
                    sd.calibrated_sensor_token,
                    "calibrated_sensor",
                )
            })
    }

    /// The file of a `sample_data` record under the data root; a `filename` that would leave the
    /// data root (absolute, or with `..`) is refused.
    fn data_file(&self, sd: &SampleDataRecord) -> Result<PathBuf> {
        match scene::escapes_folder(&sd.filename) {
            None => Ok(self.dataroot.join(&sd.filename)),
            Some(why) => Err(self.record_error(
                "sample_data",
                sd.token,
                format!(
                    "filename {:?} {why} (expected a path relative to the data root, inside it)",
                    sd.filename
                ),
            )),
        }
    }

    fn channel(&self, sd: &SampleDataRecord) -> Result<&str> {
        let calibrated = self.calibrated_sensor(sd)?;
        self.sensors
            .get(&calibrated.sensor_token)
            .map(|s| s.channel.as_str())
            .ok_or_else(|| {
                self.dangling(
                    "calibrated_sensor",
                    calibrated.token,
                    "sensor_token",
                    calibrated.sensor_token,
                    "sensor",
                )
            })
    }

    fn T_world_from_ego(&self, sd: &SampleDataRecord) -> Result<Rigid3> {
        let pose = self.ego_poses.get(&sd.ego_pose_token).ok_or_else(|| {
            self.dangling(
                "sample_data",
                sd.token,
                "ego_pose_token",
                sd.ego_pose_token,
                "ego_pose",
            )
        })?;
        rigid(pose.translation, pose.rotation)
            .map_err(|e| self.record_error("ego_pose", pose.token, format!("rotation: {e}")))
    }

    fn T_ego_from_sensor(&self, sd: &SampleDataRecord) -> Result<Rigid3> {
        let calibrated = self.calibrated_sensor(sd)?;
        rigid(calibrated.translation, calibrated.rotation).map_err(|e| {
            self.record_error(
                "calibrated_sensor",
                calibrated.token,
                format!("rotation: {e}"),
            )
        })
    }

    /// The samples of a scene in time order, following `next` from `first_sample_token`.
    fn scene_samples(&self, scene: &SceneRecord) -> Result<Vec<&SampleRecord>> {
        let mut samples = Vec::new();
        let mut token = Some(scene.first_sample_token);
        let mut previous: Option<Token> = None;
        while let Some(current) = token {
            let sample = self.samples.get(&current).ok_or_else(|| match previous {
                None => self.dangling(
                    "scene",
                    scene.token,
                    "first_sample_token",
                    current,
                    "sample",
                ),
                Some(previous) => self.dangling("sample", previous, "next", current, "sample"),
            })?;
            if sample.scene_token != scene.token {
                break;
            }
            if samples.len() > self.samples.len() {
                return Err(self.record_error(
                    "sample",
                    current,
                    "the next chain loops (expected it to end with \"\")",
                ));
            }
            samples.push(sample);
            previous = Some(current);
            token = sample.next.0;
        }
        Ok(samples)
    }

    /// The key-frame sample_data of each channel of a sample.
    fn key_frames(&self, sample: &SampleRecord) -> Result<HashMap<&str, &SampleDataRecord>> {
        let mut channels = HashMap::new();
        for token in self.key_frames.get(&sample.token).into_iter().flatten() {
            let Some(sd) = self.sample_data.get(token) else {
                continue;
            };
            let channel = self.channel(sd)?;
            if let Some(other) = channels.insert(channel, sd) {
                return Err(self.record_error(
                    "sample",
                    sample.token,
                    format!(
                        "two {channel} key frames, sample_data {} and {} (expected one per channel)",
                        other.token, sd.token
                    ),
                ));
            }
        }
        Ok(channels)
    }

    /// Ingests the scene `name` into `scene_dir` and returns its manifest. `progress` counts
    /// key frames.
    pub fn ingest_scene(
        &self,
        name: &str,
        scene_dir: &Path,
        options: &NuscenesOptions,
        progress: &ProgressBar,
    ) -> Result<Scene> {
        check_options(options)?;
        let mut named = self.scenes.iter().filter(|s| s.name == name);
        let scene = named.next();
        if let (Some(first), Some(second)) = (scene, named.next()) {
            return Err(Error::input(
                &self.table("scene"),
                format!(
                    "two scenes named {name:?}, records {} and {} (expected unique names)",
                    first.token, second.token
                ),
            ));
        }
        let scene = scene.ok_or_else(|| {
            let names = self.scene_names();
            let shown: Vec<&str> = names.iter().take(12).map(String::as_str).collect();
            Error::input(
                &self.table("scene"),
                format!(
                    "no scene named {name:?} (expected one of {}{}; see --list)",
                    shown.join(", "),
                    if names.len() > shown.len() {
                        ", …"
                    } else {
                        ""
                    }
                ),
            )
        })?;
        let log = self.logs.get(&scene.log_token).ok_or_else(|| {
            self.dangling("scene", scene.token, "log_token", scene.log_token, "log")
        })?;
        let samples = self.scene_samples(scene)?;
        if samples.is_empty() {
            return Err(self.record_error(
                "scene",
                scene.token,
                "has no samples (expected key frames)",
            ));
        }
        progress.set_length(samples.len() as u64);
        let output = SceneOutput::create(scene_dir)?;
        let mut cameras: Vec<(Camera, Token)> = Vec::new();
        let mut frames = Vec::with_capacity(samples.len());
        for (index, sample) in samples.iter().enumerate() {
            let index = index as u32;
            let channels = self.key_frames(sample)?;
            let mut camera_samples = Vec::with_capacity(options.cameras.len());
            for (slot, channel) in options.cameras.iter().enumerate() {
                let sd = *channels.get(channel.as_str()).ok_or_else(|| {
                    self.record_error(
                        "sample",
                        sample.token,
                        format!("no key-frame sample_data of channel {channel} (expected one per camera)"),
                    )
                })?;
                if index == 0 {
                    cameras.push((self.camera(channel, sd)?, sd.calibrated_sensor_token));
                } else if cameras[slot].1 != sd.calibrated_sensor_token {
                    return Err(self.record_error(
                        "sample_data",
                        sd.token,
                        format!(
                            "calibrated_sensor_token {} differs from the scene's first {channel} image's {} (expected one calibration per camera and scene)",
                            sd.calibrated_sensor_token, cameras[slot].1
                        ),
                    ));
                }
                camera_samples.push(self.copy_image(&output, channel, index, sd)?);
            }
            let lidar_sd = channels.get(LIDAR_CHANNEL).copied();
            let reference_sd = match lidar_sd {
                Some(sd) => sd,
                None => channels
                    .get(options.cameras[0].as_str())
                    .copied()
                    .ok_or_else(|| {
                        self.record_error("sample", sample.token, "no key-frame sample_data")
                    })?,
            };
            let T_world_from_ego = self.T_world_from_ego(reference_sd)?;
            let lidar = match lidar_sd {
                Some(sd) if options.lidar => Some(self.write_sweeps(&output, index, sd, options)?),
                _ => None,
            };
            frames.push(Frame {
                index,
                timestamp_ns: sample.timestamp.saturating_mul(1000),
                T_world_from_ego: T_world_from_ego.to_rows(),
                samples: camera_samples,
                lidar,
            });
            progress.inc(1);
        }
        let parameters = serde_json::json!({
            "version": self.version,
            "dataroot": self.dataroot.display().to_string(),
            "scene_token": scene.token.to_string(),
            "description": scene.description,
            "log": {
                "logfile": log.logfile,
                "vehicle": log.vehicle,
                "date_captured": log.date_captured,
                "location": log.location,
            },
            "cameras": options.cameras,
            "lidar": frames.iter().any(|f| f.lidar.is_some()),
            "lidar_sweeps": options.lidar_sweeps,
        });
        let scene = Scene {
            schema_version: SCHEMA_VERSION,
            source: super::output::source("nuscenes", &scene.name, parameters),
            cameras: cameras.into_iter().map(|(camera, _)| camera).collect(),
            frames,
            unknown: Default::default(),
        };
        output.finish(&scene)?;
        Ok(scene)
    }

    fn camera(&self, channel: &str, sd: &SampleDataRecord) -> Result<Camera> {
        let calibrated = self.calibrated_sensor(sd)?;
        let K = &calibrated.camera_intrinsic;
        let k = |r: usize, c: usize| K.get(r).and_then(|row| row.get(c)).copied();
        let (Some(fx), Some(fy), Some(cx), Some(cy)) = (k(0, 0), k(1, 1), k(0, 2), k(1, 2)) else {
            return Err(self.record_error(
                "calibrated_sensor",
                calibrated.token,
                format!("camera_intrinsic {K:?} (expected the 3×3 matrix of camera {channel})"),
            ));
        };
        let intrinsics = Intrinsics { fx, fy, cx, cy };
        if !intrinsics.is_valid() {
            return Err(self.record_error(
                "calibrated_sensor",
                calibrated.token,
                format!(
                    "camera_intrinsic {K:?} (expected finite values and positive focal lengths, camera {channel})"
                ),
            ));
        }
        let (mut width, mut height) = (sd.width, sd.height);
        if width == 0 || height == 0 {
            let path = self.data_file(sd)?;
            (width, height) = image::image_dimensions(&path).map_err(|e| {
                Error::input(
                    &path,
                    format!(
                        "cannot read the image size: {e} (sample_data record {})",
                        sd.token
                    ),
                )
            })?;
        }
        Ok(Camera {
            name: channel.to_string(),
            width,
            height,
            intrinsics,
            distortion: Distortion::none(),
            T_ego_from_camera: self.T_ego_from_sensor(sd)?.to_rows(),
        })
    }

    fn copy_image(
        &self,
        output: &SceneOutput,
        channel: &str,
        index: u32,
        sd: &SampleDataRecord,
    ) -> Result<CameraSample> {
        let source = self.data_file(sd)?;
        let bytes = std::fs::read(&source).map_err(|e| {
            Error::input(
                &source,
                format!(
                    "cannot read the image of sample_data record {} ({}): {e}",
                    sd.token,
                    self.table("sample_data").display()
                ),
            )
        })?;
        let extension = Path::new(&sd.filename)
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase())
            .filter(|e| e == "png")
            .unwrap_or_else(|| "jpg".to_string());
        let image = scene::image_path(channel, index, &extension);
        output.write_bytes(&image, &bytes)?;
        Ok(CameraSample {
            camera: channel.to_string(),
            timestamp_ns: sd.timestamp.saturating_mul(1000),
            image,
            T_world_from_ego: Some(self.T_world_from_ego(sd)?.to_rows()),
            depth: None,
        })
    }

    /// The key-frame sweep `key` and up to `lidar_sweeps − 1` earlier ones, in the ego frame of
    /// the key frame.
    fn write_sweeps(
        &self,
        output: &SceneOutput,
        index: u32,
        key: &SampleDataRecord,
        options: &NuscenesOptions,
    ) -> Result<LidarSample> {
        let T_world_from_ego_key = self.T_world_from_ego(key)?;
        let T_ego_key_from_world = T_world_from_ego_key.inverse();
        let with_time = options.lidar_sweeps > 1;
        let mut records = Vec::new();
        let mut sd = key;
        for sweep in 0..options.lidar_sweeps {
            let T_ego_key_from_lidar = if sweep == 0 {
                self.T_ego_from_sensor(sd)?
            } else {
                T_ego_key_from_world * self.T_world_from_ego(sd)? * self.T_ego_from_sensor(sd)?
            };
            let time_lag_s = (key.timestamp - sd.timestamp) as f32 * 1e-6;
            let path = self.data_file(sd)?;
            let points = read_pcd_bin(&path, sd.token)?;
            records.reserve(points.len() / PCD_FIELDS * (PCD_FIELDS + with_time as usize));
            for point in points.chunks_exact(PCD_FIELDS) {
                let p = T_ego_key_from_lidar.transform_point(&Vec3::new(
                    point[0] as f64,
                    point[1] as f64,
                    point[2] as f64,
                ));
                records
                    .extend_from_slice(&[p.x as f32, p.y as f32, p.z as f32, point[3], point[4]]);
                if with_time {
                    records.push(time_lag_s);
                }
            }
            let Some(prev) = sd.prev.0 else {
                break;
            };
            if sweep + 1 < options.lidar_sweeps {
                sd = self.sample_data.get(&prev).ok_or_else(|| {
                    self.dangling("sample_data", sd.token, "prev", prev, "sample_data")
                })?;
            }
        }
        let mut fields: Vec<String> = ["x", "y", "z", "intensity", "ring"]
            .map(String::from)
            .to_vec();
        if with_time {
            fields.push("time_lag_s".into());
        }
        let path = scene::lidar_path(index);
        output.write_lidar(&path, &records)?;
        Ok(LidarSample {
            path,
            num_points: (records.len() / fields.len()) as u64,
            fields,
            timestamp_ns: key.timestamp.saturating_mul(1000),
            T_world_from_ego: T_world_from_ego_key.to_rows(),
        })
    }
}

/// Reads a LIDAR_TOP `.pcd.bin`: little-endian f32 × 5 per point.
fn read_pcd_bin(path: &Path, token: Token) -> Result<Vec<f32>> {
    let bytes = std::fs::read(path).map_err(|e| {
        Error::input(
            path,
            format!("cannot read the LiDAR sweep of sample_data record {token}: {e}"),
        )
    })?;
    if bytes.len() % (4 * PCD_FIELDS) != 0 {
        return Err(Error::input(
            path,
            format!(
                "{} bytes is not a whole number of 20-byte points (expected little-endian f32 × 5: x y z intensity ring)",
                bytes.len()
            ),
        ));
    }
    Ok(bytes
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect())
}

fn check_options(options: &NuscenesOptions) -> Result<()> {
    if options.cameras.is_empty() {
        return Err(Error::Input(
            "--cameras: no camera (expected at least one, e.g. CAM_FRONT)".into(),
        ));
    }
    for (i, camera) in options.cameras.iter().enumerate() {
        if options.cameras[..i].contains(camera) {
            return Err(Error::Input(format!(
                "--cameras: {camera} is listed twice (expected each camera once)"
            )));
        }
    }
    if options.lidar_sweeps == 0 {
        return Err(Error::Input(
            "--lidar-sweeps 0 (expected at least 1: the key frame's sweep)".into(),
        ));
    }
    Ok(())
}

/// A rigid transform from a translation and a `w x y z` quaternion, which must be of unit norm.
fn rigid(translation: [f64; 3], rotation_wxyz: [f64; 4]) -> std::result::Result<Rigid3, String> {
    let norm = rotation_wxyz.iter().map(|q| q * q).sum::<f64>().sqrt();
    if !(norm - 1.0).abs().lt(&1e-3) || translation.iter().any(|t| !t.is_finite()) {
        return Err(format!(
            "quaternion {rotation_wxyz:?} has norm {norm} (expected a unit quaternion w x y z and a finite translation)"
        ));
    }
    let R: Mat3 = rotation_from_quat_wxyz(rotation_wxyz);
    Ok(Rigid3::new(R, Vec3::from(translation)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_public_cam_front_rotation_looks_along_the_ego_x_axis() {
        // CAM_FRONT of log n015 (DESIGN.md §9): the OpenCV optical axis is ego +x.
        let T = rigid(
            [1.70079118954, 0.0159456324149, 1.51095763913],
            [
                0.4998015430569128,
                -0.5030316162024876,
                0.4997798114386805,
                -0.49737083824542755,
            ],
        )
        .unwrap();
        let optical_axis = T.rotation * Vec3::z();
        assert!(optical_axis.x > 0.99, "{optical_axis}");
        let down = T.rotation * Vec3::y();
        assert!(down.z < -0.99, "{down}");
    }

    #[test]
    fn tokens_are_32_hex_digits_and_links_may_be_empty() {
        let token: Token = serde_json::from_str("\"e3d495d4ac534d54b321f50006683844\"").unwrap();
        assert_eq!(token.to_string(), "e3d495d4ac534d54b321f50006683844");
        assert!(serde_json::from_str::<Token>("\"abc\"").is_err());
        assert_eq!(serde_json::from_str::<Link>("\"\"").unwrap(), Link(None));
    }
}
