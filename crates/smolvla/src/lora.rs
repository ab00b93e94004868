//! LoRA adapters on the VLM's attention projections: the paper's third trainable group
//! (appendix, "Element-level change": rank-8 adapters on q/k/v/o of the 16 kept text layers,
//! 819,200 parameters, beside the action expert, its flow head and the value head).
//!
//! `W x + (α/r)·B A x` with A `[r, in]` uniform in ±1/sqrt(in) (PEFT's kaiming-uniform with
//! a = √5) and B `[out, r]` zero, so attaching adapters leaves every output unchanged until B
//! trains. Names follow PEFT: `<projection>.lora_A.weight`, `<projection>.lora_B.weight`.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::{nn, Tensor};

use crate::config::SmolVlaConfig;
use crate::error::{invalid, Result};
use crate::layers::{create, Linear};
use crate::model::SmolVla;
use crate::spec::VLM;

/// One adapter.
#[derive(Debug)]
pub struct Lora {
    /// `[r, in]`
    pub a: Tensor,
    /// `[out, r]`
    pub b: Tensor,
    /// α / r.
    pub scale: f64,
}

impl Lora {
    /// `x` (already in the weight's kind) → `(α/r)·B A x`.
    pub fn delta(&self, x: &Tensor) -> Tensor {
        x.linear::<&Tensor>(&self.a, None)
            .linear::<&Tensor>(&self.b, None)
            * self.scale
    }

    /// The merged weight `W + (α/r)·B A` (for a LeRobot directory, which has no adapters).
    pub fn merged(&self, weight: &Tensor) -> Tensor {
        weight + self.b.matmul(&self.a) * self.scale
    }
}

/// Adapter parameters of rank `rank` on q/k/v/o of every kept text layer of `cfg`:
/// `r·(in + out)` per projection.
pub fn param_count(cfg: &SmolVlaConfig, rank: usize) -> i64 {
    let t = &cfg.vlm.text_config;
    let (w, q, kv) = (
        t.hidden_size,
        t.num_attention_heads * t.head_dim,
        t.num_key_value_heads * t.head_dim,
    );
    let per_layer = (w + q) + (w + kv) + (w + kv) + (q + w);
    (cfg.vlm_layers() * rank * per_layer) as i64
}

/// The projections LoRA adapts in every kept text layer.
pub const TARGETS: [&str; 4] = ["q_proj", "k_proj", "v_proj", "o_proj"];

/// Attaches rank-`rank` adapters with scale `alpha / rank` to q/k/v/o of every kept text layer
/// of `model`, as trainable variables under `root` (in `root.kind()`); A's values come from
/// `seed`. Returns the number of adapter parameters.
pub fn attach(
    root: &nn::Path,
    model: &mut SmolVla,
    rank: usize,
    alpha: f64,
    seed: u64,
) -> Result<i64> {
    if rank == 0 {
        return Ok(0);
    }
    if !(alpha.is_finite() && alpha > 0.0) {
        return Err(invalid("lora", format!("alpha = {alpha} must be positive")));
    }
    let kind = root.kind();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut count = 0;
    for (i, layer) in model.text_layers.iter_mut().enumerate() {
        let projs: [&mut Linear; 4] = [&mut layer.q, &mut layer.k, &mut layer.v, &mut layer.o];
        for (target, lin) in TARGETS.iter().zip(projs) {
            let name = format!("{VLM}.text_model.layers.{i}.self_attn.{target}");
            let (out, inp) = (lin.weight.size()[0], lin.weight.size()[1]);
            let bound = 1.0 / (inp as f32).sqrt();
            let r = rank as i64;
            let a: Vec<f32> = (0..r * inp)
                .map(|_| rng.random_range(-bound..bound))
                .collect();
            let a = Tensor::from_slice(&a).view([r, inp]).to_kind(kind);
            let b = Tensor::zeros([out, r], (kind, lin.weight.device()));
            let a = create(root, &format!("{name}.lora_A.weight"), &a, true, &[r, inp]);
            let b = create(root, &format!("{name}.lora_B.weight"), &b, true, &[out, r]);
            count += r * (inp + out);
            lin.lora = Some(Lora {
                a,
                b,
                scale: alpha / rank as f64,
            });
        }
    }
    Ok(count)
}
