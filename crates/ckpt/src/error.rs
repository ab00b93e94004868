//! The one error type of this crate. Every variant names the file (and, where it applies, the
//! tensor, field or value) so that a refusal can be acted on without a debugger.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum CkptError {
    #[error("{op} {path}")]
    Io {
        op: &'static str,
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    #[error("incomplete checkpoint {dir}: no manifest.json (the manifest is written last, so its absence means the write never finished)")]
    MissingManifest { dir: PathBuf },

    #[error("manifest {path}: {reason}")]
    BadManifest { path: PathBuf, reason: String },

    #[error("checkpoint file {path} is listed in the manifest but missing")]
    FileMissing { path: PathBuf },

    #[error("checkpoint file {path} is empty (0 bytes); the manifest records {expected} bytes")]
    ZeroLength { path: PathBuf, expected: u64 },

    #[error(
        "checkpoint file {path} is truncated: {actual} bytes, the manifest records {expected}"
    )]
    Truncated {
        path: PathBuf,
        expected: u64,
        actual: u64,
    },

    #[error("checkpoint file {path} is longer than recorded: {actual} bytes, the manifest records {expected}")]
    Oversized {
        path: PathBuf,
        expected: u64,
        actual: u64,
    },

    #[error("checkpoint file {path}: sha256 {actual} does not match the manifest's {expected}")]
    DigestMismatch {
        path: PathBuf,
        expected: String,
        actual: String,
    },

    #[error("checkpoint {dir} is already complete (has a manifest); refusing to overwrite it")]
    AlreadyComplete { dir: PathBuf },

    #[error("checkpoint file name {name:?}: {reason}")]
    BadFileName { name: String, reason: &'static str },

    #[error(
        "checkpoint {dir}: file {name:?} has no bytes; a checkpoint never holds an empty file"
    )]
    EmptyInput { dir: PathBuf, name: String },

    #[error("checkpoint {dir}: file {name:?} is not in the manifest")]
    NotInManifest { dir: PathBuf, name: String },

    #[error("safetensors {path}: {reason}")]
    Safetensors { path: PathBuf, reason: String },

    #[error("safetensors {path}: tensor {tensor:?}: {reason}")]
    SafetensorsTensor {
        path: PathBuf,
        tensor: String,
        reason: String,
    },

    #[error("group {spec:?}: {reason} (expected NAME=PREFIX, e.g. trunk=trunk.)")]
    BadGroup { spec: String, reason: String },

    #[error("alias {spec:?}: {reason} (expected DUP_PREFIX=CANONICAL_PREFIX, e.g. flow_model.=policy.model.)")]
    BadAlias { spec: String, reason: String },

    #[error("window {spec:?}: {reason} (expected START-END, e.g. 0-40)")]
    BadWindow { spec: String, reason: String },

    #[error("run {run}: {reason}")]
    BadRun { run: PathBuf, reason: String },

    #[error("exported model {path}: {reason}")]
    BadExport { path: PathBuf, reason: String },
}

pub type Result<T, E = CkptError> = std::result::Result<T, E>;

impl CkptError {
    pub(crate) fn io(
        op: &'static str,
        path: impl Into<PathBuf>,
    ) -> impl FnOnce(std::io::Error) -> Self {
        let path = path.into();
        move |source| CkptError::Io { op, path, source }
    }
}
