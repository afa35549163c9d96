#!/usr/bin/env bash
# The end-to-end benchmark suite (BENCHMARKS.md): times real talo commands on synthetic scenes and
# prints Markdown tables — the machine and its load, then
#   1. one scene (waymo5, FRAMES frames at 480×320, simulated case 3 at 518×350), median of RUNS
#      runs with peak memory: synth, reconstruct (predictions, alignment, outputs), re-alignment
#      from the cache by TALO / Sim(3) / SL(4) (per-window median and the TPS refits), export to
#      PLY and LAS (points per second), export to MCAP and its ingest back (MB per second), eval
#      (Chamfer and F-score against the LiDAR);
#   2. the scaling study: reconstruct at each of SCALING frames, once each, with per-window times,
#      peak memory and the window cache's bytes per frame; then again with --drop-windows, with
#      the run folder's peak on disk.
#
#   tools/bench.sh [OUT_DIR]            # defaults below; override with the environment:
#   FRAMES=40 RUNS=3 SCALING="20 40 80 160" TALO=target/release/talo tools/bench.sh /tmp/talo-bench
#
# Peak memory is the maximum resident set size that GNU time reports (/usr/bin/time -v).
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-/tmp/talo-bench}
FRAMES=${FRAMES:-40}
RUNS=${RUNS:-3}
SCALING=${SCALING:-"20 40 80 160"}
TALO=${TALO:-target/release/talo}
[ -x /usr/bin/time ] || { echo "tools/bench.sh: needs GNU time at /usr/bin/time (apt-get install -y time)" >&2; exit 2; }
[ -n "${TALO_SKIP_BUILD:-}" ] || [ "$TALO" != target/release/talo ] || cargo build --release --locked --bin talo
TALO=$(realpath "$TALO")
rm -rf "$OUT"
mkdir -p "$OUT"
log="$OUT/measurements.jsonl"
: > "$log"
SYNTH=(--rig waymo5 --width 480 --height 320 --seed 1)
SIM=(--simulate case3 --network-size 518x350)

# measure NAME RUN_DIR -- COMMAND…: runs COMMAND under GNU time and appends a JSON line with its
# wall time and peak RSS (and RUN_DIR, whose run.json and outputs the summary reads, or "-").
measure() {
  local name=$1 run=$2
  shift 3
  /usr/bin/time -f '%e %M' -o "$OUT/time.txt" "$@" > /dev/null
  read -r wall rss_kb < "$OUT/time.txt"
  printf '{"name": "%s", "run": "%s", "wall_s": %s, "rss_kb": %s}\n' "$name" "$run" "$wall" "$rss_kb" >> "$log"
}

# watch_disk DIR FILE: writes to FILE the most bytes DIR has held, polled every 0.1 s until killed.
watch_disk() {
  local peak=0 bytes
  while :; do
    bytes=$(du -sb "$1" 2>/dev/null | cut -f1) || bytes=0
    if [ "${bytes:-0}" -gt "$peak" ]; then peak=$bytes; echo "$peak" > "$2"; fi
    sleep 0.1
  done
}

scene="$OUT/scene-$FRAMES"
for i in $(seq "$RUNS"); do
  rm -rf "$scene"
  measure synth - -- "$TALO" -q synth -o "$scene" --frames "$FRAMES" "${SYNTH[@]}"
done
# Every run into a new folder, so that none reuses a cache.
for i in $(seq "$RUNS"); do
  rm -rf "$OUT/run"
  measure reconstruct "$OUT/run" -- "$TALO" -q reconstruct "$scene" -o "$OUT/run" "${SIM[@]}"
done
for method in talo sim3 sl4; do
  for i in $(seq "$RUNS"); do
    rm -rf "$OUT/align-$method"
    measure "align-$method" "$OUT/align-$method" -- "$TALO" -q reconstruct "$scene" \
      -o "$OUT/align-$method" --predictions "$OUT/run/windows" --align "$method"
  done
done
for format in ply las; do
  for i in $(seq "$RUNS"); do
    measure "export-$format" "$OUT/run" -- "$TALO" -q export "$OUT/run" "--$format" "$OUT/map.$format"
  done
done
# The run as a Foxglove recording (each frame's images, calibrations, poses and points), then
# ingested back into a scene folder: ingest's throughput on a recording of this size.
for i in $(seq "$RUNS"); do
  measure export-mcap "$OUT/run" -- "$TALO" -q export "$OUT/run" --mcap "$OUT/run.mcap"
done
for i in $(seq "$RUNS"); do
  rm -rf "$OUT/ingested"
  measure ingest-mcap "$OUT/ingested" -- "$TALO" -q ingest mcap "$OUT/run.mcap" -o "$OUT/ingested" --hz all
done
for i in $(seq "$RUNS"); do
  measure eval "$OUT/run" -- "$TALO" -q eval "$OUT/run" --json
done
for frames in $SCALING; do
  rm -rf "$OUT/scaling-scene"
  "$TALO" -q synth -o "$OUT/scaling-scene" --frames "$frames" "${SYNTH[@]}"
  rm -rf "$OUT/scaling-$frames"
  measure "scaling-$frames" "$OUT/scaling-$frames" -- "$TALO" -q reconstruct "$OUT/scaling-scene" \
    -o "$OUT/scaling-$frames" "${SIM[@]}"
  du -sb "$OUT/scaling-$frames/windows" | cut -f1 > "$OUT/scaling-$frames/windows.bytes"
  # The same run keeping no windows: the run folder's peak on disk.
  rm -rf "$OUT/dropping-$frames"
  echo 0 > "$OUT/dropping-$frames.peak"
  watch_disk "$OUT/dropping-$frames" "$OUT/dropping-$frames.peak" &
  watcher=$!
  measure "dropping-$frames" "$OUT/dropping-$frames" -- "$TALO" -q reconstruct "$OUT/scaling-scene" \
    -o "$OUT/dropping-$frames" "${SIM[@]}" --drop-windows
  kill "$watcher"
  wait "$watcher" 2>/dev/null || true
  cmp -s "$OUT/scaling-$frames/map.ply" "$OUT/dropping-$frames/map.ply" \
    || { echo "tools/bench.sh: --drop-windows wrote another map.ply at $frames frames" >&2; exit 1; }
  rm -rf "$OUT/dropping-$frames"
done
rm -rf "$OUT/scaling-scene"

python3 - "$log" "$FRAMES" "$("$TALO" --version) ($(git describe --always --dirty 2>/dev/null || echo '?'))" <<'PY'
import json, os, platform, statistics, sys
rows = [json.loads(line) for line in open(sys.argv[1])]
frames = int(sys.argv[2])
def run_json(run):
    return json.load(open(os.path.join(run, "run.json")))
def median(values):
    return statistics.median(values) if values else float("nan")
def group(name):
    return [r for r in rows if r["name"] == name]
def ply_points(path):
    with open(path, "rb") as f:
        for line in f:
            if line.startswith(b"element vertex"):
                return int(line.split()[2])
            if line.startswith(b"end_header"):
                return 0
cpu = next((l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo") if l.startswith("model name")), "?")
print(f"Machine: {os.cpu_count()} cores ({cpu}), "
      f"{os.sysconf('SC_PAGE_SIZE') * os.sysconf('SC_PHYS_PAGES') / 2**30:.0f} GiB; "
      f"{platform.system()} {platform.release()}; load average at the end "
      + " ".join(f"{x:.2f}" for x in os.getloadavg()))
print(f"Binary: {sys.argv[3]}")
print()
points = ply_points(os.path.join(os.path.dirname(sys.argv[1]), "run", "map.ply"))
print(f"## One scene: waymo5, {frames} frames at 480×320, simulated case 3 at 518×350 "
      f"(median of {len(group('synth'))} runs; map {points:,} points)")
print()
print("| step | wall s | peak RSS MB | detail |")
print("|---|---:|---:|---|")
def line(name, label, detail=""):
    g = group(name)
    if g:
        print(f"| {label} | {median([r['wall_s'] for r in g]):.2f} | "
              f"{median([r['rss_kb'] for r in g]) / 1024:.0f} | {detail} |")
line("synth", "synth")
r = run_json(group("reconstruct")[-1]["run"])
t = r["timings"]
line("reconstruct", "reconstruct (simulated model)",
     f"predictions {t['predictions_s']:.2f} s, align {t['align_s']:.2f} s, outputs {t['outputs_s']:.2f} s "
     f"(last run); {len(r['windows'])} windows")
for method in ["talo", "sim3", "sl4"]:
    g = group(f"align-{method}")
    if not g:
        continue
    stats = run_json(g[-1]["run"])["alignment"]["stats"]
    per_window = [w["align_ms"] for w in stats["windows"][1:]]
    refits = stats.get("refits", [])
    detail = f"per window {median(per_window):.0f} ms (median, excluding TPS)"
    if refits:
        detail += (f"; {len(refits)} TPS refits, median {median([x['fit_ms'] for x in refits]):.0f} ms "
                   f"({median([x['control_points'] for x in refits]):.0f} control points)")
    t = run_json(g[-1]["run"])["timings"]
    detail += f"; align {t['align_s']:.2f} s, outputs {t['outputs_s']:.2f} s"
    line(f"align-{method}", f"re-align from the cache: {method}", detail)
for format in ["ply", "las", "mcap"]:
    g = group(f"export-{format}")
    if g:
        rate = points / median([x["wall_s"] for x in g]) / 1e6
        line(f"export-{format}", f"export --{format}", f"{rate:.2f} M points/s")
g = group("ingest-mcap")
if g:
    recording = os.path.join(os.path.dirname(sys.argv[1]), "run.mcap")
    images = sum(len(files) for _, _, files in os.walk(os.path.join(g[-1]["run"], "images")))
    wall = median([x["wall_s"] for x in g])
    line("ingest-mcap", "ingest mcap (that recording)",
         f"{os.path.getsize(recording) / 1e6:.0f} MB at {os.path.getsize(recording) / 1e6 / wall:.0f} MB/s; "
         f"{images} images, {images / wall:.0f} a second")
line("eval", "eval (trajectory, Chamfer, F-score, truth error)")
print()
print("## Scaling study: reconstruct (simulated case 3) by length")
print()
print("| frames | windows | wall s | predictions s | align s | outputs s | per-window align ms (median) | peak RSS MB | cache MB/frame | map.ply MB |")
print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
for g in [x for x in rows if x["name"].startswith("scaling-")]:
    n = int(g["name"].split("-")[1])
    r = run_json(g["run"])
    t = r["timings"]
    per_window = [w["align_ms"] for w in r["alignment"]["stats"]["windows"][1:]]
    cache = int(open(os.path.join(g["run"], "windows.bytes")).read())
    ply = os.path.getsize(os.path.join(g["run"], "map.ply"))
    print(f"| {n} | {len(r['windows'])} | {g['wall_s']:.1f} | {t['predictions_s']:.1f} | {t['align_s']:.1f} | "
          f"{t['outputs_s']:.1f} | {median(per_window):.0f} | {g['rss_kb'] / 1024:.0f} | "
          f"{cache / n / 1e6:.1f} | {ply / 1e6:.0f} |")
print()
print("With `--drop-windows` (each window predicted as the alignment reaches it and its file removed once")
print("read; `map.ply` checked equal to the run above): the run folder's peak on disk, polled every 0.1 s.")
print()
print("| frames | wall s | peak RSS MB | run folder peak MB | per frame MB | kept windows' cache MB |")
print("|---:|---:|---:|---:|---:|---:|")
for g in [x for x in rows if x["name"].startswith("dropping-")]:
    n = int(g["name"].split("-")[1])
    peak = int(open(g["run"] + ".peak").read())
    cache = int(open(os.path.join(os.path.dirname(g["run"]), f"scaling-{n}", "windows.bytes")).read())
    print(f"| {n} | {g['wall_s']:.1f} | {g['rss_kb'] / 1024:.0f} | {peak / 1e6:.0f} | {peak / n / 1e6:.1f} | "
          f"{cache / 1e6:.0f} |")
PY
