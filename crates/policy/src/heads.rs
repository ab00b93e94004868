//! The PPO value head and the learned noise head (arm R).

use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use tch::{nn, Kind, Tensor};

use crate::config::NoiseHeadConfig;
use crate::layers::{var_from, Activation, Mlp};

/// State value from the pooled features, which it reads detached so that no value gradient
/// reaches the policy (paper §3.2; widths 512, 128 by default).
#[derive(Debug)]
pub struct ValueHead {
    pub mlp: Mlp,
    kind: Kind,
}

impl ValueHead {
    pub fn new(path: nn::Path, features: usize, hidden: &[usize], rng: &mut ChaCha8Rng) -> Self {
        let mut widths = vec![features as i64];
        widths.extend(hidden.iter().map(|&w| w as i64));
        widths.push(1);
        let kind = path.kind();
        ValueHead {
            mlp: Mlp::new(path, &widths, Activation::Silu, false, rng),
            kind,
        }
    }

    /// `[B, F]` → `[B]` (f32). The input is detached here, not by the caller.
    pub fn forward(&self, features: &Tensor) -> Tensor {
        self.mlp
            .forward(&features.detach().to_kind(self.kind))
            .to_kind(Kind::Float)
            .squeeze_dim(1)
    }
}

/// ReinFlow-style noise network: σ per denoising step and per row from a two-layer tanh MLP
/// over [learned step embedding ; pooled prefix embedding]; its output is a log-variance
/// tanh-squashed into [ln σ_min², ln σ_max²] (paper §3.3, arm R).
#[derive(Debug)]
pub struct NoiseHead {
    pub step_embed: Tensor,
    pub mlp: Mlp,
    logvar_lo: f64,
    logvar_hi: f64,
    kind: Kind,
}

impl NoiseHead {
    pub fn new(
        path: nn::Path,
        steps: usize,
        prefix: usize,
        cfg: &NoiseHeadConfig,
        rng: &mut ChaCha8Rng,
    ) -> Self {
        let emb: Vec<f32> = (0..steps * cfg.step_embed)
            .map(|_| {
                let z: f32 = StandardNormal.sample(rng);
                z
            })
            .collect();
        let step_embed = var_from(
            &path,
            "step_embed",
            &[steps as i64, cfg.step_embed as i64],
            &emb,
        );
        let widths = [
            (cfg.step_embed + prefix) as i64,
            cfg.hidden as i64,
            cfg.hidden as i64,
            1,
        ];
        let kind = path.kind();
        let mlp = Mlp::new(path, &widths, Activation::Tanh, false, rng);
        NoiseHead {
            step_embed,
            mlp,
            logvar_lo: 2.0 * cfg.sigma_min.ln(),
            logvar_hi: 2.0 * cfg.sigma_max.ln(),
            kind,
        }
    }

    /// `prefix` `[B, P]` → σ `[B, K]` (f32). The prefix is detached: the noise head learns
    /// through the log-density but does not reshape the observation encoder.
    pub fn forward(&self, prefix: &Tensor) -> Tensor {
        let (b, p) = (prefix.size()[0], prefix.size()[1]);
        let k = self.step_embed.size()[0];
        let e = self.step_embed.size()[1];
        let steps = self.step_embed.unsqueeze(0).expand([b, k, e], false);
        let pre = prefix
            .detach()
            .to_kind(self.kind)
            .unsqueeze(1)
            .expand([b, k, p], false);
        let out = self
            .mlp
            .forward(&Tensor::cat(&[steps, pre], 2))
            .to_kind(Kind::Float)
            .squeeze_dim(2);
        let logvar =
            (out.tanh() + 1.0) * (0.5 * (self.logvar_hi - self.logvar_lo)) + self.logvar_lo;
        (logvar * 0.5).exp()
    }

    /// Number of trainable parameters of the head.
    pub fn num_params(&self) -> i64 {
        self.step_embed.numel() as i64
            + self
                .mlp
                .layers
                .iter()
                .map(|l| (l.weight.numel() + l.bias.numel()) as i64)
                .sum::<i64>()
    }
}
