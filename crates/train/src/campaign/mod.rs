//! Campaigns (SPEC §9): arms × seeds over one suite and one pretrained policy, each run an
//! independent `flowgate train` process, on a local process pool or as a Slurm job array.
//!
//! [`file`] reads the campaign file; [`plan`] resolves it and judges what is on disk; [`run`]
//! makes the pretrained policy and its tare once, starts or resumes every unfinished run, then
//! takes the repeat scans, through [`exec`] (local) or [`slurm`]. Running a campaign again redoes
//! nothing that finished. The report is assembled by the caller (the CLI), which can also reach
//! the checkpoint instruments.

pub mod exec;
pub mod families;
pub mod file;
pub mod plan;
pub mod slurm;

use std::ffi::OsString;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

pub use exec::{Job, JobOutcome};
pub use file::CampaignFile;
pub use plan::{Plan, RunPlan, RunState};

use crate::error::{Result, TrainError};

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

/// Holds `<output>/.campaign.lock` while a campaign runs, so two invocations never drive the
/// same runs at once. A lock left by a process that no longer exists is taken over.
pub struct Lock {
    path: PathBuf,
}

impl Lock {
    pub fn take(out: &Path) -> Result<Lock> {
        std::fs::create_dir_all(out).map_err(TrainError::io(out))?;
        let path = out.join(".campaign.lock");
        let host = std::fs::read_to_string("/etc/hostname")
            .map(|s| s.trim().to_string())
            .unwrap_or_default();
        for _ in 0..2 {
            match std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&path)
            {
                Ok(mut f) => {
                    writeln!(f, "{} {host}", std::process::id()).map_err(TrainError::io(&path))?;
                    return Ok(Lock { path });
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    let text = std::fs::read_to_string(&path).unwrap_or_default();
                    let mut it = text.split_whitespace();
                    let pid = it.next().and_then(|p| p.parse::<u32>().ok());
                    let lock_host = it.next().unwrap_or("");
                    let alive = match pid {
                        Some(p) => lock_host != host || Path::new(&format!("/proc/{p}")).exists(),
                        None => false,
                    };
                    if alive {
                        return Err(TrainError::File {
                            path: path.clone(),
                            reason: format!(
                                "another campaign (pid {} on {}) is running in this output \
                                 directory; wait for it, or remove the lock if it is gone",
                                pid.map_or("?".into(), |p| p.to_string()),
                                if lock_host.is_empty() { "?" } else { lock_host }
                            ),
                        });
                    }
                    std::fs::remove_file(&path).map_err(TrainError::io(&path))?;
                }
                Err(e) => return Err(TrainError::Io { path, source: e }),
            }
        }
        Err(TrainError::File {
            path,
            reason: "could not take the campaign lock".into(),
        })
    }
}

impl Drop for Lock {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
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

/// Moves a directory whose start died before writing anything resumable into `<output>/attic/`.
fn move_aside(plan: &Plan, dir: &Path, name: &str) -> Result<PathBuf> {
    let attic = plan.out.join("attic");
    std::fs::create_dir_all(&attic).map_err(TrainError::io(&attic))?;
    let mut n = 1;
    let to = loop {
        let c = attic.join(format!("{name}.{n}"));
        if !c.exists() {
            break c;
        }
        n += 1;
    };
    std::fs::rename(dir, &to).map_err(TrainError::io(dir))?;
    Ok(to)
}

struct Executor<'a> {
    plan: &'a Plan,
    kind: String,
    jobs: usize,
    bin: PathBuf,
    show: bool,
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
                let cwd = std::env::current_dir().map_err(TrainError::io("."))?;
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
                )
            }
            _ => exec::run_local(jobs, self.jobs, &self.bin, phase, self.show),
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

/// Runs (or continues) a campaign: the pretrained policy, every run, the repeat scans.
pub fn run(plan: &Plan, opts: &Options) -> Result<Summary> {
    let start = Instant::now();
    let kind = opts
        .executor
        .clone()
        .unwrap_or_else(|| plan.file.executor.kind.clone());
    if kind != "local" && kind != "slurm" {
        return Err(TrainError::config(
            "--executor",
            format!("must be local or slurm, got {kind:?}"),
        ));
    }
    let jobs = opts.jobs.unwrap_or(plan.file.executor.jobs);
    if jobs == 0 {
        return Err(TrainError::config("--jobs", "must be at least 1"));
    }
    let _lock = Lock::take(&plan.out)?;
    let ex = Executor {
        plan,
        kind,
        jobs,
        bin: opts.bin.clone(),
        show: opts.show,
    };
    let logs = plan.out.join("logs");
    let mut sum = Summary {
        runs_total: plan.runs.len(),
        ..Summary::default()
    };
    let say = |m: &str| {
        if opts.show {
            eprintln!("{m}");
        }
    };

    // 1. The pretrained policy and its tare, once.
    if plan.pretrained_complete() {
        say(&format!(
            "pretrained: {} is complete",
            plan.pretrained.display()
        ));
    } else if !plan.make_pretrained {
        return Err(TrainError::File {
            path: plan.pretrained.clone(),
            reason: "pretrained.path does not hold a complete pretrain output (ckpt/iter_000000 \
                     and scans/iter_000000.json)"
                .into(),
        });
    } else {
        if plan.pretrained.exists() {
            let to = move_aside(plan, &plan.pretrained, "pretrained")?;
            sum.moved_aside.push((plan.pretrained.clone(), to));
        }
        let mut args = vec!["pretrain".to_string()];
        args.extend(config_args(&plan.config_file, &plan.pretrain_sets));
        args.extend([
            "--out".into(),
            plan.pretrained.display().to_string(),
            "--quiet".into(),
        ]);
        let job = Job {
            name: "pretrain".into(),
            commands: vec![os(&args)],
            stdout: logs.join("pretrain.stdout.log"),
            stderr: logs.join("pretrain.stderr.log"),
            progress: None,
        };
        say(&format!(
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
            return Err(TrainError::Run {
                op: "campaign pretrain",
                reason: format!(
                    "{detail}; last lines of {}:\n{}",
                    job.stderr.display(),
                    exec::log_tail(&job.stderr, TAIL_LINES)
                ),
            });
        }
        sum.pretrained_made = true;
    }

    // 2. Every run that is not finished: start or resume.
    let mut jobs_runs = Vec::new();
    let mut job_runs = Vec::new();
    for (i, r) in plan.runs.iter().enumerate() {
        let state = plan::run_state(r)?;
        let state = if state == RunState::NoCheckpoint {
            let to = move_aside(plan, &r.dir, &r.name)?;
            sum.moved_aside.push((r.dir.clone(), to));
            RunState::New
        } else {
            state
        };
        let args = match state {
            RunState::Finished => {
                sum.already_finished.push(r.name.clone());
                continue;
            }
            RunState::New => {
                std::fs::create_dir_all(&r.dir).map_err(TrainError::io(&r.dir))?;
                plan::write_run_label(plan, r)?;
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
            }
            RunState::Partial(_) => {
                plan::write_run_label(plan, r)?;
                sum.resumed.push(r.name.clone());
                vec![
                    "train".into(),
                    "--resume".into(),
                    r.dir.display().to_string(),
                    "--quiet".into(),
                ]
            }
            RunState::NoCheckpoint => unreachable!("moved aside above"),
        };
        jobs_runs.push(Job {
            name: r.name.clone(),
            commands: vec![os(&args)],
            stdout: r.dir.join("stdout.log"),
            stderr: r.dir.join("stderr.log"),
            progress: Some((r.dir.clone(), r.config.run.iterations)),
        });
        job_runs.push(i);
    }
    say(&format!(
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
    let outcomes = ex.run(&jobs_runs, "runs")?;
    // Every run judged once now (judging verifies its newest checkpoint): failures, finished
    // runs and repeat scans all read these states.
    let states = plan
        .runs
        .iter()
        .map(plan::run_state)
        .collect::<Result<Vec<_>>>()?;
    for ((o, job), &i) in outcomes.iter().zip(&jobs_runs).zip(&job_runs) {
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

    // 3. Repeat scans of the final checkpoints and of the BC weights.
    let pending = plan::missing_repeats(plan, &finished);
    let mut owners: Vec<String> = pending.iter().map(|p| p.owner.clone()).collect();
    owners.dedup();
    let jobs_rep: Vec<Job> = owners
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
        })
        .collect();
    if !pending.is_empty() {
        say(&format!(
            "repeat scans: {} to take over {} checkpoints",
            pending.len(),
            jobs_rep.len()
        ));
    }
    let outcomes = ex.run(&jobs_rep, "repeat scans")?;
    for (o, job) in outcomes.iter().zip(&jobs_rep) {
        if !o.ok {
            sum.failures.push(failure(o, &job.stderr, o.detail.clone()));
        }
    }
    let still = plan::missing_repeats(plan, &finished);
    sum.repeats_taken = pending.len().saturating_sub(still.len());
    sum.seconds = start.elapsed().as_secs_f64();
    Ok(sum)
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
