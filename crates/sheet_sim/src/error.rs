//! One error type for the whole crate: every invalid input names the parameter, the value and
//! what is allowed, so the Python layer can pass the message through unchanged.
use thiserror::Error;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum SimError {
    #[error("invalid {name} = {value}: allowed {allowed}")]
    Invalid { name: String, value: String, allowed: String },
    #[error("invalid {name}: length {got}, expected {expected}")]
    Length { name: String, got: usize, expected: usize },
    #[error("invalid config: {0}")]
    Config(String),
    #[error("steady state: {0}")]
    Steady(String),
}

pub type Result<T> = std::result::Result<T, SimError>;

pub(crate) fn invalid(name: &str, value: impl std::fmt::Display, allowed: impl Into<String>) -> SimError {
    SimError::Invalid { name: name.to_string(), value: value.to_string(), allowed: allowed.into() }
}

/// Finite and inside [lo, hi] (inclusive); names the parameter otherwise.
pub(crate) fn check_range(name: &str, v: f64, lo: f64, hi: f64) -> Result<()> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(invalid(name, v, format!("finite value in [{lo}, {hi}]")))
    }
}

/// Finite and strictly positive, at most hi.
pub(crate) fn check_pos(name: &str, v: f64, hi: f64) -> Result<()> {
    if v.is_finite() && v > 0.0 && v <= hi {
        Ok(())
    } else {
        Err(invalid(name, v, format!("finite value in (0, {hi}]")))
    }
}

pub(crate) fn check_len(name: &str, got: usize, expected: usize) -> Result<()> {
    if got == expected {
        Ok(())
    } else {
        Err(SimError::Length { name: name.to_string(), got, expected })
    }
}
