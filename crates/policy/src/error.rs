use thiserror::Error;

/// Errors of the policy crate; each names the operation and the shapes or values involved.
#[derive(Debug, Error)]
pub enum PolicyError {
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
    #[error("policy config: {field} = {value}: {reason}")]
    Config {
        field: &'static str,
        value: String,
        reason: String,
    },
    #[error("{file}: {reason}")]
    Weights { file: String, reason: String },
    #[error("{op}: {reason}")]
    Invalid { op: &'static str, reason: String },
}

pub type Result<T, E = PolicyError> = std::result::Result<T, E>;

/// Checks that `t` has exactly the shape `expected`.
pub(crate) fn expect_shape(op: &'static str, t: &tch::Tensor, expected: &[i64]) -> Result<()> {
    let got = t.size();
    if got != expected {
        return Err(PolicyError::Shape {
            op,
            expected: expected.to_vec(),
            got,
        });
    }
    Ok(())
}
