//! Which Gaussian transition the σ of a constant-σ arm (F, K) drives.
//!
//! The paper's fixed and gated arms are Flow-SDE style (§3.1): σ is a level the Flow-SDE factor
//! scales per denoising step. In its ReinFlow re-run (appendix, the state-based families) the
//! three arms run in ReinFlow's sampler, where the injected noise is the std of a Gaussian around
//! the deterministic Euler step, and F and K take their constant from the learned head's std:
//! "F locks the noise to a constant". [`Transition::Euler`] is that: the arm's σ applied as the
//! Euler transition's std ([`Sigma::EulerPerRow`]), so a warm-up's constant keeps the scale the
//! head applied. Arm R always runs ReinFlow's transition; the setting does not apply to it.

use std::collections::HashMap;

use policy::Sigma;
use serde::{Deserialize, Serialize};
use tch::Tensor;

use crate::arm::{Arm, ArmError, StepView, UpdateView};
use crate::kind::ArmKind;

/// `arm.transition`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Transition {
    /// σ is the Flow-SDE level (paper §3.1; the LIBERO campaign).
    #[default]
    FlowSde,
    /// σ is the std around the Euler step, as ReinFlow's noise (the ReinFlow re-run).
    Euler,
}

impl Transition {
    pub fn is_flow_sde(&self) -> bool {
        *self == Transition::FlowSde
    }
}

/// Arm F or K with its per-row σ applied as the Euler transition's std.
pub struct OnEuler {
    inner: Box<dyn Arm>,
}

impl OnEuler {
    pub fn new(inner: Box<dyn Arm>) -> OnEuler {
        OnEuler { inner }
    }
}

/// The inner arm's per-row level as the Euler std; a learned σ passes unchanged.
fn on_euler(sigma: Sigma) -> Sigma {
    match sigma {
        Sigma::PerRow(t) => Sigma::EulerPerRow(t),
        other => other,
    }
}

impl Arm for OnEuler {
    fn kind(&self) -> ArmKind {
        self.inner.kind()
    }
    fn begin_buffer(&mut self, iteration: u64, slots: usize) -> Sigma {
        on_euler(self.inner.begin_buffer(iteration, slots))
    }
    fn observe(&mut self, step: StepView) -> Result<Sigma, ArmError> {
        self.inner.observe(step).map(on_euler)
    }
    fn update(&mut self, batch: UpdateView) -> Result<(), ArmError> {
        self.inner.update(batch)
    }
    fn applied_sigma(&mut self, iteration: u64, mean: f64) -> Result<(), ArmError> {
        self.inner.applied_sigma(iteration, mean)
    }
    fn set_constant(&mut self, sigma: f64) -> Result<(), ArmError> {
        self.inner.set_constant(sigma)
    }
    fn take_log(&mut self) -> serde_json::Map<String, serde_json::Value> {
        self.inner.take_log()
    }
    fn model_tensors(&self) -> Vec<(String, Tensor)> {
        self.inner.model_tensors()
    }
    fn state_tensors(&self) -> Vec<(String, Tensor)> {
        self.inner.state_tensors()
    }
    fn load(
        &mut self,
        model: &HashMap<String, Tensor>,
        state: &HashMap<String, Tensor>,
    ) -> Result<(), ArmError> {
        self.inner.load(model, state)
    }
}
