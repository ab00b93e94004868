//! `flowgate report RUNS... --out DIR`: the campaign report (docs/campaigns.md). The tables and
//! figures over scans and logs come from `measure::report`; this module adds the arm labels read
//! from the run directories and the parameter-movement table and figure, read from checkpoints
//! through `ckpt`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::Args;
use measure::input::{load, Dataset, LoadOptions};
use measure::report::stage::Staged;
use measure::report::{build, Document, ReportOptions, Section};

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
        if let Some(arm) = read_json(&dir.join(train::campaign::plan::RUN_LABEL_FILE))
            .and_then(|v| v.get("arm").and_then(|a| a.as_str()).map(str::to_string))
        {
            out.insert(r.name.clone(), arm);
            continue;
        }
        let Some(stored) = read_json(&dir.join("config.json")) else {
            continue;
        };
        let Some(cfg) = stored.get("config") else {
            continue;
        };
        if stored.get("kind") != Some(&serde_json::json!("train")) {
            continue;
        }
        let kind = cfg["arm"]["kind"].as_str().unwrap_or(&r.arm).to_string();
        let mut label = kind.clone();
        if kind == "F" {
            if let Some(s) = cfg["arm"]["fixed_sigma"].as_f64() {
                if (s - 0.25).abs() > 1e-12 {
                    label = format!("F{s}");
                }
            }
        }
        let precision = cfg["precision"].as_str().unwrap_or("").to_string();
        derived.push((r.name.clone(), label, precision));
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

/// Windows of two intervals between scanned checkpoints at the start, middle and end of a run
/// (the paper's 40-iteration windows at a 20-iteration cadence).
fn windows(kept: &[u64]) -> Vec<ckpt::Window> {
    let n = kept.len();
    let mut w: Vec<(u64, u64)> = match n {
        0 | 1 => Vec::new(),
        2 => vec![(kept[0], kept[1])],
        _ => {
            let m = (n / 2).clamp(1, n - 2);
            vec![
                (kept[0], kept[2]),
                (kept[m - 1], kept[m + 1]),
                (kept[n - 3], kept[n - 1]),
            ]
        }
    };
    w.dedup();
    w.into_iter()
        .map(|(start, end)| ckpt::Window { start, end })
        .collect()
}

/// Groups that are trained (everything but the frozen null control, the fixed normaliser and the
/// total row).
fn trained(name: &str) -> bool {
    !matches!(name, "frozen" | "norm" | "total")
}

/// The movement section: per run and window, relative Frobenius movement of each trained group,
/// the frozen control's bit-identical elements and the share of trained tensors left
/// bit-identical; plus a from-iteration-0 figure for the first run of each precision regime.
pub fn movement_section(
    ds: &Dataset,
    labels: &BTreeMap<String, String>,
    order: &[String],
    out: &Path,
) -> Result<Section> {
    let mut s = Section::new("Parameter movement");
    s.para(
        "Read from the sha256-verified checkpoints of each run (`flowgate ckpt movement`): per \
         window of two scan intervals (checkpoints kept without a scan are not window ends), the relative Frobenius movement ‖W1 − W0‖/‖W0‖ \
         of each trained group of tensors, the fraction of the frozen group's elements that are \
         bit-identical (the null control: it must read 100%), and the fraction of trained tensors \
         that did not change in any element. A window whose end is missing or fails verification \
         is listed as unmeasured, never as zero.",
    );
    let opts = ckpt::DiffOptions::default();
    let mut runs: Vec<(&measure::input::Run, String)> = ds
        .runs
        .iter()
        .filter(|r| {
            r.dir
                .as_ref()
                .is_some_and(|d| d.join("ckpt").is_dir() && d.join("log.jsonl").is_file())
        })
        .map(|r| (r, labels.get(&r.name).cloned().unwrap_or(r.arm.clone())))
        .collect();
    let key = |l: &str| order.iter().position(|o| o == l).unwrap_or(usize::MAX);
    runs.sort_by(|a, b| (key(&a.1), &a.1, a.0.seed).cmp(&(key(&b.1), &b.1, b.0.seed)));
    let mut group_names: Vec<String> = Vec::new();
    let mut measured = Vec::new();
    let mut unmeasured = Vec::new();
    let mut first_of_regime: BTreeMap<String, PathBuf> = BTreeMap::new();
    for (r, label) in &runs {
        let dir = r.dir.as_ref().expect("filtered");
        // Windows follow the scan cadence: checkpoints kept only for other reasons (e.g.
        // `run.extra_checkpoints`) would make one run's windows incomparable with another's.
        let scanned: std::collections::BTreeSet<u64> =
            r.scans.iter().map(|s| s.iteration).collect();
        let kept: Vec<u64> = ckpt::list_checkpoints(dir)?
            .into_iter()
            .map(|(i, _)| i)
            .filter(|i| scanned.contains(i))
            .collect();
        let rep = ckpt::movement(dir, &windows(&kept), &opts)
            .with_context(|| format!("movement of {}", dir.display()))?;
        for w in &rep.windows {
            match w {
                ckpt::movement::WindowResult::Measured { window, report } => {
                    let precision = ckpt::read_manifest(&ckpt::checkpoint_dir(dir, window.end))
                        .map(|m| m.precision)
                        .unwrap_or_else(|_| "?".into());
                    first_of_regime
                        .entry(precision.clone())
                        .or_insert_with(|| dir.clone());
                    for g in &report.groups {
                        if trained(&g.name) && g.tensors > 0 && !group_names.contains(&g.name) {
                            group_names.push(g.name.clone());
                        }
                    }
                    measured.push((
                        r.name.clone(),
                        label.clone(),
                        r.seed,
                        precision,
                        *window,
                        report.clone(),
                    ));
                }
                ckpt::movement::WindowResult::Unmeasured { window, reason } => {
                    unmeasured.push(format!(
                        "`{}` {}-{}: UNMEASURED: {reason}",
                        r.name, window.start, window.end
                    ))
                }
            }
        }
    }
    if measured.is_empty() && unmeasured.is_empty() {
        s.para("No run directory with checkpoints among the inputs.");
        return Ok(s);
    }
    let mut headers: Vec<String> = ["run", "arm", "seed", "precision", "window"]
        .iter()
        .map(|h| h.to_string())
        .collect();
    headers.extend(group_names.iter().map(|g| format!("{g} rel.")));
    headers.push("frozen ident. %".into());
    headers.push("trained tensors ident. %".into());
    let rows = measured
        .iter()
        .map(|(run, label, seed, precision, w, rep)| {
            let mut row = vec![
                run.clone(),
                label.clone(),
                seed.to_string(),
                precision.clone(),
                format!("{}-{}", w.start, w.end),
            ];
            for g in &group_names {
                row.push(
                    rep.group(g)
                        .map_or("—".into(), |x| measure::table::num(x.rel_frobenius, 5)),
                );
            }
            row.push(rep.group("frozen").map_or("—".into(), |x| {
                measure::table::num(x.identical_element_pct, 2)
            }));
            let (t, moved) = rep
                .groups
                .iter()
                .filter(|g| trained(&g.name))
                .fold((0u64, 0u64), |(t, m), g| {
                    (t + g.tensors, m + g.tensors_moved)
                });
            row.push(if t == 0 {
                "—".into()
            } else {
                format!("{:.1}", 100.0 * (t - moved) as f64 / t as f64)
            });
            row
        })
        .collect();
    s.table(&headers, rows);
    if !unmeasured.is_empty() {
        s.list(unmeasured);
    }
    for (precision, dir) in &first_of_regime {
        let rep = ckpt::movement_from(dir, 0, &opts)
            .with_context(|| format!("movement of {} from iteration 0", dir.display()))?;
        let name = dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let file = format!("movement_{name}.png");
        let notes = ckpt::plot::plot_from_base(&rep, &out.join(&file))
            .with_context(|| format!("drawing {file}"))?;
        s.figure(
            file,
            format!(
                "Relative Frobenius movement of each group of `{name}` ({precision}) from \
                 iteration 0 at every kept checkpoint, log axis. {}",
                notes.omitted_line()
            ),
        );
    }
    Ok(s)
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
    let mv = movement_section(&ds, &opts.labels, &opts.arm_order, stage.dir())?;
    // Before the list of excluded scans, which stays last.
    let at = doc.sections.len().saturating_sub(1);
    doc.sections.insert(at, mv);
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

    #[test]
    fn movement_windows_span_two_kept_intervals_at_start_middle_and_end() {
        let w = |k: &[u64]| {
            windows(k)
                .iter()
                .map(|w| (w.start, w.end))
                .collect::<Vec<_>>()
        };
        let paper: Vec<u64> = (0..=200).step_by(20).collect();
        assert_eq!(w(&paper), [(0, 40), (80, 120), (160, 200)]);
        assert_eq!(w(&[0, 4, 8, 12, 16, 20]), [(0, 8), (8, 16), (12, 20)]);
        assert_eq!(w(&[0, 2]), [(0, 2)]);
        assert!(w(&[0]).is_empty());
    }
}
