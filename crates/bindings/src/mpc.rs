//! Bindings for the mpc part of thermorust._core: numpy <-> nalgebra, errors -> ValueError.
use mpc_core::nalgebra::{DMatrix, DVector};
use mpc_core::{LinearMpc, MpcSettings, StateSpace};
use numpy::{PyArray1, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use pyo3::types::PyList;

use crate::convert::{to_py1, to_py2, vec1};
use crate::errors::{mpc_error, value_error};

fn mat(name: &str, a: &PyReadonlyArray2<'_, f64>) -> PyResult<DMatrix<f64>> {
    let v = a.as_array();
    let (r, c) = v.dim();
    if r == 0 && c == 0 {
        return Err(value_error(format!("model matrix {name} is empty")));
    }
    // numpy's row-major layout (the usual case) in one pass over a slice: indexing element by
    // element costs milliseconds for a 240-heater model
    if let Some(sl) = v.as_slice() {
        return Ok(DMatrix::from_row_slice(r, c, sl));
    }
    // Fortran order (the NARX-MPC's xi-model): nalgebra's own layout, a plain copy
    if v.t().is_standard_layout() {
        if let Some(sl) = v.as_slice_memory_order() {
            return Ok(DMatrix::from_column_slice(r, c, sl));
        }
    }
    Ok(DMatrix::from_fn(r, c, |i, j| v[[i, j]]))
}

#[allow(clippy::too_many_arguments)]
fn model(
    a: PyReadonlyArray2<'_, f64>,
    b: PyReadonlyArray2<'_, f64>,
    c: PyReadonlyArray2<'_, f64>,
    d: PyReadonlyArray2<'_, f64>,
    e: PyReadonlyArray1<'_, f64>,
    f: PyReadonlyArray1<'_, f64>,
) -> PyResult<StateSpace> {
    // Not validated here: every consumer (the controller's step and condensed QP,
    // output_disturbance) validates its model first, and one pass over A is milliseconds at 240
    // heaters.
    Ok(StateSpace {
        a: mat("A", &a)?,
        b: mat("B", &b)?,
        c: mat("C", &c)?,
        d: mat("D", &d)?,
        e: DVector::from_vec(vec1(&e)),
        f: DVector::from_vec(vec1(&f)),
    })
}

/// The per-step arguments of `step` and `condensed_qp`, copied out of numpy.
struct StepArgs {
    model: StateSpace,
    x0: Vec<f64>,
    u_prev: Vec<f64>,
    reference: Vec<f64>,
    disturbance: Option<Vec<f64>>,
}

impl StepArgs {
    fn new(
        model: StateSpace,
        x0: PyReadonlyArray1<'_, f64>,
        u_prev: PyReadonlyArray1<'_, f64>,
        reference: PyReadonlyArray1<'_, f64>,
        disturbance: Option<PyReadonlyArray1<'_, f64>>,
    ) -> Self {
        Self {
            model,
            x0: vec1(&x0),
            u_prev: vec1(&u_prev),
            reference: vec1(&reference),
            disturbance: disturbance.as_ref().map(vec1),
        }
    }
}

/// Stateful controller: keeps the QP solver between steps (active-set warm start, or clarabel's
/// in-place data updates).
#[pyclass(name = "MpcController", module = "thermorust._core")]
pub struct PyMpcController {
    inner: LinearMpc,
}

#[pymethods]
impl PyMpcController {
    #[new]
    fn new(settings_json: &str) -> PyResult<Self> {
        let s = MpcSettings::from_json(settings_json).map_err(mpc_error)?;
        Ok(Self { inner: LinearMpc::new(s).map_err(mpc_error)? })
    }

    /// The validated settings with every default filled in, as JSON.
    fn settings_json(&self) -> String {
        self.inner.settings().to_json()
    }

    fn solver_setups(&self) -> usize {
        self.inner.solver_setups()
    }

    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (a, b, c, d, e, f, x0, u_prev, reference, disturbance=None))]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        a: PyReadonlyArray2<'py, f64>,
        b: PyReadonlyArray2<'py, f64>,
        c: PyReadonlyArray2<'py, f64>,
        d: PyReadonlyArray2<'py, f64>,
        e: PyReadonlyArray1<'py, f64>,
        f: PyReadonlyArray1<'py, f64>,
        x0: PyReadonlyArray1<'py, f64>,
        u_prev: PyReadonlyArray1<'py, f64>,
        reference: PyReadonlyArray1<'py, f64>,
        disturbance: Option<PyReadonlyArray1<'py, f64>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let s = StepArgs::new(model(a, b, c, d, e, f)?, x0, u_prev, reference, disturbance);
        let inner = &mut self.inner;
        let sol = py
            .detach(|| inner.step(&s.model, &s.x0, &s.u_prev, &s.reference, s.disturbance.as_deref()))
            .map_err(mpc_error)?;
        let out = PyDict::new(py);
        out.set_item("u", to_py1(py, &sol.u))?;
        out.set_item("u_sequence", to_py2(py, &sol.u_sequence))?;
        out.set_item("du_sequence", to_py2(py, &sol.du_sequence))?;
        out.set_item("y_pred", to_py2(py, &sol.y_pred))?;
        out.set_item("status", sol.status.as_str())?;
        out.set_item("qp_method", sol.qp_method.as_str())?;
        out.set_item("iterations", sol.iterations)?;
        out.set_item("solve_time_s", sol.solve_time_s)?;
        out.set_item("step_time_s", sol.step_time_s)?;
        out.set_item("fallback", sol.fallback)?;
        out.set_item("max_slack", sol.max_slack)?;
        out.set_item("terminal_slack", sol.terminal_slack)?;
        out.set_item("objective", sol.objective)?;
        out.set_item("solver_rebuilt", sol.solver_rebuilt)?;
        out.set_item("solves", sol.solves)?;
        Ok(out)
    }

    /// The condensed QP of this step: minimise 1/2 z'Hz + g'z + constant s.t. A z <= b.
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (a, b, c, d, e, f, x0, u_prev, reference, disturbance=None))]
    fn condensed_qp<'py>(
        &mut self,
        py: Python<'py>,
        a: PyReadonlyArray2<'py, f64>,
        b: PyReadonlyArray2<'py, f64>,
        c: PyReadonlyArray2<'py, f64>,
        d: PyReadonlyArray2<'py, f64>,
        e: PyReadonlyArray1<'py, f64>,
        f: PyReadonlyArray1<'py, f64>,
        x0: PyReadonlyArray1<'py, f64>,
        u_prev: PyReadonlyArray1<'py, f64>,
        reference: PyReadonlyArray1<'py, f64>,
        disturbance: Option<PyReadonlyArray1<'py, f64>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let s = StepArgs::new(model(a, b, c, d, e, f)?, x0, u_prev, reference, disturbance);
        let qp = self
            .inner
            .condensed_qp(&s.model, &s.x0, &s.u_prev, &s.reference, s.disturbance.as_deref())
            .map_err(mpc_error)?;
        let out = PyDict::new(py);
        out.set_item("H", to_py2(py, &qp.h))?;
        out.set_item("g", to_py1(py, &qp.g))?;
        out.set_item("constant", qp.constant)?;
        out.set_item("A", to_py2(py, &qp.a))?;
        out.set_item("b", to_py1(py, &qp.b))?;
        out.set_item("y0", to_py1(py, &qp.y0))?;
        out.set_item("phi", to_py2(py, &qp.phi))?;
        out.set_item("n_du", qp.n_du)?;
        out.set_item("n_slack_upper", qp.n_slack_upper)?;
        out.set_item("n_slack_lower", qp.n_slack_lower)?;
        out.set_item("n_slack_terminal", qp.n_slack_terminal)?;
        Ok(out)
    }
}

/// d = y_measured - (C x + D u + f).
#[allow(clippy::too_many_arguments)]
#[pyfunction]
#[pyo3(name = "mpc_output_disturbance")]
fn output_disturbance<'py>(
    py: Python<'py>,
    a: PyReadonlyArray2<'py, f64>,
    b: PyReadonlyArray2<'py, f64>,
    c: PyReadonlyArray2<'py, f64>,
    d: PyReadonlyArray2<'py, f64>,
    e: PyReadonlyArray1<'py, f64>,
    f: PyReadonlyArray1<'py, f64>,
    x: PyReadonlyArray1<'py, f64>,
    u: PyReadonlyArray1<'py, f64>,
    y_measured: PyReadonlyArray1<'py, f64>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let m = model(a, b, c, d, e, f)?;
    let dv = mpc_core::output_disturbance(&m, &vec1(&x), &vec1(&u), &vec1(&y_measured)).map_err(mpc_error)?;
    Ok(to_py1(py, &dv))
}

/// JSON of `MpcSettings::default()`: the shipped controller settings, every field (the nested
/// solver settings included). The one home of these defaults; Python reads them from here.
#[pyfunction]
fn mpc_default_settings() -> String {
    MpcSettings::default().to_json()
}

/// JSON of `MpcSettings::criterion_bench()`: the criterion configuration (Np 30, Nc 3, every
/// step constrained, clarabel tolerances 1e-8).
#[pyfunction]
fn mpc_criterion_settings() -> String {
    MpcSettings::criterion_bench().to_json()
}

/// JSON of `MpcSettings::large_bank(np)`: the reduced formulation for hundreds of heaters.
#[pyfunction]
fn mpc_large_bank_settings(np: usize) -> PyResult<String> {
    Ok(MpcSettings::large_bank(np).map_err(mpc_error)?.to_json())
}

/// The 1-based prediction steps that carry the output bounds for these settings (JSON as for
/// `MpcController`; missing fields take the defaults), after validation: `constraint_steps`
/// resolved for the settings' `np`.
#[pyfunction]
fn mpc_resolved_constraint_steps<'py>(py: Python<'py>, settings_json: &str) -> PyResult<Bound<'py, PyList>> {
    let s = MpcSettings::from_json(settings_json).map_err(mpc_error)?;
    PyList::new(py, s.constrained_steps())
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyMpcController>()?;
    m.add_function(wrap_pyfunction!(output_disturbance, m)?)?;
    m.add_function(wrap_pyfunction!(mpc_default_settings, m)?)?;
    m.add_function(wrap_pyfunction!(mpc_criterion_settings, m)?)?;
    m.add_function(wrap_pyfunction!(mpc_large_bank_settings, m)?)?;
    m.add_function(wrap_pyfunction!(mpc_resolved_constraint_steps, m)?)?;
    Ok(())
}
