//! The completeness rule: a scan with fewer episodes for a task than the protocol asks for is
//! incomplete and enters no computation (paper: a 14-episode fragment is excluded by the
//! 210-episode rule).
//!
//! The expected count per task is, in order of precedence: `--episodes-per-task`; the scan
//! record's own `protocol.episodes_per_task`; for CSV rows, which carry no protocol, the largest
//! episode count seen for that task across the run's canonical and tare scans (across all of
//! its scans when it has neither). A task the run has elsewhere but this scan lacks, and a task
//! with failed episodes, also make a scan incomplete.

use std::collections::{BTreeMap, BTreeSet};

use super::{Dataset, LoadOptions, Run};
use crate::scan::ScanKind;

/// Fill `incomplete` on every scan of the dataset.
pub fn mark(ds: &mut Dataset, opts: &LoadOptions) {
    for run in &mut ds.runs {
        mark_run(run, opts);
    }
}

fn mark_run(run: &mut Run, opts: &LoadOptions) {
    let reference: Vec<usize> = {
        let main: Vec<usize> = (0..run.scans.len())
            .filter(|&i| run.scans[i].kind != ScanKind::Repeat)
            .collect();
        if main.is_empty() {
            (0..run.scans.len()).collect()
        } else {
            main
        }
    };
    let mut universe = BTreeSet::new();
    let mut inferred: BTreeMap<String, u64> = BTreeMap::new();
    for &i in &reference {
        for t in &run.scans[i].tasks {
            universe.insert(t.name.clone());
            let e = inferred.entry(t.name.clone()).or_insert(0);
            *e = (*e).max(t.episodes);
        }
    }
    for scan in &mut run.scans {
        let mut reasons = Vec::new();
        for name in &universe {
            if scan.task(name).is_none() {
                reasons.push(format!("task {name} missing"));
            }
        }
        for t in &scan.tasks {
            let (expected, why) = match (opts.episodes_per_task, scan.protocol_episodes) {
                (Some(n), _) => (n as u64, "--episodes-per-task"),
                (None, Some(n)) => (n as u64, "protocol"),
                (None, None) => (
                    inferred.get(&t.name).copied().unwrap_or(t.episodes),
                    "most seen for this task in the run",
                ),
            };
            if t.episodes == 0 {
                reasons.push(format!("task {}: no episodes", t.name));
            } else if t.episodes < expected {
                reasons.push(format!(
                    "task {}: {} of {expected} episodes ({why})",
                    t.name, t.episodes
                ));
            }
            if t.failed > 0 {
                reasons.push(format!(
                    "task {}: {} of {} episodes failed",
                    t.name, t.failed, t.episodes
                ));
            }
        }
        scan.incomplete = reasons;
    }
}
