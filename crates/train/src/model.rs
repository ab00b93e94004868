//! A policy with its variable store and precision regime, and its model file.

use std::collections::BTreeMap;

use policy::optim::{AdamW, AdamWConfig, Precision};
use policy::weights;
use policy::{FlowPolicy, PolicyConfig};
use tch::{nn, Device, Tensor};

use crate::config::PpoConfig;
use crate::error::{Result, TrainError};
use crate::rng;

/// Format tag of our model files (safetensors metadata `flowgate.format`).
pub const MODEL_FORMAT: &str = "flowgate.model/1";

/// Tensor-name prefixes of the actor (trained by the policy loss) and of the PPO critic.
pub const ACTOR_PREFIXES: &[&str] = &["obs.", "trunk.", "head.", "noise."];
pub const CRITIC_PREFIXES: &[&str] = &["value."];
/// Prefix of the arm's tensors in a model file (the gated controller's networks).
pub const ARM_PREFIX: &str = "controller.";
/// Everything the policy owns in a model file (the controller's tensors live beside it).
pub const POLICY_PREFIXES: &[&str] = &[
    "instr.", "norm.", "obs.", "trunk.", "head.", "value.", "noise.",
];

pub struct PolicyModel {
    pub vs: nn::VarStore,
    pub policy: FlowPolicy,
    pub precision: Precision,
}

impl PolicyModel {
    /// A freshly initialised policy; initial values come from the `init` stream of `seed`.
    pub fn new(cfg: &PolicyConfig, precision: Precision, seed: u64) -> Result<Self> {
        let mut vs = nn::VarStore::new(Device::Cpu);
        vs.set_kind(precision.param_kind());
        let policy = FlowPolicy::new(&vs.root(), cfg, &mut rng::stream(seed, "init", 0))?;
        Ok(PolicyModel {
            vs,
            policy,
            precision,
        })
    }

    /// The run's two optimizers (actor, critic) over this model's trainable variables, with
    /// the `ppo` section's learning rates and AdamW settings, stepping in `precision`.
    pub fn optimizers(&self, p: &PpoConfig, precision: Precision) -> Result<(AdamW, AdamW)> {
        let mk = |lr| AdamWConfig {
            lr,
            beta1: p.beta1,
            beta2: p.beta2,
            eps: p.adam_eps,
            weight_decay: p.weight_decay,
        };
        let actor = AdamW::new(self.params(ACTOR_PREFIXES), mk(p.actor_lr), precision)?;
        let critic = AdamW::new(self.params(CRITIC_PREFIXES), mk(p.critic_lr), precision)?;
        Ok((actor, critic))
    }

    /// Trainable variables whose names start with one of `prefixes`, sorted by name.
    pub fn params(&self, prefixes: &[&str]) -> Vec<(String, Tensor)> {
        weights::named_variables(&self.vs)
            .into_iter()
            .filter(|(n, t)| t.requires_grad() && prefixes.iter().any(|p| n.starts_with(p)))
            .collect()
    }

    /// All policy variables, sorted by name.
    pub fn named(&self) -> Vec<(String, Tensor)> {
        weights::named_variables(&self.vs)
    }

    /// The model file: every policy tensor plus `extra` (e.g. the controller's networks), with
    /// the policy configuration and precision in the metadata.
    pub fn to_bytes(&self, extra: &[(String, Tensor)]) -> Result<Vec<u8>> {
        let mut named = self.named();
        named.extend(extra.iter().map(|(n, t)| (n.clone(), t.shallow_clone())));
        named.sort_by(|a, b| a.0.cmp(&b.0));
        let mut meta = BTreeMap::new();
        meta.insert("flowgate.format".to_string(), MODEL_FORMAT.to_string());
        meta.insert(
            "flowgate.policy".to_string(),
            serde_json::to_string(&self.policy.cfg).expect("config serializes"),
        );
        meta.insert(
            "flowgate.precision".to_string(),
            self.precision.as_str().to_string(),
        );
        Ok(weights::serialize(&named, &meta)?)
    }

    /// Rebuilds a policy from a model file, in `precision` (the file's own when `None`).
    /// Returns the model and the file's tensors the policy did not own (the controller's).
    pub fn from_bytes(
        bytes: &[u8],
        file: &str,
        precision: Option<Precision>,
    ) -> Result<(Self, Vec<(String, Tensor)>)> {
        let (named, meta) = weights::deserialize(bytes, file)?;
        let bad = |reason: String| TrainError::File {
            path: file.into(),
            reason,
        };
        if meta.get("flowgate.format").map(String::as_str) != Some(MODEL_FORMAT) {
            return Err(bad(format!(
                "not a flowgate model file (metadata flowgate.format is {:?})",
                meta.get("flowgate.format")
            )));
        }
        let cfg: PolicyConfig = serde_json::from_str(
            meta.get("flowgate.policy")
                .ok_or_else(|| bad("metadata flowgate.policy is missing".into()))?,
        )
        .map_err(|e| bad(format!("metadata flowgate.policy: {e}")))?;
        let file_precision = meta
            .get("flowgate.precision")
            .and_then(|p| Precision::parse(p))
            .ok_or_else(|| bad("metadata flowgate.precision is missing or unknown".into()))?;
        // The metadata sizes the model built here; every variable must be in the file, so a
        // configuration whose weights outnumber the file's values describes another model (and
        // a forged one could ask for any amount of memory).
        let have: f64 = named.iter().map(|(_, t)| t.numel() as f64).sum();
        let need = crate::limits::policy_weights(&cfg, cfg.obs_dim);
        if need > have {
            return Err(bad(format!(
                "metadata flowgate.policy describes a policy of at least {need} weights, but the \
                 file holds {have} values"
            )));
        }
        let model = PolicyModel::new(&cfg, precision.unwrap_or(file_precision), 0)?;
        let unused = weights::load_into(&model.vs, &named, file, POLICY_PREFIXES)?;
        // What the policy does not own must be an arm's (`controller.*`, read by the arm that
        // saved it); anything else is a tensor of another model, and ignoring it would hide that.
        if let Some(n) = unused.iter().find(|n| !n.starts_with(ARM_PREFIX)) {
            return Err(bad(format!(
                "tensor {n} is not a variable of this policy nor an arm's ({ARM_PREFIX}*) \
                 tensor: the file holds another model's tensors"
            )));
        }
        let extra = named
            .into_iter()
            .filter(|(n, _)| unused.contains(n))
            .collect();
        Ok((model, extra))
    }
}
