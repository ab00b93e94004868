//! Timings of the policy's hot paths — the PPO update, the batch-16 sampler, one iteration's
//! policy compute and one real training iteration — for `flowgate bench` (docs/benchmarks.md),
//! with the FLOPs they do and the measured matmul peak, and the files the PyTorch reference
//! (`benches/torch_reference.py`) reads to time the same computations on the same inputs.
//!
//! Everything here is deterministic given the configuration's seed; only the clock is not.

use std::path::Path;
use std::time::Instant;

use policy::optim::{AdamW, Precision};
use policy::{PolicyConfig, Sigma};
use serde_json::{json, Value};
use tch::{Kind, Tensor};

use crate::agent::{Cond, ObsRows};
use crate::config::{Config, PpoConfig};
use crate::error::{Result, TrainError};
use crate::model::PolicyModel;
use crate::ppo::{self, Batch, UpdateStats};
use crate::pretrain::resolved_policy;
use crate::rng;
use crate::rollout::sample_rows;
use crate::suites::build_suite;

/// The PyTorch reference, carried by the binary so that `flowgate bench` works from anywhere.
pub const TORCH_REFERENCE: &str = include_str!("../benches/torch_reference.py");

/// σ of the benchmark's chains and sampler calls (arm F's default).
const SIGMA: f32 = 0.25;

/// The benchmark's configuration at a named size: `paper` is the run defaults (the paper's
/// geometry), `tiny` a few-second version for CI that exercises every path.
pub fn config(size: &str) -> Result<Config> {
    let sets: &[&str] = match size {
        "paper" => &[],
        "tiny" => &[
            "rollout.slots_per_task=1",
            "rollout.steps=4",
            "ppo.micro_batch=12",
            "ppo.epochs=2",
            "policy.hidden=32",
            "policy.depth=2",
            "policy.prefix_dim=16",
            "policy.value_hidden=[16, 8]",
            "scan.episodes_per_task=1",
            "scan.envs=8",
        ],
        other => {
            return Err(TrainError::config(
                "--size",
                format!("unknown size {other:?} (paper or tiny)"),
            ))
        }
    };
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    Config::resolve(None, &sets)
}

/// A fresh fp32 policy at the configuration's geometry and the inputs every timing uses.
pub struct Setup {
    pub cfg: Config,
    pub policy: PolicyConfig,
    /// The model file of the starting weights (each timing rebuilds its model from it).
    pub model_bytes: Vec<u8>,
    /// One iteration's buffer: `slots × steps × accumulation` samples whose chains the sampler
    /// drew at σ 0.25 from random observations, with random advantages.
    pub batch: Batch,
    /// One sampler call: `slots` rows of observation, instruction, σ and noise.
    pub sample: [Tensor; 4],
    /// Sampler calls per iteration: `accumulation × (steps + 1)` (the bootstrap included).
    pub iteration_sample_calls: usize,
}

/// Builds the [`Setup`] of `cfg` (seeded by `cfg.seed`).
pub fn setup(cfg: &Config) -> Result<Setup> {
    let suite = build_suite(&cfg.suite)?;
    let spec = suite.spec().clone();
    let pc = resolved_policy(cfg, &spec)?;
    let model = PolicyModel::new(&pc, Precision::Fp32, cfg.seed)?;
    let slots = spec.tasks.len() * cfg.rollout.slots_per_task;
    let words: Vec<String> = (0..slots)
        .map(|s| {
            spec.tasks[s / cfg.rollout.slots_per_task]
                .instruction
                .clone()
        })
        .collect();
    let instr = model.policy.encode_instructions(&words);
    let mut r = rng::stream(cfg.seed, "bench", 0);
    let plan = Sigma::constant(SIGMA, slots);
    let calls = cfg.rollout.steps * cfg.rollout.accumulation;
    let (mut obs, mut chain, mut lp, mut value, mut sig) = (vec![], vec![], vec![], vec![], vec![]);
    for _ in 0..calls {
        let o = rng::normal_tensor(&mut r, &[slots as i64, pc.obs_dim as i64]);
        let (s, _) = sample_rows(
            &model,
            &ObsRows::state_instr(&o, &instr),
            &[],
            &plan,
            &mut r,
        )?;
        obs.push(o);
        chain.push(s.chain);
        lp.push(s.logprob);
        value.push(s.value);
        sig.push(plan.clone());
    }
    let n = (calls * slots) as i64;
    let adv = rng::normal_tensor(&mut r, &[n]);
    let value = Tensor::cat(&value, 0);
    let batch = Batch {
        obs: Tensor::cat(&obs, 0),
        images: None,
        cond: Cond::instr(&instr.repeat([calls as i64, 1])),
        cameras: Vec::new(),
        chain: Tensor::cat(&chain, 0),
        sigma: Sigma::cat(&sig)?,
        stoch_step: None,
        old_logprob: Tensor::cat(&lp, 0),
        returns: &value + &adv,
        old_value: value,
        advantages: adv,
    };
    let k = pc.denoise_steps as i64 + 1;
    let sample = [
        rng::normal_tensor(&mut r, &[slots as i64, pc.obs_dim as i64]),
        instr,
        Tensor::full(
            [slots as i64],
            SIGMA as f64,
            (Kind::Float, tch::Device::Cpu),
        ),
        rng::normal_tensor(
            &mut r,
            &[slots as i64, k, pc.chunk as i64, pc.pad_dim as i64],
        ),
    ];
    Ok(Setup {
        cfg: cfg.clone(),
        policy: pc,
        model_bytes: model.to_bytes(&[])?,
        batch,
        sample,
        iteration_sample_calls: cfg.rollout.accumulation * (cfg.rollout.steps + 1),
    })
}

/// A model in `precision` with the run's two optimizers, from the setup's starting weights.
fn trainable(s: &Setup, precision: Precision) -> Result<(PolicyModel, AdamW, AdamW)> {
    let (model, _) = PolicyModel::from_bytes(&s.model_bytes, "bench model", Some(precision))?;
    let (actor, critic) = model.optimizers(&s.cfg.ppo, precision)?;
    Ok((model, actor, critic))
}

fn seconds(f: &mut dyn FnMut() -> Result<()>) -> Result<f64> {
    let t = Instant::now();
    f()?;
    Ok(t.elapsed().as_secs_f64())
}

/// `reps` timed PPO updates (after one untimed) in `precision`, each over the whole buffer, and
/// the statistics of the first (on the starting weights).
pub fn time_update(
    s: &Setup,
    precision: Precision,
    reps: usize,
) -> Result<(Vec<f64>, UpdateStats)> {
    let (model, mut actor, mut critic) = trainable(s, precision)?;
    let first = ppo::update(&model, &mut actor, &mut critic, &s.batch, &s.cfg.ppo)?;
    let mut out = Vec::with_capacity(reps);
    for _ in 0..reps {
        out.push(seconds(&mut || {
            ppo::update(&model, &mut actor, &mut critic, &s.batch, &s.cfg.ppo).map(|_| ())
        })?);
    }
    Ok((out, first))
}

fn sample_once(model: &PolicyModel, s: &Setup) -> Result<policy::Sample> {
    let [obs, instr, sigma, noise] = &s.sample;
    Ok(model.policy.sample(
        obs,
        instr,
        &Sigma::PerRow(sigma.shallow_clone()),
        noise,
        None,
    )?)
}

/// Seconds per sampler call (batch = the rollout's slots), `reps` rounds of `calls` calls.
pub fn time_sample(s: &Setup, precision: Precision, calls: usize, reps: usize) -> Result<Vec<f64>> {
    let (model, _) = PolicyModel::from_bytes(&s.model_bytes, "bench model", Some(precision))?;
    sample_once(&model, s)?;
    let mut out = Vec::with_capacity(reps);
    for _ in 0..reps {
        let t = seconds(&mut || (0..calls).try_for_each(|_| sample_once(&model, s).map(|_| ())))?;
        out.push(t / calls as f64);
    }
    Ok(out)
}

/// One iteration's policy compute, `reps` times: the rollout's sampler calls, then the update.
pub fn time_iteration_compute(s: &Setup, reps: usize) -> Result<Vec<f64>> {
    let (model, mut actor, mut critic) = trainable(s, Precision::Fp32)?;
    let mut out = Vec::with_capacity(reps);
    for _ in 0..reps {
        out.push(seconds(&mut || {
            for _ in 0..s.iteration_sample_calls {
                sample_once(&model, s)?;
            }
            ppo::update(&model, &mut actor, &mut critic, &s.batch, &s.cfg.ppo).map(|_| ())
        })?);
    }
    Ok(out)
}

/// Sets libtorch's intra-op thread count.
pub fn set_threads(n: usize) {
    tch::set_num_threads(n as i32);
}

/// GFLOP/s of an `n`×`n` by `n`×`n` matmul in the parameters' kind of `precision` (best of
/// `reps`).
pub fn matmul_gflops(precision: Precision, n: i64, reps: usize) -> f64 {
    let kind = precision.param_kind();
    let a = Tensor::randn([n, n], (Kind::Float, tch::Device::Cpu)).to_kind(kind);
    let b = Tensor::randn([n, n], (Kind::Float, tch::Device::Cpu)).to_kind(kind);
    let _ = a.matmul(&b);
    let best = (0..reps)
        .map(|_| {
            let t = Instant::now();
            let _ = a.matmul(&b);
            t.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min);
    2.0 * (n * n * n) as f64 / best / 1e9
}

/// Multiply-accumulates per sample of each part of the policy (forward; `Fwd`) and of its
/// backward (`Bwd`: a weight gradient for every weight, an input gradient where the input needs
/// one), as the sampler and the update compute them.
struct Macs {
    fwd: f64,
    bwd: f64,
}

fn macs(pc: &PolicyConfig, learned: bool) -> Macs {
    let f = |x: usize| x as f64;
    let (h, p, k) = (f(pc.hidden), f(pc.prefix_dim), f(pc.denoise_steps));
    let cd = f(pc.chunk * pc.pad_dim);
    let enc0 = f(pc.obs_dim + pc.instr_dim) * p;
    let enc1 = p * p;
    let cond = p * h; // the prefix's columns of the first trunk layer, once per sample
    let x_cols = cd * h; // the state's columns, once per step
    let trunk = f(pc.depth - 1) * h * h;
    let head = h * cd;
    let mut widths = vec![pc.hidden];
    widths.extend(&pc.value_hidden);
    widths.push(1);
    let value: Vec<f64> = widths.windows(2).map(|w| f(w[0]) * f(w[1])).collect();
    let v_all: f64 = value.iter().sum();
    let v_in: f64 = value[1..].iter().sum(); // its input (the features) is detached
    let n = &pc.noise;
    let noise = [
        f(n.step_embed + pc.prefix_dim) * f(n.hidden),
        f(n.hidden) * f(n.hidden),
        f(n.hidden),
    ];
    let noise_all = if learned {
        k * noise.iter().sum::<f64>()
    } else {
        0.0
    };
    let fwd = enc0 + enc1 + cond + k * (x_cols + trunk + head) + v_all + noise_all;
    // Input gradients: not of the data (observation, chain), nor of the detached features.
    let bwd = (enc0 + enc1 + enc1)
        + 2.0 * cond
        + k * (x_cols + 2.0 * trunk + 2.0 * head)
        + v_all
        + v_in
        + 2.0 * noise_all;
    Macs { fwd, bwd }
}

/// Multiply-accumulates of the time embedding's columns of the first trunk layer, once per
/// forward (the K grid times are shared by all rows).
fn time_macs(pc: &PolicyConfig) -> f64 {
    (pc.denoise_steps * 2 * pc.time_freqs * pc.hidden) as f64
}

/// FLOPs (2 per multiply-accumulate) of one PPO update over `samples` rows in `epochs` epochs of
/// `micro_batch`-row passes.
pub fn update_flops(pc: &PolicyConfig, ppo: &PpoConfig, samples: usize, learned: bool) -> f64 {
    let m = macs(pc, learned);
    let passes = samples.div_ceil(ppo.micro_batch.max(1)) as f64;
    // The time part's weight gradient has the forward's size; its input needs none.
    let per_pass = 2.0 * time_macs(pc);
    2.0 * ppo.epochs as f64 * ((samples as f64) * (m.fwd + m.bwd) + passes * per_pass)
}

/// FLOPs of one sampler call over `rows` rows.
pub fn sample_flops(pc: &PolicyConfig, rows: usize, learned: bool) -> f64 {
    2.0 * (rows as f64 * macs(pc, learned).fwd + time_macs(pc))
}

/// Flowgate's side of the parity check, fp32 on the starting weights: the replay of the first
/// micro-batch (log-density, value) and one sampler call (chain, log-density).
pub struct ParityValues {
    pub logprob: Vec<f64>,
    pub value: Vec<f64>,
    pub chain: Vec<f64>,
    pub sample_logprob: Vec<f64>,
}

fn f64s(t: &Tensor) -> Vec<f64> {
    Vec::<f64>::try_from(t.to_kind(Kind::Double).flatten(0, -1)).expect("f64 values")
}

/// The instruction embeddings of the benchmark's (MLP) batch.
fn batch_instr(b: &Batch) -> &Tensor {
    b.cond
        .instr
        .as_ref()
        .expect("the benchmark's batch is the MLP's")
}

pub fn parity_values(s: &Setup) -> Result<ParityValues> {
    let (model, _) = PolicyModel::from_bytes(&s.model_bytes, "bench model", Some(Precision::Fp32))?;
    let b = &s.batch;
    let n = (s.cfg.ppo.micro_batch as i64).min(b.len());
    let sl = |t: &Tensor| t.narrow(0, 0, n);
    let sig = b.sigma.narrow(0, n);
    let ev = tch::no_grad(|| {
        model
            .policy
            .evaluate(&sl(&b.obs), &sl(batch_instr(b)), &sl(&b.chain), &sig, None)
    })?;
    let smp = sample_once(&model, s)?;
    Ok(ParityValues {
        logprob: f64s(&ev.logprob),
        value: f64s(&ev.value),
        chain: f64s(&smp.chain),
        sample_logprob: f64s(&smp.logprob),
    })
}

/// Writes what the PyTorch reference reads into `dir`: the model file, the batch and the
/// sampler call's inputs (`batch.safetensors`), and `bench.json`.
pub fn export(
    s: &Setup,
    dir: &Path,
    threads: usize,
    reps: usize,
    precisions: &[Precision],
    compiled: &[&str],
    sample_calls: usize,
) -> Result<()> {
    let model = dir.join("model.safetensors");
    std::fs::write(&model, &s.model_bytes).map_err(TrainError::io(&model))?;
    let b = &s.batch;
    let [obs, instr, sigma, noise] = &s.sample;
    // The benchmark's chains are sampled at arm F's σ (see `setup`), never the learned head's.
    let Sigma::PerRow(sigma_rows) = &b.sigma else {
        return Err(TrainError::Run {
            op: "bench export",
            reason: "the reference reads σ per row; the batch's σ is learned".into(),
        });
    };
    let named: Vec<(String, Tensor)> = [
        ("obs", &b.obs),
        ("instr", batch_instr(b)),
        ("chain", &b.chain),
        ("sigma_rows", sigma_rows),
        ("old_logprob", &b.old_logprob),
        ("old_value", &b.old_value),
        ("advantages", &b.advantages),
        ("returns", &b.returns),
        ("sample.obs", obs),
        ("sample.instr", instr),
        ("sample.sigma_rows", sigma),
        ("sample.noise", noise),
    ]
    .into_iter()
    .map(|(n, t)| (n.to_string(), t.to_kind(Kind::Float).contiguous()))
    .collect();
    let batch = dir.join("batch.safetensors");
    let bytes = policy::weights::serialize(&named, &Default::default())?;
    std::fs::write(&batch, bytes).map_err(TrainError::io(&batch))?;
    let cfg = json!({
        "threads": threads,
        "reps": reps,
        "precisions": precisions.iter().map(|p| p.as_str()).collect::<Vec<_>>(),
        "compiled_phases": compiled,
        "sample_calls": sample_calls,
        "iteration_sample_calls": s.iteration_sample_calls,
        "learned_sigma": b.sigma.is_learned(),
        "policy": s.policy,
        "ppo": ppo_json(&s.cfg.ppo),
    });
    crate::rundir::write_json(&dir.join("bench.json"), &cfg)
}

fn ppo_json(p: &PpoConfig) -> Value {
    serde_json::to_value(p).expect("config serializes")
}

/// What a real training run's iterations took ([`time_training`]).
#[derive(Debug, Clone, serde::Serialize)]
pub struct TrainingTimes {
    /// Per iteration: rollout + arm update + update (seconds), and the update alone.
    pub iteration: Vec<f64>,
    pub rollout: Vec<f64>,
    pub update: Vec<f64>,
    /// The canonical scan of the starting weights (the run's tare), seconds.
    pub scan: f64,
}

/// Runs `iterations` real training iterations of `cfg` (the built-in suite, its arm) from the
/// setup's starting weights in a run directory under `dir`, and reads their times back from the
/// log.
pub fn time_training(
    s: &Setup,
    threads: usize,
    dir: &Path,
    iterations: u64,
) -> Result<TrainingTimes> {
    let pre = dir.join("pretrained");
    ckpt::write_checkpoint(
        &ckpt::checkpoint_dir(&pre, 0),
        &[(ckpt::MODEL_FILE, &s.model_bytes)],
        &ckpt::CheckpointMeta {
            iteration: 0,
            precision: Precision::Fp32.as_str().into(),
            code_version: crate::scan::code_version(),
            extra: json!({ "kind": "bench" }),
        },
    )?;
    let mut cfg = s.cfg.clone();
    cfg.threads = threads;
    cfg.run.iterations = iterations;
    cfg.run.scan_every = iterations;
    let run = dir.join("run");
    let mut t = crate::trainer::Trainer::start(cfg, &pre, &run, false)?;
    t.run()?;
    let tare = crate::rundir::read_scan(&crate::rundir::scan_path(&run, 0))?;
    let log = measure::log::read_log(&run.join(measure::log::LOG_FILE))?;
    let mut out = TrainingTimes {
        iteration: vec![],
        rollout: vec![],
        update: vec![],
        scan: tare.seconds,
    };
    for l in log.lines.values() {
        let sec = &l.record.seconds;
        out.rollout.push(sec.rollout);
        out.update.push(sec.update);
        out.iteration
            .push(sec.rollout + sec.arm_update + sec.update);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flop_counts_equal_pytorchs_flop_counter_at_the_paper_geometry() {
        // torch.utils.flop_counter.FlopCounterMode on benches/torch_reference.py (the same
        // computation: one-pass replay, hoisted first-layer columns), paper geometry:
        // 2336 samples, 4 epochs, 512-row micro-batches; one sampler call of 16 rows.
        let cfg = config("paper").unwrap();
        let mut pc = cfg.policy.clone();
        pc.obs_dim = 32;
        pc.act_dim = 3;
        assert_eq!(update_flops(&pc, &cfg.ppo, 2336, false), 92_787_539_968.0);
        assert_eq!(sample_flops(&pc, 16, false), 55_480_320.0);
    }
}
