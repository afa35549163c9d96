//! `talo ingest mcap`: its arguments, the call to `talo::ingest::mcap`, and the `--list` table.

use std::path::PathBuf;

use talo::ingest::Rate;
use talo::ingest::mcap::{McapOptions, TopicListing};

use super::{progress_bar, say};

pub const EXAMPLES: &str = "Examples:
  talo ingest mcap drive.mcap --list
  talo ingest mcap drive.mcap -o scenes/drive --topics /cam_front/image,/cam_left/image,/cam_right/image
  talo ingest mcap nuscenes-0061.mcap -o scenes/n0061 --hz 2 --tolerance-ms 40 --world-frame map --base-frame base_link";

/// `talo ingest mcap`: a Foxglove (protobuf) or ROS 2 (CDR) recording.
#[derive(clap::Args)]
pub struct McapArgs {
    /// The MCAP recording.
    #[arg(value_name = "FILE.mcap")]
    input: PathBuf,
    /// Scene folder to write (an earlier scene folder there is replaced once the new one is complete).
    #[arg(
        short,
        long,
        value_name = "SCENE_DIR",
        required_unless_present = "list"
    )]
    output: Option<PathBuf>,
    /// Print the recording's topics (schema, encoding, message count, rate, what talo reads) and
    /// write nothing.
    #[arg(long, conflicts_with = "output")]
    list: bool,
    /// With --list: print the topics as JSON.
    #[arg(long, requires = "list")]
    json: bool,
    /// Image topics, comma-separated, one camera each, the reference camera first (default:
    /// every foxglove.CompressedImage / sensor_msgs/msg/CompressedImage topic, in name order).
    #[arg(long, value_name = "TOPICS", value_delimiter = ',')]
    topics: Vec<String>,
    /// Frames per second to keep: the reference camera's first image of every 1/HZ-second
    /// interval, or `all`.
    #[arg(
        long,
        visible_alias = "fps",
        value_name = "HZ|all",
        default_value = "2"
    )]
    hz: Rate,
    /// Largest time difference between a frame's reference image and another camera's image, ms;
    /// frames lacking a camera within it are dropped.
    #[arg(long, value_name = "MS", default_value_t = McapOptions::default().tolerance_ms)]
    tolerance_ms: f64,
    /// TF frame of the world for the ego poses (default: the first of map, world, odom in the tree).
    #[arg(long, value_name = "FRAME")]
    world_frame: Option<String>,
    /// TF frame of the vehicle (default: the first of base_link, base_footprint, base in the tree).
    #[arg(long, value_name = "FRAME")]
    base_frame: Option<String>,
}

pub fn run(args: McapArgs, quiet: bool) -> talo::Result<()> {
    if args.list {
        let progress = progress_bar(quiet, "mcap");
        let topics = talo::ingest::mcap::list(&args.input, &progress)?;
        progress.finish_and_clear();
        if args.json {
            let json = serde_json::to_string_pretty(&topics)
                .map_err(|e| talo::Error::Failed(format!("cannot serialise the listing: {e}")))?;
            println!("{json}");
        } else {
            print!("{}", table(&topics));
        }
        return Ok(());
    }
    let Some(output) = args.output else {
        return Err(talo::Error::Input(
            "talo ingest mcap: give -o SCENE_DIR (or --list)".into(),
        ));
    };
    let options = McapOptions {
        topics: args.topics,
        rate: args.hz,
        tolerance_ms: args.tolerance_ms,
        world_frame: args.world_frame,
        base_frame: args.base_frame,
    };
    let progress = progress_bar(quiet, "mcap");
    let ingested = talo::ingest::mcap::ingest(&args.input, &output, &options, &progress)?;
    progress.finish_and_clear();
    let scene = &ingested.scene;
    for note in &ingested.notes {
        say(quiet, &format!("note: {note}"));
    }
    say(
        quiet,
        &format!(
            "wrote {}: {} cameras ({}), {} frames",
            output.display(),
            scene.cameras.len(),
            scene
                .cameras
                .iter()
                .map(|c| c.name.as_str())
                .collect::<Vec<_>>()
                .join(", "),
            scene.frames.len()
        ),
    );
    Ok(())
}

/// The `--list` table: one line per topic, columns aligned.
fn table(topics: &[TopicListing]) -> String {
    let rows: Vec<[String; 6]> = topics
        .iter()
        .map(|t| {
            [
                t.topic.clone(),
                t.schema.clone().unwrap_or_else(|| "(no schema)".into()),
                t.message_encoding.clone(),
                t.messages.to_string(),
                t.rate_hz.map_or("-".into(), |hz| format!("{hz:.2}")),
                t.read_as.unwrap_or("skipped").to_string(),
            ]
        })
        .collect();
    let header = [
        "topic",
        "schema",
        "encoding",
        "messages",
        "rate_hz",
        "talo_reads",
    ]
    .map(String::from);
    let mut widths = header.clone().map(|h| h.len());
    for row in &rows {
        for (w, cell) in widths.iter_mut().zip(row) {
            *w = (*w).max(cell.chars().count());
        }
    }
    let mut text = String::new();
    for row in std::iter::once(&header).chain(&rows) {
        let cells: Vec<String> = row
            .iter()
            .zip(widths)
            .map(|(cell, w)| format!("{cell:<w$}"))
            .collect();
        text.push_str(cells.join("  ").trim_end());
        text.push('\n');
    }
    text
}
