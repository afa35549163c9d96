//! Video files decoded by the `ffmpeg` program (any container and codec it reads: mp4, mov, mkv;
//! H.264, HEVC, AV1…). One run seeks to `--start`, reads `--duration`, keeps the frames at the rate
//! with a `select` filter, logs each kept frame's presentation time with `showinfo`, resizes with
//! `scale` and writes high-quality JPEGs. Frame times are the stream's own (`-copyts`: a stream
//! that starts at 10 s gives frames from 10 s, so they line up with the other sensors of the
//! recording; variable-rate phone videos keep their real timing), `--start` counts from the
//! stream's start, and ffmpeg applies the rotation metadata.

use std::path::{Path, PathBuf};
use std::process::Command;

use super::Resize;
use crate::error::{Error, Result};
use crate::ingest::Rate;

/// The frames ffmpeg wrote, in time order.
pub(super) struct Extracted {
    pub frames: Vec<ExtractedFrame>,
    /// Size of the decoded (and rotated) video before `scale`, pixels.
    pub input_size: (u32, u32),
}

pub(super) struct ExtractedFrame {
    pub path: PathBuf,
    /// Presentation time, the stream's own, ns.
    pub timestamp_ns: i64,
}

/// Decodes the frames of `video` to keep into JPEGs in the new folder `into`.
pub(super) fn extract(
    video: &Path,
    into: &Path,
    rate: Rate,
    start_s: f64,
    duration_s: Option<f64>,
    resize: Option<Resize>,
) -> Result<Extracted> {
    std::fs::create_dir_all(into).map_err(|e| Error::io(into, "cannot create folder", &e))?;
    let mut filters: Vec<String> = Vec::new();
    if let Some(select) = rate.ffmpeg_select() {
        filters.push(format!("select='{select}'"));
    }
    filters.push("showinfo".into());
    if let Some(r) = resize {
        filters.push(format!(
            "scale={}:{}",
            r.width,
            r.height.map_or("-1".to_string(), |h| h.to_string())
        ));
    }
    let mut command = Command::new("ffmpeg");
    command.args([
        "-hide_banner",
        "-nostdin",
        "-nostats",
        "-v",
        "info",
        "-copyts",
    ]);
    if start_s > 0.0 {
        command.args(["-ss", &format!("{start_s}")]);
    }
    if let Some(d) = duration_s {
        command.args(["-t", &format!("{d}")]);
    }
    command
        .arg("-i")
        .arg(video)
        .args(["-map", "0:v:0", "-vf", &filters.join(",")])
        .args([
            "-fps_mode",
            "passthrough",
            "-q:v",
            "2",
            "-start_number",
            "0",
        ])
        .args(["-f", "image2"])
        .arg(into.join("%08d.jpg"));
    let output = command.output().map_err(|e| {
        if e.kind() == std::io::ErrorKind::NotFound {
            Error::input(
                video,
                "cannot decode the video: the ffmpeg program is not on PATH (expected ffmpeg installed, e.g. `apt-get install ffmpeg`, or a folder of frames instead)",
            )
        } else {
            Error::input(video, format!("cannot run ffmpeg: {e}"))
        }
    })?;
    let log = String::from_utf8_lossy(&output.stderr);
    if !output.status.success() {
        let tail: Vec<&str> = log.lines().rev().take(5).collect();
        return Err(Error::input(
            video,
            format!(
                "ffmpeg could not decode it ({}): {} (expected a video file ffmpeg reads)",
                output.status,
                tail.into_iter().rev().collect::<Vec<_>>().join(" | ")
            ),
        ));
    }
    let shown = parse_showinfo(&log).map_err(|why| {
        Error::Failed(format!(
            "{}: cannot read ffmpeg's frame log: {why}",
            video.display()
        ))
    })?;
    let mut frames = Vec::with_capacity(shown.frames.len());
    for (k, shown_frame) in shown.frames.iter().enumerate() {
        let path = into.join(format!("{k:08}.jpg"));
        if !path.is_file() {
            return Err(Error::Failed(format!(
                "{}: ffmpeg logged {} frames but did not write {} (expected one JPEG per frame)",
                video.display(),
                shown.frames.len(),
                path.display()
            )));
        }
        frames.push(ExtractedFrame {
            path,
            timestamp_ns: shown_frame.pts_ns,
        });
    }
    let input_size = shown.frames.first().map(|f| f.size).unwrap_or((0, 0));
    if frames.is_empty() {
        return Err(Error::input(
            video,
            format!(
                "no video frames from {start_s} s{} (expected --start/--duration within the video)",
                duration_s.map_or(String::new(), |d| format!(" for {d} s"))
            ),
        ));
    }
    Ok(Extracted { frames, input_size })
}

struct Shown {
    frames: Vec<ShownFrame>,
}

struct ShownFrame {
    /// Presentation time from the seek point, ns.
    pts_ns: i64,
    /// Frame size as showinfo saw it, pixels.
    size: (u32, u32),
}

/// The `showinfo` lines of an ffmpeg log: `config in time_base: N/D, …` and then per frame
/// `n: 0 pts: 2048 pts_time:0.2 … s:64x48 …`.
fn parse_showinfo(log: &str) -> std::result::Result<Shown, String> {
    let mut time_base: Option<(i128, i128)> = None;
    let mut frames = Vec::new();
    for line in log.split(['\n', '\r']) {
        let Some(at) = line.find("Parsed_showinfo") else {
            continue;
        };
        let line = &line[at..];
        if let Some(rest) = line.split("config in time_base:").nth(1) {
            let fraction = rest.trim_start().split([',', ' ']).next().unwrap_or("");
            let (n, d) = fraction
                .split_once('/')
                .and_then(|(n, d)| Some((n.parse::<i128>().ok()?, d.parse::<i128>().ok()?)))
                .filter(|&(n, d)| n > 0 && d > 0)
                .ok_or_else(|| format!("time base {fraction:?} (expected N/D)"))?;
            time_base = Some((n, d));
        } else if line.contains(" n:") && line.contains(" pts:") {
            let (n, d) = time_base.ok_or("a frame before the time base")?;
            let pts_text = field_after(line, " pts:");
            let pts: i128 = pts_text.parse().map_err(|_| {
                format!(
                    "frame {} has pts {pts_text:?} (expected an integer)",
                    frames.len()
                )
            })?;
            let size_text = field_after(line, " s:");
            let size = size_text
                .split_once('x')
                .and_then(|(w, h)| Some((w.parse().ok()?, h.parse().ok()?)))
                .ok_or_else(|| format!("frame size {size_text:?} (expected WxH)"))?;
            let pts_ns = pts * n * 1_000_000_000 / d;
            frames.push(ShownFrame {
                pts_ns: pts_ns as i64,
                size,
            });
        }
    }
    Ok(Shown { frames })
}

/// The token after `key` in a showinfo line, whose values may be padded with spaces.
fn field_after<'a>(line: &'a str, key: &str) -> &'a str {
    line.split_once(key)
        .map(|(_, rest)| rest.trim_start().split(' ').next().unwrap_or(""))
        .unwrap_or("")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn showinfo_lines_give_exact_frame_times_and_sizes() {
        let log = "Input #0, mov,mp4 from 't.mp4':\n\
            [Parsed_showinfo_1 @ 0x5627] config in time_base: 1/10240, frame_rate: 10/1\n\
            [Parsed_showinfo_1 @ 0x5627] config out time_base: 0/0, frame_rate: 0/0\n\
            [Parsed_showinfo_1 @ 0x5627] n:   0 pts:      0 pts_time:0       pos:     1881 fmt:yuv420p sar:1/1 s:64x48 i:P iskey:0\n\
            [Parsed_showinfo_1 @ 0x5627] color_range:unknown color_space:unknown\n\
            frame=    1 fps=0.0 q=0.0 size=N/A\r[Parsed_showinfo_1 @ 0x5627] n:   1 pts:   2048 pts_time:0.2 pos: 1958 fmt:yuv420p sar:1/1 s:64x48 i:P\n";
        let shown = parse_showinfo(log).unwrap();
        let times: Vec<i64> = shown.frames.iter().map(|f| f.pts_ns).collect();
        assert_eq!(times, vec![0, 200_000_000]);
        assert_eq!(shown.frames[1].size, (64, 48));
    }

    #[test]
    fn a_frame_without_a_time_base_is_an_error() {
        assert!(parse_showinfo("[Parsed_showinfo_0 @ 0x1] n: 0 pts: 0 s:2x2").is_err());
    }
}
