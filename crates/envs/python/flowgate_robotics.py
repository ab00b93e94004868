"""Slots of the robotics kinds: gymnasium-robotics' Franka Kitchen as D4RL's kitchen (kind
"kitchen") and robosuite's tasks with robomimic's settings (kind "robosuite"). Their scripted
experts are in flowgate_robotics_experts.py. Imported by flowgate_worker.py. Both are watched
for MuJoCo's bad-value warnings (flowgate_wire.SolverWatch; the kitchen through GymSlot): a
step after which MuJoCo reset its own data reports FLAG_FAILED.
"""

from flowgate_slots import Box, GymSlot
from flowgate_wire import FLAG_FAILED, FLAG_SUCCESS, NO_VARIATION, SolverWatch, WorkerError, np_mod


# D4RL's kitchen observation layout (adept_envs, `goal_concat`): robot qpos (9), object qpos
# (21), then the goal in the same 30 coordinates, zero except at the tasks' own entries.
KITCHEN_OBS_DIM = 60


class KitchenSlot(GymSlot):
    """gymnasium-robotics' FrankaKitchen-v1 as D4RL's kitchen-*-v0 (what ReinFlow fine-tunes on).

    `tasks` is the comma-separated subtask list (D4RL: complete and partial are microwave,
    kettle, light switch, slide cabinet; mixed swaps the slide cabinet for the bottom burner).
    The reward is the env's own: the number of subtasks completed on this step; the episode
    succeeds (and the env terminates) once every subtask has been completed. The observation is
    D4RL's 60 floats built from the env's: its noisy robot and object joint positions, then the
    goal vector. Resets seed the env (its observation noise) with the episode's seed; the
    initial state itself is fixed. `expert()` is the scripted expert of the subtasks
    (flowgate_robotics_experts.KitchenExpert), for subtask lists it covers.
    """

    def __init__(self, tasks, horizon):
        import gymnasium
        import gymnasium_robotics
        from gymnasium_robotics.envs.franka_kitchen.kitchen_env import (
            OBS_ELEMENT_GOALS,
            OBS_ELEMENT_INDICES,
        )

        np = np_mod()
        gymnasium.register_envs(gymnasium_robotics)
        self.tasks = tasks.split(",")
        for t in self.tasks:
            if t not in OBS_ELEMENT_GOALS:
                raise WorkerError(f"kitchen: unknown subtask {t!r} (known: {sorted(OBS_ELEMENT_GOALS)})")
        super().__init__("FrankaKitchen-v1", {"tasks_to_complete": list(self.tasks)}, horizon)
        self.name = "FrankaKitchen-v1[" + tasks + "]"
        self.goal = np.zeros(30)
        for t in self.tasks:
            self.goal[OBS_ELEMENT_INDICES[t]] = OBS_ELEMENT_GOALS[t]
        self.flat = self.d4rl_obs
        self.obs_dim = KITCHEN_OBS_DIM
        self.max_episode_steps = None
        import flowgate_robotics_experts as experts

        self.no_expert = [t for t in self.tasks if t not in experts.KITCHEN_SUBTASKS]
        self.has_expert = not self.no_expert
        self.expert_policy = experts.KitchenExpert(self, self.tasks) if self.has_expert else None

    def reset(self, seed, variation):
        obs = super().reset(seed, variation)
        if self.expert_policy is not None:
            self.expert_policy.reset()
        return obs

    def expert(self):
        if self.expert_policy is None:
            raise WorkerError(
                f"{self.name}: flowgate has no scripted expert for the kitchen subtasks {self.no_expert}"
            )
        return self.expert_policy.act()

    def d4rl_obs(self, obs):
        np = np_mod()
        o = np.asarray(obs["observation"], dtype=np.float64)
        return np.concatenate((o[:9], o[18:39], self.goal))

    def succeeded(self, info):
        return len(info.get("episode_task_completions", [])) == len(self.tasks)


# robomimic's low-dimensional observation of its robosuite tasks (`low_dim_keys`), in order; its
# `object` key is robosuite 1.4's object-state, whose order robosuite 1.5 changed: built here.
ROBOMIMIC_ROBOT_KEYS = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos")
ROBOMIMIC_OBJECT_KEYS = ("{o}_pos", "{o}_quat", "{o}_to_robot0_eef_pos", "{o}_to_robot0_eef_quat")


class RobosuiteSlot:
    """A robosuite task with robomimic's settings (its `env_meta` for the Can dataset).

    Panda, OSC_POSE deltas in [-1, 1] (robosuite 1.5's BASIC composite controller of the Panda:
    the same OSC_POSE gains and limits as robomimic's env_meta), 20 Hz, sparse reward, object
    state observed, no shaping. The observation is robomimic's low-dim vector: end-effector
    position and quaternion, gripper joint positions and the object state (23 floats for Can).
    Success is the env's `_check_success()`. Resets are soft (the model is not reloaded); the
    env's generator (object placement) is reseeded in place with the episode's seed, so the
    initial state is a pure function of it.

    `cameras` ({"name", "height", "width"}: robosuite camera names) adds robomimic's image
    observations: the `<camera>_image` frames, rows reversed as robomimic's
    `EnvRobosuite.get_observation` stores them in its image datasets (robosuite renders upside
    down). Without cameras the env has no renderer at all.

    `expert()` is the env's scripted expert from privileged state (flowgate_robotics_experts),
    for the envs that have one (PickPlaceCan).
    """

    def __init__(self, task, horizon, cameras=()):
        import robosuite
        from robosuite.controllers import load_composite_controller_config

        env_name, _, obj = task.partition(":")
        self.keys = ROBOMIMIC_ROBOT_KEYS + tuple(k.format(o=obj) for k in ROBOMIMIC_OBJECT_KEYS)
        self.cameras = [dict(c) for c in cameras]
        self.camera_keys = [f"{c['name']}_image" for c in self.cameras]
        if self.cameras:
            # robomimic's dataset extraction settings: RGB only, one size per camera.
            view = dict(
                has_offscreen_renderer=True,
                use_camera_obs=True,
                camera_names=[c["name"] for c in self.cameras],
                camera_heights=[int(c["height"]) for c in self.cameras],
                camera_widths=[int(c["width"]) for c in self.cameras],
                camera_depths=False,
            )
        else:
            view = dict(has_offscreen_renderer=False, use_camera_obs=False)
        try:
            self.env = robosuite.make(
                env_name,
                robots="Panda",
                controller_configs=load_composite_controller_config(controller="BASIC", robot="Panda"),
                has_renderer=False,
                use_object_obs=True,
                reward_shaping=False,
                control_freq=20,
                ignore_done=True,
                hard_reset=False,
                horizon=max(int(horizon), 1) + 1,
                **view,
            )
        except Exception as e:  # noqa: BLE001 - e.g. an unknown camera name
            names = [c["name"] for c in self.cameras]
            raise WorkerError(
                f"robosuite.make({env_name!r}, cameras {names}) failed: {type(e).__name__}: {e}"
            )
        self.name = env_name
        lo, hi = self.env.action_spec
        import gymnasium

        self.act = Box(gymnasium.spaces.Box(lo, hi, dtype=np_mod().float64), env_name)
        self.obs_dim = int(self.flat(self.fresh(self.env.reset())).size)
        self.max_episode_steps = None
        self.obs = None
        self.watch = SolverWatch(lambda: self.env.sim.data)
        import flowgate_robotics_experts as experts

        self.expert_policy = experts.robosuite_expert(env_name, self)
        self.has_expert = self.expert_policy is not None

    def flat(self, obs):
        np = np_mod()
        missing = [k for k in self.keys if k not in obs]
        if missing:
            raise WorkerError(f"{self.name}: the env observes no {missing}")
        return np.concatenate([np.asarray(obs[k], dtype=np.float64).reshape(-1) for k in self.keys])

    def frames(self):
        return [self.obs[k][::-1] for k in self.camera_keys]

    def fresh(self, obs):
        # Right after a reset the object-to-gripper poses read 0 (they use the gripper pose of
        # the previous update); one forced update fills them in from the current state.
        return self.env._get_observations(force_update=True)

    def reset(self, seed, variation):
        if variation != NO_VARIATION:
            raise WorkerError(f"{self.name}: robosuite tasks have no goal variations")
        np = np_mod()
        # Placement samplers hold this very generator: reseed it in place.
        self.env.rng.bit_generator.state = np.random.default_rng(seed).bit_generator.state
        self.watch.reset_begins(f"{self.name} seed {seed}")
        obs = self.fresh(self.env.reset())
        self.obs = obs
        self.watch.reset_ends()
        if self.expert_policy is not None:
            self.expert_policy.reset()
        return self.flat(obs)

    @property
    def failure(self):
        return self.watch.failure

    def step(self, a):
        if self.watch.failure is not None:
            return 0.0, FLAG_FAILED, self.flat(self.obs)  # it failed in the reset
        obs, reward, _done, _info = self.env.step(self.act.to_env(a))
        self.obs = obs
        if self.watch.stepped():
            return 0.0, FLAG_FAILED, self.flat(obs)
        flags = FLAG_SUCCESS if self.env._check_success() else 0
        return float(reward), flags, self.flat(obs)

    def expert(self):
        if self.expert_policy is None:
            raise WorkerError(f"{self.name}: flowgate has no scripted expert for this robosuite env")
        return self.expert_policy.act()

    def close(self):
        self.env.close()
