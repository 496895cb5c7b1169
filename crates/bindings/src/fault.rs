//! Bindings for mpc_core::fault_chains: the heater fault detector's open-loop chains.
use mpc_core::fault_chains::FaultChains;
use numpy::ndarray::Array2;
use numpy::prelude::*;
use numpy::{PyArray1, PyArray2, PyReadonlyArray1};
use pyo3::prelude::*;

use crate::convert::vec1;
use crate::errors::mpc_error;
use crate::narx::PyWaveletNarx;

type Completed<'py> = Option<(Bound<'py, PyArray1<f64>>, Bound<'py, PyArray2<f64>>)>;

/// The detector's chains (mpc_core::fault_chains::FaultChains): one call per sample.
#[pyclass(name = "FaultChains", module = "thermorust._core")]
pub struct PyFaultChains {
    inner: FaultChains,
}

#[pymethods]
impl PyFaultChains {
    #[new]
    #[pyo3(signature = (n_zones, n_heaters, output_lags, input_lags, filter_poles, horizon))]
    fn new(
        n_zones: usize,
        n_heaters: usize,
        output_lags: usize,
        input_lags: usize,
        filter_poles: Vec<f64>,
        horizon: usize,
    ) -> PyResult<Self> {
        let inner =
            FaultChains::new(n_zones, n_heaters, output_lags, input_lags, &filter_poles, horizon).map_err(mpc_error)?;
        Ok(Self { inner })
    }

    fn reset(&mut self, y0: PyReadonlyArray1<'_, f64>, u0: PyReadonlyArray1<'_, f64>) -> PyResult<()> {
        self.inner.reset(&vec1(&y0), &vec1(&u0)).map_err(mpc_error)
    }

    /// One sample (y all NaN: no frame). Returns (e [Z], S [Z, H]) of the chain completing now, or None.
    fn update<'py>(
        &mut self,
        py: Python<'py>,
        model: PyRef<'_, PyWaveletNarx>,
        y: PyReadonlyArray1<'_, f64>,
        u: PyReadonlyArray1<'_, f64>,
    ) -> PyResult<Completed<'py>> {
        let done = self.inner.update(&model.inner, &vec1(&y), &vec1(&u)).map_err(mpc_error)?;
        Ok(match done {
            None => None,
            Some((e, s)) => {
                let z = e.len();
                let h = s.len() / z.max(1);
                let s = Array2::from_shape_vec((z, h), s).expect("z x h sensitivities");
                Some((PyArray1::from_vec(py, e), s.into_pyarray(py)))
            }
        })
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyFaultChains>()?;
    Ok(())
}
