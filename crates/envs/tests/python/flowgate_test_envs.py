"""Tiny gymnasium envs with scripted misbehaviour, for the bridge tests.

Importing this module registers them; the bridge names them `gym:flowgate_test_envs:<Id>`.
Each is a 1-D point: obs (x, t), action a in [-2, 2] (so the bridge's [-1, 1] scaling shows),
x += a, reward = x.
"""

import gymnasium
import numpy as np
from gymnasium import spaces


class Point(gymnasium.Env):
    def __init__(self, mode="plain", at=3):
        self.observation_space = spaces.Box(-np.inf, np.inf, (2,), np.float64)
        self.action_space = spaces.Box(-2.0, 2.0, (1,), np.float32)
        self.mode, self.at = mode, at
        self.x, self.t = 0.0, 0

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.x = float(self.np_random.uniform(-1.0, 1.0))
        self.t = 0
        return np.array([self.x, 0.0]), {}

    def step(self, action):
        self.x += float(action[0])
        self.t += 1
        obs = np.array([self.x, float(self.t)])
        info = {}
        terminated = False
        if self.mode == "nan" and self.t >= self.at:
            obs[0] = np.nan
        if self.mode == "shape" and self.t >= self.at:
            obs = np.array([self.x, float(self.t), 0.0])
        if self.mode == "success":
            info["success"] = self.t >= self.at
        if self.mode == "falls":
            terminated = self.t >= self.at
        return obs, self.x, terminated, False, info


for mode in ["plain", "nan", "shape", "success", "falls"]:
    gymnasium.register(
        id=f"FlowgatePoint-{mode}-v0",
        entry_point=Point,
        kwargs={"mode": mode},
        max_episode_steps=50,
    )


class Wide(Point):
    def __init__(self):
        super().__init__()
        self.observation_space = spaces.Box(-np.inf, np.inf, (5,), np.float64)


gymnasium.register(id="FlowgateWide-v0", entry_point=Wide, max_episode_steps=50)


class Images(Point):
    """A point with camera frames: obs {"state": (x, t), "agentview", "wrist"}, each camera a
    (size, size, 3) uint8 frame: a fixed pattern shifted by the step count, written afresh every
    step (a cheap stand-in for a renderer, so a benchmark times the transport, not the scene)."""

    def __init__(self, size=128, cameras=2):
        super().__init__()
        self.names = ["agentview", "wrist"][:cameras]
        img = spaces.Box(0, 255, (size, size, 3), np.uint8)
        self.observation_space = spaces.Dict(
            {"state": spaces.Box(-np.inf, np.inf, (2,), np.float64), **{n: img for n in self.names}}
        )
        self.base = (np.arange(size * size * 3) % 251).astype(np.uint8).reshape(size, size, 3)

    def frames(self, obs):
        out = {"state": obs}
        for i, n in enumerate(self.names):
            out[n] = self.base + np.uint8((self.t + 7 * i) % 256)
        return out

    def reset(self, seed=None, options=None):
        obs, info = super().reset(seed=seed, options=options)
        return self.frames(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        return self.frames(obs), reward, terminated, truncated, info


gymnasium.register(id="FlowgateImages-v0", entry_point=Images, max_episode_steps=50)
