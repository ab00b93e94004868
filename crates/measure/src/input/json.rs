//! Reading flowgate scan records (`scans/*.json`) and run directories.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use super::{bounds, Loaded, Scan, TaskCount};
use crate::error::{Error, Result};
use crate::scan::{ScanRecord, TaskOutcome, SCAN_FORMAT};

/// Read a whole file, refusing a zero-length (or all-whitespace) one. A leading UTF-8 byte-order
/// mark (which some editors write) is dropped, for JSON as for CSV.
pub(crate) fn read_nonempty(path: &Path) -> Result<String> {
    let mut text = std::fs::read_to_string(path).map_err(|e| Error::io("read", path, e))?;
    if text.starts_with('\u{feff}') {
        text.drain(..'\u{feff}'.len_utf8());
    }
    if text.trim().is_empty() {
        return Err(Error::EmptyFile {
            path: path.to_path_buf(),
        });
    }
    Ok(text)
}

fn field(path: &Path, field: impl Into<String>, reason: impl Into<String>) -> Error {
    Error::Field {
        path: path.to_path_buf(),
        field: field.into(),
        reason: reason.into(),
    }
}

/// Parse and validate one scan record file.
pub fn read_scan_record(path: &Path) -> Result<ScanRecord> {
    let text = read_nonempty(path)?;
    // The tag is checked first so that a file of another format says so, rather than failing
    // on whichever field it happens to lack.
    let value: serde_json::Value = serde_json::from_str(&text).map_err(|source| Error::Json {
        path: path.to_path_buf(),
        source,
    })?;
    match value.get("format") {
        None => return Err(field(path, "format", "missing")),
        Some(serde_json::Value::String(s)) if s == SCAN_FORMAT => {}
        Some(other) => {
            return Err(Error::FormatTag {
                path: path.to_path_buf(),
                found: match other {
                    serde_json::Value::String(s) => s.clone(),
                    v => v.to_string(),
                },
                expected: SCAN_FORMAT,
            })
        }
    }
    let rec: ScanRecord = serde_json::from_str(&text).map_err(|source| {
        // serde reads a whole number past u64 as a float and then calls it one; say what it is.
        match bounds::oversized_integer(&value).filter(|_| source.is_data()) {
            Some((at, v)) => field(
                path,
                at,
                format!("{v} is too large (more than {})", u64::MAX),
            ),
            None => Error::Json {
                path: path.to_path_buf(),
                source,
            },
        }
    })?;
    validate(path, &rec)?;
    Ok(rec)
}

fn validate(path: &Path, rec: &ScanRecord) -> Result<()> {
    if rec.run.trim().is_empty() {
        return Err(field(path, "run", "empty"));
    }
    if rec.arm.trim().is_empty() {
        return Err(field(path, "arm", "empty"));
    }
    if rec.instrument.id.trim().is_empty() {
        return Err(field(path, "instrument.id", "empty"));
    }
    if rec.tasks.is_empty() {
        return Err(field(path, "tasks", "no tasks"));
    }
    bounds::check_iteration(rec.iteration).map_err(|r| field(path, "iteration", r))?;
    bounds::check_count(rec.protocol.episodes_per_task as u64)
        .map_err(|r| field(path, "protocol.episodes_per_task", r))?;
    let mut names = BTreeSet::new();
    let mut indices = BTreeSet::new();
    for (i, t) in rec.tasks.iter().enumerate() {
        let at = |f: &str| format!("tasks[{i}].{f}");
        if t.name.trim().is_empty() {
            return Err(field(path, at("name"), "empty"));
        }
        if !names.insert(t.name.as_str()) {
            return Err(field(
                path,
                at("name"),
                format!("task {:?} appears twice", t.name),
            ));
        }
        if !indices.insert(t.task) {
            return Err(field(
                path,
                at("task"),
                format!("task index {} appears twice", t.task),
            ));
        }
        check_task_counts(path, i, t)?;
    }
    Ok(())
}

/// Task `i`'s counts are in bounds and agree with its outcomes, when it lists them.
fn check_task_counts(path: &Path, i: usize, t: &TaskOutcome) -> Result<()> {
    let at = |f: &str| format!("tasks[{i}].{f}");
    for (name, v) in [("successes", t.successes), ("episodes", t.episodes)] {
        bounds::check_count(v as u64).map_err(|r| field(path, at(name), r))?;
    }
    if t.successes > t.episodes {
        return Err(field(
            path,
            at("successes"),
            format!("{} successes exceed {} episodes", t.successes, t.episodes),
        ));
    }
    if !t.outcomes.is_empty() {
        if t.outcomes.len() != t.episodes {
            return Err(field(
                path,
                at("outcomes"),
                format!(
                    "holds {} outcomes but episodes is {}",
                    t.outcomes.len(),
                    t.episodes
                ),
            ));
        }
        let wins = t.outcomes.iter().filter(|o| o.success).count();
        if wins != t.successes {
            return Err(field(
                path,
                at("successes"),
                format!("is {} but {} outcomes are successes", t.successes, wins),
            ));
        }
        if let Some((j, _)) = t
            .outcomes
            .iter()
            .enumerate()
            .find(|(_, o)| o.failed && o.success)
        {
            return Err(field(
                path,
                format!("tasks[{i}].outcomes[{j}]"),
                "an episode marked failed cannot be a success",
            ));
        }
    }
    Ok(())
}

/// Convert a validated record into the model; `returns[i]` are task `i`'s episode returns.
fn to_loaded(
    path: &Path,
    rec: ScanRecord,
    dir: Option<PathBuf>,
    returns: Vec<Option<super::Returns>>,
) -> Loaded {
    let tasks = rec
        .tasks
        .iter()
        .zip(returns)
        .map(|(t, returns)| TaskCount {
            index: Some(t.task),
            name: t.name.clone(),
            successes: t.successes as u64,
            episodes: t.episodes as u64,
            failed: t.outcomes.iter().filter(|o| o.failed).count() as u64,
            returns,
        })
        .collect();
    Loaded {
        run: rec.run,
        arm: rec.arm,
        seed: rec.seed,
        dir,
        scan: Scan {
            iteration: rec.iteration,
            kind: rec.kind,
            precision: (!rec.instrument.precision.is_empty()).then_some(rec.instrument.precision),
            instrument: rec.instrument.id,
            source: path.display().to_string(),
            protocol_episodes: Some(rec.protocol.episodes_per_task),
            noise_seed: Some(rec.protocol.noise_seed),
            weights_sha256: (!rec.weights_sha256.is_empty()).then_some(rec.weights_sha256),
            tasks,
            incomplete: Vec::new(),
        },
    }
}

/// Load one scan record file.
pub(crate) fn load_scan_file(path: &Path, dir: Option<PathBuf>) -> Result<Loaded> {
    let rec = read_scan_record(path)?;
    let returns = rec
        .tasks
        .iter()
        .enumerate()
        .map(|(i, t)| super::returns::of_outcomes(path, i, t))
        .collect::<Result<Vec<_>>>()?;
    Ok(to_loaded(path, rec, dir, returns))
}

/// Load every `scans/*.json` of a run directory. Returns the scans not already read through
/// another input, and how many scan files the directory holds. Hidden files (an atomic
/// writer's temporaries) and files of other extensions are not scans.
pub(crate) fn load_run_dir(
    dir: &Path,
    seen: &mut BTreeSet<PathBuf>,
) -> Result<(Vec<Loaded>, usize)> {
    let scans = dir.join("scans");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&scans)
        .map_err(|e| Error::io("list", &scans, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.is_file()
                && p.extension().and_then(|e| e.to_str()) == Some("json")
                && !p
                    .file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with('.'))
        })
        .collect();
    files.sort();
    let found = files.len();
    let mut out: Vec<Loaded> = Vec::new();
    for f in files {
        if !seen.insert(super::canonical(&f)) {
            continue;
        }
        let l = load_scan_file(&f, Some(dir.to_path_buf()))?;
        // One directory is one run: its records must agree on who they belong to.
        if let Some(first) = out.first() {
            for (name, a, b) in [("run", &first.run, &l.run), ("arm", &first.arm, &l.arm)] {
                if a != b {
                    return Err(field(
                        &f,
                        name,
                        format!("is {b:?} but {} says {a:?}", first.scan.source),
                    ));
                }
            }
            if first.seed != l.seed {
                return Err(field(
                    &f,
                    "seed",
                    format!(
                        "is {} but {} says {}",
                        l.seed, first.scan.source, first.seed
                    ),
                ));
            }
        }
        out.push(l);
    }
    Ok((out, found))
}
