//! SmolVLA as the trainer's policy (`policy.kind = "smolvla"`; docs/smolvla.md, "In the
//! trainer"): [`VlaModel`] is `smolvla::VlaPolicy` with its variable store, precision, the
//! instruction tokenizer, the cameras it reads and LeRobot's action statistics. It is made
//! from a preset ([`SmolvlaPreset`]: `tiny` for CPU and CI) or from a LeRobot
//! `save_pretrained` directory (`policy.checkpoint`), and saved in flowgate's model file
//! ([`file`]) with every tensor under LeRobot's names, so a resume reads back the same bits.
//! [`bc`] is its behaviour cloning on the suite's demonstrations with camera frames, [`export`]
//! writes it back as a LeRobot directory with the LoRA adapters merged.

pub mod bc;
pub mod export;
pub mod file;
pub mod memory;
pub mod tokens;

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use envs::SuiteSpec;
use policy::optim::{AdamW, AdamWConfig, Precision};
use serde::{Deserialize, Serialize};
use smolvla::normalize::{NormMode, Normalizer};
use smolvla::{Init, SmolVlaConfig, VlaPolicy, VlaPolicyConfig};
use tch::{nn, Device, Kind, Tensor};

use crate::config::{Config, PpoConfig, SmolvlaPreset};
use crate::error::{Result, TrainError};

/// Where a SmolVLA's architecture and tokenizer come from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase", tag = "from")]
pub enum Origin {
    /// Made from a preset: instructions go through [`tokens::hashed`] (no vocabulary file
    /// exists for a model made here).
    Preset { preset: SmolvlaPreset },
    /// Loaded from a LeRobot directory: its `tokenizer.json` tokenizes the instructions.
    Checkpoint { dir: String },
}

/// SmolVLA with everything the trainer needs around it.
pub struct VlaModel {
    pub vs: nn::VarStore,
    pub policy: VlaPolicy,
    pub precision: Precision,
    pub origin: Origin,
    /// The suite's camera names the policy was made for, in the order it reads them.
    pub cameras: Vec<String>,
    /// LeRobot's action statistics (its chunks live in normalised units); none: the env's.
    pub actions: Option<Normalizer>,
}

fn smolvla_err(key: &str) -> impl Fn(smolvla::SmolVlaError) -> TrainError + '_ {
    move |e| TrainError::config(key, e.to_string())
}

/// The policy's own settings from the run's `[policy]` section.
pub fn policy_config(cfg: &Config, act_dim: usize) -> VlaPolicyConfig {
    let (p, s) = (&cfg.policy, &cfg.policy.smolvla);
    VlaPolicyConfig {
        act_dim,
        exec_steps: p.exec_steps,
        lora_rank: s.lora_rank,
        lora_alpha: s.lora_alpha,
        value_input: s.value_input,
        value_hidden: p.value_hidden.clone(),
        noise: p.noise.clone(),
        logprob: p.logprob,
        block_rows: p.block_rows,
    }
}

/// The architecture of a preset (state width at least the suite's).
pub fn preset_config(preset: SmolvlaPreset, obs_dim: usize) -> SmolVlaConfig {
    let mut m = match preset {
        SmolvlaPreset::Tiny => SmolVlaConfig::tiny(),
        SmolvlaPreset::Default => SmolVlaConfig::default(),
    };
    m.max_state_dim = m.max_state_dim.max(obs_dim);
    m
}

/// A normaliser of the state with the demonstrations' mean and std (LeRobot's MEAN_STD).
pub fn state_normalizer(mean: &[f32], std: &[f32]) -> Normalizer {
    Normalizer {
        eps: 1e-8,
        modes: HashMap::from([("STATE".to_string(), NormMode::MeanStd)]),
        types: HashMap::from([("observation.state".to_string(), "STATE".to_string())]),
        stats: HashMap::from([
            (
                "observation.state.mean".to_string(),
                Tensor::from_slice(mean),
            ),
            ("observation.state.std".to_string(), Tensor::from_slice(std)),
        ]),
    }
}

/// The architecture a run of `cfg` builds on `obs_dim`-wide states — the preset's or the
/// checkpoint's `config.json`, with the run's flags — without building it; `None` where the
/// checkpoint's config does not read (loading it reports why).
pub fn architecture(cfg: &Config, obs_dim: usize) -> Option<SmolVlaConfig> {
    let s = &cfg.policy.smolvla;
    let mut m = if cfg.policy.checkpoint.is_empty() {
        preset_config(s.preset, obs_dim)
    } else {
        smolvla::checkpoint::read_config(Path::new(&cfg.policy.checkpoint))
            .ok()?
            .0
    };
    apply_flags(s, &mut m);
    Some(m)
}

/// LeRobot's trainability flags the run overrides.
fn apply_flags(s: &crate::config::SmolvlaSection, m: &mut SmolVlaConfig) {
    if let Some(v) = s.train_expert_only {
        m.train_expert_only = v;
    }
    if let Some(v) = s.freeze_vision_encoder {
        m.freeze_vision_encoder = v;
    }
}

fn new_store(precision: Precision) -> nn::VarStore {
    let mut vs = nn::VarStore::new(Device::Cpu);
    vs.set_kind(precision.param_kind());
    vs
}

impl VlaModel {
    /// A fresh SmolVLA for `spec`: `policy.checkpoint`'s weights and statistics, or the preset
    /// with weights from `seed`; fresh LoRA adapters and heads from `seed` either way.
    pub fn build(
        cfg: &Config,
        spec: &SuiteSpec,
        precision: Precision,
        seed: u64,
    ) -> Result<VlaModel> {
        if cfg.policy.checkpoint.is_empty() {
            Self::from_preset(cfg, spec, precision, seed)
        } else {
            Self::from_checkpoint(cfg, spec, precision, seed)
        }
    }

    fn from_preset(
        cfg: &Config,
        spec: &SuiteSpec,
        precision: Precision,
        seed: u64,
    ) -> Result<VlaModel> {
        let s = &cfg.policy.smolvla;
        let mut m = preset_config(s.preset, spec.obs_dim);
        apply_flags(s, &mut m);
        m.validate().map_err(smolvla_err("policy.smolvla"))?;
        let vs = new_store(precision);
        let vcfg = policy_config(cfg, spec.act_dim);
        let policy = VlaPolicy::new(&vs.root(), &m, &vcfg, Init::Seeded(seed), seed)
            .map_err(smolvla_err("policy.smolvla"))?;
        let model = VlaModel {
            vs,
            policy,
            precision,
            origin: Origin::Preset { preset: s.preset },
            cameras: spec.cameras.iter().map(|c| c.name.clone()).collect(),
            actions: None,
        };
        model
            .check_suite(spec)
            .map_err(|r| TrainError::config("policy", r))?;
        Ok(model)
    }

    fn from_checkpoint(
        cfg: &Config,
        spec: &SuiteSpec,
        precision: Precision,
        seed: u64,
    ) -> Result<VlaModel> {
        let dir = PathBuf::from(&cfg.policy.checkpoint);
        let key = "policy.checkpoint";
        let pr = smolvla::pipeline::Processors::from_dir(&dir).map_err(smolvla_err(key))?;
        let mut m = pr.cfg.clone();
        apply_flags(&cfg.policy.smolvla, &mut m);
        check_io(&pr.io, spec).map_err(|r| TrainError::config(key, r))?;
        let vs = new_store(precision);
        let vcfg = policy_config(cfg, spec.act_dim);
        let mut policy =
            VlaPolicy::new(&vs.root(), &m, &vcfg, Init::Zeros, seed).map_err(smolvla_err(key))?;
        smolvla::checkpoint::load_weights(&vs, &m, &dir.join("model.safetensors"))
            .map_err(smolvla_err(key))?;
        policy.normalizer = Some(pr.normalizer);
        let model = VlaModel {
            vs,
            policy,
            precision,
            origin: Origin::Checkpoint {
                dir: cfg.policy.checkpoint.clone(),
            },
            // Matched in order with the directory's cameras (`check_io` checked the count).
            cameras: spec.cameras.iter().map(|c| c.name.clone()).collect(),
            actions: Some(pr.unnormalizer),
        };
        // The directory's tokenizer must read now, not at the first rollout.
        let _probe = model.tokens(&["probe".to_string()])?;
        Ok(model)
    }

    /// Instruction token ids `[T, L]` and mask `[T, L]`, one row per instruction.
    pub fn tokens(&self, instructions: &[String]) -> Result<(Tensor, Tensor)> {
        let m = &self.policy.model.cfg;
        let pad_to_max = m.pad_language_to == "max_length";
        match &self.origin {
            Origin::Preset { .. } => Ok(tokens::hashed(
                instructions,
                m.vlm.text_config.vocab_size,
                m.tokenizer_max_length,
                pad_to_max,
            )),
            Origin::Checkpoint { dir } => {
                let t = smolvla::tokenize::LangTokenizer::from_dir(Path::new(dir))
                    .map_err(smolvla_err("policy.checkpoint"))?;
                t.encode(instructions, m.tokenizer_max_length, pad_to_max)
                    .map_err(smolvla_err("policy.checkpoint"))
            }
        }
    }

    /// The sampled chunk `[B, C, D]` in the env's units: the controlled dims through
    /// LeRobot's inverse action normalisation (identity without statistics).
    pub fn unnormalize_actions(&self, a: &Tensor) -> Result<Tensor> {
        let Some(n) = &self.actions else {
            return Ok(a.shallow_clone());
        };
        let d = self.policy.cfg.act_dim as i64;
        let a = a.to_kind(Kind::Float);
        let u = n
            .apply("action", &a.narrow(2, 0, d), true)
            .map_err(|e| TrainError::Run {
                op: "actions",
                reason: e.to_string(),
            })?;
        let pad = a.size()[2] - d;
        Ok(Tensor::cat(&[u, a.narrow(2, d, pad)], 2))
    }

    /// Demonstration actions `[B, C, D]` into the policy's units (the inverse of
    /// [`Self::unnormalize_actions`]).
    pub fn normalize_actions(&self, a: &Tensor) -> Result<Tensor> {
        let Some(n) = &self.actions else {
            return Ok(a.shallow_clone());
        };
        let d = self.policy.cfg.act_dim as i64;
        let u = n
            .apply("action", &a.narrow(2, 0, d), false)
            .map_err(|e| TrainError::Run {
                op: "bc",
                reason: e.to_string(),
            })?;
        let pad = a.size()[2] - d;
        Ok(Tensor::cat(&[u, a.narrow(2, d, pad)], 2))
    }

    /// The suite gives what the policy reads: the same cameras by name, a state no wider than
    /// `max_state_dim`, the policy's action width.
    pub fn check_suite(&self, spec: &SuiteSpec) -> std::result::Result<(), String> {
        let names: Vec<&str> = spec.cameras.iter().map(|c| c.name.as_str()).collect();
        if names != self.cameras.iter().map(String::as_str).collect::<Vec<_>>() {
            return Err(format!(
                "SmolVLA reads cameras {:?}, suite {} gives {names:?} (set \
                 suite.builtin.cameras / suite.libero.cameras)",
                self.cameras, spec.name
            ));
        }
        let m = &self.policy.model.cfg;
        if spec.obs_dim > m.max_state_dim || spec.act_dim != self.policy.cfg.act_dim {
            return Err(format!(
                "SmolVLA is for state ≤ {} / act {}, suite {} has {} / {}",
                m.max_state_dim, self.policy.cfg.act_dim, spec.name, spec.obs_dim, spec.act_dim
            ));
        }
        Ok(())
    }

    /// Trainable variables: the actor's (`expert`, `lora`, `vlm`, `noise` groups) or the
    /// critic's (`value`), sorted by name.
    pub fn params(&self, critic: bool) -> Vec<(String, Tensor)> {
        VlaPolicy::trainable(&self.vs)
            .into_iter()
            .filter(|(_, _, g)| (*g == smolvla::TrainGroup::Value) == critic)
            .map(|(n, t, _)| (n, t))
            .collect()
    }

    /// Trainable parameters per group (for the run's `config.json`).
    pub fn group_sizes(&self) -> serde_json::Value {
        let mut by: std::collections::BTreeMap<String, i64> = Default::default();
        for (_, t, g) in VlaPolicy::trainable(&self.vs) {
            let name = serde_json::to_value(g).expect("serializes");
            *by.entry(name.as_str().unwrap_or("?").to_string())
                .or_default() += t.numel() as i64;
        }
        serde_json::json!(by)
    }

    /// The actor and critic optimizers with the `ppo` section's settings.
    pub fn optimizers(&self, p: &PpoConfig, precision: Precision) -> Result<(AdamW, AdamW)> {
        let mk = |lr| AdamWConfig {
            lr,
            beta1: p.beta1,
            beta2: p.beta2,
            eps: p.adam_eps,
            weight_decay: p.weight_decay,
        };
        let actor = AdamW::new(self.params(false), mk(p.actor_lr), precision)?;
        let critic = AdamW::new(self.params(true), mk(p.critic_lr), precision)?;
        Ok((actor, critic))
    }
}

/// `policy.checkpoint`, when SmolVLA is made from one, is a LeRobot directory (checked before
/// any suite starts, so a missing checkpoint stops a LIBERO run at once).
pub fn check_checkpoint_dir(cfg: &Config) -> Result<()> {
    let dir = Path::new(&cfg.policy.checkpoint);
    if cfg.policy.kind != crate::config::PolicyKind::Smolvla
        || cfg.policy.checkpoint.is_empty()
        || dir.join("config.json").is_file()
    {
        return Ok(());
    }
    Err(TrainError::config(
        "policy.checkpoint",
        format!(
            "{} is not a LeRobot save_pretrained directory (no config.json there); point it at \
             your SmolVLA checkpoint",
            dir.display()
        ),
    ))
}

/// The run's `[policy]` settings must describe the pretrained SmolVLA; only the sampler's
/// `logprob` and `block_rows` may be chosen per run. Errors name the key.
pub fn check_run_settings(cfg: &Config, file: &VlaPolicyConfig) -> Result<()> {
    let want = policy_config(cfg, file.act_dim);
    let a = serde_json::to_value(&want).expect("serializes");
    let b = serde_json::to_value(file).expect("serializes");
    for (k, v) in a.as_object().expect("object") {
        if matches!(k.as_str(), "logprob" | "block_rows") || b.get(k) == Some(v) {
            continue;
        }
        let key = match k.as_str() {
            "lora_rank" | "lora_alpha" | "value_input" => format!("policy.smolvla.{k}"),
            _ => format!("policy.{k}"),
        };
        return Err(TrainError::config(
            key,
            format!(
                "the run says {v} but the pretrained checkpoint has {}",
                b.get(k).cloned().unwrap_or(serde_json::Value::Null)
            ),
        ));
    }
    Ok(())
}

/// A LeRobot directory's features against the suite.
fn check_io(io: &smolvla::checkpoint::Io, spec: &SuiteSpec) -> std::result::Result<(), String> {
    if io.action_dim != spec.act_dim || io.state_dim != spec.obs_dim {
        return Err(format!(
            "the policy is for state {} / action {}, suite {} has {} / {}",
            io.state_dim, io.action_dim, spec.name, spec.obs_dim, spec.act_dim
        ));
    }
    if io.cameras.len() != spec.cameras.len() {
        return Err(format!(
            "the policy reads {} cameras ({:?}), suite {} gives {} (matched in order)",
            io.cameras.len(),
            io.cameras,
            spec.name,
            spec.cameras.len()
        ));
    }
    Ok(())
}
