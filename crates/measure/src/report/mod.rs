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
mod tables;

use std::collections::BTreeMap;
use std::path::Path;

pub use doc::{write_atomic, Block, Document, Section};

use crate::allocation::{allocation, read_log, AllocationOptions, AllocationReport};
use crate::collapse::{collapse, CollapseOptions, CollapseReport, RunCollapse};
use crate::error::Result;
use crate::input::Dataset;
use crate::rescoring::{rescoring, RescoringReport};
use crate::survival::{survival_of, SurvivalReport};
use crate::tare::Tares;
pub use movement::{plot_from_base, PlotNotes};
use tables::{
    definitions_section, excluded_section, pool_section, rescoring_section, runs_section,
};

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
    let (computed, ds_alloc) = compute(&ds, opts)?;
    let doc = Document {
        title: opts.title.clone(),
        preamble: preamble(&ds, opts),
        sections: sections(&ds, &ds_alloc, &computed, opts, out_dir)?,
    };
    Ok((doc, computed))
}

/// Every instrument over the relabelled runs, and the runs allocation reads.
fn compute(ds: &Dataset, opts: &ReportOptions) -> Result<(Computed, Dataset)> {
    let c = collapse(
        ds,
        &CollapseOptions {
            window: opts.window,
            target: opts.target.clone(),
        },
    )?;
    // Survival reads the same collapse readings rather than computing them again.
    let surv = survival_of(&c)?;
    let resc = rescoring(ds)?;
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
    Ok((computed, ds_alloc))
}

/// Where the runs came from, and where every number comes from.
fn preamble(ds: &Dataset, opts: &ReportOptions) -> Vec<Block> {
    let mut preamble = Vec::new();
    if !opts.notes.is_empty() {
        preamble.push(Block::List(opts.notes.clone()));
    }
    if let Some(line) = regimes_line(ds, &opts.arm_order) {
        preamble.push(Block::Para(line));
    }
    preamble.push(Block::Para(
        "Every number below is computed by flowgate's instruments from the scan records \
         (`scans/*.json`), logs (`log.jsonl`) and checkpoints of the run directories listed under \
         Runs; `flowgate collapse|survival|rescoring|allocation` print the same numbers. A task is \
         below when its success rate is strictly under half of its own tare on the same \
         instrument."
            .into(),
    ));
    preamble
}

/// The sections in the order the report prints them; the figure sections draw their PNGs
/// into `out_dir`.
fn sections(
    ds: &Dataset,
    ds_alloc: &Dataset,
    computed: &Computed,
    opts: &ReportOptions,
    out_dir: &Path,
) -> Result<Vec<Section>> {
    let sd_ruler = computed
        .rescoring
        .sets
        .iter()
        .filter_map(|s| s.sd)
        .reduce(f64::max);
    let tares = Tares::collect(ds);
    let c = &computed.collapse;
    let mut sections = vec![runs_section(ds, &tares, c, opts)?];
    if opts.returns {
        sections.push(returns::section(ds, opts, out_dir)?);
    }
    sections.push(pool_section(c, opts, sd_ruler));
    sections.push(definitions_section(c, opts));
    sections.push(seeds::seed_section(c, opts));
    sections.push(figures::curves_section(
        ds, &tares, c, opts, sd_ruler, out_dir,
    )?);
    sections.push(figures::survival_section(
        &computed.survival,
        opts,
        out_dir,
    )?);
    sections.push(rescoring_section(&computed.rescoring));
    sections.push(figures::allocation_section(
        ds_alloc,
        &computed.allocation,
        opts,
        out_dir,
    )?);
    sections.push(movement::section(ds, &opts.arm_order, out_dir)?);
    sections.push(excluded_section(c));
    Ok(sections)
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

/// The mean σ of each logged iteration of a run, for the allocation figure.
pub(crate) fn sigma_series(path: &Path) -> Result<Vec<(f64, f64)>> {
    let log = read_log(path)?;
    Ok(log
        .lines
        .values()
        .map(|l| (l.record.iteration as f64, l.record.sigma_mean))
        .collect())
}
