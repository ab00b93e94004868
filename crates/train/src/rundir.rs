//! Run directories (docs/training.md, "What a run writes"): `config.json`, `log.jsonl`,
//! `scans/iter_NNNNNN.json`, `ckpt/iter_NNNNNN/`. Every file is written atomically; readers
//! refuse empty or malformed files with an error naming them.
//!
//! Each file has one type and one reader: `config.json` is a [`RunInfo`] (its configuration read
//! back through [`Config`]), a log line a [`measure::log::IterationLog`], a scan a
//! [`ScanRecord`] read and validated by [`measure::input::json::read_scan_record`].

use std::path::{Path, PathBuf};

use measure::scan::ScanRecord;
use serde::{Deserialize, Serialize};

use crate::config::Config;
use crate::error::{Result, TrainError};

/// The run's configuration file.
pub const CONFIG_FILE: &str = "config.json";

pub fn scan_path(run: &Path, iteration: u64) -> PathBuf {
    run.join("scans").join(format!("iter_{iteration:06}.json"))
}

/// Path of a repeat scan of the weights of `iteration` with noise seed `noise_seed`.
pub fn repeat_scan_path(run: &Path, iteration: u64, noise_seed: u64) -> PathBuf {
    run.join("scans")
        .join(format!("iter_{iteration:06}_repeat_{noise_seed}.json"))
}

/// What made a run directory.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RunKind {
    /// `flowgate pretrain`: iteration 0 only, the behaviour-cloned policy and its tare.
    Pretrain,
    /// `flowgate train`.
    Train,
}

/// The pretrained weights a training run started from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PretrainedRef {
    /// As given to `--pretrained`.
    pub path: String,
    /// sha256 of the model file.
    pub sha256: String,
}

/// `config.json`: the resolved configuration of a run directory (every default written out) and
/// where the run came from. Readers use `kind`, `config` and `pretrained`; `about` records the
/// run for people (the suite's tasks, the slot binding, demonstration counts, …).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunInfo {
    pub kind: RunKind,
    #[serde(default)]
    pub code_version: String,
    pub config: Config,
    /// A training run's pretrained weights.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pretrained: Option<PretrainedRef>,
    #[serde(flatten)]
    pub about: serde_json::Map<String, serde_json::Value>,
}

/// Writes `run/config.json`.
pub fn write_info(run: &Path, info: &RunInfo) -> Result<()> {
    write_json(&run.join(CONFIG_FILE), info)
}

/// Reads `run/config.json`.
pub fn read_info(run: &Path) -> Result<RunInfo> {
    read_json(&run.join(CONFIG_FILE))
}

/// What a directory may hold before a run starts in it: its lock, and the label and logs a
/// campaign writes there before it starts the run's process.
pub const BEFORE_A_RUN: &[&str] = &[
    crate::lock::RUN_LOCK_FILE,
    "campaign.json",
    "stdout.log",
    "stderr.log",
];

/// Refuses to start a new run in `dir` unless it is new or holds nothing but [`BEFORE_A_RUN`]: a
/// run there already is to be resumed, and a folder that is not a run may hold someone's data.
pub fn check_fresh(dir: &Path) -> Result<()> {
    if dir.join(CONFIG_FILE).exists() {
        return Err(TrainError::File {
            path: dir.into(),
            reason: "already holds a run; use --resume to continue it or choose another --out"
                .into(),
        });
    }
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Ok(());
    };
    let mut others: Vec<String> = entries
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| !BEFORE_A_RUN.contains(&n.as_str()))
        .collect();
    if others.is_empty() {
        return Ok(());
    }
    others.sort();
    let shown = others.len().min(5);
    Err(TrainError::File {
        path: dir.into(),
        reason: format!(
            "is not empty and holds no run ({}{}); choose a new or empty directory for --out",
            others[..shown].join(", "),
            if others.len() > shown { ", …" } else { "" }
        ),
    })
}

/// Writes `value` as pretty JSON atomically (temporary name, fsync, rename).
pub fn write_json(path: &Path, value: &impl Serialize) -> Result<()> {
    let mut bytes = serde_json::to_vec_pretty(value).map_err(|e| TrainError::File {
        path: path.into(),
        reason: e.to_string(),
    })?;
    bytes.push(b'\n');
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(TrainError::io(dir))?;
    }
    ckpt::atomic_write(path, &bytes)?;
    Ok(())
}

/// Reads a JSON file, refusing a missing, empty or malformed one with its name.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let bytes = std::fs::read(path).map_err(TrainError::io(path))?;
    if bytes.is_empty() {
        return Err(TrainError::File {
            path: path.into(),
            reason: "file is empty".into(),
        });
    }
    serde_json::from_slice(&bytes).map_err(|e| TrainError::File {
        path: path.into(),
        reason: format!("malformed JSON: {e}"),
    })
}

pub fn write_scan(path: &Path, scan: &ScanRecord) -> Result<()> {
    write_json(path, scan)
}

/// Reads a scan record through measure's reader, the one every instrument uses.
pub fn read_scan(path: &Path) -> Result<ScanRecord> {
    Ok(measure::input::json::read_scan_record(path)?)
}
