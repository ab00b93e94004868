//! Vectorized multi-task environments (docs/suites.md, docs/builtin-suite.md).
//!
//! A [`Suite`] names its tasks and builds a [`VecEnv`]: N slots, each bound to one task for the
//! life of the object, as in the paper's LIBERO setup. The trainer and the scanner talk only to
//! these two traits, so the built-in suite, MuJoCo tasks and Python gymnasium workers are
//! interchangeable.
//!
//! Suites: [`builtin`] (the default tabletop suite), [`mujoco`] (gymnasium's locomotion envs on
//! MuJoCo's C library, in process), [`bridge`] (Python simulators in worker processes:
//! Meta-World, Franka Kitchen, robomimic Can, LIBERO, any gymnasium env).
//!
//! Observation: a state vector ([`VecEnv::observe`], `obs_dim` floats), the task's instruction
//! ([`TaskSpec::instruction`]) and zero or more RGB cameras ([`SuiteSpec::cameras`],
//! [`VecEnv::observe_images`] writes their uint8 frames into the caller's buffer). A policy that
//! reads only the state (the MLP) never asks for frames, and envs render or copy them only when
//! asked.
//!
//! Episode identity (paper appendix "Measurement protocol"): `reset(slot, EpisodeId { task,
//! index, seed })` puts the slot in the initial state that is a pure function of (suite, task,
//! index, seed) — never of the number of slots, the thread count or when other episodes ended.
//!
//! This crate owns the environments and what a step returns ([`StepOut`], with the one success
//! rule training and scans share); it depends on no other crate of the workspace and never on
//! libtorch, so any trainer could drive it. See docs/architecture.md for the map.

use serde::{Deserialize, Serialize};

pub mod bridge;
pub mod builtin;
pub mod mujoco;

pub use bridge::{BridgeConfig, BridgeEnv, BridgeSuite};
pub use builtin::{BuiltinConfig, BuiltinSuite};

/// One task of a suite, named by the instruction the policy is conditioned on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskSpec {
    /// Short, stable name (used in scan records and tables).
    pub name: String,
    /// Natural-language instruction given to the policy.
    pub instruction: String,
}

/// One RGB camera of a suite's observation: `height × width × 3` bytes per frame, rows top to
/// bottom, each pixel `r, g, b` (HWC, uint8).
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct CameraSpec {
    /// Stable name (e.g. `agentview`, `wrist`): how a policy's config refers to the camera.
    pub name: String,
    pub height: usize,
    pub width: usize,
}

impl CameraSpec {
    /// Bytes of one frame: `height * width * 3`.
    pub fn frame_bytes(&self) -> usize {
        self.height * self.width * 3
    }
}

/// Shape and protocol facts shared by every task of a suite.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SuiteSpec {
    /// Suite name, e.g. `builtin`.
    pub name: String,
    /// Length of the observation vector (the same for every task).
    pub obs_dim: usize,
    /// Number of controlled action dimensions `d`; actions are in [-1, 1].
    pub act_dim: usize,
    /// Environment steps before a time-limit truncation.
    pub horizon: usize,
    /// Consecutive steps the success predicate must hold for the episode to count as a success.
    pub success_hold: usize,
    pub tasks: Vec<TaskSpec>,
    /// Cameras of the observation, in the order [`VecEnv::observe_images`] writes them
    /// (empty: a state-only suite).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub cameras: Vec<CameraSpec>,
}

impl SuiteSpec {
    /// Bytes of all of one slot's camera frames together (0 for a state-only suite).
    pub fn image_bytes(&self) -> usize {
        self.cameras.iter().map(CameraSpec::frame_bytes).sum()
    }

    /// Where camera `c`'s frame lies in the buffer [`VecEnv::observe_images`] fills.
    pub fn camera_range(&self, c: usize) -> std::ops::Range<usize> {
        let start: usize = self.cameras[..c].iter().map(CameraSpec::frame_bytes).sum();
        start..start + self.cameras[c].frame_bytes()
    }
}

/// Identity of an episode: its initial state is a pure function of (suite, task, index, seed).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct EpisodeId {
    pub task: usize,
    pub index: u64,
    pub seed: u64,
}

/// What one environment step returned for one slot.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepOut {
    /// The step's reward: sparse suites (built-in, Meta-World) give 1 on the step the episode
    /// succeeds, else 0; dense suites (the MuJoCo locomotion envs, gym envs) their own reward.
    /// f64, because dense rewards and the returns summed from them are f64 in the reference
    /// envs (gymnasium); a trainer that keeps f32 tensors converts where it stores them.
    pub reward: f64,
    /// The episode ended because it succeeded (the predicate held `success_hold` steps).
    pub terminated: bool,
    /// The episode ended at the time limit (never set together with `terminated`).
    pub truncated: bool,
    /// The episode could not go on (e.g. its simulator worker died); it ends and is never a
    /// success. Set together with `truncated`.
    pub failed: bool,
    /// The env itself ended the episode in a terminal state that is not a success (a
    /// gymnasium env's own `terminated`, e.g. a fallen Hopper, or a bridge worker's simulator
    /// that failed under the episode, deterministically). Set together with `truncated`;
    /// unlike a time limit the final state is terminal, so a trainer must not bootstrap a
    /// value from it.
    pub env_terminal: bool,
}

impl StepOut {
    /// The episode ended on this step, for whatever reason.
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }

    /// The episode ended on this step in success: the one success rule of training rollouts and
    /// scans alike (a failed worker is never a success).
    pub fn success(&self) -> bool {
        self.terminated && !self.failed
    }
}

/// Errors of environments, naming the env, slot and value involved.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    #[error("{env}: slot {slot} out of range (the env has {slots} slots)")]
    SlotOutOfRange {
        env: String,
        slot: usize,
        slots: usize,
    },
    #[error("{env}: slot {slot} is bound to task {bound}, cannot reset it to an episode of task {asked}")]
    WrongTask {
        env: String,
        slot: usize,
        bound: usize,
        asked: usize,
    },
    #[error("{env}: task {task} does not exist (the suite has {tasks} tasks)")]
    NoSuchTask {
        env: String,
        task: usize,
        tasks: usize,
    },
    #[error("{env}: slot {slot} was stepped before its first reset")]
    NotReset { env: String, slot: usize },
    #[error("{env}: slot {slot} was stepped after its episode ended; reset it first")]
    EpisodeOver { env: String, slot: usize },
    #[error("{env}: slot {slot} is listed twice in one step call")]
    DuplicateSlot { env: String, slot: usize },
    #[error("{env}: config field `{field}` = {value}: {reason}")]
    BadConfig {
        env: String,
        field: &'static str,
        value: String,
        reason: &'static str,
    },
    #[error("{env}: bad action for slot {slot}: {reason}")]
    BadAction {
        env: String,
        slot: usize,
        reason: String,
    },
    #[error("{env}: bad observation from slot {slot}: {reason}")]
    BadObservation {
        env: String,
        slot: usize,
        reason: String,
    },
    #[error("{env}: {what} has length {got}, expected {expected}")]
    Shape {
        env: String,
        what: &'static str,
        got: usize,
        expected: usize,
    },
    #[error(
        "{env}: this environment has no scripted expert, so it cannot make demonstrations \
         (pretrain); evaluate or fine-tune a policy trained elsewhere on it instead"
    )]
    NoExpert { env: String },
    #[error(
        "{env}: worker {worker} did not start ({command}): {reason}{}",
        tail(stderr_tail)
    )]
    WorkerStart {
        env: String,
        worker: usize,
        command: String,
        reason: String,
        stderr_tail: String,
    },
    #[error(
        "{env}: worker {worker} keeps dying: {restarts} restarts without a healthy stretch in between, last: \
         {cause}{}",
        tail(stderr_tail)
    )]
    WorkerGaveUp {
        env: String,
        worker: usize,
        restarts: usize,
        cause: String,
        stderr_tail: String,
    },
    #[error(
        "{env}: worker {worker} failed a {op} request: {reason}{}",
        tail(stderr_tail)
    )]
    Worker {
        env: String,
        worker: usize,
        op: &'static str,
        reason: String,
        stderr_tail: String,
    },
    #[error("{env}: {message}")]
    Other { env: String, message: String },
}

/// A worker's stderr tail as the end of an error or incident message.
pub(crate) fn tail(t: &str) -> String {
    if t.trim().is_empty() {
        String::new()
    } else {
        format!(
            "\n  worker stderr (tail):\n    {}",
            t.lines().collect::<Vec<_>>().join("\n    ")
        )
    }
}

/// A vectorized multi-task environment: `num_slots` slots, slot `i` bound to `slot_task(i)`.
pub trait VecEnv: Send {
    fn spec(&self) -> &SuiteSpec;
    fn num_slots(&self) -> usize;
    /// The task slot `slot` is bound to (fixed for the life of the env).
    fn slot_task(&self, slot: usize) -> usize;
    /// Put `slot` in the initial state of `episode` (`episode.task` must be the slot's task).
    fn reset(&mut self, slot: usize, episode: EpisodeId) -> Result<(), EnvError>;
    /// Writes the current observation of `slot` into `out` (length `obs_dim`).
    fn observe(&self, slot: usize, out: &mut [f32]) -> Result<(), EnvError>;
    /// Writes the current camera frames of `slot` into `out`: every camera of
    /// `spec().cameras` in order, each `height * width * 3` bytes (see [`CameraSpec`]), so
    /// `out.len()` must be `spec().image_bytes()`. The caller owns the buffer (e.g. its row of a
    /// batch), so frames reach the policy without an intermediate copy. The default, for
    /// state-only envs, accepts only an empty buffer.
    fn observe_images(&self, slot: usize, out: &mut [u8]) -> Result<(), EnvError> {
        check_image_buffer(self.spec(), slot, self.num_slots(), out.len())
    }
    /// Advances the listed slots by one env step. `actions` is row-major
    /// `[slots.len(), act_dim]` in [-1, 1]; `out[j]` receives the result of `slots[j]`.
    /// Stepping a slot whose episode ended is an error: reset it first.
    fn step(
        &mut self,
        slots: &[usize],
        actions: &[f32],
        out: &mut [StepOut],
    ) -> Result<(), EnvError>;
    /// The scripted expert's (noise-free) action for each listed slot at its current state,
    /// row-major `[slots.len(), act_dim]`. Envs without an expert return [`EnvError::NoExpert`].
    fn expert(&mut self, slots: &[usize], out: &mut [f32]) -> Result<(), EnvError>;
}

/// The checks every [`VecEnv::observe_images`] starts with: the slot exists and `len` is the
/// spec's `image_bytes()`.
pub fn check_image_buffer(
    spec: &SuiteSpec,
    slot: usize,
    slots: usize,
    len: usize,
) -> Result<(), EnvError> {
    if slot >= slots {
        return Err(EnvError::SlotOutOfRange {
            env: spec.name.clone(),
            slot,
            slots,
        });
    }
    if len != spec.image_bytes() {
        return Err(EnvError::Shape {
            env: spec.name.clone(),
            what: "camera frame buffer",
            got: len,
            expected: spec.image_bytes(),
        });
    }
    Ok(())
}

/// A benchmark suite: its tasks and a way to build vectorized environments over them.
pub trait Suite: Send + Sync {
    fn spec(&self) -> &SuiteSpec;
    /// Builds an env with one slot per entry of `slot_tasks`, slot `i` bound to `slot_tasks[i]`.
    fn make(&self, slot_tasks: &[usize]) -> Result<Box<dyn VecEnv>, EnvError>;
    /// Relative demonstration budget of each task for behaviour cloning (1 = the configured
    /// `demos_per_task`): the suite's own knowledge of which tasks need more data to be learned
    /// to the same level.
    fn demo_weights(&self) -> Vec<f64> {
        vec![1.0; self.spec().tasks.len()]
    }
}

/// The argument check every env runs at the top of [`VecEnv::step`], before it touches any
/// slot (so an error leaves the env unchanged). It keeps a per-slot mark of the last call that
/// listed the slot, which finds a slot listed twice without allocating or clearing anything
/// per call.
#[derive(Debug, Clone)]
pub(crate) struct StepCheck {
    act_dim: usize,
    stamp: Vec<u32>,
    generation: u32,
}

impl StepCheck {
    pub(crate) fn new(slots: usize, act_dim: usize) -> Self {
        StepCheck {
            act_dim,
            stamp: vec![0; slots],
            generation: 0,
        }
    }

    /// Checks the shapes, then each listed slot in order: in range, reset (`state(slot).0`),
    /// episode not over (`state(slot).1`), not listed twice, a finite action. Errors name
    /// `env`, except a bad action, which names `action_env(slot)`.
    pub(crate) fn check(
        &mut self,
        env: &str,
        slots: &[usize],
        actions: &[f32],
        outs: usize,
        state: impl Fn(usize) -> (bool, bool),
        action_env: impl Fn(usize) -> String,
    ) -> Result<(), EnvError> {
        let act_dim = self.act_dim;
        if actions.len() != slots.len() * act_dim {
            return Err(EnvError::Shape {
                env: env.into(),
                what: "actions",
                got: actions.len(),
                expected: slots.len() * act_dim,
            });
        }
        if outs != slots.len() {
            return Err(EnvError::Shape {
                env: env.into(),
                what: "step outputs",
                got: outs,
                expected: slots.len(),
            });
        }
        self.generation = self.generation.wrapping_add(1);
        if self.generation == 0 {
            self.stamp.iter_mut().for_each(|s| *s = 0);
            self.generation = 1;
        }
        for (j, &slot) in slots.iter().enumerate() {
            if slot >= self.stamp.len() {
                return Err(EnvError::SlotOutOfRange {
                    env: env.into(),
                    slot,
                    slots: self.stamp.len(),
                });
            }
            let (reset, done) = state(slot);
            if !reset {
                return Err(EnvError::NotReset {
                    env: env.into(),
                    slot,
                });
            }
            if done {
                return Err(EnvError::EpisodeOver {
                    env: env.into(),
                    slot,
                });
            }
            if self.stamp[slot] == self.generation {
                return Err(EnvError::DuplicateSlot {
                    env: env.into(),
                    slot,
                });
            }
            self.stamp[slot] = self.generation;
            let a = &actions[j * act_dim..(j + 1) * act_dim];
            if let Some(k) = a.iter().position(|v| !v.is_finite()) {
                return Err(EnvError::BadAction {
                    env: action_env(slot),
                    slot,
                    reason: format!("component {k} is {}, not a finite number", a[k]),
                });
            }
        }
        Ok(())
    }
}

/// The suites that need no external files or processes, with their default configs (what
/// `flowgate suite list` shows): the built-in suite and the MuJoCo locomotion suites.
pub fn embedded_suites() -> Vec<Box<dyn Suite>> {
    let mut all: Vec<Box<dyn Suite>> = vec![Box::new(BuiltinSuite::default())];
    // The models are embedded and SHA-pinned at build time and compiled by the tests, so a
    // failure here is a broken build, not an input error.
    for s in mujoco::MujocoSuite::all().expect("the embedded MuJoCo models compile") {
        all.push(Box::new(s));
    }
    all
}

/// Deterministic 64-bit mixing of an episode identity into a generator seed (SplitMix64
/// finalizer over the fields), so that initial states depend on nothing else.
pub fn episode_seed(suite: &str, episode: EpisodeId, stream: u64) -> u64 {
    let mut h = 0x9E37_79B9_7F4A_7C15u64 ^ stream;
    for b in suite.bytes() {
        h = splitmix(h ^ b as u64);
    }
    h = splitmix(h ^ episode.task as u64);
    h = splitmix(h ^ episode.index);
    splitmix(h ^ episode.seed)
}

fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn episode_seed_separates_every_field() {
        let base = EpisodeId {
            task: 1,
            index: 2,
            seed: 3,
        };
        let s = episode_seed("builtin", base, 0);
        assert_eq!(s, episode_seed("builtin", base, 0));
        assert_ne!(s, episode_seed("builtin", EpisodeId { task: 2, ..base }, 0));
        assert_ne!(
            s,
            episode_seed("builtin", EpisodeId { index: 3, ..base }, 0)
        );
        assert_ne!(s, episode_seed("builtin", EpisodeId { seed: 4, ..base }, 0));
        assert_ne!(s, episode_seed("other", base, 0));
        assert_ne!(s, episode_seed("builtin", base, 1));
    }
}
