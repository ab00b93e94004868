//! The velocity field `v(x_t, t, o)`, behind a trait so that a transformer action expert can
//! replace the MLP without touching the sampler.
//!
//! The sampler and the update evaluate it at the K grid times of one chain, so the trait splits
//! off what does not depend on `x_t` ([`VelocityNet::condition`], once per batch) from the
//! per-step pass ([`VelocityNet::forward_conditioned`]), which takes any number of rows: one
//! step of B chains while sampling, all K steps of B stored chains (B·K rows) when replaying.

use rand_chacha::ChaCha8Rng;
use tch::{nn, Kind, Tensor};

use crate::config::PolicyConfig;
use crate::layers::{Activation, Linear, Mlp};
use crate::packed::PackedLinear;

/// What the K denoising steps of a batch share, computed once: a per-row part (from the
/// prefix) and a per-step part (from the step's time), whose sum conditions each step.
#[derive(Debug)]
pub struct Conditioning {
    /// `[B, W]`
    pub per_row: Tensor,
    /// `[K, W]`
    pub per_step: Tensor,
}

impl Conditioning {
    /// `[K, B, W]`: step-major, so that step i's rows are one contiguous `[B, W]` slice.
    pub fn step_major(&self) -> Tensor {
        self.per_row.unsqueeze(0) + self.per_step.unsqueeze(1)
    }
    /// `[B·K, W]`: row-major (row b's K steps are consecutive), the layout of a stored chain.
    pub fn row_major(&self) -> Tensor {
        let (b, w) = (self.per_row.size()[0], self.per_row.size()[1]);
        let k = self.per_step.size()[0];
        (self.per_row.unsqueeze(1) + self.per_step.unsqueeze(0)).view([b * k, w])
    }
}

/// A velocity network over action chunks.
pub trait VelocityNet: Send + std::fmt::Debug {
    /// `x`: `[B, C, D]`, `t`: `[B]`, `prefix`: `[B, P]` (all f32) → (velocity `[B, C, D]`,
    /// features `[B, F]`), both f32. The features are the hidden vector at the input of the
    /// velocity output projection, averaged over chunk positions where the network has them:
    /// the vector the value heads (paper §3.2) and the controller (§3.4) read.
    fn forward(&self, x: &Tensor, t: &Tensor, prefix: &Tensor) -> (Tensor, Tensor);
    /// The loop-invariant work of the K grid steps (`t_i = 1 − i/K`) for `prefix` `[B, P]` (f32).
    fn condition(&self, prefix: &Tensor) -> Conditioning;
    /// `x` `[N, C, D]` (f32) with its rows' conditioning `[N, W]` (from [`Conditioning`]) →
    /// (velocity `[N, C, D]` f32, features `[N, F]` in the parameters' kind). Equal to
    /// [`VelocityNet::forward`] up to rounding.
    fn forward_conditioned(&self, x: &Tensor, cond: &Tensor) -> (Tensor, Tensor);
    /// Length F of the feature vector.
    fn feature_dim(&self) -> usize;
    /// What a no-gradient sampler call over blocks of exactly `rows` rows can prepare once for
    /// its K steps (the MLP's packed weights, [`crate::packed`]); `None` where nothing is. Its
    /// pass gives the numbers of [`VelocityNet::forward_conditioned`] bit for bit.
    fn prepare_steps(&self, rows: i64) -> Option<Box<dyn PreparedSteps + '_>> {
        let _ = rows;
        None
    }
    /// The velocity for a step of size `d` (`[B]`; 0 = the instantaneous velocity). A field
    /// conditioned on the step size (ShortCut) reads it; the others ignore it.
    fn forward_step(
        &self,
        x: &Tensor,
        t: &Tensor,
        d: &Tensor,
        prefix: &Tensor,
    ) -> (Tensor, Tensor) {
        let _ = d;
        self.forward(x, t, prefix)
    }
}

/// [`VelocityNet::forward_conditioned`] with per-call work done once (see
/// [`VelocityNet::prepare_steps`]).
pub trait PreparedSteps {
    fn forward_conditioned(&self, x: &Tensor, cond: &Tensor) -> (Tensor, Tensor);
}

/// Sinusoidal embedding of `t ∈ [0, 1]` with periods spaced geometrically from 4e-3 to 4
/// (SmolVLA's choice), `[B] → [B, 2·freqs]`. The angular frequencies are computed once.
#[derive(Debug)]
pub struct TimeEmbedding {
    scales: Tensor,
}

impl TimeEmbedding {
    pub fn new(freqs: usize) -> Self {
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
        TimeEmbedding {
            scales: Tensor::from_slice(&scales).unsqueeze(0),
        }
    }

    pub fn forward(&self, t: &Tensor) -> Tensor {
        let arg = t.to_kind(Kind::Float).unsqueeze(1) * self.scales.to_device(t.device());
        Tensor::cat(&[arg.sin(), arg.cos()], 1)
    }
}

/// [`TimeEmbedding`] as a function, for callers without a network at hand.
pub fn time_embedding(t: &Tensor, freqs: usize) -> Tensor {
    TimeEmbedding::new(freqs).forward(t)
}

/// An MLP velocity field: `[x flattened ; time embedding ; prefix]` → SiLU trunk → output
/// projection. Its single hidden vector already pools the whole chunk (there are no positions
/// to average), so it is the feature vector as is.
///
/// The first trunk layer is linear in the concatenation, so `W·[x; e(t); p] + b` splits into
/// `W_x·x + (W_e·e(t) + W_p·p + b)`: the bracket is the [`Conditioning`] (about a fifth of the
/// FLOPs of K steps), and only `W_x·x` is computed per step.
#[derive(Debug)]
pub struct MlpVelocity {
    pub trunk: Mlp,
    pub head: Linear,
    time: TimeEmbedding,
    /// `[K, 2·freqs]`: the time embedding of the K grid times (fixed by the configuration).
    grid_embedding: Tensor,
    chunk: i64,
    pad: i64,
    freqs: i64,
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
        let time = TimeEmbedding::new(cfg.time_freqs);
        let times = crate::sde::Grid::new(cfg.denoise_steps).times();
        let grid_embedding = time.forward(&Tensor::from_slice(&times));
        MlpVelocity {
            trunk,
            head,
            time,
            grid_embedding,
            chunk: chunk as i64,
            pad: pad as i64,
            freqs: cfg.time_freqs as i64,
            hidden: cfg.hidden,
            kind: root.kind(),
        }
    }

    /// Columns `[start, start + len)` of the first trunk layer's weight, `[W, len]`.
    fn first_cols(&self, start: i64, len: i64) -> Tensor {
        self.trunk.layers[0].weight.narrow(1, start, len)
    }

    /// The trunk after its first layer's pre-activation `h0`, and the output projection.
    fn rest(&self, h0: Tensor) -> (Tensor, Tensor) {
        let act = self.trunk.act;
        let mut h = act.apply_owned(h0);
        for l in &self.trunk.layers[1..] {
            h = act.apply_owned(l.forward(&h));
        }
        let v = self.head.forward(&h).to_kind(Kind::Float);
        (v, h)
    }
}

impl VelocityNet for MlpVelocity {
    fn forward(&self, x: &Tensor, t: &Tensor, prefix: &Tensor) -> (Tensor, Tensor) {
        let b = x.size()[0];
        let input = Tensor::cat(
            &[
                x.reshape([b, -1]),
                self.time.forward(t),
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

    fn condition(&self, prefix: &Tensor) -> Conditioning {
        let cd = self.chunk * self.pad;
        let e = 2 * self.freqs;
        let p = prefix.size()[1];
        let l0 = &self.trunk.layers[0];
        let per_row = prefix
            .to_kind(self.kind)
            .linear(&self.first_cols(cd + e, p), Some(&l0.bias));
        let per_step = self
            .grid_embedding
            .to_device(prefix.device())
            .to_kind(self.kind)
            .matmul(&self.first_cols(cd, e).tr());
        Conditioning { per_row, per_step }
    }

    fn forward_conditioned(&self, x: &Tensor, cond: &Tensor) -> (Tensor, Tensor) {
        let n = x.size()[0];
        let xw = self.first_cols(0, self.chunk * self.pad).tr();
        let h0 = cond.addmm(&x.reshape([n, -1]).to_kind(self.kind), &xw);
        let (v, h) = self.rest(h0);
        (v.view([n, self.chunk, self.pad]), h)
    }

    fn feature_dim(&self) -> usize {
        self.hidden
    }

    fn prepare_steps(&self, rows: i64) -> Option<Box<dyn PreparedSteps + '_>> {
        // Each weight packed, with its bias as the `[rows, W]` block `addmm` starts from
        // (libtorch expands it on every call).
        let packed = |l: &Linear| {
            let bias = l.bias.expand([rows, l.bias.size()[0]], false).contiguous();
            Some((PackedLinear::new(&l.weight, rows)?, bias))
        };
        Some(Box::new(PackedMlp {
            net: self,
            first: PackedLinear::new(&self.first_cols(0, self.chunk * self.pad), rows)?,
            layers: self.trunk.layers[1..]
                .iter()
                .map(packed)
                .collect::<Option<Vec<_>>>()?,
            head: packed(&self.head)?,
        }))
    }
}

/// The MLP's per-step pass with its four weight matrices packed once per sampler call: the
/// operations of [`MlpVelocity::forward_conditioned`] and [`MlpVelocity::rest`], with each
/// `addmm`/`linear` as a [`PackedLinear::addmm`] (the same numbers).
struct PackedMlp<'a> {
    net: &'a MlpVelocity,
    /// The first layer's `x` columns (its bias is in the conditioning).
    first: PackedLinear,
    layers: Vec<(PackedLinear, Tensor)>,
    head: (PackedLinear, Tensor),
}

impl PreparedSteps for PackedMlp<'_> {
    fn forward_conditioned(&self, x: &Tensor, cond: &Tensor) -> (Tensor, Tensor) {
        let net = self.net;
        let n = x.size()[0];
        let act = net.trunk.act;
        let mut h = act.apply_owned(self.first.addmm(cond, &x.reshape([n, -1])));
        for (p, b) in &self.layers {
            h = act.apply_owned(p.addmm(b, &h));
        }
        let v = self.head.0.addmm(&self.head.1, &h);
        (v.view([n, net.chunk, net.pad]), h)
    }
}
