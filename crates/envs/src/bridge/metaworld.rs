//! Meta-World MT10 (`metaworld-mt10`, PyPI `metaworld==3.1.1`) through the bridge.
//!
//! Ten Sawyer-arm tasks in the multi-task setting (goal position observable): a 39-float
//! observation (hand xyz, gripper opening, two objects' position and quaternion, the same 18
//! floats of the previous step, the goal xyz) and a 4-float action (hand dx, dy, dz, gripper
//! effort) whose space is already [-1, 1]. Each task has Meta-World's scripted expert
//! (`metaworld.policies`). Success is the env's `info["success"]`, sparse reward.
//!
//! Episode identity: episode `e` of task `k` uses goal variation
//! `episode_seed(suite, (k, e, seed), 1) mod variations` of a fixed pool per task (50, as in
//! the MT10 benchmark); variation `v` of task `k` draws its object and goal positions from the
//! env's own reset distribution with a generator seeded by (`variation_seed`, k, v). Given
//! the variation, a Meta-World reset has no other randomness, and the worker clears MuJoCo's
//! data before it, so the initial state and the whole trajectory under a given action
//! sequence are pure functions of the identity (pinned by the bridge tests).

use super::{BridgeConfig, RewardMode, SuiteDef};
use crate::{SuiteSpec, TaskSpec};

/// The suite's name (part of every episode seed).
pub const SUITE_NAME: &str = "metaworld-mt10";
pub const OBS_DIM: usize = 39;
pub const ACT_DIM: usize = 4;
/// Default horizon: the scripted experts finish every MT10 task within 170 steps (mean
/// 35–115 by task), so 200 steps leave a slower learned policy room while keeping a failing
/// episode's cost at 40% of Meta-World's own 500-step limit.
pub const DEFAULT_HORIZON: usize = 200;
/// Default hold: Meta-World's published protocol counts an episode as a success at the
/// first step its success flag is set; a hold of 1 keeps scores comparable to it.
pub const DEFAULT_SUCCESS_HOLD: usize = 1;

/// (short name, Meta-World env name, instruction), in MT10's order.
pub const TASKS: [(&str, &str, &str); 10] = [
    (
        "reach",
        "reach-v3",
        "reach the goal position with the gripper",
    ),
    ("push", "push-v3", "push the puck to the goal"),
    (
        "pick-place",
        "pick-place-v3",
        "pick up the puck and place it at the goal",
    ),
    ("door-open", "door-open-v3", "open the door"),
    ("drawer-open", "drawer-open-v3", "open the drawer"),
    ("drawer-close", "drawer-close-v3", "close the drawer"),
    (
        "button-press-topdown",
        "button-press-topdown-v3",
        "press the button down from above",
    ),
    (
        "peg-insert-side",
        "peg-insert-side-v3",
        "insert the peg into the hole from the side",
    ),
    ("window-open", "window-open-v3", "slide the window open"),
    ("window-close", "window-close-v3", "slide the window closed"),
];

/// The suite's definition for these settings (no process is started).
pub fn mt10_def(cfg: &BridgeConfig) -> SuiteDef {
    let horizon = if cfg.horizon == 0 {
        DEFAULT_HORIZON
    } else {
        cfg.horizon
    };
    let hold = if cfg.success_hold == 0 {
        DEFAULT_SUCCESS_HOLD
    } else {
        cfg.success_hold
    };
    SuiteDef {
        spec: SuiteSpec {
            name: SUITE_NAME.into(),
            obs_dim: OBS_DIM,
            act_dim: ACT_DIM,
            horizon,
            success_hold: hold,
            tasks: TASKS
                .iter()
                .map(|&(name, _, instruction)| TaskSpec {
                    name: name.into(),
                    instruction: instruction.into(),
                })
                .collect(),
            cameras: Vec::new(),
        },
        kind: "metaworld".into(),
        worker_tasks: TASKS.iter().map(|t| t.1.to_string()).collect(),
        reward: RewardMode::Sparse,
        has_expert: true,
        uses_variations: cfg.variations > 0,
        fixed_states: 0,
        options: serde_json::Map::new(),
    }
}
