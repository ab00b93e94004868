//! `flowgate pretrain`: demonstrations (the suite's scripted experts, or a dataset file with
//! `bc.dataset`) → behaviour cloning → checkpoint → tare scan.
//!
//! The output directory is itself a run directory (iteration 0 only): `config.json`,
//! `ckpt/iter_000000/`, and `scans/iter_000000.json`, the tare every fine-tuning run from these
//! weights is thresholded against.

use std::path::Path;

use measure::scan::{Protocol, ScanKind, ScanRecord};
use policy::optim::Precision;
use serde_json::json;

use crate::bc::{self, BcReport};
use crate::config::{Config, PolicyKind};
use crate::demos;
use crate::error::{Result, TrainError};
use crate::lock::{DirLock, RUN_LOCK_FILE};
use crate::model::PolicyModel;
use crate::rundir;
use crate::scan::{self, code_version, ScanRequest};
use crate::suites::build_suite;

pub struct PretrainOutcome {
    pub bc: BcReport,
    pub tare: ScanRecord,
    pub demos_kept: Vec<usize>,
    pub demos_attempted: Vec<usize>,
    pub seconds: f64,
}

/// The policy configuration with the suite's dimensions filled in.
pub fn resolved_policy(cfg: &Config, spec: &envs::SuiteSpec) -> Result<policy::PolicyConfig> {
    let mut pc = cfg.policy.mlp.clone();
    for (key, set, want) in [
        ("policy.obs_dim", &mut pc.obs_dim, spec.obs_dim),
        ("policy.act_dim", &mut pc.act_dim, spec.act_dim),
    ] {
        if *set != 0 && *set != want {
            return Err(TrainError::config(
                key,
                format!("{} does not match suite {} ({want})", *set, spec.name),
            ));
        }
        *set = want;
    }
    if pc.pad_dim < pc.act_dim {
        pc.pad_dim = pc.act_dim;
    }
    pc.validate()
        .map_err(|e| TrainError::config("policy", e.to_string()))?;
    Ok(pc)
}

/// The scan protocol of a configuration on a suite.
pub fn protocol(cfg: &Config, spec: &envs::SuiteSpec, noise_seed: u64) -> Protocol {
    Protocol {
        episodes_per_task: cfg.scan.episodes_per_task,
        horizon: spec.horizon,
        sigma_eval: cfg.scan.sigma_eval,
        scan_seed: cfg.scan.scan_seed,
        noise_seed,
    }
}

/// Demonstrations per task: the task's entry in `bc.demos_override`, else `bc.demos_per_task`
/// scaled by the suite's demonstration weight for the task.
pub fn demo_budgets(cfg: &Config, suite: &dyn envs::Suite) -> Result<Vec<usize>> {
    let spec = suite.spec();
    for name in cfg.bc.demos_override.keys() {
        if !spec.tasks.iter().any(|t| &t.name == name) {
            return Err(TrainError::config(
                format!("bc.demos_override.{name}"),
                format!("suite {} has no task {name:?}", spec.name),
            ));
        }
    }
    let weights = suite.demo_weights();
    Ok(spec
        .tasks
        .iter()
        .zip(weights)
        .map(|(t, w)| {
            cfg.bc
                .demos_override
                .get(&t.name)
                .copied()
                .unwrap_or(((cfg.bc.demos_per_task as f64) * w).round().max(1.0) as usize)
        })
        .collect())
}

/// The demonstrations to clone and where they came from: a PPO teacher trained into
/// `<out>/teacher/` and rolled out (`bc.teacher`), a dataset file (`bc.dataset`), or the suite's
/// scripted experts.
fn gather_demos(
    cfg: &Config,
    suite: &dyn envs::Suite,
    out: &Path,
    progress: bool,
    say: &dyn Fn(String),
) -> Result<(demos::DemoSet, serde_json::Value)> {
    let spec = suite.spec();
    if cfg.bc.teacher && cfg.bc.dataset.is_empty() {
        let dir = out.join("teacher");
        let t = crate::teacher::train(cfg, &dir, progress)?;
        say(format!(
            "teacher {} its target {:.0} after {} env steps (mean return {:.1})",
            if t.reached {
                "reached"
            } else {
                "did NOT reach"
            },
            t.target_return,
            t.env_steps,
            t.eval_mean
        ));
        let file = dir.join("dataset.safetensors");
        let (n, seed) = (cfg.teacher.rollout_episodes, cfg.teacher.rollout_seed);
        crate::teacher::rollout(&dir, suite, n, seed, &file)?;
        return crate::dataset::demos_from_file(&file, spec, progress);
    }
    if !cfg.bc.dataset.is_empty() {
        return crate::dataset::demos_from_file(Path::new(&cfg.bc.dataset), spec, progress);
    }
    let budgets = demo_budgets(cfg, suite)?;
    say(format!(
        "collecting {} demonstrations on {} ({} tasks)",
        budgets.iter().sum::<usize>(),
        spec.name,
        spec.tasks.len()
    ));
    // SmolVLA reads the cameras: its demonstrations record each observation's frames.
    let images = cfg.policy.kind == PolicyKind::Smolvla;
    let d = demos::collect_with_images(
        suite,
        &budgets,
        cfg.bc.expert_noise,
        cfg.bc.demo_seed,
        images,
    )?;
    if d.demos.is_empty() {
        // The usual cause: more executed-action noise than the experts recover from (the
        // kitchen's stop succeeding above ~0.1).
        return Err(crate::error::TrainError::config(
            "bc.expert_noise",
            format!(
                "none of the {} expert episodes on {} succeeded with executed-action noise {} \
                 (lower it where the experts cannot recover from that much: docs/suites.md \
                 gives the bridge experts' success by noise)",
                d.attempted.iter().sum::<usize>(),
                spec.name,
                cfg.bc.expert_noise
            ),
        ));
    }
    Ok((d, json!("scripted experts")))
}

/// Makes the pretrained policy in `out`, holding the directory's lock. `out` must be new or
/// empty, or hold an interrupted pretrain output (which is made again).
pub fn pretrain(cfg: &Config, out: &Path, progress: bool) -> Result<PretrainOutcome> {
    let start = std::time::Instant::now();
    let _lock = DirLock::take(out, RUN_LOCK_FILE, "pretrain output")?;
    check_out(out)?;
    tch::set_num_threads(cfg.threads as i32);
    crate::vla::check_checkpoint_dir(cfg)?;
    let suite = build_suite(&cfg.suite)?;
    let spec = suite.spec().clone();
    crate::limits::check_memory(cfg, &spec, crate::limits::Use::Pretrain)?;
    let pc = resolved_policy(cfg, &spec)?;
    let say = |m: String| {
        if progress {
            eprintln!("pretrain: {m}");
        }
    };
    check_demo_source(cfg)?;
    let (demos, source) = if loads_as_is(cfg) {
        say("the LeRobot checkpoint as is (bc.epochs = 0): no demonstrations".into());
        (
            demos::DemoSet::empty(&spec),
            json!("policy.checkpoint as is"),
        )
    } else {
        gather_demos(cfg, suite.as_ref(), out, progress, &say)?
    };
    say(format!(
        "behaviour cloning on {} samples from {} demonstrations",
        demos.samples(),
        demos.demos.len()
    ));
    let (model_bytes, report) = clone_demos(cfg, &pc, &spec, &demos, progress)?;
    let mut resolved = cfg.clone();
    resolved.policy.mlp = pc.clone();
    let about = json!({
        "demos": { "source": source, "per_task_kept": demos.kept, "per_task_attempted": demos.attempted, "samples": demos.samples() },
        "bc": report,
    });
    rundir::write_info(
        out,
        &rundir::RunInfo {
            kind: rundir::RunKind::Pretrain,
            code_version: code_version(),
            config: resolved,
            pretrained: None,
            about: about.as_object().cloned().unwrap_or_default(),
        },
    )?;
    let sha = write_checkpoint_0(out, &model_bytes, cfg.seed)?;
    say(format!(
        "tare scan ({} episodes per task)",
        cfg.scan.episodes_per_task
    ));
    let tare = tare_scan(cfg, suite.as_ref(), out, &model_bytes, sha, progress)?;
    rundir::write_scan(&rundir::scan_path(out, 0), &tare)?;
    Ok(PretrainOutcome {
        bc: report,
        tare,
        demos_kept: demos.kept,
        demos_attempted: demos.attempted,
        seconds: start.elapsed().as_secs_f64(),
    })
}

/// A SmolVLA from a LeRobot directory with `bc.epochs = 0`: the checkpoint is the pretrained
/// policy (its tare is taken as is; the paper's LIBERO starting point).
fn loads_as_is(cfg: &Config) -> bool {
    cfg.policy.kind == PolicyKind::Smolvla
        && !cfg.policy.checkpoint.is_empty()
        && cfg.bc.epochs == 0
}

/// SmolVLA clones demonstrations with camera frames, which only the scripted experts record.
fn check_demo_source(cfg: &Config) -> Result<()> {
    if cfg.policy.kind != PolicyKind::Smolvla {
        return Ok(());
    }
    if loads_as_is(cfg) {
        return Ok(());
    }
    if !cfg.bc.dataset.is_empty() {
        return Err(TrainError::config(
            "bc.dataset",
            "a dataset file holds no camera frames; SmolVLA clones the scripted experts",
        ));
    }
    if cfg.bc.teacher {
        return Err(TrainError::config(
            "bc.teacher",
            "a teacher's rollouts hold no camera frames; SmolVLA clones the scripted experts",
        ));
    }
    Ok(())
}

/// Behaviour cloning of the configuration's policy class; returns its model file.
fn clone_demos(
    cfg: &Config,
    pc: &policy::PolicyConfig,
    spec: &envs::SuiteSpec,
    demos: &demos::DemoSet,
    progress: bool,
) -> Result<(Vec<u8>, BcReport)> {
    match cfg.policy.kind {
        PolicyKind::Mlp => {
            let mut model = PolicyModel::new(pc, Precision::Fp32, cfg.seed)?;
            let instructions: Vec<String> =
                spec.tasks.iter().map(|t| t.instruction.clone()).collect();
            let report = bc::train(
                &mut model,
                demos,
                &instructions,
                &cfg.bc,
                cfg.seed,
                progress,
            )?;
            Ok((model.to_bytes(&[])?, report))
        }
        PolicyKind::Smolvla => {
            let mut model = crate::vla::VlaModel::build(cfg, spec, Precision::Fp32, cfg.seed)?;
            let report = if loads_as_is(cfg) {
                BcReport {
                    demos: 0,
                    samples: 0,
                    epochs: 0,
                    optimizer_steps: 0,
                    loss: Vec::new(),
                    seconds: 0.0,
                }
            } else {
                crate::vla::bc::train(&mut model, demos, spec, &cfg.bc, cfg.seed, progress)?
            };
            Ok((model.to_bytes(&[])?, report))
        }
    }
}

/// `out` may be new or empty, or hold an interrupted pretrain output; not a complete one, a
/// training run or anything else.
fn check_out(out: &Path) -> Result<()> {
    if ckpt::checkpoint_dir(out, 0)
        .join(ckpt::MANIFEST_FILE)
        .exists()
    {
        return Err(TrainError::File {
            path: out.into(),
            reason: "already holds a pretrained checkpoint; choose another --out".into(),
        });
    }
    match rundir::read_info(out) {
        Ok(info) if info.kind == rundir::RunKind::Pretrain => Ok(()),
        Ok(_) => Err(TrainError::File {
            path: out.into(),
            reason: "holds a training run; choose another --out".into(),
        }),
        Err(_) => rundir::check_fresh(out),
    }
}

/// Checkpoint 0 of a pretrain output: the model alone. Returns its sha256.
fn write_checkpoint_0(out: &Path, model_bytes: &[u8], seed: u64) -> Result<String> {
    let manifest = ckpt::write_checkpoint(
        &ckpt::checkpoint_dir(out, 0),
        &[(ckpt::MODEL_FILE, model_bytes)],
        &ckpt::CheckpointMeta {
            iteration: 0,
            precision: Precision::Fp32.as_str().into(),
            code_version: code_version(),
            extra: json!({ "kind": "pretrained", "seed": seed }),
        },
    )?;
    Ok(manifest
        .files
        .get(ckpt::MODEL_FILE)
        .map(|d| d.sha256.clone())
        .unwrap_or_default())
}

/// The tare: the canonical scan of the pretrained weights, arm `bc`.
fn tare_scan(
    cfg: &Config,
    suite: &dyn envs::Suite,
    out: &Path,
    model_bytes: &[u8],
    sha: String,
    progress: bool,
) -> Result<ScanRecord> {
    let run_name = out
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let label = ckpt::checkpoint_dir(out, 0)
        .join(ckpt::MODEL_FILE)
        .display()
        .to_string();
    scan::scan(
        suite,
        &ScanRequest {
            model_bytes,
            model_label: &label,
            precision: cfg.precision,
            protocol: protocol(cfg, suite.spec(), cfg.scan.noise_seed),
            envs: cfg.scan.envs,
            threads: cfg.scan.threads,
            instrument: cfg.scan.instrument.clone(),
            kind: ScanKind::Tare,
            run: run_name,
            arm: "bc".into(),
            seed: cfg.seed,
            iteration: 0,
            weights_sha256: sha,
            progress,
        },
    )
}
