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

use super::plan::logged_iterations;
use crate::error::{Result, TrainError};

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
        std::fs::create_dir_all(d).map_err(TrainError::io(d))?;
    }
    OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .map_err(TrainError::io(path))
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
            .map_err(TrainError::io(&job.stderr))?;
    }
    Command::new(bin)
        .args(args)
        .stdin(Stdio::null())
        .stdout(out)
        .stderr(err)
        .spawn()
        .map_err(|e| TrainError::Run {
            op: "campaign",
            reason: format!("starting {}: {e}", command_line(bin, args)),
        })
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
/// `phase` names the progress bar (`runs`, `repeat scans`).
pub fn run_local(
    jobs: &[Job],
    parallel: usize,
    bin: &Path,
    phase: &str,
    show: bool,
) -> Result<Vec<JobOutcome>> {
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
    let line = ProgressStyle::with_template("  {spinner} {msg}  [{elapsed}]").expect("template");
    let say = |m: String| {
        if show {
            mp.suspend(|| eprintln!("{m}"));
        }
    };
    let mut outcomes: Vec<Option<JobOutcome>> = vec![None; jobs.len()];
    let mut next = 0;
    let mut running: Vec<Running> = Vec::new();
    let mut done = 0usize;
    while done < jobs.len() {
        while running.len() < parallel.max(1) && next < jobs.len() {
            let job = &jobs[next];
            let bar = mp.add(ProgressBar::new_spinner());
            bar.set_style(line.clone());
            bar.set_message(bar_message(job));
            match spawn(bin, job, 0) {
                Ok(child) => running.push(Running {
                    index: next,
                    step: 0,
                    child,
                    started: Instant::now(),
                    bar,
                }),
                Err(e) => {
                    bar.finish_and_clear();
                    outcomes[next] = Some(JobOutcome {
                        name: job.name.clone(),
                        ok: false,
                        detail: e.to_string(),
                        seconds: 0.0,
                    });
                    done += 1;
                    total.inc(1);
                }
            }
            next += 1;
        }
        std::thread::sleep(Duration::from_millis(250));
        let mut i = 0;
        while i < running.len() {
            let r = &mut running[i];
            let job = &jobs[r.index];
            r.bar.set_message(bar_message(job));
            r.bar.tick();
            let status = r.child.try_wait().map_err(|e| TrainError::Run {
                op: "campaign",
                reason: format!("waiting for {}: {e}", job.name),
            })?;
            let Some(status) = status else {
                i += 1;
                continue;
            };
            let n = job.commands.len();
            if status.success() && r.step + 1 < n {
                r.step += 1;
                match spawn(bin, job, r.step) {
                    Ok(c) => {
                        r.child = c;
                        i += 1;
                        continue;
                    }
                    Err(e) => {
                        let r = running.remove(i);
                        r.bar.finish_and_clear();
                        outcomes[r.index] = Some(JobOutcome {
                            name: job.name.clone(),
                            ok: false,
                            detail: e.to_string(),
                            seconds: r.started.elapsed().as_secs_f64(),
                        });
                        done += 1;
                        total.inc(1);
                        continue;
                    }
                }
            }
            let r = running.remove(i);
            r.bar.finish_and_clear();
            let secs = r.started.elapsed().as_secs_f64();
            let detail = if status.success() {
                "exit status 0".to_string()
            } else {
                format!("{status} in command {} of {n}", r.step + 1)
            };
            done += 1;
            total.inc(1);
            say(format!(
                "[{done}/{}] {} {} after {secs:.0} s",
                jobs.len(),
                job.name,
                if status.success() { "ended" } else { "FAILED" },
            ));
            outcomes[r.index] = Some(JobOutcome {
                name: job.name.clone(),
                ok: status.success(),
                detail,
                seconds: secs,
            });
        }
    }
    total.finish_and_clear();
    Ok(outcomes
        .into_iter()
        .map(|o| o.expect("every job ends"))
        .collect())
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
        };
        let jobs = vec![
            job("ok", &["-c", "echo hello"]),
            job("bad", &["-c", "echo broken >&2; exit 3"]),
            job("ok2", &["-c", "true"]),
        ];
        let out = run_local(&jobs, 2, Path::new("/bin/sh"), "test", false).unwrap();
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
