//! Bindings for the narx part of thermorust._core: numpy <-> nalgebra, errors -> ValueError.
use mpc_core::narx::WaveletNarx;
use numpy::{PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::prelude::*;

use crate::convert::{to_py1, to_py2, vec1};
use crate::errors::mpc_error;

/// (F(X), dF/dX) as numpy arrays.
type ValueAndJacobian<'py> = (Bound<'py, PyArray1<f64>>, Bound<'py, PyArray2<f64>>);
type Linearized<'py> = (
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray1<f64>>,
);

/// The Rust NARX wavelet-network model (mpc_core::narx::WaveletNarx).
#[pyclass(name = "WaveletNarx", module = "thermorust._core", frozen)]
pub struct PyWaveletNarx {
    pub(crate) inner: WaveletNarx,
}

#[pymethods]
impl PyWaveletNarx {
    #[staticmethod]
    fn from_json(text: &str) -> PyResult<Self> {
        Ok(Self { inner: WaveletNarx::from_json(text).map_err(mpc_error)? })
    }

    #[getter]
    fn n_zones(&self) -> usize {
        self.inner.n_zones()
    }
    #[getter]
    fn n_heaters(&self) -> usize {
        self.inner.n_heaters()
    }
    #[getter]
    fn lags(&self) -> (usize, usize) {
        self.inner.lags()
    }
    /// Heater-filter poles a_f = exp(-Ts / tau_f) (empty for a model without filters).
    #[getter]
    fn filter_poles(&self) -> Vec<f64> {
        self.inner.filter_poles().to_vec()
    }
    #[getter]
    fn n_regressors(&self) -> usize {
        self.inner.n_regressors()
    }
    #[getter]
    fn sample_time_s(&self) -> f64 {
        self.inner.sample_time_s()
    }

    fn evaluate<'py>(
        &self,
        py: Python<'py>,
        regressor: PyReadonlyArray1<'_, f64>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let x = vec1(&regressor);
        let y = self.inner.evaluate(&x).map_err(mpc_error)?;
        Ok(to_py1(py, &y))
    }

    /// F at each row of a [N, n] regressor array: one call for many predictions (the heater
    /// fault detector simulates every heater's counterfactual at once).
    fn evaluate_rows<'py>(
        &self,
        py: Python<'py>,
        regressors: PyReadonlyArray2<'_, f64>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let x = regressors.as_array();
        let (rows, n) = (x.shape()[0], x.shape()[1]);
        let m = mpc_core::nalgebra::DMatrix::from_fn(rows, n, |i, j| x[(i, j)]);
        let out = self.inner.evaluate_rows(&m).map_err(mpc_error)?;
        Ok(to_py2(py, &out))
    }

    fn jacobian<'py>(
        &self,
        py: Python<'py>,
        regressor: PyReadonlyArray1<'_, f64>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let x = vec1(&regressor);
        let j = self.inner.jacobian(&x).map_err(mpc_error)?;
        Ok(to_py2(py, &j))
    }

    /// (F(X), dF/dX) in one pass of the model: the same numbers as `evaluate` and `jacobian`
    /// (the controller linearizes at every step and needs both).
    fn evaluate_with_jacobian<'py>(
        &self,
        py: Python<'py>,
        regressor: PyReadonlyArray1<'_, f64>,
    ) -> PyResult<ValueAndJacobian<'py>> {
        let x = vec1(&regressor);
        let (y, j) = self.inner.evaluate_with_jacobian(&x).map_err(mpc_error)?;
        Ok((to_py1(py, &y), to_py2(py, &j)))
    }

    /// (A, B, C, D, e, f): x+ = A x + B u + e, y = C x + D u + f at the operating regressor.
    fn linearize<'py>(&self, py: Python<'py>, regressor: PyReadonlyArray1<'_, f64>) -> PyResult<Linearized<'py>> {
        let x = vec1(&regressor);
        let ss = self.inner.linearize(&x).map_err(mpc_error)?;
        Ok((
            to_py2(py, &ss.a),
            to_py2(py, &ss.b),
            to_py2(py, &ss.c),
            to_py2(py, &ss.d),
            to_py1(py, &ss.e),
            to_py1(py, &ss.f),
        ))
    }

    /// X_{t+1} from X_t, y_t and u_t.
    fn shift<'py>(
        &self,
        py: Python<'py>,
        regressor: PyReadonlyArray1<'_, f64>,
        y: PyReadonlyArray1<'_, f64>,
        u: PyReadonlyArray1<'_, f64>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let x = self.inner.shift(&vec1(&regressor), &vec1(&y), &vec1(&u)).map_err(mpc_error)?;
        Ok(to_py1(py, &x))
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyWaveletNarx>()?;
    Ok(())
}
