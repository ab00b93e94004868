//! Campaigns (docs/campaigns.md): arms × seeds over one suite and one pretrained policy, each
//! run an independent `flowgate train` process, on a local process pool or as a Slurm job array.
//!
//! This crate owns the campaign file, the plan (what is done and what is left, judged from the
//! run directories on disk), the processes and the Slurm job arrays. It runs `flowgate`
//! processes and reads their files; it must not run any tensor code itself and depends on
//! `tch` not at all: from `train` it uses only the run configuration ([`train::Config`], so that
//! every run's configuration is checked before any process starts) and the run-directory layout
//! ([`train::rundir`]). The report is assembled by the caller (the CLI) through `measure`.
//!
//! [`file`] reads the campaign file; [`plan`] resolves it and judges what is on disk; [`run`]
//! makes the pretrained policy and its tare once, starts or resumes every unfinished run, then
//! takes the repeat scans, through [`exec`] (local) or [`slurm`]. Running a campaign again redoes
//! nothing that finished.

pub mod error;
pub mod exec;
pub mod families;
pub mod file;
pub mod plan;
pub mod slurm;

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::time::Instant;

use train::lock::{DirLock, CAMPAIGN_LOCK_FILE, RUN_LOCK_FILE};
use train::stop::StopSignal;

pub use exec::{Job, JobOutcome};
pub use file::CampaignFile;
pub use plan::{Plan, RunPlan, RunState};

pub use error::{CampaignError, Result};

/// Lines of a failed job's stderr shown in the summary.
pub const TAIL_LINES: usize = 25;

/// How to run a campaign.
#[derive(Debug, Clone)]
pub struct Options {
    /// `local` or `slurm`; default: the file's `executor.kind`.
    pub executor: Option<String>,
    /// Local processes at once; default: the file's `executor.jobs`.
    pub jobs: Option<usize>,
    /// The flowgate executable to start (normally `std::env::current_exe()`).
    pub bin: PathBuf,
    /// Progress bars and event lines on stderr.
    pub show: bool,
    /// A stop request (SIGTERM/SIGINT): running processes are asked to stop at their next safe
    /// point and waited for, nothing new starts, and [`run`] returns [`CampaignError::Stopped`].
    pub stop: StopSignal,
}

/// A job that did not end as it should.
#[derive(Debug, Clone, PartialEq)]
pub struct Failure {
    pub name: String,
    pub detail: String,
    pub log: PathBuf,
    pub tail: String,
}

/// What a campaign invocation did.
#[derive(Debug, Clone, Default)]
pub struct Summary {
    pub runs_total: usize,
    /// Runs that were already finished before this invocation.
    pub already_finished: Vec<String>,
    /// Runs started from scratch and resumed by this invocation.
    pub started: Vec<String>,
    pub resumed: Vec<String>,
    /// Runs finished at the end.
    pub finished: Vec<String>,
    pub pretrained_made: bool,
    pub repeats_taken: usize,
    pub failures: Vec<Failure>,
    /// Directories moved out of the way (a start that died before its first checkpoint).
    pub moved_aside: Vec<(PathBuf, PathBuf)>,
    pub seconds: f64,
}

fn os(v: &[String]) -> Vec<OsString> {
    v.iter().map(OsString::from).collect()
}

fn config_args(file: &Option<PathBuf>, sets: &[String]) -> Vec<String> {
    let mut a = Vec::new();
    if let Some(f) = file {
        a.push("--config".into());
        a.push(f.display().to_string());
    }
    for s in sets {
        a.push("--set".into());
        a.push(s.clone());
    }
    a
}

/// Moves a directory whose start died before writing anything resumable into `<output>/attic/`
/// (the caller holds its lock).
fn move_aside(plan: &Plan, dir: &Path, name: &str) -> Result<PathBuf> {
    let attic = plan.out.join("attic");
    std::fs::create_dir_all(&attic).map_err(CampaignError::io(&attic))?;
    let mut n = 1;
    let to = loop {
        let c = attic.join(format!("{name}.{n}"));
        if !c.exists() {
            break c;
        }
        n += 1;
    };
    std::fs::rename(dir, &to).map_err(CampaignError::io(dir))?;
    Ok(to)
}

struct Executor<'a> {
    plan: &'a Plan,
    kind: String,
    jobs: usize,
    bin: PathBuf,
    show: bool,
    stop: &'a StopSignal,
}

impl Executor<'_> {
    fn run(&self, jobs: &[Job], phase: &str) -> Result<Vec<JobOutcome>> {
        if jobs.is_empty() {
            return Ok(Vec::new());
        }
        match self.kind.as_str() {
            "slurm" => {
                let s = &self.plan.file.executor.slurm;
                let bin = s.binary.clone().unwrap_or_else(|| self.bin.clone());
                let cwd = std::env::current_dir().map_err(CampaignError::io("."))?;
                slurm::run_slurm(
                    jobs,
                    s,
                    &bin,
                    slurm::Phase {
                        campaign: &self.plan.file.name,
                        phase,
                        slurm_dir: &self.plan.out.join("slurm"),
                        workdir: &cwd,
                    },
                    self.show,
                    self.stop,
                )
            }
            _ => exec::run_local(jobs, self.jobs, &self.bin, phase, self.show, self.stop),
        }
    }
}

fn failure(o: &JobOutcome, log: &Path, detail: String) -> Failure {
    Failure {
        name: o.name.clone(),
        detail,
        log: log.to_path_buf(),
        tail: exec::log_tail(log, TAIL_LINES),
    }
}

/// Runs (or continues) a campaign: the pretrained policy, every run, the repeat scans. The
/// output root's lock is held throughout, so two invocations never drive the same runs.
pub fn run(plan: &Plan, opts: &Options) -> Result<Summary> {
    let start = Instant::now();
    let kind = opts
        .executor
        .clone()
        .unwrap_or_else(|| plan.file.executor.kind.clone());
    if kind != "local" && kind != "slurm" {
        return Err(CampaignError::config(
            "--executor",
            format!("must be local or slurm, got {kind:?}"),
        ));
    }
    let jobs = opts.jobs.unwrap_or(plan.file.executor.jobs);
    if jobs == 0 {
        return Err(CampaignError::config("--jobs", "must be at least 1"));
    }
    let _lock = DirLock::take(&plan.out, CAMPAIGN_LOCK_FILE, "campaign output")?;
    let ex = Executor {
        plan,
        kind,
        jobs,
        bin: opts.bin.clone(),
        show: opts.show,
        stop: &opts.stop,
    };
    let mut sum = Summary {
        runs_total: plan.runs.len(),
        ..Summary::default()
    };
    // 1. The pretrained policy and its tare, once.
    pretrained_phase(&ex, &mut sum)?;
    // 2. Every run that is not finished: start or resume.
    let finished = runs_phase(&ex, &mut sum)?;
    // 3. Repeat scans of the final checkpoints and of the BC weights.
    repeats_phase(&ex, &finished, &mut sum)?;
    sum.seconds = start.elapsed().as_secs_f64();
    Ok(sum)
}

impl Executor<'_> {
    fn say(&self, m: &str) {
        if self.show {
            eprintln!("{m}");
        }
    }

    fn logs(&self) -> PathBuf {
        self.plan.out.join("logs")
    }
}

/// Makes the pretrained policy unless a complete one is there (an incomplete one is moved aside).
fn pretrained_phase(ex: &Executor, sum: &mut Summary) -> Result<()> {
    let plan = ex.plan;
    if plan.pretrained_complete() {
        ex.say(&format!(
            "pretrained: {} is complete",
            plan.pretrained.display()
        ));
        return Ok(());
    }
    if !plan.make_pretrained {
        return Err(CampaignError::File {
            path: plan.pretrained.clone(),
            reason: "pretrained.path does not hold a complete pretrain output (ckpt/iter_000000 \
                     and scans/iter_000000.json)"
                .into(),
        });
    }
    if plan.pretrained.exists() {
        let lock = DirLock::take(&plan.pretrained, RUN_LOCK_FILE, "pretrain output")?;
        let to = move_aside(plan, &plan.pretrained, "pretrained")?;
        drop(lock);
        sum.moved_aside.push((plan.pretrained.clone(), to));
    }
    let mut args = vec!["pretrain".to_string()];
    args.extend(config_args(&plan.config_file, &plan.pretrain_sets));
    args.extend([
        "--out".into(),
        plan.pretrained.display().to_string(),
        "--quiet".into(),
    ]);
    let logs = ex.logs();
    let job = Job {
        name: "pretrain".into(),
        commands: vec![os(&args)],
        stdout: logs.join("pretrain.stdout.log"),
        stderr: logs.join("pretrain.stderr.log"),
        progress: None,
        writes: None,
    };
    ex.say(&format!(
        "pretrained: making {} ({} executor)",
        plan.pretrained.display(),
        ex.kind
    ));
    let o = ex.run(std::slice::from_ref(&job), "pretrain")?;
    if !(o[0].ok && plan.pretrained_complete()) {
        let detail = if o[0].ok {
            "exited 0 but left no complete checkpoint and tare".to_string()
        } else {
            o[0].detail.clone()
        };
        return Err(CampaignError::Run {
            op: "campaign pretrain",
            reason: format!(
                "{detail}; last lines of {}:\n{}",
                job.stderr.display(),
                exec::log_tail(&job.stderr, TAIL_LINES)
            ),
        });
    }
    sum.pretrained_made = true;
    Ok(())
}

/// The job that starts or resumes run `r`, or `None` when it is finished. The campaign's own
/// writes into the run directory (moving a dead start aside, the label) happen under its lock.
fn run_job(ex: &Executor, r: &RunPlan, sum: &mut Summary) -> Result<Option<Job>> {
    let plan = ex.plan;
    let state = plan::run_state(r)?;
    if state == RunState::Finished {
        sum.already_finished.push(r.name.clone());
        return Ok(None);
    }
    let mut lock = DirLock::take(&r.dir, RUN_LOCK_FILE, "run directory")?;
    let state = if state == RunState::NoCheckpoint {
        let to = move_aside(plan, &r.dir, &r.name)?;
        sum.moved_aside.push((r.dir.clone(), to));
        lock = DirLock::take(&r.dir, RUN_LOCK_FILE, "run directory")?;
        RunState::New
    } else {
        state
    };
    plan::write_run_label(plan, r)?;
    drop(lock);
    let args = if state == RunState::New {
        sum.started.push(r.name.clone());
        let mut a = vec!["train".to_string()];
        a.extend(config_args(&plan.config_file, &r.sets));
        a.extend([
            "--pretrained".into(),
            plan.pretrained.display().to_string(),
            "--out".into(),
            r.dir.display().to_string(),
            "--quiet".into(),
        ]);
        a
    } else {
        sum.resumed.push(r.name.clone());
        vec![
            "train".into(),
            "--resume".into(),
            r.dir.display().to_string(),
            "--quiet".into(),
        ]
    };
    Ok(Some(Job {
        name: r.name.clone(),
        commands: vec![os(&args)],
        stdout: r.dir.join("stdout.log"),
        stderr: r.dir.join("stderr.log"),
        progress: Some((r.dir.clone(), r.config.run.iterations)),
        writes: Some(r.dir.clone()),
    }))
}

/// Starts or resumes every unfinished run; returns the runs finished at the end.
fn runs_phase<'p>(ex: &Executor<'p>, sum: &mut Summary) -> Result<Vec<&'p RunPlan>> {
    let plan = ex.plan;
    let mut jobs = Vec::new();
    let mut job_runs = Vec::new();
    for (i, r) in plan.runs.iter().enumerate() {
        if let Some(job) = run_job(ex, r, sum)? {
            jobs.push(job);
            job_runs.push(i);
        }
    }
    ex.say(&format!(
        "runs: {} of {} finished already; {} to start, {} to resume ({} executor{})",
        sum.already_finished.len(),
        plan.runs.len(),
        sum.started.len(),
        sum.resumed.len(),
        ex.kind,
        if ex.kind == "local" {
            format!(", {} at once", ex.jobs)
        } else {
            String::new()
        }
    ));
    let outcomes = ex.run(&jobs, "runs")?;
    // Every run judged once now (judging verifies its newest checkpoint): failures, finished
    // runs and repeat scans all read these states.
    let states = plan
        .runs
        .iter()
        .map(plan::run_state)
        .collect::<Result<Vec<_>>>()?;
    for ((o, job), &i) in outcomes.iter().zip(&jobs).zip(&job_runs) {
        match &states[i] {
            RunState::Finished if o.ok => {}
            st => {
                let detail = if o.ok {
                    format!("exited 0 but the run is not finished ({st:?})")
                } else {
                    o.detail.clone()
                };
                sum.failures.push(failure(o, &job.stderr, detail));
            }
        }
    }
    let finished: Vec<&RunPlan> = plan
        .runs
        .iter()
        .zip(&states)
        .filter(|(_, st)| **st == RunState::Finished)
        .map(|(r, _)| r)
        .collect();
    sum.finished = finished.iter().map(|r| r.name.clone()).collect();
    Ok(finished)
}

/// Takes the repeat scans that are missing, one job per owner (a run or the pretrained weights).
fn repeats_phase(ex: &Executor, finished: &[&RunPlan], sum: &mut Summary) -> Result<()> {
    let pending = plan::missing_repeats(ex.plan, finished);
    let mut owners: Vec<String> = pending.iter().map(|p| p.owner.clone()).collect();
    owners.dedup();
    let logs = ex.logs();
    let jobs: Vec<Job> = owners
        .iter()
        .map(|owner| Job {
            name: format!("repeats {owner}"),
            commands: pending
                .iter()
                .filter(|p| &p.owner == owner)
                .map(|p| {
                    os(&[
                        "eval".into(),
                        "--ckpt".into(),
                        p.ckpt.display().to_string(),
                        "--out".into(),
                        p.out.display().to_string(),
                        "--noise-seed".into(),
                        p.noise_seed.to_string(),
                        "--kind".into(),
                        "repeat".into(),
                        "--quiet".into(),
                    ])
                })
                .collect(),
            stdout: logs.join(format!("repeats-{owner}.stdout.log")),
            stderr: logs.join(format!("repeats-{owner}.stderr.log")),
            progress: None,
            writes: None,
        })
        .collect();
    if !pending.is_empty() {
        ex.say(&format!(
            "repeat scans: {} to take over {} checkpoints",
            pending.len(),
            jobs.len()
        ));
    }
    let outcomes = ex.run(&jobs, "repeat scans")?;
    for (o, job) in outcomes.iter().zip(&jobs) {
        if !o.ok {
            sum.failures.push(failure(o, &job.stderr, o.detail.clone()));
        }
    }
    let still = plan::missing_repeats(ex.plan, finished);
    sum.repeats_taken = pending.len().saturating_sub(still.len());
    Ok(())
}

impl Summary {
    /// Lines for people, ending with each failure's log tail.
    pub fn to_text(&self) -> String {
        let mut o = format!(
            "campaign: {}/{} runs finished ({} already, {} started, {} resumed); {} repeat scans \
             taken; pretrained {}; {:.0} s\n",
            self.finished.len(),
            self.runs_total,
            self.already_finished.len(),
            self.started.len(),
            self.resumed.len(),
            self.repeats_taken,
            if self.pretrained_made {
                "made"
            } else {
                "reused"
            },
            self.seconds
        );
        for (from, to) in &self.moved_aside {
            o.push_str(&format!(
                "moved aside (no complete checkpoint): {} -> {}\n",
                from.display(),
                to.display()
            ));
        }
        for f in &self.failures {
            o.push_str(&format!(
                "\nFAILED {}: {}\n--- last lines of {} ---\n{}\n",
                f.name,
                f.detail,
                f.log.display(),
                f.tail
            ));
        }
        o
    }
}
