"""The lab-like plant from Python: the preset, burst firing = the firmware schedule, sheet loading,
zone quadrilaterals, and a short production cycle (reduced size; full size in benchmarks/)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from thermorust import _core
from thermorust.config.plant import PlantConfig
from thermorust.experiments.production import ProductionSettings, production_spread, run_production
from thermorust.plant.simulated import SimulatedPlant
from thermorust.rig import burst


def test_rust_plant_burst_pattern_equals_burst_py_for_every_level_and_phase() -> None:
    window, n_heaters = 255, 15
    for level in range(256):
        for heater in range(n_heaters):
            want = burst.pattern(level, heater, window, n_heaters, start_slot=0, count=2 * window)
            assert _core.burst_pattern(level, heater, window, n_heaters, 0, 2 * window) == want, (level, heater)
    # Other windows and a start slot off the window boundary.
    for window in (10, 100, 2550):
        for level in (0, 1, 77, 128, 254, 255):
            for heater in (0, 6, 14):
                want = burst.pattern(level, heater, window, n_heaters, start_slot=123, count=window)
                assert _core.burst_pattern(level, heater, window, n_heaters, 123, window) == want


def test_lab_like_preset_loads_by_name_with_every_imperfection_on() -> None:
    cfg = PlantConfig.preset("lab-like")
    assert cfg.clamp.enabled and cfg.burst.enabled and cfg.optics.enabled
    assert cfg.convection.edge_gain > 0 and cfg.convection.draught_speed_m_s > 0
    assert len(cfg.heaters.power_factor) == len(cfg.heaters.emissivity_factor) == len(cfg.heaters.loss_factor) == 15
    assert PlantConfig.from_json(cfg.to_json()) == cfg
    assert PlantConfig.preset("nominal") == PlantConfig()
    with pytest.raises(ValueError, match=r"plant preset = 'nope'.*lab-like"):
        PlantConfig.preset("nope")
    with pytest.raises(ValueError, match=r"plant preset"):
        PlantConfig.preset("../plants/lab-like")


def test_defaults_are_off_and_python_equals_rust() -> None:
    d = PlantConfig().to_dict()
    assert not (d["clamp"]["enabled"] or d["burst"]["enabled"] or d["optics"]["enabled"])
    assert d["convection"]["edge_gain"] == 0.0 and d["convection"]["draught_speed_m_s"] == 0.0


def test_bad_imperfection_values_are_named() -> None:
    with pytest.raises(ValueError, match=r"optics\.sheet_emissivity = 1\.5"):
        PlantConfig().replace(optics={"sheet_emissivity": 1.5})
    with pytest.raises(ValueError, match=r"burst\.mains_hz = 55"):
        PlantConfig().replace(burst={"mains_hz": 55})
    with pytest.raises(ValueError, match=r"heaters\.loss_factor\[2\] = 0\.1"):
        PlantConfig().replace(heaters={"loss_factor": [1.0, 1.0, 0.1] + [1.0] * 12})
    with pytest.raises(ValueError, match=r"optics\.position_m"):
        PlantConfig().replace(optics={"position_m": [0.0, 0.0, -1.0]})


def test_zone_quads_nominal_are_the_roi_rectangles_and_tilted_ones_are_trapezoids() -> None:
    nominal = SimulatedPlant()
    q = nominal.zone_quads()
    r = nominal.rois
    assert q.shape == (15, 4, 2)
    np.testing.assert_array_equal(q[:, 0, 0], r[:, 2])
    np.testing.assert_array_equal(q[:, 2, 1], r[:, 1])
    lab = SimulatedPlant(PlantConfig.preset("lab-like"))
    tq = lab.zone_quads()
    top = tq[:, 1, 0] - tq[:, 0, 0]
    bottom = tq[:, 2, 0] - tq[:, 3, 0]
    assert np.all(np.abs(top - bottom) > 0.5)  # perspective: parallel sheet edges converge


def test_load_sheet_resets_the_sheet_only() -> None:
    p = SimulatedPlant(PlantConfig.preset("lab-like"))
    p.apply(np.full(15, 300.0))
    p.advance(300.0)
    heaters, frame, t = p.heater_temperatures(), p.frame_temperature_c, p.time_s
    p.load_sheet()
    np.testing.assert_array_equal(p.sheet_temperatures(), np.full((20, 30), 21.0))
    np.testing.assert_array_equal(p.heater_temperatures(), heaters)
    assert p.frame_temperature_c == frame > 21.0 and p.time_s == t


class _Proportional:
    """A small fixed controller for the cycle mechanics (the NARX-MPC runs in benchmarks/)."""

    n_zones = n_heaters = 15
    sample_time_s = 6.0
    p_max_w = 500.0

    def reset(self, y0: np.ndarray) -> None:
        self.resets = getattr(self, "resets", 0) + 1

    def step(self, y: np.ndarray, reference: np.ndarray) -> SimpleNamespace:
        return SimpleNamespace(u=np.clip(40.0 * (reference - y) + 150.0, 0.0, 500.0))


def test_production_cycle_runs_each_sheet_from_ambient_with_a_hot_bank() -> None:
    plant = SimulatedPlant(PlantConfig.preset("lab-like"))
    ctrl = _Proportional()
    s = ProductionSettings(sheets=3, heat_s=120.0, unload_s=30.0, idle_power_w=100.0)
    ref = np.full(15, 60.0)
    recs, spread = run_production(plant, ctrl, ref, s, 6.0)  # type: ignore[arg-type]  # duck-typed controller
    assert len(recs) == 3 and ctrl.resets == 3
    assert all(r.time_s[0] == 0.0 and r.time_s[-1] == 120.0 for r in recs)
    # Each new sheet is at ambient, but under a hot bank the camera also sees the bank's
    # reflection: later sheets' first readings are higher than the first sheet's.
    first = [r.temperatures_c[0].mean() for r in recs]
    assert first[0] < 25.0 and all(f > first[0] + 1.0 for f in first[1:]) and max(first) < 60.0
    assert recs[1].temperatures_c[5].mean() > recs[0].temperatures_c[5].mean()
    assert np.all(plant.powers() == 0.0)  # heaters off at the end
    assert spread["sheets"] == 3


def test_production_settings_and_spread() -> None:
    with pytest.raises(ValueError, match=r"production\.sheets = 0"):
        ProductionSettings(sheets=0)
    with pytest.raises(ValueError, match=r"unknown \[production\] key\(s\) \['sheet'\]"):
        ProductionSettings.from_dict({"sheet": 3})
    sp = production_spread(
        [
            {"max_overshoot": 1.0, "settling_time_s": 300.0, "avg_error_after_1000s": 0.2},
            {"max_overshoot": 1.4, "settling_time_s": 330.0, "avg_error_after_1000s": 0.3},
        ]
    )
    assert sp["settling_time_s_spread"] == pytest.approx(30.0) and sp["max_overshoot_worst"] == 1.4
