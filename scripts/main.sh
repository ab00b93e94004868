#!/usr/bin/env bash
# The main job on the embedded default suite: installs libtorch, builds flowgate, and runs the
# `quick` campaign (BC policy and tare, {F, R, K} × 3 seeds plus the fixed-σ ablations, repeat
# scans, and the report in runs/quick/report/). About 6 minutes on 2 idle cores.
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup.sh
cargo build --release --locked -p flowgate
exec ./target/release/flowgate campaign --preset quick "$@"
