use std::path::PathBuf;

use thiserror::Error;

/// Errors of the training crate; each carries the file, key or value it is about.
#[derive(Debug, Error)]
pub enum TrainError {
    #[error("config: {key}: {reason}")]
    Config { key: String, reason: String },
    #[error("{}: {reason}", path.display())]
    File { path: PathBuf, reason: String },
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    Policy(#[from] policy::PolicyError),
    #[error(transparent)]
    Env(#[from] envs::EnvError),
    #[error(transparent)]
    Ckpt(#[from] ckpt::CkptError),
    #[error(transparent)]
    Measure(#[from] measure::Error),
    #[error("{op}: {reason}")]
    Run { op: &'static str, reason: String },
    /// Another process holds the directory's lock: one writer per directory.
    #[error("{}: this {what} is in use by {holder}; a second writer is refused (wait for it to end, or stop it)", path.display())]
    Locked {
        path: PathBuf,
        what: String,
        holder: String,
    },
}

pub type Result<T, E = TrainError> = std::result::Result<T, E>;

impl TrainError {
    pub fn config(key: impl Into<String>, reason: impl Into<String>) -> Self {
        TrainError::Config {
            key: key.into(),
            reason: reason.into(),
        }
    }
    pub fn io(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> Self {
        let path = path.into();
        move |source| TrainError::Io { path, source }
    }
}
