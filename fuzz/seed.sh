#!/usr/bin/env bash
# Seeds fuzz/corpus/<target>/ with valid inputs for every fuzz target: the real sample files of
# ../shared/data (Waymo v1/v2, ROS 2 MCAP), a small synthetic run made by talo itself (its
# scene.json, a window, alignment.json, TUM, PLY and LAS outputs), a few message payloads and a
# seven-table nuScenes data root written here. Run from anywhere:
#
#   fuzz/seed.sh [DATA_DIR]        # DATA_DIR defaults to ../shared/data beside the project
set -euo pipefail
cd "$(dirname "$0")"
DATA=${1:-../../shared/data}
TALO=${TALO:-../target/debug/talo}
[ -x "$TALO" ] || (cd .. && cargo build --locked --no-default-features --bin talo)
corpus=corpus
mkdir -p "$corpus"/{tum,ply,las,npz,scene_json,alignment_json,tfrecord,waymo_parquet,nuscenes,mcap,mcap_messages}

# Real recordings.
cp "$DATA"/waymo/v1/*.tfrecord "$corpus/tfrecord/"
cp "$DATA"/mcap/*.mcap "$corpus/mcap/"
# waymo_parquet: the first byte chooses the reader (0 vehicle pose, 1 camera, 2 LiDAR calibration).
for component in vehicle_pose camera_calibration lidar_calibration; do
  case $component in vehicle_pose) b='\x00' ;; camera_calibration) b='\x01' ;; *) b='\x02' ;; esac
  for file in "$DATA"/waymo/v2-mock/$component.parquet "$DATA"/waymo/v2/$component/*.parquet; do
    [ -f "$file" ] || continue
    { printf "$b"; cat "$file"; } > "$corpus/waymo_parquet/$component-$(basename "$(dirname "$file")")"
  done
done

# talo's own files, from a small synthetic run.
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
"$TALO" -q synth -o "$work/scene" --rig waymo5 --frames 6 --width 64 --height 48 --seed 1
"$TALO" -q reconstruct "$work/scene" -o "$work/run" --simulate case1 --network-size 56x42
"$TALO" -q export "$work/run" --las "$work/map.las"
cp "$work/scene/scene.json" "$corpus/scene_json/"
cp "$work/run/alignment.json" "$corpus/alignment_json/"
# The cache's window file is in its compact layout (a `pixels` array); numpy writes the full one.
cp "$work/run/windows/w00000.npz" "$corpus/npz/compact.npz"
python3 - "$corpus/npz/full.npz" <<'PY' || echo "fuzz/seed.sh: no numpy: no full-layout npz seed" >&2
import sys
import numpy as np
K = np.array([[[50.0, 0, 3], [0, 50.0, 2], [0, 0, 1]]])
np.savez(sys.argv[1], frame=np.array([0], np.int32), camera=np.array([0], np.int32), K=K,
         T_window_from_camera=np.eye(4)[None], points=np.ones((1, 4, 6, 3), np.float32),
         conf=np.linspace(0, 2, 24, dtype=np.float32).reshape(1, 4, 6),
         rgb=np.zeros((1, 4, 6, 3), np.uint8))
PY
cp "$work/run/trajectory.tum" "$corpus/tum/"
cp "$work/run/map.ply" "$corpus/ply/"
cp "$work/map.las" "$corpus/las/"

# mcap_messages: the first byte chooses the channel (mcap_messages.rs); a CDR TFMessage with one
# transform and an empty Foxglove protobuf message of each kind.
printf '\x00' > "$corpus/mcap_messages/foxglove-image-empty"
printf '\x02' > "$corpus/mcap_messages/foxglove-calibration-empty"
printf '\x04' > "$corpus/mcap_messages/foxglove-transform-empty"

# nuscenes: one scene of two samples, CAM_FRONT and LIDAR_TOP key frames naming the files the
# target writes beside the tables (fuzz/src/lib.rs), the seven tables separated by NUL bytes.
python3 - "$corpus/nuscenes/two-samples" <<'PY'
import json, sys
t = lambda kind, i: f"{kind:02x}{i:030x}"
I = [1.0, 0.0, 0.0, 0.0]
scene = [{"token": t(1, 0), "name": "scene-0001", "description": "", "log_token": t(7, 0),
          "nbr_samples": 2, "first_sample_token": t(2, 0)}]
sample = [{"token": t(2, i), "timestamp": 1_532_402_927_647_951 + 500_000 * i, "scene_token": t(1, 0),
           "next": t(2, i + 1) if i == 0 else ""} for i in range(2)]
sample_data, ego_pose = [], []
for i in range(2):
    for c, (channel, filename) in enumerate([("CAM_FRONT", "samples/CAM_FRONT/front.jpg"),
                                             ("LIDAR_TOP", "samples/LIDAR_TOP/top.pcd.bin")]):
        k = 2 * i + c
        sample_data.append({"token": t(3, k), "sample_token": t(2, i), "ego_pose_token": t(5, k),
            "calibrated_sensor_token": t(4, c), "filename": filename,
            "width": 16 if c == 0 else 0, "height": 16 if c == 0 else 0,
            "timestamp": sample[i]["timestamp"], "is_key_frame": True, "prev": t(3, k - 2) if i else ""})
        ego_pose.append({"token": t(5, k), "translation": [2.0 * i, 0.0, 0.0], "rotation": I})
calibrated = [
    {"token": t(4, 0), "sensor_token": t(6, 0), "translation": [1.7, 0.0, 1.5],
     "rotation": [0.5, -0.5, 0.5, -0.5], "camera_intrinsic": [[12.0, 0, 8.0], [0, 12.0, 8.0], [0, 0, 1]]},
    {"token": t(4, 1), "sensor_token": t(6, 1), "translation": [0.9, 0.0, 1.8], "rotation": I,
     "camera_intrinsic": []},
]
sensor = [{"token": t(6, 0), "channel": "CAM_FRONT"}, {"token": t(6, 1), "channel": "LIDAR_TOP"}]
log = [{"token": t(7, 0), "logfile": "n015", "vehicle": "n015", "date_captured": "2018-07-24",
        "location": "singapore-onenorth"}]
tables = [scene, sample, sample_data, calibrated, ego_pose, sensor, log]
open(sys.argv[1], "wb").write(b"\0".join(json.dumps(x).encode() for x in tables))
PY
echo "seeded $(find "$corpus" -type f | wc -l) inputs under fuzz/$corpus/"
