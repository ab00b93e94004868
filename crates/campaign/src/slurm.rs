//! The Slurm executor: the pending jobs of a phase become ONE `sbatch --array` job whose generated
//! batch script maps `SLURM_ARRAY_TASK_ID` to a job's `flowgate` commands; the campaign waits with
//! `squeue`, then reads each task's exit status from a file the script writes (no `sacct` or
//! accounting database needed). Nothing finished is resubmitted, because the campaign only hands
//! pending jobs to this executor, and a job array still queued from an earlier invocation is waited
//! for instead of submitted twice.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use crate::exec::{command_line, shell_quote, Job, JobOutcome};
use crate::file::SlurmSection;
use train::stop::StopSignal;

use crate::error::{CampaignError, Result};
use train::rundir;

/// What was submitted for a phase, kept in `<output>/slurm/<phase>.submitted.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Submitted {
    pub job_id: String,
    pub script: PathBuf,
    /// Job names in array-index order.
    pub jobs: Vec<String>,
}

fn run_err(op: &'static str, reason: String) -> CampaignError {
    CampaignError::Run { op, reason }
}

/// Runs the task in its own process group and waits for it. Slurm's early warning (`sbatch
/// --signal=B:TERM@SECONDS`, docs/campaigns.md) and `scancel --batch` signal only the batch
/// shell, which would otherwise die at once and end the job under a run still writing: the shell
/// passes the signal on to the task's group (the run stops at its next safe point) and waits,
/// again after each interruption of `wait`, until the task has ended.
const FORWARD_AND_WAIT: &str = "trap 'kill -TERM -- -\"$child\" 2>/dev/null' TERM INT
set -m
task \"$SLURM_ARRAY_TASK_ID\" &
child=$!
set +m
wait \"$child\"
rc=$?
while kill -0 \"$child\" 2>/dev/null; do
  wait \"$child\"
  rc=$?
done
";

/// The batch script for `jobs`: `#SBATCH` lines from the campaign, then a `case` over the array
/// index. Each task appends its output to the job's own logs and writes its exit status to
/// `<status_dir>/<array job id>_<index>.rc`.
pub fn batch_script(
    jobs: &[Job],
    s: &SlurmSection,
    bin: &Path,
    job_name: &str,
    slurm_dir: &Path,
    workdir: &Path,
) -> String {
    let mut out = String::from("#!/bin/bash\n");
    out.push_str(&format!("#SBATCH --job-name={}\n", shell_quote(job_name)));
    let range = match s.max_parallel {
        Some(k) => format!("0-{}%{k}", jobs.len().saturating_sub(1)),
        None => format!("0-{}", jobs.len().saturating_sub(1)),
    };
    out.push_str(&format!("#SBATCH --array={range}\n"));
    out.push_str(&format!(
        "#SBATCH --output={}\n",
        slurm_dir.join(format!("{job_name}_%A_%a.out")).display()
    ));
    for (flag, v) in [
        ("partition", &s.partition),
        ("account", &s.account),
        ("time", &s.time),
        ("mem", &s.mem),
    ] {
        if let Some(v) = v {
            out.push_str(&format!("#SBATCH --{flag}={v}\n"));
        }
    }
    if let Some(c) = s.cpus_per_task {
        out.push_str(&format!("#SBATCH --cpus-per-task={c}\n"));
    }
    for a in &s.extra_args {
        out.push_str(&format!("#SBATCH {a}\n"));
    }
    out.push_str("set -u\n");
    out.push_str(&format!(
        "cd {} || exit 1\n",
        shell_quote(&workdir.to_string_lossy())
    ));
    // The task's subshell defers a signal until its command ends, so that it outlives the run
    // and reports the run's own status.
    out.push_str("task() {\n  trap : TERM INT\n  case \"$1\" in\n");
    for (i, j) in jobs.iter().enumerate() {
        let cmds: Vec<String> = j
            .commands
            .iter()
            .map(|c| {
                format!(
                    "{} >>{} 2>>{}",
                    command_line(bin, c),
                    shell_quote(&j.stdout.to_string_lossy()),
                    shell_quote(&j.stderr.to_string_lossy())
                )
            })
            .collect();
        out.push_str(&format!(
            "    {i}) # {}\n      mkdir -p {} && {} ;;\n",
            j.name,
            shell_quote(
                &j.stderr
                    .parent()
                    .unwrap_or(Path::new("."))
                    .to_string_lossy()
            ),
            cmds.join(" &&\n        ")
        ));
    }
    out.push_str("    *) echo \"no task $1 in this array\" >&2; return 2 ;;\n  esac\n}\n");
    out.push_str(FORWARD_AND_WAIT);
    out.push_str(&format!(
        "echo \"$rc\" > {}/\"${{SLURM_ARRAY_JOB_ID}}_${{SLURM_ARRAY_TASK_ID}}.rc\"\nexit \"$rc\"\n",
        shell_quote(&slurm_dir.to_string_lossy())
    ));
    out
}

/// Whether `squeue` still lists any task of the job. An unknown job id (purged after it ended)
/// counts as gone.
pub fn in_queue(job_id: &str) -> Result<bool> {
    let o = Command::new("squeue")
        .args(["-h", "-j", job_id, "-o", "%i"])
        .output()
        .map_err(|e| run_err("squeue", format!("cannot run squeue: {e}")))?;
    if !o.status.success() {
        let err = String::from_utf8_lossy(&o.stderr);
        if err.contains("Invalid job id") {
            return Ok(false);
        }
        return Err(run_err(
            "squeue",
            format!("squeue -j {job_id} failed: {}", err.trim()),
        ));
    }
    Ok(!String::from_utf8_lossy(&o.stdout).trim().is_empty())
}

/// `sacct`'s state of each array task, where accounting is configured (else empty).
fn sacct_states(job_id: &str) -> Vec<(String, String)> {
    let Ok(o) = Command::new("sacct")
        .args(["-n", "-P", "-X", "-j", job_id, "-o", "JobID,State"])
        .output()
    else {
        return Vec::new();
    };
    if !o.status.success() {
        return Vec::new();
    }
    String::from_utf8_lossy(&o.stdout)
        .lines()
        .filter_map(|l| l.split_once('|'))
        .map(|(a, b)| (a.to_string(), b.to_string()))
        .collect()
}

/// The exit-status file the batch script writes for array task `index`.
fn rc_path(slurm_dir: &Path, job_id: &str, index: usize) -> PathBuf {
    slurm_dir.join(format!("{job_id}_{index}.rc"))
}

fn submitted_path(slurm_dir: &Path, phase: &str) -> PathBuf {
    slurm_dir.join(format!("{phase}.submitted.json"))
}

/// Where and under which names a phase is submitted.
#[derive(Debug, Clone, Copy)]
pub struct Phase<'a> {
    /// Campaign name (part of the Slurm job name).
    pub campaign: &'a str,
    /// `pretrain`, `runs` or `repeat scans`.
    pub phase: &'a str,
    /// `<output>/slurm`: scripts, submission records, task output and exit-status files.
    pub slurm_dir: &'a Path,
    /// The directory the batch script `cd`s into.
    pub workdir: &'a Path,
}

/// Submits `jobs` as one array (or finds the array an earlier invocation left queued for the
/// same jobs), waits until it leaves the queue, and returns one outcome per job. A stop request
/// ends the wait, not the array: it keeps running on the cluster, and running the campaign again
/// waits for it.
pub fn run_slurm(
    jobs: &[Job],
    s: &SlurmSection,
    bin: &Path,
    at: Phase<'_>,
    show: bool,
    stop: &StopSignal,
) -> Result<Vec<JobOutcome>> {
    std::fs::create_dir_all(at.slurm_dir).map_err(CampaignError::io(at.slurm_dir))?;
    let sub = submit_or_find(jobs, s, bin, &at, show)?;
    let start = Instant::now();
    wait_for(&sub, jobs, s, &at, show, stop)?;
    outcomes(&sub, jobs, &at, start.elapsed().as_secs_f64())
}

/// The array's Slurm job name (also in its task output files' names).
fn job_name(at: &Phase<'_>) -> String {
    format!("flowgate-{}-{}", at.campaign, at.phase.replace(' ', "-"))
}

/// The array of `jobs`: one an earlier invocation submitted and that is still queued, or a new
/// submission, recorded in `<phase>.submitted.json`.
fn submit_or_find(
    jobs: &[Job],
    s: &SlurmSection,
    bin: &Path,
    at: &Phase<'_>,
    show: bool,
) -> Result<Submitted> {
    let Phase {
        phase,
        slurm_dir,
        workdir,
        ..
    } = *at;
    let job_name = job_name(at);
    let names: Vec<String> = jobs.iter().map(|j| j.name.clone()).collect();
    let record = submitted_path(slurm_dir, phase);
    let previous: Option<Submitted> = rundir::read_json(&record).ok();
    if let Some(p) = previous {
        if p.jobs == names && in_queue(&p.job_id)? {
            if show {
                eprintln!(
                    "slurm: array job {} for these {} {phase} jobs is still queued; waiting for it",
                    p.job_id,
                    names.len()
                );
            }
            return Ok(p);
        }
    }
    let script = slurm_dir.join(format!("{}.sbatch", phase.replace(' ', "-")));
    let text = batch_script(jobs, s, bin, &job_name, slurm_dir, workdir);
    ckpt::atomic_write(&script, text.as_bytes())?;
    let o = Command::new("sbatch")
        .arg("--parsable")
        .arg(&script)
        .output()
        .map_err(|e| run_err("sbatch", format!("cannot run sbatch: {e}")))?;
    if !o.status.success() {
        return Err(run_err(
            "sbatch",
            format!(
                "sbatch {} failed ({}): {}",
                script.display(),
                o.status,
                String::from_utf8_lossy(&o.stderr).trim()
            ),
        ));
    }
    let out = String::from_utf8_lossy(&o.stdout);
    let job_id = out
        .trim()
        .split(';')
        .next()
        .filter(|x| !x.is_empty() && x.chars().all(|c| c.is_ascii_digit()))
        .ok_or_else(|| {
            run_err(
                "sbatch",
                format!("unexpected output of sbatch --parsable: {out:?}"),
            )
        })?
        .to_string();
    let sub = Submitted {
        job_id,
        script,
        jobs: names,
    };
    rundir::write_json(&record, &sub)?;
    if show {
        eprintln!(
            "slurm: submitted {} jobs of phase {phase} as array job {} ({})",
            sub.jobs.len(),
            sub.job_id,
            sub.script.display()
        );
    }
    Ok(sub)
}

/// Waits until the array leaves the queue, reporting progress every minute.
fn wait_for(
    sub: &Submitted,
    jobs: &[Job],
    s: &SlurmSection,
    at: &Phase<'_>,
    show: bool,
    stop: &StopSignal,
) -> Result<()> {
    let start = Instant::now();
    let mut last_report = 0u64;
    while in_queue(&sub.job_id)? {
        // One-second naps, so that a stop request is seen at once.
        for _ in 0..s.poll_seconds.max(1) {
            if let Some(signal) = stop.requested() {
                return Err(CampaignError::Stopped {
                    signal,
                    detail: format!(
                        "no longer waiting for array job {} ({}), which keeps running on the \
                         cluster (`scancel {}` stops it); run the campaign again to wait for it",
                        sub.job_id, at.phase, sub.job_id
                    ),
                });
            }
            std::thread::sleep(Duration::from_secs(1));
        }
        let el = start.elapsed().as_secs();
        if show && el >= last_report + 60 {
            last_report = el;
            report_progress(sub, jobs, at, el);
        }
    }
    Ok(())
}

fn report_progress(sub: &Submitted, jobs: &[Job], at: &Phase<'_>, el: u64) {
    let ended = (0..jobs.len())
        .filter(|&i| rc_path(at.slurm_dir, &sub.job_id, i).exists())
        .count();
    let progress: Vec<String> = jobs
        .iter()
        .filter_map(|j| {
            j.progress.as_ref().map(|(dir, target)| {
                format!(
                    "{} {}/{target}",
                    j.name,
                    crate::plan::logged_iterations(dir).min(*target)
                )
            })
        })
        .collect();
    eprintln!(
        "slurm: job {}: {ended}/{} {} tasks ended after {el} s{}{}",
        sub.job_id,
        jobs.len(),
        at.phase,
        if progress.is_empty() { "" } else { "; " },
        progress.join(", ")
    );
}

/// Each job's outcome, from the exit-status file its array task wrote (or `sacct`'s state).
fn outcomes(sub: &Submitted, jobs: &[Job], at: &Phase<'_>, secs: f64) -> Result<Vec<JobOutcome>> {
    let (slurm_dir, job_name) = (at.slurm_dir, job_name(at));
    let states = sacct_states(&sub.job_id);
    Ok(jobs
        .iter()
        .enumerate()
        .map(|(i, j)| {
            let rc_file = rc_path(slurm_dir, &sub.job_id, i);
            let (ok, detail) = match std::fs::read_to_string(&rc_file) {
                Ok(t) if t.trim() == "0" => (true, "exit status 0".into()),
                Ok(t) => (false, format!("exit status {} (array task {i})", t.trim())),
                Err(_) => {
                    let id = format!("{}_{i}", sub.job_id);
                    let state = states
                        .iter()
                        .find(|(a, _)| *a == id)
                        .map(|(_, st)| format!(", sacct state {st}"))
                        .unwrap_or_default();
                    (
                        false,
                        format!(
                            "array task {id} wrote no exit status (cancelled, out of time or a \
                             node failure{state}); see {}",
                            slurm_dir
                                .join(format!("{job_name}_{}_{i}.out", sub.job_id))
                                .display()
                        ),
                    )
                }
            };
            JobOutcome {
                name: j.name.clone(),
                ok,
                detail,
                seconds: secs,
            }
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::ffi::OsString;

    #[test]
    fn batch_script_maps_array_indices_to_jobs_with_the_campaign_resources() {
        let jobs: Vec<Job> = ["a", "b"]
            .iter()
            .map(|n| Job {
                name: format!("run {n}"),
                commands: vec![vec![
                    OsString::from("train"),
                    OsString::from("--set"),
                    OsString::from(format!("x=[1, {n}]")),
                ]],
                stdout: PathBuf::from(format!("/shared/runs/{n}/stdout.log")),
                stderr: PathBuf::from(format!("/shared/runs/{n}/stderr.log")),
                progress: None,
                writes: None,
            })
            .collect();
        let s = SlurmSection {
            partition: Some("gpu".into()),
            account: Some("lab".into()),
            time: Some("04:00:00".into()),
            cpus_per_task: Some(4),
            mem: Some("16G".into()),
            max_parallel: Some(2),
            extra_args: vec!["--qos=high".into()],
            ..SlurmSection::default()
        };
        let t = batch_script(
            &jobs,
            &s,
            Path::new("/opt/flowgate"),
            "flowgate-c-runs",
            Path::new("/shared/slurm"),
            Path::new("/shared"),
        );
        for want in [
            "#SBATCH --array=0-1%2\n",
            "#SBATCH --partition=gpu\n",
            "#SBATCH --account=lab\n",
            "#SBATCH --time=04:00:00\n",
            "#SBATCH --mem=16G\n",
            "#SBATCH --cpus-per-task=4\n",
            "#SBATCH --qos=high\n",
            "#SBATCH --output=/shared/slurm/flowgate-c-runs_%A_%a.out\n",
            "    1) # run b\n",
            "/opt/flowgate train --set 'x=[1, b]' >>/shared/runs/b/stdout.log 2>>/shared/runs/b/stderr.log",
            "echo \"$rc\" > /shared/slurm/\"${SLURM_ARRAY_JOB_ID}_${SLURM_ARRAY_TASK_ID}.rc\"",
        ] {
            assert!(t.contains(want), "missing {want:?} in\n{t}");
        }
    }

    /// A stand-in for `flowgate train`: records its start and any SIGTERM, takes a moment to
    /// stop (as a run finishing its iteration does) and exits 143, or 0 after `steps` ticks.
    fn fake_run(dir: &Path, steps: usize) -> PathBuf {
        let bin = dir.join("fake-flowgate");
        let log = dir.join("events");
        std::fs::write(
            &bin,
            format!(
                "#!/bin/bash\ntrap 'echo term >> {l}; sleep 0.5; echo stopped >> {l}; exit 143' TERM\n\
                 echo start >> {l}\nfor i in $(seq {steps}); do sleep 0.1; done\nexit 0\n",
                l = log.display()
            ),
        )
        .unwrap();
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&bin, std::fs::Permissions::from_mode(0o755)).unwrap();
        bin
    }

    fn two_command_job(dir: &Path) -> Job {
        Job {
            name: "run a".into(),
            commands: vec![vec!["train".into()], vec!["train".into()]],
            stdout: dir.join("a/stdout.log"),
            stderr: dir.join("a/stderr.log"),
            progress: None,
            writes: None,
        }
    }

    fn run_script(dir: &Path, steps: usize, signal_after: Option<f64>) -> (i32, String, String) {
        let bin = fake_run(dir, steps);
        let script = batch_script(
            &[two_command_job(dir)],
            &SlurmSection::default(),
            &bin,
            "t",
            dir,
            dir,
        );
        let path = dir.join("t.sbatch");
        std::fs::write(&path, script).unwrap();
        let mut child = std::process::Command::new("bash")
            .arg(&path)
            .env("SLURM_ARRAY_TASK_ID", "0")
            .env("SLURM_ARRAY_JOB_ID", "7")
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        if let Some(s) = signal_after {
            std::thread::sleep(std::time::Duration::from_secs_f64(s));
            // What `--signal=B:TERM@…` does: SIGTERM to the batch shell alone.
            let st = std::process::Command::new("kill")
                .args(["-TERM", &child.id().to_string()])
                .status()
                .unwrap();
            assert!(st.success());
        }
        let code = child.wait().unwrap().code().unwrap_or(-1);
        let rc = std::fs::read_to_string(dir.join("7_0.rc")).unwrap_or_default();
        let events = std::fs::read_to_string(dir.join("events")).unwrap_or_default();
        (code, rc, events)
    }

    #[test]
    fn sigterm_to_the_batch_shell_reaches_the_run_and_the_shell_waits_for_its_status() {
        let dir = tempfile::tempdir().unwrap();
        let (code, rc, events) = run_script(dir.path(), 100, Some(1.0));
        // The run got the signal once, finished stopping, and its status is the task's; the
        // job's second command never started.
        assert_eq!(events, "start\nterm\nstopped\n");
        assert_eq!(rc.trim(), "143");
        assert_eq!(code, 143);
    }

    #[test]
    fn without_a_signal_the_batch_script_runs_every_command_and_records_success() {
        let dir = tempfile::tempdir().unwrap();
        let (code, rc, events) = run_script(dir.path(), 2, None);
        assert_eq!(events, "start\nstart\n");
        assert_eq!(rc.trim(), "0");
        assert_eq!(code, 0);
    }
}
