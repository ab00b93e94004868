//! Novelty by random network distillation (paper §3.4 and appendix "The novelty network").
//!
//! Target and predictor are both Linear(F, 256) – ReLU – Linear(256, 128); the target stays at
//! its random initialisation, the predictor is trained to match it. The input is the controller
//! feature vector whitened per dimension by an EMA mean/variance and clipped to ±5; the raw
//! score is the mean squared target–predictor difference over the 128 outputs. The score is
//! standardized against the EMA of earlier steps' scores (z), then enters that statistic capped
//! at mean + 5·SD; m is the number of scores it has seen.
//!
//! Whitening order (the paper is silent): a step's feature vectors enter the whitening
//! statistics first, then the step is whitened. Whitening is an input transform, not a detector,
//! so there is no burst to guard against, and it keeps every input finite from the first sample.

use std::collections::HashMap;

use policy::layers::{Activation, Mlp};
use policy::optim::{AdamW, AdamWConfig, Precision};
use rand_chacha::ChaCha8Rng;
use tch::{nn, Device, Kind, Tensor};

use crate::arm::ArmError;
use crate::config::ControllerConfig;
use crate::saved::{self, ARM};
use crate::stats::{standardize_then_enter_capped, Ema, EmaVec};

/// Plain Adam (PyTorch's `torch.optim.Adam` defaults) at learning rate `lr`: our AdamW with no
/// weight decay.
pub(crate) fn adam(lr: f64) -> AdamWConfig {
    AdamWConfig {
        lr,
        beta1: 0.9,
        beta2: 0.999,
        eps: 1e-8,
        weight_decay: 0.0,
    }
}

/// The readings of one step.
#[derive(Debug, Clone, PartialEq)]
pub struct NoveltyStep {
    /// Raw scores per slot.
    pub raw: Vec<f64>,
    /// Scores standardized against earlier steps.
    pub z: Vec<f64>,
    /// Scores the statistic had seen when `z` was standardized (the current step's excluded).
    pub m: u64,
}

/// The predictor's loss on the iteration's features before its first Adam step and after its
/// last one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PredictorFit {
    pub loss_before: f64,
    pub loss_after: f64,
}

pub struct Novelty {
    _target_store: nn::VarStore,
    _predictor_store: nn::VarStore,
    target: Mlp,
    predictor: Mlp,
    opt: AdamW,
    whiten: EmaVec,
    scores: Ema,
    decay: f64,
    clip: f64,
    cap_sd: f64,
    eps: f64,
    steps: usize,
}

impl Novelty {
    pub fn new(
        cfg: &ControllerConfig,
        feature_dim: usize,
        target_rng: &mut ChaCha8Rng,
        predictor_rng: &mut ChaCha8Rng,
    ) -> Result<Self, ArmError> {
        let widths = [
            feature_dim as i64,
            cfg.rnd_hidden as i64,
            cfg.rnd_out as i64,
        ];
        let mut target_store = nn::VarStore::new(Device::Cpu);
        let target = Mlp::new(
            target_store.root() / "rnd" / "target",
            &widths,
            Activation::Relu,
            false,
            target_rng,
        );
        target_store.freeze();
        let predictor_store = nn::VarStore::new(Device::Cpu);
        let predictor = Mlp::new(
            predictor_store.root() / "rnd" / "predictor",
            &widths,
            Activation::Relu,
            false,
            predictor_rng,
        );
        let opt = AdamW::new(
            saved::mlp_params("", &predictor),
            adam(cfg.predictor_lr),
            Precision::Fp32,
        )
        .map_err(|e| ArmError::Other {
            arm: ARM,
            reason: format!("novelty predictor optimizer: {e}"),
        })?;
        Ok(Novelty {
            _target_store: target_store,
            _predictor_store: predictor_store,
            target,
            predictor,
            opt,
            whiten: EmaVec::new(cfg.decay, feature_dim),
            scores: Ema::new(cfg.decay),
            decay: cfg.decay,
            clip: cfg.whiten_clip,
            cap_sd: cfg.novelty_cap_sd,
            eps: cfg.stat_eps,
            steps: cfg.predictor_steps,
        })
    }

    /// m: the number of scores the novelty statistic has seen.
    pub fn m(&self) -> u64 {
        self.scores.count()
    }

    pub fn score_stats(&self) -> &Ema {
        &self.scores
    }

    pub fn whitening(&self) -> &EmaVec {
        &self.whiten
    }

    /// `[B, F]` features → whitened, clipped inputs with the statistics as they stand.
    pub fn whitened(&self, features: &Tensor) -> Tensor {
        self.whiten.whiten(features, self.clip, self.eps)
    }

    /// Raw scores `[B]` of already whitened inputs (no gradient).
    fn raw(&self, whitened: &Tensor) -> Tensor {
        tch::no_grad(|| {
            (self.predictor.forward(whitened) - self.target.forward(whitened))
                .square()
                .mean_dim([1i64].as_slice(), false, Kind::Float)
        })
    }

    /// Raw scores of `[B, F]` features under the current whitening, changing nothing.
    pub fn scores_of(&self, features: &Tensor) -> Vec<f64> {
        to_f64(&self.raw(&self.whitened(features)))
    }

    /// One environment step: `features` `[N, F]` (f32, CPU, detached) whose rows, flattened, are
    /// `rows`. The rows enter the whitening statistics in slot order, the step is whitened and
    /// scored, the scores are standardized against earlier steps and then enter, capped.
    pub fn step(&mut self, features: &Tensor, rows: &[f32]) -> Result<NoveltyStep, ArmError> {
        let f = self.whiten.dim();
        for row in rows.chunks_exact(f) {
            self.whiten.push(row);
        }
        let raw = to_f64(&self.raw(&self.whitened(features)));
        if let Some(i) = raw.iter().position(|x| !x.is_finite()) {
            return Err(ArmError::Other {
                arm: ARM,
                reason: format!("observe: novelty score of slot {i} is {}", raw[i]),
            });
        }
        let m = self.scores.count();
        let z = standardize_then_enter_capped(&mut self.scores, &raw, self.cap_sd, self.eps);
        Ok(NoveltyStep { raw, z, m })
    }

    /// Once per outer iteration: `steps` full-batch Adam steps of the predictor on the
    /// iteration's features, whitened with the statistics current at this point (they are not
    /// updated here). `None` when the predictor takes no steps.
    pub fn train(&mut self, features: &Tensor) -> Option<PredictorFit> {
        if self.steps == 0 {
            return None;
        }
        let w = self.whitened(features);
        let target = tch::no_grad(|| self.target.forward(&w));
        let mut before = f64::NAN;
        for k in 0..self.steps {
            self.opt.zero_grad();
            let loss = (self.predictor.forward(&w) - &target)
                .square()
                .mean(Kind::Float);
            if k == 0 {
                before = loss.double_value(&[]);
            }
            loss.backward();
            self.opt.step();
        }
        self.opt.zero_grad();
        let after = tch::no_grad(|| {
            (self.predictor.forward(&w) - &target)
                .square()
                .mean(Kind::Float)
                .double_value(&[])
        });
        Some(PredictorFit {
            loss_before: before,
            loss_after: after,
        })
    }

    pub(crate) fn model_tensors(&self, out: &mut Vec<(String, Tensor)>) {
        out.extend(saved::mlp_params("controller.rnd.target", &self.target));
        out.extend(saved::mlp_params(
            "controller.rnd.predictor",
            &self.predictor,
        ));
    }

    pub(crate) fn state_tensors(&self, out: &mut Vec<(String, Tensor)>) {
        let (w, count, mean, var) = self.whiten.state();
        out.push(("controller.whiten.weight".into(), saved::f64s(&[w])));
        out.push((
            "controller.whiten.count".into(),
            saved::i64s(&[count as i64]),
        ));
        out.push(("controller.whiten.mean".into(), saved::f64s(mean)));
        out.push(("controller.whiten.var".into(), saved::f64s(var)));
        let (s, n) = self.scores.state();
        out.push(("controller.stats.novelty".into(), saved::f64s(&s)));
        out.push((
            "controller.stats.novelty.count".into(),
            saved::i64s(&[n as i64]),
        ));
        out.extend(self.opt.state_tensors("controller.adam.predictor"));
    }

    /// Restores what the two functions above wrote (already checked by the caller).
    pub(crate) fn load(
        &mut self,
        model: &HashMap<String, Tensor>,
        state: &HashMap<String, Tensor>,
    ) -> Result<(), ArmError> {
        saved::load_mlp(&mut self.target, "controller.rnd.target", model)?;
        saved::load_mlp(&mut self.predictor, "controller.rnd.predictor", model)?;
        let w = saved::read_f64(state, "controller.whiten.weight")?[0];
        let count = saved::read_i64(state, "controller.whiten.count")?[0] as u64;
        let mean = saved::read_f64(state, "controller.whiten.mean")?;
        let var = saved::read_f64(state, "controller.whiten.var")?;
        self.whiten = EmaVec::from_state(self.decay, w, count, mean, var);
        let s = saved::read_f64(state, "controller.stats.novelty")?;
        let n = saved::read_i64(state, "controller.stats.novelty.count")?[0] as u64;
        self.scores = Ema::from_state(self.decay, [s[0], s[1], s[2]], n);
        self.opt
            .load_state(state, "controller.adam.predictor", "train_state")
            .map_err(|e| ArmError::Other {
                arm: ARM,
                reason: format!("load: {e}"),
            })
    }
}

pub(crate) fn to_f64(t: &Tensor) -> Vec<f64> {
    Vec::<f32>::try_from(t.to_kind(Kind::Float).flatten(0, -1))
        .expect("a float tensor converts")
        .into_iter()
        .map(f64::from)
        .collect()
}
