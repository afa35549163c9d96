//! `talo ingest nuscenes`: its arguments, the scene listing and the calls to
//! `talo::ingest::nuscenes`, one progress bar per scene.

use std::path::PathBuf;

use talo::ingest::nuscenes::{self, Database, NuscenesOptions};

use super::{progress_bar, say};

pub const EXAMPLES: &str = "Examples:
  talo ingest nuscenes /data/nuscenes --version v1.0-mini --list
  talo ingest nuscenes /data/nuscenes --version v1.0-mini --scene scene-0061 -o scenes/scene-0061
  talo ingest nuscenes /data/nuscenes --version v1.0-trainval --all-scenes -o scenes/ --lidar-sweeps 5";

/// `talo ingest nuscenes`: one scene, every scene, or the list of scenes of a version.
#[derive(clap::Args)]
pub struct NuscenesArgs {
    /// The nuScenes data root, holding <version>/ (the JSON tables), samples/ and sweeps/.
    #[arg(value_name = "DATAROOT")]
    dataroot: PathBuf,
    /// Table version, the folder under DATAROOT: v1.0-mini, v1.0-trainval, …
    #[arg(long, value_name = "VERSION", default_value = "v1.0-mini")]
    version: String,
    /// The scene to ingest, e.g. scene-0061.
    #[arg(long, value_name = "NAME", required_unless_present_any = ["all_scenes", "list"], conflicts_with_all = ["all_scenes", "list"])]
    scene: Option<String>,
    /// Ingest every scene of the version, each into OUTPUT/<scene name>.
    #[arg(long, conflicts_with = "list")]
    all_scenes: bool,
    /// Print the scenes of the version on stdout (name, key frames, location, description), one per line.
    #[arg(long)]
    list: bool,
    /// Scene folder to write; with --all-scenes the folder of the scene folders.
    #[arg(
        short,
        long,
        value_name = "SCENE_DIR",
        required_unless_present = "list"
    )]
    output: Option<PathBuf>,
    /// Camera channels in the scene's order, comma-separated; the first is the reference camera.
    #[arg(
        long,
        value_name = "CHANNELS",
        value_delimiter = ',',
        default_value = "CAM_FRONT,CAM_FRONT_LEFT,CAM_BACK_LEFT,CAM_BACK,CAM_BACK_RIGHT,CAM_FRONT_RIGHT"
    )]
    cameras: Vec<String>,
    /// LIDAR_TOP sweeps per frame: the key frame's and the N−1 before it, moved into the key
    /// frame's ego frame (adds a time_lag_s field when N > 1).
    #[arg(long, value_name = "N", default_value_t = NuscenesOptions::default().lidar_sweeps)]
    lidar_sweeps: u32,
    /// Write no LiDAR sweeps.
    #[arg(long)]
    no_lidar: bool,
}

pub fn run(args: NuscenesArgs, quiet: bool) -> talo::Result<()> {
    if args.list {
        for scene in nuscenes::list_scenes(&args.dataroot, &args.version)? {
            println!(
                "{}\t{}\t{}\t{}",
                scene.name, scene.samples, scene.location, scene.description
            );
        }
        return Ok(());
    }
    let Some(output) = args.output else {
        return Err(talo::Error::Input(
            "-o/--output is required (expected the scene folder to write)".into(),
        ));
    };
    let options = NuscenesOptions {
        cameras: args.cameras,
        lidar: !args.no_lidar,
        lidar_sweeps: args.lidar_sweeps,
    };
    let database = Database::load(&args.dataroot, &args.version)?;
    let scenes: Vec<(String, PathBuf)> = match args.scene {
        Some(name) => vec![(name, output)],
        None => database
            .scene_names()
            .into_iter()
            .map(|name| {
                let dir = output.join(&name);
                (name, dir)
            })
            .collect(),
    };
    for (name, scene_dir) in scenes {
        let progress = progress_bar(quiet, &name);
        let scene = database.ingest_scene(&name, &scene_dir, &options, &progress)?;
        progress.finish_and_clear();
        say(
            quiet,
            &format!(
                "wrote {}: nuScenes {name}, {} cameras, {} frame(s), {} with LiDAR",
                scene_dir.display(),
                scene.cameras.len(),
                scene.frames.len(),
                scene.frames.iter().filter(|f| f.lidar.is_some()).count()
            ),
        );
    }
    Ok(())
}
