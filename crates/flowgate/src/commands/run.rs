//! `pretrain` and `eval`: making the pretrained policy and scoring weights.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::Args;
use measure::scan::ScanKind;
use train::config::Precision;
use train::lock::{DirLock, RUN_LOCK_FILE};
use train::pretrain::{protocol, resolved_policy};
use train::scan::{scan, ScanRequest};
use train::stop::StopSignal;
use train::{rundir, Config};

/// Configuration flags shared by the commands that build a run configuration.
#[derive(Args, Debug, Clone, Default)]
pub struct ConfigArgs {
    /// TOML configuration file (defaults apply to everything it leaves out).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Override one key, e.g. `--set ppo.actor_lr=1e-4` (repeatable; applied after --config).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

impl ConfigArgs {
    pub fn resolve(&self) -> Result<Config> {
        self.resolve_over(None)
    }

    /// Resolves over a base TOML text (e.g. a run's stored configuration) when given.
    pub fn resolve_over(&self, base: Option<(String, String)>) -> Result<Config> {
        let text = match &self.config {
            Some(p) => Some((
                p.display().to_string(),
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?,
            )),
            None => base,
        };
        Ok(Config::resolve(
            text.as_ref().map(|(n, t)| (n.as_str(), t.as_str())),
            &self.set,
        )?)
    }
}

#[derive(Args, Debug)]
pub struct PretrainArgs {
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Output directory (a run directory holding iteration 0).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Behaviour-clone this dataset file (flowgate's safetensors or a D4RL-style .npz,
    /// docs/datasets.md) instead of the scripted experts (= `--set bc.dataset=FILE`).
    #[arg(long, value_name = "FILE")]
    pub dataset: Option<PathBuf>,
    /// No progress bars.
    #[arg(long)]
    pub quiet: bool,
}

pub fn pretrain(a: PretrainArgs) -> Result<()> {
    let mut cfg = a.config.resolve()?;
    if let Some(d) = &a.dataset {
        cfg.bc.dataset = d.display().to_string();
    }
    let out = train::pretrain::pretrain(&cfg, &a.out, !a.quiet)?;
    println!(
        "pretrained {} in {:.1} s (bc {:.1} s, {} samples, final loss {:.4}); demos = kept/tried",
        a.out.display(),
        out.seconds,
        out.bc.seconds,
        out.bc.samples,
        out.bc.loss.last().copied().unwrap_or(f64::NAN)
    );
    let w = name_width(&out.tare);
    println!(
        "{:<w$}  {:>9}  {:>13}  instruction",
        "task", "demos", "tare"
    );
    let mut total = 0.0;
    for t in &out.tare.tasks {
        let rate = t.successes as f64 / t.episodes as f64;
        total += rate;
        let demos = format!("{}/{}", out.demos_kept[t.task], out.demos_attempted[t.task]);
        let tare = rate_text(t);
        println!("{:<w$}  {demos:>9}  {tare:>13}  {}", t.name, t.instruction);
        if let Some(r) = crate::commands::teacher::mean_return(t) {
            println!("{:<w$}  tare mean return {r:.2}", "");
        }
    }
    println!(
        "mean tare {:.3} over {} tasks; scan written to {}",
        total / out.tare.tasks.len() as f64,
        out.tare.tasks.len(),
        rundir::scan_path(&a.out, 0).display()
    );
    Ok(())
}

/// Width of the task-name column of a scan's per-task table.
fn name_width(r: &measure::scan::ScanRecord) -> usize {
    r.tasks
        .iter()
        .map(|t| t.name.len())
        .max()
        .unwrap_or(4)
        .max(4)
}

/// `k/n rate` of one task of a scan.
fn rate_text(t: &measure::scan::TaskOutcome) -> String {
    format!(
        "{}/{} {:.3}",
        t.successes,
        t.episodes,
        t.successes as f64 / t.episodes as f64
    )
}

#[derive(Args, Debug)]
pub struct EvalArgs {
    /// A checkpoint directory (`RUN/ckpt/iter_NNNNNN`), a run or pretrain output directory (its
    /// newest complete checkpoint), or an exported model file.
    #[arg(long, value_name = "DIR|FILE")]
    pub ckpt: PathBuf,
    /// Where to write the scan record.
    #[arg(long, value_name = "SCAN.json")]
    pub out: PathBuf,
    #[arg(long)]
    pub episodes_per_task: Option<usize>,
    /// Noise seed (a repeat scan changes only this).
    #[arg(long)]
    pub noise_seed: Option<u64>,
    /// Environment lanes in flight (does not change outcomes).
    #[arg(long)]
    pub envs: Option<usize>,
    /// Worker threads (does not change outcomes).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Forward precision of the instrument (default: the run's).
    #[arg(long)]
    pub precision: Option<String>,
    /// Record kind: canonical, repeat or tare.
    #[arg(long, default_value = "repeat")]
    pub kind: String,
    #[command(flatten)]
    pub config: ConfigArgs,
    #[arg(long)]
    pub quiet: bool,
}

/// The run directory a checkpoint directory belongs to (`RUN/ckpt/iter_N` → `RUN`).
fn run_of(ckpt_dir: &Path) -> Option<PathBuf> {
    in_run(ckpt_dir, "ckpt")
}

/// `RUN` for a path `RUN/<sub>/NAME`.
fn in_run(path: &Path, sub: &str) -> Option<PathBuf> {
    let parent = path.parent()?;
    (parent.file_name()? == sub)
        .then(|| parent.parent().map(Path::to_path_buf))
        .flatten()
}

/// The stored configuration of a run, as TOML text, if the run has one.
pub fn stored_config(run: &Path) -> Result<Option<(String, String)>> {
    let path = run.join(rundir::CONFIG_FILE);
    if !path.exists() {
        return Ok(None);
    }
    let info = rundir::read_info(run)?;
    Ok(Some((
        path.display().to_string(),
        toml::to_string(&info.config).context("re-encoding stored config")?,
    )))
}

/// `bc` when the checkpoint is a pretrain output's (its tare carries that arm, and a repeat scan
/// of the same weights must agree with it).
fn pretrain_arm(ckpt_dir: &Path) -> Option<String> {
    let info = rundir::read_info(&run_of(ckpt_dir)?).ok()?;
    (info.kind == rundir::RunKind::Pretrain).then(|| "bc".to_string())
}

/// `--ckpt` as given, or, for a run or pretrain output directory (one holding `ckpt/`), its
/// newest checkpoint that verifies.
fn checkpoint_of(path: &Path) -> Result<PathBuf> {
    if !path.join("ckpt").is_dir() {
        return Ok(path.to_path_buf());
    }
    let latest = ckpt::latest_complete(path)?;
    for s in &latest.skipped {
        eprintln!(
            "note: skipping {} (incomplete: {})",
            s.dir.display(),
            s.error
        );
    }
    let (iteration, dir, _) = latest
        .found
        .with_context(|| format!("{}: no complete checkpoint under ckpt/", path.display()))?;
    eprintln!(
        "using {} (iteration {iteration}, the newest complete checkpoint)",
        dir.display()
    );
    Ok(dir)
}

/// `--kind`, then the flags that set configuration sizes, checked against the configuration's
/// own bounds before any work.
fn scan_kind(a: &EvalArgs) -> Result<ScanKind> {
    let kind = match a.kind.as_str() {
        "canonical" => ScanKind::Canonical,
        "repeat" => ScanKind::Repeat,
        "tare" => ScanKind::Tare,
        other => bail!("--kind {other:?}: must be canonical, repeat or tare"),
    };
    for (flag, key, v) in [
        ("--envs", "scan.envs", a.envs),
        ("--threads", "scan.threads", a.threads),
        (
            "--episodes-per-task",
            "scan.episodes_per_task",
            a.episodes_per_task,
        ),
    ] {
        if let Some(v) = v {
            train::limits::check_flag(flag, key, v as u64)?;
        }
    }
    Ok(kind)
}

pub fn eval(a: EvalArgs) -> Result<()> {
    let kind = scan_kind(&a)?;
    // A scan written into a run directory (`RUN/scans/…`) is a write to that run: hold its lock.
    let _lock = match in_run(&a.out, "scans").filter(|r| r.join(rundir::CONFIG_FILE).is_file()) {
        Some(run) => Some(DirLock::take(&run, RUN_LOCK_FILE, "run directory")?),
        None => None,
    };
    let ckpt_path = checkpoint_of(&a.ckpt)?;
    // A checkpoint directory or an exported file, verified against its digests first.
    let model = ckpt::open_model(&ckpt_path)?;
    let bytes = std::fs::read(&model.model_file)
        .with_context(|| format!("reading {}", model.model_file.display()))?;
    let label = model.model_file.display().to_string();
    let run_name = run_of(&ckpt_path)
        .and_then(|r| r.file_name().map(|n| n.to_string_lossy().into_owned()))
        .unwrap_or_default();
    let (sha, iteration) = (model.source_sha256.clone(), model.iteration);
    let base = match (
        &a.config.config,
        ckpt_path.is_dir().then(|| run_of(&ckpt_path)).flatten(),
    ) {
        (None, Some(run)) => stored_config(&run)?,
        _ => None,
    };
    let mut cfg = a.config.resolve_over(base)?;
    // The flags' values are what the memory estimate must see.
    cfg.scan.envs = a.envs.unwrap_or(cfg.scan.envs);
    cfg.scan.threads = a.threads.unwrap_or(cfg.scan.threads);
    cfg.scan.episodes_per_task = a.episodes_per_task.unwrap_or(cfg.scan.episodes_per_task);
    let suite = train::suites::build_suite(&cfg.suite)?;
    let spec = suite.spec().clone();
    train::limits::check_memory(&cfg, &spec, train::limits::Use::Eval)?;
    resolved_policy(&cfg, &spec)?;
    let precision = match &a.precision {
        Some(p) => Precision::parse(p).with_context(|| {
            format!("--precision {p:?}: must be fp32, bf16-inplace or fp32-master")
        })?,
        None => cfg.precision,
    };
    let proto = protocol(&cfg, &spec, a.noise_seed.unwrap_or(cfg.scan.noise_seed));
    let record = scan(
        suite.as_ref(),
        &ScanRequest {
            model_bytes: &bytes,
            model_label: &label,
            precision,
            protocol: proto,
            envs: cfg.scan.envs,
            threads: cfg.scan.threads,
            instrument: cfg.scan.instrument.clone(),
            kind,
            run: run_name,
            arm: pretrain_arm(&ckpt_path).unwrap_or_else(|| cfg.arm.kind.as_str().into()),
            seed: cfg.seed,
            iteration,
            weights_sha256: sha,
            progress: !a.quiet,
        },
    )?;
    rundir::write_scan(&a.out, &record)?;
    print_scan(&record, &a.out);
    Ok(())
}

/// A scan's per-task rates and its total.
fn print_scan(record: &measure::scan::ScanRecord, out: &Path) {
    let (s, n): (usize, usize) = record
        .tasks
        .iter()
        .fold((0, 0), |(s, n), t| (s + t.successes, n + t.episodes));
    let w = name_width(record);
    for t in &record.tasks {
        println!("{:<w$}  {:>13}  {}", t.name, rate_text(t), t.instruction);
    }
    println!(
        "total {s}/{n} = {:.4} in {:.1} s; written to {}",
        s as f64 / n as f64,
        record.seconds,
        out.display()
    );
}

#[derive(Args, Debug)]
pub struct TrainArgs {
    #[command(flatten)]
    pub config: ConfigArgs,
    /// The pretrained policy: a `flowgate pretrain` output, a checkpoint directory or an exported file.
    #[arg(long, value_name = "DIR|FILE", required_unless_present = "resume")]
    pub pretrained: Option<PathBuf>,
    /// Run directory to create.
    #[arg(
        long,
        value_name = "DIR",
        required_unless_present = "resume",
        conflicts_with = "resume"
    )]
    pub out: Option<PathBuf>,
    /// Continue the run in DIR from its latest complete checkpoint.
    #[arg(long, value_name = "DIR")]
    pub resume: Option<PathBuf>,
    #[arg(long)]
    pub quiet: bool,
}

pub fn train(a: TrainArgs) -> Result<()> {
    // Installed first: a SIGTERM or SIGINT from here on stops the run at its next safe point.
    let stop = StopSignal::install().context("installing the SIGTERM/SIGINT handlers")?;
    let mut trainer = match (&a.resume, &a.out) {
        (Some(run), _) => {
            if a.config.config.is_some() || !a.config.set.is_empty() || a.pretrained.is_some() {
                bail!("--resume continues the stored configuration of {}; it takes no --config, --set or --pretrained", run.display());
            }
            train::trainer::Trainer::resume(run, !a.quiet)?
        }
        (None, Some(out)) => {
            let cfg = a.config.resolve()?;
            let pre = a.pretrained.as_ref().expect("clap requires --pretrained");
            train::trainer::Trainer::start(cfg, pre, out, !a.quiet)?
        }
        (None, None) => bail!("give --out DIR for a new run or --resume DIR"),
    };
    trainer.stop_on(stop);
    let out = trainer.run()?;
    if let Some(sig) = out.stopped {
        let run = trainer.run_dir().display().to_string();
        eprintln!(
            "stopped by {} at iteration {} (checkpoint {} is complete); continue with: flowgate \
             train --resume {run}",
            sig.name(),
            out.iterations,
            ckpt::checkpoint_dir(trainer.run_dir(), out.iterations).display()
        );
        drop(trainer);
        std::process::exit(sig.exit_code());
    }
    println!(
        "trained to iteration {} in {:.1} s",
        out.iterations, out.seconds
    );
    Ok(())
}
