use std::path::PathBuf;

use thiserror::Error;

/// Errors of a campaign; each names the key, file, job or command it is about.
#[derive(Debug, Error)]
pub enum CampaignError {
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
    #[error("{op}: {reason}")]
    Run { op: &'static str, reason: String },
    /// A stop signal ended the campaign; `detail` says what was stopped and what keeps running.
    #[error("stopped by {}: {detail}", signal.name())]
    Stopped {
        signal: train::stop::Signal,
        detail: String,
    },
    #[error(transparent)]
    Train(#[from] train::TrainError),
    #[error(transparent)]
    Ckpt(#[from] ckpt::CkptError),
}

pub type Result<T, E = CampaignError> = std::result::Result<T, E>;

impl CampaignError {
    pub fn config(key: impl Into<String>, reason: impl Into<String>) -> Self {
        CampaignError::Config {
            key: key.into(),
            reason: reason.into(),
        }
    }
    pub fn io(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> Self {
        let path = path.into();
        move |source| CampaignError::Io { path, source }
    }
}
