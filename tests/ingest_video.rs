//! `talo ingest video`: folders of frames in natural name order, rates and time ranges, several
//! synchronised cameras, intrinsics marked unknown unless given; synthetic frames encoded to mp4
//! by ffmpeg come back with the right frame count and timing; an unreadable image, a missing
//! input and a missing ffmpeg fail with exit 2, naming them, and leave no scene folder.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use common::{describe, scratch, talo};
use talo::scene::{Scene, T_EGO_FROM_CAMERA_UNKNOWN};

/// Whether the ffmpeg program runs. When the test oracles are required (`TALO_REQUIRE_ORACLES=1`,
/// set by tools/test.sh, whose CI installs ffmpeg) a missing one fails the test; otherwise the
/// test is skipped with a message.
fn ffmpeg_available() -> bool {
    let found = Command::new("ffmpeg")
        .arg("-version")
        .output()
        .is_ok_and(|o| o.status.success());
    if !found {
        assert!(
            std::env::var("TALO_REQUIRE_ORACLES").is_err(),
            "the ffmpeg program is required (apt-get install ffmpeg; .ci/run installs it)"
        );
        eprintln!("skipped: the ffmpeg program is not installed");
    }
    found
}

fn ingest(args: &[&str]) -> Output {
    let mut all = vec!["-q", "ingest", "video"];
    all.extend_from_slice(args);
    talo(&all)
}

/// A `width × height` PNG of one colour.
fn write_png(path: &Path, width: u32, height: u32, shade: u8) {
    image::RgbImage::from_pixel(width, height, image::Rgb([shade, 255 - shade, shade / 2]))
        .save(path)
        .unwrap();
}

/// A folder of `count` frames named `frame<i>.png` (no zero padding), shade 10·i.
fn frame_folder(dir: &Path, count: usize) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    for i in 0..count {
        write_png(&dir.join(format!("frame{i}.png")), 16, 12, 10 * i as u8);
    }
    dir.to_path_buf()
}

fn validates(scene_dir: &Path) {
    let output = talo(&["validate", scene_dir.to_str().unwrap()]);
    assert!(output.status.success(), "{}", describe(&output));
}

/// The run failed with exit code 2, naming `needles`, and left nothing beside `out`.
fn assert_refused(output: &Output, needles: &[&str], out: &Path) {
    assert_eq!(output.status.code(), Some(2), "{}", describe(output));
    let stderr = String::from_utf8_lossy(&output.stderr);
    for needle in needles {
        assert!(stderr.contains(needle), "expected {needle:?} in: {stderr}");
    }
    assert!(!out.exists(), "{} was left behind", out.display());
    let leftovers: Vec<String> = std::fs::read_dir(out.parent().unwrap())
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|name| name.starts_with('.'))
        .collect();
    assert!(leftovers.is_empty(), "partial folders left: {leftovers:?}");
}

#[test]
fn frame_folder_is_read_in_natural_order_with_unknowns_marked() {
    let dir = scratch("ingest-video-natural");
    let frames = frame_folder(&dir.join("frames"), 11);
    std::fs::write(frames.join("notes.txt"), "not a frame").unwrap();
    let out = dir.join("scene");
    let output = ingest(&[
        frames.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--hz",
        "all",
        "--input-fps",
        "10",
    ]);
    assert!(output.status.success(), "{}", describe(&output));
    let scene = Scene::read(&out).unwrap();
    assert_eq!(scene.source.dataset, "video");
    assert_eq!(scene.frames.len(), 11);
    for (i, frame) in scene.frames.iter().enumerate() {
        // frame2 comes before frame10: image i is the source's frame<i>.png, byte for byte.
        let stored = std::fs::read(out.join(&frame.samples[0].image)).unwrap();
        let source = std::fs::read(frames.join(format!("frame{i}.png"))).unwrap();
        assert!(stored == source, "frame {i} is not frame{i}.png");
        assert_eq!(frame.timestamp_ns, i as i64 * 100_000_000);
    }
    let camera = &scene.cameras[0];
    assert_eq!(
        (camera.name.as_str(), camera.width, camera.height),
        ("cam0", 16, 12)
    );
    assert!(
        (camera.intrinsics.fx - 1.2 * 16.0).abs() < 1e-12,
        "the prior focal length"
    );
    assert_eq!((camera.intrinsics.cx, camera.intrinsics.cy), (7.5, 5.5));
    assert_eq!(camera.T_ego_from_camera, T_EGO_FROM_CAMERA_UNKNOWN);
    assert_eq!(scene.unknown.intrinsics, ["cam0"]);
    assert_eq!(scene.unknown.T_ego_from_camera, ["cam0"]);
    assert!(scene.unknown.T_world_from_ego);
    validates(&out);

    // The validator checks that the cameras marked unknown are cameras of the scene.
    let manifest = out.join("scene.json");
    let mut json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&manifest).unwrap()).unwrap();
    json["unknown"]["intrinsics"] = serde_json::json!(["nope"]);
    std::fs::write(&manifest, serde_json::to_vec(&json).unwrap()).unwrap();
    let output = talo(&["validate", out.to_str().unwrap()]);
    assert_eq!(output.status.code(), Some(2), "{}", describe(&output));
    assert!(
        String::from_utf8_lossy(&output.stderr)
            .contains("unknown.intrinsics[0]: unknown camera \"nope\""),
        "{}",
        describe(&output)
    );
}

#[test]
fn the_summary_says_what_frame_rate_was_assumed_and_what_was_dropped() {
    let dir = scratch("ingest-video-summary");
    let frames = frame_folder(&dir.join("frames"), 16);
    let out = dir.join("scene");
    let output = talo(&[
        "ingest",
        "video",
        frames.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ]);
    assert!(output.status.success(), "{}", describe(&output));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains(
            "2 frames (16 images at 30 fps (--input-fps) span 0.53 s; kept 2 frames at 2 Hz (--hz))"
        ),
        "{stderr}"
    );
}

#[test]
fn rate_range_resize_and_field_of_view_apply_to_a_folder() {
    let dir = scratch("ingest-video-options");
    let frames = frame_folder(&dir.join("frames"), 10);
    let out = dir.join("scene");
    let output = ingest(&[
        frames.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--camera",
        "dash",
        "--input-fps",
        "10",
        "--fps",
        "5",
        "--start",
        "0.2",
        "--duration",
        "0.6",
        "--resize",
        "8",
        "--fov-deg",
        "90",
    ]);
    assert!(output.status.success(), "{}", describe(&output));
    let scene = Scene::read(&out).unwrap();
    let times: Vec<i64> = scene.frames.iter().map(|f| f.timestamp_ns).collect();
    assert_eq!(times, [200_000_000, 400_000_000, 600_000_000]);
    let camera = &scene.cameras[0];
    assert_eq!(
        (camera.name.as_str(), camera.width, camera.height),
        ("dash", 8, 6)
    );
    assert!(
        (camera.intrinsics.fx - 4.0).abs() < 1e-12,
        "(8/2) / tan(45°)"
    );
    assert!(scene.unknown.intrinsics.is_empty());
    let first = image::open(out.join(&scene.frames[0].samples[0].image))
        .unwrap()
        .to_rgb8();
    assert_eq!(first.get_pixel(3, 3).0[0], 20, "frame2.png, resized");
    validates(&out);
}

#[test]
fn several_cameras_come_from_sub_folders_synchronised_by_position() {
    let dir = scratch("ingest-video-multi");
    let root = dir.join("rig");
    frame_folder(&root.join("left"), 3);
    frame_folder(&root.join("right"), 3);
    let out = dir.join("scene");
    let output = ingest(&[
        "--multi",
        root.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--camera",
        "right",
        "--hz",
        "all",
    ]);
    assert!(output.status.success(), "{}", describe(&output));
    let scene = Scene::read(&out).unwrap();
    let names: Vec<&str> = scene.cameras.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(names, ["right", "left"], "the reference camera first");
    assert_eq!(scene.frames.len(), 3);
    assert_eq!(scene.frames[2].samples[1].image, "images/left/000002.png");
    validates(&out);

    std::fs::remove_file(root.join("left/frame2.png")).unwrap();
    let out = dir.join("unsynchronised");
    let output = ingest(&[
        "--multi",
        root.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ]);
    assert_refused(
        &output,
        &["right: holds 3 images", "left holds 2", "synchronised"],
        &out,
    );
}

#[test]
fn unreadable_image_fails_naming_it_and_leaves_no_scene() {
    let dir = scratch("ingest-video-unreadable");
    let frames = frame_folder(&dir.join("frames"), 3);
    std::fs::write(frames.join("frame1.png"), b"these bytes are no image").unwrap();
    let out = dir.join("out").join("scene");
    std::fs::create_dir_all(out.parent().unwrap()).unwrap();
    let output = ingest(&[
        frames.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--hz",
        "all",
    ]);
    assert_refused(&output, &["frame1.png", "not a readable image"], &out);

    let output = ingest(&[
        dir.join("absent").to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ]);
    assert_refused(&output, &["absent", "does not exist"], &out);
}

#[test]
fn video_without_ffmpeg_names_the_missing_program() {
    let dir = scratch("ingest-video-no-ffmpeg");
    let video = dir.join("clip.mp4");
    std::fs::write(&video, b"not decoded without ffmpeg").unwrap();
    let empty_path = dir.join("empty-bin");
    std::fs::create_dir_all(&empty_path).unwrap();
    let out = dir.join("out").join("scene");
    std::fs::create_dir_all(out.parent().unwrap()).unwrap();
    let output = Command::new(env!("CARGO_BIN_EXE_talo"))
        .args([
            "-q",
            "ingest",
            "video",
            video.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
        ])
        .env("PATH", &empty_path)
        .output()
        .unwrap();
    assert_refused(
        &output,
        &["clip.mp4", "ffmpeg program is not on PATH"],
        &out,
    );
}

#[test]
fn mp4_from_ffmpeg_gives_the_frame_count_and_timing() {
    if !ffmpeg_available() {
        return;
    }
    let dir = scratch("ingest-video-mp4");
    let synthetic = dir.join("synthetic");
    common::synth(
        &synthetic,
        &[
            "--rig",
            "mono",
            "--frames",
            "10",
            "--hz",
            "10",
            "--width",
            "64",
            "--height",
            "48",
            "--no-lidar",
        ],
    );
    let video = dir.join("drive.mp4");
    let encoded = Command::new("ffmpeg")
        .args([
            "-hide_banner",
            "-loglevel",
            "error",
            "-nostdin",
            "-framerate",
            "10",
            "-i",
        ])
        .arg(synthetic.join("images/FRONT/%06d.png"))
        .args(["-c:v", "libx264", "-pix_fmt", "yuv420p", "-bf", "2"])
        .arg(&video)
        .output()
        .unwrap();
    assert!(encoded.status.success(), "{}", describe(&encoded));

    let out = dir.join("all");
    let output = ingest(&[
        video.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--hz",
        "all",
    ]);
    assert!(output.status.success(), "{}", describe(&output));
    let scene = Scene::read(&out).unwrap();
    assert_eq!(scene.frames.len(), 10, "every frame of the video");
    for (k, frame) in scene.frames.iter().enumerate() {
        assert!(
            (frame.timestamp_ns - k as i64 * 100_000_000).abs() < 1_000_000,
            "frame {k} at {} ns",
            frame.timestamp_ns
        );
        assert!(frame.samples[0].image.ends_with(".jpg"));
    }
    assert_eq!((scene.cameras[0].width, scene.cameras[0].height), (64, 48));
    assert_eq!(scene.unknown.intrinsics, ["cam0"]);
    validates(&out);

    // The frames at 5 Hz from 0.2 s for 0.6 s of `video`, with `extra` options, into `dir/name`:
    // the scene folder, its manifest and its frame times in ms.
    let range = |video: &Path, name: &str, extra: &[&str]| {
        let out = dir.join(name);
        let mut args = vec![video.to_str().unwrap(), "-o", out.to_str().unwrap()];
        args.extend_from_slice(&["--hz", "5", "--start", "0.2", "--duration", "0.6"]);
        args.extend_from_slice(extra);
        let output = ingest(&args);
        assert!(output.status.success(), "{}", describe(&output));
        let scene = Scene::read(&out).unwrap();
        let times_ms: Vec<i64> = scene
            .frames
            .iter()
            .map(|f| (f.timestamp_ns as f64 / 1e6).round() as i64)
            .collect();
        (out, scene, times_ms)
    };
    let (out, scene, times_ms) = range(&video, "range", &["--resize", "32", "--fov-deg", "60"]);
    assert_eq!(times_ms, [200, 400, 600]);
    let camera = &scene.cameras[0];
    assert_eq!((camera.width, camera.height), (32, 24));
    assert!((camera.intrinsics.fx - 16.0 / 30f64.to_radians().tan()).abs() < 1e-9);
    validates(&out);

    // A stream that starts at 10 s keeps its own times, and --start counts from its start.
    let offset = dir.join("offset.mp4");
    let encoded = Command::new("ffmpeg")
        .args(["-hide_banner", "-loglevel", "error", "-nostdin", "-i"])
        .arg(&video)
        .args(["-c", "copy", "-output_ts_offset", "10"])
        .arg(&offset)
        .output()
        .unwrap();
    assert!(encoded.status.success(), "{}", describe(&encoded));
    let (_, _, times_ms) = range(&offset, "offset", &[]);
    assert_eq!(times_ms, [10_200, 10_400, 10_600]);

    // A file ffmpeg cannot decode is named, with exit code 2 and no scene.
    let broken = dir.join("broken.mp4");
    std::fs::write(&broken, b"no video in here").unwrap();
    let out = dir.join("broken");
    let output = ingest(&[broken.to_str().unwrap(), "-o", out.to_str().unwrap()]);
    assert_refused(&output, &["broken.mp4", "ffmpeg could not decode it"], &out);
}
