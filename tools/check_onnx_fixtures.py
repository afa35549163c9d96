#!/usr/bin/env python3
# Needs tools/requirements-onnx.txt (onnx==1.23.2, numpy, onnxruntime==1.31.1).
"""Run every fixture of tools/make_onnx_fixtures.py in onnxruntime and compare each output with
the formula of its docstring, recomputed here in float64 numpy (not from the graph).

Usage: python3 tools/check_onnx_fixtures.py [--dir DIR]   (default: <repo>/fixtures/onnx)

Each dynamic fixture runs on two small random inputs of odd sizes; the static ones at their
fixed size. Besides the formulas, it checks that the outputs decode consistently the way an
adapter would decode them (VGGT pose_enc + depth → world_points, Pi3 camera_poses ·
local_points → points, MapAnything cam_quats/cam_trans · rays → pts3d), and the file contract
(opset 17, IR 8, producer, explicit ConstantOfShape values, external data file and modes).
Prints one OK line per fixture; exits non-zero on the first failure.
"""

import argparse
import math
import stat
import sys
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort

RELATIVE_TOLERANCE = 1e-5
DYNAMIC_SIZES = [(3, 28, 42), (2, 15, 11)]  # (S, H, W)
IMAGENET_MEAN = np.array([0.485, 0.456, 0.406]).reshape(1, 3, 1, 1)
IMAGENET_STD = np.array([0.229, 0.224, 0.225]).reshape(1, 3, 1, 1)


class CheckFailed(Exception):
    pass


def assert_close(name, actual, expected):
    """|actual − expected| ≤ 1e-5·max(|expected|, 0.1·max|expected|, 1e-6), element-wise.

    Relative, with a floor for elements whose exact value is (near) zero (e.g. 6·c2 − 2 at
    c2 ≈ 1/3): float32 cancellation leaves an error on the scale of the terms, i.e. of the
    tensor, not of the element. No element is allowed more than 1e-6 of the tensor's maximum.
    """
    expected = np.asarray(expected, dtype=np.float64)
    if actual.dtype != np.float32:
        raise CheckFailed(f"{name}: dtype {actual.dtype}, expected float32")
    if actual.shape != expected.shape:
        raise CheckFailed(f"{name}: shape {actual.shape}, expected {expected.shape}")
    magnitude = np.abs(expected)
    floor = max(0.1 * float(magnitude.max(initial=0.0)), 1e-6)
    allowed = RELATIVE_TOLERANCE * np.maximum(magnitude, floor)
    error = np.abs(actual.astype(np.float64) - expected)
    if not np.all(error <= allowed):
        worst = np.unravel_index(np.argmax(error - allowed), error.shape)
        raise CheckFailed(
            f"{name}: at {worst} got {actual[worst]}, expected {expected[worst]} "
            f"(|error| {error[worst]:.3g} > {allowed[worst]:.3g})"
        )


def rotation_y(angle):
    """[..., 3, 3] rotations about y for an array of angles."""
    angle = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(angle), np.sin(angle)
    zero, one = np.zeros_like(angle), np.ones_like(angle)
    return np.stack(
        [np.stack([c, zero, s], -1), np.stack([zero, one, zero], -1), np.stack([-s, zero, c], -1)],
        -2,
    )


def quaternion_xyzw_to_matrix(q):
    """Rotation matrix of a possibly non-unit (x, y, z, w) quaternion, scaled by 2/|q|²."""
    i, j, k, r = np.moveaxis(np.asarray(q, dtype=np.float64), -1, 0)
    n = 2.0 / (i * i + j * j + k * k + r * r)
    return np.stack(
        [
            np.stack([1 - n * (j * j + k * k), n * (i * j - k * r), n * (i * k + j * r)], -1),
            np.stack([n * (i * j + k * r), 1 - n * (i * i + k * k), n * (j * k - i * r)], -1),
            np.stack([n * (i * k - j * r), n * (j * k + i * r), 1 - n * (i * i + j * j)], -1),
        ],
        -2,
    )


def pixel_grid(count, height, width):
    """s, v, u as float64 arrays broadcastable to [S, H, W]."""
    s = np.arange(count, dtype=np.float64)[:, None, None]
    v = np.arange(height, dtype=np.float64)[None, :, None]
    u = np.arange(width, dtype=np.float64)[None, None, :]
    return s, v, u


def apply(rotations, points):
    """R[s]·p for rotations [S, 3, 3] and points [S, H, W, 3]."""
    return np.einsum("sij,shwj->shwi", rotations, points)


def expected_vggt(x):
    count, _, height, width = x.shape
    c0, c1, c2 = (x[:, channel].astype(np.float64) for channel in range(3))
    s, v, u = pixel_grid(count, height, width)
    depth = 1 + 0.5 * c0 + 1.0 * c1 + 2.0 * c2
    conf = 1 + 3 * c0
    index = np.arange(count, dtype=np.float64)
    theta = 0.05 * index
    zeros = np.zeros(count)
    pose_enc = np.stack(
        [
            -0.1 * index, 0.02 * index, zeros,
            zeros, 1.1 * np.sin(theta / 2), zeros, 1.1 * np.cos(theta / 2),
            np.full(count, 2 * math.atan(0.6 * height / width)), np.full(count, 2 * math.atan(0.6)),
        ],
        axis=-1,
    )
    fx = fy = width / 1.2
    camera = np.stack([(u - width / 2) * depth / fx, (v - height / 2) * depth / fy, depth], -1)
    translation = np.stack([-0.1 * index, 0.02 * index, zeros], -1)
    world = apply(np.swapaxes(rotation_y(theta), -1, -2), camera - translation[:, None, None, :])
    return {
        "pose_enc": pose_enc[None],
        "depth": depth[None, ..., None],
        "depth_conf": conf[None],
        "world_points": world[None],
        "world_points_conf": conf[None],
        "images": x[None],
    }


def decode_vggt(outputs, height, width):
    """world_points the way VGGT's own decode + unproject computes them from pose_enc, depth."""
    pose = outputs["pose_enc"][0].astype(np.float64)
    depth = outputs["depth"][0, ..., 0].astype(np.float64)
    rotation_cam_from_world = quaternion_xyzw_to_matrix(pose[:, 3:7])
    t_cam_from_world = pose[:, 0:3]
    fy = (height / 2) / np.tan(pose[:, 7] / 2)
    fx = (width / 2) / np.tan(pose[:, 8] / 2)
    _, v, u = pixel_grid(len(pose), height, width)
    fx, fy = fx[:, None, None], fy[:, None, None]
    camera = np.stack([(u - width / 2) * depth / fx, (v - height / 2) * depth / fy, depth], -1)
    rotation_world_from_cam = np.swapaxes(rotation_cam_from_world, -1, -2)
    t_world_from_cam = -np.einsum("sij,sj->si", rotation_world_from_cam, t_cam_from_world)
    return apply(rotation_world_from_cam, camera) + t_world_from_cam[:, None, None, :]


def expected_pi3(imgs):
    x = imgs[0]
    count, _, height, width = x.shape
    c0, c1, c2 = (x[:, channel].astype(np.float64) for channel in range(3))
    _, v, u = pixel_grid(count, height, width)
    z = 0.5 + 1.0 * c0 + 0.25 * c1 + 0.5 * c2
    fx = fy = 0.8 * width
    cx, cy = 0.5 * width + 2, 0.5 * height - 1
    local = np.stack([(u - cx) * z / fx, (v - cy) * z / fy, z], -1)
    index = np.arange(count, dtype=np.float64)
    rotation = rotation_y(0.3 + 0.05 * index)
    translation = np.stack([1 + 0.2 * index, np.full(count, -0.5), np.full(count, 2.0)], -1)
    poses = np.zeros((count, 4, 4))
    poses[:, :3, :3] = rotation
    poses[:, :3, 3] = translation
    poses[:, 3, 3] = 1
    points = apply(rotation, local) + translation[:, None, None, :]
    return {
        "local_points": local[None],
        "conf": (6 * c2 - 2)[None, ..., None],
        "camera_poses": poses[None],
        "points": points[None],
    }


def decode_pi3(outputs):
    poses = outputs["camera_poses"][0].astype(np.float64)
    local = outputs["local_points"][0].astype(np.float64)
    return apply(poses[:, :3, :3], local) + poses[:, None, None, :3, 3]


def expected_mapanything(x):
    count, _, height, width = x.shape
    c0, c1, c2 = (x[:, channel].astype(np.float64) for channel in range(3))
    _, v, u = pixel_grid(count, height, width)
    f = 0.7 * width
    x, y = np.broadcast_arrays((u - width / 2) / f, (v - height / 2) / f)
    ray = np.stack([x, y, np.ones_like(x)], -1)
    ray = ray / np.linalg.norm(ray, axis=-1, keepdims=True)
    ray = np.broadcast_to(ray, (count, height, width, 3))
    depth = 3 + 0.25 * c0 + 0.5 * c1 + 0.125 * c2
    index = np.arange(count, dtype=np.float64)
    psi = 0.04 * index
    zeros = np.zeros(count)
    trans = np.stack([0.3 * index, zeros, 1.0 * index], -1)
    quats = np.stack([zeros, np.sin(psi / 2), zeros, np.cos(psi / 2)], -1)
    pts3d = apply(rotation_y(psi), ray * depth[..., None]) + trans[:, None, None, :]
    return {
        "ray_directions": ray,
        "depth_along_ray": depth[..., None],
        "cam_trans": trans,
        "cam_quats": quats,
        "conf": 1 + c0**2,
        "metric_scaling_factor": np.ones(count),
        "pts3d": pts3d,
    }


def decode_mapanything(outputs):
    rotation = quaternion_xyzw_to_matrix(outputs["cam_quats"].astype(np.float64))
    rays = outputs["ray_directions"].astype(np.float64)
    depth = outputs["depth_along_ray"].astype(np.float64)
    return apply(rotation, rays * depth) + outputs["cam_trans"][:, None, None, :]


def expected_skyseg(x):
    return {"output": (x[:, 2:3].astype(np.float64) - x[:, 0:1])}


def random_images(rng, count, height, width):
    return rng.random((count, 3, height, width), dtype=np.float32)


def normalised(images):
    return ((images - IMAGENET_MEAN) / IMAGENET_STD).astype(np.float32)


def check_file_contract(path):
    model = onnx.load(str(path), load_external_data=False)
    if model.ir_version != 8:
        raise CheckFailed(f"ir_version {model.ir_version}, expected 8")
    opsets = {entry.domain: entry.version for entry in model.opset_import}
    if opsets != {"": 17}:
        raise CheckFailed(f"opset imports {opsets}, expected {{'': 17}}")
    if model.producer_name != "talo-fixture":
        raise CheckFailed(f"producer_name {model.producer_name!r}")
    for node in model.graph.node:
        if node.op_type == "ConstantOfShape" and not any(a.name == "value" for a in node.attribute):
            raise CheckFailed(f"ConstantOfShape {node.name} without an explicit value")
    onnx.checker.check_model(str(path), full_check=True)
    for file in [path, path.with_name(path.name + "_data")]:
        mode = stat.S_IMODE(file.stat().st_mode) if file.exists() else 0o644
        if mode != 0o644:
            raise CheckFailed(f"{file.name}: mode {oct(mode)}, expected 0o644")


def check_external_data(path):
    model = onnx.load(str(path), load_external_data=False)
    external = [t for t in model.graph.initializer if t.data_location == onnx.TensorProto.EXTERNAL]
    locations = {e.value for t in external for e in t.external_data if e.key == "location"}
    names = [t.name for t in external]
    if names != ["dummy_weight"] or locations != {path.name + "_data"}:
        raise CheckFailed(
            f"external tensors {names} in {locations}, expected dummy_weight in {path.name}_data"
        )
    size = path.with_name(path.name + "_data").stat().st_size
    if size != 65536 * 4:
        raise CheckFailed(f"{path.name}_data is {size} B, expected 262144")


def check_rejects_other_sizes(session, input_name):
    """A static fixture must refuse an input that is not its fixed size, as the real exports do."""
    try:
        session.run(None, {input_name: np.zeros((1, 3, 28, 42), np.float32)})
    except (ort.capi.onnxruntime_pybind11_state.InvalidArgument, RuntimeError):
        return
    raise CheckFailed("accepted a 28x42 input although its height and width are static")


def run(session, feeds):
    names = [output.name for output in session.get_outputs()]
    return dict(zip(names, session.run(names, feeds)))


def compare(outputs, expected):
    if set(outputs) != set(expected):
        raise CheckFailed(f"outputs {sorted(outputs)}, expected {sorted(expected)}")
    for name, value in expected.items():
        assert_close(name, outputs[name], value)


def check_fixture(directory, file_name, rng):
    path = directory / file_name
    check_file_contract(path)
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    input_name = session.get_inputs()[0].name
    sizes = DYNAMIC_SIZES
    if file_name == "vggt_static.onnx":
        sizes = [(2, 518, 518)]
    if file_name == "skyseg.onnx":
        sizes = [(1, 320, 320)]
    reference = {}
    if file_name == "mapanything_folded.onnx":
        reference["mapanything"] = ort.InferenceSession(
            str(directory / "mapanything.onnx"), providers=["CPUExecutionProvider"]
        )
    for count, height, width in sizes:
        images = random_images(rng, count, height, width)
        if file_name.startswith("vggt"):
            outputs = run(session, {input_name: images})
            compare(outputs, expected_vggt(images))
            decoded = decode_vggt(outputs, height, width)
            assert_close("world_points (decoded)", outputs["world_points"][0], decoded)
        elif file_name == "pi3.onnx":
            outputs = run(session, {input_name: images[None]})
            compare(outputs, expected_pi3(images[None]))
            assert_close("points (decoded)", outputs["points"][0], decode_pi3(outputs))
        elif file_name == "mapanything.onnx":
            outputs = run(session, {input_name: normalised(images)})
            compare(outputs, expected_mapanything(normalised(images)))
            assert_close("pts3d (decoded)", outputs["pts3d"], decode_mapanything(outputs))
        elif file_name == "mapanything_folded.onnx":
            outputs = run(session, {input_name: images})
            compare(outputs, expected_mapanything((images - IMAGENET_MEAN) / IMAGENET_STD))
            unfolded = run(reference["mapanything"], {input_name: normalised(images)})
            for name, value in unfolded.items():
                assert_close(f"{name} (vs mapanything.onnx)", outputs[name], value)
        elif file_name == "skyseg.onnx":
            outputs = run(session, {input_name: normalised(images)})
            compare(outputs, expected_skyseg(normalised(images)))
        else:
            raise CheckFailed("no oracle for this file")
    if file_name == "vggt_ext.onnx":
        check_external_data(path)
    if file_name in ("vggt_static.onnx", "skyseg.onnx"):
        check_rejects_other_sizes(session, input_name)
    shapes = ", ".join(f"S={c} H={h} W={w}" for c, h, w in sizes)
    return f"OK {file_name} ({shapes}; outputs: {', '.join(sorted(outputs))})"


FIXTURES = [
    "vggt.onnx",
    "vggt_ext.onnx",
    "vggt_static.onnx",
    "pi3.onnx",
    "mapanything.onnx",
    "mapanything_folded.onnx",
    "skyseg.onnx",
]


def main():
    default_dir = Path(__file__).resolve().parent.parent / "fixtures" / "onnx"
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dir", type=Path, default=default_dir, help=f"default: {default_dir}")
    args = parser.parse_args()
    print(f"onnx {onnx.__version__}, onnxruntime {ort.__version__}, numpy {np.__version__}")
    rng = np.random.default_rng(20261212)
    for file_name in FIXTURES:
        try:
            print(check_fixture(args.dir, file_name, rng), flush=True)
        except (CheckFailed, onnx.checker.ValidationError, FileNotFoundError) as error:
            print(f"FAIL {file_name}: {error}", file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
