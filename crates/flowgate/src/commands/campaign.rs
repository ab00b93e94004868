//! `flowgate campaign FILE | --preset NAME [--executor local|slurm] [--jobs N]`: runs a campaign
//! (library code in the `campaign` crate) and ends with its report. Exits non-zero when any run or
//! repeat scan failed, after reporting what did finish.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::PathBuf;

use ::campaign::{plan, CampaignFile, Plan, RunState};
use anyhow::{bail, Context, Result};
use clap::Args;
use measure::report::ReportOptions;

#[derive(Args, Debug)]
pub struct CampaignArgs {
    /// Campaign file (TOML; see docs/campaigns.md)
    #[arg(required_unless_present = "preset", conflicts_with = "preset")]
    pub file: Option<PathBuf>,
    /// A shipped campaign by name: quick or paper
    #[arg(long)]
    pub preset: Option<String>,
    /// Where the processes run (default: the file's executor.kind)
    #[arg(long, value_parser = ["local", "slurm"])]
    pub executor: Option<String>,
    /// Local processes at once (default: the file's executor.jobs)
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Output root (default: the file's `output`, relative to the current directory)
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Print what is done and what would run, and exit
    #[arg(long)]
    pub plan: bool,
    /// No progress bars
    #[arg(long)]
    pub quiet: bool,
}

fn print_plan(p: &Plan) -> Result<()> {
    let mut o = format!(
        "campaign {} → {}\npretrained: {} ({})\n",
        p.file.name,
        p.out.display(),
        p.pretrained.display(),
        if p.pretrained_complete() {
            "complete"
        } else if p.make_pretrained {
            "to make"
        } else {
            "MISSING"
        }
    );
    let mut t = measure::table::Table::new(&["run", "arm", "seed", "iterations", "state"]);
    for r in &p.runs {
        let st = match plan::run_state(r)? {
            RunState::New => "to start".to_string(),
            RunState::Partial(i) => format!("to resume from {i}"),
            RunState::Finished => "finished".into(),
            RunState::NoCheckpoint => "to restart (no complete checkpoint)".into(),
        };
        t.row(vec![
            r.name.clone(),
            r.arm.clone(),
            r.seed.to_string(),
            r.config.run.iterations.to_string(),
            st,
        ]);
    }
    o.push_str(&t.render());
    o.push_str(&format!(
        "repeat scans pending now: {}\n",
        plan::pending_repeats(p)?.len()
    ));
    std::io::stdout()
        .write_all(o.as_bytes())
        .context("writing to stdout")
}

/// Marks an invocation's start in `<output>/timings.jsonl`, so one that is killed before it ends
/// is still counted (as interrupted, its wall time unknown) instead of vanishing from the total.
fn record_start(p: &Plan) -> Result<u64> {
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    append_timing(
        p,
        serde_json::json!({"event": "start", "started_unix": now}),
    )?;
    Ok(now)
}

fn append_timing(p: &Plan, line: serde_json::Value) -> Result<String> {
    std::fs::create_dir_all(&p.out).with_context(|| format!("creating {}", p.out.display()))?;
    let path = p.out.join("timings.jsonl");
    let mut text = std::fs::read_to_string(&path).unwrap_or_default();
    text.push_str(&format!("{line}\n"));
    ckpt::atomic_write(&path, text.as_bytes())?;
    Ok(text)
}

/// Appends this invocation's wall time to `<output>/timings.jsonl` and returns the totals.
fn record_time(
    p: &Plan,
    s: &::campaign::Summary,
    executor: &str,
    started_unix: u64,
) -> Result<Timings> {
    let text = append_timing(
        p,
        serde_json::json!({
            "event": "end",
            "started_unix": started_unix,
            "seconds": s.seconds,
            "executor": executor,
            "started": s.started,
            "resumed": s.resumed,
            "pretrained_made": s.pretrained_made,
            "repeats_taken": s.repeats_taken,
            "failures": s.failures.len(),
        }),
    )?;
    Ok(Timings::parse(&text))
}

/// What `timings.jsonl` says about the campaign's invocations.
#[derive(Debug, PartialEq)]
struct Timings {
    /// Summed wall time of the invocations that ended.
    seconds: f64,
    ended: usize,
    /// Invocations that wrote a start line and never their end line (killed).
    interrupted: usize,
}

impl Timings {
    fn parse(text: &str) -> Timings {
        let lines: Vec<serde_json::Value> = text
            .lines()
            .filter_map(|l| serde_json::from_str(l).ok())
            .collect();
        let ended_starts: std::collections::BTreeSet<u64> = lines
            .iter()
            .filter(|v| v["event"] != "start")
            .filter_map(|v| v["started_unix"].as_u64())
            .collect();
        let mut t = Timings {
            seconds: 0.0,
            ended: 0,
            interrupted: 0,
        };
        for v in &lines {
            if v["event"] == "start" {
                if !v["started_unix"]
                    .as_u64()
                    .is_some_and(|s| ended_starts.contains(&s))
                {
                    t.interrupted += 1;
                }
            } else if v["event"] == "aborted" {
                continue;
            } else if let Some(x) = v["seconds"].as_f64() {
                t.seconds += x;
                t.ended += 1;
            }
        }
        t
    }

    fn describe(&self) -> String {
        let mut s = format!(
            "wall time {:.0} s over {} invocation(s) of `flowgate campaign`",
            self.seconds, self.ended
        );
        if self.interrupted > 0 {
            s.push_str(&format!(
                ", plus {} interrupted invocation(s) whose wall time is not recorded",
                self.interrupted
            ));
        }
        s
    }
}

/// The campaign's report: every run (of every family) and the pretrained weights' repeat scans,
/// labelled by arm, in the file's arm order, with where the runs came from and the wall time so
/// far. A campaign with families adds the return-valued section.
fn campaign_report(
    file: &CampaignFile,
    plans: &[Plan],
    summaries: &[::campaign::Summary],
    timings: &Timings,
    origin: &str,
    executor: &str,
) -> Result<super::report::Written> {
    let plan = &plans[0];
    let returns = !file.families.is_empty();
    let runs: Vec<&::campaign::RunPlan> = plans.iter().flat_map(|p| &p.runs).collect();
    let labels: BTreeMap<String, String> = runs
        .iter()
        .map(|r| (r.name.clone(), r.arm.clone()))
        .collect();
    let finished: usize = summaries.iter().map(|s| s.finished.len()).sum();
    let seconds: f64 = summaries.iter().map(|s| s.seconds).sum();
    let mut notes = vec![
        format!("campaign `{}` from {origin}", plan.file.name),
        format!(
            "{} runs ({finished} finished), {} iterations each, a canonical scan every {}; repeat-scan \
             noise seeds {:?}",
            runs.len(),
            plan.file.iterations,
            plan.file.scan_every,
            plan.file.repeats.noise_seeds
        ),
        format!(
            "{} (this one {seconds:.0} s, {executor} executor; `timings.jsonl` in the output root)",
            timings.describe(),
        ),
    ];
    if returns {
        notes.push(format!(
            "families: {}",
            file.families
                .iter()
                .map(|f| format!("{} ({})", f.name, f.suite))
                .collect::<Vec<_>>()
                .join(", ")
        ));
    }
    let opts = ReportOptions {
        title: format!("flowgate campaign `{}`", plan.file.name),
        arm_order: plan.file.arms.iter().map(|a| a.name.clone()).collect(),
        notes,
        // Seed-level counts include only runs that reached the campaign's iterations.
        target: Some(measure::target::Target::given(
            plan.file.iterations,
            "the campaign's iterations",
        )),
        returns,
        ..ReportOptions::default()
    };
    let mut inputs = vec![plan.runs_dir()];
    for p in plans {
        if p.pretrained.join("scans").is_dir() {
            inputs.push(p.pretrained.clone());
        }
    }
    super::report::write_report(
        &inputs,
        &plan.report_dir(),
        opts,
        None,
        &labels,
        Some(&plan.out),
    )
}

/// Runs one plan (a campaign, or one family of it) and records its invocation in
/// `timings.jsonl`. A stop signal ends the process here, once every child has stopped.
fn run_plan(
    plan: &Plan,
    a: &CampaignArgs,
    bin: &std::path::Path,
    stop: &train::stop::StopSignal,
    executor: &str,
) -> Result<(::campaign::Summary, Timings)> {
    let started_unix = record_start(plan)?;
    let summary = ::campaign::run(
        plan,
        &::campaign::Options {
            executor: a.executor.clone(),
            jobs: a.jobs,
            bin: bin.to_path_buf(),
            show: !a.quiet,
            stop: stop.clone(),
        },
    );
    let summary = match summary {
        Ok(s) => s,
        Err(::campaign::CampaignError::Stopped { signal, detail }) => {
            // Stopped, every process waited for: an interrupted invocation, counted as such.
            eprintln!("campaign stopped by {}: {detail}", signal.name());
            std::process::exit(signal.exit_code());
        }
        Err(e) => {
            // Refused before or during its work (a held lock, a config conflict): not a killed run.
            let _ = append_timing(
                plan,
                serde_json::json!({"event": "aborted", "started_unix": started_unix}),
            );
            return Err(e.into());
        }
    };
    let timings = record_time(plan, &summary, executor, started_unix)?;
    Ok((summary, timings))
}

pub fn run(a: CampaignArgs) -> Result<()> {
    let (file, dir, origin) = match (&a.file, &a.preset) {
        (Some(f), _) => (
            CampaignFile::read(f)?,
            f.parent().map(|d| d.to_path_buf()),
            f.display().to_string(),
        ),
        (None, Some(name)) => (CampaignFile::preset(name)?, None, format!("preset {name}")),
        (None, None) => bail!("give a campaign FILE or --preset NAME"),
    };
    // A campaign with [[families]] runs as one one-suite campaign per family, sharing the output
    // root and one report (campaign::families).
    let plans = ::campaign::families::expand(&file)
        .into_iter()
        .map(|f| Plan::new(f, dir.as_deref(), a.out.as_deref()))
        .collect::<std::result::Result<Vec<_>, _>>()?;
    if a.plan {
        return plans.iter().try_for_each(print_plan);
    }
    let bin = std::env::current_exe().context("locating the flowgate executable")?;
    // A SIGTERM or SIGINT from here on stops the running processes at their next safe point and
    // waits for them; a second one ends the campaign at once (its processes die with it).
    let stop =
        train::stop::StopSignal::install().context("installing the SIGTERM/SIGINT handlers")?;
    let executor = a
        .executor
        .clone()
        .unwrap_or_else(|| plans[0].file.executor.kind.clone());
    let mut summaries = Vec::new();
    let mut timings = None;
    for plan in &plans {
        let (summary, t) = run_plan(plan, &a, &bin, &stop, &executor)?;
        if let Some(f) = &plan.file.family {
            println!("family {f}:");
        }
        print!("{}", summary.to_text());
        summaries.push(summary);
        timings = Some(t);
    }
    let timings = timings.expect("a campaign has at least one plan");
    let report = campaign_report(&file, &plans, &summaries, &timings, &origin, &executor);
    match &report {
        Ok(w) => println!(
            "report: {} and report.html ({} figures)",
            w.dir.join("report.md").display(),
            w.figures.len()
        ),
        Err(e) => eprintln!("error: the report could not be made: {e:#}"),
    }
    let failures: Vec<&str> = summaries
        .iter()
        .flat_map(|s| &s.failures)
        .map(|f| f.name.as_str())
        .collect();
    if !failures.is_empty() {
        bail!(
            "{} of the campaign's jobs failed: {}",
            failures.len(),
            failures.join(", ")
        );
    }
    report.map(|_| ())
}

#[cfg(test)]
mod tests {
    use super::Timings;

    #[test]
    fn a_killed_invocation_is_counted_as_interrupted_not_dropped() {
        let text = concat!(
            "{\"seconds\":100.0,\"executor\":\"local\"}\n", // written before start lines existed
            "{\"event\":\"start\",\"started_unix\":10}\n",  // killed: no end line
            "{\"event\":\"start\",\"started_unix\":20}\n",
            "{\"event\":\"end\",\"started_unix\":20,\"seconds\":5.5}\n",
            "{\"event\":\"start\",\"started_unix\":30}\n", // refused (lock held)
            "{\"event\":\"aborted\",\"started_unix\":30}\n",
        );
        let t = Timings::parse(text);
        assert_eq!(
            t,
            Timings {
                seconds: 105.5,
                ended: 2,
                interrupted: 1
            }
        );
        assert_eq!(
            t.describe(),
            "wall time 106 s over 2 invocation(s) of `flowgate campaign`, plus 1 interrupted \
             invocation(s) whose wall time is not recorded"
        );
    }
}
