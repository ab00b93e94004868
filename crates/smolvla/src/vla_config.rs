//! `VlaPolicy`'s settings (the model's own are LeRobot's [`SmolVlaConfig`]) and its
//! optimizer groups.

use policy::{LogProbMode, NoiseHeadConfig};
use serde::{Deserialize, Serialize};

use crate::config::SmolVlaConfig;
use crate::error::{Result, SmolVlaError};

/// What the PPO critic reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ValueInput {
    /// The expert's 720-wide output at the last denoising step averaged over the chunk (the
    /// paper's appendix, "Two critics": 434,944 parameters at widths 512, 128).
    Features,
    /// The pooled VLM prefix (960 wide).
    Prefix,
}

/// The policy's own settings (the model's are LeRobot's [`SmolVlaConfig`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VlaPolicyConfig {
    /// Controlled action dims d ≤ max_action_dim (the log-density's and BC loss's slice).
    pub act_dim: usize,
    /// Executed steps H ≤ chunk_size (the log-density's slice).
    pub exec_steps: usize,
    /// LoRA rank on q/k/v/o of the kept text layers (0: none, LeRobot's surface).
    pub lora_rank: usize,
    pub lora_alpha: f64,
    pub value_input: ValueInput,
    pub value_hidden: Vec<usize>,
    pub noise: NoiseHeadConfig,
    pub logprob: LogProbMode,
    /// Rows per sampler block (the numeric geometry of rollouts and scans).
    pub block_rows: usize,
}

impl Default for VlaPolicyConfig {
    fn default() -> Self {
        VlaPolicyConfig {
            act_dim: 7,
            exec_steps: 50,
            lora_rank: 8,
            lora_alpha: 8.0,
            value_input: ValueInput::Features,
            value_hidden: vec![512, 128],
            noise: NoiseHeadConfig::default(),
            logprob: LogProbMode::Joint,
            block_rows: 16,
        }
    }
}

/// Which optimizer group a trainable tensor belongs to (the paper's groups: action expert with
/// its flow head, LoRA, value head; and arm R's noise head).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TrainGroup {
    /// Expert layers and norm, state/action projections and the time MLP.
    Expert,
    /// The adapters on the text layers.
    Lora,
    /// VLM tensors LeRobot trains when `train_expert_only` / `freeze_vision_encoder` are off.
    Vlm,
    Value,
    Noise,
}

impl VlaPolicyConfig {
    /// Checks the settings against the model's geometry; every error names the field.
    pub fn validate(&self, m: &SmolVlaConfig) -> Result<()> {
        let bad = |field: &'static str, value: String, reason: &str| SmolVlaError::Config {
            field,
            value,
            reason: reason.into(),
        };
        if self.act_dim == 0 || self.act_dim > m.max_action_dim {
            return Err(bad(
                "act_dim",
                self.act_dim.to_string(),
                "must be in 1..=max_action_dim",
            ));
        }
        if self.exec_steps == 0 || self.exec_steps > m.chunk_size {
            return Err(bad(
                "exec_steps",
                self.exec_steps.to_string(),
                "must be in 1..=chunk_size",
            ));
        }
        if m.num_steps < 2 {
            return Err(bad(
                "num_steps",
                m.num_steps.to_string(),
                "must be at least 2",
            ));
        }
        if self.block_rows == 0 {
            return Err(bad("block_rows", "0".into(), "must be positive"));
        }
        if self.value_hidden.is_empty() || self.value_hidden.contains(&0) {
            return Err(bad(
                "value_hidden",
                format!("{:?}", self.value_hidden),
                "needs positive widths",
            ));
        }
        Ok(())
    }
}

/// The group of a trainable variable, by name.
pub fn group_of(name: &str) -> TrainGroup {
    if name.starts_with("value.") {
        TrainGroup::Value
    } else if name.starts_with("noise.") {
        TrainGroup::Noise
    } else if name.contains(".lora_") {
        TrainGroup::Lora
    } else if name.starts_with(crate::spec::EXPERT) || !name.starts_with("model.vlm_with_expert") {
        TrainGroup::Expert
    } else {
        TrainGroup::Vlm
    }
}
