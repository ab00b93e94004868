#!/usr/bin/env bash
# Creates .venv-metaworld with Meta-World 3.1.1 (which pins mujoco 3.3.0 and brings gymnasium)
# for the metaworld-mt10 suite and the gym:<EnvId> suites of the Python worker bridge.
# Idempotent: a second run checks the versions and returns. PYTHON picks the interpreter.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
VENV=.venv-metaworld
if [ ! -x "$VENV/bin/python" ]; then
  "$PY" -m venv "$VENV"
fi
want="metaworld==3.1.1 mujoco==3.3.0"
have=$("$VENV/bin/python" - <<'PY' 2>/dev/null || true
import importlib.metadata as m
try:
    print(f"metaworld=={m.version('metaworld')} mujoco=={m.version('mujoco')}", end="")
    import packaging, gymnasium  # noqa: F401
except Exception:
    pass
PY
)
if [ "$have" != "$want" ]; then
  "$VENV/bin/pip" install -q "metaworld==3.1.1" packaging
fi
"$VENV/bin/python" -c 'import importlib.metadata as m, metaworld, gymnasium; print(*(f"{p} {m.version(p)}" for p in ("metaworld", "mujoco", "gymnasium")))'
echo "Meta-World ready: $VENV/bin/python (flowgate finds it from the repository root or below)"
