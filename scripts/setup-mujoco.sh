#!/usr/bin/env bash
# Creates .venv-mujoco with the MuJoCo 3.17.0 wheel (whose libmujoco.so the `envs` crate links,
# through mujoco-rs) and gymnasium 1.4.0 (whose MJCF files the in-process locomotion suites embed,
# and whose Python envs are the parity oracle of crates/envs/tests/mujoco_parity.rs). Then it lays
# the two stable links .cargo/config.toml points at:
#   .venv-mujoco/lib-mujoco/libmujoco.so{,.3.17.0} -> the wheel's libmujoco.so.3.17.0
#   .venv-mujoco/gym-assets                      -> gymnasium/envs/mujoco/assets
# Idempotent: a second run checks the versions and returns. PYTHON picks the interpreter.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
VENV=.venv-mujoco
MUJOCO_VERSION=3.17.0
GYMNASIUM_VERSION=1.4.0
if [ ! -x "$VENV/bin/python" ]; then
  "$PY" -m venv "$VENV"
fi
want="mujoco==$MUJOCO_VERSION gymnasium==$GYMNASIUM_VERSION"
have=$("$VENV/bin/python" - <<'PY' 2>/dev/null || true
import importlib.metadata as m
try:
    print(f"mujoco=={m.version('mujoco')} gymnasium=={m.version('gymnasium')}", end="")
    import imageio  # noqa: F401 - gymnasium.envs.mujoco imports it
except Exception:
    pass
PY
)
if [ "$have" != "$want" ]; then
  "$VENV/bin/pip" install -q "mujoco==$MUJOCO_VERSION" "gymnasium[mujoco]==$GYMNASIUM_VERSION"
fi
site=$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
rel=${site#"$PWD/$VENV/"}
lib="$rel/mujoco/libmujoco.so.$MUJOCO_VERSION"
[ -f "$VENV/$lib" ] || { echo "setup-mujoco.sh: $VENV/$lib is missing from the wheel" >&2; exit 1; }
mkdir -p "$VENV/lib-mujoco"
ln -sfn "../$lib" "$VENV/lib-mujoco/libmujoco.so"
ln -sfn "../$lib" "$VENV/lib-mujoco/libmujoco.so.$MUJOCO_VERSION"
ln -sfn "$rel/gymnasium/envs/mujoco/assets" "$VENV/gym-assets"
echo "MuJoCo $MUJOCO_VERSION and gymnasium $GYMNASIUM_VERSION ready in $VENV"
