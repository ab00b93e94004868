//! The four collapse definitions per run, and the seed-level test between arms (docs/measure.md, paper
//! appendix "Collapse definitions").
//!
//! A run's series is its complete canonical scans after iteration 0 (the iteration-0 scan is the
//! pretrained weights, the tare, not an observation of fine-tuning), in iteration order; repeat
//! scans never enter it. With threshold = tare/2 and below = rate < threshold, a task is
//! collapsed
//! - **pooled** (primary): its successes over the last `window` (5) scans of the series, divided
//!   by its episodes over them, is below;
//! - **last scan**: the last scan alone is below;
//! - **sustained**: two consecutive scans of the series are below;
//! - **ever**: any scan of the series is below.
//!
//! Because the pooled rate is an episode-weighted mean of the window's rates, pooled implies
//! ever, as do last and sustained; pooled and sustained, and last and sustained, imply nothing
//! about each other (the paper's two cases).
//!
//! The seed-level counts and Fisher tests ([`crate::seeds`]) count only runs that reached the
//! target iteration ([`crate::target`]); the others keep their per-run readings and are listed
//! with the reason.

use std::collections::BTreeMap;

use serde::Serialize;

use crate::error::{Error, Result};
use crate::input::bounds::add_counts;
use crate::input::{Dataset, Excluded, Run, Scan};
use crate::scan::ScanKind;
pub use crate::seeds::{ArmPair, ArmSeeds};
use crate::stats::{wilson, Wilson, Z95};
use crate::table::{iter_or_none, iters, names_or_none, Table};
use crate::tare::{below_exact, Tares};
use crate::target::{ShortRun, Target};

/// Options of the collapse instruments.
#[derive(Debug, Clone, PartialEq)]
pub struct CollapseOptions {
    /// Scans in the pooled window (paper: 5).
    pub window: usize,
    /// The iteration a run must reach to enter the seed-level counts; `None` resolves it from
    /// the inputs ([`crate::target::resolve`]).
    pub target: Option<Target>,
}

impl CollapseOptions {
    /// A window of no scans would pool nothing (and a header saying "last 0" would be read as
    /// the last scan alone).
    pub fn check(&self) -> Result<()> {
        if self.window == 0 {
            return Err(Error::domain(
                "collapse",
                "the pooled window must hold at least 1 scan (got --window 0)",
            ));
        }
        Ok(())
    }
}

impl Default for CollapseOptions {
    fn default() -> Self {
        CollapseOptions {
            window: 5,
            target: None,
        }
    }
}

/// Successes over episodes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Rate {
    pub successes: u64,
    pub episodes: u64,
    pub rate: f64,
}

impl Rate {
    pub fn new(successes: u64, episodes: u64) -> Rate {
        Rate {
            successes,
            episodes,
            rate: successes as f64 / episodes as f64,
        }
    }
}

/// One task of one run under the four definitions.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TaskCollapse {
    pub name: String,
    pub index: Option<usize>,
    pub tare: Rate,
    pub threshold: f64,
    pub pooled: Rate,
    pub last: Rate,
    pub below_pooled: bool,
    pub below_last: bool,
    pub sustained: bool,
    pub ever: bool,
    /// First iteration at which one scan was below (the survival event).
    pub first_crossing: Option<u64>,
    /// First iteration of the earliest run of two or more consecutive scans below.
    pub first_sustained: Option<u64>,
    /// Iterations of the scans that were below.
    pub below_at: Vec<u64>,
}

/// How many tasks a definition counts, and which.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Definition {
    pub count: usize,
    pub tasks: Vec<String>,
}

impl Definition {
    fn of(tasks: &[TaskCollapse], f: impl Fn(&TaskCollapse) -> bool) -> Definition {
        let names: Vec<String> = tasks
            .iter()
            .filter(|t| f(t))
            .map(|t| t.name.clone())
            .collect();
        Definition {
            count: names.len(),
            tasks: names,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Definitions {
    pub pooled: Definition,
    pub last: Definition,
    pub sustained: Definition,
    pub ever: Definition,
}

/// Which tare a run was read against.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TareInfo {
    pub source: String,
    /// True when the tare is the run's own scan, false when it came from another input.
    pub own: bool,
}

/// Collapse readings of one run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunCollapse {
    pub run: String,
    pub arm: String,
    pub seed: u64,
    pub instrument: String,
    pub tare: TareInfo,
    /// Iterations of the series (complete canonical scans after iteration 0).
    pub iterations: Vec<u64>,
    pub last_iteration: u64,
    /// All tasks of the last scan together.
    pub last: Rate,
    /// Iterations of the pooled window.
    pub window: Vec<u64>,
    /// All tasks of the window together.
    pub pooled: Rate,
    pub pooled_wilson: Wilson,
    pub tasks_total: usize,
    pub definitions: Definitions,
    pub first_crossing: Option<u64>,
    pub first_sustained: Option<u64>,
    pub tasks: Vec<TaskCollapse>,
}

/// A run that has no series to read, and why.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NotMeasured {
    pub run: String,
    pub reason: String,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CollapseReport {
    pub window_size: usize,
    pub runs: Vec<RunCollapse>,
    pub not_measured: Vec<NotMeasured>,
    /// The iteration a run had to reach to enter the seed-level counts (`None`: no run has a
    /// series).
    pub target: Option<Target>,
    /// Runs with a series that stop before the target: in `runs`, not in `arms` or `pairs`.
    pub short_runs: Vec<ShortRun>,
    pub arms: Vec<ArmSeeds>,
    pub pairs: Vec<ArmPair>,
    pub excluded: Vec<Excluded>,
    pub skipped: Vec<String>,
}

/// The series of a run: complete canonical scans after iteration 0, or why there is none.
pub(crate) fn series(run: &Run) -> std::result::Result<Vec<&Scan>, String> {
    let canon: Vec<&Scan> = run
        .scans
        .iter()
        .filter(|s| s.kind == ScanKind::Canonical && s.iteration > 0)
        .collect();
    if canon.is_empty() {
        return Err("no canonical scan after iteration 0 (tare or repeats only)".into());
    }
    let complete: Vec<&Scan> = canon.into_iter().filter(|s| s.is_complete()).collect();
    if complete.is_empty() {
        return Err("every canonical scan after iteration 0 is incomplete".into());
    }
    Ok(complete)
}

/// The instrument of a series; one series is read on one instrument.
pub(crate) fn series_instrument(run: &Run, s: &[&Scan]) -> Result<String> {
    let mut ins: Vec<&str> = s.iter().map(|x| x.instrument.as_str()).collect();
    ins.sort();
    ins.dedup();
    if ins.len() > 1 {
        return Err(Error::Inconsistent {
            run: run.name.clone(),
            reason: format!(
                "its canonical scans were scored on several instruments ({}); a series is read \
                 on one instrument",
                ins.join(", ")
            ),
        });
    }
    Ok(ins[0].to_string())
}

/// Task names of a series in suite order (index, then name).
pub(crate) fn series_tasks(s: &[&Scan]) -> Vec<(Option<usize>, String)> {
    let mut m: BTreeMap<String, Option<usize>> = BTreeMap::new();
    for sc in s {
        for t in &sc.tasks {
            m.entry(t.name.clone()).or_insert(t.index);
        }
    }
    let mut v: Vec<(Option<usize>, String)> = m.into_iter().map(|(n, i)| (i, n)).collect();
    v.sort_by(|a, b| (a.0.unwrap_or(usize::MAX), &a.1).cmp(&(b.0.unwrap_or(usize::MAX), &b.1)));
    v
}

/// One task of a series under the four definitions, against its tare `(successes, episodes)`;
/// the pooled rate is over the last `window` scans.
fn task_collapse(
    s: &[&Scan],
    window: usize,
    name: String,
    index: Option<usize>,
    (ts, te): (u64, u64),
) -> Result<TaskCollapse> {
    let counts: Vec<(u64, u64, u64, &str)> = s
        .iter()
        .map(|sc| {
            let t = sc
                .task(&name)
                .expect("complete scans hold every task of the run");
            (sc.iteration, t.successes, t.episodes, sc.source.as_str())
        })
        .collect();
    // Point-wise: each scan alone against the shared threshold (appendix "Collapse definitions").
    let below: Vec<bool> = counts
        .iter()
        .map(|&(_, k, n, _)| below_exact(k, n, ts, te))
        .collect();
    let below_at: Vec<u64> = counts
        .iter()
        .zip(&below)
        .filter(|(_, b)| **b)
        .map(|(c, _)| c.0)
        .collect();
    // Sustained: two consecutive scans below; ever: any scan below (same appendix).
    let first_sustained = (1..below.len())
        .find(|&i| below[i - 1] && below[i])
        .map(|i| counts[i - 1].0);
    // Pooled (primary): the window's successes over its episodes, then thresholded (same
    // appendix; paper §4: the last five canonical scans).
    let w = &counts[counts.len() - window..];
    let (pk, pn) = add_counts(w.iter().map(|c| (c.1, c.2, name.as_str(), c.3)))?;
    let &(_, lk, ln, _) = counts.last().expect("series is not empty");
    Ok(TaskCollapse {
        name,
        index,
        tare: Rate::new(ts, te),
        threshold: ts as f64 / te as f64 / 2.0,
        pooled: Rate::new(pk, pn),
        last: Rate::new(lk, ln),
        below_pooled: below_exact(pk, pn, ts, te),
        below_last: *below.last().expect("series is not empty"),
        sustained: first_sustained.is_some(),
        ever: !below_at.is_empty(),
        first_crossing: below_at.first().copied(),
        first_sustained,
        below_at,
    })
}

/// Read one run under the four definitions.
pub fn run_collapse(
    run: &Run,
    tares: &Tares,
    opts: &CollapseOptions,
) -> Result<std::result::Result<RunCollapse, NotMeasured>> {
    let s = match series(run) {
        Ok(s) => s,
        Err(reason) => {
            return Ok(Err(NotMeasured {
                run: run.name.clone(),
                reason,
            }))
        }
    };
    opts.check()?;
    let instrument = series_instrument(run, &s)?;
    let tu = tares.lookup(&run.name, &instrument)?;
    let window = &s[s.len().saturating_sub(opts.window)..];
    let last_scan = *s.last().expect("series is not empty");
    let mut tasks = Vec::new();
    for (index, name) in series_tasks(&s) {
        let &(ts, te) = tu
            .tare
            .tasks
            .get(&name)
            .ok_or_else(|| Error::TareMissingTask {
                run: run.name.clone(),
                instrument: instrument.clone(),
                tare: tu.tare.describe(),
                task: name.clone(),
            })?;
        tasks.push(task_collapse(&s, window.len(), name, index, (ts, te))?);
    }
    let (pk, pn) = add_counts(window.iter().flat_map(|sc| {
        sc.tasks
            .iter()
            .map(|t| (t.successes, t.episodes, t.name.as_str(), sc.source.as_str()))
    }))?;
    let (lk, ln) = last_scan.totals()?;
    let definitions = Definitions {
        pooled: Definition::of(&tasks, |t| t.below_pooled),
        last: Definition::of(&tasks, |t| t.below_last),
        sustained: Definition::of(&tasks, |t| t.sustained),
        ever: Definition::of(&tasks, |t| t.ever),
    };
    Ok(Ok(RunCollapse {
        run: run.name.clone(),
        arm: run.arm.clone(),
        seed: run.seed,
        instrument,
        tare: TareInfo {
            source: tu.tare.describe(),
            own: tu.own,
        },
        iterations: s.iter().map(|x| x.iteration).collect(),
        last_iteration: last_scan.iteration,
        last: Rate::new(lk, ln),
        window: window.iter().map(|x| x.iteration).collect(),
        pooled: Rate::new(pk, pn),
        pooled_wilson: wilson(pk, pn, Z95)?,
        tasks_total: tasks.len(),
        first_crossing: tasks.iter().filter_map(|t| t.first_crossing).min(),
        first_sustained: tasks.iter().filter_map(|t| t.first_sustained).min(),
        definitions,
        tasks,
    }))
}

/// Collapse readings of every run, and the seed-level tests between arms.
pub fn collapse(ds: &Dataset, opts: &CollapseOptions) -> Result<CollapseReport> {
    opts.check()?;
    let tares = Tares::collect(ds);
    let mut runs = Vec::new();
    let mut not_measured = Vec::new();
    for run in &ds.runs {
        match run_collapse(run, &tares, opts)? {
            Ok(r) => runs.push(r),
            Err(n) => not_measured.push(n),
        }
    }
    let seeds = crate::seeds::seed_level(ds, &runs, opts.target.as_ref())?;
    Ok(CollapseReport {
        window_size: opts.window,
        runs,
        not_measured,
        target: seeds.target,
        short_runs: seeds.short_runs,
        arms: seeds.arms,
        pairs: seeds.pairs,
        excluded: ds.excluded(),
        skipped: ds.skipped.clone(),
    })
}

fn frac(d: &Definition, total: usize) -> String {
    format!("{}/{}", d.count, total)
}

impl CollapseReport {
    /// Aligned tables for people: the run table, each run's definitions and task table, the
    /// seed-level tests, the notes.
    pub fn to_text(&self) -> String {
        let mut out = format!(
            "Collapse per run (threshold = tare/2, below = rate < threshold; pooled = last {} \
             complete canonical scans)\n",
            self.window_size
        );
        out.push_str(&self.run_table());
        for r in &self.runs {
            out.push_str(&run_detail(r, self.window_size));
        }
        out.push_str(&crate::seeds::seed_text(
            self.target.as_ref(),
            &self.short_runs,
            &self.arms,
            &self.pairs,
        ));
        out.push_str(&notes_text(
            &self.not_measured,
            &self.excluded,
            &self.skipped,
        ));
        out
    }

    /// One row per run: pooled window and rate, the four definitions' counts, first crossings.
    fn run_table(&self) -> String {
        let mut t = Table::new(&[
            "run",
            "arm",
            "seed",
            "instrument",
            "last",
            "window",
            "pooled",
            "rate",
            "wilson95",
            "pooled",
            "last",
            "sust",
            "ever",
            "first",
            "first_sust",
            "tare",
        ]);
        for r in &self.runs {
            let n = r.tasks_total;
            t.row(vec![
                r.run.clone(),
                r.arm.clone(),
                r.seed.to_string(),
                r.instrument.clone(),
                r.last_iteration.to_string(),
                iters(&r.window),
                format!("{}/{}", r.pooled.successes, r.pooled.episodes),
                format!("{:.4}", r.pooled.rate),
                format!("[{:.4}, {:.4}]", r.pooled_wilson.lo, r.pooled_wilson.hi),
                frac(&r.definitions.pooled, n),
                frac(&r.definitions.last, n),
                frac(&r.definitions.sustained, n),
                frac(&r.definitions.ever, n),
                iter_or_none(r.first_crossing),
                iter_or_none(r.first_sustained),
                if r.tare.own { "own" } else { "shared" }.into(),
            ]);
        }
        t.render()
    }
}

/// One run's tare, which tasks each definition counts, and its task table.
fn run_detail(r: &RunCollapse, window_size: usize) -> String {
    let mut out = String::new();
    out.push_str(&format!(
        "\n{} (arm {}, seed {}): tare {}\n",
        r.run, r.arm, r.seed, r.tare.source
    ));
    if r.window.len() < window_size {
        out.push_str(&format!(
            "  window holds {} of {} scans: the series is shorter\n",
            r.window.len(),
            window_size
        ));
    }
    let d = &r.definitions;
    for (name, def) in [
        ("pooled", &d.pooled),
        ("last scan", &d.last),
        ("sustained", &d.sustained),
        ("ever", &d.ever),
    ] {
        out.push_str(&format!("  {name:<10} {}\n", names_or_none(&def.tasks)));
    }
    let mut t = Table::new(&[
        "  task",
        "tare",
        "threshold",
        "pooled",
        "last",
        "P",
        "L",
        "S",
        "E",
        "first",
        "first_sust",
    ]);
    let flag = |b: bool| if b { "x" } else { "." }.to_string();
    for k in &r.tasks {
        t.row(vec![
            format!("  {}", k.name),
            format!("{}/{}", k.tare.successes, k.tare.episodes),
            format!("{:.4}", k.threshold),
            format!("{:.4}", k.pooled.rate),
            format!("{:.4}", k.last.rate),
            flag(k.below_pooled),
            flag(k.below_last),
            flag(k.sustained),
            flag(k.ever),
            iter_or_none(k.first_crossing),
            iter_or_none(k.first_sustained),
        ]);
    }
    out.push_str(&t.render());
    out
}

/// The shared tail of every report: what was not measured, excluded or skipped.
pub(crate) fn notes_text(
    not_measured: &[NotMeasured],
    excluded: &[Excluded],
    skipped: &[String],
) -> String {
    let mut out = String::new();
    if !not_measured.is_empty() {
        out.push_str("\nRuns without a series\n");
        for n in not_measured {
            out.push_str(&format!("  {}: {}\n", n.run, n.reason));
        }
    }
    out.push_str(&excluded_text(excluded));
    if !skipped.is_empty() {
        out.push_str("\nSkipped directories\n");
        for s in skipped {
            out.push_str(&format!("  {s}\n"));
        }
    }
    out
}

pub(crate) fn excluded_text(excluded: &[Excluded]) -> String {
    if excluded.is_empty() {
        return "\nExcluded scans: none\n".into();
    }
    let mut out = format!("\nExcluded scans (incomplete): {}\n", excluded.len());
    for e in excluded {
        out.push_str(&format!(
            "  {} iteration {} ({}, {}): {} — {}\n",
            e.run,
            e.iteration,
            e.kind.as_str(),
            e.instrument,
            e.reasons.join("; "),
            e.source
        ));
    }
    out
}
