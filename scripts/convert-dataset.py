#!/usr/bin/env python3
"""Convert a D4RL or Minari HDF5 dataset into the .npz that `flowgate pretrain --dataset` reads.

    python scripts/convert-dataset.py IN.hdf5 OUT.npz

Needs h5py and numpy. D4RL files hold top-level `observations`, `actions`, `rewards`,
`terminals`, `timeouts`, which are copied. Minari files hold one group per episode
(`episode_0`, `episode_1`, ...) with T+1 observations and T actions, rewards, terminations and
truncations: each episode's final observation is dropped and its end is marked on its last row
(`terminals` for a termination, `timeouts` otherwise). See docs/datasets.md.
"""
import sys

import h5py
import numpy as np


def d4rl(f):
    out = {}
    for k in ("observations", "actions", "rewards", "terminals", "timeouts"):
        if k in f:
            out[k] = np.asarray(f[k])
    if "observations" not in out or "actions" not in out:
        raise SystemExit("not a D4RL file: no top-level `observations` and `actions`")
    return out


def minari(f):
    names = sorted((k for k in f.keys() if k.startswith("episode_")), key=lambda k: int(k[8:]))
    if not names:
        raise SystemExit("not a Minari file: no `episode_N` groups")
    cols = {k: [] for k in ("observations", "actions", "rewards", "terminals", "timeouts")}
    for n in names:
        ep = f[n]
        obs = np.asarray(ep["observations"])
        if not isinstance(ep["observations"], h5py.Dataset):
            raise SystemExit(f"{n}: dictionary observations are not supported; flatten them first")
        act = np.asarray(ep["actions"])
        t = len(act)
        if len(obs) != t + 1:
            raise SystemExit(f"{n}: {len(obs)} observations for {t} actions (expected T+1)")
        term = np.asarray(ep["terminations"]).astype(bool)
        cols["observations"].append(obs[:t])
        cols["actions"].append(act)
        cols["rewards"].append(np.asarray(ep["rewards"]))
        last = np.zeros(t, dtype=bool)
        last[-1] = True
        cols["terminals"].append(last & term[-1])
        cols["timeouts"].append(last & ~term[-1])
    return {k: np.concatenate(v) for k, v in cols.items()}


def main():
    if len(sys.argv) != 3:
        raise SystemExit(__doc__)
    with h5py.File(sys.argv[1], "r") as f:
        out = minari(f) if any(k.startswith("episode_") for k in f.keys()) else d4rl(f)
    np.savez(sys.argv[2], **out)
    n = len(out["actions"])
    print(f"{sys.argv[2]}: {n} rows, columns {', '.join(sorted(out))}")


if __name__ == "__main__":
    main()
