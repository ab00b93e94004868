//! A checkpoint's model state as one self-describing file, for `eval` and for sharing.
//!
//! The export is a plain safetensors file: the tensors and the data section of
//! `model.safetensors`, byte for byte, and its metadata, with the checkpoint's manifest added to
//! the header's `__metadata__` under `flowgate.export.*` keys, including
//! `flowgate.export.data_sha256`, the sha256 of the data section. Any safetensors reader (and the
//! trainer's model loader) loads it; [`read_export`] also checks that digest.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

use crate::atomic::atomic_write_with;
use crate::checkpoint::{check_len, hex, read_manifest, verify, verify_except, MODEL_FILE};
use crate::error::{CkptError, Result};
use crate::st::{encode_header, SafeTensorsFile};

pub const EXPORT_FORMAT: &str = "flowgate-export";
pub const EXPORT_VERSION: &str = "1";

// Our keys live under `flowgate.export.` so that the trainer's own metadata (`flowgate.format`,
// `flowgate.policy`, `flowgate.precision`, which its loader checks) passes through untouched.
const K_FORMAT: &str = "flowgate.export.format";
const K_VERSION: &str = "flowgate.export.format_version";
const K_ITER: &str = "flowgate.export.iteration";
const K_PRECISION: &str = "flowgate.export.precision";
const K_CODE: &str = "flowgate.export.code_version";
const K_SOURCE: &str = "flowgate.export.source_sha256";
const K_DATA: &str = "flowgate.export.data_sha256";
const K_META: &str = "flowgate.export.meta";

/// A model file whose integrity has been checked, with where it came from.
#[derive(Debug, Clone, PartialEq)]
pub struct VerifiedModel {
    /// The safetensors file to load (a checkpoint's `model.safetensors` or an export).
    pub model_file: PathBuf,
    pub iteration: u64,
    pub precision: String,
    pub code_version: String,
    /// The trainer's extra metadata from the checkpoint manifest.
    pub meta: serde_json::Value,
    /// sha256 of the checkpoint's `model.safetensors`.
    pub source_sha256: String,
}

/// Verifies checkpoint `dir` and writes its model state alone to `out` (atomically).
pub fn export(dir: &Path, out: &Path) -> Result<VerifiedModel> {
    let manifest = verify_except(dir, MODEL_FILE)?;
    let entry = manifest
        .files
        .get(MODEL_FILE)
        .ok_or_else(|| CkptError::NotInManifest {
            dir: dir.to_path_buf(),
            name: MODEL_FILE.into(),
        })?;
    // Verify the model file on the very bytes that get copied.
    let model_path = dir.join(MODEL_FILE);
    let len = match std::fs::metadata(&model_path) {
        Ok(m) => m.len(),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(CkptError::FileMissing { path: model_path })
        }
        Err(e) => return Err(CkptError::io("stat", &model_path)(e)),
    };
    check_len(&model_path, entry.bytes, len)?;
    let st = SafeTensorsFile::open(&model_path)?;
    check_len(&model_path, entry.bytes, st.file_bytes().len() as u64)?;
    let (full, data) = rayon::join(
        || hex(&Sha256::digest(st.file_bytes())),
        || hex(&Sha256::digest(st.data_section())),
    );
    if !full.eq_ignore_ascii_case(&entry.sha256) {
        return Err(CkptError::DigestMismatch {
            path: model_path,
            expected: entry.sha256.clone(),
            actual: full,
        });
    }
    let mut metadata: BTreeMap<String, String> = st.metadata().clone();
    let ours = [
        (K_FORMAT, EXPORT_FORMAT.to_string()),
        (K_VERSION, EXPORT_VERSION.to_string()),
        (K_ITER, manifest.iteration.to_string()),
        (K_PRECISION, manifest.precision.clone()),
        (K_CODE, manifest.code_version.clone()),
        (K_SOURCE, entry.sha256.clone()),
        (K_DATA, data),
        (K_META, manifest.meta.to_string()),
    ];
    for (k, v) in ours {
        metadata.insert(k.to_string(), v);
    }
    let header = encode_header(st.tensors(), &metadata);
    atomic_write_with(out, |w| {
        w.write_all(&header)?;
        w.write_all(st.data_section())
    })?;
    Ok(VerifiedModel {
        model_file: out.to_path_buf(),
        iteration: manifest.iteration,
        precision: manifest.precision,
        code_version: manifest.code_version,
        meta: manifest.meta,
        source_sha256: entry.sha256.clone(),
    })
}

/// Opens an exported file and checks its data digest.
pub fn read_export(file: &Path) -> Result<VerifiedModel> {
    let bad = |reason: String| CkptError::BadExport {
        path: file.to_path_buf(),
        reason,
    };
    let len = std::fs::metadata(file)
        .map_err(CkptError::io("stat", file))?
        .len();
    if len == 0 {
        return Err(bad("empty file (0 bytes)".into()));
    }
    let st = SafeTensorsFile::open(file)?;
    let md = st.metadata();
    let get = |k: &str| {
        md.get(k)
            .cloned()
            .ok_or_else(|| bad(format!("no {k:?} in the safetensors metadata (not a flowgate export; pass a checkpoint directory instead)")))
    };
    let format = get(K_FORMAT)?;
    if format != EXPORT_FORMAT {
        return Err(bad(format!(
            "{K_FORMAT} is {format:?}, expected {EXPORT_FORMAT:?}"
        )));
    }
    let version = get(K_VERSION)?;
    if version != EXPORT_VERSION {
        return Err(bad(format!(
            "{K_VERSION} is {version:?}, this build reads {EXPORT_VERSION:?}"
        )));
    }
    let want = get(K_DATA)?;
    let got = hex(&Sha256::digest(st.data_section()));
    if !got.eq_ignore_ascii_case(&want) {
        return Err(bad(format!(
            "data section sha256 {got} does not match {K_DATA} {want} (corrupt or truncated)"
        )));
    }
    let iteration = get(K_ITER)?
        .parse()
        .map_err(|_| bad(format!("{K_ITER} is not an integer")))?;
    let meta = serde_json::from_str(&get(K_META)?)
        .map_err(|e| bad(format!("{K_META} is not JSON: {e}")))?;
    Ok(VerifiedModel {
        model_file: file.to_path_buf(),
        iteration,
        precision: get(K_PRECISION)?,
        code_version: get(K_CODE)?,
        meta,
        source_sha256: get(K_SOURCE)?,
    })
}

/// What `eval --ckpt PATH` calls: a checkpoint directory is verified (every file), a file is read
/// as an export and its data digest checked.
pub fn open_model(path: &Path) -> Result<VerifiedModel> {
    if path.is_dir() {
        let m = verify(path)?;
        let source = m
            .files
            .get(MODEL_FILE)
            .ok_or_else(|| CkptError::NotInManifest {
                dir: path.to_path_buf(),
                name: MODEL_FILE.into(),
            })?
            .sha256
            .clone();
        Ok(VerifiedModel {
            model_file: path.join(MODEL_FILE),
            iteration: m.iteration,
            precision: m.precision,
            code_version: m.code_version,
            meta: m.meta,
            source_sha256: source,
        })
    } else {
        read_export(path)
    }
}

/// The model file to diff for a path that is a checkpoint directory (verified first) or a
/// safetensors file (any origin, taken as is).
pub fn model_file_for_diff(path: &Path) -> Result<PathBuf> {
    if path.is_dir() {
        let m = read_manifest(path)?;
        if !m.files.contains_key(MODEL_FILE) {
            return Err(CkptError::NotInManifest {
                dir: path.to_path_buf(),
                name: MODEL_FILE.into(),
            });
        }
        verify(path)?;
        Ok(path.join(MODEL_FILE))
    } else {
        Ok(path.to_path_buf())
    }
}
