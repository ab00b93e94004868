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

/// Arm R's noise network, as ReinFlow's explore-noise network (paper §3.3, arm R): a learned
/// embedding of each of the K denoising steps (`step_embed` wide, standard-normal initial
/// values), concatenated with the pooled prefix, through two tanh layers of `hidden`, to one
/// log-variance per element of the action chunk (C × D), tanh-squashed into
/// [ln σ_min², ln σ_max²]. Its σ is the std of the Gaussian denoising transition itself, around
/// the Euler (ODE) step mean ([`crate::chain::transitions`]).
///
/// At the paper's geometry (K = 10, prefix 960, chunk 50 × 32, widths 16/64) it holds
/// (16 + 960)·64 + 64 + 64·64 + 64 + 64·1600 + 1600 + 10·16 = 170 848 parameters.
#[derive(Debug)]
pub struct NoiseHead {
    pub step_embed: Tensor,
    pub mlp: Mlp,
    chunk: i64,
    width: i64,
    logvar_lo: f64,
    logvar_hi: f64,
    kind: Kind,
}

impl NoiseHead {
    /// The head for `steps` denoising steps over a `prefix`-wide pooled prefix, with one σ per
    /// element of a `chunk` × `width` action chunk (the chain's C × D, padding included).
    pub fn new(
        path: nn::Path,
        steps: usize,
        prefix: usize,
        chunk: usize,
        width: usize,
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
            (chunk * width) as i64,
        ];
        let kind = path.kind();
        let mlp = Mlp::new(path, &widths, Activation::Tanh, false, rng);
        NoiseHead {
            step_embed,
            mlp,
            chunk: chunk as i64,
            width: width as i64,
            logvar_lo: 2.0 * cfg.sigma_min.ln(),
            logvar_hi: 2.0 * cfg.sigma_max.ln(),
            kind,
        }
    }

    /// `prefix` `[B, P]` → σ `[B, K, C, D]` (f32), one per denoising step and chunk element. The
    /// prefix is detached: the head learns through the log-density but does not reshape the
    /// observation encoder.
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
            .view([b, k, self.chunk, self.width]);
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

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use tch::Device;

    #[test]
    fn the_noise_head_at_the_papers_geometry_holds_170_848_parameters() {
        // K = 10 steps, the 960-wide pooled SmolVLA prefix, a 50 × 32 chunk, widths 16 / 64.
        let vs = nn::VarStore::new(Device::Cpu);
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let cfg = NoiseHeadConfig::default();
        let h = NoiseHead::new(vs.root() / "noise", 10, 960, 50, 32, &cfg, &mut rng);
        let expected = (16 + 960) * 64 + 64 + 64 * 64 + 64 + 64 * 1600 + 1600 + 10 * 16;
        assert_eq!(expected, 170_848);
        assert_eq!(h.num_params(), expected);
        let stored: i64 = vs.variables().values().map(|t| t.numel() as i64).sum();
        assert_eq!(
            stored, expected,
            "every parameter is a variable of the store"
        );
    }

    #[test]
    fn the_noise_head_gives_one_bounded_sigma_per_step_and_element() {
        let vs = nn::VarStore::new(Device::Cpu);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let cfg = NoiseHeadConfig::default();
        let h = NoiseHead::new(vs.root() / "noise", 4, 6, 3, 2, &cfg, &mut rng);
        tch::manual_seed(2);
        // Large inputs push the tanh towards both bounds.
        let prefix = Tensor::randn([5, 6], (Kind::Float, Device::Cpu)) * 50.0;
        let s = h.forward(&prefix);
        assert_eq!(s.size(), vec![5, 4, 3, 2]);
        let (lo, hi) = (s.min().double_value(&[]), s.max().double_value(&[]));
        assert!(
            lo >= 0.10 * (1.0 - 1e-6) && hi <= 0.24 * (1.0 + 1e-6),
            "{lo} {hi}"
        );
        // σ varies over the elements of one row and step (not one σ per row and step).
        let row = s.select(0, 0).select(0, 0);
        assert!(row.max().double_value(&[]) > row.min().double_value(&[]));
        // The squash by hand for one element: σ = exp(½·(lo + (hi − lo)·(tanh(o) + 1)/2)).
        let out = h
            .mlp
            .forward(&Tensor::cat(
                &[
                    h.step_embed.select(0, 2).unsqueeze(0),
                    prefix.narrow(0, 1, 1),
                ],
                1,
            ))
            .double_value(&[0, 3]);
        let (l, u) = ((0.01f64).ln(), (0.0576f64).ln());
        let want = (0.5 * (l + (u - l) * (out.tanh() + 1.0) / 2.0)).exp();
        let got = s.double_value(&[1, 2, 1, 1]);
        assert!((got - want).abs() < 1e-6, "{got} vs {want}");
    }
}
