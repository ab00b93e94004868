"""Slots of the gymnasium and Meta-World kinds, and the action and observation mappings every
gymnasium-style slot shares (Box: actions in [-1, 1] onto the env's box; Flat: the state vector
and camera frames of an observation).

A slot class has `reset(seed, variation) -> obs`, `step(a) -> (reward, flags, obs)`,
`expert() -> action`, `close()`, `act.dim`, `has_expert`, `max_episode_steps`, and for camera
frames `cameras` with `frames()` (see flowgate_worker.py). Imported by flowgate_worker.py; the
robotics slots (flowgate_robotics.py) build on GymSlot and Box.

A MuJoCo env (one whose unwrapped env has an MjData `data`; Meta-World's always) is watched for
the bad-value warnings after which MuJoCo resets its own data (flowgate_wire.SolverWatch): the
step that sets one off reports FLAG_FAILED, with `failure` saying why.
"""

from flowgate_wire import (
    FLAG_FAILED,
    FLAG_SUCCESS,
    FLAG_TERMINATED,
    FLAG_TRUNCATED,
    NO_VARIATION,
    SolverWatch,
    WorkerError,
    np_mod,
    solver_watch,
)


class Box:
    """Maps actions in [-1, 1] onto a finite Box action space and back."""

    def __init__(self, space, name):
        np = np_mod()
        import gymnasium

        if not isinstance(space, gymnasium.spaces.Box):
            raise WorkerError(
                f"{name}: action space {space} is not a Box; flowgate policies emit "
                "continuous actions in [-1, 1]"
            )
        low = np.asarray(space.low, dtype=np.float64).reshape(-1)
        high = np.asarray(space.high, dtype=np.float64).reshape(-1)
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
            raise WorkerError(
                f"{name}: action space {space} is unbounded; [-1, 1] cannot be scaled onto it"
            )
        self.shape = space.shape
        self.low, self.high = low, high
        self.dim = low.size
        self.identity = bool(np.all(low == -1.0) and np.all(high == 1.0))

    def to_env(self, a):
        np = np_mod()
        a = np.clip(np.asarray(a, dtype=np.float64), -1.0, 1.0)
        if not self.identity:
            a = self.low + (a + 1.0) * 0.5 * (self.high - self.low)
        return a.reshape(self.shape)

    def from_env(self, a):
        np = np_mod()
        a = np.asarray(a, dtype=np.float64).reshape(-1)
        if not self.identity:
            a = 2.0 * (a - self.low) / (self.high - self.low) - 1.0
        return np.clip(a, -1.0, 1.0)


def is_image(space):
    """A camera: a uint8 Box of shape (H, W, 3)."""
    import gymnasium

    np = np_mod()
    return (
        isinstance(space, gymnasium.spaces.Box)
        and space.dtype == np.uint8
        and len(space.shape) == 3
        and space.shape[2] == 3
    )


class Flat:
    """Flattens an observation space into the state vector (Box as is; Dict/Tuple through
    gymnasium.spaces.flatten). In a Dict, every uint8 (H, W, 3) Box is a camera instead: it
    stays out of the state and travels as raw frames."""

    def __init__(self, space, name):
        import gymnasium

        self.image_keys = []
        self.cameras = []
        if isinstance(space, gymnasium.spaces.Dict):
            self.image_keys = [k for k, sp in space.spaces.items() if is_image(sp)]
            self.cameras = [
                {"name": k, "height": int(space[k].shape[0]), "width": int(space[k].shape[1])}
                for k in self.image_keys
            ]
            if self.image_keys:
                space = gymnasium.spaces.Dict(
                    {k: sp for k, sp in space.spaces.items() if k not in self.image_keys}
                )
        self.space = space
        self.box = isinstance(space, gymnasium.spaces.Box)
        try:
            self.dim = int(gymnasium.spaces.flatdim(space))
        except Exception as e:  # noqa: BLE001 - report the space, not the internals
            raise WorkerError(f"{name}: observation space {space} cannot be flattened: {e}")

    def __call__(self, obs):
        np = np_mod()
        import gymnasium

        if self.box:
            return np.asarray(obs, dtype=np.float64).reshape(-1)
        if self.image_keys:
            obs = {k: v for k, v in obs.items() if k not in self.image_keys}
        return np.asarray(gymnasium.spaces.flatten(self.space, obs), dtype=np.float64)


class GymSlot:
    """One gymnasium env (`gymnasium.make(id, **kwargs)`); reset(seed) seeds the env."""

    def __init__(self, env_id, kwargs, horizon):
        import gymnasium

        kw = dict(kwargs)
        # Keep the env's own time limit out of the suite's way: the bridge truncates at the
        # suite's horizon, so the env may run up to it.
        if horizon:
            kw.setdefault("max_episode_steps", horizon)
        try:
            self.env = gymnasium.make(env_id, **kw)
        except Exception as e:  # noqa: BLE001
            raise WorkerError(f"gymnasium.make({env_id!r}) failed: {type(e).__name__}: {e}")
        self.name = env_id
        self.act = Box(self.env.action_space, env_id)
        self.flat = Flat(self.env.observation_space, env_id)
        self.obs_dim = self.flat.dim
        spec = getattr(self.env, "spec", None)
        self.max_episode_steps = getattr(spec, "max_episode_steps", None)
        self.cameras = self.flat.cameras
        self.obs = None
        raw = self.env.unwrapped
        self.watch = solver_watch(lambda: raw.data)

    has_expert = False

    @property
    def failure(self):
        return self.watch.failure if self.watch is not None else None

    def frames(self):
        return [self.obs[k] for k in self.flat.image_keys]

    def reset(self, seed, variation):
        if variation != NO_VARIATION:
            raise WorkerError(f"{self.name}: gymnasium envs have no goal variations")
        if self.watch is not None:
            self.watch.reset_begins(f"{self.name} seed {seed}")
        obs, _ = self.env.reset(seed=seed)
        self.obs = obs
        if self.watch is not None:
            self.watch.reset_ends()
        return self.flat(obs)

    def step(self, a):
        if self.failure is not None:
            return 0.0, FLAG_FAILED, self.flat(self.obs)  # it failed in the reset
        obs, reward, terminated, truncated, info = self.env.step(self.act.to_env(a))
        self.obs = obs
        if self.watch is not None and self.watch.stepped():
            return 0.0, FLAG_FAILED, self.flat(obs)
        flags = 0
        if self.succeeded(info):
            flags |= FLAG_SUCCESS
        if terminated:
            flags |= FLAG_TERMINATED
        if truncated:
            flags |= FLAG_TRUNCATED
        return float(reward), flags, self.flat(obs)

    def succeeded(self, info):
        return bool(info.get("success", False))

    def expert(self):
        raise WorkerError(f"{self.name}: gymnasium envs have no scripted expert")

    def close(self):
        self.env.close()


class MetaWorldSlot:
    """One Meta-World v3 env in the MT setting (goal observable), with its scripted expert.

    The initial state of an episode is the goal variation's `rand_vec`, drawn from the env's
    own `_random_reset_space` by its seeded generator (Meta-World's `seeded_rand_vec` path),
    so it is a pure function of the seed: the pool seed of (task, variation), or the episode
    seed when variations are off. `mj_resetData` before each reset clears solver warm starts,
    so nothing of the previous episode carries over.
    """

    def __init__(self, env_name, task_index, horizon, variation_seed):
        import metaworld  # noqa: F401 - registers the envs
        import mujoco
        from metaworld.env_dict import ALL_V3_ENVIRONMENTS, MT10_V3_ARGS_KWARGS
        from metaworld.policies import ENV_POLICY_MAP

        if env_name not in ALL_V3_ENVIRONMENTS:
            raise WorkerError(f"{env_name} is not a Meta-World v3 environment")
        self.mujoco = mujoco
        env = ALL_V3_ENVIRONMENTS[env_name]()
        args = MT10_V3_ARGS_KWARGS.get(env_name)
        kwargs = dict(args["kwargs"]) if args else {}
        kwargs.pop("task_id", None)
        # What metaworld.MT10 does for each of its tasks, minus the frozen goal: the goal is
        # drawn per reset from the seeded generator.
        env._set_task_inner(**kwargs)
        env._set_task_called = True
        env._freeze_rand_vec = False
        env.seeded_rand_vec = True
        if env._partially_observable:
            env._partially_observable = False
            del env.sawyer_observation_space
        # The bridge truncates at the suite's horizon; Meta-World raises past max_path_length.
        env.max_path_length = max(int(horizon), 1) + 1
        self.env = env
        self.name = env_name
        self.task_index = task_index
        self.variation_seed = variation_seed
        self.act = Box(env.action_space, env_name)
        self.obs_dim = int(env.observation_space.shape[0])
        self.policy = ENV_POLICY_MAP[env_name]()
        self.max_episode_steps = None
        self.cameras = []
        self.obs = None
        self.watch = SolverWatch(lambda: self.env.data)

    has_expert = True

    @property
    def failure(self):
        return self.watch.failure

    def frames(self):
        return []

    def variation_rng_seed(self, seed, variation):
        if variation == NO_VARIATION:
            return seed
        np = np_mod()
        ss = np.random.SeedSequence(
            [self.variation_seed & 0xFFFFFFFF, self.variation_seed >> 32, self.task_index, variation]
        )
        w = ss.generate_state(2, np.uint32)
        return int(w[0]) | (int(w[1]) << 32)

    def reset(self, seed, variation):
        self.mujoco.mj_resetData(self.env.model, self.env.data)
        varied = "" if variation == NO_VARIATION else f" variation {variation}"
        self.watch.reset_begins(f"{self.name} seed {seed}{varied}")
        self.env.seed(self.variation_rng_seed(seed, variation))
        obs, _ = self.env.reset()
        self.obs = obs
        self.watch.reset_ends()
        return obs

    def step(self, a):
        if self.watch.failure is not None:
            return 0.0, FLAG_FAILED, self.obs  # it failed in the reset
        obs, reward, terminated, truncated, info = self.env.step(self.act.to_env(a).astype(np_mod().float32))
        self.obs = obs
        if self.watch.stepped():
            return 0.0, FLAG_FAILED, obs
        flags = FLAG_SUCCESS if float(info.get("success", 0.0)) > 0.0 else 0
        if terminated:
            flags |= FLAG_TERMINATED
        return float(reward), flags, obs

    def expert(self):
        return self.act.from_env(self.policy.get_action(self.obs))

    def close(self):
        self.env.close()
