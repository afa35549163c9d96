#!/usr/bin/env python3
"""talo over many scenes on Ray: one task per scene and stage, one results table.

    python3 tools/ray/talo_batch.py MANIFEST.jsonl --out /shared/batch [--talo PATH]
        [--address auto] [--num-cpus N] [--max-retries N]

MANIFEST.jsonl holds one scene per line (JSON), for example

    {"name": "wod-10023", "ingest": ["waymo", "segment-10023.tfrecord", "--hz", "2"],
     "reconstruct": ["--model", "vggt.onnx", "--model-kind", "vggt", "--ep", "cuda"], "gpus": 1}
    {"name": "street-3", "synth": ["--rig", "mono", "--frames", "16", "--seed", "3"],
     "reconstruct": ["--simulate", "case3"], "export": ["--las", "map.las", "--tum", "traj.tum"]}

with these keys:

- `name` (required): the scene's folder under --out, letters, digits, `.`, `_` and `-` only;
- how the scene is made, exactly one of: `ingest` (the arguments of `talo ingest`: the source
  kind, its path, options), `synth` (the options of `talo synth`) or `scene` (an existing scene
  folder, used as it is);
- `reconstruct`: the options of `talo reconstruct` (a model, `--simulate` or `--predictions`);
- `gpus`: GPUs the reconstruct task asks Ray for (default 0), so that model stages go to GPU
  nodes and the rest stays on CPUs;
- `eval`: the options of `talo eval` (default none), or `false` to skip it; it runs only when the
  scene has ground-truth poses;
- `export`: the options of `talo export` (default `["--las", "map.las"]`), or `[]` to skip it.

Relative paths in the manifest are relative to the manifest's folder; `export` runs in the scene's
output folder, so its relative outputs land beside the run. Each scene's stages (scene → reconstruct
→ eval → export) run as Ray tasks, one after the other; the scenes run side by side. Everything a
scene produces goes to OUT/NAME: `scene/` (unless given), `run/`, `logs/STAGE.log` (talo's stderr)
and `stages/STAGE.json` (written when a stage succeeds: its command and time).

- A stage whose record says it completed with the same command, and whose output is there, is
  skipped, and so is everything after it that is equally complete: a re-submitted batch does only
  what is missing (and `talo reconstruct` reuses the windows a killed run had cached).
- A failing scene does not stop the batch: its row names the stage, talo's exit code and the last
  line of its message. A talo killed by a signal, or a lost Ray worker, is retried (--max-retries);
  bad input (exit 2) and failed work (exit 1) are not.
- OUT/results.parquet and OUT/results.csv get one row per scene (stage outcomes and seconds, frames,
  windows, method, every metric of the run's metrics.json), and the summary per method (means and
  failures) is printed at the end.

On a laptop Ray starts locally (`--num-cpus` caps it); on a cluster give `--address auto` on the
head node, with OUT on a filesystem every node mounts and the talo binary (and the model file and
ONNX Runtime for model stages) at the same paths on every node.
"""

import argparse
import ctypes
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow as pa
import pyarrow.csv
import pyarrow.parquet
import ray

STAGES = ("scene", "reconstruct", "eval", "export")
DEFAULT_EXPORT = ["--las", "map.las"]
NAME = re.compile(r"[A-Za-z0-9._-]+")


class BadManifest(Exception):
    """A manifest line that cannot be run, with the file and line it came from."""


class TaloInterrupted(Exception):
    """talo died from a signal (killed, out of memory): worth another try."""


def read_manifest(path):
    """The scenes of a manifest, each checked and with its paths made absolute."""
    base = path.resolve().parent
    scenes, names = [], set()
    for number, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        where = f"{path}:{number}"
        try:
            spec = json.loads(line)
        except json.JSONDecodeError as e:
            raise BadManifest(f"{where}: not JSON: {e}") from None
        if not isinstance(spec, dict):
            raise BadManifest(f"{where}: expected a JSON object, got {type(spec).__name__}")
        unknown = set(spec) - {"name", "ingest", "synth", "scene", "reconstruct", "gpus", "eval", "export"}
        if unknown:
            raise BadManifest(f"{where}: unknown keys {sorted(unknown)}")
        name = spec.get("name")
        if not isinstance(name, str) or not NAME.fullmatch(name) or name in (".", ".."):
            raise BadManifest(f"{where}: `name` {name!r}: expected letters, digits, '.', '_' or '-' (a folder name)")
        if name in names:
            raise BadManifest(f"{where}: `name` {name!r} is used twice")
        names.add(name)
        sources = [k for k in ("ingest", "synth", "scene") if k in spec]
        if len(sources) != 1:
            raise BadManifest(f"{where}: expected exactly one of `ingest`, `synth`, `scene`, got {sources or 'none'}")
        for key in ("ingest", "synth", "reconstruct", "export"):
            if key in spec and not (isinstance(spec[key], list) and all(isinstance(a, str) for a in spec[key])):
                raise BadManifest(f"{where}: `{key}`: expected a list of strings")
        if "ingest" in spec and len(spec["ingest"]) < 2:
            raise BadManifest(f"{where}: `ingest`: expected the source kind and its path, then options")
        if "eval" in spec and not (spec["eval"] is False or isinstance(spec["eval"], list)):
            raise BadManifest(f"{where}: `eval`: expected a list of strings or false")
        gpus = spec.get("gpus", 0)
        if not isinstance(gpus, (int, float)) or gpus < 0:
            raise BadManifest(f"{where}: `gpus`: expected a number of GPUs, 0 or more")
        if "scene" in spec:
            spec["scene"] = str(base / spec["scene"])
        if "ingest" in spec:
            spec["ingest"] = [spec["ingest"][0], str(base / spec["ingest"][1]), *spec["ingest"][2:]]
        spec["base"] = str(base)
        scenes.append(spec)
    return scenes


def kill_with_parent():
    """In the talo child: die with the Ray worker that started it, so a lost worker leaves no
    talo behind to race its retry (Linux's PR_SET_PDEATHSIG; elsewhere nothing)."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)
    except OSError:
        pass


def stage_command(talo, spec, stage, out):
    """The talo command of a stage, its working directory and the output that shows it finished;
    None when the scene has no such stage."""
    scene = spec.get("scene") or str(out / "scene")
    run = str(out / "run")
    if stage == "scene":
        if "ingest" in spec:
            return [talo, "-q", "ingest", *spec["ingest"], "-o", scene], spec["base"], Path(scene, "scene.json")
        if "synth" in spec:
            return [talo, "-q", "synth", "-o", scene, *spec["synth"]], spec["base"], Path(scene, "scene.json")
        return None
    if stage == "reconstruct":
        return [talo, "-q", "reconstruct", scene, "-o", run, *spec.get("reconstruct", [])], spec["base"], Path(run, "run.json")
    if stage == "eval":
        options = spec.get("eval", [])
        if options is False or not has_ground_truth(Path(scene)):
            return None
        return [talo, "-q", "eval", run, "--json", *options], spec["base"], Path(run, "metrics.json")
    options = spec.get("export", DEFAULT_EXPORT)
    if not options:
        return None
    return [talo, "-q", "export", run, *options], str(out), None


def has_ground_truth(scene):
    try:
        manifest = json.loads((scene / "scene.json").read_text())
    except (OSError, json.JSONDecodeError):
        return False
    return not manifest.get("unknown", {}).get("T_world_from_ego", False)


def write_json(path, value):
    """Writes `value` to `path` atomically."""
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_name(f".{path.name}.tmp{os.getpid()}")
    temporary.write_text(json.dumps(value, indent=1) + "\n")
    os.replace(temporary, path)


@ray.remote(num_cpus=1)
def run_stage(record, talo, spec, stage, out_dir):
    """Runs one stage of one scene after the earlier ones (their `record`) and returns the record
    with this stage's outcome. Raises TaloInterrupted (retried by Ray) when talo is killed."""
    out = Path(out_dir) / spec["name"]
    if record["status"] == "failed":
        record[stage] = "not-run"
        return record
    found = stage_command(talo, spec, stage, out)
    if found is None:
        record[stage] = "none"
        return record
    command, cwd, output = found
    marker = out / "stages" / f"{stage}.json"
    try:
        done = json.loads(marker.read_text())
    except (OSError, json.JSONDecodeError):
        done = None
    complete = done is not None and done.get("command") == command and (output is None or output.exists())
    if complete and record["upstream_skipped"]:
        record[stage], record[f"{stage}_s"] = "skipped", 0.0
        return record
    record["upstream_skipped"] = False
    marker.unlink(missing_ok=True)
    if stage == "scene":
        # A scene folder without its record is a half-made one: make it again from nothing.
        shutil.rmtree(out / "scene", ignore_errors=True)
    if stage == "reconstruct" and (done is not None or record["scene"] == "ran"):
        # The run of another command or an older scene; a run folder without a record is a killed
        # run, whose cached windows talo reuses.
        shutil.rmtree(out / "run", ignore_errors=True)
    log = out / "logs" / f"{stage}.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    start = time.monotonic()
    with open(log, "wb") as stderr:
        finished = subprocess.run(command, cwd=cwd, stdout=subprocess.DEVNULL, stderr=stderr,
                                  preexec_fn=kill_with_parent)
    seconds = time.monotonic() - start
    if finished.returncode < 0:
        raise TaloInterrupted(f"{spec['name']}: talo {stage} killed by signal {-finished.returncode}")
    record[f"{stage}_s"] = seconds
    if finished.returncode != 0:
        lines = [l for l in log.read_text(errors="replace").splitlines() if l.strip()]
        record.update(status="failed", failed_stage=stage, exit_code=finished.returncode,
                      message=lines[-1] if lines else "")
        record[stage] = "failed"
        return record
    write_json(marker, {"command": command, "seconds": seconds})
    record[stage] = "ran"
    return record


def submit(scenes, talo, out, max_retries):
    """One chain of stage tasks per scene; returns the final records' references."""
    finals = []
    for spec in scenes:
        record = {"name": spec["name"], "status": "ok", "failed_stage": None, "exit_code": None,
                  "message": None, "upstream_skipped": True}
        for stage in STAGES:
            options = {"max_retries": max_retries, "retry_exceptions": [TaloInterrupted]}
            if stage == "reconstruct" and spec.get("gpus", 0):
                options["num_gpus"] = spec["gpus"]
            record = run_stage.options(**options).remote(record, talo, spec, stage, str(out))
        finals.append(record)
    return finals


def result_row(record, out):
    """A record with the run's facts and metrics added, flat."""
    row = {k: record[k] for k in ("name", "status", "failed_stage", "exit_code", "message")}
    for stage in STAGES:
        row[stage], row[f"{stage}_s"] = record.get(stage), record.get(f"{stage}_s")
    run = out / record["name"] / "run"
    try:
        manifest = json.loads((run / "run.json").read_text())
        row.update(method=manifest["alignment"]["method"], frames=len(manifest["frames"]),
                   windows=len(manifest["windows"]))
    except (OSError, json.JSONDecodeError, KeyError):
        row.update(method=None, frames=None, windows=None)
    metrics = {}
    if record.get("eval") in ("ran", "skipped"):
        try:
            metrics = json.loads((run / "metrics.json").read_text())
        except (OSError, json.JSONDecodeError):
            pass
    trajectory, geometry = metrics.get("trajectory", {}), metrics.get("geometry", {})
    for key in ("ate_m", "rte_m", "rre_deg", "are_deg", "failure"):
        row[key] = trajectory.get(key)
    for key in ("accuracy_m", "completeness_m", "chamfer_m", "truth_error_mean_m"):
        row[key] = geometry.get(key)
    for f in geometry.get("fscore", []):
        tau = f"{f['tau_m']:g}"
        row[f"fscore_{tau}"], row[f"precision_{tau}"], row[f"recall_{tau}"] = f["fscore"], f["precision"], f["recall"]
    return row


def write_table(rows, out):
    """results.parquet and results.csv, each written atomically."""
    columns = []
    for row in rows:
        columns.extend(k for k in row if k not in columns)
    table = pa.Table.from_pylist([{k: row.get(k) for k in columns} for row in rows])
    for name, write in (("results.parquet", pa.parquet.write_table), ("results.csv", pa.csv.write_csv)):
        temporary = out / f".{name}.tmp{os.getpid()}"
        write(table, str(temporary))
        os.replace(temporary, out / name)


def summary(rows):
    """The paper-style summary: per method, the scenes, the failures and the mean metrics."""
    keys = [("ate_m", "ATE m"), ("rte_m", "RTE m"), ("rre_deg", "RRE °"), ("are_deg", "ARE °"),
            ("accuracy_m", "Acc m"), ("completeness_m", "Comp m"), ("chamfer_m", "Chamfer m"), ("fscore_0.2", "F@0.2"),
            ("fscore_0.5", "F@0.5"), ("truth_error_mean_m", "Truth m")]
    lines = ["| method | scenes | failures | " + " | ".join(h for _, h in keys) + " |",
             "|---|---|---|" + "---|" * len(keys)]
    for method in sorted({r["method"] or "–" for r in rows}):
        group = [r for r in rows if (r["method"] or "–") == method]
        failures = sum(1 for r in group if r["status"] == "failed" or r.get("failure"))
        def mean(key):
            values = [r[key] for r in group if isinstance(r.get(key), (int, float)) and math.isfinite(r[key])]
            return f"{sum(values) / len(values):.3f}" if values else "–"
        lines.append(f"| {method} | {len(group)} | {failures} | " + " | ".join(mean(k) for k, _ in keys) + " |")
    for r in rows:
        if r["status"] == "failed":
            lines.append(f"failed: {r['name']}: {r['failed_stage']} (exit {r['exit_code']}): {r['message']}")
    return "\n".join(lines)


def main():
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("manifest", type=Path, help="JSON Lines, one scene per line")
    parser.add_argument("--out", type=Path, required=True, help="output folder (shared by every node)")
    parser.add_argument("--talo", default=shutil.which("talo") or "talo", help="the talo binary (default: on PATH)")
    parser.add_argument("--address", help="Ray cluster to join (`auto` on a cluster node); default: start Ray here")
    parser.add_argument("--num-cpus", type=int, help="CPUs of the local Ray (default: all)")
    parser.add_argument("--max-retries", type=int, default=3, help="retries of a killed stage (default 3)")
    args = parser.parse_args()
    try:
        scenes = read_manifest(args.manifest)
    except (OSError, BadManifest) as e:
        print(f"talo_batch: {e}", file=sys.stderr)
        return 2
    talo = str(Path(args.talo).resolve()) if os.sep in args.talo else args.talo
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    if args.address:
        ray.init(address=args.address, log_to_driver=False)
    else:
        ray.init(num_cpus=args.num_cpus, include_dashboard=False, log_to_driver=False,
                 object_store_memory=100 * 1024 * 1024)
    start = time.monotonic()
    records = ray.get(submit(scenes, talo, out, args.max_retries))
    rows = [result_row(r, out) for r in records]
    write_table(rows, out)
    print(summary(rows))
    print(f"{len(rows)} scenes in {time.monotonic() - start:.1f} s: {out / 'results.parquet'}, {out / 'results.csv'}")
    return 1 if any(r["status"] == "failed" for r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
