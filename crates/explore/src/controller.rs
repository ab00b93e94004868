//! Arm K: the uncertainty-gated exploration-noise controller (paper §3.4, appendix
//! "Controller"). It wires the readings to the rule of `rule.rs` and keeps the lag.
//!
//! Within one environment step (`observe`), for the N slots in slot order:
//! 1. the σ issued for this step (σ0 at a buffer's first step, otherwise the previous step's
//!    output) is counted as applied;
//! 2. novelty: features enter the whitening statistics, are whitened and scored; the scores are
//!    standardized against earlier steps (z, with m = scores seen before this step), then enter
//!    their statistic capped at mean + 5·SD;
//! 3. value: the PPO critic's values enter their statistic, then are standardized (v);
//! 4. spread: the ensemble's spread enters its statistic, then is standardized (s);
//! 5. the rule gives σ per slot, returned for step t+1 and kept as pending.
//!
//! Once per outer iteration (`update`, after GAE and before PPO): the RND predictor's Adam steps,
//! then the ensemble's fit. Neither touches anything passed in: inputs are detached copies.

use std::collections::{BTreeMap, HashMap};

use policy::Sigma;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde_json::{json, Map, Value};
use tch::{Device, Kind, Tensor};

use crate::arm::{Arm, ArmError, StepView, UpdateView};
use crate::config::ControllerConfig;
use crate::ensemble::{Ensemble, EnsembleFit};
use crate::kind::ArmKind;
use crate::novelty::{to_f64, Novelty, PredictorFit};
use crate::rule::{self, Cell};
use crate::saved::{self, ARM};
use crate::stats::{enter_then_standardize, Ema};

/// Stream ids under the controller's seed: each network and the mask generator draw from their
/// own ChaCha8 stream, so changing one never shifts another.
const STREAM_TARGET: u64 = 1;
const STREAM_PREDICTOR: u64 = 2;
const STREAM_MASKS: u64 = 3;
const STREAM_HEAD0: u64 = 1000;

fn stream(seed: u64, id: u64) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    r.set_stream(id);
    r
}

/// Everything the controller read and decided at one step, per slot (for tests and
/// diagnostics; not saved).
#[derive(Debug, Clone, PartialEq)]
pub struct StepRecord {
    pub novelty_raw: Vec<f64>,
    pub novelty_z: Vec<f64>,
    /// m at the novelty gate.
    pub m: u64,
    pub value_z: Vec<f64>,
    pub spread_raw: Vec<f64>,
    pub spread_z: Vec<f64>,
    pub novel: Vec<bool>,
    pub low: Vec<bool>,
    /// σ for the next step.
    pub sigma: Vec<f32>,
}

/// Sums behind one iteration's log line. Saved with the state, so a resumed run logs exactly
/// what the uninterrupted one does even if a checkpoint falls between two logs.
#[derive(Debug, Clone, Default, PartialEq)]
struct LogAcc {
    samples: u64,
    novelty_raw: f64,
    novelty_z: f64,
    value_raw: f64,
    value_z: f64,
    spread_raw: f64,
    spread_z: f64,
    cells: [u64; 4],
    /// Applied σ: f32 bits → slot-steps.
    applied: BTreeMap<u32, u64>,
    applied_sum: f64,
    applied_n: u64,
    predictor: Option<(f64, f64)>,
    ensemble: Option<(f64, f64)>,
}

impl LogAcc {
    fn state_tensors(&self, out: &mut Vec<(String, Tensor)>) {
        let nan = |p: Option<(f64, f64)>| p.unwrap_or((f64::NAN, f64::NAN));
        let (pb, pa) = nan(self.predictor);
        let (eb, ea) = nan(self.ensemble);
        let sums = [
            self.novelty_raw,
            self.novelty_z,
            self.value_raw,
            self.value_z,
            self.spread_raw,
            self.spread_z,
            self.applied_sum,
            pb,
            pa,
            eb,
            ea,
        ];
        let c = &self.cells;
        let counts = [self.samples, c[0], c[1], c[2], c[3], self.applied_n].map(|x| x as i64);
        let bits: Vec<i64> = self.applied.keys().map(|&b| b as i64).collect();
        let hist: Vec<i64> = self.applied.values().map(|&n| n as i64).collect();
        out.push(("controller.log.sums".into(), saved::f64s(&sums)));
        out.push(("controller.log.counts".into(), saved::i64s(&counts)));
        out.push(("controller.log.sigma_bits".into(), saved::i64s(&bits)));
        out.push(("controller.log.sigma_counts".into(), saved::i64s(&hist)));
    }

    fn load(state: &HashMap<String, Tensor>) -> Result<LogAcc, ArmError> {
        let s = saved::read_f64(state, "controller.log.sums")?;
        let c = saved::read_i64(state, "controller.log.counts")?;
        let bits = saved::read_i64(state, "controller.log.sigma_bits")?;
        let hist = saved::read_i64(state, "controller.log.sigma_counts")?;
        if bits.len() != hist.len() {
            return Err(saved::missing("controller.log.sigma_counts"));
        }
        let pair = |a: f64, b: f64| (!a.is_nan()).then_some((a, b));
        Ok(LogAcc {
            samples: c[0] as u64,
            novelty_raw: s[0],
            novelty_z: s[1],
            value_raw: s[2],
            value_z: s[3],
            spread_raw: s[4],
            spread_z: s[5],
            cells: [c[1] as u64, c[2] as u64, c[3] as u64, c[4] as u64],
            applied: bits
                .iter()
                .zip(&hist)
                .map(|(&b, &n)| (b as u32, n as u64))
                .collect(),
            applied_sum: s[6],
            applied_n: c[5] as u64,
            predictor: pair(s[7], s[8]),
            ensemble: pair(s[9], s[10]),
        })
    }
}

pub struct Controller {
    cfg: ControllerConfig,
    feature_dim: usize,
    novelty: Novelty,
    ensemble: Ensemble,
    value_stats: Ema,
    spread_stats: Ema,
    /// Outer iteration of the buffer being collected (from `begin_buffer`).
    iteration: u64,
    /// σ issued for the coming step, one per slot (empty before the first buffer).
    pending: Vec<f32>,
    /// `update` calls so far.
    updates: u64,
    last: Option<StepRecord>,
    log: LogAcc,
}

fn other(reason: String) -> ArmError {
    ArmError::Other { arm: ARM, reason }
}

/// A detached f32 CPU copy of `t`, checked against `expected`.
fn input(t: &Tensor, op: &'static str, expected: &[i64]) -> Result<Tensor, ArmError> {
    let got = t.size();
    if got != expected {
        return Err(ArmError::Shape {
            arm: ARM,
            op,
            expected: expected.to_vec(),
            got,
        });
    }
    Ok(t.detach()
        .to_device(Device::Cpu)
        .to_kind(Kind::Float)
        .contiguous())
}

/// Fails on the first non-finite element, naming its row and column.
fn check_finite(op: &str, what: &str, v: &[f32], cols: usize) -> Result<(), ArmError> {
    match v.iter().position(|x| !x.is_finite()) {
        None => Ok(()),
        Some(i) => Err(other(format!(
            "{op}: {what} row {} column {} is {}",
            i / cols,
            i % cols,
            v[i]
        ))),
    }
}

fn floats(t: &Tensor) -> Vec<f32> {
    Vec::<f32>::try_from(t.flatten(0, -1)).expect("a float CPU tensor converts")
}

impl Controller {
    /// `feature_dim` is F of the controller features, `value_hidden` the PPO value head's hidden
    /// widths (the ensemble heads copy its shape), `seed` the run's seed for the controller.
    pub fn new(
        cfg: &ControllerConfig,
        feature_dim: usize,
        value_hidden: &[usize],
        seed: u64,
    ) -> Result<Controller, ArmError> {
        cfg.validate()
            .map_err(|(field, reason)| other(format!("arm.controller.{field}: {reason}")))?;
        if feature_dim == 0 {
            return Err(other("feature_dim must be positive".into()));
        }
        if value_hidden.is_empty() || value_hidden.contains(&0) {
            return Err(other(format!(
                "value_hidden {value_hidden:?} needs positive widths"
            )));
        }
        let novelty = Novelty::new(
            cfg,
            feature_dim,
            &mut stream(seed, STREAM_TARGET),
            &mut stream(seed, STREAM_PREDICTOR),
        )?;
        let mut head_rngs: Vec<ChaCha8Rng> = (0..cfg.ensemble_size as u64)
            .map(|k| stream(seed, STREAM_HEAD0 + k))
            .collect();
        let ensemble = Ensemble::new(
            cfg,
            feature_dim,
            value_hidden,
            &mut head_rngs,
            stream(seed, STREAM_MASKS),
        )?;
        Ok(Controller {
            cfg: cfg.clone(),
            feature_dim,
            novelty,
            ensemble,
            value_stats: Ema::new(cfg.decay),
            spread_stats: Ema::new(cfg.decay),
            iteration: 0,
            pending: Vec::new(),
            updates: 0,
            last: None,
            log: LogAcc::default(),
        })
    }

    pub fn config(&self) -> &ControllerConfig {
        &self.cfg
    }
    pub fn novelty(&self) -> &Novelty {
        &self.novelty
    }
    pub fn ensemble(&self) -> &Ensemble {
        &self.ensemble
    }
    pub fn value_stats(&self) -> &Ema {
        &self.value_stats
    }
    pub fn spread_stats(&self) -> &Ema {
        &self.spread_stats
    }
    pub fn iteration(&self) -> u64 {
        self.iteration
    }
    /// σ issued for the coming step.
    pub fn pending(&self) -> &[f32] {
        &self.pending
    }
    /// The readings and decisions of the last `observe`.
    pub fn last_step(&self) -> Option<&StepRecord> {
        self.last.as_ref()
    }

    fn record_applied(&mut self) {
        for &s in &self.pending {
            *self.log.applied.entry(s.to_bits()).or_default() += 1;
            self.log.applied_sum += s as f64;
            self.log.applied_n += 1;
        }
    }
}

impl Arm for Controller {
    fn kind(&self) -> ArmKind {
        ArmKind::K
    }

    /// σ0 for every slot at a buffer's first step; whatever the last step of the previous
    /// buffer computed is dropped (it was never applied).
    fn begin_buffer(&mut self, iteration: u64, slots: usize) -> Sigma {
        self.iteration = iteration;
        self.pending = vec![self.cfg.sigma0 as f32; slots];
        Sigma::per_row(&self.pending)
    }

    fn observe(&mut self, step: StepView) -> Result<Sigma, ArmError> {
        let n = self.pending.len();
        if n == 0 {
            return Err(other("observe: called before begin_buffer".into()));
        }
        let f = self.feature_dim;
        let feats = input(step.features, "observe features", &[n as i64, f as i64])?;
        let vals = input(step.values, "observe values", &[n as i64])?;
        let rows = floats(&feats);
        check_finite("observe", "features", &rows, f)?;
        let values32 = floats(&vals);
        check_finite("observe", "values", &values32, 1)?;
        let values: Vec<f64> = values32.iter().map(|&v| v as f64).collect();

        // 1. The pending σ was applied at this step.
        self.record_applied();
        // 2. Novelty: standardized against earlier steps, enters after, capped.
        let nov = self.novelty.step(&feats, &rows)?;
        // 3. Value: enters, then is standardized.
        let eps = self.cfg.stat_eps;
        let value_z = enter_then_standardize(&mut self.value_stats, &values, eps);
        // 4. Spread of the ensemble at these states: enters, then is standardized.
        let spread_raw = self.ensemble.spread(&feats, &values);
        if let Some(i) = spread_raw.iter().position(|x| !x.is_finite()) {
            return Err(other(format!(
                "observe: ensemble spread of slot {i} is {}",
                spread_raw[i]
            )));
        }
        let spread_z = enter_then_standardize(&mut self.spread_stats, &spread_raw, eps);
        // 5. The rule, per slot.
        let mut rec = StepRecord {
            novelty_raw: nov.raw,
            novelty_z: nov.z,
            m: nov.m,
            value_z,
            spread_raw,
            spread_z,
            novel: Vec::with_capacity(n),
            low: Vec::with_capacity(n),
            sigma: Vec::with_capacity(n),
        };
        for (i, &value) in values.iter().enumerate() {
            let nv = rule::novel(rec.novelty_z[i], rec.m, &self.cfg);
            let lo =
                rule::low_competence(rec.value_z[i], rec.spread_z[i], self.iteration, &self.cfg);
            rec.novel.push(nv);
            rec.low.push(lo);
            rec.sigma.push(rule::sigma(nv, lo, &self.cfg) as f32);
            let l = &mut self.log;
            l.cells[Cell::of(nv, lo).index()] += 1;
            l.samples += 1;
            l.novelty_raw += rec.novelty_raw[i];
            l.novelty_z += rec.novelty_z[i];
            l.value_raw += value;
            l.value_z += rec.value_z[i];
            l.spread_raw += rec.spread_raw[i];
            l.spread_z += rec.spread_z[i];
        }
        self.pending = rec.sigma.clone();
        let out = Sigma::per_row(&rec.sigma);
        self.last = Some(rec);
        Ok(out)
    }

    fn update(&mut self, batch: UpdateView) -> Result<(), ArmError> {
        if batch.iteration != self.iteration {
            return Err(other(format!(
                "update: iteration {} but the buffers were collected for iteration {}",
                batch.iteration, self.iteration
            )));
        }
        let s = batch.features.size().first().copied().unwrap_or(0);
        if s == 0 {
            return Err(other("update: empty batch".into()));
        }
        let f = self.feature_dim;
        let feats = input(batch.features, "update features", &[s, f as i64])?;
        let rets = input(batch.returns, "update returns", &[s])?;
        check_finite("update", "features", &floats(&feats), f)?;
        check_finite("update", "returns", &floats(&rets), 1)?;
        let pred: Option<PredictorFit> = self.novelty.train(&feats);
        let fit: Option<EnsembleFit> = self.ensemble.fit(&feats, &rets);
        self.log.predictor = pred.map(|p| (p.loss_before, p.loss_after));
        self.log.ensemble = fit.map(|e| (e.loss_before, e.loss_after));
        self.updates += 1;
        Ok(())
    }

    /// Means over every slot-step observed since the last call; σ over the steps it was applied
    /// to. Fields: `samples`, `m`, `novelty_raw_mean`, `novelty_z_mean`, `value_raw_mean`,
    /// `value_z_mean`, `spread_raw_mean`, `spread_z_mean`, `cell_frac` (the four cells),
    /// `sigma_hist` (applied σ → slot-steps), `sigma_mean`, `predictor_loss_before/after`,
    /// `ensemble_loss_before/after` (null without an update since the last call), `updates`.
    fn take_log(&mut self) -> Map<String, Value> {
        let l = std::mem::take(&mut self.log);
        let n = l.samples as f64;
        let mean = |x: f64| {
            if l.samples > 0 {
                json!(x / n)
            } else {
                Value::Null
            }
        };
        let mut m = Map::new();
        m.insert("samples".into(), json!(l.samples));
        m.insert("m".into(), json!(self.novelty.m()));
        m.insert("novelty_raw_mean".into(), mean(l.novelty_raw));
        m.insert("novelty_z_mean".into(), mean(l.novelty_z));
        m.insert("value_raw_mean".into(), mean(l.value_raw));
        m.insert("value_z_mean".into(), mean(l.value_z));
        m.insert("spread_raw_mean".into(), mean(l.spread_raw));
        m.insert("spread_z_mean".into(), mean(l.spread_z));
        let cells: Map<String, Value> = Cell::ALL
            .iter()
            .map(|c| (c.name().to_string(), mean(l.cells[c.index()] as f64)))
            .collect();
        m.insert("cell_frac".into(), Value::Object(cells));
        let hist: Map<String, Value> = l
            .applied
            .iter()
            .map(|(&bits, &c)| (format!("{}", f32::from_bits(bits)), json!(c)))
            .collect();
        m.insert("sigma_hist".into(), Value::Object(hist));
        m.insert(
            "sigma_mean".into(),
            if l.applied_n > 0 {
                json!(l.applied_sum / l.applied_n as f64)
            } else {
                Value::Null
            },
        );
        let pair = |p: Option<(f64, f64)>, i: usize| match p {
            Some(p) => json!(if i == 0 { p.0 } else { p.1 }),
            None => Value::Null,
        };
        m.insert("predictor_loss_before".into(), pair(l.predictor, 0));
        m.insert("predictor_loss_after".into(), pair(l.predictor, 1));
        m.insert("ensemble_loss_before".into(), pair(l.ensemble, 0));
        m.insert("ensemble_loss_after".into(), pair(l.ensemble, 1));
        m.insert("updates".into(), json!(self.updates));
        m
    }

    /// `controller.rnd.target.*`, `controller.rnd.predictor.*`, `controller.ensemble.h<k>.*`.
    /// The warm-up's constant becomes the base scale σ0 the rule multiplies (Eq. 3).
    fn set_constant(&mut self, sigma: f64) -> Result<(), ArmError> {
        if !(sigma.is_finite() && sigma > 0.0) {
            return Err(other(format!(
                "base scale σ0 must be positive, got {sigma}"
            )));
        }
        self.cfg.sigma0 = sigma;
        Ok(())
    }

    fn model_tensors(&self) -> Vec<(String, Tensor)> {
        let mut out = Vec::new();
        self.novelty.model_tensors(&mut out);
        self.ensemble.model_tensors(&mut out);
        out
    }

    /// Statistics (`controller.whiten.*`, `controller.stats.{novelty,value,spread}*`), Adam
    /// state (`controller.adam.predictor.*`, `controller.adam.ensemble.h<k>.*`), the mask
    /// generator (`controller.mask_rng.*`), `controller.pending_sigma`, the counters
    /// `controller.iteration` and `controller.updates`, and the sums not yet logged
    /// (`controller.log.*`).
    fn state_tensors(&self) -> Vec<(String, Tensor)> {
        let mut out = Vec::new();
        self.novelty.state_tensors(&mut out);
        for (name, e) in [("value", &self.value_stats), ("spread", &self.spread_stats)] {
            let (s, n) = e.state();
            out.push((format!("controller.stats.{name}"), saved::f64s(&s)));
            out.push((
                format!("controller.stats.{name}.count"),
                saved::i64s(&[n as i64]),
            ));
        }
        self.ensemble.state_tensors(&mut out);
        out.push((
            "controller.pending_sigma".into(),
            Tensor::from_slice(&self.pending),
        ));
        out.push((
            "controller.iteration".into(),
            saved::i64s(&[self.iteration as i64]),
        ));
        out.push((
            "controller.updates".into(),
            saved::i64s(&[self.updates as i64]),
        ));
        self.log.state_tensors(&mut out);
        out
    }

    /// Checks every expected tensor (name, kind, shape) first, so a failed load changes nothing.
    fn load(
        &mut self,
        model: &HashMap<String, Tensor>,
        state: &HashMap<String, Tensor>,
    ) -> Result<(), ArmError> {
        saved::check_all(&self.model_tensors(), model, &[])?;
        saved::check_all(
            &self.state_tensors(),
            state,
            &[
                "controller.pending_sigma",
                "controller.log.sigma_bits",
                "controller.log.sigma_counts",
            ],
        )?;
        let log = LogAcc::load(state)?;
        let pending = to_f64(saved::get(state, "controller.pending_sigma")?)
            .into_iter()
            .map(|x| x as f32)
            .collect();
        self.novelty.load(model, state)?;
        self.ensemble.load(model, state)?;
        let decay = self.cfg.decay;
        let read = |name: &str| -> Result<Ema, ArmError> {
            let s = saved::read_f64(state, &format!("controller.stats.{name}"))?;
            let n = saved::read_i64(state, &format!("controller.stats.{name}.count"))?[0];
            Ok(Ema::from_state(decay, [s[0], s[1], s[2]], n as u64))
        };
        self.value_stats = read("value")?;
        self.spread_stats = read("spread")?;
        self.iteration = saved::read_i64(state, "controller.iteration")?[0] as u64;
        self.updates = saved::read_i64(state, "controller.updates")?[0] as u64;
        self.pending = pending;
        self.log = log;
        self.last = None;
        Ok(())
    }
}
