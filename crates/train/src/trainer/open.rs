//! Opening a run: a new one from pretrained weights, or a resume from its newest usable
//! checkpoint (or from the start, when the run died before checkpoint 0 was complete).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use policy::weights;
use tch::Tensor;

use super::record;
use super::state::{Saved, TrainState};
use super::Trainer;
use crate::agent::Agent;
use crate::config::Config;
use crate::error::{Result, TrainError};
use crate::lock::{DirLock, RUN_LOCK_FILE};
use crate::pretrain::resolved_policy;
use crate::rundir::{self, PretrainedRef, RunInfo, RunKind};
use crate::scan::code_version;
use crate::stop::StopSignal;
use crate::suites::build_suite;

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
    let bytes = std::fs::read(&m.model_file).map_err(TrainError::io(&m.model_file))?;
    Ok(Pretrained {
        bytes,
        label: m.model_file.display().to_string(),
        sha256: m.source_sha256,
        run_dir,
    })
}

/// The pretrained model under the run's sampler settings (`logprob`, `block_rows`; the rest must
/// match the checkpoint), and the configuration with the checkpoint's policy section.
fn starting_model(
    mut cfg: Config,
    pre: &Pretrained,
    spec: &envs::SuiteSpec,
) -> Result<(Config, Agent)> {
    let (mut model, _) = Agent::from_bytes(&pre.bytes, &pre.label, Some(cfg.precision))?;
    if model.kind() != cfg.policy.kind {
        return Err(TrainError::config(
            "policy.kind",
            format!(
                "the run says {:?} but the pretrained checkpoint {} is a {:?} policy",
                cfg.policy.kind.as_str(),
                pre.label,
                model.kind().as_str()
            ),
        ));
    }
    model.set_sampler(cfg.policy.logprob, cfg.policy.block_rows);
    match &model {
        Agent::Mlp(m) => {
            check_architecture(&cfg, &m.policy.cfg, spec)?;
            cfg.policy.mlp = m.policy.cfg.clone();
        }
        Agent::Vla(m) => {
            m.check_suite(spec).map_err(|r| TrainError::File {
                path: pre.label.clone().into(),
                reason: r,
            })?;
            crate::vla::check_run_settings(&cfg, &m.policy.cfg)?;
        }
    }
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
                    b.get(k).cloned().unwrap_or(serde_json::Value::Null)
                ),
            ));
        }
    }
    Ok(())
}

/// The newest checkpoint a resume can start from: it verifies, its scan (if its iteration has
/// one) is on disk, and so is the log line of every iteration before it. Newer ones that fail
/// are named and passed over; `None` when no checkpoint qualifies (a run killed before
/// checkpoint 0 was complete).
fn usable_checkpoint(run: &Path, cfg: &Config) -> Result<Option<(u64, PathBuf)>> {
    if !run.join("ckpt").is_dir() {
        return Ok(None);
    }
    let logged = record::logged(run);
    for (it, dir) in ckpt::list_checkpoints(run)?.into_iter().rev() {
        let scan = rundir::scan_path(run, it);
        let why = if let Err(e) = ckpt::verify(&dir) {
            format!("incomplete: {e}")
        } else if super::scan_due(cfg, it)
            && !rundir::read_scan(&scan).is_ok_and(|s| s.iteration == it)
        {
            format!("its scan {} is missing", scan.display())
        } else if let Some(i) = (0..it).find(|i| !logged.contains(i)) {
            format!("log.jsonl has no line for iteration {i}")
        } else {
            return Ok(Some((it, dir)));
        };
        eprintln!("resume: skipping checkpoint {}: {why}", dir.display());
    }
    Ok(None)
}

impl Trainer {
    /// Starts a new run in `run`, which must be new or empty (see [`rundir::check_fresh`]). The
    /// run directory's lock is taken first and held as long as the trainer lives.
    pub fn start(cfg: Config, pretrained: &Path, run: &Path, progress: bool) -> Result<Trainer> {
        let lock = DirLock::take(run, RUN_LOCK_FILE, "run directory")?;
        rundir::check_fresh(run)?;
        let pre = open_pretrained(pretrained)?;
        let suite = build_suite(&cfg.suite)?;
        let spec = suite.spec().clone();
        crate::limits::check_memory(&cfg, &spec, crate::limits::Use::Train)?;
        let (cfg, model) = starting_model(cfg, &pre, &spec)?;
        let state = TrainState::fresh(&cfg, suite.as_ref(), model)?;
        let trainer = Self::assemble(cfg, run, lock, suite, state, progress)?;
        let cfg = &trainer.cfg;
        let info = RunInfo {
            kind: RunKind::Train,
            code_version: code_version(),
            config: cfg.clone(),
            pretrained: Some(PretrainedRef {
                path: pretrained.display().to_string(),
                sha256: pre.sha256.clone(),
            }),
            about: serde_json::json!({
                "suite": { "name": spec.name, "tasks": spec.tasks },
                "slot_tasks": trainer.state.collector.slot_tasks,
                "samples_per_iteration": cfg.samples_per_iteration(spec.tasks.len()),
                "noise_head_params": trainer.state.model.noise_head_params(),
                "logprob": cfg.policy.logprob,
            })
            .as_object()
            .cloned()
            .unwrap_or_default(),
        };
        let mut info = info;
        if let Agent::Vla(m) = &trainer.state.model {
            // What trains, by group (the actor's expert/lora/vlm/noise, the critic's value).
            info.about.insert("policy_kind".into(), "smolvla".into());
            info.about.insert("trainable".into(), m.group_sizes());
        }
        rundir::write_info(run, &info)?;
        trainer.begin(&pre)?;
        Ok(trainer)
    }

    /// Iteration 0: the tare, then checkpoint 0 (complete only once the tare is on disk).
    fn begin(&self, pre: &Pretrained) -> Result<()> {
        self.write_tare(pre)?;
        self.state.save(&self.run)
    }

    /// Continues the run in `run` from its newest usable checkpoint, holding its lock.
    pub fn resume(run: &Path, progress: bool) -> Result<Trainer> {
        if !run.join(rundir::CONFIG_FILE).is_file() {
            return Err(TrainError::File {
                path: run.into(),
                reason: "holds no run to resume (no config.json)".into(),
            });
        }
        let lock = DirLock::take(run, RUN_LOCK_FILE, "run directory")?;
        let info = rundir::read_info(run)?;
        let cfg = info.config.clone();
        cfg.validate()?;
        let Some((_, dir)) = usable_checkpoint(run, &cfg)? else {
            return Self::start_over(&info, run, lock, progress);
        };
        let c = ckpt::read_checkpoint(&dir)?;
        let label = dir.join(ckpt::MODEL_FILE).display().to_string();
        let (model, extra) = Agent::from_bytes(c.model()?, &label, Some(cfg.precision))?;
        let file = dir.join(ckpt::TRAIN_STATE_FILE).display().to_string();
        let (tensors, _) = weights::deserialize(c.file(ckpt::TRAIN_STATE_FILE)?, &file)?;
        let saved = Saved {
            model_extra: extra.into_iter().collect::<HashMap<String, Tensor>>(),
            tensors: tensors.into_iter().collect(),
            file,
        };
        let suite = build_suite(&cfg.suite)?;
        let state = TrainState::from_tensors(&cfg, suite.as_ref(), model, &saved)?;
        let t = Self::assemble(cfg, run, lock, suite, state, progress)?;
        record::truncate(run, t.state.iteration)?;
        Ok(t)
    }

    /// Resume of a run killed before checkpoint 0 was complete: from the pretrained policy its
    /// `config.json` names (and whose digest it recorded), as `start` began it.
    fn start_over(info: &RunInfo, run: &Path, lock: DirLock, progress: bool) -> Result<Trainer> {
        let from = info.pretrained.as_ref().ok_or_else(|| TrainError::File {
            path: run.join(rundir::CONFIG_FILE),
            reason: "pretrained is missing".into(),
        })?;
        let path = PathBuf::from(&from.path);
        eprintln!(
            "resume: {} has no checkpoint to resume from; starting over from {}",
            run.display(),
            path.display()
        );
        let pre = open_pretrained(&path)?;
        if pre.sha256 != from.sha256 {
            return Err(TrainError::File {
                path: path.clone(),
                reason: format!(
                    "has sha256 {} but the run started from {}; cannot start the run over",
                    pre.sha256, from.sha256
                ),
            });
        }
        let suite = build_suite(&info.config.suite)?;
        let spec = suite.spec().clone();
        let (cfg, model) = starting_model(info.config.clone(), &pre, &spec)?;
        let state = TrainState::fresh(&cfg, suite.as_ref(), model)?;
        let t = Self::assemble(cfg, run, lock, suite, state, progress)?;
        record::truncate(run, 0)?;
        t.begin(&pre)?;
        Ok(t)
    }

    fn assemble(
        cfg: Config,
        run: &Path,
        lock: DirLock,
        suite: Box<dyn envs::Suite>,
        state: TrainState,
        progress: bool,
    ) -> Result<Trainer> {
        let task_cond = state.model.conditioning(suite.spec())?;
        Ok(Trainer {
            cfg,
            run: run.to_path_buf(),
            _lock: lock,
            stop: StopSignal::never(),
            suite,
            state,
            task_cond,
            progress,
        })
    }
}
