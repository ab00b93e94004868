//! Small building blocks over tch whose initial values come from an explicit generator, so a
//! policy's initialisation is a pure function of its seed (libtorch's global RNG is never used).

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use tch::{nn, Tensor};

/// Draws `n` values uniform in `[-bound, bound)` from `rng`.
fn uniform(rng: &mut ChaCha8Rng, n: usize, bound: f32) -> Vec<f32> {
    (0..n).map(|_| rng.random_range(-bound..bound)).collect()
}

/// Creates a trainable variable at `path/name` holding `values` with shape `dims`.
pub(crate) fn var_from(path: &nn::Path, name: &str, dims: &[i64], values: &[f32]) -> Tensor {
    let init = Tensor::from_slice(values).view(dims).to_kind(path.kind());
    path.var_copy(name, &init)
}

/// Creates a frozen (non-trainable) variable at `path/name` holding `values`.
pub(crate) fn frozen_from(path: &nn::Path, name: &str, dims: &[i64], values: &[f32]) -> Tensor {
    // tch creates non-trainable variables in f32 whatever the store's kind; replace the data so
    // frozen parts are stored in the regime's kind too (the store keeps the same handle).
    let mut t = path.zeros_no_train(name, dims);
    let init = Tensor::from_slice(values).view(dims).to_kind(path.kind());
    tch::no_grad(|| t.set_data(&init));
    t
}

/// `y = x·Wᵀ + b`, initialised like PyTorch's `nn.Linear` (uniform in ±1/sqrt(fan_in)).
#[derive(Debug)]
pub struct Linear {
    pub weight: Tensor,
    pub bias: Tensor,
}

impl Linear {
    pub fn new(path: nn::Path, inputs: i64, outputs: i64, rng: &mut ChaCha8Rng) -> Self {
        let bound = 1.0 / (inputs as f32).sqrt();
        let w = uniform(rng, (inputs * outputs) as usize, bound);
        let b = uniform(rng, outputs as usize, bound);
        Linear {
            weight: var_from(&path, "weight", &[outputs, inputs], &w),
            bias: var_from(&path, "bias", &[outputs], &b),
        }
    }

    pub fn forward(&self, x: &Tensor) -> Tensor {
        x.linear(&self.weight, Some(&self.bias))
    }
}

/// Hidden-layer activation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activation {
    Silu,
    Tanh,
    Relu,
}

impl Activation {
    pub fn apply(self, x: &Tensor) -> Tensor {
        match self {
            Activation::Silu => x.silu(),
            Activation::Tanh => x.tanh(),
            Activation::Relu => x.relu(),
        }
    }

    /// [`Activation::apply`] on a tensor the caller gives up: in place when no gradient will
    /// need its input (no allocation in the sampler's loop), out of place otherwise.
    pub fn apply_owned(self, mut x: Tensor) -> Tensor {
        if x.requires_grad() {
            return self.apply(&x);
        }
        let _ = match self {
            Activation::Silu => x.silu_(),
            Activation::Tanh => x.tanh_(),
            Activation::Relu => x.relu_(),
        };
        x
    }
}

/// A multilayer perceptron `l0 … l{n-1}` with the activation between layers (none after the
/// last unless `activate_last`).
#[derive(Debug)]
pub struct Mlp {
    pub layers: Vec<Linear>,
    pub act: Activation,
    pub activate_last: bool,
}

impl Mlp {
    /// `widths` = [input, hidden…, output].
    pub fn new(
        path: nn::Path,
        widths: &[i64],
        act: Activation,
        activate_last: bool,
        rng: &mut ChaCha8Rng,
    ) -> Self {
        let layers = widths
            .windows(2)
            .enumerate()
            .map(|(i, w)| Linear::new(&path / format!("l{i}"), w[0], w[1], rng))
            .collect();
        Mlp {
            layers,
            act,
            activate_last,
        }
    }

    pub fn forward(&self, x: &Tensor) -> Tensor {
        let n = self.layers.len();
        let mut h = x.shallow_clone();
        for (i, l) in self.layers.iter().enumerate() {
            h = l.forward(&h);
            if i + 1 < n || self.activate_last {
                h = self.act.apply(&h);
            }
        }
        h
    }
}
