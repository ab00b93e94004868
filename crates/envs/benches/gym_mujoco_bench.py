"""In-process baseline of `cargo bench -p envs --bench mujoco_step`: gymnasium's own env.

Usage: python gym_mujoco_bench.py ENV_ID ACTIONS_FILE STEPS -> one JSON line.
The actions file holds STEPS x act_dim little-endian f64 controls (what flowgate's env applied
to its actuators). The env is `gymnasium.make(ENV_ID)` (TimeLimit and checkers included); only
`env.step` is timed, resets (on termination or truncation) are not. `physics_steps_per_s` times
the same control sequence with the simulator calls alone (`mj_step` x frame_skip and
`mj_rnePostConstraint`, reset on the same schedule): the floor no implementation can beat.
"""

import json
import sys
import time
import warnings

import gymnasium
import mujoco
import numpy as np


def main():
    warnings.filterwarnings("ignore")
    env_id, path, steps = sys.argv[1], sys.argv[2], int(sys.argv[3])
    env = gymnasium.make(env_id)
    env.reset(seed=0)
    d = env.action_space.shape[0]
    acts = np.fromfile(path, dtype="<f8").reshape(steps, d)
    spent, ends = 0.0, []
    for t in range(steps):
        a = acts[t]
        t0 = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(a)
        spent += time.perf_counter() - t0
        if terminated or truncated:
            ends.append(t)
            env.reset()
    u = env.unwrapped
    m, data, fs = u.model, u.data, u.frame_skip
    env.reset(seed=0)
    raw, ends = 0.0, set(ends)
    for t in range(steps):
        t0 = time.perf_counter()
        data.ctrl[:] = acts[t]
        mujoco.mj_step(m, data, nstep=fs)
        mujoco.mj_rnePostConstraint(m, data)
        raw += time.perf_counter() - t0
        if t in ends:
            env.reset()
    print(json.dumps({"steps_per_s": steps / spent, "physics_steps_per_s": steps / raw}))


if __name__ == "__main__":
    main()
