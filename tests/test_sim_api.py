"""SimulatedPlant API: Plant protocol, run_sequence semantics, fast/full camera path identity."""

from __future__ import annotations

import numpy as np
import pytest

from thermorust.config.plant import PAPER_SIM_REFERENCE_C, PlantConfig
from thermorust.plant.camera import zone_means, zone_rois
from thermorust.plant.protocol import Plant
from thermorust.plant.simulated import SimulatedPlant, steady_state_powers


def test_implements_plant_protocol() -> None:
    p = SimulatedPlant()
    assert isinstance(p, Plant)
    assert (p.n_heaters, p.n_zones, p.p_max_w, p.ambient_c) == (15, 15, 500.0, 21.0)
    assert p.read_frame().shape == (256, 320) and p.read_frame().dtype == np.uint16
    assert p.sheet_temperatures().shape == (20, 30)
    np.testing.assert_allclose(p.heater_temperatures(), 21.0, atol=1e-9)


def test_run_sequence_matches_step_api_bit_for_bit() -> None:
    rng = np.random.default_rng(1)
    u = rng.uniform(0, 500, size=(12, 15))
    a, b = SimulatedPlant(seed=7), SimulatedPlant(seed=7)
    ya = a.run_sequence(u, 6.0)
    yb = []
    for k in range(len(u)):
        yb.append(b.zone_temperatures())
        b.apply(u[k])
        b.advance(6.0)
    np.testing.assert_array_equal(ya, np.array(yb))
    np.testing.assert_array_equal(a.sheet_temperatures(), b.sheet_temperatures())
    assert a.time_s == pytest.approx(72.0)
    # row 0 is measured before any power is applied: ambient within noise
    assert np.all(np.abs(ya[0] - 21.0) < 0.05)


def test_long_run_sequence_pipeline_matches_short_sequential_calls() -> None:
    # 300 rows take the two-thread pipeline (>= 256); 120 + 180 rows each run sequentially.
    rng = np.random.default_rng(2)
    u = rng.uniform(0, 500, size=(300, 15))
    a, b = SimulatedPlant(seed=5), SimulatedPlant(seed=5)
    ya = a.run_sequence(u, 6.0)
    yb = np.vstack([b.run_sequence(u[:120], 6.0), b.run_sequence(u[120:], 6.0)])
    np.testing.assert_array_equal(ya, yb)
    np.testing.assert_array_equal(a.sheet_temperatures(), b.sheet_temperatures())
    np.testing.assert_array_equal(a.heater_temperatures(), b.heater_temperatures())
    np.testing.assert_array_equal(a.zone_temperatures(), b.zone_temperatures())  # same frame counter


def test_fast_zone_path_equals_full_frame_path() -> None:
    a, b = SimulatedPlant(seed=11), SimulatedPlant(seed=11)
    for p in (a, b):
        p.apply(np.linspace(0, 500, 15))
        p.advance(300.0)
    rois = zone_rois(PlantConfig.default())
    for _ in range(3):
        fast = a.zone_temperatures()
        full = zone_means(b.read_frame(), rois)
        np.testing.assert_array_equal(fast, full)


def test_close_turns_heaters_off_and_context_manager() -> None:
    with SimulatedPlant() as p:
        p.apply(np.full(15, 400.0))
        p.advance(60.0)
    np.testing.assert_array_equal(p.powers(), 0.0)
    p.close()  # idempotent


def test_reset_restores_initial_state() -> None:
    p = SimulatedPlant(seed=2)
    y0 = p.zone_temperatures()
    p.apply(np.full(15, 300.0))
    p.advance(120.0)
    p.reset()
    assert p.time_s == 0.0
    np.testing.assert_array_equal(p.zone_temperatures(), y0)


def test_steady_state_powers_hold_the_paper_map() -> None:
    cfg = PlantConfig.default()
    pw = steady_state_powers(cfg, PAPER_SIM_REFERENCE_C)
    assert np.all(pw >= 0) and pw.max() <= 0.85 * cfg.heaters.p_max_w
    p = SimulatedPlant(cfg)
    p.apply(pw)
    p.advance(4000.0)
    np.testing.assert_allclose(p.zone_temperatures(), PAPER_SIM_REFERENCE_C, atol=0.05)
