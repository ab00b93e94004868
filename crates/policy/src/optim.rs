//! AdamW with saveable state, in the three precision regimes of the paper's appendix "Precision" (docs/training.md).
//!
//! tch's optimizer wraps libtorch's C++ one, whose moments cannot be read or restored, so exact
//! resume needs our own. This is PyTorch's single-tensor AdamW, op for op:
//! `p ← p·(1 − lr·wd)`, `m ← β1·m + (1−β1)·g`, `v ← β2·v + (1−β2)·g²`,
//! `p ← p − (lr/(1−β1ᵗ))·m / (sqrt(v)/sqrt(1−β2ᵗ) + eps)`.
//!
//! - `fp32`: parameters and moments in f32.
//! - `bf16-inplace`: parameters and moments stored in bf16 and updated in place — every op
//!   above rounds to bf16, so an update below half a bf16 ulp of the weight is lost (the
//!   reference recipe).
//! - `fp32-master`: an f32 master copy and f32 moments are updated, then cast to the bf16
//!   parameters the forward pass reads.

use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

use crate::error::{PolicyError, Result};

/// Numerical regime of the trainable parameters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Precision {
    Fp32,
    Bf16Inplace,
    Fp32Master,
}

impl Precision {
    /// Kind of the parameters the forward pass reads.
    pub fn param_kind(self) -> Kind {
        match self {
            Precision::Fp32 => Kind::Float,
            Precision::Bf16Inplace | Precision::Fp32Master => Kind::BFloat16,
        }
    }
    pub fn as_str(self) -> &'static str {
        match self {
            Precision::Fp32 => "fp32",
            Precision::Bf16Inplace => "bf16-inplace",
            Precision::Fp32Master => "fp32-master",
        }
    }
    pub fn parse(s: &str) -> Option<Precision> {
        match s {
            "fp32" => Some(Precision::Fp32),
            "bf16-inplace" => Some(Precision::Bf16Inplace),
            "fp32-master" => Some(Precision::Fp32Master),
            _ => None,
        }
    }
}

/// AdamW hyper-parameters (the reference recipe's defaults, paper §3.2: betas 0.9/0.95, eps 1e-8, weight decay 0.01).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AdamWConfig {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    pub weight_decay: f64,
}

impl AdamWConfig {
    pub fn new(lr: f64) -> Self {
        AdamWConfig {
            lr,
            beta1: 0.9,
            beta2: 0.95,
            eps: 1e-8,
            weight_decay: 0.01,
        }
    }
}

struct Slot {
    name: String,
    /// The live variable the forward pass reads (its kind is `precision.param_kind()`).
    param: Tensor,
    /// f32 master copy (`fp32-master` only).
    master: Option<Tensor>,
    m: Tensor,
    v: Tensor,
}

/// AdamW over a fixed, named set of parameters.
pub struct AdamW {
    pub cfg: AdamWConfig,
    precision: Precision,
    slots: Vec<Slot>,
    steps: i64,
}

impl AdamW {
    /// `params`: (name, variable) pairs, variables already of `precision.param_kind()`.
    pub fn new(
        params: Vec<(String, Tensor)>,
        cfg: AdamWConfig,
        precision: Precision,
    ) -> Result<Self> {
        let want = precision.param_kind();
        let mut slots = Vec::with_capacity(params.len());
        for (name, param) in params {
            if param.kind() != want {
                return Err(PolicyError::Invalid {
                    op: "AdamW::new",
                    reason: format!(
                        "{name} is {:?}, precision {} needs {want:?}",
                        param.kind(),
                        precision.as_str()
                    ),
                });
            }
            let state_kind = if precision == Precision::Fp32Master {
                Kind::Float
            } else {
                want
            };
            let master =
                (precision == Precision::Fp32Master).then(|| param.detach().to_kind(Kind::Float));
            let m = param.zeros_like().to_kind(state_kind);
            let v = param.zeros_like().to_kind(state_kind);
            slots.push(Slot {
                name,
                param,
                master,
                m,
                v,
            });
        }
        Ok(AdamW {
            cfg,
            precision,
            slots,
            steps: 0,
        })
    }

    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// Optimizer steps taken so far.
    pub fn steps(&self) -> i64 {
        self.steps
    }

    pub fn zero_grad(&mut self) {
        for s in &mut self.slots {
            let mut g = s.param.grad();
            if g.defined() {
                let _ = g.zero_();
            }
        }
    }

    /// Global L2 norm of the gradients (computed in f64 from f32 partial sums).
    pub fn grad_norm(&self) -> f64 {
        self.slots
            .iter()
            .filter_map(|s| {
                let g = s.param.grad();
                g.defined().then(|| {
                    g.to_kind(Kind::Float)
                        .square()
                        .sum(Kind::Double)
                        .double_value(&[])
                })
            })
            .sum::<f64>()
            .sqrt()
    }

    /// Scales the gradients so their global norm is at most `max_norm` (PyTorch's
    /// `clip_grad_norm_`: coefficient `max_norm/(norm + 1e-6)` clamped to 1). Returns the norm
    /// before clipping; a non-finite norm leaves the gradients untouched.
    pub fn clip_grad_norm(&mut self, max_norm: f64) -> f64 {
        let norm = self.grad_norm();
        if norm.is_finite() {
            let coef = (max_norm / (norm + 1e-6)).min(1.0);
            if coef < 1.0 {
                for s in &mut self.slots {
                    let mut g = s.param.grad();
                    if g.defined() {
                        let _ = g.g_mul_scalar_(coef);
                    }
                }
            }
        }
        norm
    }

    /// One AdamW step from the accumulated gradients (parameters without a gradient are skipped).
    pub fn step(&mut self) {
        self.steps += 1;
        let c = self.cfg;
        let t = self.steps as f64;
        let bc1 = 1.0 - c.beta1.powf(t);
        let bc2_sqrt = (1.0 - c.beta2.powf(t)).sqrt();
        let step_size = c.lr / bc1;
        tch::no_grad(|| {
            for s in &mut self.slots {
                let g = s.param.grad();
                if !g.defined() {
                    continue;
                }
                let mut target = match &s.master {
                    Some(m) => m.shallow_clone(),
                    None => s.param.shallow_clone(),
                };
                let g = g.to_kind(s.m.kind());
                let _ = target.g_mul_scalar_(1.0 - c.lr * c.weight_decay);
                let _ = s.m.g_mul_scalar_(c.beta1);
                let _ = s.m.g_add_(&(&g * (1.0 - c.beta1)));
                let _ = s.v.g_mul_scalar_(c.beta2);
                let _ = s.v.addcmul_(&g, &g.g_mul_scalar(1.0 - c.beta2));
                let denom = s.v.sqrt().g_div_scalar(bc2_sqrt).g_add_scalar(c.eps);
                let _ = target.addcdiv_(&(&s.m * -step_size), &denom);
                if s.master.is_some() {
                    s.param.copy_(&target.to_kind(s.param.kind()));
                }
            }
        });
    }

    /// Named state tensors (`<prefix>.<param>.exp_avg`, `.exp_avg_sq`, `.master`, and
    /// `<prefix>.steps`) for a checkpoint.
    pub fn state_tensors(&self, prefix: &str) -> Vec<(String, Tensor)> {
        let mut out = vec![(format!("{prefix}.steps"), Tensor::from_slice(&[self.steps]))];
        for s in &self.slots {
            out.push((format!("{prefix}.{}.exp_avg", s.name), s.m.shallow_clone()));
            out.push((
                format!("{prefix}.{}.exp_avg_sq", s.name),
                s.v.shallow_clone(),
            ));
            if let Some(m) = &s.master {
                out.push((format!("{prefix}.{}.master", s.name), m.shallow_clone()));
            }
        }
        out
    }

    /// Restores what [`AdamW::state_tensors`] saved; every tensor must be present.
    pub fn load_state(
        &mut self,
        named: &std::collections::HashMap<String, Tensor>,
        prefix: &str,
        file: &str,
    ) -> Result<()> {
        let get = |n: String| -> Result<&Tensor> {
            named.get(&n).ok_or_else(|| PolicyError::Weights {
                file: file.to_string(),
                reason: format!("tensor {n} is missing"),
            })
        };
        self.steps = get(format!("{prefix}.steps"))?.int64_value(&[0]);
        tch::no_grad(|| -> Result<()> {
            for s in &mut self.slots {
                let m = get(format!("{prefix}.{}.exp_avg", s.name))?;
                let v = get(format!("{prefix}.{}.exp_avg_sq", s.name))?;
                if m.size() != s.m.size() || v.size() != s.v.size() {
                    return Err(PolicyError::Weights {
                        file: file.to_string(),
                        reason: format!("optimizer state of {} has the wrong shape", s.name),
                    });
                }
                s.m.copy_(&m.to_kind(s.m.kind()));
                s.v.copy_(&v.to_kind(s.v.kind()));
                if let Some(master) = &mut s.master {
                    master.copy_(&get(format!("{prefix}.{}.master", s.name))?.to_kind(Kind::Float));
                }
            }
            Ok(())
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The paper's arithmetic (appendix "Precision"): a bf16 weight of 0.02 (stored 0.02001953125) is
    /// 1.2207e-4 from its neighbours; twenty AdamW updates of size 5e-6 leave it unchanged in
    /// place and move an fp32 master by about 1e-4 — through this optimizer, not a copy of it.
    #[test]
    fn bf16_inplace_absorbs_small_updates_and_fp32_master_does_not() {
        let run = |precision: Precision| -> (f64, f64) {
            let p = Tensor::from_slice(&[0.02f32])
                .to_kind(precision.param_kind())
                .set_requires_grad(true);
            let before = p.to_kind(Kind::Double).double_value(&[0]);
            let mut opt = AdamW::new(
                vec![("w".into(), p.shallow_clone())],
                AdamWConfig::new(5e-6),
                precision,
            )
            .unwrap();
            for _ in 0..20 {
                opt.zero_grad();
                // A constant positive gradient: every Adam step has size lr and sign −.
                (&p * 1.0).sum(Kind::Float).backward();
                opt.step();
            }
            let master = opt
                .state_tensors("o")
                .iter()
                .find(|(n, _)| n.ends_with(".master"))
                .map(|(_, t)| t.double_value(&[0]));
            (
                p.to_kind(Kind::Double).double_value(&[0]) - before,
                master.map(|m| m - 0.020_019_531_25).unwrap_or(f64::NAN),
            )
        };
        assert_eq!(
            Tensor::from_slice(&[0.02f32])
                .to_kind(Kind::BFloat16)
                .to_kind(Kind::Double)
                .double_value(&[0]),
            0.020_019_531_25
        );
        let (moved_inplace, _) = run(Precision::Bf16Inplace);
        assert_eq!(
            moved_inplace, 0.0,
            "bf16 in place must absorb all twenty updates"
        );
        let (_, moved_master) = run(Precision::Fp32Master);
        assert!(
            (moved_master + 1.0e-4).abs() < 2e-7,
            "fp32 master moved by {moved_master}"
        );
        let (moved_fp32, _) = run(Precision::Fp32);
        assert!(
            (moved_fp32 + 1.0e-4).abs() < 2e-7,
            "fp32 moved by {moved_fp32}"
        );
    }

    #[test]
    fn adamw_matches_a_hand_computed_first_step() {
        // p = 1, g = 0.5, lr = 0.1, wd = 0.01: p ← 1·(1 − 0.001) = 0.999; m = 0.05, v = 0.0125;
        // m̂ = 0.5, sqrt(v̂) = 0.5 → p ← 0.999 − 0.1·0.5/(0.5 + 1e-8) = 0.899000002.
        let p = Tensor::from_slice(&[1.0f64]).set_requires_grad(true);
        let p32 = Tensor::from_slice(&[1.0f32]).set_requires_grad(true);
        let mut opt = AdamW::new(
            vec![("p".into(), p32.shallow_clone())],
            AdamWConfig::new(0.1),
            Precision::Fp32,
        )
        .unwrap();
        (&p32 * 0.5).sum(Kind::Float).backward();
        opt.step();
        assert!((p32.double_value(&[0]) - 0.899_000_002).abs() < 1e-6);
        drop(p);
    }

    #[test]
    fn clipping_scales_to_the_max_norm() {
        let p = Tensor::from_slice(&[0.0f32, 0.0]).set_requires_grad(true);
        let mut opt = AdamW::new(
            vec![("p".into(), p.shallow_clone())],
            AdamWConfig::new(0.1),
            Precision::Fp32,
        )
        .unwrap();
        (&p * Tensor::from_slice(&[3.0f32, 4.0]))
            .sum(Kind::Float)
            .backward();
        let n = opt.clip_grad_norm(1.0);
        assert!((n - 5.0).abs() < 1e-9);
        assert!((opt.grad_norm() - 1.0).abs() < 1e-5);
    }

    #[test]
    fn state_round_trips() {
        let p = Tensor::from_slice(&[0.5f32, -0.5])
            .to_kind(Kind::BFloat16)
            .set_requires_grad(true);
        let mut opt = AdamW::new(
            vec![("p".into(), p.shallow_clone())],
            AdamWConfig::new(1e-2),
            Precision::Fp32Master,
        )
        .unwrap();
        (&p * 2.0).sum(Kind::Float).backward();
        opt.step();
        let saved: std::collections::HashMap<String, Tensor> = opt
            .state_tensors("actor")
            .into_iter()
            .map(|(n, t)| (n, t.copy()))
            .collect();
        let q = p.detach().copy().set_requires_grad(true);
        let mut opt2 = AdamW::new(
            vec![("p".into(), q.shallow_clone())],
            AdamWConfig::new(1e-2),
            Precision::Fp32Master,
        )
        .unwrap();
        opt2.load_state(&saved, "actor", "test").unwrap();
        assert_eq!(opt2.steps(), 1);
        assert!(opt2
            .load_state(&std::collections::HashMap::new(), "actor", "x.safetensors")
            .unwrap_err()
            .to_string()
            .contains("x.safetensors"));
    }
}
