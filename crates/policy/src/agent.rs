//! What the trainer needs from a policy class, whatever its velocity network: the MLP
//! [`FlowPolicy`] over state and a hashed instruction, or SmolVLA (crate `smolvla`) over camera
//! images, instruction token ids and state. Both sample Flow-SDE chains with their per-step
//! log-densities (paper §3.1), replay stored chains under the current weights (the PPO ratio's
//! numerator), give the behaviour-cloning loss, and carry the value and noise heads.

use tch::Tensor;

use crate::config::LogProbMode;
use crate::error::{PolicyError, Result};
use crate::heads::{NoiseHead, ValueHead};
use crate::policy::{Evaluation, FlowPolicy, Sample};
use crate::sigma::Sigma;

/// One batch of observations. A policy reads the parts it needs and names the missing ones in
/// its error.
#[derive(Debug)]
pub struct Observation {
    /// `[B, S]` proprioceptive state, not normalised (each policy normalises its own).
    pub state: Tensor,
    /// `[B, E]` instruction embeddings of the MLP policy's frozen encoder.
    pub instr: Option<Tensor>,
    /// Per camera `[B, 3, H, W]` float in [0, 1] (empty for state-only policies).
    pub images: Vec<Tensor>,
    /// Per camera `[B]` bool (false: the camera is absent for that row); empty = all present.
    pub image_masks: Vec<Tensor>,
    /// `[B, L]` int64 instruction token ids and their `[B, L]` bool attention mask.
    pub tokens: Option<(Tensor, Tensor)>,
}

impl Observation {
    /// The MLP policy's observation: state and instruction embeddings.
    pub fn state_instr(state: &Tensor, instr: &Tensor) -> Observation {
        Observation {
            state: state.shallow_clone(),
            instr: Some(instr.shallow_clone()),
            images: Vec::new(),
            image_masks: Vec::new(),
            tokens: None,
        }
    }

    /// Rows in the batch.
    pub fn rows(&self) -> i64 {
        self.state.size().first().copied().unwrap_or(0)
    }

    /// Rows `start..start+len` of every part (a micro-batch).
    pub fn narrow(&self, start: i64, len: i64) -> Observation {
        let n = |t: &Tensor| t.narrow(0, start, len);
        Observation {
            state: n(&self.state),
            instr: self.instr.as_ref().map(n),
            images: self.images.iter().map(n).collect(),
            image_masks: self.image_masks.iter().map(n).collect(),
            tokens: self.tokens.as_ref().map(|(t, m)| (n(t), n(m))),
        }
    }
}

/// The chain's geometry, as the trainer sizes its noise, buffers and masks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChainGeometry {
    /// Chunk length C.
    pub chunk: usize,
    /// Padded action width D.
    pub pad_dim: usize,
    /// Controlled action dims d ≤ D (the log-density's slice).
    pub act_dim: usize,
    /// Executed steps H ≤ C (the log-density's slice).
    pub exec_steps: usize,
    /// Denoising steps K; the noise of a sample is `[B, K+1, C, D]`.
    pub denoise_steps: usize,
    pub logprob: LogProbMode,
    /// Length of `Sample::features` (arm K's controller and the value head read them).
    pub feature_dim: usize,
}

impl ChainGeometry {
    /// `[b, K+1, C, D]`: the shape of a chain and of the standard normals that draw one.
    pub fn chain_shape(&self, b: i64) -> [i64; 4] {
        [
            b,
            self.denoise_steps as i64 + 1,
            self.chunk as i64,
            self.pad_dim as i64,
        ]
    }
}

/// A flow-matching policy PPO can train (implemented by [`FlowPolicy`] and by
/// `smolvla::VlaPolicy`). Shapes as in [`FlowPolicy::sample`] / [`FlowPolicy::evaluate`].
pub trait ChunkPolicy {
    fn geometry(&self) -> ChainGeometry;
    /// Flow-SDE sampling without gradient: `noise` `[B, K+1, C, D]` standard normals from the
    /// caller's generator, `stoch_step` `[B]` in `single` mode.
    fn sample(
        &self,
        obs: &Observation,
        sigma: &Sigma,
        noise: &Tensor,
        stoch_step: Option<&Tensor>,
    ) -> Result<Sample>;
    /// Replays stored chains `[B, K+1, C, D]` under the current weights, with gradient where
    /// parameters train (the update's geometry).
    fn evaluate(
        &self,
        obs: &Observation,
        chain: &Tensor,
        sigma: &Sigma,
        stoch_step: Option<&Tensor>,
    ) -> Result<Evaluation>;
    /// The flow-matching loss for demonstrations `actions` `[B, C, D]` with chunk mask `[B, C]`,
    /// times `t` `[B]` and noise `eps` `[B, C, D]`.
    fn bc_loss(
        &self,
        obs: &Observation,
        actions: &Tensor,
        mask: &Tensor,
        t: &Tensor,
        eps: &Tensor,
    ) -> Result<Tensor>;
    /// The PPO critic (reads `Sample::features` or the pooled prefix, detached).
    fn value_head(&self) -> &ValueHead;
    /// Arm R's learned noise head (reads the pooled prefix, detached).
    fn noise_head(&self) -> &NoiseHead;
}

fn instr<'a>(op: &'static str, obs: &'a Observation) -> Result<&'a Tensor> {
    obs.instr.as_ref().ok_or_else(|| PolicyError::Invalid {
        op,
        reason: "the MLP policy needs instruction embeddings (Observation::instr)".into(),
    })
}

impl ChunkPolicy for FlowPolicy {
    fn geometry(&self) -> ChainGeometry {
        let c = &self.cfg;
        ChainGeometry {
            chunk: c.chunk,
            pad_dim: c.pad_dim,
            act_dim: c.act_dim,
            exec_steps: c.exec_steps,
            denoise_steps: c.denoise_steps,
            logprob: c.logprob,
            feature_dim: self.net.feature_dim(),
        }
    }

    fn sample(
        &self,
        obs: &Observation,
        sigma: &Sigma,
        noise: &Tensor,
        stoch_step: Option<&Tensor>,
    ) -> Result<Sample> {
        let i = instr("sample", obs)?;
        FlowPolicy::sample(self, &obs.state, i, sigma, noise, stoch_step)
    }

    fn evaluate(
        &self,
        obs: &Observation,
        chain: &Tensor,
        sigma: &Sigma,
        stoch_step: Option<&Tensor>,
    ) -> Result<Evaluation> {
        let i = instr("evaluate", obs)?;
        FlowPolicy::evaluate(self, &obs.state, i, chain, sigma, stoch_step)
    }

    fn bc_loss(
        &self,
        obs: &Observation,
        actions: &Tensor,
        mask: &Tensor,
        t: &Tensor,
        eps: &Tensor,
    ) -> Result<Tensor> {
        let i = instr("bc_loss", obs)?;
        FlowPolicy::bc_loss(self, &obs.state, i, actions, mask, t, eps)
    }

    fn value_head(&self) -> &ValueHead {
        &self.value
    }

    fn noise_head(&self) -> &NoiseHead {
        &self.noise
    }
}
