//! Bindings for the sim part of thermorust._core: conversion only, all logic in sheet_sim.
use crate::errors::{sim_error, value_error};
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use sheet_sim::config::KELVIN;
use sheet_sim::model::burst;
use sheet_sim::{steady, viewfactor, PlantConfig, Roi, Simulator};

fn parse(config_json: &str) -> PyResult<PlantConfig> {
    PlantConfig::from_json(config_json).map_err(sim_error)
}

fn slice1<'a>(name: &str, a: &'a PyReadonlyArray1<'_, f64>) -> PyResult<&'a [f64]> {
    a.as_slice().map_err(|_| value_error(format!("invalid {name}: must be a contiguous float64 array")))
}

fn array2<'py, T: numpy::Element>(
    py: Python<'py>,
    rows: usize,
    cols: usize,
    v: Vec<T>,
) -> PyResult<Bound<'py, PyArray2<T>>> {
    Ok(Array2::from_shape_vec((rows, cols), v).map_err(value_error)?.into_pyarray(py))
}

fn rois_from_array(rois: &PyReadonlyArray2<'_, i64>) -> PyResult<Vec<Roi>> {
    let a = rois.as_array();
    if a.ncols() != 4 {
        return Err(value_error(format!(
            "invalid rois: shape ({}, {}), expected (n_zones, 4) as (row0, row1, col0, col1)",
            a.nrows(),
            a.ncols()
        )));
    }
    let mut out = Vec::with_capacity(a.nrows());
    for (z, r) in a.rows().into_iter().enumerate() {
        if r.iter().any(|&v| v < 0) {
            return Err(value_error(format!(
                "invalid rois[{z}] = {:?}: allowed non-negative pixel indices",
                r.to_vec()
            )));
        }
        out.push(Roi { row0: r[0] as usize, row1: r[1] as usize, col0: r[2] as usize, col1: r[3] as usize });
    }
    Ok(out)
}

fn rois_to_array<'py>(py: Python<'py>, rois: &[Roi]) -> PyResult<Bound<'py, PyArray2<i64>>> {
    let v = rois.iter().flat_map(|r| [r.row0 as i64, r.row1 as i64, r.col0 as i64, r.col1 as i64]).collect();
    array2(py, rois.len(), 4, v)
}

/// The Rust plant simulator; see thermorust.plant.simulated.SimulatedPlant for the public API.
#[pyclass(module = "thermorust._core")]
pub struct SheetSimulator {
    inner: Simulator,
}

#[pymethods]
impl SheetSimulator {
    #[new]
    #[pyo3(signature = (config_json, seed = 0))]
    fn new(config_json: &str, seed: u64) -> PyResult<Self> {
        Ok(SheetSimulator { inner: Simulator::new(parse(config_json)?, seed).map_err(sim_error)? })
    }

    #[getter]
    fn n_heaters(&self) -> usize {
        self.inner.n_heaters()
    }
    #[getter]
    fn n_zones(&self) -> usize {
        self.inner.n_zones()
    }
    #[getter]
    fn time_s(&self) -> f64 {
        self.inner.time_s()
    }
    #[getter]
    fn dt_s(&self) -> f64 {
        self.inner.dt_s()
    }
    #[getter]
    fn stability_limit_s(&self) -> f64 {
        self.inner.stability_limit_s()
    }
    #[getter]
    fn frame_index(&self) -> u64 {
        self.inner.frame_index()
    }
    #[getter]
    fn sag_amplitude_m(&self) -> f64 {
        self.inner.sag_amplitude_m()
    }
    #[getter]
    fn element_capacity_j_k(&self) -> f64 {
        self.inner.element_capacity()
    }

    fn reset(&mut self) {
        self.inner.reset()
    }

    #[getter]
    fn ambient_c(&self) -> f64 {
        self.inner.ambient_c()
    }

    /// Ambient (deg C) from now on; reset() restores the configured one.
    fn set_ambient_c(&mut self, ambient_c: f64) -> PyResult<()> {
        self.inner.set_ambient_c(ambient_c).map_err(sim_error)
    }

    fn apply(&mut self, powers_w: PyReadonlyArray1<'_, f64>) -> PyResult<()> {
        self.inner.apply(slice1("powers_w", &powers_w)?).map_err(sim_error)
    }

    fn powers(&self, py: Python<'_>) -> Py<PyArray1<f64>> {
        PyArray1::from_slice(py, self.inner.powers()).unbind()
    }

    fn advance(&mut self, py: Python<'_>, seconds: f64) -> PyResult<()> {
        let sim = &mut self.inner;
        py.detach(|| sim.advance(seconds)).map_err(sim_error)
    }

    /// One explicit step of length h (tests); h must be in (0, dt].
    fn step(&mut self, h: f64) -> PyResult<()> {
        if !(h.is_finite() && h > 0.0 && h <= self.inner.dt_s()) {
            return Err(value_error(format!("invalid h = {h}: allowed (0, {}] s", self.inner.dt_s())));
        }
        self.inner.step(h);
        Ok(())
    }

    fn read_frame<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<u16>>> {
        let (h, w) = (self.inner.camera().height, self.inner.camera().width);
        let f = self.inner.read_frame();
        array2(py, h, w, f)
    }

    fn zone_temperatures<'py>(&mut self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        let mut z = vec![0.0; self.inner.n_zones()];
        self.inner.zone_temperatures(&mut z);
        PyArray1::from_vec(py, z)
    }

    /// Sheet temperatures in deg C, shape (ny, nx).
    fn sheet_temperatures<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let v = self.inner.sheet_k().iter().map(|t| t - KELVIN).collect();
        array2(py, self.inner.geometry().ny, self.inner.geometry().nx, v)
    }

    fn heater_temperatures<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_vec(py, self.inner.heater_k().iter().map(|t| t - KELVIN).collect())
    }

    /// Set the state (deg C): sheet (ny, nx) and heaters (n_heaters,).
    fn set_state(&mut self, sheet_c: PyReadonlyArray2<'_, f64>, heater_c: PyReadonlyArray1<'_, f64>) -> PyResult<()> {
        let s: Vec<f64> = sheet_c.as_array().iter().map(|t| t + KELVIN).collect();
        let h: Vec<f64> = slice1("heater_c", &heater_c)?.iter().map(|t| t + KELVIN).collect();
        self.inner.set_state(&s, &h).map_err(sim_error)
    }

    #[pyo3(signature = (powers_w, sample_time_s = 6.0))]
    fn run_sequence<'py>(
        &mut self,
        py: Python<'py>,
        powers_w: PyReadonlyArray2<'py, f64>,
        sample_time_s: f64,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let a = powers_w.as_array();
        let nh = self.inner.n_heaters();
        if a.ncols() != nh {
            return Err(value_error(format!(
                "invalid powers_w: shape ({}, {}), expected (n_samples, {nh})",
                a.nrows(),
                a.ncols()
            )));
        }
        let n = a.nrows();
        let flat: Vec<f64> = a.iter().copied().collect();
        let sim = &mut self.inner;
        let out = py.detach(|| sim.run_sequence(&flat, sample_time_s)).map_err(sim_error)?;
        array2(py, n, self.inner.n_zones(), out)
    }

    /// F_{i->h}, shape (ny*nx, n_heaters), at the current sag.
    fn view_factors<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        array2(py, self.inner.n_elements(), self.inner.n_heaters(), self.inner.coupling().view_factors_element_major())
    }

    /// The coupling's layout: (exact heater-element pairs, largest and mean share of an
    /// element's heater coupling carried by the far field); (all pairs, 0, 0) when dense.
    fn coupling_summary(&self) -> (usize, f64, f64) {
        let cp = self.inner.coupling();
        let (mx, mean) = cp.far_fraction();
        (cp.n_exact_pairs(), mx, mean)
    }

    fn rois<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<i64>>> {
        rois_to_array(py, &self.inner.camera().rois)
    }

    /// Cumulative energies in J since reset (sheet terms into the sheet, heater terms into heaters).
    fn energy_ledger<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let l = self.inner.ledger();
        let d = PyDict::new(py);
        d.set_item("sheet_radiation", l.sheet_radiation)?;
        d.set_item("sheet_convection", l.sheet_convection)?;
        d.set_item("sheet_loss", l.sheet_loss)?;
        d.set_item("sheet_conduction", l.sheet_conduction)?;
        d.set_item("heater_power", l.heater_power)?;
        d.set_item("heater_loss", l.heater_loss)?;
        d.set_item("sheet_clamp", l.sheet_clamp)?;
        d.set_item("frame_net", l.frame_net)?;
        d.set_item("sheet_exchange", l.sheet_exchange)?;
        Ok(d)
    }

    /// Unload the sheet and clamp a new one at ambient (heaters, frame and clock carry on).
    fn load_sheet(&mut self) {
        self.inner.load_sheet()
    }

    /// Clamp frame temperature, deg C (ambient without a clamp).
    #[getter]
    fn frame_temperature_c(&self) -> f64 {
        self.inner.frame_k() - KELVIN
    }

    /// Per-zone image quadrilaterals float64[Z, 4, 2] of (column, row) corners.
    fn zone_quads<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, numpy::PyArray3<f64>>> {
        let q = self.inner.zone_quads();
        let v: Vec<f64> = q.iter().flat_map(|c| c.iter().flat_map(|p| *p)).collect();
        numpy::ndarray::Array3::from_shape_vec((q.len(), 4, 2), v).map(|a| a.into_pyarray(py)).map_err(value_error)
    }
}

/// SSR states of one heater over `count` half-cycle slots from `start_slot` (the plant's copy of
/// the firmware schedule, sheet_sim::model::burst).
#[pyfunction]
#[pyo3(signature = (level, heater, window, n_heaters, start_slot = 0, count = None))]
fn burst_pattern(
    level: u8,
    heater: usize,
    window: u32,
    n_heaters: usize,
    start_slot: u64,
    count: Option<u64>,
) -> PyResult<Vec<bool>> {
    if window == 0 || n_heaters == 0 || heater >= n_heaters {
        return Err(value_error(format!(
            "invalid burst_pattern(heater={heater}, window={window}, n_heaters={n_heaters}): allowed window >= 1, 0 <= heater < n_heaters"
        )));
    }
    let count = count.unwrap_or(window as u64);
    Ok((start_slot..start_slot + count).map(|s| burst::heater_on(level, s, heater, window, n_heaters)).collect())
}

/// Default configuration as JSON.
#[pyfunction]
fn default_config_json() -> String {
    PlantConfig::default().to_json()
}

/// Parse + validate a JSON config (unknown keys rejected); returns the complete normalised JSON.
#[pyfunction]
fn validate_config_json(config_json: &str) -> PyResult<String> {
    Ok(parse(config_json)?.to_json())
}

#[pyfunction]
fn rois_from_config_json<'py>(py: Python<'py>, config_json: &str) -> PyResult<Bound<'py, PyArray2<i64>>> {
    let cfg = parse(config_json)?;
    let rois = sheet_sim::rois_from_config(&cfg).map_err(sim_error)?;
    rois_to_array(py, &rois)
}

/// The one zone-averaging path: frame uint16 (H, W) Mono14 counts, rois int64 (Z, 4) as
/// (row0, row1, col0, col1) half-open -> deg C.
#[pyfunction]
#[pyo3(signature = (frame, rois, kelvin_per_count = 0.04))]
fn zone_means<'py>(
    py: Python<'py>,
    frame: PyReadonlyArray2<'py, u16>,
    rois: PyReadonlyArray2<'py, i64>,
    kelvin_per_count: f64,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let a = frame.as_array();
    let (h, w) = (a.nrows(), a.ncols());
    let r = rois_from_array(&rois)?;
    let v = match a.as_slice() {
        Some(s) => sheet_sim::zone_means(s, h, w, &r, kelvin_per_count),
        None => sheet_sim::zone_means(&a.iter().copied().collect::<Vec<_>>(), h, w, &r, kelvin_per_count),
    }
    .map_err(sim_error)?;
    Ok(PyArray1::from_vec(py, v))
}

/// Exact view factor F_{1->2} between parallel rectangles (x0, x1, y0, y1) a distance z apart.
#[pyfunction]
fn view_factor_parallel(r1: [f64; 4], r2: [f64; 4], z: f64) -> PyResult<f64> {
    for (name, r) in [("r1", r1), ("r2", r2)] {
        if !(r.iter().all(|v| v.is_finite()) && r[1] > r[0] && r[3] > r[2]) {
            return Err(value_error(format!(
                "invalid {name} = {r:?}: allowed finite (x0, x1, y0, y1) with x1 > x0, y1 > y0"
            )));
        }
    }
    if !(z.is_finite() && z > 0.0) {
        return Err(value_error(format!("invalid z = {z}: allowed finite value > 0")));
    }
    let a = viewfactor::Rect::new(r1[0], r1[1], r1[2], r1[3]);
    let b = viewfactor::Rect::new(r2[0], r2[1], r2[2], r2[3]);
    Ok(viewfactor::parallel_rect(&a, &b, z))
}

/// Steady state holding zone_refs_c: (powers_w, sheet_c (ny, nx), heater_c). Does not check
/// the power bounds (see steady_state_powers).
type SteadyArrays<'py> = (Bound<'py, PyArray1<f64>>, Bound<'py, PyArray2<f64>>, Bound<'py, PyArray1<f64>>);

#[pyfunction]
fn steady_state<'py>(
    py: Python<'py>,
    config_json: &str,
    zone_refs_c: PyReadonlyArray1<'py, f64>,
) -> PyResult<SteadyArrays<'py>> {
    let cfg = parse(config_json)?;
    let refs = slice1("zone_refs_c", &zone_refs_c)?.to_vec();
    let ss = py.detach(|| steady::steady_state(&cfg, &refs)).map_err(sim_error)?;
    let sheet = ss.sheet_k.iter().map(|t| t - KELVIN).collect();
    Ok((
        PyArray1::from_vec(py, ss.powers_w),
        array2(py, cfg.sheet.ny, cfg.sheet.nx, sheet)?,
        PyArray1::from_vec(py, ss.heater_k.iter().map(|t| t - KELVIN).collect()),
    ))
}

#[pyfunction]
fn steady_state_powers<'py>(
    py: Python<'py>,
    config_json: &str,
    zone_refs_c: PyReadonlyArray1<'py, f64>,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let cfg = parse(config_json)?;
    let refs = slice1("zone_refs_c", &zone_refs_c)?.to_vec();
    let p = py.detach(|| steady::steady_state_powers(&cfg, &refs)).map_err(sim_error)?;
    Ok(PyArray1::from_vec(py, p))
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<SheetSimulator>()?;
    m.add_function(wrap_pyfunction!(default_config_json, m)?)?;
    m.add_function(wrap_pyfunction!(validate_config_json, m)?)?;
    m.add_function(wrap_pyfunction!(rois_from_config_json, m)?)?;
    m.add_function(wrap_pyfunction!(zone_means, m)?)?;
    m.add_function(wrap_pyfunction!(view_factor_parallel, m)?)?;
    m.add_function(wrap_pyfunction!(steady_state, m)?)?;
    m.add_function(wrap_pyfunction!(steady_state_powers, m)?)?;
    m.add_function(wrap_pyfunction!(burst_pattern, m)?)?;
    Ok(())
}
