"""gymnasium's own MuJoCo envs as the oracle of flowgate's in-process locomotion suites.

Reads a JSON request on stdin: {"envs": [{"id": "Hopper-v5", "episodes": [{"qpos": [...],
"qvel": [...], "ctrls": [[...], ...]}, ...]}, ...]}. For every episode it makes the env with
`gymnasium.make(id)` (the registered env, with its TimeLimit and checkers), resets it, puts it
in the episode's initial state with the env's own `set_state` (flowgate draws the reset noise
from its own generator; `mj_resetData` first, as reset() does), then steps it with each control in turn through `env.step`. Writes
JSON to stdout: per env and episode the initial observation and, per step, the observation,
reward, the reward terms of `info`, `terminated` and `truncated`. Floats keep every bit
(Python's repr round-trips).

Usage: python gym_mujoco_oracle.py < request.json > reply.json
"""

import json
import sys
import warnings

import gymnasium
import mujoco
import numpy as np


def run_episode(env, ep, index):
    env.reset(seed=index)
    u = env.unwrapped
    # What reset() does, with flowgate's draws in place of numpy's: mj_resetData (which also
    # clears the solver's warm start that reset's own mj_forward left), then set_state.
    mujoco.mj_resetData(u.model, u.data)
    u.set_state(np.asarray(ep["qpos"], dtype=np.float64), np.asarray(ep["qvel"], dtype=np.float64))
    out = {"obs0": u._get_obs().tolist(), "steps": []}
    for ctrl in ep["ctrls"]:
        obs, reward, terminated, truncated, info = env.step(np.asarray(ctrl, dtype=np.float64))
        out["steps"].append(
            {
                "obs": np.asarray(obs, dtype=np.float64).tolist(),
                "reward": float(reward),
                "forward": float(info["reward_forward"]),
                "ctrl": float(-info["reward_ctrl"]),
                "healthy": float(info.get("reward_survive", 0.0)),
                "contact": float(-info.get("reward_contact", 0.0)),
                "terminated": bool(terminated),
                "truncated": bool(truncated),
            }
        )
    return out


def main():
    warnings.filterwarnings("ignore")
    req = json.load(sys.stdin)
    reply = {"versions": {}, "envs": []}
    import importlib.metadata as md

    for pkg in ("gymnasium", "mujoco", "numpy"):
        reply["versions"][pkg] = md.version(pkg)
    for spec in req["envs"]:
        env = gymnasium.make(spec["id"])
        eps = [run_episode(env, ep, i) for i, ep in enumerate(spec["episodes"])]
        reply["envs"].append({"id": spec["id"], "episodes": eps})
        env.close()
    json.dump(reply, sys.stdout)


if __name__ == "__main__":
    main()
