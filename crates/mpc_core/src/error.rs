//! Errors of the controller crate, typed like clarabel's `SettingsError`: every variant carries
//! which field or argument is wrong, the value it had and what is allowed, and its message names
//! all three.
use thiserror::Error;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum MpcError {
    /// A controller setting outside its allowed values. `field` is the path below `settings`
    /// (e.g. `"nc"`, `"alpha[0]"`, `"solver.tol_feas"`).
    #[error("settings.{field} = {value}; allowed: {allowed}")]
    InvalidSetting { field: String, value: String, allowed: String },
    /// Settings JSON that does not parse (syntax, unknown field or variant, wrong type).
    #[error("MPC settings JSON: {0}")]
    SettingsJson(String),
    /// An argument or model part whose size does not fit (e.g. `what = "x0"`,
    /// `got = "length 2"`, `expected = "3 (model nx=3, nu=2, ny=2)"`).
    #[error("{what} has {got}, expected {expected}")]
    Dimension { what: String, got: String, expected: String },
    /// A NaN or infinite entry where finite numbers are required (`what` names the array and
    /// index, e.g. `"x0[1]"` or `"model matrix A[0, 2]"`).
    #[error("{what} = {value} is not finite; all entries must be finite numbers")]
    NotFinite { what: String, value: f64 },
    /// A NARX model file entry outside its allowed values.
    #[error("narx model: {field} = {value}; allowed: {allowed}")]
    InvalidModel { field: String, value: String, allowed: String },
    /// A NARX model file that is not JSON or does not have the file's structure.
    #[error("narx model: {0}")]
    ModelFormat(String),
}

impl MpcError {
    /// `InvalidSetting` from anything printable.
    pub fn setting(field: impl Into<String>, value: impl std::fmt::Display, allowed: impl Into<String>) -> Self {
        MpcError::InvalidSetting { field: field.into(), value: value.to_string(), allowed: allowed.into() }
    }

    /// `Dimension` from anything printable.
    pub fn dimension(what: impl Into<String>, got: impl std::fmt::Display, expected: impl std::fmt::Display) -> Self {
        MpcError::Dimension { what: what.into(), got: got.to_string(), expected: expected.to_string() }
    }

    /// `InvalidModel` from anything printable.
    pub fn model(field: impl Into<String>, value: impl std::fmt::Display, allowed: impl Into<String>) -> Self {
        MpcError::InvalidModel { field: field.into(), value: value.to_string(), allowed: allowed.into() }
    }

    /// The field or argument the error is about (None for a file that does not parse).
    pub fn field(&self) -> Option<&str> {
        match self {
            MpcError::InvalidSetting { field, .. } | MpcError::InvalidModel { field, .. } => Some(field),
            MpcError::Dimension { what, .. } | MpcError::NotFinite { what, .. } => Some(what),
            MpcError::SettingsJson(_) | MpcError::ModelFormat(_) => None,
        }
    }
}

/// Rejects NaN and infinite entries, naming the array and the first bad index.
pub fn check_finite(name: &str, values: &[f64]) -> Result<(), MpcError> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(MpcError::NotFinite { what: format!("{name}[{i}]"), value: values[i] }),
    }
}
