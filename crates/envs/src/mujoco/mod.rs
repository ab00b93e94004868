//! Gymnasium's MuJoCo locomotion envs stepped in process: `mujoco:Hopper-v5`,
//! `mujoco:Walker2d-v5`, `mujoco:HalfCheetah-v5`, `mujoco:Ant-v5`, `mujoco:Humanoid-v5`.
//!
//! Each suite has one task, the gymnasium env of its name, with that env's observations,
//! reward terms, terminations and time limit (1000 steps) — [`task`] writes them out. The
//! simulation is MuJoCo 3.17.0's C library (the `mujoco==3.17.0` wheel's `libmujoco.so`,
//! through `mujoco-rs`) on gymnasium 1.4.0's own model files, embedded at build time, so the
//! same state and control give the same next state as gymnasium's Python env to the last bit
//! (`tests/mujoco_parity.rs` checks it against gymnasium itself).
//!
//! Actions: the policy's [-1, 1] (clipped first) is mapped affinely onto the actuators'
//! `ctrlrange` (the identity for every model but Humanoid's ±0.4); the control cost is of the
//! mapped action, as gymnasium's is of the action it is given. Rewards are dense, in f64.
//!
//! Episode identity: a reset is `mj_resetData`, then `qpos0 + U(-s, s)` and `qvel0 + U(-s, s)`
//! (or `s · N(0, 1)` for the velocities of HalfCheetah and Ant), drawn from a ChaCha8 generator
//! seeded by [`episode_seed`] of (suite, task, index, seed) — the same distributions as
//! gymnasium's `reset_model`, from our generator instead of numpy's — then `mj_forward`. An
//! episode is therefore a pure function of its identity and the actions.
//!
//! Ends: a fall (the env's own `terminated`) ends the episode as `truncated + env_terminal`
//! (a terminal state, no bootstrap); the horizon as `truncated`. There is no success: success
//! rates are 0, score these suites by return.

pub mod task;

use std::collections::BTreeSet;
use std::sync::{Arc, Mutex, Once};

use mujoco_rs::prelude::{set_log_handler, MjData, MjLogMessage, MjModel, MjtLogLevel};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::{
    episode_seed, EnvError, EpisodeId, StepCheck, StepOut, Suite, SuiteSpec, TaskSpec, VecEnv,
};
pub use task::{Locomotion, RewardTerms};
use task::{Progress, Readout, TaskDef, VelNoise};

/// gymnasium's `TimeLimit` for every locomotion env.
pub const DEFAULT_HORIZON: usize = 1000;
/// The prefix of these suites' names (`mujoco:<gymnasium id>`).
pub const PREFIX: &str = "mujoco:";

/// Settings of the locomotion suites (`[suite.mujoco]` in a run configuration).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MujocoConfig {
    /// Env steps before a time-limit truncation; 0 = gymnasium's 1000.
    pub horizon: usize,
}

/// MuJoCo's default handler prints warnings and appends them to `MUJOCO_LOG.TXT` in the
/// current directory; ours prints each distinct warning or error once to stderr and writes no file. Installed before the
/// first model is loaded, which is the first use of MuJoCo in the process.
fn route_mujoco_log() {
    static ONCE: Once = Once::new();
    // SAFETY: every use of MuJoCo in this crate starts with `Model::load`, which calls this
    // first, and `Once` holds any other caller until the handler is in place.
    ONCE.call_once(|| unsafe { set_log_handler(log_once) });
}

fn log_once(m: &MjLogMessage) {
    // Debug and info messages (compile timings) are not for the user, and neither is the
    // deprecation notice of the pinned humanoid.xml (gymnasium's own, on every load).
    if (m.level() as i32) < MjtLogLevel::mjLOG_WARNING as i32
        || m.subject()
            .starts_with("compiler attribute 'settotalmass' is deprecated")
    {
        return;
    }
    static SEEN: Mutex<BTreeSet<String>> = Mutex::new(BTreeSet::new());
    let text = match m.body() {
        Some(b) if !b.is_empty() => format!("MuJoCo: {}: {b}", m.subject()),
        _ => format!("MuJoCo: {}", m.subject()),
    };
    if SEEN.lock().map_or(true, |mut s| s.insert(text.clone())) {
        eprintln!("{text}");
    }
}

/// A compiled model and everything derived from it once, shared by a suite and its envs.
struct Model {
    task: Locomotion,
    def: TaskDef,
    suite: String,
    model: Arc<MjModel>,
    init_qpos: Vec<f64>,
    init_qvel: Vec<f64>,
    /// Per actuator: `ctrlrange` low and high; `identity` when every range is [-1, 1].
    ctrl_low: Vec<f64>,
    ctrl_high: Vec<f64>,
    identity: bool,
    body_mass: Vec<f64>,
    total_mass: f64,
    dt: f64,
    obs_dim: usize,
}

impl Model {
    fn load(task: Locomotion) -> Result<Model, EnvError> {
        route_mujoco_log();
        let def = task.def();
        let suite = format!("{PREFIX}{}", def.id);
        let model = MjModel::from_xml_string(task.xml()).map_err(|e| EnvError::Other {
            env: suite.clone(),
            message: format!("MuJoCo could not load {}: {e}", def.xml_file),
        })?;
        let data = MjData::new(&model);
        let (init_qpos, init_qvel) = (data.qpos().to_vec(), data.qvel().to_vec());
        drop(data);
        let range = model.actuator_ctrlrange();
        let ctrl_low: Vec<f64> = range.iter().map(|r| r[0]).collect();
        let ctrl_high: Vec<f64> = range.iter().map(|r| r[1]).collect();
        let identity = range.iter().all(|r| r[0] == -1.0 && r[1] == 1.0);
        let body_mass = model.body_mass().to_vec();
        let total_mass = task::np_sum(&body_mass);
        let ffi = model.ffi();
        let (nq, nv, nbody) = (ffi.nq as usize, ffi.nv as usize, ffi.nbody as usize);
        let dt = ffi.opt.timestep * def.frame_skip as f64;
        let obs_dim = def.obs_dim(task, nq, nv, nbody);
        Ok(Model {
            task,
            def,
            suite,
            model: Arc::new(model),
            init_qpos,
            init_qvel,
            ctrl_low,
            ctrl_high,
            identity,
            body_mass,
            total_mass,
            dt,
            obs_dim,
        })
    }

    fn act_dim(&self) -> usize {
        self.ctrl_low.len()
    }
}

/// One locomotion env as a suite (`mujoco:<id>`, one task).
pub struct MujocoSuite {
    model: Arc<Model>,
    spec: SuiteSpec,
}

impl std::fmt::Debug for MujocoSuite {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MujocoSuite")
            .field("spec", &self.spec)
            .finish()
    }
}

impl MujocoSuite {
    /// Compiles the task's model (a few milliseconds; Humanoid's is the largest).
    pub fn new(task: Locomotion, cfg: &MujocoConfig) -> Result<Self, EnvError> {
        let model = Model::load(task)?;
        let horizon = if cfg.horizon == 0 {
            DEFAULT_HORIZON
        } else {
            cfg.horizon
        };
        if horizon > u32::MAX as usize {
            return Err(EnvError::BadConfig {
                env: model.suite.clone(),
                field: "horizon",
                value: horizon.to_string(),
                reason: "must be below 2^32",
            });
        }
        let spec = SuiteSpec {
            name: model.suite.clone(),
            obs_dim: model.obs_dim,
            act_dim: model.act_dim(),
            horizon,
            success_hold: 1,
            tasks: vec![TaskSpec {
                name: model.def.id.into(),
                instruction: model.def.instruction.into(),
            }],
            cameras: Vec::new(),
        };
        Ok(MujocoSuite {
            model: Arc::new(model),
            spec,
        })
    }

    /// The suite a name such as `mujoco:Hopper-v5` names; `None` for any other name.
    pub fn by_name(name: &str, cfg: &MujocoConfig) -> Option<Result<Self, EnvError>> {
        let task = Locomotion::from_id(name.strip_prefix(PREFIX)?)?;
        Some(MujocoSuite::new(task, cfg))
    }

    /// Every locomotion suite with default settings.
    pub fn all() -> Result<Vec<MujocoSuite>, EnvError> {
        Locomotion::ALL
            .into_iter()
            .map(|t| MujocoSuite::new(t, &MujocoConfig::default()))
            .collect()
    }

    pub fn task(&self) -> Locomotion {
        self.model.task
    }

    /// Like [`Suite::make`], with the concrete type (f64 observations, reward terms, state).
    pub fn make_env(&self, slot_tasks: &[usize]) -> Result<MujocoEnv, EnvError> {
        if let Some(&t) = slot_tasks.iter().find(|&&t| t != 0) {
            return Err(EnvError::NoSuchTask {
                env: self.spec.name.clone(),
                task: t,
                tasks: 1,
            });
        }
        let slots = slot_tasks
            .iter()
            .map(|_| Slot::new(&self.model))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(MujocoEnv {
            check: StepCheck::new(slots.len(), self.spec.act_dim),
            spec: self.spec.clone(),
            model: Arc::clone(&self.model),
            slots,
            buf: Vec::new(),
        })
    }
}

impl Suite for MujocoSuite {
    fn spec(&self) -> &SuiteSpec {
        &self.spec
    }

    fn make(&self, slot_tasks: &[usize]) -> Result<Box<dyn VecEnv>, EnvError> {
        Ok(Box::new(self.make_env(slot_tasks)?))
    }
}

/// One simulation and its episode bookkeeping.
struct Slot {
    data: MjData<Arc<MjModel>>,
    obs: Vec<f64>,
    /// The control of the last step (the mapped action).
    ctrl: Vec<f64>,
    terms: RewardTerms,
    reset: bool,
    done: bool,
    steps: usize,
}

impl Slot {
    fn new(m: &Model) -> Result<Slot, EnvError> {
        let data = MjData::try_new(Arc::clone(&m.model)).map_err(|e| EnvError::Other {
            env: m.suite.clone(),
            message: format!("MuJoCo could not allocate its data: {e}"),
        })?;
        Ok(Slot {
            data,
            obs: vec![0.0; m.obs_dim],
            ctrl: vec![0.0; m.act_dim()],
            terms: RewardTerms::default(),
            reset: false,
            done: false,
            steps: 0,
        })
    }

    fn readout(&self) -> Readout<'_> {
        let d = &self.data;
        Readout {
            qpos: d.qpos(),
            qvel: d.qvel(),
            ctrl: d.ctrl(),
            cfrc_ext: d.cfrc_ext().as_flattened(),
            cinert: d.cinert().as_flattened(),
            cvel: d.cvel().as_flattened(),
            qfrc_actuator: d.qfrc_actuator(),
        }
    }

    fn refresh_obs(&mut self, m: &Model) {
        let mut obs = std::mem::take(&mut self.obs);
        m.def.observe(m.task, &self.readout(), &mut obs);
        self.obs = obs;
    }

    /// The x coordinate forward progress is measured on (`Progress`).
    fn progress_x(&self, m: &Model) -> f64 {
        match m.def.progress {
            Progress::RootX => self.data.qpos()[0],
            Progress::BodyXy(b) => self.data.xpos()[b][0],
            Progress::MassCenterXy => {
                let num: f64 = m
                    .body_mass
                    .iter()
                    .zip(self.data.xipos())
                    .map(|(w, p)| w * p[0])
                    .sum();
                num / m.total_mass
            }
        }
    }

    /// gymnasium's `reset`: `mj_resetData`, the perturbed `qpos0`/`qvel0`, `mj_forward`.
    fn reset(&mut self, m: &Model, suite: &str, episode: EpisodeId) {
        let mut rng = ChaCha8Rng::seed_from_u64(episode_seed(suite, episode, 0));
        let s = m.def.reset_noise_scale;
        self.data.reset();
        for (q, q0) in self.data.qpos_mut().iter_mut().zip(&m.init_qpos) {
            *q = q0 + rng.random_range(-s..s);
        }
        for (v, v0) in self.data.qvel_mut().iter_mut().zip(&m.init_qvel) {
            *v = v0
                + match m.def.vel_noise {
                    VelNoise::Uniform => rng.random_range(-s..s),
                    VelNoise::Normal => s * rng.sample::<f64, _>(StandardNormal),
                };
        }
        self.data.forward();
        self.refresh_obs(m);
        self.ctrl.iter_mut().for_each(|c| *c = 0.0);
        self.terms = RewardTerms::default();
        self.reset = true;
        self.done = false;
        self.steps = 0;
    }

    /// One env step with control `self.ctrl` (already mapped); returns whether the env
    /// terminated (an unhealthy state).
    fn step(&mut self, m: &Model, buf: &mut Vec<f64>) -> bool {
        let before = self.progress_x(m);
        self.data.ctrl_mut().copy_from_slice(&self.ctrl);
        for _ in 0..m.def.frame_skip {
            self.data.step();
        }
        // gymnasium calls it after every step: cfrc_ext (Ant, Humanoid) needs it.
        self.data.rne_post_constraint();
        let x_velocity = (self.progress_x(m) - before) / m.dt;
        self.refresh_obs(m);
        let r = self.readout();
        let healthy = m.def.is_healthy(m.task, r.qpos, r.qvel);
        self.terms = m
            .def
            .reward(m.task, x_velocity, healthy, &self.ctrl, &r, buf);
        self.steps += 1;
        !healthy && m.task != Locomotion::HalfCheetah
    }
}

/// A vectorized locomotion env: every slot runs the suite's one task.
pub struct MujocoEnv {
    spec: SuiteSpec,
    model: Arc<Model>,
    slots: Vec<Slot>,
    check: StepCheck,
    buf: Vec<f64>,
}

impl MujocoEnv {
    fn slot(&self, slot: usize) -> Result<&Slot, EnvError> {
        self.slots
            .get(slot)
            .ok_or_else(|| EnvError::SlotOutOfRange {
                env: self.spec.name.clone(),
                slot,
                slots: self.slots.len(),
            })
    }

    /// The observation of `slot` in f64, as gymnasium returns it.
    pub fn observe_f64(&self, slot: usize) -> Result<&[f64], EnvError> {
        Ok(&self.slot(slot)?.obs)
    }

    /// The reward terms of `slot`'s last step (zeros right after a reset).
    pub fn terms(&self, slot: usize) -> Result<RewardTerms, EnvError> {
        Ok(self.slot(slot)?.terms)
    }

    /// `qpos` and `qvel` of `slot` (after a reset: the episode's initial state).
    pub fn state(&self, slot: usize) -> Result<(&[f64], &[f64]), EnvError> {
        let s = self.slot(slot)?;
        Ok((s.data.qpos(), s.data.qvel()))
    }

    /// The control `slot`'s last step applied (the action mapped onto `ctrlrange`).
    pub fn ctrl(&self, slot: usize) -> Result<&[f64], EnvError> {
        Ok(&self.slot(slot)?.ctrl)
    }
}

impl VecEnv for MujocoEnv {
    fn spec(&self) -> &SuiteSpec {
        &self.spec
    }

    fn num_slots(&self) -> usize {
        self.slots.len()
    }

    fn slot_task(&self, _slot: usize) -> usize {
        0
    }

    fn reset(&mut self, slot: usize, episode: EpisodeId) -> Result<(), EnvError> {
        self.slot(slot)?;
        if episode.task != 0 {
            return Err(EnvError::WrongTask {
                env: self.spec.name.clone(),
                slot,
                bound: 0,
                asked: episode.task,
            });
        }
        let m = Arc::clone(&self.model);
        self.slots[slot].reset(&m, &self.spec.name, episode);
        Ok(())
    }

    fn observe(&self, slot: usize, out: &mut [f32]) -> Result<(), EnvError> {
        let obs = &self.slot(slot)?.obs;
        if out.len() != obs.len() {
            return Err(EnvError::Shape {
                env: self.spec.name.clone(),
                what: "observation buffer",
                got: out.len(),
                expected: obs.len(),
            });
        }
        for (o, &v) in out.iter_mut().zip(obs) {
            *o = v as f32;
        }
        Ok(())
    }

    fn step(
        &mut self,
        slots: &[usize],
        actions: &[f32],
        out: &mut [StepOut],
    ) -> Result<(), EnvError> {
        let (name, all) = (&self.spec.name, &self.slots);
        self.check.check(
            name,
            slots,
            actions,
            out.len(),
            |s| (all[s].reset, all[s].done),
            |_| name.clone(),
        )?;
        let m = Arc::clone(&self.model);
        let d = self.spec.act_dim;
        for (j, &slot) in slots.iter().enumerate() {
            let s = &mut self.slots[slot];
            for (i, &a) in actions[j * d..(j + 1) * d].iter().enumerate() {
                let a = (a as f64).clamp(-1.0, 1.0);
                s.ctrl[i] = if m.identity {
                    a
                } else {
                    m.ctrl_low[i] + (a + 1.0) * 0.5 * (m.ctrl_high[i] - m.ctrl_low[i])
                };
            }
            let fell = s.step(&m, &mut self.buf);
            let timeout = s.steps >= self.spec.horizon;
            s.done = fell || timeout;
            out[j] = StepOut {
                reward: s.terms.total(),
                terminated: false,
                truncated: s.done,
                failed: false,
                env_terminal: fell,
            };
        }
        Ok(())
    }

    fn expert(&mut self, _slots: &[usize], _out: &mut [f32]) -> Result<(), EnvError> {
        Err(EnvError::NoExpert {
            env: self.spec.name.clone(),
        })
    }
}
