#!/usr/bin/env bash
# Creates .venv-robotics for the bridge suites kitchen-complete / kitchen-partial / kitchen-mixed
# (gymnasium-robotics 1.4.2's FrankaKitchen-v1) and robomimic-can (robosuite 1.5.2's PickPlaceCan),
# both on mujoco 3.3.0 (gymnasium-robotics' kitchen fails on mujoco >= 3.12). robosuite is installed
# without its declared extras (pynput, pytest, mink, qpsolvers: teleoperation, tests and IK
# controllers, none of which the Can suite uses) and with the headless OpenCV it imports.
# Idempotent: a second run checks the versions and returns. PYTHON picks the interpreter.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
VENV=.venv-robotics
if [ ! -x "$VENV/bin/python" ]; then
  "$PY" -m venv "$VENV"
fi
want="gymnasium-robotics==1.4.2 mujoco==3.3.0 robosuite==1.5.2"
have=$("$VENV/bin/python" - <<'PY' 2>/dev/null || true
import importlib.metadata as m
try:
    print(" ".join(f"{p}=={m.version(p)}" for p in ("gymnasium-robotics", "mujoco", "robosuite")), end="")
    import cv2, numba, scipy, termcolor  # noqa: F401
except Exception:
    pass
PY
)
if [ "$have" != "$want" ]; then
  "$VENV/bin/pip" install -q "gymnasium-robotics==1.4.2" "mujoco==3.3.0" "numpy==2.4.6" \
    "numba==0.68.1" "scipy==1.17.1" "termcolor==3.4.0" "opencv-python-headless==5.1.0.95"
  # Last, so that no later resolver run complains about the extras left out.
  "$VENV/bin/pip" install -q --no-deps "robosuite==1.5.2"
fi
"$VENV/bin/python" -c 'import importlib.metadata as m; print(*(f"{p} {m.version(p)}" for p in ("gymnasium-robotics", "robosuite", "mujoco", "gymnasium")))'
echo "Kitchen and Can ready: $VENV/bin/python (flowgate finds it from the repository root or below)"
