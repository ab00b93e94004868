#!/usr/bin/env bash
# Installs the CPU-only libtorch 2.13.0 (from the PyPI torch wheel) into a project-local venv, and
# MuJoCo 3.17.0 with gymnasium's locomotion models (scripts/setup-mujoco.sh, .venv-mujoco), which
# the `envs` crate links and embeds: the workspace builds only after both.
# Idempotent: a second run checks the version and returns. `FLOWGATE_CUDA=1` installs the full
# wheel with its CUDA libraries instead (for `--features cuda` builds on GPU machines).
set -euo pipefail
cd "$(dirname "$0")/.."
TORCH_VERSION=2.13.0
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
site=$(.venv/bin/python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
want_cuda=${FLOWGATE_CUDA:-0}
have=""
if [ -f "$site/torch/version.py" ]; then
  have=$(sed -n "s/^__version__ = '\([^+']*\).*/\1/p" "$site/torch/version.py")
fi
if [ "$have" != "$TORCH_VERSION" ] || { [ "$want_cuda" = 1 ] && [ ! -f "$site/nvidia/cublas/lib/libcublas.so.13" ]; }; then
  if [ "$want_cuda" = 1 ]; then
    .venv/bin/pip install -q "torch==$TORCH_VERSION"
  else
    # libtorch_cpu.so links libcudart/libcupti even on CPU; those two wheels are all it needs.
    .venv/bin/pip install -q --no-deps "torch==$TORCH_VERSION" \
      nvidia-cuda-runtime==13.0.96 nvidia-cuda-cupti==13.0.85
  fi
fi
# A stable, relative link that .cargo/config.toml points LIBTORCH at.
rel=${site#"$PWD/.venv/"}
ln -sfn "$rel" .venv/site
ln -sfn "site/torch" .venv/libtorch
echo "libtorch $TORCH_VERSION ready at .venv/libtorch"
./scripts/setup-mujoco.sh
