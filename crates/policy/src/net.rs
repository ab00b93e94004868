//! The velocity field `v(x_t, t, o)`, behind a trait so that a transformer action expert can
//! replace the MLP without touching the sampler.

use rand_chacha::ChaCha8Rng;
use tch::{nn, Kind, Tensor};

use crate::config::PolicyConfig;
use crate::layers::{Activation, Linear, Mlp};

/// A velocity network over action chunks.
pub trait VelocityNet: Send + std::fmt::Debug {
    /// `x`: `[B, C, D]`, `t`: `[B]`, `prefix`: `[B, P]` (all f32) → (velocity `[B, C, D]`,
    /// features `[B, F]`), both f32. The features are the hidden vector at the input of the
    /// velocity output projection, averaged over chunk positions where the network has them:
    /// the vector the value heads and the controller read (paper §3.4: the last denoising step's feature vector).
    fn forward(&self, x: &Tensor, t: &Tensor, prefix: &Tensor) -> (Tensor, Tensor);
    /// Length F of the feature vector.
    fn feature_dim(&self) -> usize;
}

/// Sinusoidal embedding of `t ∈ [0, 1]` with periods spaced geometrically from 4e-3 to 4
/// (SmolVLA's choice), `[B] → [B, 2·freqs]`.
pub fn time_embedding(t: &Tensor, freqs: usize) -> Tensor {
    let (min_p, max_p) = (4e-3f64, 4.0f64);
    let scales: Vec<f32> = (0..freqs)
        .map(|i| {
            let frac = if freqs > 1 {
                i as f64 / (freqs - 1) as f64
            } else {
                0.0
            };
            let period = min_p * (max_p / min_p).powf(frac);
            (2.0 * std::f64::consts::PI / period) as f32
        })
        .collect();
    let scales = Tensor::from_slice(&scales).to_device(t.device());
    let arg = t.to_kind(Kind::Float).unsqueeze(1) * scales.unsqueeze(0);
    Tensor::cat(&[arg.sin(), arg.cos()], 1)
}

/// An MLP velocity field: `[x flattened ; time embedding ; prefix]` → SiLU trunk → output
/// projection. Its single hidden vector already pools the whole chunk (there are no positions
/// to average), so it is the feature vector as is.
#[derive(Debug)]
pub struct MlpVelocity {
    pub trunk: Mlp,
    pub head: Linear,
    chunk: i64,
    pad: i64,
    freqs: usize,
    hidden: usize,
    kind: Kind,
}

impl MlpVelocity {
    /// Variables under `trunk.` and `head.` of `root`, sized by the policy configuration.
    pub fn new(root: &nn::Path, cfg: &PolicyConfig, rng: &mut ChaCha8Rng) -> Self {
        let (chunk, pad) = (cfg.chunk, cfg.pad_dim);
        let input = (chunk * pad + 2 * cfg.time_freqs + cfg.prefix_dim) as i64;
        let mut widths = vec![input];
        widths.extend(std::iter::repeat_n(cfg.hidden as i64, cfg.depth));
        let trunk = Mlp::new(root / "trunk", &widths, Activation::Silu, true, rng);
        let head = Linear::new(root / "head", cfg.hidden as i64, (chunk * pad) as i64, rng);
        MlpVelocity {
            trunk,
            head,
            chunk: chunk as i64,
            pad: pad as i64,
            freqs: cfg.time_freqs,
            hidden: cfg.hidden,
            kind: root.kind(),
        }
    }
}

impl VelocityNet for MlpVelocity {
    fn forward(&self, x: &Tensor, t: &Tensor, prefix: &Tensor) -> (Tensor, Tensor) {
        let b = x.size()[0];
        let input = Tensor::cat(
            &[
                x.reshape([b, -1]),
                time_embedding(t, self.freqs),
                prefix.shallow_clone(),
            ],
            1,
        );
        let h = self.trunk.forward(&input.to_kind(self.kind));
        let v = self
            .head
            .forward(&h)
            .to_kind(Kind::Float)
            .reshape([b, self.chunk, self.pad]);
        (v, h.to_kind(Kind::Float))
    }

    fn feature_dim(&self) -> usize {
        self.hidden
    }
}
