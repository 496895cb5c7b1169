"""The full-power settling bound: its definition through another plant path, and that it bounds."""

from __future__ import annotations

import numpy as np
import pytest

from thermorust.analysis.settling_bound import full_power_settling_bound, scenario_settling_bound
from thermorust.config.plant import PlantConfig
from thermorust.config.scenario import load_scenario
from thermorust.plant.simulated import SimulatedPlant

REF = load_scenario("paper-sim").reference()


def _first_reach(y: np.ndarray, r: np.ndarray, ts: float, band: float = 10.0) -> np.ndarray:
    hit = y >= r[None, :] - band
    assert hit.any(axis=0).all()
    return np.argmax(hit, axis=0) * ts


def test_bound_equals_a_sample_by_sample_full_power_run() -> None:
    b = full_power_settling_bound(PlantConfig.default(), REF, horizon_s=420.0)
    # the same definition through apply / advance / zone_temperatures (one frame per sample)
    ys = []
    with SimulatedPlant(PlantConfig.default(), seed=0) as p:
        for _ in range(71):
            ys.append(p.zone_temperatures())
            p.apply(np.full(p.n_heaters, p.p_max_w))
            p.advance(6.0)
    times = _first_reach(np.array(ys), REF, 6.0)
    assert b.zone_times_s == times.tolist()
    assert b.bound_s == times.max() and b.last_zone == int(np.argmax(times))
    assert b.ratio(2 * b.bound_s) == 2.0 and b.ratio(None) is None


def test_no_input_within_the_bounds_reaches_the_band_sooner() -> None:
    """Heat flows only from the heaters to the sheet: less power never heats a zone faster."""
    b = full_power_settling_bound(PlantConfig.default(), REF, horizon_s=600.0)
    rng = np.random.default_rng(4)
    for trial in range(2):
        u = rng.uniform(300.0, 500.0, (101, 15)) if trial == 0 else np.full((101, 15), 450.0)
        with SimulatedPlant(PlantConfig.default(), seed=0) as p:
            y = p.run_sequence(u, 6.0)
        times = _first_reach(y, REF, 6.0)
        assert np.all(times >= np.array(b.zone_times_s))
        assert times.max() > b.bound_s


def test_scenario_bound_uses_its_plant_and_bad_arguments_are_named() -> None:
    s = load_scenario("paper-sim")
    near = scenario_settling_bound(s.with_overrides(plant={"heaters": {"gap_m": 0.12}}))
    nominal = scenario_settling_bound(s)
    assert near.bound_s is not None and nominal.bound_s is not None and near.bound_s < nominal.bound_s
    with pytest.raises(ValueError, match="band_c"):
        full_power_settling_bound(PlantConfig.default(), REF, band_c=0.0)
    with pytest.raises(ValueError, match="reference_c"):
        full_power_settling_bound(PlantConfig.default(), REF[:3])
    # a map out of reach within the horizon has no bound
    short = full_power_settling_bound(PlantConfig.default(), REF, horizon_s=60.0)
    assert short.bound_s is None and short.ratio(300.0) is None
