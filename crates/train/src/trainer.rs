//! `flowgate train`: PPO fine-tuning from a pretrained checkpoint, with logs, scans,
//! checkpoints and exact resume (SPEC §3, §8).
//!
//! Iteration numbering: the weights after outer iterations 0..i−1 are "iteration i"; iteration 0
//! is the pretrained policy (the tare), and with `scan_every = 20` the canonical scans are at
//! 20, 40, …, and at the last iteration. A checkpoint is written at every scan iteration (and
//! every `checkpoint_every`), holding the model, both optimizers, the arm's state, the rollout
//! stream and each slot's current episode, so that a resumed run continues bit for bit.
//!
//! A checkpoint's manifest is the last thing written for it: the scan of its weights and the log
//! line of the iteration that produced them (for checkpoint 0: the tare) are on disk before it.
//! A resume starts from the newest checkpoint that verifies and has its scan and every log line
//! before it; with none, from the pretrained policy. So a run killed at any moment and resumed
//! ends bit-identical to one done in one go.

use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use explore::{Arm, UpdateView};
use indicatif::{ProgressBar, ProgressStyle};
use measure::scan::{ScanKind, ScanRecord};
use policy::optim::{AdamW, AdamWConfig};
use policy::weights;
use serde_json::{json, Value};
use tch::{Kind, Tensor};

use crate::config::Config;
use crate::error::{Result, TrainError};
use crate::model::{PolicyModel, ACTOR_PREFIXES, CRITIC_PREFIXES};
use crate::ppo::{self, Batch};
use crate::pretrain::{protocol, resolved_policy};
use crate::rollout::{BufferData, Collector, EpisodeStats, SlotTrack};
use crate::rundir;
use crate::scan::{self, code_version, ScanRequest};
use crate::suites::build_suite;
use crate::{rng, TrainError as E};

/// A checkpoint read back for resume: the model file's extra tensors (the arm's networks), the
/// training state's tensors, and the state file's name for errors.
type Saved = (HashMap<String, Tensor>, HashMap<String, Tensor>, String);

/// Builds the arm a configuration names.
pub fn make_arm(cfg: &Config, feature_dim: usize) -> Result<Box<dyn Arm>> {
    let arm = make_plain_arm(cfg, feature_dim)?;
    if cfg.arm.learned_warmup == 0 || cfg.arm.kind == "R" {
        return Ok(arm);
    }
    Ok(Box::new(
        explore::WarmUp::new(arm, cfg.arm.learned_warmup)
            .map_err(|e| TrainError::config("arm.learned_warmup", e.to_string()))?,
    ))
}

fn make_plain_arm(cfg: &Config, feature_dim: usize) -> Result<Box<dyn Arm>> {
    Ok(match cfg.arm.kind.as_str() {
        "F" => Box::new(explore::Fixed::new(cfg.arm.fixed_sigma)),
        "R" => Box::new(explore::Learned),
        "K" => Box::new(
            explore::Controller::new(
                &cfg.arm.controller,
                feature_dim,
                &cfg.policy.value_hidden,
                cfg.seed,
            )
            .map_err(|e| TrainError::config("arm.controller", e.to_string()))?,
        ),
        other => {
            return Err(TrainError::config(
                "arm.kind",
                format!("unknown arm {other:?}"),
            ))
        }
    })
}

/// A model file and where it came from.
pub struct Pretrained {
    pub bytes: Vec<u8>,
    pub label: String,
    pub sha256: String,
    /// The directory the tare scan can be copied from (a pretrain output), if any.
    pub run_dir: Option<PathBuf>,
}

/// Opens a pretrained model: a pretrain output directory, a checkpoint directory, or an
/// exported model file, verified against its digests.
pub fn open_pretrained(path: &Path) -> Result<Pretrained> {
    let (target, run_dir) = if path.join("ckpt").is_dir() {
        (ckpt::checkpoint_dir(path, 0), Some(path.to_path_buf()))
    } else {
        (path.to_path_buf(), None)
    };
    let m = ckpt::open_model(&target)?;
    let bytes = std::fs::read(&m.model_file).map_err(E::io(&m.model_file))?;
    Ok(Pretrained {
        bytes,
        label: m.model_file.display().to_string(),
        sha256: m.source_sha256,
        run_dir,
    })
}

/// Slot binding: `slots_per_task` consecutive slots per task, in task order.
pub fn slot_tasks(tasks: usize, per_task: usize) -> Vec<usize> {
    (0..tasks)
        .flat_map(|t| std::iter::repeat_n(t, per_task))
        .collect()
}

/// Seed of the training episodes' identities, kept apart from scan seeds.
fn training_episode_seed(seed: u64) -> u64 {
    use rand::RngCore;
    rng::stream(seed, "train-episodes", 0).next_u64()
}

struct State {
    model: PolicyModel,
    actor: AdamW,
    critic: AdamW,
    arm: Box<dyn Arm>,
    collector: Collector,
    /// Iterations completed (= the iteration number of the current weights).
    iteration: u64,
}

fn optimizers(model: &PolicyModel, cfg: &Config) -> Result<(AdamW, AdamW)> {
    let p = &cfg.ppo;
    let mk = |lr| AdamWConfig {
        lr,
        beta1: p.beta1,
        beta2: p.beta2,
        eps: p.adam_eps,
        weight_decay: p.weight_decay,
    };
    Ok((
        AdamW::new(model.params(ACTOR_PREFIXES), mk(p.actor_lr), cfg.precision)?,
        AdamW::new(
            model.params(CRITIC_PREFIXES),
            mk(p.critic_lr),
            cfg.precision,
        )?,
    ))
}

fn i64s(v: &[i64]) -> Tensor {
    Tensor::from_slice(v)
}

fn rng_tensors(prefix: &str, r: &rand_chacha::ChaCha8Rng) -> Vec<(String, Tensor)> {
    let (seed, stream, pos) = rng::state_of(r);
    vec![
        (format!("{prefix}.seed"), Tensor::from_slice(&seed)),
        (
            format!("{prefix}.pos"),
            i64s(&[
                stream as i64,
                (pos as u64) as i64,
                ((pos >> 64) as u64) as i64,
            ]),
        ),
    ]
}

fn get<'a>(m: &'a HashMap<String, Tensor>, name: &str, file: &str) -> Result<&'a Tensor> {
    m.get(name).ok_or_else(|| TrainError::File {
        path: file.into(),
        reason: format!("tensor {name} is missing"),
    })
}

impl State {
    fn train_state_tensors(&self) -> Vec<(String, Tensor)> {
        let mut v = self.actor.state_tensors("actor");
        v.extend(self.critic.state_tensors("critic"));
        v.extend(
            self.arm
                .state_tensors()
                .into_iter()
                .map(|(n, t)| (format!("arm.{n}"), t)),
        );
        v.extend(rng_tensors("rng.rollout", &self.collector.rng));
        v.push(("run.iteration".into(), i64s(&[self.iteration as i64])));
        v.push((
            "env.next_episode".into(),
            i64s(
                &self
                    .collector
                    .next_episode
                    .iter()
                    .map(|&x| x as i64)
                    .collect::<Vec<_>>(),
            ),
        ));
        let ad = self.collector.env.spec().act_dim as i64;
        for (i, tr) in self.collector.tracks.iter().enumerate() {
            let e = tr.episode;
            v.push((
                format!("env.slot{i:03}.episode"),
                i64s(&[e.task as i64, e.index as i64, e.seed as i64]),
            ));
            let n = tr.actions.len() as i64 / ad;
            v.push((
                format!("env.slot{i:03}.actions"),
                Tensor::from_slice(&tr.actions).view([n, ad]),
            ));
        }
        v
    }

    /// The checkpoint's model and training-state files, serialized.
    fn serialize(&self) -> Result<(Vec<u8>, Vec<u8>)> {
        let model = self.model.to_bytes(&self.arm.model_tensors())?;
        let mut meta = BTreeMap::new();
        meta.insert(
            "flowgate.format".to_string(),
            "flowgate.train_state/1".to_string(),
        );
        let state = weights::serialize(&self.train_state_tensors(), &meta)?;
        Ok((model, state))
    }

    /// Writes the checkpoint of the current iteration from its serialized files, the manifest
    /// last: it is complete only then. A complete one already there (a resume that went back past
    /// it) is kept if it holds the same bits, and refused otherwise.
    fn write(&self, run: &Path, model: &[u8], state: &[u8]) -> Result<()> {
        let dir = ckpt::checkpoint_dir(run, self.iteration);
        if dir.join(ckpt::MANIFEST_FILE).exists() {
            let m = ckpt::read_manifest(&dir)?;
            for (name, bytes) in [(ckpt::MODEL_FILE, model), (ckpt::TRAIN_STATE_FILE, state)] {
                if m.files.get(name).map(|d| d.sha256.as_str())
                    != Some(&ckpt::checkpoint::sha256_hex(bytes))
                {
                    return Err(TrainError::Run {
                        op: "checkpoint",
                        reason: format!(
                            "{} already holds a complete checkpoint whose {name} differs from the \
                             one this run rebuilt: the run is not deterministic",
                            dir.display()
                        ),
                    });
                }
            }
            return Ok(());
        }
        ckpt::write_checkpoint(
            &dir,
            &[(ckpt::MODEL_FILE, model), (ckpt::TRAIN_STATE_FILE, state)],
            &ckpt::CheckpointMeta {
                iteration: self.iteration,
                precision: self.model.precision.as_str().into(),
                code_version: code_version(),
                extra: json!({ "arm": self.arm.kind(), "slots": self.collector.slot_tasks.len() }),
            },
        )?;
        Ok(())
    }

    fn save(&self, run: &Path) -> Result<()> {
        let (model, state) = self.serialize()?;
        self.write(run, &model, &state)
    }
}

/// Appends one line to `log.jsonl` (a single write, then fsync).
fn append_log(run: &Path, line: &Value) -> Result<()> {
    let path = run.join("log.jsonl");
    let mut text = serde_json::to_string(line).expect("log line serializes");
    text.push('\n');
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .map_err(E::io(&path))?;
    f.write_all(text.as_bytes()).map_err(E::io(&path))?;
    f.sync_data().map_err(E::io(&path))?;
    Ok(())
}

/// Keeps the log lines of iterations before `iteration` (and drops a torn last line).
fn truncate_log(run: &Path, iteration: u64) -> Result<()> {
    let path = run.join("log.jsonl");
    let Ok(text) = std::fs::read_to_string(&path) else {
        return Ok(());
    };
    let mut kept = String::new();
    for line in text.lines() {
        let Ok(v) = serde_json::from_str::<Value>(line) else {
            continue;
        };
        if v.get("iteration")
            .and_then(Value::as_u64)
            .is_some_and(|i| i < iteration)
        {
            kept.push_str(line);
            kept.push('\n');
        }
    }
    ckpt::atomic_write(&path, kept.as_bytes())?;
    Ok(())
}

/// The iterations `log.jsonl` holds a (well-formed) line for.
fn logged_iterations(run: &Path) -> std::collections::BTreeSet<u64> {
    std::fs::read_to_string(run.join("log.jsonl"))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .filter_map(|v| v.get("iteration").and_then(Value::as_u64))
        .collect()
}

/// Whether the weights of iteration `it` get a scan: the tare (0), every `run.scan_every`, and
/// the last iteration.
fn scan_due(cfg: &Config, it: u64) -> bool {
    it.is_multiple_of(cfg.run.scan_every) || it == cfg.run.iterations
}

/// The newest checkpoint a resume can start from: it verifies, its scan (if its iteration has
/// one) is on disk, and so is the log line of every iteration before it. Newer ones that fail
/// are named and passed over; `None` when no checkpoint qualifies (a run killed before
/// checkpoint 0 was complete).
fn usable_checkpoint(run: &Path, cfg: &Config) -> Result<Option<(u64, PathBuf)>> {
    if !run.join("ckpt").is_dir() {
        return Ok(None);
    }
    let logged = logged_iterations(run);
    for (it, dir) in ckpt::list_checkpoints(run)?.into_iter().rev() {
        let why = if let Err(e) = ckpt::verify(&dir) {
            format!("incomplete: {e}")
        } else if scan_due(cfg, it)
            && !rundir::read_scan(&rundir::scan_path(run, it)).is_ok_and(|s| s.iteration == it)
        {
            format!(
                "its scan {} is missing",
                rundir::scan_path(run, it).display()
            )
        } else if let Some(i) = (0..it).find(|i| !logged.contains(i)) {
            format!("log.jsonl has no line for iteration {i}")
        } else {
            return Ok(Some((it, dir)));
        };
        eprintln!("resume: skipping checkpoint {}: {why}", dir.display());
    }
    Ok(None)
}

/// σ statistics of one iteration from the σ applied at each sample's stochastic denoising
/// steps: `values` holds `per_row` values per sample, samples in (buffer, step, slot) order over
/// `slots` slots. Returns the mean over all applied values, the mean per slot, and the histogram
/// (values rounded to 0.01 → samples, each sample's `per_row` values counting 1/`per_row` each,
/// so a sample whose σ is constant over its steps — arms F and K — counts 1 in its bin).
fn sigma_summary(
    values: &[f32],
    per_row: usize,
    slots: usize,
) -> (f64, Vec<f64>, BTreeMap<String, Value>) {
    let per_row = per_row.max(1);
    let rows = values.len() / per_row;
    let mut per_slot = vec![0f64; slots];
    let mut sum = 0f64;
    let mut pairs: BTreeMap<String, usize> = BTreeMap::new();
    for (r, row) in values.chunks(per_row).enumerate() {
        // The row's mean, exactly its value when σ is constant over its steps.
        let v0 = row[0] as f64;
        let m = v0 + row.iter().map(|&v| v as f64 - v0).sum::<f64>() / per_row as f64;
        per_slot[r % slots] += m;
        sum += m;
        for &v in row {
            *pairs.entry(format!("{v:.2}")).or_insert(0) += 1;
        }
    }
    let steps = (rows / slots.max(1)).max(1) as f64;
    per_slot.iter_mut().for_each(|x| *x /= steps);
    let hist = pairs
        .into_iter()
        .map(|(k, c)| {
            let v = if c % per_row == 0 {
                json!(c / per_row)
            } else {
                json!(c as f64 / per_row as f64)
            };
            (k, v)
        })
        .collect();
    (sum / rows.max(1) as f64, per_slot, hist)
}

pub struct Trainer {
    cfg: Config,
    run: PathBuf,
    suite: Box<dyn envs::Suite>,
    state: State,
    instr_table: Tensor,
    progress: bool,
}

/// What a finished (or stopped) run reports.
pub struct TrainOutcome {
    pub iterations: u64,
    pub seconds: f64,
    pub last_scan: Option<ScanRecord>,
}

impl Trainer {
    /// Starts a new run in `run` (which must not hold one yet).
    pub fn start(cfg: Config, pretrained: &Path, run: &Path, progress: bool) -> Result<Trainer> {
        if run.join("config.json").exists() {
            return Err(TrainError::File {
                path: run.into(),
                reason: "already holds a run; use --resume to continue it or choose another --out"
                    .into(),
            });
        }
        let pre = open_pretrained(pretrained)?;
        let suite = build_suite(&cfg.suite)?;
        let spec = suite.spec().clone();
        crate::limits::check_memory(&cfg, &spec, crate::limits::Use::Train)?;
        let (cfg, model) = starting_model(cfg, &pre, &spec)?;
        let trainer = Self::assemble(cfg.clone(), run, suite, model, None, progress)?;
        std::fs::create_dir_all(run).map_err(E::io(run))?;
        rundir::write_json(
            &run.join("config.json"),
            &json!({
                "kind": "train",
                "code_version": code_version(),
                "config": cfg.to_json(),
                "pretrained": { "path": pretrained.display().to_string(), "sha256": pre.sha256 },
                "suite": { "name": spec.name, "tasks": spec.tasks },
                "slot_tasks": trainer.state.collector.slot_tasks,
                "samples_per_iteration": cfg.samples_per_iteration(spec.tasks.len()),
                "noise_head_params": trainer.state.model.policy.noise_head_params(),
                "logprob": cfg.policy.logprob,
            }),
        )?;
        trainer.begin(&pre)?;
        Ok(trainer)
    }

    /// Iteration 0: the tare, then checkpoint 0 (complete only once the tare is on disk).
    fn begin(&self, pre: &Pretrained) -> Result<()> {
        self.write_tare(pre)?;
        self.state.save(&self.run)
    }

    /// Continues the run in `run` from its latest complete checkpoint.
    pub fn resume(run: &Path, progress: bool) -> Result<Trainer> {
        let stored: Value = rundir::read_json(&run.join("config.json"))?;
        let cfg: Config = serde_json::from_value(
            stored.get("config").cloned().unwrap_or(Value::Null),
        )
        .map_err(|e| TrainError::File {
            path: run.join("config.json"),
            reason: format!("config: {e}"),
        })?;
        cfg.validate()?;
        let Some((_, dir)) = usable_checkpoint(run, &cfg)? else {
            return Self::start_over(stored, cfg, run, progress);
        };
        let c = ckpt::read_checkpoint(&dir)?;
        let label = dir.join(ckpt::MODEL_FILE).display().to_string();
        let (model, extra) = PolicyModel::from_bytes(c.model()?, &label, Some(cfg.precision))?;
        let state_label = dir.join(ckpt::TRAIN_STATE_FILE).display().to_string();
        let (state, _) = weights::deserialize(c.file(ckpt::TRAIN_STATE_FILE)?, &state_label)?;
        let suite = build_suite(&cfg.suite)?;
        let extra: HashMap<String, Tensor> = extra.into_iter().collect();
        let state: HashMap<String, Tensor> = state.into_iter().collect();
        let t = Self::assemble(
            cfg,
            run,
            suite,
            model,
            Some((extra, state, state_label)),
            progress,
        )?;
        truncate_log(run, t.state.iteration)?;
        Ok(t)
    }

    /// Resume of a run killed before checkpoint 0 was complete: from the pretrained policy its
    /// `config.json` names (and whose digest it recorded), as `start` began it.
    fn start_over(stored: Value, cfg: Config, run: &Path, progress: bool) -> Result<Trainer> {
        let file = run.join("config.json");
        let field = |k: &str| {
            stored["pretrained"][k]
                .as_str()
                .map(str::to_string)
                .ok_or_else(|| TrainError::File {
                    path: file.clone(),
                    reason: format!("pretrained.{k} is missing"),
                })
        };
        let (path, sha) = (PathBuf::from(field("path")?), field("sha256")?);
        eprintln!(
            "resume: {} has no checkpoint to resume from; starting over from {}",
            run.display(),
            path.display()
        );
        let pre = open_pretrained(&path)?;
        if pre.sha256 != sha {
            return Err(TrainError::File {
                path: path.clone(),
                reason: format!(
                    "has sha256 {} but the run started from {sha}; cannot start the run over",
                    pre.sha256
                ),
            });
        }
        let suite = build_suite(&cfg.suite)?;
        let spec = suite.spec().clone();
        let (cfg, model) = starting_model(cfg, &pre, &spec)?;
        let t = Self::assemble(cfg, run, suite, model, None, progress)?;
        truncate_log(run, 0)?;
        t.begin(&pre)?;
        Ok(t)
    }

    fn assemble(
        cfg: Config,
        run: &Path,
        suite: Box<dyn envs::Suite>,
        model: PolicyModel,
        saved: Option<Saved>,
        progress: bool,
    ) -> Result<Trainer> {
        tch::set_num_threads(cfg.threads as i32);
        let spec = suite.spec().clone();
        let (mut actor, mut critic) = optimizers(&model, &cfg)?;
        let mut arm = make_arm(&cfg, model.policy.net.feature_dim())?;
        let slots = slot_tasks(spec.tasks.len(), cfg.rollout.slots_per_task);
        let ep_seed = training_episode_seed(cfg.seed);
        let (collector, iteration) = match saved {
            None => (
                Collector::new(
                    suite.as_ref(),
                    slots,
                    ep_seed,
                    rng::stream(cfg.seed, "rollout", 0),
                )?,
                0,
            ),
            Some((model_extra, st, file)) => {
                actor.load_state(&st, "actor", &file)?;
                critic.load_state(&st, "critic", &file)?;
                let arm_state: HashMap<String, Tensor> = st
                    .iter()
                    .filter_map(|(k, v)| {
                        k.strip_prefix("arm.")
                            .map(|n| (n.to_string(), v.shallow_clone()))
                    })
                    .collect();
                arm.load(&model_extra, &arm_state)
                    .map_err(|e| TrainError::File {
                        path: file.clone().into(),
                        reason: e.to_string(),
                    })?;
                let seed: Vec<u8> = Vec::<u8>::try_from(get(&st, "rng.rollout.seed", &file)?)
                    .map_err(|e| TrainError::File {
                        path: file.clone().into(),
                        reason: e.to_string(),
                    })?;
                let pos =
                    Vec::<i64>::try_from(get(&st, "rng.rollout.pos", &file)?).map_err(|e| {
                        TrainError::File {
                            path: file.clone().into(),
                            reason: e.to_string(),
                        }
                    })?;
                let seed: [u8; 32] = seed.try_into().map_err(|_| TrainError::File {
                    path: file.clone().into(),
                    reason: "rng.rollout.seed must hold 32 bytes".into(),
                })?;
                let word_pos = (pos[1] as u64 as u128) | ((pos[2] as u64 as u128) << 64);
                let r = rng::restore(seed, pos[0] as u64, word_pos);
                let next: Vec<u64> = Vec::<i64>::try_from(get(&st, "env.next_episode", &file)?)
                    .map_err(|e| TrainError::File {
                        path: file.clone().into(),
                        reason: e.to_string(),
                    })?
                    .into_iter()
                    .map(|x| x as u64)
                    .collect();
                let mut tracks = Vec::with_capacity(slots.len());
                for i in 0..slots.len() {
                    let e =
                        Vec::<i64>::try_from(get(&st, &format!("env.slot{i:03}.episode"), &file)?)
                            .map_err(|e| TrainError::File {
                                path: file.clone().into(),
                                reason: e.to_string(),
                            })?;
                    let acts = Vec::<f32>::try_from(
                        get(&st, &format!("env.slot{i:03}.actions"), &file)?.flatten(0, -1),
                    )
                    .map_err(|e| TrainError::File {
                        path: file.clone().into(),
                        reason: e.to_string(),
                    })?;
                    tracks.push(SlotTrack {
                        episode: envs::EpisodeId {
                            task: e[0] as usize,
                            index: e[1] as u64,
                            seed: e[2] as u64,
                        },
                        actions: acts,
                    });
                }
                let it = get(&st, "run.iteration", &file)?.int64_value(&[0]) as u64;
                (
                    Collector::restore(suite.as_ref(), slots, tracks, next, ep_seed, r)?,
                    it,
                )
            }
        };
        let instructions: Vec<String> = spec.tasks.iter().map(|t| t.instruction.clone()).collect();
        let instr_table = model.policy.encode_instructions(&instructions);
        Ok(Trainer {
            cfg,
            run: run.to_path_buf(),
            suite,
            state: State {
                model,
                actor,
                critic,
                arm,
                collector,
                iteration,
            },
            instr_table,
            progress,
        })
    }

    /// Iteration 0's scan: the pretrained directory's tare if it was taken on this protocol and
    /// instrument, else a fresh scan of the starting weights.
    fn write_tare(&self, pre: &Pretrained) -> Result<()> {
        let path = rundir::scan_path(&self.run, 0);
        let spec = self.suite.spec().clone();
        let want = protocol(&self.cfg, &spec, self.cfg.scan.noise_seed);
        let inst = scan::instrument(
            &self.cfg.scan.instrument,
            self.cfg.precision,
            self.cfg.policy.block_rows,
            self.cfg.scan.threads,
        );
        if let Some(dir) = &pre.run_dir {
            let p = rundir::scan_path(dir, 0);
            if p.exists() {
                let mut s = rundir::read_scan(&p)?;
                if s.protocol == want
                    && s.instrument.id == inst.id
                    && s.weights_sha256 == pre.sha256
                {
                    s.run = self.run_name();
                    s.arm = self.cfg.arm.kind.clone();
                    s.seed = self.cfg.seed;
                    s.kind = ScanKind::Tare;
                    return rundir::write_scan(&path, &s);
                }
            }
        }
        let bytes = self.state.model.to_bytes(&[])?;
        let rec = self.scan_weights(
            &bytes,
            0,
            ScanKind::Tare,
            self.cfg.scan.noise_seed,
            &pre.sha256,
        )?;
        rundir::write_scan(&path, &rec)
    }

    fn run_name(&self) -> String {
        self.run
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default()
    }

    fn scan_weights(
        &self,
        bytes: &[u8],
        iteration: u64,
        kind: ScanKind,
        noise_seed: u64,
        sha: &str,
    ) -> Result<ScanRecord> {
        let spec = self.suite.spec().clone();
        let label = format!("{} (iteration {iteration})", self.run.display());
        let r = scan::scan(
            self.suite.as_ref(),
            &ScanRequest {
                model_bytes: bytes,
                model_label: &label,
                precision: self.cfg.precision,
                protocol: protocol(&self.cfg, &spec, noise_seed),
                envs: self.cfg.scan.envs,
                threads: self.cfg.scan.threads,
                instrument: self.cfg.scan.instrument.clone(),
                kind,
                run: self.run_name(),
                arm: self.cfg.arm.kind.clone(),
                seed: self.cfg.seed,
                iteration,
                weights_sha256: sha.to_string(),
                progress: false,
            },
        );
        tch::set_num_threads(self.cfg.threads as i32);
        r
    }

    /// Runs outer iterations until `run.iterations`; returns what it did.
    pub fn run(&mut self) -> Result<TrainOutcome> {
        self.run_until(self.cfg.run.iterations)
    }

    /// Iterations completed so far.
    pub fn iteration(&self) -> u64 {
        self.state.iteration
    }

    /// Runs outer iterations until `stop` (at most `run.iterations`).
    pub fn run_until(&mut self, stop: u64) -> Result<TrainOutcome> {
        let start = Instant::now();
        let total = stop.min(self.cfg.run.iterations);
        let bar = if self.progress {
            ProgressBar::new(self.cfg.run.iterations)
        } else {
            ProgressBar::hidden()
        };
        bar.set_style(
            ProgressStyle::with_template(
                "train {bar:30} {pos}/{len} iterations  {msg}  [{elapsed}<{eta}]",
            )
            .expect("template"),
        );
        bar.set_position(self.state.iteration);
        let mut last_scan = None;
        while self.state.iteration < total {
            let (line, scan) = self.outer_iteration()?;
            let msg = format!(
                "optimizer_steps_this_outer={} (expected {}) samples_per_step={}",
                line["optimizer_steps"], line["expected_optimizer_steps"], line["samples_per_step"]
            );
            if self.progress {
                bar.println(&msg);
            } else {
                println!("{msg}");
            }
            bar.set_message(format!(
                "σ̄ {:.3} train success {:.2}",
                line["sigma_mean"].as_f64().unwrap_or(f64::NAN),
                line["train_success_rate"].as_f64().unwrap_or(f64::NAN)
            ));
            bar.inc(1);
            if let Some(s) = scan {
                let (k, n) = s
                    .tasks
                    .iter()
                    .fold((0, 0), |(k, n), t| (k + t.successes, n + t.episodes));
                let m = format!(
                    "scan at iteration {}: {k}/{n} = {:.3}",
                    s.iteration,
                    k as f64 / n.max(1) as f64
                );
                if self.progress {
                    bar.println(&m);
                } else {
                    println!("{m}");
                }
                last_scan = Some(s);
            }
        }
        bar.finish_and_clear();
        Ok(TrainOutcome {
            iterations: self.state.iteration,
            seconds: start.elapsed().as_secs_f64(),
            last_scan,
        })
    }

    /// One outer iteration: collect, GAE, arm update, PPO, log, and a scan/checkpoint when due.
    fn outer_iteration(&mut self) -> Result<(Value, Option<ScanRecord>)> {
        let it = self.state.iteration;
        let cfg = self.cfg.clone();
        let t0 = Instant::now();
        let mut stats = EpisodeStats::default();
        let mut buffers: Vec<BufferData> = Vec::with_capacity(cfg.rollout.accumulation);
        for _ in 0..cfg.rollout.accumulation {
            let s = &mut self.state;
            buffers.push(s.collector.collect(
                &s.model,
                &self.instr_table,
                s.arm.as_mut(),
                it,
                cfg.rollout.steps,
                cfg.ppo.gamma,
                cfg.ppo.truncation_compensation,
                &mut stats,
            )?);
        }
        let rollout_s = t0.elapsed().as_secs_f64();
        let t1 = Instant::now();
        let batch = self.flatten(&buffers)?;
        let features = Tensor::cat(
            &buffers
                .iter()
                .map(|b| Tensor::cat(&b.features, 0))
                .collect::<Vec<_>>(),
            0,
        );
        self.state
            .arm
            .update(UpdateView {
                iteration: it,
                features: &features,
                returns: &batch.returns,
            })
            .map_err(|e| TrainError::Run {
                op: "arm update",
                reason: e.to_string(),
            })?;
        let arm_s = t1.elapsed().as_secs_f64();
        let t2 = Instant::now();
        let s = &mut self.state;
        let up = ppo::update(&s.model, &mut s.actor, &mut s.critic, &batch, &cfg.ppo)?;
        let update_s = t2.elapsed().as_secs_f64();
        let samples = batch.len() as usize;
        if up.nonfinite.is_none()
            && (up.optimizer_steps != up.expected_optimizer_steps
                || up.samples_per_step.iter().any(|&n| n != samples))
        {
            return Err(TrainError::Run {
                op: "ppo",
                reason: format!("optimizer_steps_this_outer={} (expected {}) samples_per_step={:?} (expected {samples} each)", up.optimizer_steps, up.expected_optimizer_steps, up.samples_per_step),
            });
        }
        // Logging: σ per slot from the σ applied at each stochastic denoising step, and per
        // task only after the fact from the slot binding.
        let per_row = buffers[0].sigma_steps[0].size()[1] as usize;
        let applied: Vec<f32> = buffers
            .iter()
            .flat_map(|b| {
                b.sigma_steps
                    .iter()
                    .flat_map(|t| Vec::<f32>::try_from(t.contiguous().view([-1])).expect("f32"))
            })
            .collect();
        let n = self.state.collector.slot_tasks.len();
        let tasks = self.suite.spec().tasks.len();
        let (sigma_mean, per_slot, sigma_hist) = sigma_summary(&applied, per_row, n);
        self.state
            .arm
            .applied_sigma(it, sigma_mean)
            .map_err(|e| TrainError::Run {
                op: "arm warm-up",
                reason: e.to_string(),
            })?;
        let mut per_task = vec![0f64; tasks];
        let mut per_task_n = vec![0f64; tasks];
        for (slot, &t) in self.state.collector.slot_tasks.iter().enumerate() {
            per_task[t] += per_slot[slot];
            per_task_n[t] += 1.0;
        }
        per_task
            .iter_mut()
            .zip(&per_task_n)
            .for_each(|(x, n)| *x /= n.max(1.0));
        let (ret_var, resid_var) = tch::no_grad(|| {
            let r = &batch.returns;
            (
                r.var(true).double_value(&[]),
                (r - &batch.old_value).var(true).double_value(&[]),
            )
        });
        // The arm's diagnostics belong to this iteration: take them before the checkpoint.
        let arm_log = self.state.arm.take_log();
        self.state.iteration += 1;
        let weights_iter = self.state.iteration;
        let mut scan_s = 0.0;
        let mut ckpt_s = 0.0;
        let mut scan_rec = None;
        let scan_due = scan_due(&cfg, weights_iter);
        let ckpt_due = scan_due
            || (cfg.run.checkpoint_every > 0
                && weights_iter.is_multiple_of(cfg.run.checkpoint_every))
            || cfg.run.extra_checkpoints.contains(&weights_iter);
        // What belongs to checkpoint `weights_iter` — the scan of its weights and this
        // iteration's log line — reaches the disk before the checkpoint's manifest, the last file
        // written: killed at any moment, the run leaves checkpoints that each come with their scan
        // and every log line before them, and a resume goes back to the newest such one.
        let files = if ckpt_due {
            let tc = Instant::now();
            let f = self.state.serialize()?;
            ckpt_s = tc.elapsed().as_secs_f64();
            Some(f)
        } else {
            None
        };
        if scan_due {
            let ts = Instant::now();
            let (model, _) = files.as_ref().expect("a scan iteration has a checkpoint");
            let rec = self.scan_weights(
                model,
                weights_iter,
                ScanKind::Canonical,
                cfg.scan.noise_seed,
                &ckpt::checkpoint::sha256_hex(model),
            )?;
            rundir::write_scan(&rundir::scan_path(&self.run, weights_iter), &rec)?;
            scan_s = ts.elapsed().as_secs_f64();
            scan_rec = Some(rec);
        }
        let mut line = json!({
            "iteration": it,
            "samples": samples,
            "optimizer_steps": up.optimizer_steps,
            "expected_optimizer_steps": up.expected_optimizer_steps,
            "samples_per_step": up.samples_per_step.first().copied().unwrap_or(0),
            "policy_loss": up.policy_loss,
            "value_loss": up.value_loss,
            "approx_kl": up.approx_kl_per_epoch.last().copied().unwrap_or(0.0),
            "approx_kl_per_epoch": up.approx_kl_per_epoch,
            "clip_frac": up.clip_frac_per_epoch.last().copied().unwrap_or(0.0),
            "clip_frac_per_epoch": up.clip_frac_per_epoch,
            "ratio_first": up.ratio_first_mean,
            "ratio_first_max_dev": up.ratio_first_max_dev,
            "rollout_logprob_max_dev": up.rollout_logprob_max_dev,
            "explained_variance": if ret_var > 0.0 { 1.0 - resid_var / ret_var } else { f64::NAN },
            "actor_grad_norm": up.actor_grad_norm,
            "critic_grad_norm": up.critic_grad_norm,
            "nonfinite": up.nonfinite,
            "sigma_mean": sigma_mean,
            "sigma_per_slot": per_slot,
            "sigma_per_task": per_task,
            "sigma_hist": sigma_hist,
            "episodes_finished": stats.finished,
            "episodes_truncated": stats.truncated,
            "episodes_failed": stats.failed,
            "episodes_env_terminal": stats.env_terminal,
            "train_success_rate": if stats.finished > 0 { stats.successes as f64 / stats.finished as f64 } else { f64::NAN },
            "episodes_per_task": stats.per_task_finished,
            "successes_per_task": stats.per_task_successes,
            "mean_reward": buffers.iter().flat_map(|b| b.rewards.iter().flatten()).map(|&r| r as f64).sum::<f64>() / samples as f64,
            "arm": Value::Object(arm_log),
            "seconds": { "rollout": rollout_s, "arm_update": arm_s, "update": update_s, "checkpoint": ckpt_s, "scan": scan_s },
        });
        if let Some(o) = line.as_object_mut() {
            if let Some(Value::Number(n)) = o.get("explained_variance") {
                if n.as_f64().is_none() {
                    o.insert("explained_variance".into(), Value::Null);
                }
            }
        }
        append_log(&self.run, &line)?;
        if let Some((model, state)) = files {
            self.state.write(&self.run, &model, &state)?;
        }
        Ok((line, scan_rec))
    }

    /// Flattens the buffers (buffer-major, then step, then slot) into the update batch, with
    /// GAE advantages and returns.
    fn flatten(&self, buffers: &[BufferData]) -> Result<Batch> {
        let cfg = &self.cfg.ppo;
        let mut adv_all = Vec::new();
        let mut ret_all = Vec::new();
        for b in buffers {
            let values: Vec<Vec<f32>> = b
                .value
                .iter()
                .map(|v| Vec::<f32>::try_from(v).expect("f32"))
                .collect();
            let (adv, ret) = ppo::gae(
                &b.rewards,
                &values,
                &b.dones,
                &b.last_values,
                cfg.gamma,
                cfg.gae_lambda,
            );
            adv_all.extend(adv.into_iter().flatten());
            ret_all.extend(ret.into_iter().flatten());
        }
        let cat = |f: &dyn Fn(&BufferData) -> &Vec<Tensor>| {
            Tensor::cat(
                &buffers
                    .iter()
                    .map(|b| Tensor::cat(f(b), 0))
                    .collect::<Vec<_>>(),
                0,
            )
        };
        let steps = buffers[0].obs.len() as i64;
        let instr = Tensor::cat(
            &buffers
                .iter()
                .map(|b| b.slot_instr.repeat([steps, 1]))
                .collect::<Vec<_>>(),
            0,
        );
        let single = self.state.model.policy.cfg.logprob == policy::LogProbMode::Single;
        Ok(Batch {
            obs: cat(&|b| &b.obs),
            instr,
            chain: cat(&|b| &b.chain),
            sigma_rows: cat(&|b| &b.sigma_level).to_kind(Kind::Float),
            learned_sigma: self.cfg.arm.learned_at(self.state.iteration),
            stoch_step: single.then(|| cat(&|b| &b.stoch_step)),
            old_logprob: cat(&|b| &b.logprob),
            old_value: cat(&|b| &b.value),
            advantages: Tensor::from_slice(&adv_all),
            returns: Tensor::from_slice(&ret_all),
        })
    }
}

/// The pretrained model under the run's sampler settings (`logprob`, `block_rows`; the rest must
/// match the checkpoint), and the configuration with the checkpoint's policy section.
fn starting_model(
    mut cfg: Config,
    pre: &Pretrained,
    spec: &envs::SuiteSpec,
) -> Result<(Config, PolicyModel)> {
    let (mut model, _) = PolicyModel::from_bytes(&pre.bytes, &pre.label, Some(cfg.precision))?;
    model.policy.cfg.logprob = cfg.policy.logprob;
    model.policy.cfg.block_rows = cfg.policy.block_rows;
    check_architecture(&cfg, &model.policy.cfg, spec)?;
    cfg.policy = model.policy.cfg.clone();
    Ok((cfg, model))
}

/// The run's policy section must describe the checkpoint's architecture; only the sampler's
/// `logprob` and `block_rows` may be chosen per run.
fn check_architecture(
    cfg: &Config,
    model: &policy::PolicyConfig,
    spec: &envs::SuiteSpec,
) -> Result<()> {
    let want = resolved_policy(cfg, spec)?;
    let a = serde_json::to_value(&want).expect("serializes");
    let b = serde_json::to_value(model).expect("serializes");
    for (k, v) in a.as_object().expect("object") {
        if b.get(k) != Some(v) {
            return Err(TrainError::config(
                format!("policy.{k}"),
                format!(
                    "the run says {v} but the pretrained checkpoint has {}",
                    b.get(k).cloned().unwrap_or(Value::Null)
                ),
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sigma_summary_counts_constant_rows_once_and_spreads_varying_rows() {
        // Two slots, two steps, three stochastic denoising steps per sample. Rows 0–2 hold a
        // constant σ (arms F/K); row 3 varies over its steps (arm R).
        let values = [
            0.25, 0.25, 0.25, // step 0, slot 0
            0.5, 0.5, 0.5, // step 0, slot 1
            0.25, 0.25, 0.25, // step 1, slot 0
            0.1, 0.5, 0.9, // step 1, slot 1
        ];
        let (mean, per_slot, hist) = sigma_summary(&values, 3, 2);
        assert_eq!(per_slot[0], 0.25);
        assert!((per_slot[1] - 0.5).abs() < 1e-7, "{per_slot:?}");
        assert!((mean - 0.375).abs() < 1e-7, "{mean}");
        assert_eq!(hist["0.25"], json!(2));
        assert_eq!(hist["0.50"], json!(1.0 + 1.0 / 3.0));
        assert_eq!(hist["0.10"], json!(1.0 / 3.0));
        assert_eq!(hist["0.90"], json!(1.0 / 3.0));
        assert_eq!(hist.len(), 4);
    }

    #[test]
    fn sigma_summary_of_constant_rows_equals_the_per_row_levels() {
        // σ constant per row: the numbers are those of the rows' σ, whatever the step count.
        let rows = [0.3f32, 0.7, 0.3, 0.3, 0.1, 0.7];
        let per_row: Vec<f32> = rows.iter().flat_map(|&r| [r; 10]).collect();
        let (m1, s1, h1) = sigma_summary(&rows, 1, 2);
        let (m10, s10, h10) = sigma_summary(&per_row, 10, 2);
        assert_eq!(m1, m10);
        assert_eq!(s1, s10);
        assert_eq!(h1, h10);
        assert_eq!(h1["0.30"], json!(3));
        let old_mean = rows.iter().map(|&x| x as f64).sum::<f64>() / rows.len() as f64;
        assert_eq!(m1, old_mean);
    }
}
