//! Errors of the controller crate. Every message names the parameter, the value and what is allowed.
use thiserror::Error;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum MpcError {
    #[error("dimension mismatch: {0}")]
    Dimension(String),
    #[error("invalid value: {0}")]
    InvalidValue(String),
}

/// Rejects NaN and infinite entries, naming the array and the first bad index.
pub fn check_finite(name: &str, values: &[f64]) -> Result<(), MpcError> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(MpcError::InvalidValue(format!(
            "{name}[{i}] = {} is not finite; all entries must be finite numbers",
            values[i]
        ))),
    }
}
