#!/usr/bin/env python3
# Pinned: onnx==1.23.2 and numpy (tools/requirements-onnx.txt); no torch. Other onnx versions
# build the same graphs but may serialise different bytes, so regenerate with the pinned one.
"""Write talo's tiny ONNX fixtures: stand-ins with the I/O signatures of VGGT, Pi3,
MapAnything and the sky-segmentation net, whose outputs are closed-form functions of the input.

Usage: python3 tools/make_onnx_fixtures.py [--out DIR]   (default: <repo>/fixtures/onnx)

Every file is opset 17, IR version 8, producer "talo-fixture", passes
onnx.checker.check_model(full_check=True), and is byte-identical on regeneration.

Notation: x is the input, c0, c1, c2 = x[..., 0, :, :], x[..., 1, :, :], x[..., 2, :, :] (RGB).
S = number of images (dynamic), H, W = image height and width; s = image index 0..S-1,
v = row index 0..H-1, u = column index 0..W-1. Pixel-index convention: the centre of the
top-left pixel is (0, 0), no +0.5. R_y(a) = [[cos a, 0, sin a], [0, 1, 0], [-sin a, 0, cos a]]
is the rotation about the y axis. All tensors are float32. These formulas are the contract
the Rust tests rely on:

vggt.onnx -- input `input_images` [num_images, 3, height, width] (all three dims symbolic).
    depth             [1,S,H,W,1] = 1 + 0.5*c0 + 1.0*c1 + 2.0*c2
    depth_conf        [1,S,H,W]   = 1 + 3*c0
    world_points_conf [1,S,H,W]   = 1 + 3*c0
    pose_enc          [1,S,9]     = (tx, ty, tz, qx, qy, qz, qw, fov_h, fov_w), camera-from-world:
        theta_s = 0.05*s rad about y; q = 1.1*(0, sin(theta_s/2), 0, cos(theta_s/2)) (deliberately
        non-unit, VGGT's head does not normalise); t = (-0.1*s, 0.02*s, 0);
        fov_w = 2*atan(0.6), fov_h = 2*atan(0.6*H/W), so fx = fy = W/1.2, cx = W/2, cy = H/2.
    world_points      [1,S,H,W,3] = R_sᵀ (p_c - t_s), R_s = R_y(theta_s),
        p_c = ((u - W/2)*d/fx, (v - H/2)*d/fy, d), d = depth.
    images            [1,S,3,H,W] = x.
vggt_ext.onnx + vggt_ext.onnx_data -- the vggt.onnx graph plus an initializer `dummy_weight` of
    65,536 float32 zeros, stored as external data (one file, vggt_ext.onnx_data, 262,144 B),
    added to depth as + 0*ReduceSum(dummy_weight). Outputs equal those of vggt.onnx.
vggt_static.onnx -- the vggt.onnx graph with the input static [num_images, 3, 518, 518], like the
    public akretz export whose only dynamic axis is the image count.
pi3.onnx -- input `imgs` [1, num_images, 3, height, width].
    local_points [1,S,H,W,3] = ((u - cx)*z/fx, (v - cy)*z/fy, z),
        z = 0.5 + 1.0*c0 + 0.25*c1 + 0.5*c2, fx = fy = 0.8*W, cx = 0.5*W + 2, cy = 0.5*H - 1.
    conf         [1,S,H,W,1] = 6*c2 - 2 (logits).
    camera_poses [1,S,4,4]   = camera-to-world [[R, t], [0, 0, 0, 1]], R = R_y(0.3 + 0.05*s),
        t = (1 + 0.2*s, -0.5, 2) (not the identity at s = 0, on purpose).
    points       [1,S,H,W,3] = R*local_points + t.
mapanything.onnx -- input `img` [num_images, 3, height, width], meant to be ImageNet-normalised
    (mean 0.485, 0.456, 0.406, std 0.229, 0.224, 0.225); the graph uses the values it gets.
    Views are stacked on axis 0, no batch dim.
    ray_directions        [S,H,W,3] = r/|r|, r = ((u - W/2)/f, (v - H/2)/f, 1), f = 0.7*W.
    depth_along_ray       [S,H,W,1] = 3 + 0.25*c0 + 0.5*c1 + 0.125*c2
    cam_trans             [S,3]     = (0.3*s, 0, 1.0*s)
    cam_quats             [S,4]     = (x, y, z, w) = (0, sin(psi_s/2), 0, cos(psi_s/2)), unit,
        camera-to-world rotation R = R_y(psi_s), psi_s = 0.04*s rad.
    conf                  [S,H,W]   = 1 + c0^2
    metric_scaling_factor [S]       = 1.0
    pts3d                 [S,H,W,3] = R*(ray_directions*depth_along_ray) + cam_trans.
mapanything_folded.onnx -- the same outputs, but `img` is RGB in [0, 1] and the graph first
    applies the ImageNet normalisation (x - mean)/std itself, then the formulas of mapanything.onnx
    on the normalised channels.
skyseg.onnx -- like the public U^2-Net sky-segmentation export: input `input` [1,3,320,320]
    static, ImageNet-normalised RGB; output `output` [1,1,320,320] = c2 - c0 (higher = sky).
"""

import argparse
import math
import os
import sys
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

PINNED_ONNX = "1.23.2"
OPSET = 17
IR_VERSION = 8
PRODUCER = "talo-fixture"
EXTERNAL_WEIGHT_COUNT = 64 * 1024
SKYSEG_SIDE = 320
VGGT_STATIC_SIDE = 518
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class GraphBuilder:
    """Appends nodes in creation order, which is topological because every input exists first.

    Python numbers passed as node inputs become float32 scalar initializers (one per value).
    """

    def __init__(self):
        self.nodes = []
        self.initializers = []
        self._constants = {}
        self._count = 0

    def _fresh(self, hint):
        self._count += 1
        return f"{hint}_{self._count}"

    def const(self, value, dtype=np.float32, name=None):
        array = np.asarray(value, dtype=dtype)
        key = (array.dtype.str, array.shape, array.tobytes())
        if name is None and key in self._constants:
            return self._constants[key]
        tensor_name = name or self._fresh("const")
        self.initializers.append(numpy_helper.from_array(array, tensor_name))
        if name is None:
            self._constants[key] = tensor_name
        return tensor_name

    def ints(self, values):
        return self.const(values, dtype=np.int64)

    def _input(self, value):
        return value if isinstance(value, str) else self.const(value)

    def op(self, op_type, *inputs, out=None, **attrs):
        output = out or self._fresh(op_type.lower())
        names = [self._input(value) for value in inputs]
        self.nodes.append(
            helper.make_node(op_type, names, [output], name=f"{op_type}_{output}", **attrs)
        )
        return output

    def add(self, a, b, out=None):
        return self.op("Add", a, b, out=out)

    def sub(self, a, b, out=None):
        return self.op("Sub", a, b, out=out)

    def mul(self, a, b, out=None):
        return self.op("Mul", a, b, out=out)

    def div(self, a, b, out=None):
        return self.op("Div", a, b, out=out)

    def affine(self, bias, terms, out=None):
        """bias + sum(weight * tensor) over (weight, tensor) pairs."""
        total = bias
        for index, (weight, tensor) in enumerate(terms):
            last = index == len(terms) - 1
            total = self.add(total, self.mul(tensor, weight), out=out if last else None)
        return total

    def filled(self, shape, value, out=None):
        """ConstantOfShape with an explicit float32 value (never the implicit default)."""
        fill = helper.make_tensor("value", TensorProto.FLOAT, [1], [value])
        return self.op("ConstantOfShape", shape, out=out, value=fill)

    def unsqueeze(self, tensor, axes, out=None):
        return self.op("Unsqueeze", tensor, self.ints(axes), out=out)

    def concat(self, tensors, axis, out=None):
        return self.op("Concat", *tensors, out=out, axis=axis)

    def stack_last(self, tensors, out=None):
        """Stack same-shape tensors on a new last axis."""
        return self.concat([self.unsqueeze(t, [-1]) for t in tensors], axis=-1, out=out)


class ImageGrid:
    """Channels and pixel/image index grids of an [S, 3, H, W] tensor, all built in the graph.

    c0, c1, c2: [S, H, W]; s: [S, 1, 1]; v: [1, H, 1]; u: [1, 1, W] (float32 indices);
    s_column: [S, 1]; height, width: float32 scalars; shape_s, shape_s1, shape_shw: the int64
    shapes [S], [S, 1], [S, H, W].
    """

    def __init__(self, b, x):
        shape = b.op("Shape", x)
        self.shape_s = b.op("Gather", shape, b.ints([0]), axis=0)
        self.shape_s1 = b.concat([self.shape_s, b.ints([1])], axis=0)
        self.shape_shw = b.op("Gather", shape, b.ints([0, 2, 3]), axis=0)
        self.height = b.op("Cast", b.op("Gather", shape, b.ints(2), axis=0), to=TensorProto.FLOAT)
        self.width = b.op("Cast", b.op("Gather", shape, b.ints(3), axis=0), to=TensorProto.FLOAT)
        self.s = self._index(b, shape, 0, [-1, 1, 1])
        self.s_column = b.op("Reshape", self.s, b.ints([-1, 1]))
        self.v = self._index(b, shape, 2, [1, -1, 1])
        self.u = self._index(b, shape, 3, [1, 1, -1])
        self.c0, self.c1, self.c2 = (
            b.op("Gather", x, b.ints(channel), axis=1) for channel in range(3)
        )

    @staticmethod
    def _index(b, shape, axis, grid_shape):
        limit = b.op("Gather", shape, b.ints(axis), axis=0)
        indices = b.op("Range", b.ints(0), limit, b.ints(1))
        as_float = b.op("Cast", indices, to=TensorProto.FLOAT)
        return b.op("Reshape", as_float, b.ints(grid_shape))


def rotate_y(b, angle, x, z):
    """(x, z) of R_y(angle)·(x, ·, z): (cos·x + sin·z, −sin·x + cos·z)."""
    cos, sin = b.op("Cos", angle), b.op("Sin", angle)
    x_out = b.add(b.mul(cos, x), b.mul(sin, z))
    z_out = b.sub(b.mul(cos, z), b.mul(sin, x))
    return x_out, z_out


def build_vggt(b, x, external_weight=False):
    """VGGT outputs (see the module docstring) from x [S, 3, H, W]."""
    g = ImageGrid(b, x)
    depth_shw = b.affine(1.0, [(0.5, g.c0), (1.0, g.c1), (2.0, g.c2)])
    if external_weight:
        weight = b.const(np.zeros(EXTERNAL_WEIGHT_COUNT, np.float32), name="dummy_weight")
        nothing = b.mul(b.op("ReduceSum", weight, keepdims=0), 0.0)
        depth_shw = b.add(depth_shw, nothing)
    b.unsqueeze(depth_shw, [0, 4], out="depth")
    conf = b.affine(1.0, [(3.0, g.c0)])
    b.unsqueeze(conf, [0], out="depth_conf")
    b.unsqueeze(conf, [0], out="world_points_conf")

    # pose_enc: camera-from-world, rotation R_y(theta) about y, t = (-0.1 s, 0.02 s, 0).
    theta = b.mul(g.s_column, 0.05)
    half = b.mul(theta, 0.5)
    zero = b.filled(g.shape_s1, 0.0)
    fov_w = b.filled(g.shape_s1, 2.0 * math.atan(0.6))
    fov_h_scalar = b.mul(b.op("Atan", b.mul(b.div(g.height, g.width), 0.6)), 2.0)
    fov_h = b.op("Expand", fov_h_scalar, g.shape_s1)
    columns = [
        b.mul(g.s_column, -0.1),
        b.mul(g.s_column, 0.02),
        zero,
        zero,
        b.mul(b.op("Sin", half), 1.1),
        zero,
        b.mul(b.op("Cos", half), 1.1),
        fov_h,
        fov_w,
    ]
    b.unsqueeze(b.concat(columns, axis=1), [0], out="pose_enc")

    # world_points = R_sᵀ (p_c − t_s); R_sᵀ = R_y(−theta).
    focal = b.div(g.width, 1.2)  # fx = fy
    half_w, half_h = b.mul(g.width, 0.5), b.mul(g.height, 0.5)
    x_cam = b.div(b.mul(b.sub(g.u, half_w), depth_shw), focal)
    y_cam = b.div(b.mul(b.sub(g.v, half_h), depth_shw), focal)
    x_rel = b.add(x_cam, b.mul(g.s, 0.1))
    y_rel = b.sub(y_cam, b.mul(g.s, 0.02))
    x_world, z_world = rotate_y(b, b.mul(g.s, -0.05), x_rel, depth_shw)
    b.unsqueeze(b.stack_last([x_world, y_rel, z_world]), [0], out="world_points")
    b.unsqueeze(x, [0], out="images")


def build_pi3(b, imgs):
    """Pi3 outputs from imgs [1, S, 3, H, W]."""
    x = b.op("Squeeze", imgs, b.ints([0]))
    g = ImageGrid(b, x)
    z = b.affine(0.5, [(1.0, g.c0), (0.25, g.c1), (0.5, g.c2)])
    focal = b.mul(g.width, 0.8)  # fx = fy
    cx = b.add(b.mul(g.width, 0.5), 2.0)
    cy = b.sub(b.mul(g.height, 0.5), 1.0)
    x_local = b.div(b.mul(b.sub(g.u, cx), z), focal)
    y_local = b.div(b.mul(b.sub(g.v, cy), z), focal)
    b.unsqueeze(b.stack_last([x_local, y_local, z]), [0], out="local_points")
    b.unsqueeze(b.affine(-2.0, [(6.0, g.c2)]), [0, 4], out="conf")

    # camera_poses: camera-to-world [[R_y(angle), t], [0, 0, 0, 1]].
    angle = b.add(b.mul(g.s_column, 0.05), 0.3)
    cos, sin = b.op("Cos", angle), b.op("Sin", angle)
    tx = b.add(b.mul(g.s_column, 0.2), 1.0)
    zero, one = b.filled(g.shape_s1, 0.0), b.filled(g.shape_s1, 1.0)
    ty, tz = b.filled(g.shape_s1, -0.5), b.filled(g.shape_s1, 2.0)
    minus_sin = b.op("Neg", sin)
    rows = [
        cos, zero, sin, tx,
        zero, one, zero, ty,
        minus_sin, zero, cos, tz,
        zero, zero, zero, one,
    ]
    b.op("Reshape", b.concat(rows, axis=1), b.ints([1, -1, 4, 4]), out="camera_poses")

    angle_grid = b.add(b.mul(g.s, 0.05), 0.3)
    x_rot, z_rot = rotate_y(b, angle_grid, x_local, z)
    x_world = b.add(x_rot, b.add(b.mul(g.s, 0.2), 1.0))
    y_world = b.sub(y_local, 0.5)
    z_world = b.add(z_rot, 2.0)
    b.unsqueeze(b.stack_last([x_world, y_world, z_world]), [0], out="points")


def build_mapanything(b, img, fold_normalisation=False):
    """MapAnything outputs from img [S, 3, H, W] (normalised, or [0, 1] when folded)."""
    x = img
    if fold_normalisation:
        mean = b.const(np.reshape(IMAGENET_MEAN, (1, 3, 1, 1)))
        std = b.const(np.reshape(IMAGENET_STD, (1, 3, 1, 1)))
        x = b.div(b.sub(img, mean), std)
    g = ImageGrid(b, x)
    focal = b.mul(g.width, 0.7)
    ray_x = b.div(b.sub(g.u, b.mul(g.width, 0.5)), focal)
    ray_y = b.div(b.sub(g.v, b.mul(g.height, 0.5)), focal)
    norm = b.op("Sqrt", b.add(b.add(b.mul(ray_x, ray_x), b.mul(ray_y, ray_y)), 1.0))
    ray = [
        b.op("Expand", b.div(component, norm), g.shape_shw) for component in (ray_x, ray_y, 1.0)
    ]
    b.stack_last(ray, out="ray_directions")
    depth = b.affine(3.0, [(0.25, g.c0), (0.5, g.c1), (0.125, g.c2)])
    b.unsqueeze(depth, [-1], out="depth_along_ray")

    zero = b.filled(g.shape_s1, 0.0)
    b.concat([b.mul(g.s_column, 0.3), zero, g.s_column], axis=1, out="cam_trans")
    half = b.mul(g.s_column, 0.02)
    b.concat([zero, b.op("Sin", half), zero, b.op("Cos", half)], axis=1, out="cam_quats")
    b.affine(1.0, [(1.0, b.mul(g.c0, g.c0))], out="conf")
    b.filled(g.shape_s, 1.0, out="metric_scaling_factor")

    point = [b.mul(component, depth) for component in ray]
    x_rot, z_rot = rotate_y(b, b.mul(g.s, 0.04), point[0], point[2])
    x_world = b.add(x_rot, b.mul(g.s, 0.3))
    z_world = b.add(z_rot, g.s)
    b.stack_last([x_world, point[1], z_world], out="pts3d")


def build_skyseg(b, x):
    """Sky score c2 − c0 from x [1, 3, 320, 320], keeping the channel axis."""
    red = b.op("Gather", x, b.ints([0]), axis=1)
    blue = b.op("Gather", x, b.ints([2]), axis=1)
    b.sub(blue, red, out="output")


def value_info(name, dims):
    return helper.make_tensor_value_info(name, TensorProto.FLOAT, dims)


def vggt_signature(height, width):
    inputs = [value_info("input_images", ["num_images", 3, height, width])]
    outputs = [
        value_info("pose_enc", [1, "num_images", 9]),
        value_info("depth", [1, "num_images", height, width, 1]),
        value_info("depth_conf", [1, "num_images", height, width]),
        value_info("world_points", [1, "num_images", height, width, 3]),
        value_info("world_points_conf", [1, "num_images", height, width]),
        value_info("images", [1, "num_images", 3, height, width]),
    ]
    return inputs, outputs


def pi3_signature():
    inputs = [value_info("imgs", [1, "num_images", 3, "height", "width"])]
    outputs = [
        value_info("points", [1, "num_images", "height", "width", 3]),
        value_info("local_points", [1, "num_images", "height", "width", 3]),
        value_info("conf", [1, "num_images", "height", "width", 1]),
        value_info("camera_poses", [1, "num_images", 4, 4]),
    ]
    return inputs, outputs


def mapanything_signature():
    inputs = [value_info("img", ["num_images", 3, "height", "width"])]
    outputs = [
        value_info("pts3d", ["num_images", "height", "width", 3]),
        value_info("ray_directions", ["num_images", "height", "width", 3]),
        value_info("depth_along_ray", ["num_images", "height", "width", 1]),
        value_info("cam_trans", ["num_images", 3]),
        value_info("cam_quats", ["num_images", 4]),
        value_info("conf", ["num_images", "height", "width"]),
        value_info("metric_scaling_factor", ["num_images"]),
    ]
    return inputs, outputs


def skyseg_signature():
    side = SKYSEG_SIDE
    return [value_info("input", [1, 3, side, side])], [value_info("output", [1, 1, side, side])]


def fixtures():
    """(file name, graph name, signature, build function) for every fixture."""
    return [
        ("vggt.onnx", "vggt", vggt_signature("height", "width"), build_vggt),
        ("vggt_ext.onnx", "vggt_ext", vggt_signature("height", "width"),
         lambda b, x: build_vggt(b, x, external_weight=True)),
        ("vggt_static.onnx", "vggt_static",
         vggt_signature(VGGT_STATIC_SIDE, VGGT_STATIC_SIDE), build_vggt),
        ("pi3.onnx", "pi3", pi3_signature(), build_pi3),
        ("mapanything.onnx", "mapanything", mapanything_signature(), build_mapanything),
        ("mapanything_folded.onnx", "mapanything_folded", mapanything_signature(),
         lambda b, x: build_mapanything(b, x, fold_normalisation=True)),
        ("skyseg.onnx", "skyseg", skyseg_signature(), build_skyseg),
    ]


def make_model(graph_name, signature, build):
    inputs, outputs = signature
    b = GraphBuilder()
    build(b, inputs[0].name)
    graph = helper.make_graph(b.nodes, graph_name, inputs, outputs, initializer=b.initializers)
    model = helper.make_model(
        graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name=PRODUCER
    )
    model.ir_version = IR_VERSION
    onnx.checker.check_model(model, full_check=True)
    return model


def save(model, path):
    """Write the model; the large initializer goes to <name>_data when there is one."""
    external = any(t.name == "dummy_weight" for t in model.graph.initializer)
    data_path = path.with_name(path.name + "_data")
    if data_path.exists():
        data_path.unlink()  # onnx appends to an existing data file
    if external:
        onnx.save_model(
            model,
            str(path),
            save_as_external_data=True,
            all_tensors_to_one_file=True,
            location=data_path.name,
            size_threshold=1024,
        )
        onnx.checker.check_model(str(path), full_check=True)
        os.chmod(data_path, 0o644)  # onnx creates it 0600
        written = [path, data_path]
    else:
        onnx.save_model(model, str(path))
        written = [path]
    os.chmod(path, 0o644)
    return written


def main():
    default_out = Path(__file__).resolve().parent.parent / "fixtures" / "onnx"
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=default_out, help=f"default: {default_out}")
    args = parser.parse_args()
    if onnx.__version__ != PINNED_ONNX:
        print(f"warning: onnx {onnx.__version__}, fixtures are pinned to {PINNED_ONNX}; "
              "the bytes may differ", file=sys.stderr)
    args.out.mkdir(parents=True, exist_ok=True)
    for file_name, graph_name, signature, build in fixtures():
        model = make_model(graph_name, signature, build)
        for path in save(model, args.out / file_name):
            print(f"{path} {path.stat().st_size} B", file=sys.stderr)


if __name__ == "__main__":
    main()
