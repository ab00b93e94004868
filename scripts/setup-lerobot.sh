#!/usr/bin/env bash
# Creates .venv-lerobot with LeRobot 0.6.1 and the exact stack its SmolVLA runs on (Python >= 3.12,
# torch 2.11.0, transformers 5.5.x): the reference the SmolVLA parity fixture is made with
# (scripts/lerobot/make_fixture.py) and the PyTorch side of `flowgate bench smolvla`.
# About 5 GB; NOT installed by CI (the committed fixture is tested there).
# Idempotent: a second run checks the versions and returns. PYTHON picks the interpreter (>= 3.12).
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=.venv-lerobot
if [ -z "${PYTHON:-}" ]; then
  for c in python3.13 python3.12 "$HOME/.pyenv/versions/3.12.1/bin/python"; do
    if command -v "$c" >/dev/null 2>&1 && "$c" -c 'import sys; sys.exit(sys.version_info < (3, 12))' 2>/dev/null; then
      PYTHON=$c
      break
    fi
  done
fi
PY=${PYTHON:?setup-lerobot.sh: needs Python >= 3.12 (set PYTHON=...)}
"$PY" -c 'import sys; assert sys.version_info >= (3, 12), "lerobot 0.6.1 needs Python >= 3.12"'
if [ ! -x "$VENV/bin/python" ]; then
  "$PY" -m venv "$VENV"
fi
want="lerobot==0.6.1 torch==2.11.0 transformers==5.5"
have=$("$VENV/bin/python" - <<'PY' 2>/dev/null || true
import importlib.metadata as m
try:
    tv = ".".join(m.version("transformers").split(".")[:2])
    print(f"lerobot=={m.version('lerobot')} torch=={m.version('torch').split('+')[0]} transformers=={tv}", end="")
    import safetensors, einops, draccus, num2words, accelerate, PIL, gymnasium, cv2  # noqa: F401
    import numpy
    v = lambda s: tuple(int(x) for x in s.split(".")[:2])
    assert v(numpy.__version__) < (2, 3) and v(cv2.__version__) < (4, 14), "outside lerobot's bounds"
except Exception:
    pass
PY
)
if [ "$have" != "$want" ]; then
  pip=("$VENV/bin/pip" install -q --disable-pip-version-check)
  # torch 2.11 needs its CUDA wheels even on CPU (libcudnn is linked), so no --no-deps here.
  "${pip[@]}" "torch==2.11.0"
  "${pip[@]}" --no-deps "torchvision==0.26.0" "lerobot==0.6.1"
  # lerobot's own bounds on what the line above would otherwise take newer (numpy 2.5 and
  # opencv 5 were picked and broke lerobot's requirements); cmake is only its build-time need.
  "${pip[@]}" "transformers>=5.5,<5.6" safetensors einops draccus huggingface-hub num2words \
    accelerate "packaging<26" "Pillow<13" gymnasium requests "numpy>=2.0,<2.3" \
    "opencv-python-headless>=4.9,<4.14" "termcolor>=2.4,<4"
fi
"$VENV/bin/python" -c 'import importlib.metadata as m; print(*(f"{p} {m.version(p)}" for p in ("lerobot", "torch", "transformers")))'
echo "LeRobot ready: $VENV/bin/python"
