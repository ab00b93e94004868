//! Behaviour cloning of SmolVLA on demonstrations with camera frames: the MLP's recipe
//! (`crate::bc`: the same shuffle and draw streams, t ~ Beta(α, β) scaled into [0.001, 1],
//! x_t = t·ε + (1−t)·a, chunks of the expert's next C actions with padded steps masked) through
//! `VlaPolicy::bc_loss`, over the trainable surface (expert, flow head, LoRA). A model made from
//! a preset takes the demonstrations' state statistics as its normaliser (LeRobot's MEAN_STD);
//! one loaded from a LeRobot directory keeps the directory's, and its labels are normalised
//! with the directory's action statistics.

use envs::SuiteSpec;
use policy::optim::{AdamW, AdamWConfig, Precision};
use policy::Observation;
use rand::seq::SliceRandom;
use rand_distr::{Beta, Distribution};
use tch::Tensor;

use super::{Origin, VlaModel};
use crate::agent::camera_tensors;
use crate::bc::{build_dataset, epoch_bar, obs_statistics, BcReport};
use crate::config::BcConfig;
use crate::demos::DemoSet;
use crate::error::{Result, TrainError};
use crate::rng;

fn fail(reason: String) -> TrainError {
    TrainError::Run { op: "bc", reason }
}

/// The demonstrations' frames `[R, image_bytes]` in the dataset's row order.
fn frames(demos: &DemoSet, spec: &SuiteSpec) -> Result<Tensor> {
    let ib = spec.image_bytes();
    let mut px = Vec::with_capacity(demos.samples() * ib);
    for d in &demos.demos {
        if d.images.len() != d.steps * ib {
            return Err(fail(format!(
                "demonstration {} of task {} has {} frame bytes, SmolVLA needs {} × {ib} \
                 (a dataset file holds no camera frames: clone the scripted experts)",
                d.episode,
                d.task,
                d.images.len(),
                d.steps
            )));
        }
        px.extend_from_slice(&d.images);
    }
    Ok(Tensor::from_slice(&px).view([demos.samples() as i64, ib as i64]))
}

/// Trains `model` (fp32) by behaviour cloning on `demos` of the suite `spec`. One function,
/// as `crate::bc::train` is, so that the two loops read side by side draw for draw.
pub fn train(
    model: &mut VlaModel,
    demos: &DemoSet,
    spec: &SuiteSpec,
    cfg: &BcConfig,
    seed: u64,
    progress: bool,
) -> Result<BcReport> {
    if model.precision != Precision::Fp32 {
        return Err(fail("behaviour cloning runs in fp32".into()));
    }
    if demos.demos.is_empty() {
        return Err(fail("no successful demonstrations to learn from".into()));
    }
    let start = std::time::Instant::now();
    let px = frames(demos, spec)?;
    if matches!(model.origin, Origin::Preset { .. }) {
        let (mean, std) = obs_statistics(demos);
        model.policy.normalizer = Some(super::state_normalizer(&mean, &std));
    }
    let m = model.policy.model.cfg.clone();
    let data = build_dataset(demos, m.chunk_size, m.max_action_dim);
    let actions = model.normalize_actions(&data.actions)?;
    let instructions: Vec<String> = spec.tasks.iter().map(|t| t.instruction.clone()).collect();
    let (ids, id_mask) = model.tokens(&instructions)?;
    let mut opt = AdamW::new(
        model.params(false),
        AdamWConfig {
            lr: cfg.lr,
            beta1: 0.9,
            beta2: 0.95,
            eps: 1e-8,
            weight_decay: cfg.weight_decay,
        },
        Precision::Fp32,
    )?;
    let beta = Beta::new(cfg.time_beta_alpha, cfg.time_beta_beta)
        .map_err(|e| TrainError::config("bc.time_beta_alpha", e.to_string()))?;
    let mut order: Vec<i64> = (0..data.rows as i64).collect();
    let mut shuffle = rng::stream(seed, "bc-shuffle", 0);
    let mut draws = rng::stream(seed, "bc-noise", 0);
    let bar = epoch_bar(cfg.epochs, progress);
    let mut losses = Vec::with_capacity(cfg.epochs);
    let shape = [m.chunk_size as i64, m.max_action_dim as i64];
    for epoch in 0..cfg.epochs {
        order.shuffle(&mut shuffle);
        let (mut total, mut batches) = (0.0, 0usize);
        for idx in order.chunks(cfg.batch_size) {
            let b = idx.len() as i64;
            let idx = Tensor::from_slice(idx);
            let task = data.task.index_select(0, &idx);
            let obs = Observation {
                state: data.obs.index_select(0, &idx),
                instr: None,
                images: camera_tensors(&px.index_select(0, &idx), &spec.cameras),
                image_masks: Vec::new(),
                tokens: Some((ids.index_select(0, &task), id_mask.index_select(0, &task))),
            };
            let t: Vec<f32> = (0..b)
                .map(|_| (0.999 * beta.sample(&mut draws) + 0.001) as f32)
                .collect();
            let t = Tensor::from_slice(&t);
            let eps = rng::normal_tensor(&mut draws, &[b, shape[0], shape[1]]);
            opt.zero_grad();
            let act = actions.index_select(0, &idx);
            let mask = data.mask.index_select(0, &idx);
            let loss = model
                .policy
                .bc_loss(&obs, &act, &mask, &t, &eps)
                .map_err(|e| fail(e.to_string()))?;
            let l = loss.double_value(&[]);
            if !l.is_finite() {
                return Err(fail(format!("non-finite loss {l} at epoch {epoch}")));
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
    Ok(BcReport {
        demos: demos.demos.len(),
        samples: data.rows,
        epochs: cfg.epochs,
        optimizer_steps: opt.steps(),
        loss: losses,
        seconds: start.elapsed().as_secs_f64(),
    })
}
