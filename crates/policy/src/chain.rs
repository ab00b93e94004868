//! The parts of a Flow-SDE chain that do not depend on the velocity network: which steps are
//! stochastic (`joint`/`single`), σ per row and step (a [`crate::Sigma`]'s levels or the noise
//! head's), the per-step log-densities over the executed slice, and the row padding of the
//! sampler's blocks. Every policy class (the MLP [`crate::FlowPolicy`], SmolVLA) samples and replays
//! through these, over the step arithmetic of [`crate::sde`].

use tch::{Kind, Tensor};

use crate::config::LogProbMode;
use crate::error::{expect_shape, PolicyError, Result};
use crate::heads::NoiseHead;
use crate::policy::Evaluation;
use crate::sde::gaussian_logp;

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

/// σ `[B, K]` at each step (zero at deterministic steps): the rows' own level (arms F/K) or
/// the learned noise head's on the pooled `prefix` `[B, P]` (arm R, with gradient).
pub fn step_sigma(
    noise: &NoiseHead,
    k: i64,
    prefix: &Tensor,
    sigma_rows: Option<&Tensor>,
    mask: &Mask,
) -> Tensor {
    let sigma = match sigma_rows {
        Some(s) => s
            .to_kind(Kind::Float)
            .unsqueeze(1)
            .expand([prefix.size()[0], k], false),
        None => noise.forward(prefix),
    };
    match mask {
        Mask::All => sigma.contiguous(),
        Mask::Steps(m) => sigma * m,
    }
}

/// Log-densities `[B, K]` of the steps `x_{i+1}` (`next`, `[B, K, C, D]`) under their means
/// `[B, K, C, D]` and stds `[B, K]`, over the executed slice `h × d`; deterministic steps
/// count 0.
pub fn step_logprob(
    next: &Tensor,
    mean: &Tensor,
    std: &Tensor,
    mask: &Mask,
    h: i64,
    d: i64,
) -> Tensor {
    let std4 = |s: &Tensor| s.unsqueeze(-1).unsqueeze(-1);
    match mask {
        Mask::All => gaussian_logp(next, mean, &std4(std), h, d),
        Mask::Steps(m) => {
            // Deterministic steps (σ = 0) carry no density: evaluate them at std 1 and mask.
            let std = std.where_self(&m.gt(0.0), &std.ones_like());
            gaussian_logp(next, mean, &std4(&std), h, d) * m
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
