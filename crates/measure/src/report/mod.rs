//! The campaign report: the paper's tables and figures (plateau pool, collapse definitions,
//! seed-level tests, learning curves, survival, rescoring, noise allocation) computed from run
//! directories by the instruments of this crate, never typed.
//!
//! [`build`] reads a [`Dataset`] and writes the PNG figures into the report directory, returning
//! a [`Document`] that renders to `report.md` and `report.html`. Sections that need other
//! crates (the parameter-movement table reads checkpoints through `ckpt`) are appended by the
//! caller before [`Document::write`].

pub mod doc;
mod figures;
mod movement;
pub mod returns;
mod seeds;
pub mod stage;

use std::collections::BTreeMap;
use std::path::Path;

pub use doc::{write_atomic, Block, Document, Section};

use crate::allocation::{allocation, read_log, AllocationOptions, AllocationReport};
use crate::collapse::{collapse, CollapseOptions, CollapseReport, RunCollapse};
use crate::error::Result;
use crate::input::Dataset;
use crate::rescoring::{rescoring, RescoringReport};
use crate::scan::ScanKind;
use crate::stats::{wilson, Z95};
use crate::survival::{survival_of, SurvivalReport};
use crate::table::{iter_or_none, iters, names_or_none, num};
use crate::tare::Tares;
pub use movement::{plot_from_base, PlotNotes};

/// What the report is about and how its runs are grouped.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportOptions {
    pub title: String,
    /// Complete canonical scans in the pooled window (paper: 5).
    pub window: usize,
    /// Run name → arm label, replacing the scans' own arm (e.g. `F0.15` for an ablation of arm
    /// F, so that it is not counted as a seed of F in the seed-level tests).
    pub labels: BTreeMap<String, String>,
    /// Arm labels in the order the tables list them; arms not named follow alphabetically.
    pub arm_order: Vec<String>,
    /// Lines about where the runs came from (campaign file, wall time), shown first.
    pub notes: Vec<String>,
    /// The iteration a run must reach to enter the seed-level counts (a campaign's
    /// `iterations`); `None` resolves it from the runs' configurations ([`crate::target`]).
    pub target: Option<crate::target::Target>,
    /// Add the return-families section (curves, owner table, screening) for benchmarks scored
    /// by episode return ([`returns`]).
    pub returns: bool,
}

impl Default for ReportOptions {
    fn default() -> Self {
        ReportOptions {
            title: "flowgate report".into(),
            window: 5,
            labels: BTreeMap::new(),
            arm_order: Vec::new(),
            notes: Vec::new(),
            target: None,
            returns: false,
        }
    }
}

/// Everything the report was computed from, for callers that print or test it.
#[derive(Debug, Clone)]
pub struct Computed {
    pub collapse: CollapseReport,
    pub survival: SurvivalReport,
    pub rescoring: RescoringReport,
    /// `Err` holds why allocation could not be read (e.g. no run has a `log.jsonl`).
    pub allocation: std::result::Result<AllocationReport, String>,
}

/// Replaces each named run's arm with its label.
pub fn relabel(ds: &mut Dataset, labels: &BTreeMap<String, String>) {
    for r in &mut ds.runs {
        if let Some(l) = labels.get(&r.name) {
            r.arm = l.clone();
        }
    }
}

fn rate(k: u64, n: u64) -> String {
    if n == 0 {
        return "—".into();
    }
    format!("{k}/{n} = {:.4}", k as f64 / n as f64)
}

fn frac(count: usize, total: usize) -> String {
    format!("{count}/{total}")
}

/// Position of an arm in the report's order.
fn arm_key(order: &[String], arm: &str) -> (usize, String) {
    (
        order.iter().position(|a| a == arm).unwrap_or(usize::MAX),
        arm.to_string(),
    )
}

/// Position of a run in the report's order: arm, then seed, then name.
fn run_key<'a>(
    order: &[String],
    arm: &str,
    seed: u64,
    run: &'a str,
) -> ((usize, String), u64, &'a str) {
    (arm_key(order, arm), seed, run)
}

/// The runs of a collapse report in report order.
fn ordered<'a>(c: &'a CollapseReport, order: &[String]) -> Vec<&'a RunCollapse> {
    let mut v: Vec<&RunCollapse> = c.runs.iter().collect();
    v.sort_by_key(|r: &&'a RunCollapse| run_key(order, &r.arm, r.seed, &r.run));
    v
}

/// Computes every instrument over `ds` (after relabelling), draws the figures into `out_dir`
/// and returns the document.
pub fn build(ds: &Dataset, opts: &ReportOptions, out_dir: &Path) -> Result<(Document, Computed)> {
    let mut ds = ds.clone();
    relabel(&mut ds, &opts.labels);
    std::fs::create_dir_all(out_dir)
        .map_err(|e| crate::Error::io("create directory", out_dir, e))?;
    let c = collapse(
        &ds,
        &CollapseOptions {
            window: opts.window,
            target: opts.target.clone(),
        },
    )?;
    // Survival reads the same collapse readings rather than computing them again.
    let surv = survival_of(&c)?;
    let resc = rescoring(&ds)?;
    // Allocation reads the runs that have a series (a run stopped before its first scan has a
    // log but nothing to read tasks from) and the tare sources; the others are listed.
    let measured: Vec<&str> = c.runs.iter().map(|r| r.run.as_str()).collect();
    let mut ds_alloc = ds.clone();
    ds_alloc
        .runs
        .retain(|r| measured.contains(&r.name.as_str()) || r.log_path().is_none());
    let alloc =
        allocation(&ds_alloc, &AllocationOptions { iterations: None }).map_err(|e| e.to_string());
    let computed = Computed {
        collapse: c,
        survival: surv,
        rescoring: resc,
        allocation: alloc,
    };
    let mut doc = Document {
        title: opts.title.clone(),
        preamble: Vec::new(),
        sections: Vec::new(),
    };
    if !opts.notes.is_empty() {
        doc.preamble.push(Block::List(opts.notes.clone()));
    }
    if let Some(line) = regimes_line(&ds, &opts.arm_order) {
        doc.preamble.push(Block::Para(line));
    }
    doc.preamble.push(Block::Para(
        "Every number below is computed by flowgate's instruments from the scan records \
         (`scans/*.json`), logs (`log.jsonl`) and checkpoints of the run directories listed under \
         Runs; `flowgate collapse|survival|rescoring|allocation` print the same numbers. A task is \
         below when its success rate is strictly under half of its own tare on the same \
         instrument."
            .into(),
    ));
    let sd_ruler = computed
        .rescoring
        .sets
        .iter()
        .filter_map(|s| s.sd)
        .reduce(f64::max);
    let tares = Tares::collect(&ds);
    doc.sections
        .push(runs_section(&ds, &tares, &computed.collapse, opts)?);
    if opts.returns {
        doc.sections.push(returns::section(&ds, opts, out_dir)?);
    }
    doc.sections
        .push(pool_section(&computed.collapse, opts, sd_ruler));
    doc.sections
        .push(definitions_section(&computed.collapse, opts));
    doc.sections
        .push(seeds::seed_section(&computed.collapse, opts));
    doc.sections.push(figures::curves_section(
        &ds,
        &tares,
        &computed.collapse,
        opts,
        sd_ruler,
        out_dir,
    )?);
    doc.sections.push(figures::survival_section(
        &computed.survival,
        opts,
        out_dir,
    )?);
    doc.sections.push(rescoring_section(&computed.rescoring));
    doc.sections.push(figures::allocation_section(
        &ds_alloc,
        &computed.allocation,
        opts,
        out_dir,
    )?);
    doc.sections
        .push(movement::section(&ds, &opts.arm_order, out_dir)?);
    doc.sections.push(excluded_section(&computed.collapse));
    Ok((doc, computed))
}

/// Which precision regime each block of runs (each arm label) was scored in, from the scan
/// records' instruments, regimes in the order of their first arm; `None` when no scan records
/// one (CSV input).
fn regimes_line(ds: &Dataset, order: &[String]) -> Option<String> {
    let mut by: BTreeMap<&str, std::collections::BTreeSet<(usize, String)>> = BTreeMap::new();
    for r in &ds.runs {
        for p in r.scans.iter().filter_map(|s| s.precision.as_deref()) {
            by.entry(p).or_default().insert(arm_key(order, &r.arm));
        }
    }
    let mut blocks: Vec<(&str, Vec<(usize, String)>)> = by
        .into_iter()
        .map(|(p, arms)| (p, arms.into_iter().collect()))
        .collect();
    blocks.sort_by(|a, b| a.1.first().cmp(&b.1.first()).then(a.0.cmp(b.0)));
    let parts: Vec<String> = blocks
        .iter()
        .map(|(p, arms)| {
            let names: Vec<&str> = arms.iter().map(|(_, a)| a.as_str()).collect();
            format!("`{p}` — {}", names.join(", "))
        })
        .collect();
    (!parts.is_empty()).then(|| {
        format!(
            "Precision regime of each block of runs (the forward pass that scored its scans, \
             from the scan records): {}.",
            parts.join("; ")
        )
    })
}

/// Successes and episodes of the whole tare `r` is read against (every task of the tare scan).
fn tare_total(tares: &Tares, r: &RunCollapse) -> Result<(u64, u64)> {
    tares.lookup(&r.run, &r.instrument)?.tare.totals()
}

fn runs_section(
    ds: &Dataset,
    tares: &Tares,
    c: &CollapseReport,
    opts: &ReportOptions,
) -> Result<Section> {
    let mut s = Section::new("Runs");
    let mut rows = Vec::new();
    for r in ordered(c, &opts.arm_order) {
        let run = ds.run(&r.run).expect("collapse reads dataset runs");
        let repeats = run
            .scans
            .iter()
            .filter(|x| x.kind == ScanKind::Repeat)
            .count();
        let (k, n) = tare_total(tares, r)?;
        rows.push(vec![
            r.run.clone(),
            r.arm.clone(),
            r.seed.to_string(),
            r.last_iteration.to_string(),
            // The series: the complete canonical scans after iteration 0.
            r.iterations.len().to_string(),
            repeats.to_string(),
            r.instrument.clone(),
            rate(k, n),
            if r.tare.own { "own" } else { "shared" }.into(),
        ]);
    }
    s.table(
        &[
            "run",
            "arm",
            "seed",
            "last scan",
            "complete scans",
            "repeat scans",
            "instrument",
            "tare",
            "tare source",
        ],
        rows,
    );
    let others: Vec<String> = c
        .not_measured
        .iter()
        .map(|n| format!("`{}`: {}", n.run, n.reason))
        .collect();
    if !others.is_empty() {
        s.para("Inputs without a series of canonical scans (tare sources, repeat sets, or runs that stopped before their first scan):")
            .list(others);
    }
    Ok(s)
}

/// Long: one table's columns and the paragraphs around it, in printed order.
fn pool_section(c: &CollapseReport, opts: &ReportOptions, sd: Option<f64>) -> Section {
    let mut s = Section::new("Plateau pool");
    s.para(format!(
        "Pooled success over the last {} complete canonical scans of each run, its Wilson 95% \
         interval (z = {Z95}), and the number of tasks collapsed under the four definitions: \
         pooled (window pooled, then thresholded; primary), point (the last scan alone), \
         sustained (two consecutive scans below) and ever (any scan below). Every row is one \
         seed and carries no arm-level verdict.",
        opts.window
    ));
    let runs = ordered(c, &opts.arm_order);
    let rows = runs
        .iter()
        .map(|r| {
            let n = r.tasks_total;
            let d = &r.definitions;
            vec![
                r.arm.clone(),
                r.seed.to_string(),
                r.run.clone(),
                r.last_iteration.to_string(),
                iters(&r.window),
                rate(r.pooled.successes, r.pooled.episodes),
                format!("[{:.4}, {:.4}]", r.pooled_wilson.lo, r.pooled_wilson.hi),
                frac(d.pooled.count, n),
                frac(d.last.count, n),
                frac(d.sustained.count, n),
                frac(d.ever.count, n),
            ]
        })
        .collect();
    s.table(
        &[
            "arm",
            "seed",
            "run",
            "last",
            "window",
            "pool SR",
            "Wilson 95%",
            "pool",
            "point",
            "sust.",
            "ever",
        ],
        rows,
    );
    let short: Vec<String> = c
        .runs
        .iter()
        .filter(|r| r.window.len() < opts.window)
        .map(|r| {
            format!(
                "`{}` pools {} of {} scans: its series is shorter",
                r.run,
                r.window.len(),
                opts.window
            )
        })
        .collect();
    if !short.is_empty() {
        s.list(short);
    }
    // The two rulers, side by side and never merged.
    let mut rulers = Vec::new();
    if let Some(r) = runs.first() {
        // An actual scan: the tare of the first run, the scan every threshold is read against
        // (its sums already passed the checks of collapse's tare lookup).
        let totals = crate::input::bounds::add_counts(r.tasks.iter().map(|t| {
            (
                t.tare.successes,
                t.tare.episodes,
                t.name.as_str(),
                r.tare.source.as_str(),
            )
        }));
        if let Some((k, n, w)) = totals
            .ok()
            .and_then(|(k, n)| Some((k, n, wilson(k, n, Z95).ok()?)))
        {
            rulers.push(format!(
                "one scan: the tare of `{}`, {k}/{n} = {:.4}, has a Wilson 95% half-width of {:.4}",
                r.run, w.rate, w.half_width
            ));
        }
    }
    rulers.push(match sd {
        Some(v) => {
            format!("largest run-to-run rescoring SD of the repeat sets (Rescoring below): {v:.4}")
        }
        None => "run-to-run rescoring SD: no repeat set of two or more scans".into(),
    });
    s.para("Two rulers (reported separately; neither contains the other):")
        .list(rulers);
    s
}

/// Long: one table's columns and the paragraphs around it, in printed order.
fn definitions_section(c: &CollapseReport, opts: &ReportOptions) -> Section {
    let mut s = Section::new("Collapse definitions");
    s.para(
        "The four definitions side by side, with the tasks behind each count. First crossing: \
         the earliest scan at which any task fell below its threshold (the first event of ever); \
         first sustained: the first iteration of the earliest run of two consecutive scans below.",
    );
    let runs = ordered(c, &opts.arm_order);
    let rows = runs
        .iter()
        .map(|r| {
            let n = r.tasks_total;
            let d = &r.definitions;
            vec![
                format!("{}, seed {}", r.arm, r.seed),
                r.last_iteration.to_string(),
                frac(d.pooled.count, n),
                frac(d.last.count, n),
                frac(d.sustained.count, n),
                frac(d.ever.count, n),
                iter_or_none(r.first_crossing),
                iter_or_none(r.first_sustained),
            ]
        })
        .collect();
    s.table(
        &[
            "arm",
            "last",
            "pooled",
            "last scan",
            "sustained",
            "ever",
            "first crossing",
            "first sustained",
        ],
        rows,
    );
    let rows = runs
        .iter()
        .map(|r| {
            let d = &r.definitions;
            vec![
                r.run.clone(),
                names_or_none(&d.pooled.tasks),
                names_or_none(&d.last.tasks),
                names_or_none(&d.sustained.tasks),
                names_or_none(&d.ever.tasks),
            ]
        })
        .collect();
    s.para("Task identities:")
        .table(&["run", "pooled", "last scan", "sustained", "ever"], rows);
    for r in runs {
        let mark = |b: bool| if b { "x" } else { "." }.to_string();
        let rows = r
            .tasks
            .iter()
            .map(|t| {
                vec![
                    t.name.clone(),
                    format!("{}/{}", t.tare.successes, t.tare.episodes),
                    format!("{:.4}", t.threshold),
                    format!("{:.4}", t.pooled.rate),
                    format!("{:.4}", t.last.rate),
                    mark(t.below_pooled),
                    mark(t.below_last),
                    mark(t.sustained),
                    mark(t.ever),
                    iter_or_none(t.first_crossing),
                    iter_or_none(t.first_sustained),
                    iters(&t.below_at),
                ]
            })
            .collect();
        s.para(format!(
            "`{}` (arm {}, seed {}; tare {}):",
            r.run, r.arm, r.seed, r.tare.source
        ))
        .table(
            &[
                "task",
                "tare",
                "threshold",
                "pooled",
                "last",
                "P",
                "L",
                "S",
                "E",
                "first",
                "first sust.",
                "below at",
            ],
            rows,
        );
    }
    s
}

fn rescoring_section(r: &RescoringReport) -> Section {
    let mut s = Section::new("Rescoring");
    s.para(
        "Repeat scans of the same weights, changing only the noise seed: each scan's rate, the \
         sample SD (n − 1) with the canonical (or tare) scan of those weights included where it \
         is complete, the SD of the repeats alone, and the SD as a fraction of one scan's Wilson \
         95% half-width at the pooled rate.",
    );
    if r.sets.is_empty() {
        s.para("No checkpoint has complete repeat scans.");
        return s;
    }
    let rows = r
        .sets
        .iter()
        .map(|x| {
            vec![
                x.run.clone(),
                x.arm.clone(),
                x.iteration.to_string(),
                x.scans.len().to_string(),
                x.scans
                    .iter()
                    .map(|sc| {
                        let star = if sc.kind == ScanKind::Repeat { "" } else { "*" };
                        format!("{}/{}{star}", sc.successes, sc.episodes)
                    })
                    .collect::<Vec<_>>()
                    .join(" "),
                num(x.sd, 4),
                num(x.sd_repeats_only, 4),
                format!("{:.4}", x.pooled_rate),
                format!("{:.4}", x.half_width),
                num(x.sd_over_half_width, 3),
            ]
        })
        .collect();
    s.table(
        &[
            "run",
            "arm",
            "iteration",
            "scans",
            "successes (* = canonical or tare)",
            "sd",
            "sd repeats",
            "pooled",
            "half-width",
            "sd/half-width",
        ],
        rows,
    );
    let notes: Vec<String> = r
        .sets
        .iter()
        .filter_map(|x| {
            x.canonical_note
                .as_ref()
                .map(|n| format!("`{}` iteration {}: {n}", x.run, x.iteration))
        })
        .collect();
    if !notes.is_empty() {
        s.list(notes);
    }
    s
}

fn excluded_section(c: &CollapseReport) -> Section {
    let mut s = Section::new("Excluded scans");
    if c.excluded.is_empty() && c.skipped.is_empty() {
        s.para("None: every scan read was complete.");
        return s;
    }
    let mut items: Vec<String> = c
        .excluded
        .iter()
        .map(|e| {
            format!(
                "`{}` iteration {} ({}, {}): {} — {}",
                e.run,
                e.iteration,
                e.kind.as_str(),
                e.instrument,
                e.reasons.join("; "),
                e.source
            )
        })
        .collect();
    items.extend(c.skipped.iter().map(|x| format!("skipped: {x}")));
    s.list(items);
    s
}

/// The mean σ of each logged iteration of a run, for the allocation figure.
pub(crate) fn sigma_series(path: &Path) -> Result<Vec<(f64, f64)>> {
    let log = read_log(path)?;
    Ok(log
        .lines
        .values()
        .map(|l| (l.record.iteration as f64, l.record.sigma_mean))
        .collect())
}
