//! Policy geometry and sizes. Every field has the default used for the built-in suite.

use serde::{Deserialize, Serialize};

use crate::error::{PolicyError, Result};

/// Which denoising steps enter the log-density of an action (paper §3.1; docs/training.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LogProbMode {
    /// Every one of the K steps is stochastic and the log-density is their sum (the paper's reading).
    Joint,
    /// One step index per rollout step is stochastic and the others deterministic; the
    /// log-density is that step's alone (the reference implementation's default).
    Single,
}

/// The ReinFlow-style learned noise head (arm R).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NoiseHeadConfig {
    /// Width of the two tanh layers.
    pub hidden: usize,
    /// Size of the learned denoising-step embedding.
    pub step_embed: usize,
    /// Lower bound of σ (the log-variance is tanh-squashed between the two bounds).
    pub sigma_min: f64,
    /// Upper bound of σ.
    pub sigma_max: f64,
}

impl Default for NoiseHeadConfig {
    fn default() -> Self {
        NoiseHeadConfig {
            hidden: 64,
            step_embed: 16,
            sigma_min: 0.10,
            sigma_max: 0.24,
        }
    }
}

/// Which flow the velocity field is (the policy classes of ReinFlow's re-run).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FlowKind {
    /// Rectified flow (ReinFlow's ReFlow): `v(x_t, t, o)`, trained by flow matching.
    #[default]
    Reflow,
    /// A shortcut model (Frans et al. 2024, ReinFlow's ShortCut): `v(x_t, t, d, o)` conditioned
    /// on the step size `d`, trained by flow matching at `d = 0` plus self-consistency at
    /// dyadic `d` (see [`crate::shortcut`]).
    Shortcut,
}

/// Settings of the ShortCut flow (`flow = "shortcut"`; ReinFlow's `pre_shortcut_mlp`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ShortcutConfig {
    /// Fraction of each batch trained for self-consistency (ReinFlow: 0.25); the rest is
    /// flow matching at `d = 0`.
    pub self_consistency_k: f64,
    /// Dyadic step sizes trained for self-consistency: `d = 1, 1/2, …, 1/2^(levels−1)`
    /// (5: down to 1/16, the finest power of two within ReinFlow's 20 pretraining steps).
    pub levels: usize,
    /// Width of the joint (t, d) embedding (ReinFlow's `td_emb_dim`: 16).
    pub td_dim: usize,
}

impl Default for ShortcutConfig {
    fn default() -> Self {
        ShortcutConfig {
            self_consistency_k: 0.25,
            levels: 5,
            td_dim: 16,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PolicyConfig {
    /// Observation length (taken from the suite).
    pub obs_dim: usize,
    /// Controlled action dimensions `d` (taken from the suite).
    pub act_dim: usize,
    /// Chunk length C (steps predicted per sample).
    pub chunk: usize,
    /// Padded action width D ≥ d (the paper pads 7 controlled dims to 32).
    pub pad_dim: usize,
    /// Executed steps H ≤ C; only the H×d slice enters the log-density.
    pub exec_steps: usize,
    /// Denoising steps K.
    pub denoise_steps: usize,
    /// Width of the velocity trunk; also the controller feature size.
    pub hidden: usize,
    /// Hidden layers of the velocity trunk.
    pub depth: usize,
    /// Width of the pooled observation/instruction embedding (the prefix).
    pub prefix_dim: usize,
    /// Hash buckets of the frozen instruction encoder.
    pub instr_vocab: usize,
    /// Width of the instruction embedding.
    pub instr_dim: usize,
    /// Sinusoidal frequencies of the time embedding.
    pub time_freqs: usize,
    /// Hidden widths of the value head (paper: 512, 128).
    pub value_hidden: Vec<usize>,
    pub noise: NoiseHeadConfig,
    /// Which steps the log-density covers.
    pub logprob: LogProbMode,
    /// `reflow` (default) or `shortcut`.
    pub flow: FlowKind,
    /// Settings of the ShortCut flow.
    pub shortcut: ShortcutConfig,
    /// Rows per sampler block (rollouts and scans): the fixed numeric geometry that makes a row's
    /// numbers independent of the other rows, so scans do not depend on the number of
    /// environments or threads (libtorch's results can depend on the batch shape). The update
    /// replays in a geometry of its own (`FlowPolicy::evaluate`).
    pub block_rows: usize,
}

impl Default for PolicyConfig {
    fn default() -> Self {
        PolicyConfig {
            obs_dim: 0,
            act_dim: 0,
            chunk: 8,
            pad_dim: 4,
            exec_steps: 5,
            denoise_steps: 10,
            hidden: 256,
            depth: 3,
            prefix_dim: 128,
            instr_vocab: 1024,
            instr_dim: 32,
            time_freqs: 16,
            value_hidden: vec![512, 128],
            noise: NoiseHeadConfig::default(),
            logprob: LogProbMode::Joint,
            flow: FlowKind::Reflow,
            shortcut: ShortcutConfig::default(),
            block_rows: 16,
        }
    }
}

fn bad(field: &'static str, value: impl ToString, reason: &str) -> PolicyError {
    PolicyError::Config {
        field,
        value: value.to_string(),
        reason: reason.to_string(),
    }
}

impl PolicyConfig {
    /// Checks the geometry; every error names the field.
    pub fn validate(&self) -> Result<()> {
        if self.obs_dim == 0 {
            return Err(bad("obs_dim", self.obs_dim, "must be positive"));
        }
        if self.act_dim == 0 {
            return Err(bad("act_dim", self.act_dim, "must be positive"));
        }
        if self.pad_dim < self.act_dim {
            return Err(bad("pad_dim", self.pad_dim, "must be at least act_dim"));
        }
        if self.chunk == 0 {
            return Err(bad("chunk", self.chunk, "must be positive"));
        }
        if self.exec_steps == 0 || self.exec_steps > self.chunk {
            return Err(bad("exec_steps", self.exec_steps, "must be in 1..=chunk"));
        }
        if self.denoise_steps < 2 {
            return Err(bad(
                "denoise_steps",
                self.denoise_steps,
                "must be at least 2",
            ));
        }
        for (field, v) in [
            ("hidden", self.hidden),
            ("depth", self.depth),
            ("prefix_dim", self.prefix_dim),
            ("instr_vocab", self.instr_vocab),
            ("instr_dim", self.instr_dim),
            ("time_freqs", self.time_freqs),
            ("block_rows", self.block_rows),
            ("noise.hidden", self.noise.hidden),
            ("noise.step_embed", self.noise.step_embed),
        ] {
            if v == 0 {
                return Err(bad(field, v, "must be positive"));
            }
        }
        if self.value_hidden.is_empty() || self.value_hidden.contains(&0) {
            return Err(bad(
                "value_hidden",
                format!("{:?}", self.value_hidden),
                "needs positive widths",
            ));
        }
        let sc = &self.shortcut;
        if !(0.0..=1.0).contains(&sc.self_consistency_k) {
            return Err(bad(
                "shortcut.self_consistency_k",
                sc.self_consistency_k,
                "must be in [0, 1]",
            ));
        }
        if sc.levels == 0 || sc.levels > 16 {
            return Err(bad("shortcut.levels", sc.levels, "must be in 1..=16"));
        }
        if sc.td_dim == 0 {
            return Err(bad("shortcut.td_dim", sc.td_dim, "must be positive"));
        }
        let n = &self.noise;
        if !(n.sigma_min > 0.0 && n.sigma_min < n.sigma_max && n.sigma_max.is_finite()) {
            return Err(bad(
                "noise.sigma_min",
                n.sigma_min,
                "need 0 < sigma_min < sigma_max",
            ));
        }
        Ok(())
    }
}
