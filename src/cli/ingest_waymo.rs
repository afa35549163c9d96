//! `talo ingest waymo`: its arguments and the call to `talo::ingest::waymo`.

use std::path::PathBuf;

use talo::ingest::waymo::{WaymoCamera, WaymoOptions};

use super::{progress_bar, say};

pub const EXAMPLES: &str = "Examples:
  talo ingest waymo waymo_open_dataset_v_2_0_1/training --segment 10023947602400723454_1120_000_1140_000 -o scenes/wod-10023
  talo ingest waymo segment-1024360143612057520_3580_000_3600_000_with_camera_labels.tfrecord -o scenes/wod-10243 --hz 2 --cameras FRONT,FRONT_LEFT,FRONT_RIGHT";

/// `talo ingest waymo`: a Waymo Open Dataset segment, v2 parquet components or a v1 TFRecord.
#[derive(clap::Args)]
pub struct WaymoArgs {
    /// A v2 folder holding the component folders (camera_image/, camera_calibration/,
    /// vehicle_pose/, optionally lidar/, lidar_calibration/, lidar_pose/), or a v1 .tfrecord file.
    #[arg(value_name = "DIR|FILE.tfrecord")]
    input: PathBuf,
    /// Scene folder to write (an earlier scene folder there is replaced once the new one is complete).
    #[arg(short, long, value_name = "SCENE_DIR")]
    output: PathBuf,
    /// v2: the segment (the components' file name), needed when the folder holds several; v1:
    /// checked against the file's context name.
    #[arg(long, value_name = "NAME")]
    segment: Option<String>,
    /// Frames per second to keep, a divisor of Waymo's 10 Hz (1, 2, 5 or 10): every 10/hz-th frame.
    #[arg(long, value_name = "HZ", default_value_t = WaymoOptions::default().hz)]
    hz: u32,
    /// Cameras in the scene's order, comma-separated; the first is the reference camera.
    #[arg(
        long,
        value_name = "NAMES",
        value_delimiter = ',',
        default_value = "FRONT,FRONT_LEFT,FRONT_RIGHT,SIDE_LEFT,SIDE_RIGHT"
    )]
    cameras: Vec<WaymoCamera>,
    /// Write no LiDAR sweeps (by default all five lasers, first return, in the ego frame).
    #[arg(long)]
    no_lidar: bool,
}

pub fn run(args: WaymoArgs, quiet: bool) -> talo::Result<()> {
    let options = WaymoOptions {
        segment: args.segment,
        hz: args.hz,
        cameras: args.cameras,
        lidar: !args.no_lidar,
    };
    let progress = progress_bar(quiet, "waymo");
    let scene = talo::ingest::waymo::ingest(&args.input, &args.output, &options, &progress)?;
    progress.finish_and_clear();
    say(
        quiet,
        &format!(
            "wrote {}: Waymo segment {}, {} cameras, {} frame(s), {} with LiDAR",
            args.output.display(),
            scene.source.id,
            scene.cameras.len(),
            scene.frames.len(),
            scene.frames.iter().filter(|f| f.lidar.is_some()).count()
        ),
    );
    Ok(())
}
