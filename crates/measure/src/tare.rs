//! Tares and thresholds (paper appendix "Collapse definitions"): the tare of a task is its success rate under the pretrained
//! weights on the same instrument; a task is below when its rate is under half of it.
//!
//! A tare is a complete scan of kind `tare`, or a complete canonical scan at iteration 0. For a
//! run and an instrument, the run's own tare is used when it has one; otherwise the single tare
//! of that instrument among all inputs (e.g. the pretrained checkpoint's directory passed as one
//! more input). Identical copies of one tare count once; none, or several different ones, is an
//! error, never a silent default.

use std::collections::BTreeMap;

use serde::Serialize;

use crate::error::{Error, Result};
use crate::input::{Dataset, Scan};

/// The per-task counts of one tare scan.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Tare {
    pub instrument: String,
    /// Run the tare scan belongs to.
    pub run: String,
    pub iteration: u64,
    pub source: String,
    /// task name → (successes, episodes).
    pub tasks: BTreeMap<String, (u64, u64)>,
}

impl Tare {
    fn from_scan(run: &str, s: &Scan) -> Tare {
        Tare {
            instrument: s.instrument.clone(),
            run: run.to_string(),
            iteration: s.iteration,
            source: s.source.clone(),
            tasks: s
                .tasks
                .iter()
                .map(|t| (t.name.clone(), (t.successes, t.episodes)))
                .collect(),
        }
    }

    /// Successes and episodes of all its tasks together (checked sums).
    pub fn totals(&self) -> Result<(u64, u64)> {
        crate::input::bounds::add_counts(
            self.tasks
                .iter()
                .map(|(name, &(s, e))| (s, e, name.as_str(), self.source.as_str())),
        )
    }

    /// Tare rate of a task.
    pub fn rate(&self, task: &str) -> Option<f64> {
        self.tasks.get(task).map(|&(s, e)| s as f64 / e as f64)
    }

    /// Threshold of a task: half its tare rate (paper §4 "Collapse metrics").
    pub fn threshold(&self, task: &str) -> Option<f64> {
        self.rate(task).map(|r| r / 2.0)
    }

    /// Whether `successes/episodes` is strictly below half the task's tare, compared exactly in
    /// integers so that a rate equal to the threshold is never called below by rounding.
    pub fn below(&self, task: &str, successes: u64, episodes: u64) -> Option<bool> {
        let &(ts, te) = self.tasks.get(task)?;
        Some(below_exact(successes, episodes, ts, te))
    }

    pub fn describe(&self) -> String {
        format!(
            "run {} iteration {}, {}",
            self.run, self.iteration, self.source
        )
    }
}

/// s/e < (ts/te)/2, exactly: below half of the task's own tare on the same instrument, the one
/// threshold all four collapse definitions share (paper §4 "Collapse metrics"; appendix
/// "Collapse definitions").
pub fn below_exact(s: u64, e: u64, ts: u64, te: u64) -> bool {
    (2 * s as u128 * te as u128) < (ts as u128 * e as u128)
}

/// Where a run's tare came from.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TareUse<'a> {
    pub tare: &'a Tare,
    /// True when it is the run's own scan.
    pub own: bool,
}

/// Every complete tare of the inputs, by run.
#[derive(Debug, Clone, PartialEq)]
pub struct Tares {
    by_run: BTreeMap<String, Vec<Tare>>,
}

impl Tares {
    pub fn collect(ds: &Dataset) -> Tares {
        let mut by_run: BTreeMap<String, Vec<Tare>> = BTreeMap::new();
        for run in &ds.runs {
            for s in run.scans.iter().filter(|s| s.is_tare() && s.is_complete()) {
                by_run
                    .entry(run.name.clone())
                    .or_default()
                    .push(Tare::from_scan(&run.name, s));
            }
        }
        Tares { by_run }
    }

    /// The tare for `run` on `instrument`.
    pub fn lookup(&self, run: &str, instrument: &str) -> Result<TareUse<'_>> {
        let own: Vec<&Tare> = self
            .by_run
            .get(run)
            .into_iter()
            .flatten()
            .filter(|t| t.instrument == instrument)
            .collect();
        if !own.is_empty() {
            return pick(run, instrument, own).map(|tare| TareUse { tare, own: true });
        }
        let all: Vec<&Tare> = self
            .by_run
            .values()
            .flatten()
            .filter(|t| t.instrument == instrument)
            .collect();
        if all.is_empty() {
            return Err(Error::NoTare {
                run: run.to_string(),
                instrument: instrument.to_string(),
            });
        }
        pick(run, instrument, all).map(|tare| TareUse { tare, own: false })
    }
}

/// One tare out of candidates that must all carry the same counts.
fn pick<'a>(run: &str, instrument: &str, cands: Vec<&'a Tare>) -> Result<&'a Tare> {
    let first = cands[0];
    let mut distinct: Vec<&Tare> = vec![first];
    for c in &cands[1..] {
        if !distinct.iter().any(|d| d.tasks == c.tasks) {
            distinct.push(c);
        }
    }
    if distinct.len() > 1 {
        return Err(Error::AmbiguousTare {
            run: run.to_string(),
            instrument: instrument.to_string(),
            candidates: distinct.iter().map(|t| t.describe()).collect(),
        });
    }
    Ok(first)
}
