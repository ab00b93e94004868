//! Run directories (SPEC §8): `config.json`, `log.jsonl`, `scans/iter_NNNNNN.json`,
//! `ckpt/iter_NNNNNN/`. Every file is written atomically; readers refuse empty or malformed files
//! with an error naming them.

use std::path::{Path, PathBuf};

use measure::scan::ScanRecord;
use serde::Serialize;

use crate::error::{Result, TrainError};

pub fn scan_path(run: &Path, iteration: u64) -> PathBuf {
    run.join("scans").join(format!("iter_{iteration:06}.json"))
}

/// Path of a repeat scan of the weights of `iteration` with noise seed `noise_seed`.
pub fn repeat_scan_path(run: &Path, iteration: u64, noise_seed: u64) -> PathBuf {
    run.join("scans")
        .join(format!("iter_{iteration:06}_repeat_{noise_seed}.json"))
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

pub fn read_scan(path: &Path) -> Result<ScanRecord> {
    let s: ScanRecord = read_json(path)?;
    if s.format != measure::scan::SCAN_FORMAT {
        return Err(TrainError::File {
            path: path.into(),
            reason: format!(
                "format {:?} is not {}",
                s.format,
                measure::scan::SCAN_FORMAT
            ),
        });
    }
    Ok(s)
}
