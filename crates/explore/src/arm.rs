//! The interface every exploration-noise arm implements, and the two simple arms.
//!
//! The rollout calls an arm at three points: [`Arm::begin_buffer`] before the first step of each
//! rollout buffer, [`Arm::observe`] after every environment step with that step's controller
//! features and critic values (returning σ for the *next* step), and [`Arm::update`] once per
//! outer iteration after GAE and before the PPO update. An arm sees features and values only —
//! never which benchmark problem a slot is bound to, an episode boundary or a time limit.

use std::collections::HashMap;

use policy::Sigma;
use tch::Tensor;

use crate::kind::ArmKind;

/// One environment step as the arm sees it.
pub struct StepView<'a> {
    /// `[N, F]` controller features of the step's samples (detached, f32).
    pub features: &'a Tensor,
    /// `[N]` PPO critic values of the same samples.
    pub values: &'a Tensor,
}

/// One outer iteration's data, after GAE.
pub struct UpdateView<'a> {
    /// Outer iteration being trained (0-based).
    pub iteration: u64,
    /// `[S, F]` features of every sample of the iteration.
    pub features: &'a Tensor,
    /// `[S]` GAE returns (regression targets).
    pub returns: &'a Tensor,
}

/// Errors of the arms.
#[derive(Debug, thiserror::Error)]
pub enum ArmError {
    #[error("{arm}: {op}: expected shape {expected:?}, got {got:?}")]
    Shape {
        arm: &'static str,
        op: &'static str,
        expected: Vec<i64>,
        got: Vec<i64>,
    },
    #[error("{arm}: state tensor {name} is missing or has the wrong shape")]
    State { arm: &'static str, name: String },
    #[error("{arm}: {reason}")]
    Other { arm: &'static str, reason: String },
}

pub trait Arm: Send {
    fn kind(&self) -> ArmKind;
    /// σ for the first step of a rollout buffer of outer iteration `iteration`, one row per env
    /// slot (or [`Sigma::Learned`]).
    fn begin_buffer(&mut self, iteration: u64, slots: usize) -> Sigma;
    /// Takes step t's features and values; returns σ for step t+1.
    fn observe(&mut self, step: StepView) -> Result<Sigma, ArmError>;
    /// Once per outer iteration, after GAE and before the PPO update.
    fn update(&mut self, batch: UpdateView) -> Result<(), ArmError>;
    /// The mean σ the samples of outer iteration `iteration` were collected with, once that
    /// iteration's update is done (the learned-noise warm-up takes its constant from it).
    fn applied_sigma(&mut self, _iteration: u64, _mean: f64) -> Result<(), ArmError> {
        Ok(())
    }

    /// Replaces the arm's constant σ (F's fixed σ, K's base σ0); arms without one refuse.
    fn set_constant(&mut self, _sigma: f64) -> Result<(), ArmError> {
        Err(ArmError::Other {
            arm: self.kind().as_str(),
            reason: "this arm has no constant σ to take from a warm-up".into(),
        })
    }

    /// Diagnostics accumulated since the last call (logged once per iteration), then reset.
    fn take_log(&mut self) -> serde_json::Map<String, serde_json::Value> {
        serde_json::Map::new()
    }
    /// Network tensors to store in the model file (names start with `controller.`).
    fn model_tensors(&self) -> Vec<(String, Tensor)> {
        Vec::new()
    }
    /// Statistics, optimizer and generator state to store in the training state file.
    fn state_tensors(&self) -> Vec<(String, Tensor)> {
        Vec::new()
    }
    /// Restores what `model_tensors` and `state_tensors` saved.
    fn load(
        &mut self,
        _model: &HashMap<String, Tensor>,
        _state: &HashMap<String, Tensor>,
    ) -> Result<(), ArmError> {
        Ok(())
    }
}

/// Arm F: one fixed σ everywhere (paper: 0.25; ablations 0.18 and 0.15).
pub struct Fixed {
    pub sigma: f32,
    slots: usize,
}

impl Fixed {
    pub fn new(sigma: f64) -> Self {
        Fixed {
            sigma: sigma as f32,
            slots: 0,
        }
    }
}

impl Arm for Fixed {
    fn kind(&self) -> ArmKind {
        ArmKind::F
    }
    fn begin_buffer(&mut self, _iteration: u64, slots: usize) -> Sigma {
        self.slots = slots;
        Sigma::constant(self.sigma, slots)
    }
    fn observe(&mut self, _step: StepView) -> Result<Sigma, ArmError> {
        Ok(Sigma::constant(self.sigma, self.slots))
    }
    fn update(&mut self, _batch: UpdateView) -> Result<(), ArmError> {
        Ok(())
    }

    fn set_constant(&mut self, sigma: f64) -> Result<(), ArmError> {
        self.sigma = sigma as f32;
        Ok(())
    }
}

/// Arm R: σ from the policy's learned noise head, trained jointly through the log-density. The
/// head lives in the policy (it exists from iteration 0); this arm only routes to it.
pub struct Learned;

impl Arm for Learned {
    fn kind(&self) -> ArmKind {
        ArmKind::R
    }
    fn begin_buffer(&mut self, _iteration: u64, _slots: usize) -> Sigma {
        Sigma::Learned
    }
    fn observe(&mut self, _step: StepView) -> Result<Sigma, ArmError> {
        Ok(Sigma::Learned)
    }
    fn update(&mut self, _batch: UpdateView) -> Result<(), ArmError> {
        Ok(())
    }
}
