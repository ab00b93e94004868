//! Checkpoint directories: `ckpt/iter_NNNNNN/{model.safetensors, train_state.safetensors,
//! manifest.json}`. Files are written atomically one by one and the manifest (sha256 and byte
//! length of every file, plus the run metadata) is written last, so a directory without a
//! manifest is an incomplete checkpoint and is never read as one.

use std::collections::BTreeMap;
use std::fs::{self, File};
use std::io::Read;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::atomic::{atomic_write, sync_dir};
use crate::error::{CkptError, Result};

pub const MODEL_FILE: &str = "model.safetensors";
pub const TRAIN_STATE_FILE: &str = "train_state.safetensors";
pub const MANIFEST_FILE: &str = "manifest.json";
pub const MANIFEST_FORMAT: &str = "flowgate-checkpoint";
pub const MANIFEST_VERSION: u32 = 1;

/// What the trainer records about a checkpoint besides its files.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckpointMeta {
    /// Outer iteration the weights belong to (0 = the starting weights).
    pub iteration: u64,
    /// Precision regime: `bf16-inplace`, `fp32-master` or `fp32`.
    pub precision: String,
    /// Version of the code that wrote it (crate version plus git revision if known).
    pub code_version: String,
    /// Anything else the trainer wants to keep with the weights (policy architecture, seed...).
    pub extra: serde_json::Value,
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FileDigest {
    pub bytes: u64,
    pub sha256: String,
}

/// The content of `manifest.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub format: String,
    pub format_version: u32,
    pub iteration: u64,
    pub precision: String,
    pub code_version: String,
    pub files: BTreeMap<String, FileDigest>,
    #[serde(default)]
    pub meta: serde_json::Value,
}

/// A verified checkpoint held in memory: every byte here matched its manifest digest when read.
#[derive(Debug, Clone)]
pub struct Checkpoint {
    pub dir: PathBuf,
    pub manifest: Manifest,
    pub files: BTreeMap<String, Vec<u8>>,
}

impl Checkpoint {
    pub fn file(&self, name: &str) -> Result<&[u8]> {
        self.files
            .get(name)
            .map(Vec::as_slice)
            .ok_or_else(|| CkptError::NotInManifest {
                dir: self.dir.clone(),
                name: name.to_string(),
            })
    }

    pub fn model(&self) -> Result<&[u8]> {
        self.file(MODEL_FILE)
    }
}

/// `RUN/ckpt/iter_NNNNNN` for an iteration.
pub fn checkpoint_dir(run_dir: &Path, iteration: u64) -> PathBuf {
    run_dir.join("ckpt").join(format!("iter_{iteration:06}"))
}

/// The iteration a checkpoint directory name encodes (`iter_000040` -> 40).
pub fn parse_iter_dir(name: &str) -> Option<u64> {
    let digits = name.strip_prefix("iter_")?;
    if digits.len() < 6 || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse().ok()
}

pub fn sha256_hex(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}

pub(crate) fn hex(d: &[u8]) -> String {
    d.iter().map(|b| format!("{b:02x}")).collect()
}

fn check_file_name(name: &str) -> Result<()> {
    let reason = if name.is_empty() {
        "empty"
    } else if name == MANIFEST_FILE {
        "reserved for the manifest"
    } else if name.contains(['/', '\\']) || name == ".." {
        "must be a plain file name inside the checkpoint directory"
    } else if name.starts_with('.') {
        "starts with '.' (reserved for temporary files)"
    } else {
        return Ok(());
    };
    Err(CkptError::BadFileName {
        name: name.to_string(),
        reason,
    })
}

/// Writes a checkpoint: each file atomically, then the manifest. Refuses to touch a directory
/// that already holds a complete checkpoint; an incomplete one (crash before its manifest) is
/// overwritten.
pub fn write_checkpoint(
    dir: &Path,
    files: &[(&str, &[u8])],
    meta: &CheckpointMeta,
) -> Result<Manifest> {
    let mut digests = BTreeMap::new();
    for (name, bytes) in files {
        check_file_name(name)?;
        if bytes.is_empty() {
            return Err(CkptError::EmptyInput {
                dir: dir.to_path_buf(),
                name: name.to_string(),
            });
        }
        let d = FileDigest {
            bytes: bytes.len() as u64,
            sha256: sha256_hex(bytes),
        };
        if digests.insert(name.to_string(), d).is_some() {
            return Err(CkptError::BadFileName {
                name: name.to_string(),
                reason: "given twice",
            });
        }
    }
    let manifest_path = dir.join(MANIFEST_FILE);
    if manifest_path.exists() {
        return Err(CkptError::AlreadyComplete {
            dir: dir.to_path_buf(),
        });
    }
    fs::create_dir_all(dir).map_err(CkptError::io("create directory", dir))?;
    if let Some(parent) = dir.parent().filter(|p| !p.as_os_str().is_empty()) {
        sync_dir(parent)?;
    }
    for (name, bytes) in files {
        atomic_write(&dir.join(name), bytes)?;
    }
    let manifest = Manifest {
        format: MANIFEST_FORMAT.to_string(),
        format_version: MANIFEST_VERSION,
        iteration: meta.iteration,
        precision: meta.precision.clone(),
        code_version: meta.code_version.clone(),
        files: digests,
        meta: meta.extra.clone(),
    };
    let mut json = serde_json::to_vec_pretty(&manifest).expect("manifest serializes");
    json.push(b'\n');
    atomic_write(&manifest_path, &json)?;
    Ok(manifest)
}

/// Reads and checks `manifest.json` (format, version, file names, iteration against the
/// directory name) without touching the data files.
pub fn read_manifest(dir: &Path) -> Result<Manifest> {
    let path = dir.join(MANIFEST_FILE);
    let bytes = match fs::read(&path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(CkptError::MissingManifest {
                dir: dir.to_path_buf(),
            })
        }
        Err(e) => return Err(CkptError::io("read", &path)(e)),
    };
    let bad = |reason: String| CkptError::BadManifest {
        path: path.clone(),
        reason,
    };
    if bytes.is_empty() {
        return Err(bad("empty file (0 bytes)".into()));
    }
    let m: Manifest =
        serde_json::from_slice(&bytes).map_err(|e| bad(format!("not a manifest: {e}")))?;
    if m.format != MANIFEST_FORMAT {
        return Err(bad(format!(
            "field \"format\" is {:?}, expected {MANIFEST_FORMAT:?}",
            m.format
        )));
    }
    if m.format_version != MANIFEST_VERSION {
        return Err(bad(format!(
            "field \"format_version\" is {}, this build reads {MANIFEST_VERSION}",
            m.format_version
        )));
    }
    if m.files.is_empty() {
        return Err(bad("field \"files\" lists no files".into()));
    }
    for (name, d) in &m.files {
        check_file_name(name).map_err(|e| bad(format!("files: {e}")))?;
        if d.bytes == 0 {
            return Err(bad(format!("files.{name}.bytes is 0")));
        }
        if d.sha256.len() != 64 || !d.sha256.bytes().all(|b| b.is_ascii_hexdigit()) {
            return Err(bad(format!(
                "files.{name}.sha256 {:?} is not 64 hex digits",
                d.sha256
            )));
        }
    }
    if let Some(it) = dir
        .file_name()
        .and_then(|n| n.to_str())
        .and_then(parse_iter_dir)
    {
        if it != m.iteration {
            return Err(bad(format!(
                "field \"iteration\" is {} but the directory is iteration {it}",
                m.iteration
            )));
        }
    }
    Ok(m)
}

pub(crate) fn check_len(path: &Path, expected: u64, actual: u64) -> Result<()> {
    let path = path.to_path_buf();
    match actual {
        0 => Err(CkptError::ZeroLength { path, expected }),
        a if a < expected => Err(CkptError::Truncated {
            path,
            expected,
            actual,
        }),
        a if a > expected => Err(CkptError::Oversized {
            path,
            expected,
            actual,
        }),
        _ => Ok(()),
    }
}

fn check_digest(path: &Path, expected: &str, actual: String) -> Result<()> {
    if actual.eq_ignore_ascii_case(expected) {
        Ok(())
    } else {
        Err(CkptError::DigestMismatch {
            path: path.to_path_buf(),
            expected: expected.to_string(),
            actual,
        })
    }
}

fn open_listed(path: &Path) -> Result<File> {
    File::open(path).map_err(|e| {
        if e.kind() == std::io::ErrorKind::NotFound {
            CkptError::FileMissing {
                path: path.to_path_buf(),
            }
        } else {
            CkptError::io("open", path)(e)
        }
    })
}

/// Checks one listed file (presence, length, sha256) by streaming it.
pub(crate) fn verify_file(dir: &Path, name: &str, d: &FileDigest) -> Result<()> {
    let path = dir.join(name);
    let mut f = open_listed(&path)?;
    let len = f.metadata().map_err(CkptError::io("stat", &path))?.len();
    check_len(&path, d.bytes, len)?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 4 << 20];
    let mut seen = 0u64;
    loop {
        let n = f.read(&mut buf).map_err(CkptError::io("read", &path))?;
        if n == 0 {
            break;
        }
        seen += n as u64;
        h.update(&buf[..n]);
    }
    // The file may have changed length between stat and read.
    check_len(&path, d.bytes, seen)?;
    check_digest(&path, &d.sha256, hex(&h.finalize()))
}

/// Verifies a checkpoint directory: the manifest exists and parses, and every listed file is
/// present, non-empty, of the recorded length and of the recorded sha256.
pub fn verify(dir: &Path) -> Result<Manifest> {
    let m = read_manifest(dir)?;
    for (name, d) in &m.files {
        verify_file(dir, name, d)?;
    }
    Ok(m)
}

/// Verifies every file except `skip` (which the caller checks itself while reading it).
pub(crate) fn verify_except(dir: &Path, skip: &str) -> Result<Manifest> {
    let m = read_manifest(dir)?;
    for (name, d) in m.files.iter().filter(|(n, _)| n.as_str() != skip) {
        verify_file(dir, name, d)?;
    }
    Ok(m)
}

/// Reads a whole checkpoint into memory, checking each file's length and digest on the bytes
/// returned (so what the caller gets is exactly what was verified).
pub fn read_checkpoint(dir: &Path) -> Result<Checkpoint> {
    let manifest = read_manifest(dir)?;
    let mut files = BTreeMap::new();
    for (name, d) in &manifest.files {
        let path = dir.join(name);
        let mut f = open_listed(&path)?;
        let mut bytes = Vec::with_capacity(d.bytes as usize);
        f.read_to_end(&mut bytes)
            .map_err(CkptError::io("read", &path))?;
        check_len(&path, d.bytes, bytes.len() as u64)?;
        check_digest(&path, &d.sha256, sha256_hex(&bytes))?;
        files.insert(name.clone(), bytes);
    }
    Ok(Checkpoint {
        dir: dir.to_path_buf(),
        manifest,
        files,
    })
}

/// `iter_NNNNNN` directories under `RUN/ckpt/`, by iteration. Other entries are ignored.
pub fn list_checkpoints(run_dir: &Path) -> Result<Vec<(u64, PathBuf)>> {
    let ckpt = run_dir.join("ckpt");
    let rd = fs::read_dir(&ckpt).map_err(|e| {
        if e.kind() == std::io::ErrorKind::NotFound {
            CkptError::BadRun {
                run: run_dir.to_path_buf(),
                reason: format!("no checkpoint directory {}", ckpt.display()),
            }
        } else {
            CkptError::io("list", &ckpt)(e)
        }
    })?;
    let mut out = Vec::new();
    for entry in rd {
        let entry = entry.map_err(CkptError::io("list", &ckpt))?;
        let Some(it) = entry.file_name().to_str().and_then(parse_iter_dir) else {
            continue;
        };
        if entry.path().is_dir() {
            out.push((it, entry.path()));
        }
    }
    out.sort_by_key(|(it, _)| *it);
    Ok(out)
}

/// A checkpoint directory that failed verification.
#[derive(Debug)]
pub struct Skipped {
    pub iteration: u64,
    pub dir: PathBuf,
    pub error: CkptError,
}

#[derive(Debug)]
pub struct Latest {
    /// The newest checkpoint that verifies, if any.
    pub found: Option<(u64, PathBuf, Manifest)>,
    /// Newer directories that did not verify, newest first (what a resume must not use).
    pub skipped: Vec<Skipped>,
}

/// Finds the newest complete, verified checkpoint of a run, reporting the newer incomplete or
/// corrupt ones it passed over.
pub fn latest_complete(run_dir: &Path) -> Result<Latest> {
    let mut skipped = Vec::new();
    for (iteration, dir) in list_checkpoints(run_dir)?.into_iter().rev() {
        match verify(&dir) {
            Ok(m) => {
                return Ok(Latest {
                    found: Some((iteration, dir, m)),
                    skipped,
                })
            }
            Err(error) => skipped.push(Skipped {
                iteration,
                dir,
                error,
            }),
        }
    }
    Ok(Latest {
        found: None,
        skipped,
    })
}
