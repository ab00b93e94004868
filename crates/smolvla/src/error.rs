use thiserror::Error;

/// Errors of the SmolVLA crate; each names the operation, field, file or tensor involved.
#[derive(Debug, Error)]
pub enum SmolVlaError {
    #[error("smolvla config: {field} = {value}: {reason}")]
    Config {
        field: &'static str,
        value: String,
        reason: String,
    },
    #[error("{op}: expected shape {expected:?}, got {got:?}")]
    Shape {
        op: &'static str,
        expected: Vec<i64>,
        got: Vec<i64>,
    },
    #[error("{op}: {source}")]
    Torch {
        op: &'static str,
        #[source]
        source: tch::TchError,
    },
    #[error("{file}: {reason}")]
    Checkpoint { file: String, reason: String },
    #[error("{op}: {reason}")]
    Invalid { op: &'static str, reason: String },
    #[error(transparent)]
    Policy(#[from] policy::PolicyError),
    #[error("{file}: {source}")]
    Io {
        file: String,
        #[source]
        source: std::io::Error,
    },
}

pub type Result<T, E = SmolVlaError> = std::result::Result<T, E>;

/// Checks that `t` has exactly the shape `expected`.
pub(crate) fn expect_shape(op: &'static str, t: &tch::Tensor, expected: &[i64]) -> Result<()> {
    let got = t.size();
    if got != expected {
        return Err(SmolVlaError::Shape {
            op,
            expected: expected.to_vec(),
            got,
        });
    }
    Ok(())
}

pub(crate) fn invalid(op: &'static str, reason: impl Into<String>) -> SmolVlaError {
    SmolVlaError::Invalid {
        op,
        reason: reason.into(),
    }
}
