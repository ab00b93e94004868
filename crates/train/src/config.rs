//! The run configuration: one TOML document, every default spelled out.
//!
//! A configuration is resolved in three layers — the defaults, a TOML file, then `--set
//! key=value` overrides — as TOML trees, and only then deserialized, so an unknown key or a wrong
//! type is an error naming the dotted key before any work starts. [`Config::validate`] then
//! checks ranges, again naming the key. `config.json` of a run is the resolved configuration.

use serde::{Deserialize, Serialize};

use crate::error::{Result, TrainError};
pub use crate::policy_section::{PolicyKind, PolicySection, SmolvlaPreset, SmolvlaSection};
pub use explore::{ArmConfig, ArmKind};
pub use policy::optim::Precision;

// Range checks of every key (`Config::validate`).
mod validate;

/// Which benchmark suite, and its options.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SuiteConfig {
    /// `builtin` (the embedded default), `mujoco:<EnvId>` (Hopper-v5, Walker2d-v5,
    /// HalfCheetah-v5, Ant-v5, Humanoid-v5, in process), `metaworld-mt10`, `libero-10` (and
    /// `libero-spatial`, `-object`, `-goal`, `-90`), or `gym:<EnvId>`.
    pub name: String,
    /// Options of the built-in suite.
    pub builtin: envs::builtin::BuiltinConfig,
    /// Options of the Python worker bridge (`metaworld-mt10`, `gym:<EnvId>`, `libero-*`):
    /// interpreter, workers, horizon, hold, timeouts, restart limit (defaults in
    /// `envs::BridgeConfig`).
    pub bridge: envs::BridgeConfig,
    /// Options of the LIBERO suites (`libero-10`, …): tasks, cameras, image size.
    pub libero: envs::bridge::libero::LiberoConfig,
    /// Options of the in-process MuJoCo locomotion suites (`mujoco:<EnvId>`): the horizon.
    pub mujoco: envs::mujoco::MujocoConfig,
    /// Options of `robomimic-can`: cameras (none = state only) and image size.
    pub robomimic: envs::bridge::robotics::RobomimicConfig,
}

impl Default for SuiteConfig {
    fn default() -> Self {
        SuiteConfig {
            name: "builtin".into(),
            builtin: envs::builtin::BuiltinConfig::default(),
            bridge: envs::BridgeConfig::default(),
            libero: envs::bridge::libero::LiberoConfig::default(),
            mujoco: envs::mujoco::MujocoConfig::default(),
            robomimic: envs::bridge::robotics::RobomimicConfig::default(),
        }
    }
}

/// Behaviour cloning from the suite's scripted experts (paper: the pretrained starting point).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BcConfig {
    /// Demonstrations collected per task (only successful ones are kept), scaled per task by the
    /// suite's demonstration weights (the built-in suite: push-green ×2, the drawer tasks ×0.5).
    pub demos_per_task: usize,
    /// Per-task demonstration budgets that replace the scaled `demos_per_task`, by task name.
    pub demos_override: std::collections::BTreeMap<String, usize>,
    /// Std of the Gaussian noise added to the expert's executed action (labels stay clean).
    pub expert_noise: f64,
    /// Seed of the demonstrations' episode identities (separate from scan seeds).
    pub demo_seed: u64,
    /// Passes over the demonstration set.
    pub epochs: usize,
    pub batch_size: usize,
    pub lr: f64,
    pub weight_decay: f64,
    /// Beta(α, β) of the flow-matching time, scaled into [0.001, 1] as in SmolVLA.
    pub time_beta_alpha: f64,
    pub time_beta_beta: f64,
    /// A dataset file to clone instead of the scripted experts' demonstrations (flowgate's
    /// safetensors or a D4RL-style `.npz`, docs/datasets.md); empty = the experts.
    pub dataset: String,
    /// With no `dataset`: train a PPO teacher (`[teacher]`) into `<out>/teacher/`, roll
    /// `teacher.rollout_episodes` of it into `<out>/teacher/dataset.safetensors` and clone
    /// that (what `flowgate teacher train|rollout` do, in one step for a campaign).
    pub teacher: bool,
}

impl Default for BcConfig {
    fn default() -> Self {
        BcConfig {
            demos_per_task: 120,
            demos_override: std::collections::BTreeMap::new(),
            expert_noise: 0.3,
            demo_seed: 7_000_001,
            epochs: 60,
            batch_size: 256,
            lr: 1e-3,
            weight_decay: 1e-4,
            time_beta_alpha: 1.5,
            time_beta_beta: 1.0,
            dataset: String::new(),
            teacher: false,
        }
    }
}

/// The canonical scan protocol (paper appendix "Measurement protocol") and its numeric geometry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScanConfig {
    /// Episodes per task (paper: 30).
    pub episodes_per_task: usize,
    /// SDE noise of the evaluation sampler (paper: 0.25).
    pub sigma_eval: f64,
    /// Seed of the episode identities; fixed across the scans of a campaign.
    pub scan_seed: u64,
    /// Seed of the sampling noise; a repeat scan changes only this.
    pub noise_seed: u64,
    /// Environment slots in flight (does not change outcomes).
    pub envs: usize,
    /// Worker threads, each running blocks at one intra-op thread (does not change outcomes).
    pub threads: usize,
    /// Name of the instrument; empty = derived from device, precision and row block.
    pub instrument: String,
}

impl Default for ScanConfig {
    fn default() -> Self {
        ScanConfig {
            episodes_per_task: 30,
            sigma_eval: 0.25,
            scan_seed: 20_260_001,
            noise_seed: 1,
            envs: 32,
            threads: 2,
            instrument: String::new(),
        }
    }
}

/// Geometry of one outer iteration's data collection (paper: 14 × 73 × 2 = 2044 samples).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RolloutConfig {
    /// Env slots per task (paper: 2 per task, 14 slots).
    pub slots_per_task: usize,
    /// Chunk steps per rollout buffer (paper: 73).
    pub steps: usize,
    /// Rollout buffers per outer iteration, accumulated into one update (paper: 2).
    pub accumulation: usize,
}

impl Default for RolloutConfig {
    fn default() -> Self {
        RolloutConfig {
            slots_per_task: 2,
            steps: 73,
            accumulation: 2,
        }
    }
}

/// PPO with the reference operators (paper §3.2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PpoConfig {
    /// Epochs per outer iteration, each exactly one optimizer step over the whole buffer.
    pub epochs: usize,
    /// Rows per micro-batch (gradients accumulate over micro-batches).
    pub micro_batch: usize,
    pub gamma: f64,
    pub gae_lambda: f64,
    /// Normalise advantages over the buffer.
    pub normalize_advantages: bool,
    /// Clipped surrogate ε.
    pub clip: f64,
    /// Dual-clip constant c (> 1) for negative advantages; 0 disables it.
    pub dual_clip: f64,
    /// Value clipping around the old value; 0 disables it.
    pub value_clip: f64,
    /// Huber δ of the value loss.
    pub huber_delta: f64,
    /// Add γ·V(final observation) to the last reward at a time-limit truncation.
    pub truncation_compensation: bool,
    /// Global gradient-norm clip of the actor (policy and noise head).
    pub actor_max_grad_norm: f64,
    /// Global gradient-norm clip of the critic.
    pub critic_max_grad_norm: f64,
    /// Actor learning rate (paper: 5e-6 for a 450M policy; small policies need more).
    pub actor_lr: f64,
    /// Critic learning rate (paper: 1e-4).
    pub critic_lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub adam_eps: f64,
    pub weight_decay: f64,
}

impl Default for PpoConfig {
    fn default() -> Self {
        PpoConfig {
            epochs: 4,
            micro_batch: 512,
            gamma: 0.99,
            gae_lambda: 0.95,
            normalize_advantages: true,
            clip: 0.2,
            dual_clip: 3.0,
            value_clip: 0.2,
            huber_delta: 10.0,
            truncation_compensation: true,
            actor_max_grad_norm: 2.0,
            critic_max_grad_norm: 2.0,
            actor_lr: 1e-4,
            critic_lr: 1e-4,
            beta1: 0.9,
            beta2: 0.95,
            adam_eps: 1e-8,
            weight_decay: 0.01,
        }
    }
}

/// Length and cadence of a training run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    /// Outer iterations (paper: 200).
    pub iterations: u64,
    /// A canonical scan and a checkpoint every N iterations and at the end (paper: 20).
    pub scan_every: u64,
    /// Extra checkpoints (no scan) every N iterations; 0 = only at scans. Kept checkpoints are
    /// never pruned.
    pub checkpoint_every: u64,
    /// Further iterations to checkpoint (e.g. `[100, 101, 102, 103]` for the update-absorption
    /// measurement over consecutive iterations).
    pub extra_checkpoints: Vec<u64>,
}

impl Default for RunConfig {
    fn default() -> Self {
        RunConfig {
            iterations: 200,
            scan_every: 20,
            checkpoint_every: 0,
            extra_checkpoints: Vec::new(),
        }
    }
}

/// The whole configuration of a pretraining or training run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Seed of the run: initialisation, rollout noise, training episodes, masks.
    pub seed: u64,
    /// Intra-op threads of training forwards and backwards (fixed, so a run is reproducible).
    pub threads: usize,
    /// `fp32`, `bf16-inplace` or `fp32-master` (paper appendix "Precision"; docs/training.md).
    pub precision: Precision,
    pub suite: SuiteConfig,
    /// The policy class (`kind`: `mlp` or `smolvla`) and its settings.
    pub policy: PolicySection,
    pub bc: BcConfig,
    pub scan: ScanConfig,
    pub rollout: RolloutConfig,
    pub ppo: PpoConfig,
    pub arm: ArmConfig,
    pub run: RunConfig,
    /// The PPO teacher of `flowgate teacher train|rollout` (offline data for pretraining).
    pub teacher: crate::teacher::TeacherConfig,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            seed: 1337,
            threads: 1,
            precision: Precision::Fp32,
            suite: SuiteConfig::default(),
            policy: PolicySection::default(),
            bc: BcConfig::default(),
            scan: ScanConfig::default(),
            rollout: RolloutConfig::default(),
            ppo: PpoConfig::default(),
            arm: ArmConfig::default(),
            run: RunConfig::default(),
            teacher: crate::teacher::TeacherConfig::default(),
        }
    }
}

/// Sets `dotted.key = value` in a TOML tree. `value` is read as a TOML literal (number, bool,
/// array, quoted string) and otherwise taken as a bare string. Unknown keys are caught later by
/// deserialization, which names them.
pub fn set_override(tree: &mut toml::Table, assignment: &str) -> Result<()> {
    let (key, raw) = assignment
        .split_once('=')
        .ok_or_else(|| TrainError::config(assignment, "an override must look like key=value"))?;
    let key = key.trim();
    if key.is_empty() || key.split('.').any(str::is_empty) {
        return Err(TrainError::config(key, "empty key segment"));
    }
    let raw = raw.trim();
    let value = match toml::from_str::<toml::Table>(&format!("v = {raw}")) {
        Ok(mut t) => t.remove("v").expect("parsed"),
        Err(_) => toml::Value::String(raw.to_string()),
    };
    let mut node = tree;
    let parts: Vec<&str> = key.split('.').collect();
    for (i, part) in parts.iter().enumerate() {
        if i + 1 == parts.len() {
            node.insert(part.to_string(), value);
            break;
        }
        let entry = node
            .entry(part.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        node = match entry {
            toml::Value::Table(t) => t,
            _ => {
                return Err(TrainError::config(
                    parts[..=i].join("."),
                    "is a value, not a table",
                ))
            }
        };
    }
    Ok(())
}

/// The largest noise level any σ setting may take.
pub const SIGMA_MAX: f64 = 2.0;

/// Merges `over` into `base`, table by table.
fn merge(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

/// Turns a toml parse error into one that names the source and line.
pub fn toml_error(source: &str, text: &str, e: toml::de::Error) -> TrainError {
    let line = e
        .span()
        .map(|s| {
            format!(
                " (line {})",
                text[..s.start.min(text.len())].matches('\n').count() + 1
            )
        })
        .unwrap_or_default();
    TrainError::config(format!("{source}{line}"), e.message().trim().to_string())
}

/// Deserializes a merged tree into a `Config`; an error names the dotted key it happened at
/// (`ppo.epochs: invalid type: string "four", expected usize`).
fn deserialize_tree(source: &str, tree: toml::Table) -> Result<Config> {
    serde_path_to_error::deserialize(toml::Value::Table(tree)).map_err(|e| {
        let path = e.path().to_string();
        let msg = e.into_inner().message().trim().to_string();
        if path.is_empty() || path == "." {
            TrainError::config(source, msg)
        } else if let Some((key, rest)) = msg
            .split_once(": ")
            .filter(|(k, _)| path == "policy" && !k.contains(' '))
        {
            // `policy::PolicySection` names the key below `policy` itself.
            TrainError::config(source, format!("policy.{key}: {rest}"))
        } else {
            TrainError::config(source, format!("{path}: {msg}"))
        }
    })
}

impl Config {
    /// Resolves defaults ← `file_text` ← `overrides`, then validates.
    pub fn resolve(file_text: Option<(&str, &str)>, overrides: &[String]) -> Result<Config> {
        let mut tree = toml::Table::try_from(Config::default()).expect("defaults serialize");
        if let Some((name, text)) = file_text {
            let file: toml::Table = toml::from_str(text).map_err(|e| toml_error(name, text, e))?;
            // Deserialize the file alone first so that its own unknown keys and wrong types are
            // reported against the file, with their key path.
            deserialize_tree(name, file.clone())?;
            merge(&mut tree, file);
        }
        for o in overrides {
            set_override(&mut tree, o)?;
            deserialize_tree(&format!("--set {o}"), tree.clone())?;
        }
        let cfg = deserialize_tree("config", tree)?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Samples per outer iteration: slots × steps × accumulation rounds.
    pub fn samples_per_iteration(&self, tasks: usize) -> usize {
        tasks * self.rollout.slots_per_task * self.rollout.steps * self.rollout.accumulation
    }

    pub fn to_json(&self) -> serde_json::Value {
        serde_json::to_value(self).expect("config serializes")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_follow_the_paper_geometry() {
        let c = Config::resolve(None, &[]).unwrap();
        assert_eq!(c.samples_per_iteration(7), 2044);
        assert_eq!(c.ppo.epochs, 4);
        assert_eq!(
            (c.ppo.gamma, c.ppo.gae_lambda, c.ppo.clip, c.ppo.dual_clip),
            (0.99, 0.95, 0.2, 3.0)
        );
        assert_eq!(
            (
                c.ppo.value_clip,
                c.ppo.huber_delta,
                c.ppo.actor_max_grad_norm
            ),
            (0.2, 10.0, 2.0)
        );
        assert_eq!(
            (c.ppo.beta1, c.ppo.beta2, c.ppo.adam_eps, c.ppo.weight_decay),
            (0.9, 0.95, 1e-8, 0.01)
        );
        assert_eq!((c.scan.episodes_per_task, c.scan.sigma_eval), (30, 0.25));
        assert_eq!((c.policy.exec_steps, c.policy.denoise_steps), (5, 10));
    }

    #[test]
    fn overrides_apply_with_types() {
        let c = Config::resolve(
            None,
            &[
                "ppo.actor_lr=1e-4".into(),
                "arm.kind=K".into(),
                "run.iterations=3".into(),
            ],
        )
        .unwrap();
        assert_eq!(c.ppo.actor_lr, 1e-4);
        assert_eq!(c.arm.kind, ArmKind::K);
        assert_eq!(c.run.iterations, 3);
    }

    #[test]
    fn unknown_key_is_named() {
        let e = Config::resolve(None, &["ppo.actr_lr=1e-4".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("actr_lr"), "{e}");
        let e = Config::resolve(Some(("x.toml", "[ppo]\nfoo = 1\n")), &[])
            .unwrap_err()
            .to_string();
        assert!(e.contains("x.toml") && e.contains("foo"), "{e}");
    }

    #[test]
    fn wrong_type_is_named() {
        let e = Config::resolve(None, &["ppo.epochs=four".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("ppo.epochs=four"), "{e}");
    }

    #[test]
    fn out_of_range_values_are_named() {
        for (set, key) in [
            ("ppo.actor_lr=-1e-5", "ppo.actor_lr"),
            ("rollout.slots_per_task=0", "rollout.slots_per_task"),
            ("arm.fixed_sigma=-0.1", "arm.fixed_sigma"),
            ("ppo.gamma=1.5", "ppo.gamma"),
            ("policy.exec_steps=99", "policy.exec_steps"),
            (
                "suite.bridge.step_timeout_s=0",
                "suite.bridge.step_timeout_s",
            ),
            ("scan.sigma_eval=1e9", "scan.sigma_eval"),
            ("policy.noise.sigma_max=100", "policy.noise.sigma_max"),
            ("arm.controller.sigma0=5", "arm.controller.sigma0"),
            ("arm.controller.clip_max=3", "arm.controller.clip_max"),
            ("ppo.clip=5", "ppo.clip"),
        ] {
            let e = Config::resolve(None, &[set.into()])
                .unwrap_err()
                .to_string();
            assert!(e.contains(key), "{set}: {e}");
        }
    }

    #[test]
    fn the_policy_class_and_its_keys_resolve_and_bad_ones_are_named() {
        let c = Config::resolve(
            None,
            &[
                "policy.kind=smolvla".into(),
                "policy.smolvla.lora_rank=4".into(),
                "policy.smolvla.train_expert_only=false".into(),
                "policy.exec_steps=3".into(),
            ],
        )
        .unwrap();
        assert_eq!(c.policy.kind, PolicyKind::Smolvla);
        assert_eq!(c.policy.smolvla.lora_rank, 4);
        assert_eq!(c.policy.smolvla.train_expert_only, Some(false));
        assert_eq!(c.policy.exec_steps, 3);
        assert_eq!(c.policy.smolvla.preset, SmolvlaPreset::Tiny);
        // config.json round-trips the section.
        let back: Config = serde_json::from_value(c.to_json()).unwrap();
        assert_eq!(back, c);
        assert_eq!(
            Config::resolve(None, &[]).unwrap().policy.kind,
            PolicyKind::Mlp
        );
        for (set, key) in [
            ("policy.kind=vla", "policy.kind"),
            ("policy.checkpoint=some/dir", "policy.checkpoint"),
            ("policy.smolvla.lora_rnk=3", "lora_rnk"),
            ("policy.exec_steps=four", "policy.exec_steps"),
            ("policy.hiden=3", "hiden"),
        ] {
            let e = Config::resolve(None, &[set.into()])
                .unwrap_err()
                .to_string();
            assert!(e.contains(key), "{set}: {e}");
        }
    }

    #[test]
    fn config_file_type_errors_name_the_dotted_key_and_the_file() {
        for (text, key) in [
            ("[ppo]\nepochs = \"four\"\n", "ppo.epochs"),
            ("[ppo]\nfoo = 1\n", "ppo"),
            (
                "[arm.controller]\nsigma0 = \"high\"\n",
                "arm.controller.sigma0",
            ),
        ] {
            let e = Config::resolve(Some(("run.toml", text)), &[])
                .unwrap_err()
                .to_string();
            assert!(e.contains("run.toml") && e.contains(key), "{text:?}: {e}");
        }
        let e = Config::resolve(Some(("run.toml", "[ppo]\nfoo = 1\n")), &[])
            .unwrap_err()
            .to_string();
        assert!(e.contains("foo"), "{e}");
        let e = Config::resolve(None, &["ppo.epochs=\"four\"".into()])
            .unwrap_err()
            .to_string();
        assert!(e.contains("ppo.epochs"), "{e}");
        let e = Config::resolve(Some(("run.toml", "[ppo\nepochs = 4\n")), &[])
            .unwrap_err()
            .to_string();
        assert!(e.contains("run.toml (line 1)"), "{e}");
    }
}
