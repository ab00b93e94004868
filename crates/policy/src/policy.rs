//! The flow-matching policy: instruction-conditioned velocity field, stochastic sampling with
//! exact log-densities (Flow-SDE under a per-row σ, ReinFlow's learned per-element noise under
//! arm R), value head on detached features, and the learned noise head.
//!
//! One sample, end to end: `prefix` embeds the (normalised) observation with the frozen
//! instruction embedding; `sample` integrates the chunk from noise (t = 1) to action (t = 0) in
//! K Gaussian steps (`chain::transitions`), keeping the whole chain; `evaluate` replays a stored chain through the same
//! transitions to recompute its log-density with the current weights (the PPO ratio's numerator).

use rand_chacha::ChaCha8Rng;
use tch::{nn, Kind, Tensor};

use crate::chain::{pad_rows, step_logprob, step_mask, transitions, ChainOut, Mask, Transitions};
use crate::config::{FlowKind, PolicyConfig};
use crate::error::{expect_shape, PolicyError, Result};
use crate::heads::{NoiseHead, ValueHead};
use crate::instr::InstructionEncoder;
use crate::layers::{frozen_from, Activation, Mlp};
use crate::net::{MlpVelocity, PreparedSteps, VelocityNet};
use crate::sde::{ode_step, Grid, StepTable};
use crate::shortcut::{self, ShortcutVelocity};
use crate::sigma::Sigma;

/// A sampled action chunk with everything needed to recompute its log-density.
#[derive(Debug)]
pub struct Sample {
    /// `[B, K+1, C, D]`: `chain[:, 0]` is the initial noise at t = 1, `chain[:, K]` the action.
    pub chain: Tensor,
    /// `[B]`: log-density of the chain over the executed slice.
    pub logprob: Tensor,
    /// `[B, K]`: per-step log-densities (zero at deterministic steps).
    pub step_logprob: Tensor,
    /// σ applied at each step (zero at deterministic steps): `[B, K]`, the rows' Flow-SDE level
    /// (arms F/K), or `[B, K, C, D]`, the noise head's std per element (arm R).
    pub sigma: Tensor,
    /// `[B]`: PPO critic value.
    pub value: Tensor,
    /// `[B, F]`: controller features (last denoising step).
    pub features: Tensor,
}

impl Sample {
    /// The action chunk `[B, C, D]`.
    pub fn action(&self) -> Tensor {
        let k = self.chain.size()[1] - 1;
        self.chain.select(1, k)
    }
}

/// A stored chain replayed under the current weights.
#[derive(Debug)]
pub struct Evaluation {
    pub logprob: Tensor,
    pub step_logprob: Tensor,
    pub sigma: Tensor,
    pub value: Tensor,
    pub features: Tensor,
}

/// The policy. Variables (stable names, see docs/checkpoints.md): `instr.embed` and
/// `norm.obs_mean`/`norm.obs_std` (frozen), `obs.*` (prefix encoder), `trunk.*` and `head.*`
/// (velocity field), `value.*` (PPO critic), `noise.*` (learned noise head).
#[derive(Debug)]
pub struct FlowPolicy {
    pub cfg: PolicyConfig,
    pub instr: InstructionEncoder,
    pub obs_mean: Tensor,
    pub obs_std: Tensor,
    pub obs_enc: Mlp,
    pub net: Box<dyn VelocityNet>,
    pub value: ValueHead,
    pub noise: NoiseHead,
    grid: Grid,
    steps: StepTable,
}

enum ChainInput<'a> {
    /// Draw a new chain from these standard normals `[b, K+1, C, D]`.
    Draw(&'a Tensor),
    /// Replay this stored chain `[b, K+1, C, D]`.
    Replay(&'a Tensor),
}

impl ChainInput<'_> {
    fn rows(&self) -> &Tensor {
        match self {
            ChainInput::Draw(t) | ChainInput::Replay(t) => t,
        }
    }
    fn with<'b>(&self, t: &'b Tensor) -> ChainInput<'b> {
        match self {
            ChainInput::Draw(_) => ChainInput::Draw(t),
            ChainInput::Replay(_) => ChainInput::Replay(t),
        }
    }
}

/// Mean over the unpadded chunk steps (`mask` `[B, C]`) of the squared error averaged over
/// the action width.
fn masked_mse(v: &Tensor, target: &Tensor, mask: &Tensor) -> Tensor {
    let per_step = (v - target)
        .square()
        .mean_dim([2i64].as_slice(), false, Kind::Float);
    (per_step * mask).sum(Kind::Float) / mask.sum(Kind::Float).clamp_min(1.0)
}

impl FlowPolicy {
    /// Builds a freshly initialised policy under `root`; every initial value comes from `rng`.
    pub fn new(root: &nn::Path, cfg: &PolicyConfig, rng: &mut ChaCha8Rng) -> Result<Self> {
        cfg.validate()?;
        let instr = InstructionEncoder::new(root / "instr", cfg.instr_vocab, cfg.instr_dim, rng);
        let norm = root / "norm";
        let obs_mean = frozen_from(
            &norm,
            "obs_mean",
            &[cfg.obs_dim as i64],
            &vec![0.0; cfg.obs_dim],
        );
        let obs_std = frozen_from(
            &norm,
            "obs_std",
            &[cfg.obs_dim as i64],
            &vec![1.0; cfg.obs_dim],
        );
        let obs_enc = Mlp::new(
            root / "obs",
            &[
                (cfg.obs_dim + cfg.instr_dim) as i64,
                cfg.prefix_dim as i64,
                cfg.prefix_dim as i64,
            ],
            Activation::Silu,
            true,
            rng,
        );
        let net: Box<dyn VelocityNet> = match cfg.flow {
            FlowKind::Reflow => Box::new(MlpVelocity::new(root, cfg, rng)),
            FlowKind::Shortcut => Box::new(ShortcutVelocity::new(root, cfg, rng)),
        };
        let value = ValueHead::new(root / "value", net.feature_dim(), &cfg.value_hidden, rng);
        let noise = NoiseHead::new(
            root / "noise",
            cfg.denoise_steps,
            cfg.prefix_dim,
            cfg.chunk,
            cfg.pad_dim,
            &cfg.noise,
            rng,
        );
        Ok(FlowPolicy {
            cfg: cfg.clone(),
            instr,
            obs_mean,
            obs_std,
            obs_enc,
            net,
            value,
            noise,
            grid: Grid::new(cfg.denoise_steps),
            steps: StepTable::of_grid(Grid::new(cfg.denoise_steps)),
        })
    }

    pub fn grid(&self) -> Grid {
        self.grid
    }

    /// Sets the frozen observation normaliser (from the demonstrations' statistics).
    pub fn set_obs_normalizer(&mut self, mean: &[f32], std: &[f32]) -> Result<()> {
        let n = self.cfg.obs_dim;
        if mean.len() != n || std.len() != n {
            return Err(PolicyError::Shape {
                op: "set_obs_normalizer",
                expected: vec![n as i64],
                got: vec![mean.len() as i64, std.len() as i64],
            });
        }
        if std.iter().any(|s| !(s.is_finite() && *s > 0.0)) || mean.iter().any(|m| !m.is_finite()) {
            return Err(PolicyError::Invalid {
                op: "set_obs_normalizer",
                reason: "needs finite mean and std > 0".into(),
            });
        }
        let kind = self.obs_mean.kind();
        tch::no_grad(|| {
            self.obs_mean.copy_(&Tensor::from_slice(mean).to_kind(kind));
            self.obs_std.copy_(&Tensor::from_slice(std).to_kind(kind));
        });
        Ok(())
    }

    /// Instruction embeddings `[n, E]` (frozen encoder).
    pub fn encode_instructions(&self, instructions: &[String]) -> Tensor {
        self.instr.encode(instructions)
    }

    /// The pooled observation/instruction embedding `[B, P]` (f32) that conditions the velocity
    /// field and feeds the noise head.
    pub fn prefix(&self, obs: &Tensor, instr: &Tensor) -> Tensor {
        let kind = self.obs_mean.kind();
        let o = ((obs.to_kind(kind) - &self.obs_mean) / &self.obs_std).to_kind(Kind::Float);
        let input = Tensor::cat(&[o, instr.to_kind(Kind::Float)], 1).to_kind(self.obs_enc_kind());
        self.obs_enc.forward(&input).to_kind(Kind::Float)
    }

    fn obs_enc_kind(&self) -> Kind {
        self.obs_enc.layers[0].weight.kind()
    }

    fn chunk_shape(&self, b: i64) -> [i64; 4] {
        let c = &self.cfg;
        [
            b,
            c.denoise_steps as i64 + 1,
            c.chunk as i64,
            c.pad_dim as i64,
        ]
    }

    fn check_inputs(&self, op: &'static str, obs: &Tensor, instr: &Tensor) -> Result<i64> {
        let b = obs.size().first().copied().unwrap_or(0);
        if b == 0 {
            return Err(PolicyError::Invalid {
                op,
                reason: "empty batch".into(),
            });
        }
        expect_shape(op, obs, &[b, self.cfg.obs_dim as i64])?;
        expect_shape(op, instr, &[b, self.cfg.instr_dim as i64])?;
        Ok(b)
    }

    /// The stochastic steps (`chain::step_mask` under this policy's mode).
    fn step_mask(&self, op: &'static str, b: i64, stoch_step: Option<&Tensor>) -> Result<Mask> {
        step_mask(
            op,
            self.cfg.logprob,
            self.cfg.denoise_steps as i64,
            b,
            stoch_step,
        )
    }

    /// The K transitions of these rows (`chain::transitions`: Flow-SDE under per-row levels,
    /// a per-row std or the noise head's per-element std around the Euler mean otherwise).
    fn transitions(&self, prefix: &Tensor, sigma: &Sigma, mask: &Mask) -> Transitions {
        let k = self.cfg.denoise_steps as i64;
        transitions(&self.steps, &self.noise, k, prefix, sigma, mask)
    }

    fn step_logprob(&self, next: &Tensor, mean: &Tensor, std: &Tensor, mask: &Mask) -> Tensor {
        let (h, d) = (self.cfg.exec_steps as i64, self.cfg.act_dim as i64);
        step_logprob(next, mean, std, mask, h, d)
    }

    /// One block of rows through the K transitions one after the other (the sampler's
    /// geometry). The loop-invariant work — prefix, σ, the steps' coefficients and the velocity
    /// net's conditioning — is done before the loop; each step is the per-step net pass and the
    /// affine transition.
    fn run_block(
        &self,
        obs: &Tensor,
        instr: &Tensor,
        sigma: &Sigma,
        mask: &Mask,
        input: ChainInput,
        prepared: Option<&dyn PreparedSteps>,
    ) -> ChainOut {
        let k = self.cfg.denoise_steps as i64;
        let prefix = self.prefix(obs, instr);
        let tr = self.transitions(&prefix, sigma, mask);
        // Step i's coefficients (`[B, 1, 1]`; the std `[B, C, D]` under arm R), conditioning and
        // stored rows, split off once: the loop then runs the net pass and the affine transition
        // only (views, not copies; a 16-row call is bound by per-operation overhead).
        let steps = |c: &Tensor| c.tr().contiguous().unsqueeze(-1).unsqueeze(-1).unbind(0);
        let (alpha, beta) = (steps(&tr.alpha), steps(&tr.beta));
        let std = tr.std.transpose(0, 1).contiguous().unbind(0);
        let cond = self.net.condition(&prefix).step_major().unbind(0);
        let stored = input.rows().unbind(1);
        let k_us = k as usize;
        let mut states = Vec::with_capacity(k_us + 1);
        let mut means = Vec::with_capacity(k_us);
        let mut x = stored[0].shallow_clone();
        let mut feats = None;
        for i in 0..k_us {
            let (v, h) = match prepared {
                Some(p) => p.forward_conditioned(&x, &cond[i]),
                None => self.net.forward_conditioned(&x, &cond[i]),
            };
            // mean = α·x + β·v (the Flow-SDE step, sde::StepTable; the Euler step under arm R and
            // `Sigma::EulerPerRow`)
            let mean = (v * &beta[i]).addcmul(&x, &alpha[i]);
            let next = match &input {
                ChainInput::Draw(_) => mean.addcmul(&std[i], &stored[i + 1]),
                ChainInput::Replay(_) => stored[i + 1].shallow_clone(),
            };
            means.push(mean);
            states.push(x);
            x = next;
            if i + 1 == k_us {
                feats = Some(h);
            }
        }
        states.push(x);
        let chain = Tensor::stack(&states, 1);
        let mean = Tensor::stack(&means, 1);
        let step_logprob = self.step_logprob(&chain.narrow(1, 1, k), &mean, &tr.std, mask);
        let features = feats.expect("K ≥ 2").to_kind(Kind::Float);
        ChainOut {
            value: self.value.forward(&features),
            chain,
            step_logprob,
            sigma: tr.sigma,
            features,
        }
    }

    /// Splits rows into blocks of exactly `block_rows` (padding the last), runs each, joins.
    fn blocked(
        &self,
        obs: &Tensor,
        instr: &Tensor,
        sigma: &Sigma,
        mask: &Mask,
        input: ChainInput,
    ) -> ChainOut {
        let r = self.cfg.block_rows as i64;
        let b = obs.size()[0];
        // The sampler's blocks share the weights' per-call preparation; a replay (which may
        // record gradients) runs the plain pass.
        let prepared = match input {
            ChainInput::Draw(_) => self.net.prepare_steps(r),
            ChainInput::Replay(_) => None,
        };
        let mut outs = Vec::with_capacity(((b + r - 1) / r) as usize);
        let mut start = 0;
        while start < b {
            let len = r.min(b - start);
            let sl = |t: &Tensor| pad_rows(&t.narrow(0, start, len), r);
            let s_rows = sigma.map_rows(sl);
            let rows = sl(input.rows());
            let m = match mask {
                Mask::All => Mask::All,
                Mask::Steps(m) => Mask::Steps(sl(m)),
            };
            let o = self.run_block(
                &sl(obs),
                &sl(instr),
                &s_rows,
                &m,
                input.with(&rows),
                prepared.as_deref(),
            );
            outs.push(o.cut(len, r));
            start += len;
        }
        ChainOut::cat(outs)
    }

    /// Checks the inputs shared by `sample` and the replays (`ops`: the op, then the names of
    /// its chain and σ inputs in errors); returns the rows and the mask.
    fn check_chain_inputs(
        &self,
        ops: [&'static str; 3],
        obs: &Tensor,
        instr: &Tensor,
        chain: &Tensor,
        sigma: &Sigma,
        stoch_step: Option<&Tensor>,
    ) -> Result<(i64, Mask)> {
        let [op, chain_op, sigma_op] = ops;
        let b = self.check_inputs(op, obs, instr)?;
        expect_shape(chain_op, chain, &self.chunk_shape(b))?;
        if let Some(s) = sigma.levels() {
            expect_shape(sigma_op, s, &[b])?;
        }
        Ok((b, self.step_mask(op, b, stoch_step)?))
    }

    /// Samples action chunks by Flow-SDE integration. `noise` holds standard normals
    /// `[B, K+1, C, D]` drawn by the caller's seeded generator (`noise[:, 0]` starts the chain);
    /// `stoch_step` (`[B]`, `single` mode only) picks each row's stochastic step. Rows run in
    /// blocks of exactly `block_rows`, so a row's numbers do not depend on the others (scans
    /// are the same whatever the number of environments or threads). No gradient is recorded.
    pub fn sample(
        &self,
        obs: &Tensor,
        instr: &Tensor,
        sigma: &Sigma,
        noise: &Tensor,
        stoch_step: Option<&Tensor>,
    ) -> Result<Sample> {
        let (_, mask) = self.check_chain_inputs(
            ["sample", "sample noise", "sample sigma"],
            obs,
            instr,
            noise,
            sigma,
            stoch_step,
        )?;
        let o = tch::no_grad(|| self.blocked(obs, instr, sigma, &mask, ChainInput::Draw(noise)));
        let (chain, e) = o.split();
        Ok(Sample {
            chain,
            logprob: e.logprob,
            step_logprob: e.step_logprob,
            sigma: e.sigma,
            value: e.value,
            features: e.features,
        })
    }

    /// Replays stored chains under the current weights in the update's geometry: all rows and
    /// all K steps as one `[B·K]`-row pass through the velocity net (the chain is stored, so
    /// the K evaluations are independent). Equal to [`FlowPolicy::replay_blocked`] up to
    /// rounding; the caller's batch is the numeric geometry.
    pub fn evaluate(
        &self,
        obs: &Tensor,
        instr: &Tensor,
        chain: &Tensor,
        sigma: &Sigma,
        stoch_step: Option<&Tensor>,
    ) -> Result<Evaluation> {
        let (b, mask) = self.check_chain_inputs(
            ["evaluate", "evaluate chain", "evaluate sigma"],
            obs,
            instr,
            chain,
            sigma,
            stoch_step,
        )?;
        let c = &self.cfg;
        let k = c.denoise_steps as i64;
        let prefix = self.prefix(obs, instr);
        let tr = self.transitions(&prefix, sigma, &mask);
        let cond = self.net.condition(&prefix).row_major();
        let x = chain.narrow(1, 0, k);
        let (v, h) = self
            .net
            .forward_conditioned(&x.reshape([b * k, c.chunk as i64, -1]), &cond);
        let col = |t: &Tensor| t.unsqueeze(-1).unsqueeze(-1);
        // mean = α·x + β·v for all K steps at once (sde::StepTable; the Euler step under arm R
        // and `Sigma::EulerPerRow`)
        let mean = v.view([b, k, c.chunk as i64, -1]) * col(&tr.beta) + x * col(&tr.alpha);
        let step_logprob = self.step_logprob(&chain.narrow(1, 1, k), &mean, &tr.std, &mask);
        let features = h.view([b, k, -1]).select(1, k - 1).to_kind(Kind::Float);
        Ok(Evaluation {
            logprob: step_logprob.sum_dim_intlist([1i64].as_slice(), false, Kind::Float),
            step_logprob,
            sigma: tr.sigma,
            value: self.value.forward(&features),
            features,
        })
    }

    /// Replays stored chains in the sampler's geometry (blocks of `block_rows`, the K steps one
    /// after the other): bit-identical to what [`FlowPolicy::sample`] recorded for them.
    pub fn replay_blocked(
        &self,
        obs: &Tensor,
        instr: &Tensor,
        chain: &Tensor,
        sigma: &Sigma,
        stoch_step: Option<&Tensor>,
    ) -> Result<Evaluation> {
        let (_, mask) = self.check_chain_inputs(
            [
                "replay_blocked",
                "replay_blocked chain",
                "replay_blocked sigma",
            ],
            obs,
            instr,
            chain,
            sigma,
            stoch_step,
        )?;
        let o = self.blocked(obs, instr, sigma, &mask, ChainInput::Replay(chain));
        Ok(o.split().1)
    }

    /// Deterministic (ODE) integration from `x1` (`[B, C, D]`) — offered for completeness; the
    /// rulers of this project always use the SDE sampler.
    pub fn sample_ode(&self, obs: &Tensor, instr: &Tensor, x1: &Tensor) -> Result<Tensor> {
        let b = self.check_inputs("sample_ode", obs, instr)?;
        expect_shape(
            "sample_ode x1",
            x1,
            &[b, self.cfg.chunk as i64, self.cfg.pad_dim as i64],
        )?;
        let prefix = self.prefix(obs, instr);
        let mut x = x1.shallow_clone();
        for i in 0..self.cfg.denoise_steps {
            let tt = Tensor::full([b], self.grid.t(i), (Kind::Float, tch::Device::Cpu));
            let (v, _) = self.net.forward(&x, &tt, &prefix);
            x = ode_step(&x, &v, self.grid.delta());
        }
        Ok(x)
    }

    /// Flow-matching loss for behaviour cloning: `x_t = t·ε + (1−t)·a`, target `u = ε − a`,
    /// mean squared error over the unpadded chunk steps (`mask` `[B, C]`, 1 = real step).
    pub fn bc_loss(
        &self,
        obs: &Tensor,
        instr: &Tensor,
        actions: &Tensor,
        mask: &Tensor,
        t: &Tensor,
        eps: &Tensor,
    ) -> Result<Tensor> {
        if self.cfg.flow == FlowKind::Shortcut {
            return Err(PolicyError::Invalid {
                op: "bc_loss",
                reason: "a ShortCut policy trains by shortcut_loss (it needs the \
                         self-consistency draws)"
                    .into(),
            });
        }
        self.check_bc_inputs("bc_loss", obs, instr, actions, mask, t, eps)?;
        let tb = t.view([-1, 1, 1]);
        let x_t = eps * &tb + actions * (1.0 - &tb);
        let u = eps - actions;
        let prefix = self.prefix(obs, instr);
        let (v, _) = self.net.forward(&x_t, t, &prefix);
        Ok(masked_mse(&v, &u, mask))
    }

    /// The ShortCut flow's loss (see [`crate::shortcut`]): flow matching at `d = 0` on the rows
    /// past `draws.rows`, self-consistency at the drawn `(t, d)` on the first `draws.rows`;
    /// mean squared error over the unpadded chunk steps as in [`FlowPolicy::bc_loss`].
    #[allow(clippy::too_many_arguments)]
    pub fn shortcut_loss(
        &self,
        obs: &Tensor,
        instr: &Tensor,
        actions: &Tensor,
        mask: &Tensor,
        t: &Tensor,
        eps: &Tensor,
        draws: &shortcut::Draws,
    ) -> Result<Tensor> {
        if self.cfg.flow != FlowKind::Shortcut {
            return Err(PolicyError::Invalid {
                op: "shortcut_loss",
                reason: "the policy is not a ShortCut flow (policy.flow = reflow)".into(),
            });
        }
        let b = self.check_bc_inputs("shortcut_loss", obs, instr, actions, mask, t, eps)?;
        if draws.rows > b {
            return Err(PolicyError::Invalid {
                op: "shortcut_loss",
                reason: format!("{} self-consistency rows in a batch of {b}", draws.rows),
            });
        }
        let prefix = self.prefix(obs, instr);
        let (x_t, t_all, d_all, target) =
            shortcut::targets(self.net.as_ref(), &prefix, actions, eps, t, draws);
        let (v, _) = self.net.forward_step(&x_t, &t_all, &d_all, &prefix);
        Ok(masked_mse(&v, &target, mask))
    }

    #[allow(clippy::too_many_arguments)]
    fn check_bc_inputs(
        &self,
        op: &'static str,
        obs: &Tensor,
        instr: &Tensor,
        actions: &Tensor,
        mask: &Tensor,
        t: &Tensor,
        eps: &Tensor,
    ) -> Result<i64> {
        let b = self.check_inputs(op, obs, instr)?;
        let shape = [b, self.cfg.chunk as i64, self.cfg.pad_dim as i64];
        expect_shape(op, actions, &shape)?;
        expect_shape(op, eps, &shape)?;
        expect_shape(op, mask, &[b, self.cfg.chunk as i64])?;
        expect_shape(op, t, &[b])?;
        Ok(b)
    }

    /// Trainable parameter count of the learned noise head (arm R).
    pub fn noise_head_params(&self) -> i64 {
        self.noise.num_params()
    }
}
