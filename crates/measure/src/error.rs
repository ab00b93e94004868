//! The crate's error type. Every variant names what was being read or computed (file, row,
//! column, field, run, instrument) so that a message alone locates the problem.

use std::path::PathBuf;

/// Errors of the measurement crate.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{op} {path}: {source}")]
    Io {
        op: &'static str,
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: file is empty")]
    EmptyFile { path: PathBuf },
    #[error("{path}: not a valid scan record: {source}")]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error("{path}: field `format` is {found:?}, expected {expected:?}")]
    FormatTag {
        path: PathBuf,
        found: String,
        expected: &'static str,
    },
    /// A bad value in a JSON document (scan record or log line); `field` is a path such as
    /// `tasks[2].successes` or `line 14: sigma_mean`.
    #[error("{path}: field `{field}`: {reason}")]
    Field {
        path: PathBuf,
        field: String,
        reason: String,
    },
    /// A bad CSV cell or header. `row` counts data rows from 1 (0 = the header); `line` is the
    /// line number in the file.
    #[error("{path}: row {row} (line {line}), column `{column}`: {reason}")]
    Csv {
        path: PathBuf,
        row: usize,
        line: u64,
        column: String,
        reason: String,
    },
    #[error(
        "{path}: not a run directory (no scans/), a directory of runs, a .json scan or a .csv file"
    )]
    UnknownInput { path: PathBuf },
    #[error("no scans found in {what}")]
    NoScans { what: String },
    /// Inputs that disagree with each other (run metadata, duplicated scans, task names).
    #[error("run {run}: {reason}")]
    Inconsistent { run: String, reason: String },
    #[error("run {run}: no tare for instrument {instrument:?} (no scan of kind `tare` and no canonical iteration-0 scan of that instrument, complete, in this run or among the other inputs)")]
    NoTare { run: String, instrument: String },
    #[error("run {run}: instrument {instrument:?} has {} different tares, cannot choose: {}", candidates.len(), candidates.join("; "))]
    AmbiguousTare {
        run: String,
        instrument: String,
        candidates: Vec<String>,
    },
    #[error("run {run}: the tare of instrument {instrument:?} ({tare}) has no task {task:?}")]
    TareMissingTask {
        run: String,
        instrument: String,
        tare: String,
        task: String,
    },
    /// A sum of counts past [`crate::input::bounds::MAX_TOTAL`]; `origin` is the scan's file (or
    /// CSV file and rows) the count being added came from.
    #[error(
        "{origin}: adding {what} ({value}) to a total of {total} passes 2^53, the largest sum of \
         counts the instruments add exactly"
    )]
    CountOverflow {
        origin: String,
        what: String,
        value: u64,
        total: u64,
    },
    /// A statistic asked of inputs outside its domain.
    #[error("{op}: {reason}")]
    Domain { op: &'static str, reason: String },
    #[error("plot {path}: {reason}")]
    Plot { path: PathBuf, reason: String },
    /// A run's checkpoints could not be read (the movement section).
    #[error("checkpoints of {}: {source}", run.display())]
    Checkpoint {
        run: PathBuf,
        #[source]
        source: ckpt::CkptError,
    },
    /// A return-valued instrument that cannot read a family (a task and the runs made on it).
    #[error("family {family}: {reason}")]
    Returns { family: String, reason: String },
}

pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    pub(crate) fn io(op: &'static str, path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            op,
            path: path.into(),
            source,
        }
    }

    pub(crate) fn domain(op: &'static str, reason: impl Into<String>) -> Self {
        Error::Domain {
            op,
            reason: reason.into(),
        }
    }
}
