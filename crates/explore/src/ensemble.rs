//! The controller's own value ensemble (paper, appendix "Two critics, and which one PPO uses").
//!
//! Heads of the PPO value head's shape on the same pooled features, each from its own
//! initialisation stream, each fitted once per outer iteration on its own Bernoulli(0.5) mask of
//! that iteration's samples by MSE onto the GAE returns (4 epochs, its own Adam at 3e-4); random
//! priors are off. The one quantity taken from them is their spread at a state: the sample SD
//! (n − 1 divisor) across heads, or, with a single head, half its absolute difference to the
//! PPO critic. Nothing they output enters an advantage, a return or the PPO loss.

use std::collections::HashMap;

use policy::heads::ValueHead;
use policy::optim::{AdamW, Precision};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use tch::{nn, Device, Kind, Tensor};

use crate::arm::ArmError;
use crate::config::ControllerConfig;
use crate::novelty::{adam, to_f64};
use crate::saved::{self, ARM};

/// Fit diagnostics of one outer iteration, averaged over the heads that had samples.
#[derive(Debug, Clone, PartialEq)]
pub struct EnsembleFit {
    /// MSE on each head's masked samples before its first step.
    pub loss_before: f64,
    /// The same after its last step.
    pub loss_after: f64,
    /// Masked samples per head.
    pub rows: Vec<usize>,
}

/// Spread per sample from the heads' values `head_values[k][i]` and the PPO critic's `v_ppo[i]`.
pub fn spread_of(head_values: &[Vec<f64>], v_ppo: &[f64]) -> Vec<f64> {
    let k = head_values.len();
    (0..v_ppo.len())
        .map(|i| {
            if k == 1 {
                return (v_ppo[i] - head_values[0][i]).abs() / 2.0;
            }
            let mean = head_values.iter().map(|h| h[i]).sum::<f64>() / k as f64;
            let ss = head_values
                .iter()
                .map(|h| (h[i] - mean).powi(2))
                .sum::<f64>();
            (ss / (k - 1) as f64).sqrt()
        })
        .collect()
}

pub struct Ensemble {
    _store: nn::VarStore,
    heads: Vec<ValueHead>,
    opts: Vec<AdamW>,
    mask_rng: ChaCha8Rng,
    epochs: usize,
    batch: usize,
    p: f64,
}

impl Ensemble {
    /// `head_rngs[k]` initialises head k; `mask_rng` draws the masks (and mini-batch orders).
    pub fn new(
        cfg: &ControllerConfig,
        feature_dim: usize,
        value_hidden: &[usize],
        head_rngs: &mut [ChaCha8Rng],
        mask_rng: ChaCha8Rng,
    ) -> Result<Self, ArmError> {
        let store = nn::VarStore::new(Device::Cpu);
        let mut heads = Vec::with_capacity(head_rngs.len());
        let mut opts = Vec::with_capacity(head_rngs.len());
        for (k, rng) in head_rngs.iter_mut().enumerate() {
            let head = ValueHead::new(
                store.root() / "ensemble" / format!("h{k}"),
                feature_dim,
                value_hidden,
                rng,
            );
            let opt = AdamW::new(
                saved::mlp_params("", &head.mlp),
                adam(cfg.ensemble_lr),
                Precision::Fp32,
            )
            .map_err(|e| ArmError::Other {
                arm: ARM,
                reason: format!("ensemble head {k} optimizer: {e}"),
            })?;
            heads.push(head);
            opts.push(opt);
        }
        Ok(Ensemble {
            _store: store,
            heads,
            opts,
            mask_rng,
            epochs: cfg.ensemble_epochs,
            batch: cfg.ensemble_batch,
            p: cfg.ensemble_mask_p,
        })
    }

    pub fn size(&self) -> usize {
        self.heads.len()
    }

    /// Every head's value at `[N, F]` features: `[K][N]` (no gradient).
    pub fn predict(&self, features: &Tensor) -> Vec<Vec<f64>> {
        tch::no_grad(|| {
            self.heads
                .iter()
                .map(|h| to_f64(&h.forward(features)))
                .collect()
        })
    }

    pub fn spread(&self, features: &Tensor, v_ppo: &[f64]) -> Vec<f64> {
        spread_of(&self.predict(features), v_ppo)
    }

    /// Once per outer iteration: draws a fresh Bernoulli(p) mask per head over the `S` samples
    /// (head by head, sample by sample), then fits each head on its rows for `epochs` epochs,
    /// one Adam step per mini-batch (the whole masked set when `batch` is 0; otherwise a fresh
    /// permutation per head and epoch, cut into `batch`-row pieces). `None` when no head got a
    /// sample or no epoch is configured.
    pub fn fit(&mut self, features: &Tensor, returns: &Tensor) -> Option<EnsembleFit> {
        let s = features.size()[0] as usize;
        let masks: Vec<Vec<i64>> = (0..self.heads.len())
            .map(|_| {
                (0..s as i64)
                    .filter(|_| self.mask_rng.random_bool(self.p))
                    .collect()
            })
            .collect();
        let rows: Vec<usize> = masks.iter().map(Vec::len).collect();
        if self.epochs == 0 || rows.iter().all(|&r| r == 0) {
            return None;
        }
        let (mut before, mut after, mut fitted) = (0.0, 0.0, 0usize);
        for (k, mask) in masks.iter().enumerate() {
            if mask.is_empty() {
                continue;
            }
            let idx = Tensor::from_slice(mask);
            let x = features.index_select(0, &idx);
            let y = returns.index_select(0, &idx);
            before += tch::no_grad(|| mse(&self.heads[k], &x, &y));
            for _ in 0..self.epochs {
                for piece in self.pieces(mask.len()) {
                    let (xb, yb) = match &piece {
                        None => (x.shallow_clone(), y.shallow_clone()),
                        Some(p) => {
                            let pi = Tensor::from_slice(p);
                            (x.index_select(0, &pi), y.index_select(0, &pi))
                        }
                    };
                    self.opts[k].zero_grad();
                    let loss = (self.heads[k].forward(&xb) - &yb)
                        .square()
                        .mean(Kind::Float);
                    loss.backward();
                    self.opts[k].step();
                }
            }
            self.opts[k].zero_grad();
            after += tch::no_grad(|| mse(&self.heads[k], &x, &y));
            fitted += 1;
        }
        Some(EnsembleFit {
            loss_before: before / fitted as f64,
            loss_after: after / fitted as f64,
            rows,
        })
    }

    /// Row positions (into the masked set of `n` rows) of each mini-batch of one epoch; a single
    /// `None` stands for the whole set.
    fn pieces(&mut self, n: usize) -> Vec<Option<Vec<i64>>> {
        if self.batch == 0 || self.batch >= n {
            return vec![None];
        }
        let mut order: Vec<i64> = (0..n as i64).collect();
        for i in (1..n).rev() {
            let j = self.mask_rng.random_range(0..=i);
            order.swap(i, j);
        }
        order.chunks(self.batch).map(|c| Some(c.to_vec())).collect()
    }

    pub(crate) fn model_tensors(&self, out: &mut Vec<(String, Tensor)>) {
        for (k, h) in self.heads.iter().enumerate() {
            out.extend(saved::mlp_params(
                &format!("controller.ensemble.h{k}"),
                &h.mlp,
            ));
        }
    }

    pub(crate) fn state_tensors(&self, out: &mut Vec<(String, Tensor)>) {
        for (k, o) in self.opts.iter().enumerate() {
            out.extend(o.state_tensors(&format!("controller.adam.ensemble.h{k}")));
        }
        let pos = self.mask_rng.get_word_pos();
        out.push((
            "controller.mask_rng.seed".into(),
            Tensor::from_slice(&self.mask_rng.get_seed()),
        ));
        out.push((
            "controller.mask_rng.stream".into(),
            saved::i64s(&[self.mask_rng.get_stream() as i64]),
        ));
        out.push((
            "controller.mask_rng.word_pos".into(),
            saved::i64s(&[pos as u64 as i64, (pos >> 64) as u64 as i64]),
        ));
    }

    pub(crate) fn load(
        &mut self,
        model: &HashMap<String, Tensor>,
        state: &HashMap<String, Tensor>,
    ) -> Result<(), ArmError> {
        for (k, h) in self.heads.iter_mut().enumerate() {
            saved::load_mlp(&mut h.mlp, &format!("controller.ensemble.h{k}"), model)?;
        }
        for (k, o) in self.opts.iter_mut().enumerate() {
            o.load_state(
                state,
                &format!("controller.adam.ensemble.h{k}"),
                "train_state",
            )
            .map_err(|e| ArmError::Other {
                arm: ARM,
                reason: format!("load: {e}"),
            })?;
        }
        let name = "controller.mask_rng.seed";
        let seed_t = saved::get(state, name)?;
        let seed: [u8; 32] = Vec::<u8>::try_from(seed_t.flatten(0, -1))
            .ok()
            .and_then(|v| v.try_into().ok())
            .ok_or_else(|| saved::missing(name))?;
        let stream = saved::read_i64(state, "controller.mask_rng.stream")?[0] as u64;
        let pos = saved::read_i64(state, "controller.mask_rng.word_pos")?;
        let pos = (pos[0] as u64 as u128) | ((pos[1] as u64 as u128) << 64);
        let mut rng = <ChaCha8Rng as rand::SeedableRng>::from_seed(seed);
        rng.set_stream(stream);
        rng.set_word_pos(pos);
        self.mask_rng = rng;
        Ok(())
    }
}

/// MSE of a head on `[S, F]` features against `[S]` targets.
fn mse(head: &ValueHead, x: &Tensor, y: &Tensor) -> f64 {
    (head.forward(x) - y)
        .square()
        .mean(Kind::Float)
        .double_value(&[])
}
