#!/usr/bin/env bash
# The main job on the embedded default suite: installs libtorch, builds flowgate, and runs it.
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup.sh
cargo build --release --locked -p flowgate
exec ./target/release/flowgate pretrain --out "${1:-runs/bc}"
