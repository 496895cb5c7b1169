"""The Rust simulator against the independent numpy implementation of the same equations."""

from __future__ import annotations

import numpy as np
import pytest

from sim_reference import KELVIN, ReferenceCamera, ReferencePlant, view_factors, zone_means_np
from thermorust import _core
from thermorust.config.plant import PlantConfig
from thermorust.plant.simulated import SimulatedPlant


def _start(cfg: PlantConfig, seed: int, sheet_c: float) -> tuple[SimulatedPlant, ReferencePlant]:
    rng = np.random.default_rng(seed)
    sheet = sheet_c + 20.0 * rng.standard_normal((cfg.sheet.ny, cfg.sheet.nx))
    heat = rng.uniform(150.0, 500.0, cfg.n_heaters)
    powers = rng.uniform(0.0, cfg.heaters.p_max_w, cfg.n_heaters)
    rust = SimulatedPlant(cfg)
    rust.set_state(sheet, heat)
    rust.apply(powers)
    ref = ReferencePlant(cfg.to_dict())
    ref.t = sheet.ravel() + KELVIN
    ref.theta = heat + KELVIN
    ref.p = powers
    return rust, ref


# Sag recomputes exact view factors every numpy step: a 15 x 10 grid keeps that affordable.
@pytest.mark.parametrize("sag,exact,grid", [(False, False, (30, 20)), (True, False, (15, 10)), (True, True, (15, 10))])
def test_rust_matches_numpy_over_1000_steps(sag: bool, exact: bool, grid: tuple[int, int]) -> None:
    cfg = PlantConfig.default().replace(
        sag={"enabled": sag, "exact_view_factors": exact}, sheet={"nx": grid[0], "ny": grid[1]}
    )
    rust, ref = _start(cfg, 5, 120.0 if sag else 60.0)
    start = ref.t.copy()
    rust.advance(1000 * cfg.solver.dt_s)
    ref.advance(1000 * cfg.solver.dt_s)
    if sag:
        assert rust.sag_amplitude_m > 0.5 * cfg.sag.max_m
        assert rust.sag_amplitude_m == pytest.approx(ref.sag_s, rel=1e-9)
    sheet = rust.sheet_temperatures().ravel() + KELVIN
    assert np.abs(sheet - start).max() > 10.0  # the run really moved the state
    np.testing.assert_allclose(sheet, ref.t, rtol=1e-9, atol=0)
    np.testing.assert_allclose(rust.heater_temperatures() + KELVIN, ref.theta, rtol=1e-9, atol=0)
    # C-13 cancels terms of order z^2 ln z: absolute agreement ~1e-14 on small factors
    np.testing.assert_allclose(rust.view_factors(), ref.last_f, rtol=1e-10, atol=1e-13)


def test_reference_view_factors_match_rust_on_a_coarse_odd_grid() -> None:
    cfg = PlantConfig.default().replace(sheet={"nx": 7, "ny": 5}, zones={"rows": 5, "cols": 3}, heaters={"gap_m": 0.08})
    plant = SimulatedPlant(cfg)
    ref = ReferencePlant(cfg.to_dict())
    np.testing.assert_allclose(plant.view_factors(), ref._f_flat, rtol=1e-11, atol=1e-14)
    one = view_factors(np.array([[0, 1, 0, 1.0]]), np.array([[0, 1, 0, 1.0]]), np.array([1.0]))[0, 0]
    assert one == pytest.approx(_core.view_factor_parallel((0, 1, 0, 1), (0, 1, 0, 1), 1.0), rel=1e-14)


def test_camera_frames_identical_to_numpy_reference() -> None:
    cfg = PlantConfig.default()
    plant = SimulatedPlant(cfg, seed=123)
    plant.apply(np.linspace(50, 500, 15))
    plant.advance(240.0)
    cam = ReferenceCamera(cfg.to_dict())
    sheet_k = plant.sheet_temperatures().ravel() + KELVIN
    frame = plant.read_frame()  # frame index 0
    np.testing.assert_array_equal(frame, cam.frame(sheet_k, 123, 0))
    zt = plant.zone_temperatures()  # frame index 1, fast path
    np.testing.assert_allclose(zt, zone_means_np(cam.frame(sheet_k, 123, 1), plant.rois), rtol=0, atol=1e-9)
