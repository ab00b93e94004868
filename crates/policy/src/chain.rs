//! The parts of a chain that do not depend on the velocity network: which steps are stochastic
//! (`joint`/`single`), the K Gaussian transitions (Flow-SDE under a [`crate::Sigma`]'s per-row
//! levels, ReinFlow's Euler mean with a per-row std or the noise head's per-element std), the
//! per-step log-densities over the executed slice, and the row padding of the sampler's blocks.
//! Every policy class (the MLP [`crate::FlowPolicy`], SmolVLA) samples and replays through
//! these, over the step arithmetic of [`crate::sde`].

use tch::{Kind, Tensor};

use crate::config::LogProbMode;
use crate::error::{expect_shape, PolicyError, Result};
use crate::heads::NoiseHead;
use crate::policy::Evaluation;
use crate::sde::{gaussian_logp, StepTable};
use crate::sigma::Sigma;

/// Which denoising steps are stochastic.
pub enum Mask {
    /// All K (`joint` mode).
    All,
    /// `[B, K]`, 1 at each row's stochastic step (`single` mode).
    Steps(Tensor),
}

impl Mask {
    /// The mask of rows `start..start+len`, padded to `rows` like the inputs.
    pub fn block(&self, start: i64, len: i64, rows: i64) -> Mask {
        match self {
            Mask::All => Mask::All,
            Mask::Steps(m) => Mask::Steps(pad_rows(&m.narrow(0, start, len), rows)),
        }
    }
}

/// The stochastic steps of `b` rows over `k` steps: all of them in `joint` mode, the one-hot
/// `[B, K]` mask of `stoch_step` in `single` mode.
pub fn step_mask(
    op: &'static str,
    mode: LogProbMode,
    k: i64,
    b: i64,
    stoch_step: Option<&Tensor>,
) -> Result<Mask> {
    match (mode, stoch_step) {
        (LogProbMode::Joint, _) => Ok(Mask::All),
        (LogProbMode::Single, Some(idx)) => {
            expect_shape(op, idx, &[b])?;
            let idx = idx.to_kind(Kind::Int64);
            let (lo, hi) = (idx.min().int64_value(&[]), idx.max().int64_value(&[]));
            if lo < 0 || hi >= k {
                return Err(PolicyError::Invalid {
                    op,
                    reason: format!("stochastic step {lo}..{hi} outside 0..{k}"),
                });
            }
            Ok(Mask::Steps(idx.one_hot(k).to_kind(Kind::Float)))
        }
        (LogProbMode::Single, None) => Err(PolicyError::Invalid {
            op,
            reason: "logprob=single needs a stochastic step per row".into(),
        }),
    }
}

/// The K Gaussian transitions of a block of rows: step i maps `x_i` to
/// `x_{i+1} ~ N(α·x_i + β·v_i, std²)`, coefficients `[B, K]` each.
pub struct Transitions {
    pub alpha: Tensor,
    pub beta: Tensor,
    /// `[B, K, 1, 1]` (one std per row and step, broadcast over the chunk: arms F/K) or
    /// `[B, K, C, D]` (one per element: arm R). Zero at deterministic steps.
    pub std: Tensor,
    /// σ as applied, for the sample's record: the rows' level `[B, K]` (arms F/K), or
    /// the noise head's per-element std `[B, K, C, D]` (arm R). Zero at deterministic steps.
    pub sigma: Tensor,
}

/// The transitions of `k` steps (zero std at deterministic steps, `mask`), by `sigma`'s variant:
/// - [`Sigma::PerRow`] (`[B]`, arms F/K): the Flow-SDE step of [`StepTable::coefficients`]
///   (paper §3.1), its std `σ·sqrt(t/(1−t))·sqrt(Δ)` per row;
/// - [`Sigma::EulerPerRow`] (`[B]`, arms F/K in the ReinFlow re-run): ReinFlow's transition with
///   a constant std, the deterministic Euler step `x − Δ·v` as mean (α = 1, β = −Δ) and the
///   row's σ as the std itself;
/// - [`Sigma::Learned`] (arm R): ReinFlow's transition, the Euler mean and the learned noise
///   head's σ on the pooled `prefix` `[B, P]`, one per step and chunk element, as the std
///   itself (with gradient).
pub fn transitions(
    steps: &StepTable,
    noise: &NoiseHead,
    k: i64,
    prefix: &Tensor,
    sigma: &Sigma,
    mask: &Mask,
) -> Transitions {
    let b = prefix.size()[0];
    let opts = (Kind::Float, prefix.device());
    // The Euler step's coefficients, shared by ReinFlow's two transitions.
    let euler = |std: Tensor, sigma: Tensor| Transitions {
        alpha: Tensor::ones([b, k], opts),
        beta: Tensor::full([b, k], -steps.delta(), opts),
        std,
        sigma,
    };
    // One level per row, repeated over the steps and zeroed at the deterministic ones.
    let per_step = |s: &Tensor| {
        let s = s.to_kind(Kind::Float).unsqueeze(1).expand([b, k], false);
        match mask {
            Mask::All => s.contiguous(),
            Mask::Steps(m) => s * m,
        }
    };
    match sigma {
        Sigma::PerRow(s) => {
            let sigma = per_step(s);
            let co = steps.coefficients(&sigma);
            Transitions {
                alpha: co.alpha,
                beta: co.beta,
                std: co.std.unsqueeze(-1).unsqueeze(-1),
                sigma,
            }
        }
        Sigma::EulerPerRow(s) => {
            let sigma = per_step(s);
            euler(sigma.unsqueeze(-1).unsqueeze(-1), sigma)
        }
        Sigma::Learned => {
            let s = noise.forward(prefix);
            let sigma = match mask {
                Mask::All => s,
                Mask::Steps(m) => s * m.unsqueeze(-1).unsqueeze(-1),
            };
            euler(sigma.shallow_clone(), sigma)
        }
    }
}

/// Log-densities `[B, K]` of the steps `x_{i+1}` (`next`, `[B, K, C, D]`) under their means
/// `[B, K, C, D]` and stds (`[B, K, 1, 1]` or `[B, K, C, D]`, [`Transitions::std`]), over the
/// executed slice `h × d`; deterministic steps count 0.
pub fn step_logprob(
    next: &Tensor,
    mean: &Tensor,
    std: &Tensor,
    mask: &Mask,
    h: i64,
    d: i64,
) -> Tensor {
    match mask {
        Mask::All => gaussian_logp(next, mean, std, h, d),
        Mask::Steps(m) => {
            // Deterministic steps (σ = 0) carry no density: evaluate them at std 1 and mask.
            let on = m.gt(0.0).unsqueeze(-1).unsqueeze(-1);
            let std = std.where_self(&on, &std.ones_like());
            gaussian_logp(next, mean, &std, h, d) * m
        }
    }
}

/// Pads `t` along dim 0 to `rows` by repeating its last row.
pub fn pad_rows(t: &Tensor, rows: i64) -> Tensor {
    let n = t.size()[0];
    if n == rows {
        return t.shallow_clone();
    }
    let mut shape = t.size();
    shape[0] = rows - n;
    let last = t.narrow(0, n - 1, 1).expand(shape.as_slice(), false);
    Tensor::cat(&[t.shallow_clone(), last], 0)
}

/// The sampler's row blocks of `b` rows: `(start, len)` with blocks of exactly `rows` rows
/// (the last one padded by [`pad_rows`]).
pub fn blocks(b: i64, rows: i64) -> Vec<(i64, i64)> {
    let mut out = Vec::with_capacity(((b + rows - 1) / rows) as usize);
    let mut start = 0;
    while start < b {
        let len = rows.min(b - start);
        out.push((start, len));
        start += len;
    }
    out
}

/// What one block of rows (or a whole batch) yields: the chain and its scores.
pub struct ChainOut {
    pub chain: Tensor,
    pub step_logprob: Tensor,
    pub sigma: Tensor,
    pub value: Tensor,
    pub features: Tensor,
}

impl ChainOut {
    /// The first `len` of a block's `rows` rows (a padded last block cut back).
    pub fn cut(self, len: i64, rows: i64) -> ChainOut {
        let cut = |t: Tensor| if len == rows { t } else { t.narrow(0, 0, len) };
        ChainOut {
            chain: cut(self.chain),
            step_logprob: cut(self.step_logprob),
            sigma: cut(self.sigma),
            value: cut(self.value),
            features: cut(self.features),
        }
    }

    /// Blocks joined along the rows, in order.
    pub fn cat(mut outs: Vec<ChainOut>) -> ChainOut {
        if outs.len() == 1 {
            return outs.pop().expect("one block");
        }
        let cat = |f: &dyn Fn(&ChainOut) -> &Tensor| {
            Tensor::cat(&outs.iter().map(f).collect::<Vec<_>>(), 0)
        };
        ChainOut {
            chain: cat(&|o| &o.chain),
            step_logprob: cat(&|o| &o.step_logprob),
            sigma: cat(&|o| &o.sigma),
            value: cat(&|o| &o.value),
            features: cat(&|o| &o.features),
        }
    }

    /// The chain, and its evaluation (the log-density summed over the steps).
    pub fn split(self) -> (Tensor, Evaluation) {
        let logprob = self
            .step_logprob
            .sum_dim_intlist([1i64].as_slice(), false, Kind::Float);
        let e = Evaluation {
            logprob,
            step_logprob: self.step_logprob,
            sigma: self.sigma,
            value: self.value,
            features: self.features,
        };
        (self.chain, e)
    }
}
