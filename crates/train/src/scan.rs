//! Canonical scans (paper §4 and appendix "Measurement protocol"): E episodes per task with fixed identities, SDE sampling
//! at σ_eval, per-episode outcomes.
//!
//! What makes a scan repeatable:
//! - episode `e` of task `k` starts from the state of `EpisodeId { task: k, index: e, seed:
//!   scan_seed }`, and draws its SDE noise from its own stream of (`noise_seed`, k, e);
//! - every policy forward runs in row blocks of `policy.block_rows` at one intra-op thread, and a
//!   row's numbers inside a block do not depend on the other rows.
//!
//! So which lane, worker or batch an episode runs in changes nothing: `--envs` and `--threads`
//! only change the speed. A repeat scan changes only the noise seed.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::Instant;

use envs::{EpisodeId, Suite};
use indicatif::{ProgressBar, ProgressStyle};
use measure::scan::{
    EpisodeOutcome, Instrument, Protocol, ScanKind, ScanRecord, TaskOutcome, SCAN_FORMAT,
};
use policy::optim::Precision;
use policy::{LogProbMode, Sigma};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use tch::{Kind, Tensor};

use crate::agent::{self, Acting, Agent, Cond, ObsRows};
use crate::chunk::{self, ChunkLayout};
use crate::error::{Result, TrainError};
use crate::rng;

/// Everything a scan needs besides the suite.
pub struct ScanRequest<'a> {
    /// The model file to score.
    pub model_bytes: &'a [u8],
    /// Where the model file came from (for errors).
    pub model_label: &'a str,
    /// Precision of the forward pass (the instrument's).
    pub precision: Precision,
    pub protocol: Protocol,
    /// Environment lanes in flight (rounded up to a multiple of the task count).
    pub envs: usize,
    /// Worker threads.
    pub threads: usize,
    /// Instrument name; empty = `cpu-<precision>-b<block_rows>-<policy::SAMPLER_REVISION>`.
    pub instrument: String,
    pub kind: ScanKind,
    pub run: String,
    pub arm: String,
    pub seed: u64,
    pub iteration: u64,
    pub weights_sha256: String,
    pub progress: bool,
}

/// The code version baked in at build time.
pub fn code_version() -> String {
    format!(
        "{}+{}",
        env!("CARGO_PKG_VERSION"),
        option_env!("FLOWGATE_GIT").unwrap_or("unknown")
    )
}

fn host_name() -> String {
    std::fs::read_to_string("/etc/hostname")
        .map(|s| s.trim().to_string())
        .ok()
        .filter(|s| !s.is_empty())
        .or_else(|| std::env::var("HOSTNAME").ok())
        .unwrap_or_else(|| "unknown".into())
}

fn cpu_name() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|s| s.trim().to_string())
        })
        .unwrap_or_else(|| std::env::consts::ARCH.to_string())
}

/// The instrument record of this process for a given geometry.
pub fn instrument(
    name: &str,
    precision: Precision,
    block_rows: usize,
    threads: usize,
) -> Instrument {
    let id = if name.is_empty() {
        format!(
            "cpu-{}-b{block_rows}-{}",
            precision.as_str(),
            policy::SAMPLER_REVISION
        )
    } else {
        name.to_string()
    };
    Instrument {
        id,
        host: host_name(),
        device: "cpu".into(),
        cpu: cpu_name(),
        threads,
        block_rows,
        intra_op_threads: 1,
        build: code_version(),
        precision: precision.as_str().into(),
    }
}

/// FNV-1a over the bits of an observation, as 16 hex digits.
fn digest(obs: &[f32]) -> String {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for x in obs {
        for b in x.to_bits().to_le_bytes() {
            h ^= b as u64;
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    format!("{h:016x}")
}

/// The stream of one episode's sampling noise.
fn episode_noise(noise_seed: u64, task: usize, episode: u64) -> ChaCha8Rng {
    rng::stream(noise_seed, "scan-noise", (task as u64) << 32 | episode)
}

/// The episode a lane is running: its index, noise stream, steps so far and return so far.
struct Running {
    episode: u64,
    rng: ChaCha8Rng,
    steps: usize,
    /// Sum of rewards so far, accumulated in f64 in step order (so the same per machine).
    ret: f64,
}

/// One lane: a slot of a worker's env, bound to a task, running one episode at a time.
struct Lane {
    task: usize,
    episode: Option<Running>,
}

/// Restores the intra-op thread count when dropped.
struct ThreadGuard(i32);
impl Drop for ThreadGuard {
    fn drop(&mut self) {
        tch::set_num_threads(self.0);
    }
}

/// Reads the model file once before starting workers, and checks it fits the suite; returns
/// its sampler's row block.
fn check_model(req: &ScanRequest, spec: &envs::SuiteSpec) -> Result<usize> {
    let (probe, _) = Agent::from_bytes(req.model_bytes, req.model_label, Some(req.precision))?;
    probe.check_suite(spec, req.model_label)?;
    Ok(probe.block_rows())
}

/// Every task's outcomes, in episode order; an episode never run is an error.
fn task_outcomes(
    results: Vec<Vec<Option<EpisodeOutcome>>>,
    spec: &envs::SuiteSpec,
) -> Result<Vec<TaskOutcome>> {
    let mut out = Vec::with_capacity(results.len());
    for (k, eps) in results.into_iter().enumerate() {
        let outcomes: Vec<EpisodeOutcome> = eps
            .into_iter()
            .enumerate()
            .map(|(e, o)| {
                o.ok_or_else(|| TrainError::Run {
                    op: "scan",
                    reason: format!("episode {e} of task {k} was never run"),
                })
            })
            .collect::<Result<_>>()?;
        out.push(TaskOutcome {
            task: k,
            name: spec.tasks[k].name.clone(),
            instruction: spec.tasks[k].instruction.clone(),
            successes: outcomes.iter().filter(|o| o.success).count(),
            episodes: outcomes.len(),
            outcomes,
        });
    }
    Ok(out)
}

/// Runs a scan and returns its record.
pub fn scan(suite: &dyn Suite, req: &ScanRequest) -> Result<ScanRecord> {
    let start = Instant::now();
    let spec = suite.spec().clone();
    let tasks = spec.tasks.len();
    let e_per = req.protocol.episodes_per_task as u64;
    if req.protocol.horizon != spec.horizon {
        return Err(TrainError::config(
            "scan.horizon",
            format!(
                "protocol horizon {} but the suite's is {}",
                req.protocol.horizon, spec.horizon
            ),
        ));
    }
    let block_rows = check_model(req, &spec)?;
    let per_task_lanes = req.envs.div_ceil(tasks).max(1);
    let lanes_total = per_task_lanes * tasks;
    let workers = req.threads.clamp(1, lanes_total);
    let _guard = ThreadGuard(tch::get_num_threads());
    tch::set_num_threads(1);

    let next: Vec<AtomicU64> = (0..tasks).map(|_| AtomicU64::new(0)).collect();
    let results: Mutex<Vec<Vec<Option<EpisodeOutcome>>>> =
        Mutex::new(vec![vec![None; e_per as usize]; tasks]);
    let total = e_per * tasks as u64;
    let bar = if req.progress {
        ProgressBar::new(total)
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        ProgressStyle::with_template("scan {bar:30} {pos}/{len} episodes  [{elapsed}<{eta}]")
            .expect("template"),
    );
    let first_error: Mutex<Option<TrainError>> = Mutex::new(None);

    std::thread::scope(|s| {
        for w in 0..workers {
            let lanes: Vec<usize> = (0..lanes_total)
                .filter(|l| l % workers == w)
                .map(|l| l % tasks)
                .collect();
            let (next, results, bar, first_error, spec) =
                (&next, &results, &bar, &first_error, &spec);
            s.spawn(move || {
                let r = run_worker(suite, req, spec, &lanes, next, results, bar);
                if let Err(e) = r {
                    first_error.lock().expect("lock").get_or_insert(e);
                }
            });
        }
    });
    bar.finish_and_clear();
    if let Some(e) = first_error.into_inner().expect("lock") {
        return Err(e);
    }
    let out_tasks = task_outcomes(results.into_inner().expect("lock"), &spec)?;
    Ok(ScanRecord {
        format: SCAN_FORMAT.into(),
        kind: req.kind,
        run: req.run.clone(),
        arm: req.arm.clone(),
        seed: req.seed,
        iteration: req.iteration,
        suite: spec.name.clone(),
        protocol: req.protocol.clone(),
        instrument: instrument(&req.instrument, req.precision, block_rows, req.threads),
        weights_sha256: req.weights_sha256.clone(),
        seconds: start.elapsed().as_secs_f64(),
        tasks: out_tasks,
    })
}

/// Samples one chunk for each lane of `active` at σ_eval, each lane's noise (and stochastic
/// step) drawn from its episode's own stream; returns the flat `[B, C, D]` actions.
fn sample_lanes(
    p: &Agent,
    task_cond: &Cond,
    env: &dyn envs::VecEnv,
    lanes: &mut [Lane],
    active: &[usize],
    sigma_eval: f64,
) -> Result<Vec<f32>> {
    let c = p.geometry();
    let (k, ch, pd) = (c.denoise_steps, c.chunk, c.pad_dim);
    let per_noise = (k + 1) * ch * pd;
    let n = active.len();
    let mut noise = Vec::with_capacity(n * per_noise);
    let mut steps = Vec::with_capacity(n);
    let mut tasks_idx = Vec::with_capacity(n);
    let (state, images) = agent::observe(env, active, p.needs_images())?;
    for &l in active {
        let rng = &mut lanes[l].episode.as_mut().expect("active").rng;
        noise.extend(rng::normals(rng, per_noise));
        if c.logprob == LogProbMode::Single {
            steps.push(rng.random_range(0..k as i64));
        }
        tasks_idx.push(lanes[l].task as i64);
    }
    let noise_t = Tensor::from_slice(&noise).view([n as i64, (k + 1) as i64, ch as i64, pd as i64]);
    let rows = ObsRows {
        state,
        images,
        cond: task_cond.select(&Tensor::from_slice(&tasks_idx)),
    };
    let obs = agent::observation(&rows, &env.spec().cameras);
    let sigma = Sigma::PerRow(Tensor::full(
        [n as i64],
        sigma_eval,
        (Kind::Float, tch::Device::Cpu),
    ));
    let step_t = (!steps.is_empty()).then(|| Tensor::from_slice(&steps));
    let sample = tch::no_grad(|| p.chunk().sample(&obs, &sigma, &noise_t, step_t.as_ref()))?;
    p.actions(&sample)
}

/// Gives `lane` (env slot `slot`) the next unclaimed episode of its task and resets the slot to
/// it, or leaves the lane idle when the task's episodes are all claimed.
fn claim(
    lane: &mut Lane,
    env: &mut dyn envs::VecEnv,
    slot: usize,
    next: &[AtomicU64],
    req: &ScanRequest,
) -> Result<()> {
    let e = next[lane.task].fetch_add(1, Ordering::SeqCst);
    if e < req.protocol.episodes_per_task as u64 {
        env.reset(
            slot,
            EpisodeId {
                task: lane.task,
                index: e,
                seed: req.protocol.scan_seed,
            },
        )?;
        lane.episode = Some(Running {
            episode: e,
            rng: episode_noise(req.protocol.noise_seed, lane.task, e),
            steps: 0,
            ret: 0.0,
        });
    } else {
        lane.episode = None;
    }
    Ok(())
}

fn run_worker(
    suite: &dyn Suite,
    req: &ScanRequest,
    spec: &envs::SuiteSpec,
    lane_tasks: &[usize],
    next: &[AtomicU64],
    results: &Mutex<Vec<Vec<Option<EpisodeOutcome>>>>,
    bar: &ProgressBar,
) -> Result<()> {
    let (model, _) = Agent::from_bytes(req.model_bytes, req.model_label, Some(req.precision))?;
    let layout = ChunkLayout::of_geometry(&model.geometry(), spec.act_dim);
    let task_cond = model.conditioning(spec)?;
    let mut env = suite.make(lane_tasks)?;
    let mut lanes: Vec<Lane> = lane_tasks
        .iter()
        .map(|&t| Lane {
            task: t,
            episode: None,
        })
        .collect();
    for (slot, lane) in lanes.iter_mut().enumerate() {
        claim(lane, env.as_mut(), slot, next, req)?;
    }
    let mut obs = vec![0f32; spec.obs_dim];
    loop {
        let active: Vec<usize> = (0..lanes.len())
            .filter(|&l| lanes[l].episode.is_some())
            .collect();
        if active.is_empty() {
            break;
        }
        let action = sample_lanes(
            &model,
            &task_cond,
            env.as_ref(),
            &mut lanes,
            &active,
            req.protocol.sigma_eval,
        )?;
        let ran = chunk::execute(env.as_mut(), &active, &action, layout, |_, _| {})?;
        for (j, &l) in active.iter().enumerate() {
            let lane = &mut lanes[l];
            let run = lane.episode.as_mut().expect("active");
            run.steps += ran.rewards[j].len();
            run.ret = ran.rewards[j].iter().fold(run.ret, |sum, &r| sum + r);
            let Some(o) = ran.ended[j] else { continue };
            env.observe(l, &mut obs)?;
            let outcome = EpisodeOutcome {
                episode: run.episode,
                success: o.success(),
                steps: run.steps,
                episode_return: Some(run.ret),
                failed: o.failed,
                final_obs_digest: digest(&obs),
            };
            results.lock().expect("lock")[lane.task][run.episode as usize] = Some(outcome);
            bar.inc(1);
            claim(lane, env.as_mut(), l, next, req)?;
        }
    }
    Ok(())
}
