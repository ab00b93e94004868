//! Jobs and the local executor: each job is one or more `flowgate` processes run in order, with
//! stdout and stderr appended to files of its own; a pool runs up to N jobs at once and shows
//! overall progress (jobs done/total, and each running run's iteration from its `log.jsonl`).

use std::ffi::OsString;
use std::fs::OpenOptions;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};

use train::lock::{DirLock, RUN_LOCK_FILE};
use train::stop::StopSignal;

use crate::error::{CampaignError, Result};
use crate::plan::logged_iterations;

/// One unit of work for an executor.
#[derive(Debug, Clone)]
pub struct Job {
    /// Shown in progress and reports (a run name, `pretrain`, `repeats F_s1337`).
    pub name: String,
    /// Argument lists of the `flowgate` processes to run one after the other; a failure stops
    /// the job.
    pub commands: Vec<Vec<OsString>>,
    pub stdout: PathBuf,
    pub stderr: PathBuf,
    /// A run directory and its target iteration, for progress.
    pub progress: Option<(PathBuf, u64)>,
    /// The run directory the job's processes write (its logs are there too): the campaign holds
    /// its lock while it writes the logs' headers, then lets the process take it.
    pub writes: Option<PathBuf>,
}

/// How a job ended.
#[derive(Debug, Clone, PartialEq)]
pub struct JobOutcome {
    pub name: String,
    /// Exit status 0 for every command.
    pub ok: bool,
    /// What happened (`exit status 1 in command 1 of 2`, `no exit status: …`).
    pub detail: String,
    pub seconds: f64,
}

/// The last `n` lines of a text file (or why it cannot be read).
pub fn log_tail(path: &Path, n: usize) -> String {
    match std::fs::read(path) {
        Ok(b) => {
            let t = String::from_utf8_lossy(&b);
            let lines: Vec<&str> = t.lines().collect();
            lines[lines.len().saturating_sub(n)..].join("\n")
        }
        Err(e) => format!("({} cannot be read: {e})", path.display()),
    }
}

/// Shell-quotes one word for a POSIX shell.
pub fn shell_quote(s: &str) -> String {
    if !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_./=:,+@%".contains(c))
    {
        return s.to_string();
    }
    format!("'{}'", s.replace('\'', "'\\''"))
}

/// A command line for logs and scripts.
pub fn command_line(bin: &Path, args: &[OsString]) -> String {
    std::iter::once(shell_quote(&bin.to_string_lossy()))
        .chain(args.iter().map(|a| shell_quote(&a.to_string_lossy())))
        .collect::<Vec<_>>()
        .join(" ")
}

fn open_append(path: &Path) -> Result<std::fs::File> {
    if let Some(d) = path.parent() {
        std::fs::create_dir_all(d).map_err(CampaignError::io(d))?;
    }
    OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(CampaignError::io(path))
}

struct Running {
    index: usize,
    step: usize,
    child: Child,
    started: Instant,
    bar: ProgressBar,
}

fn spawn(bin: &Path, job: &Job, step: usize) -> Result<Child> {
    let args = &job.commands[step];
    let lock = match &job.writes {
        Some(dir) => Some(DirLock::take(dir, RUN_LOCK_FILE, "run directory")?),
        None => None,
    };
    let mut out = open_append(&job.stdout)?;
    let mut err = open_append(&job.stderr)?;
    // A header in both logs, so that a resumed run's history reads in order.
    let header = format!(
        "=== flowgate campaign: {} (command {} of {})\n",
        command_line(bin, args),
        step + 1,
        job.commands.len()
    );
    for f in [&mut out, &mut err] {
        f.write_all(header.as_bytes())
            .map_err(CampaignError::io(&job.stderr))?;
    }
    drop(lock);
    let mut cmd = Command::new(bin);
    cmd.args(args).stdin(Stdio::null()).stdout(out).stderr(err);
    dies_with_the_campaign(&mut cmd);
    cmd.spawn().map_err(|e| CampaignError::Run {
        op: "campaign",
        reason: format!("starting {}: {e}", command_line(bin, args)),
    })
}

/// A child in its own process group (so the campaign can signal it and whatever it starts, and a
/// terminal's Ctrl-C reaches only the campaign, which stops the children in order), killed by
/// the kernel when the campaign dies however it dies (`PR_SET_PDEATHSIG` on Linux). SIGKILL loses
/// nothing: a run resumes bit-exactly from its newest checkpoint, and its lock dies with it.
fn dies_with_the_campaign(cmd: &mut Command) {
    use std::os::unix::process::CommandExt;
    cmd.process_group(0);
    #[cfg(target_os = "linux")]
    {
        let parent = std::process::id() as libc::pid_t;
        // SAFETY: between fork and exec the closure calls only prctl and getppid, which are
        // async-signal-safe, and allocates nothing.
        unsafe {
            cmd.pre_exec(move || {
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                // The campaign died before the prctl took effect: no signal will come.
                if libc::getppid() != parent {
                    return Err(std::io::Error::from_raw_os_error(libc::ESRCH));
                }
                Ok(())
            });
        }
    }
}

/// Asks a child's whole process group to stop (SIGTERM: a `flowgate train` stops at its next
/// safe point).
fn ask_to_stop(child: &Child) {
    // SAFETY: kill has no memory-safety preconditions; a group that is gone gives ESRCH.
    unsafe {
        libc::kill(-(child.id() as libc::pid_t), libc::SIGTERM);
    }
}

fn bar_message(job: &Job) -> String {
    match &job.progress {
        Some((dir, target)) => format!(
            "{}  iteration {}/{}",
            job.name,
            logged_iterations(dir).min(*target),
            target
        ),
        None => job.name.clone(),
    }
}

/// Runs `jobs` with at most `parallel` at once; returns one outcome per job, in job order.
/// `phase` names the progress bar (`runs`, `repeat scans`). When `stop` is set, every running
/// process group gets SIGTERM, nothing new starts, and once the running ones have ended the
/// result is [`CampaignError::Stopped`].
pub fn run_local(
    jobs: &[Job],
    parallel: usize,
    bin: &Path,
    phase: &str,
    show: bool,
    stop: &StopSignal,
) -> Result<Vec<JobOutcome>> {
    let mut pool = Pool::new(jobs, bin, phase, show);
    let mut stopping = None;
    while pool.done < jobs.len() {
        if stopping.is_none() {
            if let Some(sig) = stop.requested() {
                pool.say(format!(
                    "{}: stopping {} running process(es) at their next safe point (a second \
                     signal stops them at once)",
                    sig.name(),
                    pool.running.len()
                ));
                pool.running.iter().for_each(|r| ask_to_stop(&r.child));
                stopping = Some(sig);
            }
        }
        if stopping.is_none() {
            while pool.running.len() < parallel.max(1) && pool.next < jobs.len() {
                pool.start_next();
            }
        } else if pool.running.is_empty() {
            break;
        }
        std::thread::sleep(Duration::from_millis(250));
        pool.poll(stopping.is_none())?;
    }
    pool.total.finish_and_clear();
    if let Some(signal) = stopping {
        return Err(CampaignError::Stopped {
            signal,
            detail: format!(
                "{phase}: {} of {} job(s) ended, the rest stopped or not started; run the \
                 campaign again to continue",
                pool.outcomes.iter().filter(|o| o.is_some()).count(),
                jobs.len()
            ),
        });
    }
    Ok(pool
        .outcomes
        .into_iter()
        .map(|o| o.expect("every job ends"))
        .collect())
}

/// The local pool's state: the jobs, what runs, what ended.
struct Pool<'a> {
    jobs: &'a [Job],
    bin: &'a Path,
    show: bool,
    mp: MultiProgress,
    total: ProgressBar,
    line: ProgressStyle,
    outcomes: Vec<Option<JobOutcome>>,
    next: usize,
    running: Vec<Running>,
    done: usize,
}

impl<'a> Pool<'a> {
    fn new(jobs: &'a [Job], bin: &'a Path, phase: &str, show: bool) -> Pool<'a> {
        let mp = MultiProgress::with_draw_target(if show {
            ProgressDrawTarget::stderr()
        } else {
            ProgressDrawTarget::hidden()
        });
        let total = mp.add(ProgressBar::new(jobs.len() as u64));
        total.set_style(
            ProgressStyle::with_template(&format!(
                "{phase} {{bar:30}} {{pos}}/{{len}} done  [{{elapsed}}]"
            ))
            .expect("template"),
        );
        Pool {
            jobs,
            bin,
            show,
            mp,
            total,
            line: ProgressStyle::with_template("  {spinner} {msg}  [{elapsed}]").expect("template"),
            outcomes: vec![None; jobs.len()],
            next: 0,
            running: Vec::new(),
            done: 0,
        }
    }

    fn say(&self, m: String) {
        if self.show {
            self.mp.suspend(|| eprintln!("{m}"));
        }
    }

    fn end(&mut self, index: usize, ok: bool, detail: String, seconds: f64) {
        self.outcomes[index] = Some(JobOutcome {
            name: self.jobs[index].name.clone(),
            ok,
            detail,
            seconds,
        });
        self.done += 1;
        self.total.inc(1);
    }

    /// Starts the next job's first command.
    fn start_next(&mut self) {
        let (index, job) = (self.next, &self.jobs[self.next]);
        self.next += 1;
        let bar = self.mp.add(ProgressBar::new_spinner());
        bar.set_style(self.line.clone());
        bar.set_message(bar_message(job));
        match spawn(self.bin, job, 0) {
            Ok(child) => self.running.push(Running {
                index,
                step: 0,
                child,
                started: Instant::now(),
                bar,
            }),
            Err(e) => {
                bar.finish_and_clear();
                self.end(index, false, e.to_string(), 0.0);
            }
        }
    }

    /// Reaps the processes that ended; a job whose command succeeded goes on with its next
    /// command when `go_on`.
    fn poll(&mut self, go_on: bool) -> Result<()> {
        let mut i = 0;
        while i < self.running.len() {
            let r = &mut self.running[i];
            let job = &self.jobs[r.index];
            r.bar.set_message(bar_message(job));
            r.bar.tick();
            let status = r.child.try_wait().map_err(|e| CampaignError::Run {
                op: "campaign",
                reason: format!("waiting for {}: {e}", job.name),
            })?;
            let Some(status) = status else {
                i += 1;
                continue;
            };
            let n = job.commands.len();
            if status.success() && r.step + 1 < n && go_on {
                r.step += 1;
                match spawn(self.bin, job, r.step) {
                    Ok(c) => {
                        r.child = c;
                        i += 1;
                    }
                    Err(e) => {
                        let r = self.running.remove(i);
                        r.bar.finish_and_clear();
                        self.end(
                            r.index,
                            false,
                            e.to_string(),
                            r.started.elapsed().as_secs_f64(),
                        );
                    }
                }
                continue;
            }
            let r = self.running.remove(i);
            r.bar.finish_and_clear();
            let secs = r.started.elapsed().as_secs_f64();
            let ok = status.success() && r.step + 1 == n;
            let detail = if ok {
                "exit status 0".to_string()
            } else if status.success() {
                format!("stopped after command {} of {n}", r.step + 1)
            } else {
                format!("{status} in command {} of {n}", r.step + 1)
            };
            self.say(format!(
                "[{}/{}] {} {} after {secs:.0} s",
                self.done + 1,
                self.jobs.len(),
                job.name,
                if ok { "ended" } else { "FAILED" },
            ));
            self.end(r.index, ok, detail, secs);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shell_quote_leaves_plain_words_and_quotes_the_rest() {
        assert_eq!(shell_quote("arm.kind=F"), "arm.kind=F");
        assert_eq!(
            shell_quote("policy.value_hidden=[64, 32]"),
            "'policy.value_hidden=[64, 32]'"
        );
        assert_eq!(shell_quote("it's"), "'it'\\''s'");
        assert_eq!(shell_quote(""), "''");
    }

    #[test]
    fn local_pool_runs_every_job_and_reports_failures() {
        let d = tempfile::tempdir().unwrap();
        let job = |name: &str, args: &[&str]| Job {
            name: name.into(),
            commands: vec![args.iter().map(OsString::from).collect()],
            stdout: d.path().join(format!("{name}.out")),
            stderr: d.path().join(format!("{name}.err")),
            progress: None,
            writes: None,
        };
        let jobs = vec![
            job("ok", &["-c", "echo hello"]),
            job("bad", &["-c", "echo broken >&2; exit 3"]),
            job("ok2", &["-c", "true"]),
        ];
        let out = run_local(
            &jobs,
            2,
            Path::new("/bin/sh"),
            "test",
            false,
            &StopSignal::never(),
        )
        .unwrap();
        assert_eq!(
            out.iter().map(|o| o.ok).collect::<Vec<_>>(),
            [true, false, true]
        );
        assert!(out[1].detail.contains("3"), "{}", out[1].detail);
        assert!(log_tail(&d.path().join("bad.err"), 1).contains("broken"));
        assert!(std::fs::read_to_string(d.path().join("ok.out"))
            .unwrap()
            .contains("hello"));
    }
}
