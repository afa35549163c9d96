//! `talo ingest video`: its arguments and the call to `talo::ingest::video`.

use std::path::PathBuf;

use talo::ingest::Rate;
use talo::ingest::video::{Resize, VideoOptions};
use talo::scene::Intrinsics;

use super::{progress_bar, say};

pub const EXAMPLES: &str = "Examples:
  talo ingest video drive.mp4 -o scenes/drive --hz 2 --fov-deg 70
  talo ingest video dashcam_frames/ -o scenes/dashcam --input-fps 10 --start 30 --duration 20 --resize 640
  talo ingest video --multi rig_frames/ -o scenes/rig --camera front --intrinsics 1266.4,1266.4,816.3,491.5";

/// `talo ingest video`: a folder of frames, a video file (through ffmpeg), or several
/// synchronised cameras, without calibration or poses.
#[derive(clap::Args)]
pub struct VideoArgs {
    /// A folder of JPEG/PNG frames (natural name order: frame2 before frame10) or a video file
    /// (mp4, mov, mkv…, decoded by the ffmpeg program).
    #[arg(value_name = "FOLDER|VIDEO", required_unless_present = "multi")]
    input: Option<PathBuf>,
    /// Several synchronised cameras: a folder with one sub-folder of frames per camera (named
    /// after it), the i-th image of each taken at the same time.
    #[arg(long, value_name = "DIR", conflicts_with = "input")]
    multi: Option<PathBuf>,
    /// Scene folder to write (an earlier scene folder there is replaced once the new one is complete).
    #[arg(short, long, value_name = "SCENE_DIR")]
    output: PathBuf,
    /// Camera name (default cam0); with --multi, the reference camera (default: the first
    /// sub-folder).
    #[arg(long, value_name = "NAME")]
    camera: Option<String>,
    /// Frames per second to keep: the first image of every 1/HZ-second interval, or `all`.
    #[arg(
        long,
        visible_alias = "fps",
        value_name = "HZ|all",
        default_value = "2"
    )]
    hz: Rate,
    /// Frame rate of a folder of frames, Hz: image i is at i/FPS seconds.
    #[arg(long, value_name = "FPS", default_value_t = VideoOptions::default().folder_fps)]
    input_fps: f64,
    /// Start of the kept time range, seconds from the first frame.
    #[arg(long, value_name = "S", default_value_t = 0.0)]
    start: f64,
    /// Length of the kept time range, seconds (default: to the end).
    #[arg(long, value_name = "S")]
    duration: Option<f64>,
    /// Store the images at this size: WIDTH (keeping the aspect ratio) or WIDTHxHEIGHT.
    #[arg(long, value_name = "W|WxH")]
    resize: Option<Resize>,
    /// Intrinsics of the input images in pixels, fx,fy,cx,cy (scaled with --resize).
    #[arg(long, value_name = "FX,FY,CX,CY", value_parser = parse_intrinsics, conflicts_with = "fov_deg")]
    intrinsics: Option<Intrinsics>,
    /// Horizontal field of view in degrees (square pixels, centred principal point). Without it
    /// or --intrinsics the intrinsics are marked unknown (the model estimates them).
    #[arg(long, value_name = "DEG")]
    fov_deg: Option<f64>,
}

fn parse_intrinsics(text: &str) -> Result<Intrinsics, String> {
    let values: Vec<f64> = text
        .split(',')
        .map(|v| v.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("{text:?} is not four numbers (expected fx,fy,cx,cy)"))?;
    match values[..] {
        [fx, fy, cx, cy] => Ok(Intrinsics { fx, fy, cx, cy }),
        _ => Err(format!(
            "{text:?} has {} values (expected four: fx,fy,cx,cy)",
            values.len()
        )),
    }
}

pub fn run(args: VideoArgs, quiet: bool) -> talo::Result<()> {
    let multi = args.multi.is_some();
    let Some(input) = args.multi.or(args.input) else {
        return Err(talo::Error::Input(
            "talo ingest video: give a FOLDER|VIDEO or --multi DIR".into(),
        ));
    };
    let options = VideoOptions {
        multi,
        camera: args.camera,
        rate: args.hz,
        folder_fps: args.input_fps,
        start_s: args.start,
        duration_s: args.duration,
        resize: args.resize,
        intrinsics: args.intrinsics,
        fov_deg: args.fov_deg,
    };
    let progress = progress_bar(quiet, "video");
    let ingested = talo::ingest::video::ingest(&input, &args.output, &options, &progress)?;
    let scene = &ingested.scene;
    progress.finish_and_clear();
    let names: Vec<&str> = scene.cameras.iter().map(|c| c.name.as_str()).collect();
    say(
        quiet,
        &format!(
            "wrote {}: {} camera{} ({}), {} frames ({}){}",
            args.output.display(),
            names.len(),
            if names.len() == 1 { "" } else { "s" },
            names.join(", "),
            scene.frames.len(),
            ingested.sampling,
            if scene.unknown.intrinsics.is_empty() {
                ""
            } else {
                "; intrinsics unknown (a prior is stored)"
            }
        ),
    );
    Ok(())
}
