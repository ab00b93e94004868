//! The built-in suite `builtin`: a planar tabletop with eight instruction-named tasks.
//!
//! An effector with a gripper moves over the unit-square table; the scene holds three blocks
//! (red, green, blue), a cabinet with a drawer, two buttons (red, blue) with latching lights and
//! a goal zone. Every task shares the scene, the 32-float observation and the 3-float action
//! `(dx, dy, grip)`: `dx, dy` in [-1, 1] scale to `max_step` table widths per step, `grip > 0`
//! closes the gripper. Success is a task predicate held `success_hold` consecutive steps; the
//! reward is 1 on the step the hold completes, which ends the episode; `horizon` steps truncate.
//!
//! Pure Rust, no files: [`BuiltinSuite`] implements [`Suite`], [`BuiltinEnv`] implements
//! [`VecEnv`] with the slot states in one plain array and an allocation-free step. The
//! observation also has camera frames (`agentview`, `wrist`; [`camera`]) drawn from the scene
//! on demand, so a state-only policy never pays for them. Layout and task table:
//! `docs/builtin-suite.md`.

pub mod camera;
mod expert;
mod geom;
mod obs;
mod render;
mod scene;
mod task;
#[cfg(test)]
mod tests;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

pub use geom::Physics;
pub use obs::{OBS_DIM, OBS_FIELDS};
pub use scene::{Held, Scene};
pub use task::{Task, TASKS};

use crate::{
    check_image_buffer, episode_seed, CameraSpec, EnvError, EpisodeId, StepCheck, StepOut, Suite,
    SuiteSpec, TaskSpec, VecEnv,
};
use camera::View;

/// The suite's name (part of every episode seed).
pub const SUITE_NAME: &str = "builtin";
/// Action dimensions: `dx`, `dy`, `grip`.
pub const ACT_DIM: usize = 3;

/// Settings of the built-in suite. The geometry is fixed (it defines the tasks); these are the
/// protocol knobs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BuiltinConfig {
    /// Env steps before a time-limit truncation (the paper's protocol: 480).
    pub horizon: usize,
    /// Consecutive env steps the success predicate must hold for the episode to succeed.
    pub success_hold: usize,
    /// Effector travel per env step at full action (|dx| = 1), in table widths.
    pub max_step: f32,
    /// A closed, empty gripper within this distance of a button's centre presses it (the
    /// press tasks' tolerance), in table widths.
    pub button_radius: f32,
    /// A block released within this distance of a free block's centre stacks on it (the
    /// stacking task's tolerance), in table widths.
    pub stack_tolerance: f32,
    /// A hand that moved at most this fraction of `max_step` in a step is steady; only a
    /// steady hand presses a button or stacks a block (what makes the press and stack tasks
    /// sensitive to action noise).
    pub steady_hand: f32,
    /// Cameras of the observation, by name (`agentview`: the whole table from above; `wrist`:
    /// a window following the gripper); empty = state only.
    pub cameras: Vec<String>,
    /// `[height, width]` of every camera frame, in pixels.
    pub image_size: [usize; 2],
}

impl Default for BuiltinConfig {
    fn default() -> Self {
        BuiltinConfig {
            horizon: 480,
            success_hold: 10,
            max_step: 0.008,
            button_radius: 0.02,
            stack_tolerance: 0.008,
            steady_hand: 0.9,
            cameras: camera::CAMERAS.iter().map(|c| c.to_string()).collect(),
            image_size: [128, 128],
        }
    }
}

impl BuiltinConfig {
    /// The physics parameters these settings give (what `Task::success` and the experts read).
    pub fn physics(&self) -> geom::Physics {
        geom::Physics {
            max_step: self.max_step,
            button_radius: self.button_radius,
            stack_tolerance: self.stack_tolerance,
            steady: self.steady_hand * self.max_step,
        }
    }

    fn validate(&self) -> Result<(), EnvError> {
        let bad = |field: &'static str, value: String, reason: &'static str| {
            Err(EnvError::BadConfig {
                env: SUITE_NAME.into(),
                field,
                value,
                reason,
            })
        };
        if self.horizon == 0 || self.horizon > u32::MAX as usize {
            return bad(
                "horizon",
                self.horizon.to_string(),
                "must be between 1 and 2^32 - 1",
            );
        }
        if self.success_hold == 0 || self.success_hold > self.horizon {
            return bad(
                "success_hold",
                self.success_hold.to_string(),
                "must be between 1 and the horizon",
            );
        }
        if !(self.max_step > 0.0 && self.max_step <= 0.1) {
            return bad(
                "max_step",
                self.max_step.to_string(),
                "must be in (0, 0.1] table widths",
            );
        }
        // Both reach past a fixed feature otherwise: buttons sit >= 0.1 from blocks, and a block
        // released 0.05 from another (two radii) already touches it.
        if !(self.button_radius > 0.0 && self.button_radius <= 0.05) {
            return bad(
                "button_radius",
                self.button_radius.to_string(),
                "must be in (0, 0.05] table widths",
            );
        }
        if !(self.stack_tolerance > 0.0 && self.stack_tolerance <= 0.04) {
            return bad(
                "stack_tolerance",
                self.stack_tolerance.to_string(),
                "must be in (0, 0.04] table widths",
            );
        }
        // Above 1.5 a full-speed diagonal step (travel sqrt(2)) still counts as steady.
        if !(self.steady_hand >= 0.0 && self.steady_hand <= 1.5) {
            return bad(
                "steady_hand",
                self.steady_hand.to_string(),
                "must be in [0, 1.5] (a fraction of max_step)",
            );
        }
        for (i, c) in self.cameras.iter().enumerate() {
            if View::from_name(c).is_none() {
                return bad(
                    "cameras",
                    format!("{c:?}"),
                    "is not a camera of the built-in suite (agentview, wrist)",
                );
            }
            if self.cameras[..i].contains(c) {
                return bad("cameras", format!("{c:?}"), "is listed twice");
            }
        }
        if self.image_size.iter().any(|&n| !(8..=1024).contains(&n)) {
            return bad(
                "image_size",
                format!("{:?}", self.image_size),
                "height and width must be in [8, 1024] pixels",
            );
        }
        Ok(())
    }
}

/// The built-in suite: builds [`BuiltinEnv`]s over [`TASKS`].
#[derive(Debug, Clone)]
pub struct BuiltinSuite {
    config: BuiltinConfig,
    spec: SuiteSpec,
}

impl BuiltinSuite {
    /// A suite with the given settings; refuses a zero horizon, a hold longer than the horizon
    /// or a step outside (0, 0.1].
    pub fn new(config: BuiltinConfig) -> Result<Self, EnvError> {
        config.validate()?;
        let spec = SuiteSpec {
            name: SUITE_NAME.into(),
            obs_dim: OBS_DIM,
            act_dim: ACT_DIM,
            horizon: config.horizon,
            success_hold: config.success_hold,
            tasks: TASKS
                .iter()
                .map(|t| TaskSpec {
                    name: t.name().into(),
                    instruction: t.instruction().into(),
                })
                .collect(),
            cameras: config
                .cameras
                .iter()
                .map(|name| CameraSpec {
                    name: name.clone(),
                    height: config.image_size[0],
                    width: config.image_size[1],
                })
                .collect(),
        };
        Ok(BuiltinSuite { config, spec })
    }

    pub fn config(&self) -> &BuiltinConfig {
        &self.config
    }

    /// Like [`Suite::make`], but returns the concrete env (for `render`, `progress`, `scene`).
    pub fn make_env(&self, slot_tasks: &[usize]) -> Result<BuiltinEnv, EnvError> {
        let slots = slot_tasks
            .iter()
            .map(|&t| {
                let task = *TASKS.get(t).ok_or(EnvError::NoSuchTask {
                    env: SUITE_NAME.into(),
                    task: t,
                    tasks: TASKS.len(),
                })?;
                Ok(Slot {
                    task,
                    task_index: t,
                    scene: None,
                    steps: 0,
                    streak: 0,
                    done: false,
                })
            })
            .collect::<Result<Vec<_>, EnvError>>()?;
        Ok(BuiltinEnv {
            views: self
                .config
                .cameras
                .iter()
                .map(|c| View::from_name(c).expect("validated"))
                .collect(),
            spec: self.spec.clone(),
            physics: self.config.physics(),
            horizon: self.config.horizon as u32,
            hold: self.config.success_hold as u32,
            check: StepCheck::new(slots.len(), ACT_DIM),
            slots,
        })
    }
}

impl Default for BuiltinSuite {
    fn default() -> Self {
        BuiltinSuite::new(BuiltinConfig::default()).expect("the default config is valid")
    }
}

impl Suite for BuiltinSuite {
    fn spec(&self) -> &SuiteSpec {
        &self.spec
    }

    fn make(&self, slot_tasks: &[usize]) -> Result<Box<dyn VecEnv>, EnvError> {
        Ok(Box::new(self.make_env(slot_tasks)?))
    }

    /// Measured with the default BC recipe: pushing needs about twice the demonstrations of the
    /// other tasks to reach the same middle range, and the two drawer tasks (whose skills the
    /// drawer-blue demonstrations also teach) about half.
    fn demo_weights(&self) -> Vec<f64> {
        TASKS
            .iter()
            .map(|t| match t {
                Task::PushGreen => 2.0,
                Task::OpenDrawer | Task::CloseDrawer => 0.5,
                _ => 1.0,
            })
            .collect()
    }
}

#[derive(Debug, Clone)]
struct Slot {
    task: Task,
    task_index: usize,
    /// `None` until the first reset.
    scene: Option<Scene>,
    steps: u32,
    streak: u32,
    done: bool,
}

/// Where a slot's episode stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Progress {
    /// Env steps taken in this episode.
    pub steps: usize,
    /// Consecutive steps (up to now) the success predicate has held.
    pub streak: usize,
    /// The episode ended (success or time limit).
    pub done: bool,
}

/// A vectorized built-in env: slot `i` bound to one task for its whole life.
#[derive(Debug, Clone)]
pub struct BuiltinEnv {
    spec: SuiteSpec,
    /// The view of each camera of `spec.cameras`.
    views: Vec<View>,
    physics: geom::Physics,
    horizon: u32,
    hold: u32,
    slots: Vec<Slot>,
    check: StepCheck,
}

impl BuiltinEnv {
    fn slot(&self, slot: usize) -> Result<&Slot, EnvError> {
        self.slots.get(slot).ok_or(EnvError::SlotOutOfRange {
            env: SUITE_NAME.into(),
            slot,
            slots: self.slots.len(),
        })
    }

    /// The slot's scene (privileged state), once it has been reset.
    pub fn scene(&self, slot: usize) -> Result<&Scene, EnvError> {
        self.slot(slot)?.scene.as_ref().ok_or(EnvError::NotReset {
            env: SUITE_NAME.into(),
            slot,
        })
    }

    /// The slot's step count, success streak and whether its episode is over.
    pub fn progress(&self, slot: usize) -> Result<Progress, EnvError> {
        let s = self.slot(slot)?;
        self.scene(slot)?;
        Ok(Progress {
            steps: s.steps as usize,
            streak: s.streak as usize,
            done: s.done,
        })
    }

    /// An ASCII picture of the slot's scene with its task and progress.
    pub fn render(&self, slot: usize) -> Result<String, EnvError> {
        let scene = self.scene(slot)?;
        let s = &self.slots[slot];
        Ok(format!(
            "slot {slot}: {} \"{}\", step {}/{}, streak {}/{}{}\n{}",
            s.task.name(),
            s.task.instruction(),
            s.steps,
            self.horizon,
            s.streak,
            self.hold,
            if s.done { ", done" } else { "" },
            render::render(scene)
        ))
    }
}

impl VecEnv for BuiltinEnv {
    fn spec(&self) -> &SuiteSpec {
        &self.spec
    }

    fn num_slots(&self) -> usize {
        self.slots.len()
    }

    fn slot_task(&self, slot: usize) -> usize {
        self.slots[slot].task_index
    }

    fn reset(&mut self, slot: usize, episode: EpisodeId) -> Result<(), EnvError> {
        let bound = self.slot(slot)?.task_index;
        if episode.task >= TASKS.len() {
            return Err(EnvError::NoSuchTask {
                env: SUITE_NAME.into(),
                task: episode.task,
                tasks: TASKS.len(),
            });
        }
        if episode.task != bound {
            return Err(EnvError::WrongTask {
                env: SUITE_NAME.into(),
                slot,
                bound,
                asked: episode.task,
            });
        }
        let s = &mut self.slots[slot];
        let mut rng = ChaCha8Rng::seed_from_u64(episode_seed(SUITE_NAME, episode, 0));
        s.scene = Some(Scene::sample(&mut rng, s.task.init()));
        s.steps = 0;
        s.streak = 0;
        s.done = false;
        Ok(())
    }

    fn observe(&self, slot: usize, out: &mut [f32]) -> Result<(), EnvError> {
        if out.len() != OBS_DIM {
            return Err(EnvError::Shape {
                env: SUITE_NAME.into(),
                what: "observation",
                got: out.len(),
                expected: OBS_DIM,
            });
        }
        obs::write(self.scene(slot)?, out);
        Ok(())
    }

    /// Draws each camera straight into the caller's buffer (no frame is kept or copied).
    fn observe_images(&self, slot: usize, out: &mut [u8]) -> Result<(), EnvError> {
        check_image_buffer(&self.spec, slot, self.slots.len(), out.len())?;
        let scene = self.scene(slot)?;
        let mut rest = out;
        for (cam, &view) in self.spec.cameras.iter().zip(&self.views) {
            let (frame, tail) = rest.split_at_mut(cam.frame_bytes());
            camera::draw(scene, view, cam.height, cam.width, frame);
            rest = tail;
        }
        Ok(())
    }

    fn step(
        &mut self,
        slots: &[usize],
        actions: &[f32],
        out: &mut [StepOut],
    ) -> Result<(), EnvError> {
        let slot_state = &self.slots;
        self.check.check(
            SUITE_NAME,
            slots,
            actions,
            out.len(),
            |s| (slot_state[s].scene.is_some(), slot_state[s].done),
            |_| SUITE_NAME.into(),
        )?;
        for (j, &slot) in slots.iter().enumerate() {
            let s = &mut self.slots[slot];
            let scene = s.scene.as_mut().expect("checked above");
            let a = &actions[j * ACT_DIM..(j + 1) * ACT_DIM];
            scene.step([a[0], a[1], a[2]], &self.physics);
            s.steps += 1;
            s.streak = if s.task.success(scene, &self.physics) {
                s.streak + 1
            } else {
                0
            };
            let terminated = s.streak >= self.hold;
            let truncated = !terminated && s.steps >= self.horizon;
            s.done = terminated || truncated;
            out[j] = StepOut {
                reward: if terminated { 1.0 } else { 0.0 },
                terminated,
                truncated,
                failed: false,
                env_terminal: false,
            };
        }
        Ok(())
    }

    fn expert(&mut self, slots: &[usize], out: &mut [f32]) -> Result<(), EnvError> {
        if out.len() != slots.len() * ACT_DIM {
            return Err(EnvError::Shape {
                env: SUITE_NAME.into(),
                what: "expert actions",
                got: out.len(),
                expected: slots.len() * ACT_DIM,
            });
        }
        for &slot in slots {
            self.scene(slot)?;
        }
        for (j, &slot) in slots.iter().enumerate() {
            let s = &self.slots[slot];
            let a = expert::act(
                s.task,
                s.scene.as_ref().expect("checked above"),
                &self.physics,
            );
            out[j * ACT_DIM..(j + 1) * ACT_DIM].copy_from_slice(&a);
        }
        Ok(())
    }
}
