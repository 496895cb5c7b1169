//! Rust errors -> Python exceptions. Invalid input is ValueError with the Rust message unchanged.
use pyo3::exceptions::PyValueError;
use pyo3::PyErr;

pub fn value_error(err: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(err.to_string())
}
