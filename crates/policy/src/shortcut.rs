//! The ShortCut flow (Frans et al. 2024, "One Step Diffusion via Shortcut Models"; ReinFlow's
//! `ShortCutFlow` policy class): a velocity field `v(x_t, t, d, o)` conditioned on the step size
//! `d`, so that few large steps land where many small ones would.
//!
//! In this crate's convention (`t = 1` noise, `t = 0` action, a step `x ← x − d·v`), training
//! has two parts over one batch (ReinFlow's `ShortCutFlow.loss`):
//! - **flow matching** at `d = 0` on rows `k..B`: `x_t = t·ε + (1−t)·a`, target `u = ε − a`;
//! - **self-consistency** on the first `k = ⌊B·self_consistency_k⌋` rows: a dyadic `d = 2^−j`
//!   and a grid time `t = 1 − i·d` (`i < 2^j`), and the target is the mean of two half steps
//!   taken by the network itself without gradient: `v₁ = v(x_t, t, d/2)`,
//!   `v₂ = v(x_t − (d/2)·v₁, t − d/2, d/2)`, target `(v₁ + v₂)/2`.
//!
//! Sampling with K denoising steps conditions every step on `d = 1/K`.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use tch::{nn, Kind, Tensor};

use crate::config::{PolicyConfig, ShortcutConfig};
use crate::layers::{Activation, Linear, Mlp};
use crate::net::{Conditioning, TimeEmbedding, VelocityNet};

/// The step-size-conditioned MLP velocity field: `[x flattened ; td ; prefix]` → SiLU trunk →
/// output projection, where `td` is a small MLP over the sinusoidal embeddings of `t` and `d`
/// (ReinFlow's `ShortCutFlowMLP.t_emb`). Variables: `trunk.td.*`, `trunk.l*`, `head.*`.
///
/// As for [`crate::net::MlpVelocity`], the first trunk layer splits into `W_x·x` per step and a
/// [`Conditioning`]: `W_p·p + b` per row and `W_td·td(t_i, 1/K)` per grid step (sampling always
/// conditions on the sampler's own step size `1/K`).
#[derive(Debug)]
pub struct ShortcutVelocity {
    pub td: Mlp,
    pub trunk: Mlp,
    pub head: Linear,
    time: TimeEmbedding,
    /// `[K, 4·freqs]`: the embeddings of (t_i, 1/K) at the K grid times.
    grid_input: Tensor,
    chunk: i64,
    pad: i64,
    td_dim: i64,
    hidden: usize,
    /// The step size of sampling, `1/K`.
    sample_d: f64,
    kind: Kind,
}

impl ShortcutVelocity {
    pub fn new(root: &nn::Path, cfg: &PolicyConfig, rng: &mut ChaCha8Rng) -> Self {
        let (chunk, pad) = (cfg.chunk, cfg.pad_dim);
        let td_dim = cfg.shortcut.td_dim as i64;
        let td = Mlp::new(
            root / "trunk" / "td",
            &[4 * cfg.time_freqs as i64, td_dim, td_dim],
            Activation::Silu,
            false,
            rng,
        );
        let input = (chunk * pad) as i64 + td_dim + cfg.prefix_dim as i64;
        let mut widths = vec![input];
        widths.extend(std::iter::repeat_n(cfg.hidden as i64, cfg.depth));
        let trunk = Mlp::new(root / "trunk", &widths, Activation::Silu, true, rng);
        let head = Linear::new(root / "head", cfg.hidden as i64, (chunk * pad) as i64, rng);
        let time = TimeEmbedding::new(cfg.time_freqs);
        let sample_d = 1.0 / cfg.denoise_steps as f64;
        let times = Tensor::from_slice(&crate::sde::Grid::new(cfg.denoise_steps).times())
            .to_kind(Kind::Float);
        let d = times.full_like(sample_d);
        let grid_input = Tensor::cat(&[time.forward(&times), time.forward(&d)], 1);
        ShortcutVelocity {
            td,
            trunk,
            head,
            time,
            grid_input,
            chunk: chunk as i64,
            pad: pad as i64,
            td_dim,
            hidden: cfg.hidden,
            sample_d,
            kind: root.kind(),
        }
    }

    /// Columns `[start, start + len)` of the first trunk layer's weight, `[W, len]`.
    fn first_cols(&self, start: i64, len: i64) -> Tensor {
        self.trunk.layers[0].weight.narrow(1, start, len)
    }
}

impl VelocityNet for ShortcutVelocity {
    fn forward(&self, x: &Tensor, t: &Tensor, prefix: &Tensor) -> (Tensor, Tensor) {
        let d = Tensor::full([x.size()[0]], self.sample_d, (Kind::Float, x.device()));
        self.forward_step(x, t, &d, prefix)
    }

    fn forward_step(
        &self,
        x: &Tensor,
        t: &Tensor,
        d: &Tensor,
        prefix: &Tensor,
    ) -> (Tensor, Tensor) {
        let b = x.size()[0];
        let emb = Tensor::cat(&[self.time.forward(t), self.time.forward(d)], 1);
        let td = self.td.forward(&emb.to_kind(self.kind));
        let input = Tensor::cat(
            &[
                x.reshape([b, -1]).to_kind(self.kind),
                td,
                prefix.to_kind(self.kind),
            ],
            1,
        );
        let h = self.trunk.forward(&input);
        let v = self
            .head
            .forward(&h)
            .to_kind(Kind::Float)
            .reshape([b, self.chunk, self.pad]);
        (v, h.to_kind(Kind::Float))
    }

    fn condition(&self, prefix: &Tensor) -> Conditioning {
        let cd = self.chunk * self.pad;
        let p = prefix.size()[1];
        let l0 = &self.trunk.layers[0];
        let per_row = prefix
            .to_kind(self.kind)
            .linear(&self.first_cols(cd + self.td_dim, p), Some(&l0.bias));
        let td = self.td.forward(
            &self
                .grid_input
                .to_device(prefix.device())
                .to_kind(self.kind),
        );
        let per_step = td.matmul(&self.first_cols(cd, self.td_dim).tr());
        Conditioning { per_row, per_step }
    }

    fn forward_conditioned(&self, x: &Tensor, cond: &Tensor) -> (Tensor, Tensor) {
        let n = x.size()[0];
        let xw = self.first_cols(0, self.chunk * self.pad).tr();
        let mut h = cond.addmm(&x.reshape([n, -1]).to_kind(self.kind), &xw);
        let act = self.trunk.act;
        h = act.apply_owned(h);
        for l in &self.trunk.layers[1..] {
            h = act.apply_owned(l.forward(&h));
        }
        let v = self.head.forward(&h).to_kind(Kind::Float);
        (v.view([n, self.chunk, self.pad]), h)
    }

    fn feature_dim(&self) -> usize {
        self.hidden
    }
}

/// The self-consistency rows' draws of one batch: the first `rows` rows of the batch get step
/// size `d` and grid time `t` (the flow-matching rows keep the caller's `t` and `d = 0`).
#[derive(Debug)]
pub struct Draws {
    pub rows: i64,
    /// `[rows]` dyadic step sizes.
    pub d: Tensor,
    /// `[rows]` grid times `1 − i·d`.
    pub t: Tensor,
}

/// Draws the self-consistency part of a batch of `batch` rows from `rng`: `⌊batch·k⌋` rows,
/// each a level `j` uniform in `0..levels` (`d = 2^−j`) and a grid index uniform in `0..2^j`.
pub fn draw(rng: &mut ChaCha8Rng, batch: i64, cfg: &ShortcutConfig) -> Draws {
    let rows = ((batch as f64) * cfg.self_consistency_k).floor() as i64;
    let mut d = Vec::with_capacity(rows as usize);
    let mut t = Vec::with_capacity(rows as usize);
    for _ in 0..rows {
        let j = rng.random_range(0..cfg.levels as u32);
        let sections = 1u64 << j;
        let i = rng.random_range(0..sections);
        let dj = 1.0 / sections as f64;
        d.push(dj as f32);
        t.push((1.0 - i as f64 * dj) as f32);
    }
    Draws {
        rows,
        d: Tensor::from_slice(&d),
        t: Tensor::from_slice(&t),
    }
}

/// The velocity targets and conditioning of a ShortCut batch: returns `(x_t, t, d, target)`
/// over all rows. `actions`, `eps`: `[B, C, D]`; `t`: `[B]` flow-matching times; `prefix`
/// `[B, P]`. The self-consistency targets are computed without gradient.
pub fn targets(
    net: &dyn VelocityNet,
    prefix: &Tensor,
    actions: &Tensor,
    eps: &Tensor,
    t: &Tensor,
    draws: &Draws,
) -> (Tensor, Tensor, Tensor, Tensor) {
    let b = actions.size()[0];
    let k = draws.rows.min(b);
    let t_all = if k > 0 {
        Tensor::cat(&[draws.t.narrow(0, 0, k), t.narrow(0, k, b - k)], 0)
    } else {
        t.shallow_clone()
    };
    let d_all = if k > 0 {
        Tensor::cat(
            &[
                draws.d.narrow(0, 0, k),
                Tensor::zeros([b - k], (Kind::Float, actions.device())),
            ],
            0,
        )
    } else {
        Tensor::zeros([b], (Kind::Float, actions.device()))
    };
    let tb = t_all.view([-1, 1, 1]);
    let x_t: Tensor = eps * &tb + actions * (1.0 - &tb);
    // Flow matching: u = ε − a.
    let mut target: Tensor = eps - actions;
    if k > 0 {
        let sc = tch::no_grad(|| {
            let x = x_t.narrow(0, 0, k);
            let p = prefix.narrow(0, 0, k);
            let ts = t_all.narrow(0, 0, k);
            let h = draws.d.narrow(0, 0, k) * 0.5;
            // Two half steps of the network itself: v₁ at (x_t, t), v₂ after x ← x − (d/2)·v₁.
            let (v1, _) = net.forward_step(&x, &ts, &h, &p);
            let x2 = &x - &v1 * h.view([-1, 1, 1]);
            let (v2, _) = net.forward_step(&x2, &(&ts - &h), &h, &p);
            (v1 + v2) * 0.5
        });
        target = Tensor::cat(&[sc, target.narrow(0, k, b - k)], 0);
    }
    (x_t, t_all, d_all, target)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layers::Activation;

    #[test]
    fn draws_are_dyadic_grid_points_and_cover_the_fraction() {
        let cfg = ShortcutConfig::default();
        let mut rng = <ChaCha8Rng as rand::SeedableRng>::seed_from_u64(3);
        let d = draw(&mut rng, 64, &cfg);
        assert_eq!(d.rows, 16);
        let ds = Vec::<f32>::try_from(&d.d).unwrap();
        let ts = Vec::<f32>::try_from(&d.t).unwrap();
        for (&dj, &tj) in ds.iter().zip(&ts) {
            let j = (-(dj as f64).log2()).round();
            assert!((0.0..5.0).contains(&j) && (dj as f64 - 0.5f64.powf(j)).abs() < 1e-9);
            // t = 1 − i·d with 0 ≤ i < 2^j: t ∈ [d, 1] on the grid.
            let i = (1.0 - tj as f64) / dj as f64;
            assert!((i - i.round()).abs() < 1e-5 && tj >= dj - 1e-7 && tj <= 1.0);
        }
        assert_eq!(draw(&mut rng, 3, &cfg).rows, 0);
    }

    /// A field that ignores its input except `d`: `v = c·(1 + d)` everywhere. Then the
    /// self-consistency target at step d is `c·(1 + d/2)` (both half steps give it), and the
    /// flow-matching rows keep `ε − a`.
    #[derive(Debug)]
    struct ConstField;
    impl VelocityNet for ConstField {
        fn forward(&self, x: &Tensor, _t: &Tensor, _p: &Tensor) -> (Tensor, Tensor) {
            (x.ones_like(), x.ones_like())
        }
        fn condition(&self, p: &Tensor) -> Conditioning {
            Conditioning {
                per_row: p.shallow_clone(),
                per_step: p.shallow_clone(),
            }
        }
        fn forward_conditioned(&self, x: &Tensor, _c: &Tensor) -> (Tensor, Tensor) {
            (x.ones_like(), x.ones_like())
        }
        fn feature_dim(&self) -> usize {
            1
        }
        fn forward_step(
            &self,
            x: &Tensor,
            _t: &Tensor,
            d: &Tensor,
            _p: &Tensor,
        ) -> (Tensor, Tensor) {
            let v = x.ones_like() * (d.view([-1, 1, 1]) + 1.0) * 2.0;
            (v.shallow_clone(), v)
        }
    }

    #[test]
    fn targets_are_the_mean_of_two_half_steps_and_flow_matching_elsewhere() {
        let _ = Activation::Silu;
        let a = Tensor::from_slice(&[0.5f32, -0.5, 0.25, 1.0]).view([4, 1, 1]);
        let eps = Tensor::from_slice(&[1.0f32, 2.0, -1.0, 0.0]).view([4, 1, 1]);
        let t = Tensor::from_slice(&[0.3f32, 0.6, 0.9, 0.2]);
        let draws = Draws {
            rows: 2,
            d: Tensor::from_slice(&[0.5f32, 0.25]),
            t: Tensor::from_slice(&[1.0f32, 0.75]),
        };
        let prefix = Tensor::zeros([4, 1], (Kind::Float, tch::Device::Cpu));
        let (x_t, t_all, d_all, target) = targets(&ConstField, &prefix, &a, &eps, &t, &draws);
        let v = |x: &Tensor| Vec::<f32>::try_from(x.flatten(0, -1)).unwrap();
        assert_eq!(v(&t_all), [1.0, 0.75, 0.9, 0.2]);
        assert_eq!(v(&d_all), [0.5, 0.25, 0.0, 0.0]);
        // x_t = t·ε + (1−t)·a
        let xt = v(&x_t);
        for (i, (tt, (e, aa))) in [1.0f32, 0.75, 0.9, 0.2]
            .iter()
            .zip(
                [1.0f32, 2.0, -1.0, 0.0]
                    .iter()
                    .zip([0.5f32, -0.5, 0.25, 1.0]),
            )
            .enumerate()
        {
            assert!((xt[i] - (tt * e + (1.0 - tt) * aa)).abs() < 1e-6);
        }
        // Self-consistency rows: 2·(1 + d/2); flow-matching rows: ε − a.
        let tg = v(&target);
        assert!((tg[0] - 2.0 * 1.25).abs() < 1e-6 && (tg[1] - 2.0 * 1.125).abs() < 1e-6);
        assert!((tg[2] - (-1.25)).abs() < 1e-6 && (tg[3] - (-1.0)).abs() < 1e-6);
    }
}
