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
use rand_distr::{Beta, Distribution};
use tch::Tensor;

use super::{Origin, VlaModel};
use crate::agent::camera_tensors;
use crate::bc::{build_dataset, epochs, obs_statistics, BcReport};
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

/// Trains `model` (fp32) by behaviour cloning on `demos` of the suite `spec`, through the same
/// epoch loop as the MLP (`crate::bc::epochs`), drawing times and noise in the same order.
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
    let mut draws = rng::stream(seed, "bc-noise", 0);
    let shape = [m.chunk_size as i64, m.max_action_dim as i64];
    let losses = epochs(&mut opt, data.rows, cfg, seed, progress, |idx| {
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
        let act = actions.index_select(0, &idx);
        let mask = data.mask.index_select(0, &idx);
        model
            .policy
            .bc_loss(&obs, &act, &mask, &t, &eps)
            .map_err(|e| fail(e.to_string()))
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
