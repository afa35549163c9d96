#!/usr/bin/env bash
# TALO against registration alone (`--tps-at never`), the Sim(3) (VGGT-Long) and the SL(4)
# (VGGT-SLAM) alignments on the same cached predictions, over synthetic scenes: every rig × case ×
# seed is synthesised, predicted once by the simulated model (cached in the TALO run), re-aligned by
# each other method from that cache, evaluated, and summarised as the paper-style table with the
# ARE (how far the alignment turned the cameras), the F-score at 0.2 and 0.5 m and the mean
# per-point truth error beside it (per scene, then averaged per case and method; failures, ATE >
# 5% of the path length, marked with !).
#
#   tools/compare.sh [OUT_DIR]          # defaults below; override with the environment:
#   RIGS="waymo5 nuscenes6 mono" CASES="case1 case2 case3" SEEDS="0 1" FRAMES=16 SIZE=320x192 \
#   NETWORK=auto TALO=target/release/talo SIM_OPTS="--sim-outliers 0" METHODS="never sim3 sl4" \
#   EVAL_OPTS="--refine-icp 0.5" PRUNE=1 tools/compare.sh /tmp/talo-compare
#
# NETWORK is the simulated network size, `auto` (518 wide, as `talo reconstruct` by default) or WxH
# (224x126 for a quick look); SIM_OPTS holds extra `talo reconstruct` options for the simulated
# model, word-split, added to every TALO run (the others import its predictions); METHODS the
# methods compared with TALO (`never` is TALO with `--tps-at never`, registration alone); EVAL_OPTS
# extra `talo eval` options, word-split, for every run (`--refine-icp 0.5` scores the maps after
# an ICP refinement of their placement). PRUNE=1 removes each run's window cache and map once it
# is evaluated, keeping run.json, metrics.json and the trajectories: about 0.7 GB a scene and case
# at 20 frames of 320×192, so a matrix of seventy scenes needs 50 GB without it.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-/tmp/talo-compare}
RIGS=${RIGS:-"waymo5 nuscenes6 mono"}
CASES=${CASES:-"case1 case2 case3"}
SEEDS=${SEEDS:-"0 1"}
FRAMES=${FRAMES:-16}
SIZE=${SIZE:-320x192}
NETWORK=${NETWORK:-auto}
SIM_OPTS=${SIM_OPTS:-}
EVAL_OPTS=${EVAL_OPTS:-}
METHODS=${METHODS:-"never sim3 sl4"}
PRUNE=${PRUNE:-}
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
      # shellcheck disable=SC2086 # SIM_OPTS is a list of options
      "$TALO" -q reconstruct "$scene" -o "$base-talo" --simulate "$case" --sim-seed "$seed" \
        --network-size "$NETWORK" $SIM_OPTS
      for method in $METHODS; do
        case $method in
          never) options=(--align talo --tps-at never) ;;
          *) options=(--align "$method") ;;
        esac
        "$TALO" -q reconstruct "$scene" -o "$base-$method" --predictions "$base-talo/windows" "${options[@]}"
      done
      for method in talo $METHODS; do
        # shellcheck disable=SC2086 # EVAL_OPTS is a list of options
        "$TALO" -q eval "$base-$method" --json $EVAL_OPTS | python3 -c "
import json, sys
m = json.load(sys.stdin); t = m['trajectory']; g = m['geometry']
f = {round(s['tau_m'], 6): s['fscore'] for s in g.get('fscore', [])}
print(json.dumps({'scene': '$rig-seed$seed', 'case': '$case', 'method': '$method', 'ate': t['ate_m'], 'rte': t['rte_m'],
  'rre': t['rre_deg'], 'are': t['are_deg'], 'acc': g['accuracy_m'], 'comp': g['completeness_m'], 'chamfer': g['chamfer_m'],
  'f02': f.get(0.2), 'f05': f.get(0.5), 'truth': g.get('truth_error_mean_m'), 'failure': t['failure']}))" >> "$results"
      done
      if [ -n "$PRUNE" ]; then
        for method in talo $METHODS; do
          rm -rf "$base-$method/windows" "$base-$method/map.ply"
        done
      fi
    done
  done
done
python3 - "$results" <<'PY'
import json, sys
rows = [json.loads(line) for line in open(sys.argv[1])]
keys = ['ate', 'rte', 'rre', 'are', 'acc', 'comp', 'chamfer', 'f02', 'f05', 'truth']
header = "ATE m | RTE m | RRE ° | ARE ° | Acc m | Comp m | Chamfer m | F@0.2 | F@0.5 | Truth m"
def cell(row, k):
    if row[k] is None:
        return "–"
    return f"{row[k]:.3f}" + ("!" if row['failure'] and k in ('ate', 'rte', 'rre', 'are') else "")
def mean(group, k):
    values = [r[k] for r in group if r[k] is not None]
    return f"{sum(values) / len(values):.3f}" if values else "–"
print(f"| scene | case | method | {header} |")
print("|---|---|---|" + "---|" * len(keys))
for r in rows:
    print(f"| {r['scene']} | {r['case']} | {r['method']} | " + " | ".join(cell(r, k) for k in keys) + " |")
print()
print(f"| case | method | {header} | failures |")
print("|---|---|" + "---|" * len(keys) + "---|")
for case in sorted({r['case'] for r in rows}):
    for method in ['talo', 'never', 'sim3', 'sl4']:
        group = [r for r in rows if r['case'] == case and r['method'] == method]
        if group:
            failures = sum(r['failure'] for r in group)
            print(f"| {case} | {method} | " + " | ".join(mean(group, k) for k in keys) + f" | {failures}/{len(group)} |")
print()
# Scene by scene: on how many scenes TALO is better than each other method (higher F-score, lower
# truth error, ATE and RRE).
better = {'f02': lambda t, o: t > o, 'truth': lambda t, o: t < o, 'ate': lambda t, o: t < o, 'rre': lambda t, o: t < o}
print("| case | TALO better than | F@0.2 | Truth | ATE | RRE |")
print("|---|---|---|---|---|---|")
by = {(r['scene'], r['case'], r['method']): r for r in rows}
for case in sorted({r['case'] for r in rows}):
    scenes = sorted({r['scene'] for r in rows if r['case'] == case})
    for method in ['never', 'sim3', 'sl4']:
        pairs = [(by[(s, case, 'talo')], by[(s, case, method)]) for s in scenes if (s, case, method) in by]
        if pairs:
            counts = [sum(1 for t, o in pairs if t[k] is not None and o[k] is not None and better[k](t[k], o[k])) for k in better]
            print(f"| {case} | {method} | " + " | ".join(f"{c}/{len(pairs)}" for c in counts) + " |")
PY
