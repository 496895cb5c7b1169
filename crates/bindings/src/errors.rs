//! Rust errors -> Python exceptions. Invalid input is ValueError with the Rust message unchanged
//! (the message names the field or argument, the value and what is allowed).
use mpc_core::MpcError;
use pyo3::exceptions::PyValueError;
use pyo3::PyErr;
use sheet_sim::SimError;

pub fn value_error(err: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(err.to_string())
}

/// Every `MpcError` is invalid input (settings, dimensions, non-finite data, model files):
/// ValueError. Matched variant by variant so a new variant has to be placed here.
pub fn mpc_error(err: MpcError) -> PyErr {
    match &err {
        MpcError::InvalidSetting { .. }
        | MpcError::SettingsJson(_)
        | MpcError::Dimension { .. }
        | MpcError::NotFinite { .. }
        | MpcError::InvalidModel { .. }
        | MpcError::ModelFormat(_) => value_error(err),
    }
}

/// Every `SimError` is invalid input (configuration, arguments): ValueError.
pub fn sim_error(err: SimError) -> PyErr {
    match &err {
        SimError::Invalid { .. } | SimError::Length { .. } | SimError::Config(_) | SimError::Steady(_) => {
            value_error(err)
        }
    }
}
