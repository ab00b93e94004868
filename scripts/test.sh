#!/usr/bin/env bash
# Installs what the tests need (libtorch, the Python oracles) and runs the whole test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup.sh
# Independent implementations the statistics and file formats are checked against.
.venv/bin/pip install -q scipy==1.17.1 lifelines==0.30.3 numpy safetensors
export FLOWGATE_PYTHON="$PWD/.venv/bin/python"
cargo test --workspace --locked "$@"
