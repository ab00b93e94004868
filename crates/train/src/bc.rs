//! Behaviour cloning of the flow policy on demonstrations (the pretrained starting point).
//!
//! Loss: flow matching with `t ~ Beta(α, β)` scaled into [0.001, 1] (SmolVLA), `x_t = t·ε +
//! (1−t)·a`, target `u = ε − a`, over chunks of the expert's next C actions (padded steps masked).
//! A ShortCut policy (`policy.flow = "shortcut"`) adds self-consistency rows
//! (`policy::shortcut`).

use indicatif::{ProgressBar, ProgressStyle};
use policy::optim::{AdamW, AdamWConfig, Precision};
use policy::FlowKind;
use rand::seq::SliceRandom;
use rand_distr::{Beta, Distribution};
use serde::Serialize;
use tch::Tensor;

use crate::config::BcConfig;
use crate::demos::DemoSet;
use crate::error::{Result, TrainError};
use crate::model::{PolicyModel, ACTOR_PREFIXES};
use crate::rng;

/// What behaviour cloning did, for config.json and the closing table.
#[derive(Debug, Clone, Serialize)]
pub struct BcReport {
    pub demos: usize,
    pub samples: usize,
    pub epochs: usize,
    pub optimizer_steps: i64,
    /// Mean loss of each epoch.
    pub loss: Vec<f64>,
    pub seconds: f64,
}

/// Flattened training set: one row per (demo, step).
pub(crate) struct Dataset {
    pub(crate) obs: Tensor,
    pub(crate) actions: Tensor,
    pub(crate) mask: Tensor,
    pub(crate) task: Tensor,
    pub(crate) rows: usize,
}

pub(crate) fn build_dataset(demos: &DemoSet, chunk: usize, pad: usize) -> Dataset {
    let (od, ad) = (demos.obs_dim, demos.act_dim);
    let rows = demos.samples();
    let mut obs = Vec::with_capacity(rows * od);
    let mut act = vec![0f32; rows * chunk * pad];
    let mut mask = vec![0f32; rows * chunk];
    let mut task = Vec::with_capacity(rows);
    let mut r = 0;
    for d in &demos.demos {
        for t in 0..d.steps {
            obs.extend_from_slice(&d.obs[t * od..(t + 1) * od]);
            for c in 0..chunk {
                if t + c < d.steps {
                    let src = &d.actions[(t + c) * ad..(t + c + 1) * ad];
                    let dst = (r * chunk + c) * pad;
                    act[dst..dst + ad].copy_from_slice(src);
                    mask[r * chunk + c] = 1.0;
                }
            }
            task.push(d.task as i64);
            r += 1;
        }
    }
    Dataset {
        obs: Tensor::from_slice(&obs).view([rows as i64, od as i64]),
        actions: Tensor::from_slice(&act).view([rows as i64, chunk as i64, pad as i64]),
        mask: Tensor::from_slice(&mask).view([rows as i64, chunk as i64]),
        task: Tensor::from_slice(&task),
        rows,
    }
}

/// Per-dimension mean and std of the demonstrations' observations (std floored at 1e-3).
pub fn obs_statistics(demos: &DemoSet) -> (Vec<f32>, Vec<f32>) {
    let od = demos.obs_dim;
    let mut sum = vec![0f64; od];
    let mut sq = vec![0f64; od];
    let mut n = 0f64;
    for d in &demos.demos {
        for row in d.obs.chunks(od) {
            for (i, &x) in row.iter().enumerate() {
                sum[i] += x as f64;
                sq[i] += (x as f64) * (x as f64);
            }
            n += 1.0;
        }
    }
    let mean: Vec<f32> = sum.iter().map(|s| (s / n.max(1.0)) as f32).collect();
    let std: Vec<f32> = sq
        .iter()
        .zip(&mean)
        .map(|(q, &m)| {
            ((q / n.max(1.0) - (m as f64).powi(2))
                .max(0.0)
                .sqrt()
                .max(1e-3)) as f32
        })
        .collect();
    (mean, std)
}

/// AdamW over the actor's parameters, with the recipe's betas and eps.
fn optimizer(model: &PolicyModel, cfg: &BcConfig) -> Result<AdamW> {
    Ok(AdamW::new(
        model.params(ACTOR_PREFIXES),
        AdamWConfig {
            lr: cfg.lr,
            beta1: 0.9,
            beta2: 0.95,
            eps: 1e-8,
            weight_decay: cfg.weight_decay,
        },
        Precision::Fp32,
    )?)
}

pub(crate) fn epoch_bar(epochs: usize, progress: bool) -> ProgressBar {
    let bar = if progress {
        ProgressBar::new(epochs as u64)
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        ProgressStyle::with_template(
            "bc  {bar:30} {pos}/{len} epochs  loss {msg}  [{elapsed}<{eta}]",
        )
        .expect("template"),
    );
    bar
}

fn check_inputs(model: &PolicyModel, demos: &DemoSet) -> Result<()> {
    if model.precision != Precision::Fp32 {
        return Err(TrainError::Run {
            op: "bc",
            reason: "behaviour cloning runs in fp32".into(),
        });
    }
    if demos.demos.is_empty() {
        return Err(TrainError::Run {
            op: "bc",
            reason: "no successful demonstrations to learn from".into(),
        });
    }
    Ok(())
}

/// The random streams of BC's minibatches.
struct Streams {
    /// Flow times (Beta) and noise, in that order per minibatch.
    draws: rand_chacha::ChaCha8Rng,
    /// The ShortCut flow's self-consistency draws, a stream of their own so that a ReFlow run's
    /// draws are what they were before the ShortCut option existed.
    shortcut: rand_chacha::ChaCha8Rng,
}

/// The flow-matching loss of the rows `idx` of `data`: times t ~ 0.999·Beta + 0.001, noise ε,
/// and for a ShortCut flow its step-size draws.
fn minibatch_loss(
    model: &PolicyModel,
    data: &Dataset,
    instr_table: &Tensor,
    idx: &[i64],
    beta: &Beta<f64>,
    streams: &mut Streams,
) -> Result<Tensor> {
    let pc = &model.policy.cfg;
    let b = idx.len() as i64;
    let idx = Tensor::from_slice(idx);
    let obs = data.obs.index_select(0, &idx);
    let act = data.actions.index_select(0, &idx);
    let mask = data.mask.index_select(0, &idx);
    let instr = instr_table.index_select(0, &data.task.index_select(0, &idx));
    let t: Vec<f32> = (0..b)
        .map(|_| (0.999 * beta.sample(&mut streams.draws) + 0.001) as f32)
        .collect();
    let t = Tensor::from_slice(&t);
    let eps = rng::normal_tensor(&mut streams.draws, &[b, pc.chunk as i64, pc.pad_dim as i64]);
    Ok(match pc.flow {
        FlowKind::Reflow => model.policy.bc_loss(&obs, &instr, &act, &mask, &t, &eps)?,
        FlowKind::Shortcut => {
            let d = policy::shortcut::draw(&mut streams.shortcut, b, &pc.shortcut);
            model
                .policy
                .shortcut_loss(&obs, &instr, &act, &mask, &t, &eps, &d)?
        }
    })
}

/// The epochs of behaviour cloning, shared by both policy classes: each epoch shuffles the
/// `rows` (stream `bc-shuffle`), takes minibatches of `bc.batch_size`, and steps `opt` on
/// `loss(rows)`; a non-finite loss stops with the epoch named. Returns each epoch's mean loss.
pub(crate) fn epochs(
    opt: &mut AdamW,
    rows: usize,
    cfg: &BcConfig,
    seed: u64,
    progress: bool,
    mut loss: impl FnMut(&[i64]) -> Result<Tensor>,
) -> Result<Vec<f64>> {
    let mut order: Vec<i64> = (0..rows as i64).collect();
    let mut shuffle = rng::stream(seed, "bc-shuffle", 0);
    let bar = epoch_bar(cfg.epochs, progress);
    let mut losses = Vec::with_capacity(cfg.epochs);
    for epoch in 0..cfg.epochs {
        order.shuffle(&mut shuffle);
        let (mut total, mut batches) = (0.0, 0usize);
        for idx in order.chunks(cfg.batch_size) {
            opt.zero_grad();
            let loss = loss(idx)?;
            let l = loss.double_value(&[]);
            if !l.is_finite() {
                return Err(TrainError::Run {
                    op: "bc",
                    reason: format!("non-finite loss {l} at epoch {epoch}"),
                });
            }
            loss.backward();
            opt.step();
            total += l;
            batches += 1;
        }
        let mean_loss = total / batches.max(1) as f64;
        losses.push(mean_loss);
        bar.set_message(format!("{mean_loss:.4}"));
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(losses)
}

/// Trains `model` (fp32) by behaviour cloning on `demos`; `instructions` are the suite's task
/// instructions in task order.
pub fn train(
    model: &mut PolicyModel,
    demos: &DemoSet,
    instructions: &[String],
    cfg: &BcConfig,
    seed: u64,
    progress: bool,
) -> Result<BcReport> {
    check_inputs(model, demos)?;
    let start = std::time::Instant::now();
    let (mean, std) = obs_statistics(demos);
    model.policy.set_obs_normalizer(&mean, &std)?;
    let pc = model.policy.cfg.clone();
    let data = build_dataset(demos, pc.chunk, pc.pad_dim);
    let instr_table = model.policy.encode_instructions(instructions);
    let mut opt = optimizer(model, cfg)?;
    let beta = Beta::new(cfg.time_beta_alpha, cfg.time_beta_beta)
        .map_err(|e| TrainError::config("bc.time_beta_alpha", e.to_string()))?;
    let mut streams = Streams {
        draws: rng::stream(seed, "bc-noise", 0),
        shortcut: rng::stream(seed, "bc-shortcut", 0),
    };
    let losses = epochs(&mut opt, data.rows, cfg, seed, progress, |idx| {
        minibatch_loss(model, &data, &instr_table, idx, &beta, &mut streams)
    })?;
    Ok(BcReport {
        demos: demos.demos.len(),
        samples: data.rows,
        epochs: cfg.epochs,
        optimizer_steps: opt.steps(),
        loss: losses,
        seconds: start.elapsed().as_secs_f64(),
    })
}
