//! Noise allocation across tasks (paper appendix "Noise allocation across tasks: how
//! it was read").
//!
//! Reads `<run>/log.jsonl` through [`crate::log`]: of each [`crate::log::IterationLog`] it needs
//! `iteration`, `sigma_mean` and `sigma_per_task` (indexed like the scans' tasks), the fields
//! every trainer's log must have. Where a resumed run wrote several lines for one iteration the
//! last is kept; nothing is interpolated across a missing iteration, and coverage says how many
//! were present. Every mean is unweighted. The logged mean field and the per-task field are reported separately
//! and never averaged together; their gap is reported so a reader can see they agree.

use std::collections::BTreeMap;
use std::path::Path;

use serde::Serialize;

use crate::collapse::{notes_text, series, series_instrument, series_tasks};
use crate::error::{Error, Result};
use crate::input::{Dataset, Excluded, Run};
pub use crate::log::{read_log, Log, LogLine};
use crate::stats::spearman;
use crate::table::{num, Table};
use crate::tare::{TareUse, Tares};

fn field(path: &Path, line: usize, name: &str, reason: impl Into<String>) -> Error {
    Error::Field {
        path: path.to_path_buf(),
        field: format!("line {line}: {name}"),
        reason: reason.into(),
    }
}

/// One task's allocation.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TaskAllocation {
    pub index: usize,
    pub name: String,
    pub tare_rate: f64,
    /// Mean of the per-task field over the covered iterations.
    pub mean_sigma: f64,
}

/// A group of tasks by tare.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Group {
    pub tasks: Vec<String>,
    /// Unweighted mean of the tasks' mean σ.
    pub mean_sigma: f64,
}

/// Allocation readings of one run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunAllocation {
    pub run: String,
    pub arm: String,
    pub seed: u64,
    pub log: String,
    pub instrument: String,
    /// Iterations expected: 0..expected.
    pub expected: u64,
    /// Distinct iterations in 0..expected that have a line.
    pub present: u64,
    pub coverage: f64,
    /// Missing iterations as inclusive ranges.
    pub missing: Vec<(u64, u64)>,
    /// Lines at iterations ≥ expected (kept in the means, listed here).
    pub beyond_expected: Vec<u64>,
    pub superseded_lines: usize,
    /// Mean of the logged `sigma_mean` field over the kept lines.
    pub mean_sigma: f64,
    pub per_task: Vec<TaskAllocation>,
    /// Largest |sigma_mean − unweighted mean of sigma_per_task| on any one iteration.
    pub max_iteration_gap: f64,
    /// |mean_sigma − unweighted mean of the per-task means|.
    pub run_mean_gap: f64,
    /// The three lowest-tare tasks (fewer when the run has fewer than six tasks).
    pub lower: Group,
    pub higher: Group,
    /// Tasks in neither group.
    pub middle: Vec<String>,
    /// Spearman ρ of tare against per-task mean σ; `None` when either is constant.
    pub spearman: Option<f64>,
    pub spearman_note: Option<String>,
}

/// A run in the inputs that has no log.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NoLog {
    pub run: String,
    pub reason: String,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AllocationReport {
    pub runs: Vec<RunAllocation>,
    /// Runs read only as tare sources (no log.jsonl).
    pub without_log: Vec<NoLog>,
    pub excluded: Vec<Excluded>,
    pub skipped: Vec<String>,
}

/// Allocation options.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AllocationOptions {
    /// Expected iterations 0..N; default: the iteration of the run's last complete canonical
    /// scan (the scan at N follows N outer iterations, 0..N−1).
    pub iterations: Option<u64>,
}

/// The iterations of `0..expected` that have no line, as inclusive ranges, and how many have one.
/// Read from the gaps between logged iterations, so the work is the log's length, not
/// `expected` (`--iterations 4000000000` once walked four billion iterations).
fn missing_ranges(logged: &BTreeMap<u64, LogLine>, expected: u64) -> (Vec<(u64, u64)>, u64) {
    let mut out = Vec::new();
    let mut next = 0u64; // first iteration not yet accounted for
    let mut present = 0u64;
    for &i in logged.keys().take_while(|&&i| i < expected) {
        if i > next {
            out.push((next, i - 1));
        }
        present += 1;
        next = i + 1;
    }
    if next < expected {
        out.push((next, expected - 1));
    }
    (out, present)
}

/// One run's allocation: its tasks and tares from the series, the log's coverage of the
/// expected iterations, per-task mean σ, the tare groups and Spearman of tare against σ.
fn run_allocation(
    run: &Run,
    log: &Log,
    tares: &Tares,
    opts: &AllocationOptions,
) -> Result<RunAllocation> {
    let s = series(run).map_err(|reason| Error::Inconsistent {
        run: run.name.clone(),
        reason: format!("has a log but no series to read tasks and tares from: {reason}"),
    })?;
    let instrument = series_instrument(run, &s)?;
    let tu = tares.lookup(&run.name, &instrument)?;
    let names = task_names(run, &series_tasks(&s))?;
    let ntask = names.len();
    check_widths(log, ntask)?;
    let expected = match opts.iterations {
        Some(n) => n,
        None => s.last().expect("series is not empty").iteration,
    };
    let (missing, present) = missing_ranges(&log.lines, expected);
    let beyond: Vec<u64> = log
        .lines
        .keys()
        .copied()
        .filter(|&i| i >= expected)
        .collect();
    let kept: Vec<&LogLine> = log.lines.values().collect();
    let nk = kept.len() as f64;
    let mean_sigma = kept.iter().map(|l| l.record.sigma_mean).sum::<f64>() / nk;
    let per_task = task_means(run, &names, &tu, &instrument, &kept)?;
    // The two fields are compared, never averaged together (same appendix, "The two fields are
    // not assumed to be one quantity").
    let max_iteration_gap = kept
        .iter()
        .map(|l| {
            (l.record.sigma_mean - l.record.sigma_per_task.iter().sum::<f64>() / ntask as f64).abs()
        })
        .fold(0.0, f64::max);
    let task_mean = per_task.iter().map(|t| t.mean_sigma).sum::<f64>() / ntask as f64;
    let (lower, higher, middle) = tare_groups(&per_task);
    let (rho, note) = tare_sigma_spearman(&per_task)?;
    Ok(RunAllocation {
        run: run.name.clone(),
        arm: run.arm.clone(),
        seed: run.seed,
        log: log.path.display().to_string(),
        instrument,
        expected,
        present,
        coverage: if expected == 0 {
            1.0
        } else {
            present as f64 / expected as f64
        },
        missing,
        beyond_expected: beyond,
        superseded_lines: log.superseded,
        mean_sigma,
        max_iteration_gap,
        run_mean_gap: (mean_sigma - task_mean).abs(),
        lower,
        higher,
        middle,
        spearman: rho,
        spearman_note: note,
        per_task,
    })
}

/// Each task's tare rate and unweighted mean σ over the kept log lines.
fn task_means(
    run: &Run,
    names: &[(usize, String)],
    tu: &TareUse,
    instrument: &str,
    kept: &[&LogLine],
) -> Result<Vec<TaskAllocation>> {
    let nk = kept.len() as f64;
    let mut per_task = Vec::new();
    for (i, name) in names {
        let tare_rate = tu.tare.rate(name).ok_or_else(|| Error::TareMissingTask {
            run: run.name.clone(),
            instrument: instrument.to_string(),
            tare: tu.tare.describe(),
            task: name.clone(),
        })?;
        per_task.push(TaskAllocation {
            index: *i,
            name: name.clone(),
            tare_rate,
            mean_sigma: kept
                .iter()
                .map(|l| l.record.sigma_per_task[*i])
                .sum::<f64>()
                / nk,
        });
    }
    Ok(per_task)
}

/// The series' tasks by index, which must be exactly 0..n (the log's `sigma_per_task` is
/// indexed like them).
fn task_names(run: &Run, tasks: &[(Option<usize>, String)]) -> Result<Vec<(usize, String)>> {
    let mut names: Vec<(usize, String)> = Vec::new();
    for (i, n) in tasks {
        let i = i.ok_or_else(|| Error::Inconsistent {
            run: run.name.clone(),
            reason: format!("task {n:?} has no index; allocation needs scan records"),
        })?;
        names.push((i, n.clone()));
    }
    names.sort();
    for (k, (i, n)) in names.iter().enumerate() {
        if *i != k {
            return Err(Error::Inconsistent {
                run: run.name.clone(),
                reason: format!(
                    "task indices are not 0..{}: task {n:?} has index {i}",
                    names.len()
                ),
            });
        }
    }
    Ok(names)
}

/// Every kept log line has one `sigma_per_task` value per task.
fn check_widths(log: &Log, ntask: usize) -> Result<()> {
    for l in log.lines.values() {
        if l.record.sigma_per_task.len() != ntask {
            return Err(field(
                &log.path,
                l.line,
                "sigma_per_task",
                format!(
                    "has {} values, the run has {ntask} tasks",
                    l.record.sigma_per_task.len()
                ),
            ));
        }
    }
    Ok(())
}

/// The three lowest- and three highest-tare tasks (fewer when the run has fewer than six;
/// ties by index) with their unweighted mean σ, and the tasks in neither (paper appendix "Noise
/// allocation across tasks", "How the groups were formed").
fn tare_groups(per_task: &[TaskAllocation]) -> (Group, Group, Vec<String>) {
    let ntask = per_task.len();
    let mut order: Vec<&TaskAllocation> = per_task.iter().collect();
    order.sort_by(|a, b| {
        a.tare_rate
            .total_cmp(&b.tare_rate)
            .then(a.index.cmp(&b.index))
    });
    let k = 3.min(ntask / 2);
    let group = |ts: &[&TaskAllocation]| Group {
        tasks: ts.iter().map(|t| t.name.clone()).collect(),
        mean_sigma: if ts.is_empty() {
            f64::NAN
        } else {
            ts.iter().map(|t| t.mean_sigma).sum::<f64>() / ts.len() as f64
        },
    };
    (
        group(&order[..k]),
        group(&order[ntask - k..]),
        order[k..ntask - k].iter().map(|t| t.name.clone()).collect(),
    )
}

/// Spearman ρ of tare against per-task mean σ, or why it is undefined (a constant side).
fn tare_sigma_spearman(per_task: &[TaskAllocation]) -> Result<(Option<f64>, Option<String>)> {
    let tare_v: Vec<f64> = per_task.iter().map(|t| t.tare_rate).collect();
    let sig_v: Vec<f64> = per_task.iter().map(|t| t.mean_sigma).collect();
    match spearman(&tare_v, &sig_v) {
        Ok(r) => Ok((Some(r), None)),
        Err(Error::Domain { reason, .. }) => Ok((
            None,
            Some(
                reason
                    .replace("x is", "tare is")
                    .replace("y is", "mean σ is"),
            ),
        )),
        Err(e) => Err(e),
    }
}

/// Allocation of every run that has a `log.jsonl`; runs without one are listed (they serve as
/// tare sources, e.g. the pretrained weights' directory).
pub fn allocation(ds: &Dataset, opts: &AllocationOptions) -> Result<AllocationReport> {
    let tares = Tares::collect(ds);
    let mut runs = Vec::new();
    let mut without_log = Vec::new();
    for run in &ds.runs {
        match run.log_path() {
            Some(p) => {
                let log = read_log(&p)?;
                runs.push(run_allocation(run, &log, &tares, opts)?);
            }
            None => without_log.push(NoLog {
                run: run.name.clone(),
                reason: match &run.dir {
                    Some(d) => format!("no log.jsonl in {}", d.display()),
                    None => "not loaded from a run directory".into(),
                },
            }),
        }
    }
    if runs.is_empty() {
        return Err(Error::NoScans {
            what: "a run directory with a log.jsonl among the inputs".into(),
        });
    }
    Ok(AllocationReport {
        runs,
        without_log,
        excluded: ds.excluded(),
        skipped: ds.skipped.clone(),
    })
}

impl AllocationReport {
    /// The run table, then each run's groups, notes and task table, then the runs not read.
    pub fn to_text(&self) -> String {
        let mut out = String::from("Noise allocation (unweighted means over logged iterations)\n");
        out.push_str(&self.run_table());
        for r in &self.runs {
            out.push_str(&run_detail(r));
        }
        for n in &self.without_log {
            out.push_str(&format!(
                "\nnot read for allocation: {}: {}\n",
                n.run, n.reason
            ));
        }
        out.push_str(&notes_text(&[], &self.excluded, &self.skipped));
        out
    }

    /// One row per run: coverage, missing iterations, mean σ, the groups' σ, Spearman.
    fn run_table(&self) -> String {
        let mut t = Table::new(&[
            "run",
            "arm",
            "seed",
            "coverage",
            "missing",
            "mean_sigma",
            "lower",
            "higher",
            "spearman",
            "max_gap",
        ]);
        for r in &self.runs {
            let missing = if r.missing.is_empty() {
                "none".to_string()
            } else {
                r.missing
                    .iter()
                    .map(|(a, b)| {
                        if a == b {
                            a.to_string()
                        } else {
                            format!("{a}-{b}")
                        }
                    })
                    .collect::<Vec<_>>()
                    .join(",")
            };
            t.row(vec![
                r.run.clone(),
                r.arm.clone(),
                r.seed.to_string(),
                format!("{}/{}", r.present, r.expected),
                missing,
                format!("{:.4}", r.mean_sigma),
                format!("{:.4}", r.lower.mean_sigma),
                format!("{:.4}", r.higher.mean_sigma),
                num(r.spearman, 3),
                format!("{:.4}", r.max_iteration_gap),
            ]);
        }
        t.render()
    }
}

/// One run's tare groups, notes on its log, and its task table.
fn run_detail(r: &RunAllocation) -> String {
    let mut out = String::new();
    out.push_str(&format!(
        "\n{} ({}): lower-tare {} · higher-tare {} · middle {}\n",
        r.run,
        r.log,
        r.lower.tasks.join(","),
        r.higher.tasks.join(","),
        if r.middle.is_empty() {
            "none".into()
        } else {
            r.middle.join(",")
        }
    ));
    if let Some(n) = &r.spearman_note {
        out.push_str(&format!("  spearman undefined: {n}\n"));
    }
    if r.superseded_lines > 0 {
        out.push_str(&format!(
            "  {} log lines superseded by a later line of the same iteration (last kept)\n",
            r.superseded_lines
        ));
    }
    if !r.beyond_expected.is_empty() {
        out.push_str(&format!(
            "  {} lines at iterations ≥ {} (in the means)\n",
            r.beyond_expected.len(),
            r.expected
        ));
    }
    let mut t = Table::new(&["  task", "index", "tare", "mean_sigma"]);
    for k in &r.per_task {
        t.row(vec![
            format!("  {}", k.name),
            k.index.to_string(),
            format!("{:.4}", k.tare_rate),
            format!("{:.4}", k.mean_sigma),
        ]);
    }
    out.push_str(&t.render());
    out
}
