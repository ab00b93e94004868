//! The target iteration of the seed-level counts. The paper excludes from every seed-level count
//! a run that did not reach the target iteration (§8 Limitations, "Exposure", and in full in the
//! appendix "Measurement protocol, instruments and reproducibility"; its nine LIBERO runs all
//! reached 200, and of Square's eight runs none did, so Square enters no count). A run reaches
//! the target when its last complete canonical scan is at or past it; a run that stopped early
//! keeps its own per-run readings and is named, with the reason, wherever it is left out.
//!
//! The target is, in order: the one given (`--target-iteration N`, or the campaign's
//! `iterations` when the campaign writes its report); else the largest `run.iterations` that
//! the run directories' `config.json` files configure; else (inputs without a configuration,
//! such as the interchange CSV) the furthest iteration any run's series reached.

use std::path::Path;

use serde::Serialize;

use crate::error::{Error, Result};
use crate::input::Dataset;

/// The iteration a run must reach to enter the seed-level counts, and where it came from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Target {
    pub iteration: u64,
    /// How the target was chosen (`--target-iteration`, `the campaign's iterations`, ...).
    pub source: String,
}

impl Target {
    pub fn given(iteration: u64, source: impl Into<String>) -> Target {
        Target {
            iteration,
            source: source.into(),
        }
    }
}

/// A run left out of the seed-level counts because its series stops before the target.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ShortRun {
    pub run: String,
    pub arm: String,
    pub seed: u64,
    /// Iteration of its last complete canonical scan.
    pub last_iteration: u64,
    pub reason: String,
}

impl ShortRun {
    pub fn new(run: &str, arm: &str, seed: u64, last_iteration: u64, target: &Target) -> ShortRun {
        ShortRun {
            run: run.to_string(),
            arm: arm.to_string(),
            seed,
            last_iteration,
            reason: format!(
                "last complete scan at iteration {last_iteration}, before the target iteration \
                 {} ({})",
                target.iteration, target.source
            ),
        }
    }
}

/// `config.run.iterations` of a flowgate run directory's `config.json`, when it has one. An
/// unreadable or malformed file is an error naming it; a file without the key is no answer.
pub fn configured_iterations(dir: &Path) -> Result<Option<u64>> {
    let path = dir.join("config.json");
    if !path.is_file() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&path).map_err(|e| Error::io("read", &path, e))?;
    let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| Error::Field {
        path: path.clone(),
        field: "(document)".into(),
        reason: format!("not JSON: {e}"),
    })?;
    match v.pointer("/config/run/iterations") {
        None => Ok(None),
        Some(x) => x.as_u64().map(Some).ok_or_else(|| Error::Field {
            path,
            field: "config.run.iterations".into(),
            reason: format!("{x} is not a non-negative integer"),
        }),
    }
}

/// The target for the runs `measured` (name, last complete scan) of `ds`; `None` when no run has
/// a series and nothing was given.
pub fn resolve(
    ds: &Dataset,
    given: Option<&Target>,
    measured: &[(&str, u64)],
) -> Result<Option<Target>> {
    if let Some(t) = given {
        return Ok(Some(t.clone()));
    }
    let mut configured: Vec<(&str, u64)> = Vec::new();
    for (name, _) in measured {
        let Some(dir) = ds.run(name).and_then(|r| r.dir.as_ref()) else {
            continue;
        };
        if let Some(n) = configured_iterations(dir)? {
            configured.push((name, n));
        }
    }
    if let Some(&max) = configured.iter().map(|(_, n)| n).max() {
        let source = if configured.iter().all(|(_, n)| *n == max) {
            "the runs' configured run.iterations".to_string()
        } else {
            format!(
                "the largest configured run.iterations; the runs differ: {}",
                configured
                    .iter()
                    .map(|(r, n)| format!("{r} {n}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        };
        return Ok(Some(Target::given(max, source)));
    }
    Ok(measured.iter().map(|(_, last)| *last).max().map(|max| {
        Target::given(
            max,
            "the furthest series among the inputs, which configure no iterations",
        )
    }))
}
