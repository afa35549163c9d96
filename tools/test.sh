#!/usr/bin/env bash
# The project's test command: README "Run the tests", and what .ci/run runs.
# It installs the ffmpeg program when it is missing (as root, with apt-get; otherwise it stops and
# says what to install), the Python oracles the tests compare against (numpy, evo, plyfile, laspy,
# pycolmap, the mcap readers), Ray for tools/ray/talo_batch.py and the ONNX Runtime library (the
# onnxruntime package, found by talo through python3) into .venv, puts them first on PATH and runs
# the whole test suite, requiring the oracles to be present.
set -euo pipefail
cd "$(dirname "$0")/.."
# `talo ingest video` decodes video files through the ffmpeg program; its tests need it.
if ! command -v ffmpeg >/dev/null; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq ffmpeg >/dev/null
  else
    echo "tools/test.sh: the tests need the ffmpeg program: install it (e.g. sudo apt-get install -y ffmpeg) and run again" >&2
    exit 2
  fi
fi
if [ ! -x .venv/bin/python ]; then
  python3 -m venv .venv
fi
.venv/bin/python -m pip install --quiet --disable-pip-version-check -r tools/requirements-test.txt -r tools/ray/requirements.txt
export PATH="$PWD/.venv/bin:$PATH"
export MPLBACKEND=Agg
export TALO_REQUIRE_ORACLES=1
cargo test --locked "$@"
