//! The building blocks, candle-style: plain structs over the VarStore's tensors, a
//! constructor that looks its weights up by LeRobot name, and `forward`. Each casts its input
//! to its weight's kind the way transformers' modules do, so one model runs in fp32 or bf16.

use std::collections::HashMap;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use tch::{nn, Kind, Tensor};

use crate::error::{invalid, Result};
use crate::spec::{InitKind, TensorSpec};

/// How parameters that are not loaded from a checkpoint start.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Init {
    /// All zero (norm weights one): costs nothing, for counting and for loading into.
    Zeros,
    /// Weights normal(0, 0.02) from a ChaCha8 stream per tensor (seed, index), norms one,
    /// biases zero: a usable random model that is a pure function of the seed.
    Seeded(u64),
}

/// The model's parameters by LeRobot name, living in a VarStore (trainable ones as trainable
/// variables, the others frozen, all in the store's kind).
pub struct Params {
    pub map: HashMap<String, Tensor>,
}

/// Creates one variable at LeRobot's dotted `name` under `root` (tch joins path components with
/// '.', so the name is rebuilt component by component).
pub(crate) fn create(
    root: &nn::Path,
    name: &str,
    value: &Tensor,
    trainable: bool,
    shape: &[i64],
) -> Tensor {
    let parts: Vec<&str> = name.split('.').collect();
    let mut p = root.clone();
    for c in &parts[..parts.len() - 1] {
        p = &p / *c;
    }
    let leaf = parts[parts.len() - 1];
    if trainable {
        p.var_copy(leaf, value)
    } else {
        // zeros_no_train is f32 whatever the store's kind: replace its data.
        let mut t = p.zeros_no_train(leaf, shape);
        tch::no_grad(|| t.set_data(value));
        t
    }
}

impl Params {
    /// Creates every tensor of `specs` under `root` in `root.kind()`.
    pub fn new(root: &nn::Path, specs: &[TensorSpec], init: Init) -> Params {
        let kind = root.kind();
        let mut map = HashMap::with_capacity(specs.len());
        for (i, s) in specs.iter().enumerate() {
            let value = initial_value(s, init, i as u64).to_kind(kind);
            let t = create(root, &s.name, &value, s.trainable, &s.shape);
            map.insert(s.name.clone(), t);
        }
        Params { map }
    }

    pub fn get(&self, name: &str) -> Result<Tensor> {
        self.map
            .get(name)
            .map(|t| t.shallow_clone())
            .ok_or_else(|| invalid("build", format!("no parameter {name}")))
    }
}

fn initial_value(s: &TensorSpec, init: Init, index: u64) -> Tensor {
    match (s.init, init) {
        (InitKind::NormWeight, _) => Tensor::ones(&s.shape, (Kind::Float, tch::Device::Cpu)),
        (InitKind::Bias, _) | (InitKind::Weight, Init::Zeros) => {
            Tensor::zeros(&s.shape, (Kind::Float, tch::Device::Cpu))
        }
        (InitKind::Weight, Init::Seeded(seed)) => {
            let mut rng =
                ChaCha8Rng::seed_from_u64(seed ^ index.wrapping_mul(0x9E37_79B9_7F4A_7C15));
            let normal = Normal::new(0.0f32, 0.02).expect("valid normal");
            let v: Vec<f32> = (0..s.numel()).map(|_| normal.sample(&mut rng)).collect();
            Tensor::from_slice(&v).view(s.shape.as_slice())
        }
    }
}

/// `y = x·Wᵀ (+ b)`, plus a LoRA adapter's low-rank update when one is attached
/// (`lora.rs`); the input is cast to the weight's kind.
#[derive(Debug)]
pub struct Linear {
    pub weight: Tensor,
    pub bias: Option<Tensor>,
    pub lora: Option<crate::lora::Lora>,
}

impl Linear {
    pub fn new(p: &Params, name: &str, bias: bool) -> Result<Linear> {
        Ok(Linear {
            weight: p.get(&format!("{name}.weight"))?,
            bias: if bias {
                Some(p.get(&format!("{name}.bias"))?)
            } else {
                None
            },
            lora: None,
        })
    }

    pub fn forward(&self, x: &Tensor) -> Tensor {
        let x = x.to_kind(self.weight.kind());
        let y = x.linear(&self.weight, self.bias.as_ref());
        match &self.lora {
            Some(l) => y + l.delta(&x),
            None => y,
        }
    }
}

/// LayerNorm with weight and bias (SigLIP).
#[derive(Debug)]
pub struct LayerNorm {
    pub weight: Tensor,
    pub bias: Tensor,
    pub eps: f64,
}

impl LayerNorm {
    pub fn new(p: &Params, name: &str, eps: f64) -> Result<LayerNorm> {
        Ok(LayerNorm {
            weight: p.get(&format!("{name}.weight"))?,
            bias: p.get(&format!("{name}.bias"))?,
            eps,
        })
    }

    pub fn forward(&self, x: &Tensor) -> Tensor {
        let n = self.weight.size();
        x.layer_norm(
            n.as_slice(),
            Some(&self.weight),
            Some(&self.bias),
            self.eps,
            false,
        )
    }
}

/// Llama's RMSNorm: normalised in fp32, cast back, then scaled.
#[derive(Debug)]
pub struct RmsNorm {
    pub weight: Tensor,
    pub eps: f64,
}

impl RmsNorm {
    pub fn new(p: &Params, name: &str, eps: f64) -> Result<RmsNorm> {
        Ok(RmsNorm {
            weight: p.get(&format!("{name}.weight"))?,
            eps,
        })
    }

    pub fn forward(&self, x: &Tensor) -> Tensor {
        let kind = x.kind();
        let h = x.to_kind(Kind::Float);
        let var = h
            .pow_tensor_scalar(2)
            .mean_dim(Some([-1i64].as_slice()), true, Kind::Float);
        let h = &h * (var + self.eps).rsqrt();
        &self.weight * h.to_kind(kind)
    }
}

/// SwiGLU: `down(silu(gate(x)) · up(x))`.
#[derive(Debug)]
pub struct SwiGlu {
    pub gate: Linear,
    pub up: Linear,
    pub down: Linear,
}

impl SwiGlu {
    pub fn new(p: &Params, name: &str) -> Result<SwiGlu> {
        Ok(SwiGlu {
            gate: Linear::new(p, &format!("{name}.gate_proj"), false)?,
            up: Linear::new(p, &format!("{name}.up_proj"), false)?,
            down: Linear::new(p, &format!("{name}.down_proj"), false)?,
        })
    }

    pub fn forward(&self, x: &Tensor) -> Tensor {
        self.down
            .forward(&(self.gate.forward(x).silu() * self.up.forward(x)))
    }
}

/// LeRobot's `apply_rope` tables for positions `[B, L]`: (cos, sin), each `[B, L, 1, D/2]` in
/// fp32, base 10000 whatever the backbone's config says (smolvlm_with_expert.py).
pub fn rope_tables(positions: &Tensor, head_dim: i64) -> (Tensor, Tensor) {
    let d_half = head_dim / 2;
    let dev = positions.device();
    let exponents = Tensor::arange(d_half, (Kind::Float, dev)) * (2.0 / head_dim as f64);
    let timescale = Tensor::pow_scalar(10_000.0f64, &exponents);
    let radians = positions.to_kind(Kind::Float).unsqueeze(-1) / timescale.view([1, 1, d_half]);
    let radians = radians.unsqueeze(2);
    (radians.cos(), radians.sin())
}

/// Rotates `x` `[B, L, H, D]`: the first half against the second, in fp32, back to x's kind.
pub fn apply_rope(x: &Tensor, cos: &Tensor, sin: &Tensor) -> Tensor {
    let kind = x.kind();
    let x = x.to_kind(Kind::Float);
    let d_half = x.size()[3] / 2;
    let x1 = x.narrow(3, 0, d_half);
    let x2 = x.narrow(3, d_half, d_half);
    let a = &x1 * cos - &x2 * sin;
    let b = &x2 * cos + &x1 * sin;
    Tensor::cat(&[a, b], 3).to_kind(kind)
}

/// LeRobot's `eager_attention_forward`: q `[B, L, H, D]`, k and v `[B, S, KVH, D]` (each KV
/// head shared by H/KVH query heads), scores in fp32 scaled by D^-0.5, masked with
/// finfo(f32).min where `mask` `[B, L, S]` is false, fp32 softmax → `[B, L, H·D]` in v's kind.
pub fn eager_attention(q: &Tensor, k: &Tensor, v: &Tensor, mask: &Tensor) -> Result<Tensor> {
    let (b, l, h, d) = q.size4().map_err(|e| invalid("attention", e.to_string()))?;
    let (_, s, kvh, _) = k.size4().map_err(|e| invalid("attention", e.to_string()))?;
    if h % kvh != 0 {
        return Err(invalid(
            "attention",
            format!("{h} heads over {kvh} KV heads"),
        ));
    }
    let groups = h / kvh;
    let expand = |t: &Tensor| {
        t.unsqueeze(3)
            .expand([b, s, kvh, groups, d], false)
            .reshape([b, s, h, d])
    };
    let (k, v) = (expand(k), expand(v));
    let qf = q.to_kind(Kind::Float).transpose(1, 2);
    let kf = k.to_kind(Kind::Float).transpose(1, 2);
    let w = qf.matmul(&kf.transpose(2, 3)) * (d as f64).powf(-0.5);
    let big_neg = Tensor::from(f32::MIN).to_device(w.device());
    let w = w.where_self(&mask.unsqueeze(1), &big_neg);
    let probs = w.softmax(-1, Kind::Float).to_kind(v.kind());
    let out = probs.matmul(&v.permute([0, 2, 1, 3]));
    Ok(out.permute([0, 2, 1, 3]).reshape([b, l, h * d]))
}
