//! `flowgate teacher train|rollout`: offline data the D4RL way, without D4RL (docs/datasets.md).
//!
//! The D4RL, Minari and robomimic datasets live on hosts this project cannot assume, so a
//! "medium"-style dataset is made here: a Gaussian MLP policy trained by plain continuous-action
//! PPO (CleanRL's `ppo_continuous_action.py` recipe, [`train`]) on the in-process environment,
//! stopped once its return reaches a moderate target ([`default_target`]: about a third of an
//! expert's, as D4RL's "medium" policies), then rolled out ([`rollout`]) into a
//! [`crate::dataset::Dataset`] that `flowgate pretrain --dataset` behaviour-clones from.
//!
//! A teacher directory holds `teacher.safetensors` (the actor-critic and the frozen observation
//! normaliser) and `teacher.json` (configuration, the return curve, whether the target was
//! reached). Training is deterministic for a seed; a killed training starts over.

mod episodes;
pub mod gaussian;
mod ppo_loop;

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};
use tch::Tensor;

pub use episodes::{rollout, run_episodes, RolloutOutcome};
pub use gaussian::{GaussianPolicy, RunningMeanStd};
pub use ppo_loop::{train, TeacherOutcome};

use crate::error::{Result, TrainError};

/// Format tag of teacher files (safetensors metadata `flowgate.format`).
pub const TEACHER_FORMAT: &str = "flowgate.teacher/1";
pub const TEACHER_FILE: &str = "teacher.safetensors";
pub const TEACHER_JSON: &str = "teacher.json";

/// The `[teacher]` section: CleanRL's defaults, except that `envs` slots step together.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TeacherConfig {
    /// Hidden widths of the actor and of the critic (CleanRL: 64, 64).
    pub hidden: Vec<usize>,
    /// Environment slots stepped together.
    pub envs: usize,
    /// Steps per slot per iteration (envs × steps = CleanRL's 2048 by default).
    pub steps: usize,
    /// Passes over each iteration's batch.
    pub epochs: usize,
    /// Minibatches per pass.
    pub minibatches: usize,
    pub lr: f64,
    /// Anneal the learning rate linearly to 0 over `max_steps`.
    pub anneal_lr: bool,
    pub gamma: f64,
    pub gae_lambda: f64,
    pub clip: f64,
    pub ent_coef: f64,
    pub vf_coef: f64,
    pub max_grad_norm: f64,
    /// Clip the value loss around the old value by `clip` (CleanRL's `clip_vloss`).
    pub clip_vloss: bool,
    /// Normalised observations and rewards are clipped to ± these (gymnasium's wrappers).
    pub clip_obs: f64,
    pub clip_reward: f64,
    /// Environment steps at most; training stops earlier once the target is reached.
    pub max_steps: u64,
    /// Return to stop at; 0 = the suite's documented default ([`default_target`]).
    pub target_return: f64,
    /// Episodes of the evaluation that confirms the target (stochastic actions, fixed
    /// identities).
    pub eval_episodes: usize,
    /// Episodes `flowgate teacher rollout` records by default.
    pub rollout_episodes: usize,
    /// Seed of the recorded episodes' identities (kept apart from scan seeds).
    pub rollout_seed: u64,
}

impl Default for TeacherConfig {
    fn default() -> Self {
        TeacherConfig {
            hidden: vec![64, 64],
            envs: 8,
            steps: 256,
            epochs: 10,
            minibatches: 32,
            lr: 3e-4,
            anneal_lr: true,
            gamma: 0.99,
            gae_lambda: 0.95,
            clip: 0.2,
            ent_coef: 0.0,
            vf_coef: 0.5,
            max_grad_norm: 0.5,
            clip_vloss: true,
            clip_obs: 10.0,
            clip_reward: 10.0,
            max_steps: 1_000_000,
            target_return: 0.0,
            eval_episodes: 10,
            rollout_episodes: 100,
            rollout_seed: 8_000_001,
        }
    }
}

impl TeacherConfig {
    /// Range checks; errors name the dotted key.
    pub fn validate(&self) -> Result<()> {
        let err = |k: &str, r: String| Err(TrainError::config(format!("teacher.{k}"), r));
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            return err(
                "hidden",
                format!("{:?}: needs positive widths", self.hidden),
            );
        }
        for (k, v) in [
            ("envs", self.envs),
            ("steps", self.steps),
            ("epochs", self.epochs),
            ("minibatches", self.minibatches),
            ("eval_episodes", self.eval_episodes),
            ("rollout_episodes", self.rollout_episodes),
        ] {
            if v == 0 {
                return err(k, "must be at least 1".into());
            }
        }
        if self.minibatches > self.envs * self.steps {
            return err(
                "minibatches",
                format!(
                    "{} minibatches of a {}-row batch",
                    self.minibatches,
                    self.envs * self.steps
                ),
            );
        }
        for (k, v) in [("gamma", self.gamma), ("gae_lambda", self.gae_lambda)] {
            if !(0.0..=1.0).contains(&v) {
                return err(k, format!("must be in [0, 1], got {v}"));
            }
        }
        if !(self.clip > 0.0 && self.clip < 1.0) {
            return err("clip", format!("must be in (0, 1), got {}", self.clip));
        }
        for (k, v) in [
            ("lr", self.lr),
            ("max_grad_norm", self.max_grad_norm),
            ("clip_obs", self.clip_obs),
            ("clip_reward", self.clip_reward),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return err(k, format!("must be a positive finite number, got {v}"));
            }
        }
        for (k, v) in [("ent_coef", self.ent_coef), ("vf_coef", self.vf_coef)] {
            if !(v.is_finite() && v >= 0.0) {
                return err(k, format!("must be ≥ 0, got {v}"));
            }
        }
        if self.max_steps < (self.envs * self.steps) as u64 {
            return err(
                "max_steps",
                format!(
                    "{} is less than one iteration ({} steps)",
                    self.max_steps,
                    self.envs * self.steps
                ),
            );
        }
        if !self.target_return.is_finite() {
            return err("target_return", "must be finite".into());
        }
        Ok(())
    }
}

/// The documented stopping return per locomotion env (docs/datasets.md): about a third of the
/// expert reference return D4RL normalises by (Hopper 3234, Walker2d 4592, Ant 3880 — D4RL's
/// "medium" level), and for HalfCheetah and Humanoid what CleanRL's PPO reaches within its
/// 1M-step budget (an expert's would take far longer): HalfCheetah 1500 (an eighth of 12135),
/// Humanoid 700.
pub fn default_target(suite: &str) -> Option<f64> {
    Some(match suite.strip_prefix(envs::mujoco::PREFIX)? {
        "Hopper-v5" => 1100.0,
        "Walker2d-v5" => 1500.0,
        "HalfCheetah-v5" => 1500.0,
        "Ant-v5" => 1300.0,
        "Humanoid-v5" => 700.0,
        _ => return None,
    })
}

/// The target a configuration trains to, and where it came from.
pub fn target_of(cfg: &TeacherConfig, suite: &str) -> Result<(f64, String)> {
    if cfg.target_return != 0.0 {
        return Ok((cfg.target_return, "teacher.target_return".into()));
    }
    default_target(suite)
        .map(|t| (t, format!("the documented default for {suite}")))
        .ok_or_else(|| {
            TrainError::config(
                "teacher.target_return",
                format!("{suite} has no documented target return; set one"),
            )
        })
}

/// A trained teacher: the actor-critic and its frozen observation normaliser.
pub struct Teacher {
    pub net: GaussianPolicy,
    pub obs_rms: RunningMeanStd,
    pub clip_obs: f64,
    pub suite: String,
}

impl Teacher {
    /// Normalised observations `[n, obs]` of raw ones (the normaliser is not updated).
    pub fn normalize(&self, raw: &[f32]) -> Tensor {
        let n = raw.len() / self.net.obs_dim;
        Tensor::from_slice(&self.obs_rms.normalize(raw, self.clip_obs))
            .view([n as i64, self.net.obs_dim as i64])
    }

    /// Writes `teacher.safetensors` into `dir` atomically.
    pub fn save(&self, dir: &Path, hidden: &[usize]) -> Result<()> {
        let mut named: Vec<(String, Tensor)> = policy::weights::named_variables(&self.net.vs);
        named.push((
            "obs_rms.mean".into(),
            Tensor::from_slice(&self.obs_rms.mean),
        ));
        named.push(("obs_rms.var".into(), Tensor::from_slice(&self.obs_rms.var)));
        named.push((
            "obs_rms.count".into(),
            Tensor::from_slice(&[self.obs_rms.count]),
        ));
        let meta = BTreeMap::from([
            ("flowgate.format".to_string(), TEACHER_FORMAT.to_string()),
            ("suite".to_string(), self.suite.clone()),
            ("obs_dim".to_string(), self.net.obs_dim.to_string()),
            ("act_dim".to_string(), self.net.act_dim.to_string()),
            (
                "hidden".to_string(),
                serde_json::to_string(hidden).expect("serializes"),
            ),
            ("clip_obs".to_string(), self.clip_obs.to_string()),
        ]);
        let bytes = policy::weights::serialize(&named, &meta)?;
        std::fs::create_dir_all(dir).map_err(TrainError::io(dir))?;
        ckpt::atomic_write(&dir.join(TEACHER_FILE), &bytes)?;
        Ok(())
    }

    /// Reads a teacher directory's `teacher.safetensors`.
    pub fn load(dir: &Path) -> Result<Teacher> {
        let path = dir.join(TEACHER_FILE);
        let bytes = std::fs::read(&path).map_err(TrainError::io(&path))?;
        let label = path.display().to_string();
        let (named, meta) = policy::weights::deserialize(&bytes, &label)?;
        let bad = |reason: String| TrainError::File {
            path: path.clone(),
            reason,
        };
        if meta.get("flowgate.format").map(String::as_str) != Some(TEACHER_FORMAT) {
            return Err(bad(format!(
                "metadata flowgate.format is {:?}, expected {TEACHER_FORMAT:?}",
                meta.get("flowgate.format")
            )));
        }
        let field = |k: &str| {
            meta.get(k)
                .cloned()
                .ok_or_else(|| bad(format!("metadata {k} is missing")))
        };
        let num = |k: &str| -> Result<usize> {
            field(k)?
                .parse()
                .map_err(|e| bad(format!("metadata {k}: {e}")))
        };
        let hidden: Vec<usize> = serde_json::from_str(&field("hidden")?)
            .map_err(|e| bad(format!("metadata hidden: {e}")))?;
        let clip_obs: f64 = field("clip_obs")?
            .parse()
            .map_err(|e| bad(format!("metadata clip_obs: {e}")))?;
        let net = GaussianPolicy::new(num("obs_dim")?, num("act_dim")?, &hidden, 0);
        policy::weights::load_into(&net.vs, &named, &label, &["actor", "critic"])?;
        let get = |n: &str| -> Result<Vec<f64>> {
            let t = named
                .iter()
                .find(|(k, _)| k == n)
                .map(|(_, t)| t)
                .ok_or_else(|| bad(format!("tensor {n} is missing")))?;
            Vec::<f64>::try_from(t).map_err(|e| bad(format!("tensor {n}: {e}")))
        };
        let obs_rms = RunningMeanStd {
            mean: get("obs_rms.mean")?,
            var: get("obs_rms.var")?,
            count: get("obs_rms.count")?.first().copied().unwrap_or(0.0),
        };
        if obs_rms.mean.len() != net.obs_dim || obs_rms.var.len() != net.obs_dim {
            return Err(bad("obs_rms has the wrong length".into()));
        }
        Ok(Teacher {
            net,
            obs_rms,
            clip_obs,
            suite: field("suite")?,
        })
    }
}
