//! Franka Kitchen and robomimic's Can through the bridge, as ReinFlow fine-tunes on them.
//!
//! **Kitchen** (`kitchen-complete`, `kitchen-partial`, `kitchen-mixed`; PyPI
//! `gymnasium-robotics==1.4.2` on `mujoco==3.3.0`): gymnasium-robotics' `FrankaKitchen-v1` with
//! the subtasks of D4RL's `kitchen-*-v0`, which ReinFlow's configs name. complete and partial
//! share one env (microwave, kettle, light switch, slide cabinet: D4RL's two differ only in
//! their datasets); mixed has microwave, kettle, bottom burner, light switch. Observation: D4RL's
//! 60 floats (robot joint positions 9, object joint positions 21, the goal in the same 30
//! coordinates); action: 9 joint-velocity targets in [-1, 1]; the reward is the env's, the
//! number of subtasks completed on the step (an episode's return counts them, 4 at most);
//! success — every subtask done — ends the episode. Horizon 280 (D4RL's and ReinFlow's).
//!
//! **Can** (`robomimic-can`; PyPI `robosuite==1.5.2`): robosuite's `PickPlaceCan` with
//! robomimic's settings (Panda, OSC_POSE deltas, 20 Hz, sparse reward, object observed); the
//! state observation is robomimic's low-dim vector (end-effector position 3 and quaternion 4,
//! gripper joints 2, then the can's position, quaternion and both relative to the end effector:
//! 23 floats, in robomimic's order), the action 7 floats in [-1, 1]; success is
//! the env's `_check_success()`, the reward sparse. Horizon 300 (ReinFlow's). With
//! [`RobomimicConfig::cameras`] set (off by default: state only, no renderer) the observation
//! also carries robomimic's image observations — its image datasets' `agentview_image` and
//! `robot0_eye_in_hand_image`, 84×84 — rendered headless through EGL and flipped upright (rows
//! reversed, as robomimic's `EnvRobosuite.get_observation` stores them; robosuite renders them
//! upside down).
//!
//! Resets seed the env with the episode's seed (Kitchen: its observation noise, the initial
//! state is fixed; Can: the object placement), so an episode is a pure function of its
//! identity.
//!
//! **Scripted experts** (`crates/envs/python/flowgate_robotics_experts.py`, answering
//! [`VecEnv::expert`](crate::VecEnv::expert) from privileged simulator state, so `flowgate
//! pretrain` can make demonstrations): Can's picks the can (above it, down, close, up), carries
//! it over its bin quadrant, sets it down and lets go, starting over when the can leaves the
//! hand. Kitchen's drives the end effector through Cartesian waypoints per subtask (the
//! site's Jacobian turns them into the 9 joint velocities): grasp the kettle's handle, carry
//! it to its burner; grasp the microwave's handle and pull the door round its hinge; grip the
//! bottom burner's knob and twist; push the light switch's lever round; grasp the sliding
//! door's handle and pull it along its rail.

use serde::{Deserialize, Serialize};

use super::{BridgeConfig, RewardMode, SuiteDef};
use crate::{EnvError, SuiteSpec, TaskSpec};

pub const KITCHEN_OBS_DIM: usize = 60;
pub const KITCHEN_ACT_DIM: usize = 9;
/// D4RL's and ReinFlow's episode length for the kitchen.
pub const KITCHEN_HORIZON: usize = 280;
pub const CAN_OBS_DIM: usize = 23;
pub const CAN_ACT_DIM: usize = 7;
/// ReinFlow's (and DPPO's) `max_episode_steps` for robomimic Can.
pub const CAN_HORIZON: usize = 300;

/// (suite name, subtasks, instruction) of each kitchen suite.
pub const KITCHEN: [(&str, &str, &str); 3] = [
    (
        "kitchen-complete",
        "microwave,kettle,light switch,slide cabinet",
        "open the microwave, move the kettle, turn on the light and slide the cabinet open",
    ),
    (
        "kitchen-partial",
        "microwave,kettle,light switch,slide cabinet",
        "open the microwave, move the kettle, turn on the light and slide the cabinet open",
    ),
    (
        "kitchen-mixed",
        "microwave,kettle,bottom burner,light switch",
        "open the microwave, move the kettle, turn on the bottom burner and the light",
    ),
];

pub const CAN_SUITE: &str = "robomimic-can";
/// The cameras of robomimic's image datasets (robosuite camera names; the frames are the
/// datasets' `<camera>_image` keys).
pub const ROBOMIMIC_CAMERAS: [&str; 2] = ["agentview", "robot0_eye_in_hand"];
/// `[height, width]` of robomimic's image datasets.
pub const ROBOMIMIC_IMAGE_SIZE: [usize; 2] = [84, 84];

/// Settings of `robomimic-can` (`[suite.robomimic]`); the worker processes' own settings are
/// `[suite.bridge]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RobomimicConfig {
    /// robosuite cameras of the observation, e.g. [`ROBOMIMIC_CAMERAS`]; empty (the default) =
    /// state only, and the env is built without a renderer.
    pub cameras: Vec<String>,
    /// `[height, width]` of every camera frame, in pixels (robomimic's datasets: 84×84).
    pub image_size: [usize; 2],
}

impl Default for RobomimicConfig {
    fn default() -> Self {
        RobomimicConfig {
            cameras: Vec::new(),
            image_size: ROBOMIMIC_IMAGE_SIZE,
        }
    }
}

impl RobomimicConfig {
    /// robomimic's image observation: both dataset cameras at 84×84.
    pub fn images() -> Self {
        RobomimicConfig {
            cameras: ROBOMIMIC_CAMERAS.map(String::from).to_vec(),
            image_size: ROBOMIMIC_IMAGE_SIZE,
        }
    }

    /// Range checks; the error names the field (relative to `[suite.robomimic]`).
    pub fn validate(&self) -> Result<(), (String, String)> {
        super::check_cameras(&self.cameras, self.image_size)
    }
}

fn resolved(cfg: &BridgeConfig, horizon: usize) -> (usize, usize) {
    let h = if cfg.horizon == 0 {
        horizon
    } else {
        cfg.horizon
    };
    (h, cfg.success_hold.max(1))
}

/// A kitchen suite's definition (`name` one of [`KITCHEN`]'s); `None` for another name.
pub fn kitchen_def(name: &str, cfg: &BridgeConfig) -> Option<SuiteDef> {
    let &(name, tasks, instruction) = KITCHEN.iter().find(|k| k.0 == name)?;
    let (horizon, hold) = resolved(cfg, KITCHEN_HORIZON);
    Some(SuiteDef {
        spec: SuiteSpec {
            name: name.into(),
            obs_dim: KITCHEN_OBS_DIM,
            act_dim: KITCHEN_ACT_DIM,
            horizon,
            success_hold: hold,
            tasks: vec![TaskSpec {
                name: name.trim_start_matches("kitchen-").into(),
                instruction: instruction.into(),
            }],
            cameras: Vec::new(),
        },
        kind: "kitchen".into(),
        worker_tasks: vec![tasks.into()],
        reward: RewardMode::Env,
        has_expert: true,
        uses_variations: false,
        fixed_states: 0,
        options: serde_json::Map::new(),
    })
}

/// robomimic Can, with the cameras `robomimic` names (none: state only).
pub fn can_def(cfg: &BridgeConfig, robomimic: &RobomimicConfig) -> Result<SuiteDef, EnvError> {
    robomimic
        .validate()
        .map_err(|(field, reason)| EnvError::Other {
            env: CAN_SUITE.into(),
            message: format!("suite.robomimic.{field}: {reason}"),
        })?;
    let (horizon, hold) = resolved(cfg, CAN_HORIZON);
    let cameras = super::camera_specs(&robomimic.cameras, robomimic.image_size);
    Ok(SuiteDef {
        spec: SuiteSpec {
            name: CAN_SUITE.into(),
            obs_dim: CAN_OBS_DIM,
            act_dim: CAN_ACT_DIM,
            horizon,
            success_hold: hold,
            tasks: vec![TaskSpec {
                name: "can".into(),
                instruction: "pick up the can and place it in its bin".into(),
            }],
            cameras,
        },
        kind: "robosuite".into(),
        // robosuite env, then the object whose state is observed.
        worker_tasks: vec!["PickPlaceCan:Can".into()],
        reward: RewardMode::Sparse,
        has_expert: true,
        uses_variations: false,
        fixed_states: 0,
        options: serde_json::Map::new(),
    })
}
