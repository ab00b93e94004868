//! Loading scans into one in-memory model, whatever they came from.
//!
//! Four kinds of input are accepted (see `docs/measure.md`):
//! - a flowgate run directory: `<run>/scans/*.json` ([`crate::scan::ScanRecord`]s) and, for
//!   allocation, `<run>/log.jsonl`;
//! - a directory holding run directories (a campaign's `runs/`, or a campaign directory that has
//!   one);
//! - a single scan record `.json` file;
//! - the interchange CSV `run,arm,seed,iteration,task,successes,episodes,kind,instrument`.
//!
//! All of them become a [`Dataset`]: runs → scans → per-task counts. Every scan is then judged
//! complete or not ([`complete`]); incomplete scans stay in the model, marked with their reasons,
//! so every output can list what it excluded.

pub mod bounds;
pub mod complete;
pub mod csv;
pub mod json;
pub mod returns;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::error::{Error, Result};
use crate::scan::ScanKind;
pub use returns::Returns;

/// Counts of one task in one scan.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TaskCount {
    /// Task index in its suite, where the source records it (scan records do, the CSV does not).
    pub index: Option<usize>,
    pub name: String,
    pub successes: u64,
    pub episodes: u64,
    /// Episodes that could not be completed (a worker died); they make the scan incomplete.
    pub failed: u64,
    /// Mean and SD of the episodes' returns, where the source records them.
    pub returns: Option<Returns>,
}

/// One scan of one set of weights.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Scan {
    pub iteration: u64,
    pub kind: ScanKind,
    pub instrument: String,
    /// Precision regime of the forward pass that scored (`instrument.precision` of a scan
    /// record; none from the CSV).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub precision: Option<String>,
    /// Where it was read from: a file, or a CSV file and its rows.
    pub source: String,
    /// Episodes per task the scan's own protocol asks for (scan records only; for CSV rows it is
    /// inferred, see [`complete`]).
    pub protocol_episodes: Option<usize>,
    pub noise_seed: Option<u64>,
    /// sha256 of the scored weights, where recorded.
    pub weights_sha256: Option<String>,
    pub tasks: Vec<TaskCount>,
    /// Why the scan is incomplete; empty when it is complete. Filled by [`complete::mark`].
    pub incomplete: Vec<String>,
}

impl Scan {
    pub fn is_complete(&self) -> bool {
        self.incomplete.is_empty()
    }
    /// Successes and episodes of all tasks together (checked sums, see [`bounds::add_count`]).
    pub fn totals(&self) -> Result<(u64, u64)> {
        bounds::add_counts(self.tasks.iter().map(|t| {
            (
                t.successes,
                t.episodes,
                t.name.as_str(),
                self.source.as_str(),
            )
        }))
    }
    pub fn task(&self, name: &str) -> Option<&TaskCount> {
        self.tasks.iter().find(|t| t.name == name)
    }
    /// A tare is a scan of kind `tare`, or a canonical scan at iteration 0.
    pub fn is_tare(&self) -> bool {
        self.kind == ScanKind::Tare || (self.kind == ScanKind::Canonical && self.iteration == 0)
    }
}

/// One training run (or the pretrained weights' own directory) and its scans.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Run {
    pub name: String,
    pub arm: String,
    pub seed: u64,
    /// The run directory, when the run was loaded from one.
    pub dir: Option<PathBuf>,
    /// Scans sorted by iteration, then kind, then source.
    pub scans: Vec<Scan>,
}

impl Run {
    /// `<run>/log.jsonl`, when the run came from a directory that has one.
    pub fn log_path(&self) -> Option<PathBuf> {
        let p = self.dir.as_ref()?.join("log.jsonl");
        p.is_file().then_some(p)
    }
}

/// A scan that was left out of every computation, and why.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Excluded {
    pub run: String,
    pub iteration: u64,
    pub kind: ScanKind,
    pub instrument: String,
    pub source: String,
    pub reasons: Vec<String>,
}

/// Everything that was loaded.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Dataset {
    /// Runs sorted by name.
    pub runs: Vec<Run>,
    /// Directories inside a campaign that held no scans, with the reason; listed, not hidden.
    pub skipped: Vec<String>,
}

/// How inputs are read.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LoadOptions {
    /// Episodes per task a complete scan must have, overriding each scan's protocol (and the
    /// CSV's inferred count).
    pub episodes_per_task: Option<usize>,
}

impl Dataset {
    pub fn run(&self, name: &str) -> Option<&Run> {
        self.runs.iter().find(|r| r.name == name)
    }

    /// Every incomplete scan, with its reasons.
    pub fn excluded(&self) -> Vec<Excluded> {
        let mut out = Vec::new();
        for run in &self.runs {
            for s in run.scans.iter().filter(|s| !s.is_complete()) {
                out.push(Excluded {
                    run: run.name.clone(),
                    iteration: s.iteration,
                    kind: s.kind,
                    instrument: s.instrument.clone(),
                    source: s.source.clone(),
                    reasons: s.incomplete.clone(),
                });
            }
        }
        out
    }
}

/// A scan as a loader produced it, before runs are assembled.
#[derive(Debug, Clone)]
pub(crate) struct Loaded {
    pub run: String,
    pub arm: String,
    pub seed: u64,
    pub dir: Option<PathBuf>,
    pub scan: Scan,
}

/// Load every input, assemble runs, and mark completeness.
pub fn load(inputs: &[PathBuf], opts: &LoadOptions) -> Result<Dataset> {
    if inputs.is_empty() {
        return Err(Error::NoScans {
            what: "the inputs (none given)".into(),
        });
    }
    if opts.episodes_per_task == Some(0) {
        return Err(Error::domain(
            "load",
            "--episodes-per-task must be at least 1",
        ));
    }
    let mut loaded = Vec::new();
    let mut skipped = Vec::new();
    let mut seen_files = std::collections::BTreeSet::new();
    for input in inputs {
        load_input(input, &mut loaded, &mut skipped, &mut seen_files)?;
    }
    let mut ds = assemble(loaded, skipped)?;
    check_totals(&ds)?;
    complete::mark(&mut ds, opts);
    Ok(ds)
}

/// All the counts of the inputs add up within [`bounds::MAX_TOTAL`], so that no sum over a
/// subset of them (a scan, a pooled window, a rescoring set) can overflow or round.
fn check_totals(ds: &Dataset) -> Result<()> {
    bounds::add_counts(ds.runs.iter().flat_map(|r| {
        r.scans.iter().flat_map(|s| {
            s.tasks
                .iter()
                .map(|t| (t.successes, t.episodes, t.name.as_str(), s.source.as_str()))
        })
    }))
    .map(|_| ())
}

fn canonical(path: &Path) -> PathBuf {
    path.canonicalize().unwrap_or_else(|_| path.to_path_buf())
}

fn load_input(
    input: &Path,
    out: &mut Vec<Loaded>,
    skipped: &mut Vec<String>,
    seen: &mut std::collections::BTreeSet<PathBuf>,
) -> Result<()> {
    let meta = std::fs::metadata(input).map_err(|e| Error::io("read", input, e))?;
    if meta.is_file() {
        // A file passed twice (or also inside a directory passed) is read once.
        if !seen.insert(canonical(input)) {
            return Ok(());
        }
        let ext = input
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        return match ext.as_deref() {
            Some("json") => {
                out.push(json::load_scan_file(input, None)?);
                Ok(())
            }
            Some("csv") => {
                out.extend(csv::load_csv(input)?);
                Ok(())
            }
            _ => Err(Error::UnknownInput {
                path: input.to_path_buf(),
            }),
        };
    }
    if input.join("scans").is_dir() {
        let (scans, found) = json::load_run_dir(input, seen)?;
        if found == 0 {
            return Err(Error::NoScans {
                what: input.join("scans").display().to_string(),
            });
        }
        out.extend(scans);
        return Ok(());
    }
    let campaign = input.join("runs").is_dir();
    let runs_dir = if campaign {
        input.join("runs")
    } else {
        input.to_path_buf()
    };
    let mut subdirs: Vec<PathBuf> = std::fs::read_dir(&runs_dir)
        .map_err(|e| Error::io("list", &runs_dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_dir())
        .collect();
    subdirs.sort();
    // A campaign's BC weights (their tare and repeat scans) belong to it as much as its runs.
    if campaign && input.join("pretrained").join("scans").is_dir() {
        subdirs.push(input.join("pretrained"));
    }
    let mut any = false;
    for d in subdirs {
        if d.join("scans").is_dir() {
            let (scans, found) = json::load_run_dir(&d, seen)?;
            if found == 0 {
                skipped.push(format!("{}: scans/ holds no .json scan yet", d.display()));
            }
            out.extend(scans);
            any = true;
        } else {
            skipped.push(format!("{}: no scans/ directory", d.display()));
        }
    }
    if !any {
        return Err(Error::UnknownInput {
            path: input.to_path_buf(),
        });
    }
    Ok(())
}

/// Group loaded scans into runs, checking that they agree with each other.
fn assemble(loaded: Vec<Loaded>, skipped: Vec<String>) -> Result<Dataset> {
    struct Acc {
        run: Run,
        first_source: String,
    }
    let mut runs: BTreeMap<String, Acc> = BTreeMap::new();
    for l in loaded {
        let acc = runs.entry(l.run.clone()).or_insert_with(|| Acc {
            run: Run {
                name: l.run.clone(),
                arm: l.arm.clone(),
                seed: l.seed,
                dir: l.dir.clone(),
                scans: Vec::new(),
            },
            first_source: l.scan.source.clone(),
        });
        if acc.run.arm != l.arm {
            return Err(Error::Inconsistent {
                run: l.run,
                reason: format!(
                    "arm is {:?} in {} but {:?} in {}",
                    acc.run.arm, acc.first_source, l.arm, l.scan.source
                ),
            });
        }
        if acc.run.seed != l.seed {
            return Err(Error::Inconsistent {
                run: l.run,
                reason: format!(
                    "seed is {} in {} but {} in {}",
                    acc.run.seed, acc.first_source, l.seed, l.scan.source
                ),
            });
        }
        if acc.run.dir.is_none() {
            acc.run.dir = l.dir;
        }
        acc.run.scans.push(l.scan);
    }
    let mut out = Vec::new();
    for (_, mut acc) in runs {
        check_run(&acc.run)?;
        acc.run.scans.sort_by(|a, b| {
            (a.iteration, kind_order(a.kind), &a.source).cmp(&(
                b.iteration,
                kind_order(b.kind),
                &b.source,
            ))
        });
        out.push(acc.run);
    }
    if out.is_empty() {
        return Err(Error::NoScans {
            what: "the inputs".into(),
        });
    }
    Ok(Dataset { runs: out, skipped })
}

fn kind_order(k: ScanKind) -> u8 {
    match k {
        ScanKind::Tare => 0,
        ScanKind::Canonical => 1,
        ScanKind::Repeat => 2,
    }
}

/// One canonical (or tare) scan per iteration and instrument, and one index per task name.
fn check_run(run: &Run) -> Result<()> {
    let mut seen: BTreeMap<(u64, ScanKind, &str), &str> = BTreeMap::new();
    let mut index_of: BTreeMap<&str, (usize, &str)> = BTreeMap::new();
    for s in &run.scans {
        if s.kind != ScanKind::Repeat {
            if let Some(prev) = seen.insert((s.iteration, s.kind, &s.instrument), &s.source) {
                return Err(Error::Inconsistent {
                    run: run.name.clone(),
                    reason: format!(
                        "two {} scans at iteration {} on instrument {:?}: {} and {}",
                        s.kind.as_str(),
                        s.iteration,
                        s.instrument,
                        prev,
                        s.source
                    ),
                });
            }
        }
        for t in &s.tasks {
            if let Some(i) = t.index {
                if let Some((j, src)) = index_of.insert(&t.name, (i, &s.source)) {
                    if i != j {
                        return Err(Error::Inconsistent {
                            run: run.name.clone(),
                            reason: format!(
                                "task {:?} has index {j} in {src} but {i} in {}",
                                t.name, s.source
                            ),
                        });
                    }
                }
            }
        }
    }
    Ok(())
}
