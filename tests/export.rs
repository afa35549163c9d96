//! `talo export` end to end on a tiny synthetic run: every output read back by the real tool's
//! reader (evo_traj, plyfile, laspy, pycolmap), golden headers, byte-identical re-exports, the
//! filters, `--metric-from-gt`, and failures that name the broken window file and write nothing.
#![allow(non_snake_case)]

mod common;

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use common::{describe, python, python_has, scratch, talo};

fn s(path: &Path) -> &str {
    path.to_str().expect("utf-8 path")
}

/// One tiny run folder shared by the tests (8 frames, 5 cameras, 160×96).
fn run_dir() -> &'static Path {
    static RUN: OnceLock<PathBuf> = OnceLock::new();
    RUN.get_or_init(|| {
        let dir = scratch("export-fixture");
        let scene = dir.join("scene");
        let run = dir.join("run");
        common::synth(
            &scene,
            &["--frames", "8", "--width", "160", "--height", "96"],
        );
        let out = talo(&[
            "-q",
            "reconstruct",
            s(&scene),
            "-o",
            s(&run),
            "--simulate",
            "case3",
            "--network-size",
            "112x70",
        ]);
        assert!(out.status.success(), "{}", describe(&out));
        run
    })
}

fn export(args: &[&str]) -> std::process::Output {
    let mut all = vec!["-q", "export", s(run_dir())];
    all.extend_from_slice(args);
    let out = talo(&all);
    assert!(out.status.success(), "{}", describe(&out));
    out
}

fn read(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn default_exports_equal_the_run_outputs_and_repeat_byte_identically() {
    let dir = scratch("export-identical");
    for round in ["a", "b"] {
        let d = dir.join(round);
        std::fs::create_dir_all(&d).unwrap();
        export(&[
            "--tum",
            s(&d.join("t.tum")),
            "--kitti",
            s(&d.join("k.txt")),
            "--ply",
            s(&d.join("m.ply")),
            "--las",
            s(&d.join("m.las")),
            "--colmap",
            s(&d.join("colmap")),
            "--nerfstudio",
            s(&d.join("ns")),
        ]);
    }
    for name in [
        "t.tum",
        "k.txt",
        "m.ply",
        "m.las",
        "colmap/cameras.txt",
        "colmap/images.txt",
        "colmap/points3D.txt",
        "ns/transforms.json",
        "ns/sparse_pc.ply",
    ] {
        assert!(
            read(&dir.join("a").join(name)) == read(&dir.join("b").join(name)),
            "{name} differs between two exports"
        );
    }
    // Without filters, the export re-derives exactly what `talo reconstruct` wrote.
    assert!(read(&dir.join("a/t.tum")) == read(&run_dir().join("trajectory.tum")));
    assert!(read(&dir.join("a/m.ply")) == read(&run_dir().join("map.ply")));
    // `-` is stdout, the same bytes; a map waits in a temporary file that is gone after.
    let out = export(&["--tum", "-"]);
    assert!(out.stdout == read(&dir.join("a/t.tum")));
    let out = export(&["--ply", "-"]);
    assert!(out.stdout == read(&dir.join("a/m.ply")));
    let out = export(&["--las", "-"]);
    assert!(out.stdout == read(&dir.join("a/m.las")));
    export(&["--mcap", s(&dir.join("a/m.mcap"))]);
    let out = export(&["--mcap", "-", "--tum", s(&dir.join("a/beside.tum"))]);
    assert!(out.stdout == read(&dir.join("a/m.mcap")));
    assert!(read(&dir.join("a/beside.tum")) == read(&dir.join("a/t.tum")));
    let left: Vec<_> = std::fs::read_dir(std::env::temp_dir())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains("talo-stdout"))
        .collect();
    assert!(left.is_empty(), "{left:?}");
    let twice = talo(&["-q", "export", s(run_dir()), "--las", "-", "--ply", "-"]);
    assert_eq!(twice.status.code(), Some(2), "{}", describe(&twice));
}

#[test]
fn tum_and_kitti_are_read_by_evo_for_the_reference_a_named_camera_and_all() {
    if !python_has("evo") {
        return;
    }
    let dir = scratch("export-evo");
    export(&[
        "--tum",
        s(&dir.join("ref.tum")),
        "--kitti",
        s(&dir.join("ref.kitti")),
    ]);
    export(&["--tum", s(&dir.join("left.tum")), "--cameras", "SIDE_LEFT"]);
    export(&[
        "--tum",
        s(&dir.join("all")),
        "--kitti",
        s(&dir.join("all-kitti")),
        "--cameras",
        "all",
    ]);
    assert!(read(&dir.join("ref.tum")) == read(&run_dir().join("trajectory.tum")));
    assert!(read(&dir.join("left.tum")) == read(&run_dir().join("cameras/SIDE_LEFT.tum")));
    let cameras: Vec<_> = std::fs::read_dir(dir.join("all"))
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    assert_eq!(cameras.len(), 5, "{cameras:?}");
    for (format, file) in [
        ("tum", dir.join("ref.tum")),
        ("tum", dir.join("all/FRONT_LEFT.tum")),
        ("kitti", dir.join("ref.kitti")),
        ("kitti", dir.join("all-kitti/SIDE_RIGHT.txt")),
    ] {
        let out = std::process::Command::new("evo_traj")
            .args([format, s(&file)])
            .env("MPLBACKEND", "Agg")
            .output()
            .expect("evo_traj runs");
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success() && text.contains("8 poses"),
            "{}: {}",
            file.display(),
            describe(&out)
        );
    }
    // KITTI: 12 numbers per line, the TUM poses' matrices.
    let kitti = String::from_utf8(read(&dir.join("ref.kitti"))).unwrap();
    assert!(kitti.lines().count() == 8 && kitti.lines().all(|l| l.split(' ').count() == 12));
    let first: Vec<f64> = kitti
        .lines()
        .next()
        .unwrap()
        .split(' ')
        .map(|v| v.parse().unwrap())
        .collect();
    assert_eq!(
        first,
        vec![1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0]
    );
}

const PLY_SCRIPT: &str = r#"
import sys, plyfile
v = plyfile.PlyData.read(sys.argv[1])['vertex']
print(v.count, ' '.join(p.name + ':' + str(v.data.dtype[p.name]) for p in v.properties))
print(int(v['frame'].min()), int(v['frame'].max()), sorted(set(int(c) for c in v['camera'])))
"#;

/// The vertex records of a binary PLY written with `--ply-indices` (27 bytes each: xyz, rgb,
/// confidence, frame, camera), with each one's frame and camera.
fn indexed_vertices(bytes: &[u8]) -> Vec<(&[u8], u32, u32)> {
    let end = bytes
        .windows(11)
        .position(|w| w == b"end_header\n")
        .unwrap()
        + 11;
    bytes[end..]
        .chunks_exact(27)
        .map(|v| {
            let index = |at: usize| u32::from_le_bytes(v[at..at + 4].try_into().unwrap());
            (v, index(19), index(23))
        })
        .collect()
}

#[test]
fn filtered_exports_hold_the_very_points_of_the_whole_map() {
    // The deformation evaluates the spline on lattice nodes shared by a window's images; a point
    // must move as it would alone, so a subset of the images gives the same bytes for each point.
    let dir = scratch("export-subset");
    let (whole, part) = (dir.join("whole.ply"), dir.join("part.ply"));
    export(&["--ply", s(&whole), "--ply-indices"]);
    export(&[
        "--ply",
        s(&part),
        "--ply-indices",
        "--frames",
        "2..6",
        "--cameras",
        "FRONT,SIDE_LEFT",
    ]);
    let (whole, part) = (read(&whole), read(&part));
    let (whole, part) = (indexed_vertices(&whole), indexed_vertices(&part));
    let kept: std::collections::HashSet<(u32, u32)> =
        part.iter().map(|&(_, f, c)| (f, c)).collect();
    assert_eq!(kept.len(), 4 * 2, "frames 2..6 of two cameras: {kept:?}");
    let of_whole: Vec<&[u8]> = whole
        .iter()
        .filter(|(_, f, c)| kept.contains(&(*f, *c)))
        .map(|(v, _, _)| *v)
        .collect();
    assert!(of_whole.len() < whole.len() / 3);
    assert!(of_whole == part.iter().map(|(v, _, _)| *v).collect::<Vec<_>>());
}

#[test]
fn ply_is_binary_with_a_golden_header_or_ascii_with_indices_and_plyfile_reads_both() {
    let dir = scratch("export-ply");
    let binary = dir.join("binary.ply");
    let ascii = dir.join("ascii.ply");
    export(&["--ply", s(&binary), "--ply-indices"]);
    export(&[
        "--ply",
        s(&ascii),
        "--ascii",
        "--ply-indices",
        "--frames",
        "2..6",
        "--cameras",
        "FRONT,SIDE_LEFT",
    ]);
    let bytes = read(&binary);
    let end = bytes
        .windows(11)
        .position(|w| w == b"end_header\n")
        .unwrap()
        + 11;
    let header = String::from_utf8(bytes[..end].to_vec()).unwrap();
    let count: usize = header
        .lines()
        .find_map(|l| l.strip_prefix("element vertex "))
        .unwrap()
        .parse()
        .unwrap();
    // The comment is padded to 20 digits with the count's, so that the header's length is fixed.
    let golden = format!(
        "ply\nformat binary_little_endian 1.0\ncomment written by talo {}{}\nelement vertex {count}\nproperty float x\nproperty float y\n\
         property float z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nproperty float confidence\n\
         property uint frame\nproperty uint camera\nend_header\n",
        env!("CARGO_PKG_VERSION"),
        " ".repeat(20 - count.to_string().len())
    );
    assert_eq!(header, golden);
    assert_eq!(bytes.len() - end, count * (12 + 3 + 4 + 8));
    assert!(
        String::from_utf8(read(&ascii))
            .unwrap()
            .starts_with("ply\nformat ascii 1.0\n")
    );
    if !python_has("plyfile") {
        return;
    }
    let out = python(PLY_SCRIPT, &[s(&binary)]);
    let mut lines = out.lines();
    assert_eq!(
        lines.next().unwrap(),
        format!(
            "{count} x:float32 y:float32 z:float32 red:uint8 green:uint8 blue:uint8 confidence:float32 frame:uint32 camera:uint32"
        )
    );
    assert_eq!(lines.next().unwrap(), "0 7 [0, 1, 2, 3, 4]");
    let out = python(PLY_SCRIPT, &[s(&ascii)]);
    let subset: usize = out.split(' ').next().unwrap().parse().unwrap();
    assert!(subset > 0 && subset < count / 3, "{subset} of {count}");
    // FRONT and SIDE_LEFT are scene cameras 0 and 3 of the waymo5 rig.
    assert_eq!(out.lines().nth(1).unwrap(), "2 5 [0, 3]");
}

#[test]
fn voxel_min_conf_and_max_depth_reduce_the_points() {
    let dir = scratch("export-filters");
    let count = |name: &str, extra: &[&str]| -> usize {
        let path = dir.join(name);
        let mut args = vec!["--ply", s(&path)];
        args.extend_from_slice(extra);
        export(&args);
        let bytes = read(&path);
        let text = String::from_utf8_lossy(&bytes[..300]);
        text.lines()
            .find_map(|l| l.strip_prefix("element vertex "))
            .unwrap()
            .parse()
            .unwrap()
    };
    let all = count("all.ply", &[]);
    let fine = count("fine.ply", &["--voxel", "0.2"]);
    let coarse = count("coarse.ply", &["--voxel", "2"]);
    assert!(
        all > fine && fine > coarse && coarse > 0,
        "{all} {fine} {coarse}"
    );
    // A higher confidence percentile keeps fewer points (the cache keeps those at and above the
    // run's 60th).
    let loose = count("conf-70.ply", &["--min-conf", "70"]);
    let strict = count("conf-90.ply", &["--min-conf", "90"]);
    assert!(strict < loose && strict > 0, "{strict} vs {loose}");
    let near = count("near.ply", &["--max-depth", "10"]);
    assert!(near < all && near > 0, "{near} of {all}");
}

const LAS_SCRIPT: &str = r#"
import sys, laspy, plyfile, numpy as np
las = laspy.read(sys.argv[1])
ply = plyfile.PlyData.read(sys.argv[2])['vertex']
h = las.header
print(h.version, h.point_format.id, len(las.points), ply.count)
print([float(v) for v in h.scales], all(float(o).is_integer() for o in h.offsets))
xyz = np.stack([las.x, las.y, las.z], axis=1)
ref = np.stack([ply['x'], ply['y'], ply['z']], axis=1).astype(np.float64)
err = float(np.abs(xyz - ref).max())
print(err <= 0.0005 + 1e-5, err)
rgb = np.stack([las.red, las.green, las.blue], axis=1)
print(bool((rgb == np.stack([ply['red'], ply['green'], ply['blue']], axis=1).astype(np.uint16) * 257).all()))
print(sorted(set(float(t) for t in las.gps_time)))
vlr = [v for v in h.vlrs if v.user_id == 'talo'][0]
print(vlr.record_id, 'no geographic CRS' in vlr.record_data_bytes().decode())
print(h.system_identifier, h.generating_software)
bounds = np.allclose(h.mins, xyz.min(axis=0), rtol=0, atol=1e-9) and np.allclose(h.maxs, xyz.max(axis=0), rtol=0, atol=1e-9)
print(bool(bounds), int(h.number_of_points_by_return[0]) == len(las.points))
"#;

#[test]
fn las_is_read_by_laspy_with_millimetre_precision_rgb_gps_time_and_the_frame_noted() {
    if !python_has("laspy") || !python_has("plyfile") {
        return;
    }
    let dir = scratch("export-las");
    let las = dir.join("map.las");
    let ply = dir.join("map.ply");
    export(&["--las", s(&las), "--ply", s(&ply), "--voxel", "0.1"]);
    let out = python(LAS_SCRIPT, &[s(&las), s(&ply)]);
    let lines: Vec<&str> = out.lines().collect();
    let counts: Vec<&str> = lines[0].split(' ').collect();
    assert_eq!(&counts[..2], &["1.4", "7"], "{out}");
    assert_eq!(counts[2], counts[3], "{out}");
    assert_eq!(lines[1], "[0.001, 0.001, 0.001] True", "{out}");
    assert!(
        lines[2].starts_with("True "),
        "LAS coordinates within 0.5 mm of the PLY's: {out}"
    );
    assert_eq!(lines[3], "True", "RGB: {out}");
    assert_eq!(
        lines[4], "[0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5]",
        "GPS times = frame times: {out}"
    );
    assert_eq!(lines[5], "1 True", "{out}");
    assert_eq!(
        lines[6],
        format!("talo export talo {}", env!("CARGO_PKG_VERSION")),
        "{out}"
    );
    assert_eq!(
        lines[7], "True True",
        "the header's bounds those of the points, every point a first return: {out}"
    );
}

const COLMAP_SCRIPT: &str = r#"
import sys, pycolmap
r = pycolmap.Reconstruction(sys.argv[1])
print(r.num_cameras(), r.num_images(), r.num_points3D())
c = r.cameras[1]
print(c.model.name, c.width, c.height)
im = sorted(r.images.values(), key=lambda i: i.image_id)[0]
print(im.name, im.camera_id)
"#;

/// Reads two COLMAP model folders with pycolmap and prints whether they hold the same model,
/// then the counts and the second image's pose.
const COLMAP_EQUAL_SCRIPT: &str = r#"
import sys, numpy as np, pycolmap
a, b = (pycolmap.Reconstruction(d) for d in sys.argv[1:3])
same = (a.num_cameras(), a.num_images(), a.num_points3D()) == (b.num_cameras(), b.num_images(), b.num_points3D())
for i, c in a.cameras.items():
    d = b.cameras[i]
    same &= (c.model.name, c.width, c.height) == (d.model.name, d.width, d.height)
    same &= np.allclose(c.params, d.params, rtol=1e-15, atol=0)
for i, im in a.images.items():
    jm = b.images[i]
    same &= (im.name, im.camera_id) == (jm.name, jm.camera_id)
    same &= np.allclose(im.cam_from_world().matrix(), jm.cam_from_world().matrix(), rtol=1e-12, atol=1e-12)
for i, p in a.points3D.items():
    q = b.points3D[i]
    same &= np.allclose(p.xyz, q.xyz, rtol=1e-12, atol=1e-12) and (p.color == q.color).all()
print(same)
print(b.num_cameras(), b.num_images(), b.num_points3D())
print(" ".join(f"{v:.9f}" for v in b.images[2].cam_from_world().translation))
"#;

#[test]
fn colmap_binary_model_is_read_by_pycolmap_and_equals_the_text_model() {
    let dir = scratch("export-colmap-bin");
    export(&["--colmap", s(&dir.join("txt")), "--voxel", "0.5"]);
    export(&[
        "--colmap",
        s(&dir.join("bin")),
        "--colmap-format",
        "bin",
        "--voxel",
        "0.5",
    ]);
    for name in ["cameras", "images", "points3D"] {
        assert!(dir.join(format!("bin/{name}.bin")).is_file(), "{name}.bin");
        assert!(!dir.join(format!("bin/{name}.txt")).exists(), "{name}.txt");
    }
    // cameras.bin: a uint64 count, then per camera id, model (PINHOLE = 1), width, height, 4 params.
    let cameras = read(&dir.join("bin/cameras.bin"));
    assert_eq!(cameras.len(), 8 + 5 * (4 + 4 + 8 + 8 + 4 * 8));
    assert_eq!(u64::from_le_bytes(cameras[..8].try_into().unwrap()), 5);
    assert_eq!(i32::from_le_bytes(cameras[12..16].try_into().unwrap()), 1);
    let refused = talo(&[
        "-q",
        "export",
        s(run_dir()),
        "--colmap-format",
        "bin",
        "--tum",
        "-",
    ]);
    assert_eq!(refused.status.code(), Some(2), "{}", describe(&refused));
    if !python_has("pycolmap") {
        return;
    }
    let out = python(
        COLMAP_EQUAL_SCRIPT,
        &[s(&dir.join("txt")), s(&dir.join("bin"))],
    );
    let lines: Vec<&str> = out.lines().collect();
    assert_eq!(
        lines[0], "True",
        "the binary model is the text model: {out}"
    );
    let counts: Vec<usize> = lines[1].split(' ').map(|v| v.parse().unwrap()).collect();
    let points3d = String::from_utf8(read(&dir.join("txt/points3D.txt"))).unwrap();
    assert_eq!(
        counts,
        [
            5,
            40,
            points3d.lines().filter(|l| !l.starts_with('#')).count()
        ],
        "{out}"
    );
    // The second image's translation as images.txt writes it.
    let images = String::from_utf8(read(&dir.join("txt/images.txt"))).unwrap();
    let second: Vec<f64> = images
        .lines()
        .filter(|l| !l.starts_with('#') && !l.is_empty())
        .nth(1)
        .unwrap()
        .split(' ')
        .skip(5)
        .take(3)
        .map(|v| v.parse().unwrap())
        .collect();
    let read_back: Vec<f64> = lines[2].split(' ').map(|v| v.parse().unwrap()).collect();
    for (a, b) in second.iter().zip(&read_back) {
        assert!((a - b).abs() < 1e-8, "{second:?} against {read_back:?}");
    }
}

#[test]
fn colmap_text_is_read_by_pycolmap_and_nerfstudio_json_names_its_cloud() {
    let dir = scratch("export-colmap");
    export(&[
        "--colmap",
        s(&dir.join("colmap")),
        "--nerfstudio",
        s(&dir.join("ns")),
        "--voxel",
        "0.5",
    ]);
    let images = String::from_utf8(read(&dir.join("colmap/images.txt"))).unwrap();
    let first = images.lines().find(|l| !l.starts_with('#')).unwrap();
    let fields: Vec<&str> = first.split(' ').collect();
    assert_eq!(fields.len(), 10, "{first}");
    assert_eq!(
        &fields[..5],
        &["1", "1", "0", "0", "0"],
        "the reference camera of frame 0 is the world origin: {first}"
    );
    let transforms: serde_json::Value =
        serde_json::from_slice(&read(&dir.join("ns/transforms.json"))).unwrap();
    assert_eq!(transforms["ply_file_path"], "sparse_pc.ply");
    let frames = transforms["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 40);
    // OpenGL axes: the reference camera at frame 0 looks down -z, so its matrix is diag(1, -1, -1, 1).
    assert_eq!(
        frames[0]["transform_matrix"],
        serde_json::json!([
            [1.0, 0.0, 0.0, 0.0],
            [0.0, -1.0, 0.0, 0.0],
            [0.0, 0.0, -1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0]
        ])
    );
    assert!(Path::new(frames[0]["file_path"].as_str().unwrap()).is_file());
    assert_eq!(
        (frames[0]["w"].as_u64(), frames[0]["h"].as_u64()),
        (Some(160), Some(96))
    );
    if !python_has("pycolmap") {
        return;
    }
    let out = python(COLMAP_SCRIPT, &[s(&dir.join("colmap"))]);
    let lines: Vec<&str> = out.lines().collect();
    let counts: Vec<usize> = lines[0].split(' ').map(|v| v.parse().unwrap()).collect();
    assert_eq!(&counts[..2], &[5, 40], "{out}");
    let points3d = String::from_utf8(read(&dir.join("colmap/points3D.txt"))).unwrap();
    assert_eq!(
        counts[2],
        points3d.lines().filter(|l| !l.starts_with('#')).count(),
        "{out}"
    );
    assert_eq!(lines[1], "PINHOLE 160 96", "{out}");
    assert_eq!(lines[2], "images/FRONT/000000.png 1", "{out}");
}

#[test]
fn metric_from_gt_puts_the_trajectory_on_the_ground_truth() {
    let dir = scratch("export-metric");
    let tum = dir.join("gt.tum");
    let out = export(&["--tum", s(&tum), "--metric-from-gt"]);
    assert!(out.status.success());
    let scene: serde_json::Value =
        serde_json::from_slice(&read(&run_dir().parent().unwrap().join("scene/scene.json")))
            .unwrap();
    let rows =
        |v: &serde_json::Value| -> [[f64; 4]; 4] { serde_json::from_value(v.clone()).unwrap() };
    let T_ego_from_camera = rows(&scene["cameras"][0]["T_ego_from_camera"]);
    let text = String::from_utf8(read(&tum)).unwrap();
    let mut worst_m: f64 = 0.0;
    for (line, frame) in text
        .lines()
        .skip(1)
        .zip(scene["frames"].as_array().unwrap())
    {
        let v: Vec<f64> = line.split(' ').map(|x| x.parse().unwrap()).collect();
        let T_world_from_ego = rows(&frame["T_world_from_ego"]);
        // Camera centre in the world: R_world_from_ego · t_ego_from_camera + t_world_from_ego.
        let c: Vec<f64> = (0..3)
            .map(|r| {
                (0..3)
                    .map(|k| T_world_from_ego[r][k] * T_ego_from_camera[k][3])
                    .sum::<f64>()
                    + T_world_from_ego[r][3]
            })
            .collect();
        worst_m = worst_m
            .max(((v[1] - c[0]).powi(2) + (v[2] - c[1]).powi(2) + (v[3] - c[2]).powi(2)).sqrt());
    }
    // The simulated run drifts a little; on the ground truth its centres are within decimetres.
    assert!(worst_m < 1.0, "worst camera-centre error {worst_m} m");
}

#[test]
fn a_missing_or_corrupted_window_fails_naming_the_file_with_exit_2_and_writes_nothing() {
    let dir = scratch("export-broken");
    let broken = dir.join("run");
    std::fs::create_dir_all(broken.join("windows")).unwrap();
    for entry in std::fs::read_dir(run_dir())
        .unwrap()
        .chain(std::fs::read_dir(run_dir().join("windows")).unwrap())
    {
        let path = entry.unwrap().path();
        if path.is_file() {
            let relative = path.strip_prefix(run_dir()).unwrap();
            std::fs::copy(&path, broken.join(relative)).unwrap();
        }
    }
    let window = broken.join("windows/w00001.npz");
    let outputs = [
        dir.join("t.tum"),
        dir.join("m.ply"),
        dir.join("m.las"),
        dir.join("colmap"),
    ];
    let attempt = || {
        talo(&[
            "-q",
            "export",
            s(&broken),
            "--tum",
            s(&outputs[0]),
            "--ply",
            s(&outputs[1]),
            "--las",
            s(&outputs[2]),
            "--colmap",
            s(&outputs[3]),
        ])
    };
    let bytes = read(&window);
    std::fs::write(&window, &bytes[..bytes.len() / 2]).unwrap();
    std::fs::remove_file(broken.join("windows/w00000.npz")).ok();
    std::fs::copy(
        run_dir().join("windows/w00000.npz"),
        broken.join("windows/w00000.npz"),
    )
    .unwrap();
    for case in ["corrupted", "missing"] {
        if case == "missing" {
            std::fs::remove_file(&window).unwrap();
        }
        let out = attempt();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{case}: {}", describe(&out));
        assert!(stderr.contains("w00001.npz"), "{case}: {stderr}");
        for path in &outputs {
            assert!(!path.exists(), "{case}: {} was written", path.display());
        }
        assert!(
            std::fs::read_dir(&dir)
                .unwrap()
                .all(|e| e.unwrap().file_name() == "run"),
            "{case}: something was left in {}",
            dir.display()
        );
    }
}

/// TUM lines (after the header) as `[t, x, y, z, qx, qy, qz, qw]`.
fn tum_rows(path: &Path) -> Vec<Vec<f64>> {
    String::from_utf8(read(path))
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .map(|l| l.split(' ').map(|x| x.parse().unwrap()).collect())
        .collect()
}

/// Rotation matrix of a TUM quaternion `qx qy qz qw`.
fn rotation_of(q: &[f64]) -> [[f64; 3]; 3] {
    let (x, y, z, w) = (q[0], q[1], q[2], q[3]);
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - z * w),
            2.0 * (x * z + y * w),
        ],
        [
            2.0 * (x * y + z * w),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - x * w),
        ],
        [
            2.0 * (x * z - y * w),
            2.0 * (y * z + x * w),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

/// Asserts that `talo export RUN --metric-from-gt` places the reference camera exactly where
/// `talo eval RUN`'s Sim(3) (metrics.json) puts the run's trajectory: the same alignment.
fn assert_export_and_eval_align_alike(run: &Path, dir: &Path) {
    let tum = dir.join("gt.tum");
    let out = talo(&["-q", "export", s(run), "--tum", s(&tum), "--metric-from-gt"]);
    assert!(out.status.success(), "{}", describe(&out));
    let out = talo(&["-q", "eval", s(run), "--json"]);
    assert!(out.status.success(), "{}", describe(&out));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let T: [[f64; 4]; 4] =
        serde_json::from_value(report["trajectory"]["T_world_from_estimate"].clone()).unwrap();
    let estimate = tum_rows(&run.join("trajectory.tum"));
    let exported = tum_rows(&tum);
    assert_eq!(estimate.len(), exported.len());
    for (e, x) in estimate.iter().zip(&exported) {
        // Centre: T · c; orientation: (T's rotation part, s·R, normalised) · R_estimate.
        let scale = (0..3).map(|r| T[r][0] * T[r][0]).sum::<f64>().sqrt();
        for r in 0..3 {
            let c = (0..3).map(|k| T[r][k] * e[1 + k]).sum::<f64>() + T[r][3];
            assert!(
                (c - x[1 + r]).abs() < 1e-4,
                "centre {e:?} → {x:?} under {T:?}"
            );
        }
        let (re, rx) = (rotation_of(&e[4..8]), rotation_of(&x[4..8]));
        for r in 0..3 {
            for c in 0..3 {
                let aligned = (0..3).map(|k| T[r][k] / scale * re[k][c]).sum::<f64>();
                assert!(
                    (aligned - rx[r][c]).abs() < 1e-4,
                    "orientation {e:?} → {x:?} under {T:?}"
                );
            }
        }
    }
}

/// Regression (issue 15, defect 11): on a straight drive `--metric-from-gt` took a plain Umeyama
/// on the centres, which left the roll about the road free and turned the map and the cameras
/// 180° about it; export and eval now share one alignment, on a straight and a curved drive.
#[test]
fn metric_from_gt_uses_the_same_alignment_as_eval_on_straight_and_curved_drives() {
    // The shared fixture drives 28 m straight.
    let dir = scratch("export-metric-straight");
    assert_export_and_eval_align_alike(run_dir(), &dir);
    // 30 frames at 2 Hz and 8 m/s of seed 1 turn right at the first corner.
    let dir = scratch("export-metric-curved");
    let scene = dir.join("scene");
    let run = dir.join("run");
    common::synth(
        &scene,
        &[
            "--seed",
            "1",
            "--rig",
            "mono",
            "--frames",
            "30",
            "--width",
            "64",
            "--height",
            "48",
            "--no-lidar",
        ],
    );
    let out = talo(&[
        "-q",
        "reconstruct",
        s(&scene),
        "-o",
        s(&run),
        "--simulate",
        "case3",
        "--network-size",
        "32x24",
    ]);
    assert!(out.status.success(), "{}", describe(&out));
    assert_export_and_eval_align_alike(&run, &dir);
    // It did turn: the centres leave the chord from the first to the last by metres.
    let centres: Vec<[f64; 3]> = tum_rows(&dir.join("gt.tum"))
        .iter()
        .map(|r| [r[1], r[2], r[3]])
        .collect();
    let (a, b) = (centres[0], centres[centres.len() - 1]);
    let chord = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
    let length = chord.iter().map(|c| c * c).sum::<f64>().sqrt();
    let off_chord_m = centres
        .iter()
        .map(|c| {
            let d = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
            let along = (0..3).map(|k| d[k] * chord[k]).sum::<f64>() / length;
            (d.iter().map(|x| x * x).sum::<f64>() - along * along)
                .max(0.0)
                .sqrt()
        })
        .fold(0.0, f64::max);
    assert!(
        off_chord_m > 2.0,
        "the curved drive is straight ({off_chord_m} m off its chord)"
    );
}

/// Regression (issue 15, defect 12): nerfstudio's `transforms.json` had talo's OpenCV principal
/// point (pixel centres at integers) where nerfstudio, like COLMAP, puts the centre of pixel
/// `(i, j)` at `(j + 0.5, i + 0.5)` (its rays start at `get_image_coords(pixel_offset = 0.5)`):
/// half a pixel off the COLMAP model of the same run. Now every pixel of every image gets the same
/// world ray from both files, and the one talo's own intrinsics give it.
#[test]
fn colmap_and_nerfstudio_exports_give_every_pixel_the_same_ray() {
    let dir = scratch("export-same-camera");
    export(&[
        "--colmap",
        s(&dir.join("colmap")),
        "--nerfstudio",
        s(&dir.join("ns")),
        "--cameras",
        "all",
    ]);
    let scene: serde_json::Value =
        serde_json::from_slice(&read(&run_dir().parent().unwrap().join("scene/scene.json")))
            .unwrap();
    let cameras_txt = String::from_utf8(read(&dir.join("colmap/cameras.txt"))).unwrap();
    let mut colmap_cameras = std::collections::HashMap::new();
    for line in cameras_txt.lines().filter(|l| !l.starts_with('#')) {
        let v: Vec<&str> = line.split(' ').collect();
        let p: Vec<f64> = v[4..8].iter().map(|x| x.parse().unwrap()).collect();
        colmap_cameras.insert(v[0].to_string(), p);
    }
    let images_txt = String::from_utf8(read(&dir.join("colmap/images.txt"))).unwrap();
    let transforms: serde_json::Value =
        serde_json::from_slice(&read(&dir.join("ns/transforms.json"))).unwrap();
    let frames = transforms["frames"].as_array().unwrap();
    let image_lines: Vec<&str> = images_txt
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .collect();
    assert_eq!(image_lines.len(), frames.len());
    let normalised = |d: [f64; 3]| {
        let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        [d[0] / n, d[1] / n, d[2] / n]
    };
    for (line, frame) in image_lines.iter().zip(frames) {
        let v: Vec<&str> = line.split(' ').collect();
        let q: Vec<f64> = v[1..5].iter().map(|x| x.parse().unwrap()).collect();
        let R_camera_from_world = rotation_of(&[q[1], q[2], q[3], q[0]]);
        let [fx, fy, cx, cy] = colmap_cameras[v[8]][..] else {
            panic!("{line}")
        };
        let name = v[9];
        assert!(
            frame["file_path"].as_str().unwrap().ends_with(name),
            "{name} vs {frame}"
        );
        let camera = scene["cameras"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| name.contains(&format!("/{}/", c["name"].as_str().unwrap())))
            .unwrap();
        let k = &camera["intrinsics"];
        let (w, h) = (frame["w"].as_f64().unwrap(), frame["h"].as_f64().unwrap());
        let M: Vec<Vec<f64>> = serde_json::from_value(frame["transform_matrix"].clone()).unwrap();
        let f = |key: &str| frame[key].as_f64().unwrap();
        let number = |v: &serde_json::Value, key: &str| v[key].as_f64().unwrap();
        for (i, j) in [
            (0.0, 0.0),
            (h - 1.0, w - 1.0),
            (h / 2.0, 3.0),
            (5.0, w / 2.0),
        ] {
            // COLMAP: OpenCV axes, pixel (i, j) centred at (j + 0.5, i + 0.5).
            let d = [(j + 0.5 - cx) / fx, (i + 0.5 - cy) / fy, 1.0];
            let colmap: [f64; 3] = normalised(std::array::from_fn(|r| {
                (0..3).map(|k| R_camera_from_world[k][r] * d[k]).sum()
            }));
            // nerfstudio: OpenGL axes (y up, z back), the same pixel centres.
            let d = [
                (j + 0.5 - f("cx")) / f("fl_x"),
                -(i + 0.5 - f("cy")) / f("fl_y"),
                -1.0,
            ];
            let nerfstudio: [f64; 3] = normalised(std::array::from_fn(|r| {
                (0..3).map(|k| M[r][k] * d[k]).sum()
            }));
            // talo: OpenCV, pixel centres at integers.
            let d = [
                (j - number(k, "cx")) / number(k, "fx"),
                (i - number(k, "cy")) / number(k, "fy"),
                1.0,
            ];
            let talo: [f64; 3] = normalised(std::array::from_fn(|r| {
                (0..3).map(|k| R_camera_from_world[k][r] * d[k]).sum()
            }));
            for r in 0..3 {
                assert!(
                    (colmap[r] - nerfstudio[r]).abs() < 1e-9 && (colmap[r] - talo[r]).abs() < 1e-9,
                    "{name} pixel ({i}, {j}): COLMAP {colmap:?}, nerfstudio {nerfstudio:?}, talo {talo:?}"
                );
            }
        }
    }
}

/// Reads `talo export --mcap` with the `mcap` and `mcap-protobuf-support` packages and compares it
/// with the PLY (with indices) of the same filters: prints the messages per topic and schema, the
/// `/trajectory` log times, whether every message's own timestamp is its log time (frame messages)
/// or its image's time, the last `/trajectory` pose, the first FRONT `/tf` pose, whether each
/// `/map` message holds exactly the PLY's points of its frame (decoded through its `fields`),
/// whether the first FRONT image is the scene's file, and the first FRONT calibration's K.
const MCAP_SCRIPT: &str = r#"
import sys, collections, numpy as np, plyfile
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
mcap_path, ply_path, image_path = sys.argv[1:4]
ply = plyfile.PlyData.read(ply_path)['vertex']
types = {7: 'f4', 1: 'u1'}
counts = collections.Counter()
times, clouds, front_tf, images, calibrations = [], [], [], [], []
stamps_are_log_times = True
with open(mcap_path, 'rb') as f:
    for schema, channel, message, m in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(log_time_order=True):
        counts[channel.topic + ':' + schema.name] += 1
        stamp = m.timestamp.seconds * 10**9 + m.timestamp.nanos
        if channel.topic in ('/trajectory', '/map') or (channel.topic == '/tf' and m.parent_frame_id == 'world'):
            stamps_are_log_times &= stamp == message.log_time
        if channel.topic == '/trajectory':
            times.append(message.log_time)
            last = m.poses[-1]
        elif channel.topic == '/map':
            dtype = np.dtype({'names': [x.name for x in m.fields], 'formats': [types[x.type] for x in m.fields],
                              'offsets': [x.offset for x in m.fields], 'itemsize': m.point_stride})
            clouds.append(np.frombuffer(m.data, dtype=dtype))
        elif channel.topic == '/tf' and m.child_frame_id == 'FRONT':
            front_tf.append(m)
        elif channel.topic == '/FRONT/image':
            images.append(m)
        elif channel.topic == '/FRONT/calibration':
            calibrations.append(m)
print(' '.join(f'{k}={v}' for k, v in sorted(counts.items())))
print(' '.join(str(t) for t in times))
print(stamps_are_log_times)
def pose(p, q):
    return ' '.join(repr(v) for v in (p.x, p.y, p.z, q.x, q.y, q.z, q.w))
print(pose(last.position, last.orientation))
print(pose(front_tf[0].translation, front_tf[0].rotation))
same = len(clouds) == int(ply['frame'].max()) + 1
for frame, cloud in enumerate(clouds):
    mine = ply.data[ply['frame'] == frame]
    same &= len(cloud) == len(mine) and all((cloud[a] == mine[b]).all() for a, b in
        [('x', 'x'), ('y', 'y'), ('z', 'z'), ('confidence', 'confidence'), ('red', 'red'), ('green', 'green'), ('blue', 'blue')])
    same &= (cloud['alpha'] == 255).all()
print(same, sum(len(c) for c in clouds), ply.count)
print(images[0].format, images[0].frame_id, bytes(images[0].data) == open(image_path, 'rb').read())
print(calibrations[0].width, calibrations[0].height, ' '.join(repr(v) for v in calibrations[0].K))
"#;

#[test]
fn mcap_is_read_by_the_mcap_packages_and_holds_the_trajectory_images_and_points_of_the_other_exports()
 {
    let dir = scratch("export-mcap");
    let (mcap, ply, tum) = (dir.join("m.mcap"), dir.join("m.ply"), dir.join("m.tum"));
    let filters = ["--voxel", "0.3", "--max-depth", "30", "--frames", "1.."];
    let mut args = vec![
        "--mcap",
        s(&mcap),
        "--ply",
        s(&ply),
        "--ply-indices",
        "--tum",
        s(&tum),
    ];
    args.extend_from_slice(&filters);
    export(&args);
    assert_eq!(&read(&mcap)[..8], b"\x89MCAP0\r\n", "the MCAP magic");
    if !python_has("mcap_protobuf") || !python_has("plyfile") {
        return;
    }
    let scene_dir = run_dir().parent().unwrap().join("scene");
    let scene: serde_json::Value =
        serde_json::from_slice(&read(&scene_dir.join("scene.json"))).unwrap();
    let image = scene_dir.join(scene["frames"][0]["samples"][0]["image"].as_str().unwrap());
    let out = python(MCAP_SCRIPT, &[s(&mcap), s(&ply), s(&image)]);
    let lines: Vec<&str> = out.lines().collect();
    // 8 frames; 5 cameras, each in the run's tree and the ground-truth tree.
    let mut expected = vec![
        "/ground_truth/trajectory:foxglove.PosesInFrame=8".to_string(),
        "/map:foxglove.PointCloud=8".into(),
        "/tf:foxglove.FrameTransform=80".into(),
        "/trajectory:foxglove.PosesInFrame=8".into(),
    ];
    for camera in [
        "FRONT",
        "FRONT_LEFT",
        "FRONT_RIGHT",
        "SIDE_LEFT",
        "SIDE_RIGHT",
    ] {
        expected.push(format!(
            "/{camera}/calibration:foxglove.CameraCalibration=8"
        ));
        expected.push(format!("/{camera}/image:foxglove.CompressedImage=8"));
    }
    expected.sort();
    assert_eq!(lines[0], expected.join(" "), "{out}");
    let rows = tum_rows(&tum);
    let times: Vec<i64> = lines[1].split(' ').map(|t| t.parse().unwrap()).collect();
    let tum_times: Vec<i64> = rows.iter().map(|r| (r[0] * 1e9).round() as i64).collect();
    assert_eq!(times, tum_times, "{out}");
    assert_eq!(
        lines[2], "True",
        "message timestamps are the frame times: {out}"
    );
    for (line, row) in [(lines[3], &rows[7]), (lines[4], &rows[0])] {
        let pose: Vec<f64> = line.split(' ').map(|v| v.parse().unwrap()).collect();
        for (a, b) in pose.iter().zip(&row[1..]) {
            assert!((a - b).abs() < 1e-12, "{line} against the TUM {row:?}");
        }
    }
    let points: Vec<&str> = lines[5].split(' ').collect();
    assert_eq!(
        points[0], "True",
        "each /map message is its frame's PLY points: {out}"
    );
    assert_eq!(points[1], points[2]);
    assert!(points[1].parse::<usize>().unwrap() > 100, "{out}");
    assert_eq!(lines[6], "png FRONT True", "{out}");
    let k = &scene["cameras"][0]["intrinsics"];
    let f = |name: &str| k[name].as_f64().unwrap();
    assert_eq!(
        lines[7],
        format!(
            "160 96 {:?} 0.0 {:?} 0.0 {:?} {:?} 0.0 0.0 1.0",
            f("fx"),
            f("cx"),
            f("fy"),
            f("cy")
        ),
        "{out}"
    );
}
