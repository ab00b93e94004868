//! Range checks of a resolved [`Config`], one function per section, every error naming its
//! dotted key; sizes are bounded by [`crate::limits`]. The checks run in a fixed order, so the
//! first bad key is the one reported.

use super::{Config, PolicyKind, SIGMA_MAX};
use crate::error::{Result, TrainError};

fn pos(key: &str, v: f64) -> Result<()> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(TrainError::config(
            key,
            format!("must be a positive finite number, got {v}"),
        ))
    }
}

fn nonzero(key: &str, v: u64) -> Result<()> {
    if v > 0 {
        Ok(())
    } else {
        Err(TrainError::config(key, "must be at least 1"))
    }
}

fn unit(key: &str, v: f64) -> Result<()> {
    if (0.0..=1.0).contains(&v) {
        Ok(())
    } else {
        Err(TrainError::config(
            key,
            format!("must be in [0, 1], got {v}"),
        ))
    }
}

fn non_negative(key: &str, v: f64) -> Result<()> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(TrainError::config(key, "must be ≥ 0"))
    }
}

/// Every noise level: the Flow-SDE step is meant for σ of order 0.1–1.
fn sigma(key: &str, v: f64) -> Result<()> {
    if v.is_finite() && v > 0.0 && v <= SIGMA_MAX {
        Ok(())
    } else {
        Err(TrainError::config(
            key,
            format!("must be in (0, {SIGMA_MAX}], got {v}"),
        ))
    }
}

impl Config {
    /// Range checks, and every size within its bound (`limits`); every error names the dotted
    /// key.
    pub fn validate(&self) -> Result<()> {
        crate::limits::check_sizes(self)?;
        nonzero("threads", self.threads as u64)?;
        self.validate_bc()?;
        self.validate_scan_and_rollout()?;
        self.validate_ppo()?;
        self.validate_arm()?;
        self.suite
            .bridge
            .validate()
            .map_err(|(k, reason)| TrainError::config(format!("suite.bridge.{k}"), reason))?;
        nonzero("run.iterations", self.run.iterations)?;
        nonzero("run.scan_every", self.run.scan_every)?;
        self.teacher.validate()?;
        self.validate_policy_class()?;
        self.validate_policy()
    }

    fn validate_bc(&self) -> Result<()> {
        let b = &self.bc;
        nonzero("bc.demos_per_task", b.demos_per_task as u64)?;
        nonzero("bc.batch_size", b.batch_size as u64)?;
        pos("bc.lr", b.lr)?;
        pos("bc.time_beta_alpha", b.time_beta_alpha)?;
        pos("bc.time_beta_beta", b.time_beta_beta)?;
        non_negative("bc.expert_noise", b.expert_noise)?;
        non_negative("bc.weight_decay", b.weight_decay)
    }

    fn validate_scan_and_rollout(&self) -> Result<()> {
        let s = &self.scan;
        nonzero("scan.episodes_per_task", s.episodes_per_task as u64)?;
        nonzero("scan.envs", s.envs as u64)?;
        nonzero("scan.threads", s.threads as u64)?;
        sigma("scan.sigma_eval", s.sigma_eval)?;
        let r = &self.rollout;
        nonzero("rollout.slots_per_task", r.slots_per_task as u64)?;
        nonzero("rollout.steps", r.steps as u64)?;
        nonzero("rollout.accumulation", r.accumulation as u64)
    }

    fn validate_ppo(&self) -> Result<()> {
        let p = &self.ppo;
        nonzero("ppo.epochs", p.epochs as u64)?;
        nonzero("ppo.micro_batch", p.micro_batch as u64)?;
        unit("ppo.gamma", p.gamma)?;
        unit("ppo.gae_lambda", p.gae_lambda)?;
        if !(p.clip > 0.0 && p.clip < 1.0) {
            return Err(TrainError::config(
                "ppo.clip",
                format!("must be in (0, 1), got {}", p.clip),
            ));
        }
        if !(p.dual_clip == 0.0 || p.dual_clip > 1.0) {
            return Err(TrainError::config(
                "ppo.dual_clip",
                format!("must be 0 (off) or > 1, got {}", p.dual_clip),
            ));
        }
        if !(p.value_clip.is_finite() && p.value_clip >= 0.0) {
            return Err(TrainError::config(
                "ppo.value_clip",
                "must be ≥ 0 (0 = off)",
            ));
        }
        pos("ppo.huber_delta", p.huber_delta)?;
        pos("ppo.actor_max_grad_norm", p.actor_max_grad_norm)?;
        pos("ppo.critic_max_grad_norm", p.critic_max_grad_norm)?;
        pos("ppo.actor_lr", p.actor_lr)?;
        pos("ppo.critic_lr", p.critic_lr)?;
        pos("ppo.adam_eps", p.adam_eps)?;
        for (k, v) in [("ppo.beta1", p.beta1), ("ppo.beta2", p.beta2)] {
            if !(0.0..1.0).contains(&v) {
                return Err(TrainError::config(k, format!("must be in [0, 1), got {v}")));
            }
        }
        non_negative("ppo.weight_decay", p.weight_decay)
    }

    fn validate_arm(&self) -> Result<()> {
        sigma("arm.fixed_sigma", self.arm.fixed_sigma)?;
        sigma("arm.controller.sigma0", self.arm.controller.sigma0)?;
        sigma("arm.controller.clip_max", self.arm.controller.clip_max)?;
        sigma("policy.noise.sigma_max", self.policy.noise.sigma_max)?;
        self.arm
            .controller
            .validate()
            .map_err(|(k, reason)| TrainError::config(format!("arm.controller.{k}"), reason))
    }

    /// The MLP policy's own checks (read by both classes for the shared keys).
    fn validate_policy(&self) -> Result<()> {
        let mut pc = self.policy.mlp.clone();
        // The suite fills these in; validate the rest with placeholders.
        if pc.obs_dim == 0 {
            pc.obs_dim = 1;
        }
        if pc.act_dim == 0 {
            pc.act_dim = 1;
        }
        pc.validate().map_err(|e| match e {
            policy::PolicyError::Config {
                field,
                value,
                reason,
            } => TrainError::config(format!("policy.{field}"), format!("{value}: {reason}")),
            other => TrainError::config("policy", other.to_string()),
        })
    }

    /// `policy.kind` against the keys only one class reads.
    fn validate_policy_class(&self) -> Result<()> {
        let p = &self.policy;
        match p.kind {
            PolicyKind::Mlp if !p.checkpoint.is_empty() => Err(TrainError::config(
                "policy.checkpoint",
                "a LeRobot directory needs policy.kind = \"smolvla\"",
            )),
            PolicyKind::Mlp => Ok(()),
            PolicyKind::Smolvla => {
                if p.flow != policy::FlowKind::Reflow {
                    return Err(TrainError::config(
                        "policy.flow",
                        "SmolVLA is a ReFlow policy (the ShortCut flow is the MLP's)",
                    ));
                }
                let s = &p.smolvla;
                if s.lora_rank > 0 && !(s.lora_alpha.is_finite() && s.lora_alpha > 0.0) {
                    return Err(TrainError::config(
                        "policy.smolvla.lora_alpha",
                        format!("must be a positive finite number, got {}", s.lora_alpha),
                    ));
                }
                // The directory itself is read when the policy is made (a campaign's plan
                // resolves its configurations before the checkpoint need exist).
                Ok(())
            }
        }
    }
}
