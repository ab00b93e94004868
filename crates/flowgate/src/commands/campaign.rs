//! `flowgate campaign FILE | --preset NAME [--executor local|slurm] [--jobs N]`: runs a campaign
//! (library code in `train::campaign`) and ends with its report. Exits non-zero when any run or
//! repeat scan failed, after reporting what did finish.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::Args;
use measure::report::ReportOptions;
use train::campaign::{self, plan, CampaignFile, Plan, RunState};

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

/// Appends this invocation's wall time to `<output>/timings.jsonl` and returns the total.
fn record_time(p: &Plan, s: &campaign::Summary, executor: &str) -> Result<(f64, usize)> {
    let path = p.out.join("timings.jsonl");
    let mut text = std::fs::read_to_string(&path).unwrap_or_default();
    text.push_str(&format!(
        "{}\n",
        serde_json::json!({
            "seconds": s.seconds,
            "executor": executor,
            "started": s.started,
            "resumed": s.resumed,
            "pretrained_made": s.pretrained_made,
            "repeats_taken": s.repeats_taken,
            "failures": s.failures.len(),
        })
    ));
    ckpt::atomic_write(&path, text.as_bytes())?;
    let mut total = 0.0;
    let mut n = 0;
    for l in text.lines() {
        if let Some(x) = serde_json::from_str::<serde_json::Value>(l)
            .ok()
            .and_then(|v| v["seconds"].as_f64())
        {
            total += x;
            n += 1;
        }
    }
    Ok((total, n))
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
    let plan = Plan::new(file, dir.as_deref(), a.out.as_deref())?;
    if a.plan {
        return print_plan(&plan);
    }
    let bin = std::env::current_exe().context("locating the flowgate executable")?;
    let executor = a
        .executor
        .clone()
        .unwrap_or_else(|| plan.file.executor.kind.clone());
    let summary = campaign::run(
        &plan,
        &campaign::Options {
            executor: a.executor.clone(),
            jobs: a.jobs,
            bin,
            show: !a.quiet,
        },
    )?;
    let (total, invocations) = record_time(&plan, &summary, &executor)?;
    print!("{}", summary.to_text());
    let labels: BTreeMap<String, String> = plan
        .runs
        .iter()
        .map(|r| (r.name.clone(), r.arm.clone()))
        .collect();
    let notes = vec![
        format!("campaign `{}` from {origin}", plan.file.name),
        format!(
            "{} runs ({} finished), {} iterations each, a canonical scan every {}; repeat-scan \
             noise seeds {:?}",
            plan.runs.len(),
            summary.finished.len(),
            plan.file.iterations,
            plan.file.scan_every,
            plan.file.repeats.noise_seeds
        ),
        format!(
            "wall time {total:.0} s over {invocations} invocation(s) of `flowgate campaign` \
             (this one {:.0} s, {executor} executor; `timings.jsonl` in the output root)",
            summary.seconds
        ),
    ];
    let opts = ReportOptions {
        title: format!("flowgate campaign `{}`", plan.file.name),
        arm_order: plan.file.arms.iter().map(|a| a.name.clone()).collect(),
        notes,
        ..ReportOptions::default()
    };
    let mut inputs = vec![plan.runs_dir()];
    if plan.pretrained.join("scans").is_dir() {
        inputs.push(plan.pretrained.clone());
    }
    let report = super::report::write_report(
        &inputs,
        &plan.report_dir(),
        opts,
        None,
        &labels,
        Some(&plan.out),
    );
    match &report {
        Ok(w) => println!(
            "report: {} and report.html ({} figures)",
            w.dir.join("report.md").display(),
            w.figures.len()
        ),
        Err(e) => eprintln!("error: the report could not be made: {e:#}"),
    }
    if !summary.failures.is_empty() {
        bail!(
            "{} of the campaign's jobs failed: {}",
            summary.failures.len(),
            summary
                .failures
                .iter()
                .map(|f| f.name.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    report.map(|_| ())
}
