#!/usr/bin/env bash
# Creates .venv-torch with an importable PyTorch 2.13.0 (the PyPI wheel with its dependencies,
# about 4.7 GB, ~1 min) for the PyTorch reference of `flowgate bench` (bench/torch_ref.py).
# The wheel is the one scripts/setup.sh unpacks into .venv without its dependencies, so both
# sides of the benchmark run the same libtorch_cpu.so; `import torch` needs the CUDA libraries
# the wheel links (libtorch_cuda.so is loaded even on CPU), which is why .venv cannot serve.
# Not installed by CI (too heavy): there the benchmark runs flowgate's side and says so.
# Idempotent: a second run checks the version and returns. PYTHON picks the interpreter.
set -euo pipefail
cd "$(dirname "$0")/.."
TORCH_VERSION=2.13.0
PY=${PYTHON:-python3}
VENV=.venv-torch
if [ ! -x "$VENV/bin/python" ]; then
  "$PY" -m venv "$VENV"
fi
have=$("$VENV/bin/python" -c 'import torch, safetensors; print(torch.__version__.split("+")[0], end="")' 2>/dev/null || true)
if [ "$have" != "$TORCH_VERSION" ]; then
  "$VENV/bin/pip" install -q "torch==$TORCH_VERSION" numpy safetensors
fi
"$VENV/bin/python" -c 'import torch; print("torch", torch.__version__, "threads", torch.get_num_threads())'
echo "PyTorch reference ready: $VENV/bin/python (flowgate bench finds it from the repository root)"
