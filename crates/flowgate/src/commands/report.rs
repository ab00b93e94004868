//! `flowgate report RUNS... --out DIR`: the campaign report (docs/campaigns.md). Every table and
//! figure comes from `measure::report`; this module adds the arm labels, read from each run
//! directory's `campaign.json` or its configuration.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Args;
use measure::input::{load, Dataset, LoadOptions};
use measure::report::stage::Staged;
use measure::report::{build, Document, ReportOptions};

#[derive(Args, Debug)]
pub struct ReportArgs {
    /// Run directories, directories of runs (a campaign's `runs/`), campaign directories; add the
    /// pretrained directory to include its repeat scans
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
    /// Report directory (report.md, report.html, PNG figures)
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    #[arg(long)]
    pub title: Option<String>,
    /// Complete canonical scans in the pooled window
    #[arg(long, default_value_t = 5)]
    pub window: usize,
    /// Episodes per task a complete scan must have (default: each scan's protocol)
    #[arg(long)]
    pub episodes_per_task: Option<usize>,
    /// A run enters the seed-level tests only if its last complete scan is at or past this
    /// iteration (default: the runs' configured run.iterations)
    #[arg(long, value_name = "N")]
    pub target_iteration: Option<u64>,
    /// Add the "Return families" section (return curves, half-tare level, owner table, both
    /// screening readings against F) for benchmarks scored by episode return
    #[arg(long)]
    pub returns: bool,
}

/// The report's files, for the caller to print.
pub struct Written {
    pub dir: PathBuf,
    pub figures: Vec<String>,
    pub runs: usize,
}

fn read_json(p: &Path) -> Option<serde_json::Value> {
    serde_json::from_slice(&std::fs::read(p).ok()?).ok()
}

/// Arm labels: a campaign's own (`campaign.json` in the run directory), else from the stored
/// configuration — the arm kind, with the σ of a fixed arm other than 0.25 (`F0.15`) and, when the
/// inputs mix precision regimes, the regime (`K-fp32-master`).
pub fn labels(ds: &Dataset) -> BTreeMap<String, String> {
    let mut derived: Vec<(String, String, String)> = Vec::new();
    let mut out = BTreeMap::new();
    for r in &ds.runs {
        let Some(dir) = &r.dir else { continue };
        if let Some(arm) = read_json(&dir.join(campaign::plan::RUN_LABEL_FILE))
            .and_then(|v| v.get("arm").and_then(|a| a.as_str()).map(str::to_string))
        {
            out.insert(r.name.clone(), arm);
            continue;
        }
        let Ok(info) = train::rundir::read_info(dir) else {
            continue;
        };
        if info.kind != train::rundir::RunKind::Train {
            continue;
        }
        let arm = &info.config.arm;
        let mut label = arm.kind.as_str().to_string();
        if arm.kind == train::config::ArmKind::F && (arm.fixed_sigma - 0.25).abs() > 1e-12 {
            label = format!("F{}", arm.fixed_sigma);
        }
        derived.push((r.name.clone(), label, info.config.precision.as_str().into()));
    }
    let mut regimes: Vec<&str> = derived.iter().map(|d| d.2.as_str()).collect();
    regimes.sort();
    regimes.dedup();
    for (run, label, precision) in &derived {
        let l = if regimes.len() > 1 {
            format!("{label}-{precision}")
        } else {
            label.clone()
        };
        out.insert(run.clone(), l);
    }
    out
}

/// Builds and writes the whole report from `inputs` into `out`.
pub fn write_report(
    inputs: &[PathBuf],
    out: &Path,
    mut opts: ReportOptions,
    episodes_per_task: Option<usize>,
    extra_labels: &BTreeMap<String, String>,
    base: Option<&Path>,
) -> Result<Written> {
    let ds = load(inputs, &LoadOptions { episodes_per_task }).context("reading the inputs")?;
    let mut l = labels(&ds);
    l.extend(extra_labels.iter().map(|(a, b)| (a.clone(), b.clone())));
    opts.labels = l;
    // Everything is written into a stage and moved into `out` once complete: a failed report
    // leaves the previous one intact, and no empty `out` where there was none.
    let stage = Staged::new(out)?;
    let (mut doc, computed): (Document, _) =
        build(&ds, &opts, stage.dir()).context("computing the report")?;
    // Name files relative to the base directory (a campaign's output root, else the current
    // directory), so that a report committed elsewhere names no path of this machine.
    let base = match base {
        Some(b) => b.to_path_buf(),
        None => std::env::current_dir().context("reading the current directory")?,
    };
    doc.replace_text(&format!("{}/", base.display()), "");
    doc.write(stage.dir()).context("writing the report")?;
    stage.publish().context("writing the report")?;
    Ok(Written {
        dir: out.to_path_buf(),
        figures: doc.figures().iter().map(|s| s.to_string()).collect(),
        runs: computed.collapse.runs.len(),
    })
}

pub fn report(a: ReportArgs) -> Result<()> {
    let opts = ReportOptions {
        title: a.title.unwrap_or_else(|| "flowgate report".into()),
        window: a.window,
        target: a
            .target_iteration
            .map(|n| measure::target::Target::given(n, "--target-iteration")),
        returns: a.returns,
        ..ReportOptions::default()
    };
    let w = write_report(
        &a.inputs,
        &a.out,
        opts,
        a.episodes_per_task,
        &BTreeMap::new(),
        None,
    )?;
    println!(
        "report of {} runs written to {} (report.md, report.html, {} figures: {})",
        w.runs,
        w.dir.display(),
        w.figures.len(),
        w.figures.join(", ")
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use measure::input::Run;

    fn run(root: &Path, name: &str, config: Option<serde_json::Value>, label: Option<&str>) -> Run {
        let dir = root.join(name);
        std::fs::create_dir_all(&dir).unwrap();
        if let Some(c) = config {
            let v = serde_json::json!({"kind": "train", "config": c});
            std::fs::write(dir.join("config.json"), v.to_string()).unwrap();
        }
        if let Some(l) = label {
            let v = serde_json::json!({"format": "flowgate.campaign-run/1", "arm": l});
            std::fs::write(dir.join("campaign.json"), v.to_string()).unwrap();
        }
        Run {
            name: name.into(),
            arm: "F".into(),
            seed: 1,
            dir: Some(dir),
            scans: Vec::new(),
        }
    }

    fn cfg(kind: &str, sigma: f64, precision: &str) -> serde_json::Value {
        serde_json::json!({"arm": {"kind": kind, "fixed_sigma": sigma}, "precision": precision})
    }

    #[test]
    fn labels_prefer_the_campaign_then_derive_sigma_and_mixed_precision() {
        let d = tempfile::tempdir().unwrap();
        let ds = Dataset {
            runs: vec![
                run(d.path(), "a", Some(cfg("F", 0.25, "fp32")), None),
                run(d.path(), "b", Some(cfg("F", 0.15, "fp32")), None),
                run(d.path(), "c", Some(cfg("K", 0.25, "fp32")), Some("K-table")),
                run(d.path(), "pre", None, None),
            ],
            skipped: Vec::new(),
        };
        let l = labels(&ds);
        assert_eq!(l["a"], "F");
        assert_eq!(l["b"], "F0.15");
        assert_eq!(l["c"], "K-table");
        assert!(!l.contains_key("pre"));
        let mut ds2 = ds.clone();
        ds2.runs.push(run(
            d.path(),
            "m",
            Some(cfg("K", 0.25, "fp32-master")),
            None,
        ));
        let l = labels(&ds2);
        assert_eq!(
            (l["a"].as_str(), l["m"].as_str()),
            ("F-fp32", "K-fp32-master")
        );
    }
}
