#!/usr/bin/env bash
# The project's test command: README "Run the tests", and what .ci/run runs.
# It installs the Python oracles the tests compare against (numpy, evo, plyfile, laspy, pycolmap)
# and the ONNX Runtime library (the onnxruntime package, found by talo through python3) into .venv,
# puts them first on PATH and runs the whole test suite, requiring the oracles to be present.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ ! -x .venv/bin/python ]; then
  python3 -m venv .venv
fi
.venv/bin/python -m pip install --quiet --disable-pip-version-check -r tools/requirements-test.txt
export PATH="$PWD/.venv/bin:$PATH"
export MPLBACKEND=Agg
export TALO_REQUIRE_ORACLES=1
cargo test --locked "$@"
