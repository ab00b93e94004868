//! Flow matching over the cached prefix: Euler sampling (LeRobot's `sample_actions` /
//! `euler_integrate`) and the behaviour-cloning loss (`VLAFlowMatching.forward`), written
//! against [`PrefixVelocity`] so that any velocity model with a prefix cache fits.
//!
//! Convention (LeRobot/openpi, docs/training.md): x_t = t·ε + (1−t)·a, target u = ε − a, t = 1
//! is noise, t = 0 the action; K Euler steps from t = 1 with dt = −1/K.

use tch::{Kind, Tensor};

use crate::error::{expect_shape, Result};
use crate::model::{PrefixCache, PrefixInputs, SmolVla, Velocity};

/// A velocity field conditioned on an observation prefix that is encoded once and reused for
/// every denoising step (SmolVLA's K/V cache; the MLP policy's pooled prefix vector).
pub trait PrefixVelocity {
    type Prefix;
    /// `x` `[B, C, D]`, `t` `[B]` → velocity `[B, C, D]` and hidden features `[B, C, F]`.
    fn velocity(&self, x: &Tensor, t: &Tensor, prefix: &Self::Prefix) -> Result<Velocity>;
    /// `[B, W]`: the pooled prefix features (value and noise heads).
    fn pooled(&self, prefix: &Self::Prefix) -> Tensor;
}

impl PrefixVelocity for SmolVla {
    type Prefix = PrefixCache;
    fn velocity(&self, x: &Tensor, t: &Tensor, prefix: &PrefixCache) -> Result<Velocity> {
        SmolVla::velocity(self, x, t, prefix)
    }
    fn pooled(&self, prefix: &PrefixCache) -> Tensor {
        prefix.pooled.shallow_clone()
    }
}

/// An Euler trajectory.
#[derive(Debug)]
pub struct Trajectory {
    /// `[B, K+1, C, D]`: `xs[:, 0]` is the noise, `xs[:, K]` the action chunk.
    pub xs: Tensor,
    /// `[B, K, C, D]`: the velocity at each step.
    pub vs: Tensor,
    /// `[B, C, F]`: hidden features at the last step.
    pub hidden: Tensor,
}

impl Trajectory {
    pub fn actions(&self) -> Tensor {
        let k = self.xs.size()[1] - 1;
        self.xs.select(1, k)
    }
}

/// The time of step `i` of `k`, as LeRobot computes it (Python double `1 + i·(−1/k)`, then f32).
pub fn step_time(i: usize, k: usize) -> f64 {
    let dt = -1.0 / k as f64;
    1.0 + i as f64 * dt
}

/// Deterministic Euler integration from `noise` (t = 1) in `steps` steps: x ← x + dt·v.
pub fn sample_ode<M: PrefixVelocity>(
    model: &M,
    prefix: &M::Prefix,
    noise: &Tensor,
    steps: usize,
) -> Result<Trajectory> {
    let b = noise.size()[0];
    let dt = -1.0 / steps as f64;
    let mut x = noise.to_kind(Kind::Float);
    let (mut xs, mut vs) = (vec![x.shallow_clone()], Vec::new());
    let mut hidden = None;
    for i in 0..steps {
        let t = Tensor::full([b], step_time(i, steps), (Kind::Float, noise.device()));
        let out = model.velocity(&x, &t, prefix)?;
        x = &x + &out.v * dt;
        xs.push(x.shallow_clone());
        vs.push(out.v);
        hidden = Some(out.hidden);
    }
    Ok(Trajectory {
        xs: Tensor::stack(&xs, 1),
        vs: Tensor::stack(&vs, 1),
        hidden: hidden.expect("at least one step"),
    })
}

impl SmolVla {
    /// LeRobot's `sample_actions` from given noise `[B, C, D]`: prefix once, `num_steps` Euler
    /// steps over the cache.
    pub fn sample_actions(&self, inp: &PrefixInputs, noise: &Tensor) -> Result<Trajectory> {
        let b = inp.state.size()[0];
        let shape = [
            b,
            self.cfg.chunk_size as i64,
            self.cfg.max_action_dim as i64,
        ];
        expect_shape("noise", noise, &shape)?;
        let cache = self.encode_prefix(inp)?;
        sample_ode(self, &cache, noise, self.cfg.num_steps)
    }

    /// The flow-matching loss per element, `[B, C, D]`: (u − v(x_t, t))² with
    /// x_t = t·ε + (1−t)·a and u = ε − a (`VLAFlowMatching.forward`, before LeRobot slices off
    /// the padded action dims and averages).
    pub fn bc_losses(
        &self,
        inp: &PrefixInputs,
        actions: &Tensor,
        noise: &Tensor,
        time: &Tensor,
    ) -> Result<Tensor> {
        let cache = self.encode_prefix(inp)?;
        bc_losses_cached(self, &cache, actions, noise, time)
    }
}

/// [`SmolVla::bc_losses`] over an already encoded prefix.
pub fn bc_losses_cached<M: PrefixVelocity>(
    model: &M,
    prefix: &M::Prefix,
    actions: &Tensor,
    noise: &Tensor,
    time: &Tensor,
) -> Result<Tensor> {
    let shape = actions.size();
    expect_shape("bc noise", noise, &shape)?;
    expect_shape("bc time", time, &shape[..1])?;
    let t = time.to_kind(Kind::Float).view([-1, 1, 1]);
    let x_t = &t * noise + (1.0 - &t) * actions;
    let u = noise - actions;
    let v = model.velocity(&x_t, &time.to_kind(Kind::Float), prefix)?.v;
    Ok((u - v).square())
}
