#!/usr/bin/env bash
# TALO against the Sim(3) (VGGT-Long) and SL(4) (VGGT-SLAM) alignments on the same cached
# predictions, over synthetic scenes: every rig × case × seed is synthesised, predicted once by the
# simulated model (cached in the TALO run), re-aligned by each baseline from that cache, evaluated,
# and summarised as the paper-style table (per scene, then averaged per case and method; failures,
# ATE > 5% of the path length, marked with !).
#
#   tools/compare.sh [OUT_DIR]          # defaults below; override with the environment:
#   RIGS="waymo5 nuscenes6 mono" CASES="case1 case2 case3" SEEDS="0 1" FRAMES=16 SIZE=320x192 \
#   NETWORK=224x126 TALO=target/release/talo tools/compare.sh /tmp/talo-compare
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-/tmp/talo-compare}
RIGS=${RIGS:-"waymo5 nuscenes6 mono"}
CASES=${CASES:-"case1 case2 case3"}
SEEDS=${SEEDS:-"0 1"}
FRAMES=${FRAMES:-16}
SIZE=${SIZE:-320x192}
NETWORK=${NETWORK:-224x126}
TALO=${TALO:-target/release/talo}
[ -x "$TALO" ] || cargo build --release --bin talo
mkdir -p "$OUT"
results="$OUT/results.jsonl"
: > "$results"
for rig in $RIGS; do
  for seed in $SEEDS; do
    scene="$OUT/$rig-seed$seed/scene"
    [ -f "$scene/scene.json" ] || "$TALO" -q synth -o "$scene" --rig "$rig" --frames "$FRAMES" \
      --width "${SIZE%x*}" --height "${SIZE#*x}" --seed "$seed"
    for case in $CASES; do
      base="$OUT/$rig-seed$seed/$case"
      "$TALO" -q reconstruct "$scene" -o "$base-talo" --simulate "$case" --sim-seed "$seed" --network-size "$NETWORK"
      for method in sim3 sl4; do
        "$TALO" -q reconstruct "$scene" -o "$base-$method" --predictions "$base-talo/windows" --align "$method"
      done
      for method in talo sim3 sl4; do
        "$TALO" -q eval "$base-$method" --json | python3 -c "
import json, sys
m = json.load(sys.stdin); t = m['trajectory']; g = m['geometry']
print(json.dumps({'scene': '$rig-seed$seed', 'case': '$case', 'method': '$method', 'ate': t['ate_m'], 'rte': t['rte_m'],
  'rre': t['rre_deg'], 'acc': g['accuracy_m'], 'comp': g['completeness_m'], 'chamfer': g['chamfer_m'], 'failure': t['failure']}))" >> "$results"
      done
    done
  done
done
python3 - "$results" <<'PY'
import json, sys
rows = [json.loads(line) for line in open(sys.argv[1])]
keys = ['ate', 'rte', 'rre', 'acc', 'comp', 'chamfer']
def cell(row, k):
    return f"{row[k]:.3f}" + ("!" if row['failure'] and k in ('ate', 'rte', 'rre') else "")
print("| scene | case | method | ATE m | RTE m | RRE ° | Acc m | Comp m | Chamfer m |")
print("|---|---|---|---|---|---|---|---|---|")
for r in rows:
    print(f"| {r['scene']} | {r['case']} | {r['method']} | " + " | ".join(cell(r, k) for k in keys) + " |")
print()
print("| case | method | ATE m | RTE m | RRE ° | Acc m | Comp m | Chamfer m | failures |")
print("|---|---|---|---|---|---|---|---|---|")
for case in sorted({r['case'] for r in rows}):
    for method in ['talo', 'sim3', 'sl4']:
        group = [r for r in rows if r['case'] == case and r['method'] == method]
        if group:
            mean = {k: sum(r[k] for r in group) / len(group) for k in keys}
            failures = sum(r['failure'] for r in group)
            print(f"| {case} | {method} | " + " | ".join(f"{mean[k]:.3f}" for k in keys) + f" | {failures}/{len(group)} |")
PY
