//! thermorust._core: type and error conversion only; all logic lives in sheet_sim and mpc_core.
use pyo3::prelude::*;

mod convert;
mod errors;
mod fault;
mod mpc;
mod narx;
mod sim;

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    sim::register(m)?;
    mpc::register(m)?;
    narx::register(m)?;
    fault::register(m)?;
    Ok(())
}
