"""Production cycles: the [production] scenario table, the sheet-cycle plant, `thermorust run`.

Reduced sizes: full-size figures come from ``benchmarks/lab_like_transfer.py``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from thermorust.analysis.metrics import compute_metrics
from thermorust.cli.app import main
from thermorust.config.plant import PlantConfig
from thermorust.config.production import ProductionSettings
from thermorust.config.scenario import Scenario, load_scenario, plant_config
from thermorust.experiments.production import SheetCyclePlant, production_spread
from thermorust.plant.simulated import SimulatedPlant
from thermorust.store.run_store import RunStore

REF = [60.0] * 15


def _scenario(**extra: Any) -> dict[str, Any]:
    return {"schema_version": 2, "name": "p", "reference_c": REF, "duration_s": 60.0, **extra}


def _small() -> PlantConfig:
    return PlantConfig.default().replace(sheet={"nx": 7, "ny": 5}, heaters={"gap_m": 0.08})


# ----------------------------------------------------------------------------- the table
def test_production_table_is_parsed_and_round_trips() -> None:
    s = Scenario.from_dict(_scenario(production={"sheets": 3, "unload_s": 30, "idle_power_w": 80, "warmup_s": 120}))
    p = s.production
    assert p == ProductionSettings(sheets=3, unload_s=30.0, idle_power_w=80.0, warmup_s=120.0, heat_s=60.0)
    again = Scenario.from_dict(s.to_dict())
    assert again.production == p and again.to_dict() == s.to_dict()
    # the time per sheet is the scenario's duration, also after a change of it
    assert s.with_overrides(duration_s=120.0).production.heat_s == 120.0
    assert "production" not in load_scenario("paper-sim").to_dict()  # one-sheet scenarios unchanged


@pytest.mark.parametrize(
    ("table", "match"),
    [
        ({"sheets": 0}, r"production.sheets = 0: allowed an integer in \[1, 1000\]"),
        ({"sheets": 2.0}, r"production.sheets = 2.0"),
        ({"sheets": True}, r"production.sheets = True"),
        ({"sheets": 2, "unload_s": -1}, r"production.unload_s = -1: allowed a number in \[0, 1e\+06\]"),
        ({"sheets": 2, "idle_power_w": "100"}, r"production.idle_power_w = '100'"),
        ({"sheets": 2, "warmup_s": float("nan")}, r"production.warmup_s = nan"),
        ({"sheets": 2, "heat_s": 100.0}, r"unknown \[production\] key\(s\) \['heat_s'\]"),
        ({"sheets": 2, "hold": 1}, r"unknown \[production\] key\(s\) \['hold'\]"),
        ({"unload_s": 1.0}, r"needs sheets = N"),
        ([1, 2], r"invalid \[production\] = \[1, 2\]"),
    ],
)
def test_bad_production_tables_name_key_value_and_allowed(table: Any, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        Scenario.from_dict(_scenario(production=table))


def test_production_needs_schema_2_and_no_events() -> None:
    with pytest.raises(ValueError, match=r"\[production\] need schema_version = 2"):
        Scenario.from_dict({**_scenario(production={"sheets": 2}), "schema_version": 1})
    event = {"t_s": 10.0, "kind": "reference", "reference_c": 70.0}
    with pytest.raises(ValueError, match=r"\[production\] with \[\[events\]\]: allowed one of them"):
        Scenario.from_dict(_scenario(production={"sheets": 2}, events=[event]))


def test_plant_preset_is_the_base_of_the_plant_table() -> None:
    s = Scenario.from_dict(_scenario(plant_preset="lab-like", plant={"optics": {"blur_sigma_px": 0.5}}))
    cfg = plant_config(s)
    lab = PlantConfig.preset("lab-like")
    assert cfg.to_dict()["optics"] == {**lab.to_dict()["optics"], "blur_sigma_px": 0.5}
    assert cfg.to_dict()["clamp"] == lab.to_dict()["clamp"]
    assert plant_config(s, PlantConfig.default()).to_dict()["clamp"]["enabled"] is False  # --config replaces it
    with pytest.raises(ValueError, match=r"invalid plant preset = 'lab-likes': allowed \['nominal', 'lab-like'"):
        Scenario.from_dict(_scenario(plant_preset="lab-likes"))
    shipped = load_scenario("production-lab-like")
    assert shipped.plant_preset == "lab-like" and shipped.production.sheets == 5 and shipped.production.warmup_s > 0


# ----------------------------------------------------------------------------- the plant
def test_sheet_cycle_warms_the_bank_then_loads_cold_sheets_and_restarts_the_clock() -> None:
    cfg = _small()
    settings = ProductionSettings(sheets=3, unload_s=30.0, idle_power_w=120.0, warmup_s=600.0, heat_s=60.0)
    cycle = SheetCyclePlant(SimulatedPlant(cfg, seed=1), settings)
    # the same history on a plain plant: idle for the warm-up, a new sheet; the sheet as heated, idle again
    plain = SimulatedPlant(cfg, seed=1)
    plain.reset()
    plain.apply(np.full(15, 120.0))
    plain.advance(600.0)
    cycle.next_sheet()
    cycle.reset()
    assert cycle.sheet == 1 and cycle.time_s == 0.0
    amb = cfg.environment.ambient_c
    np.testing.assert_array_equal(cycle.inner.sheet_temperatures(), np.full((5, 7), amb))  # a fresh sheet
    np.testing.assert_allclose(cycle.inner.heater_temperatures(), plain.heater_temperatures(), rtol=1e-12)
    assert np.all(cycle.inner.heater_temperatures() > amb + 100.0)  # the bank is warm before sheet 1
    cycle.apply(np.full(15, 400.0))
    cycle.advance(60.0)
    assert cycle.time_s == pytest.approx(60.0)
    hot = cycle.inner.heater_temperatures().copy()
    cycle.close()  # end of sheet 1: every heater off
    np.testing.assert_array_equal(cycle.inner.powers(), np.zeros(15))
    cycle.next_sheet()
    cycle.reset()
    assert cycle.sheet == 2 and cycle.time_s == 0.0 and cycle.inner.time_s == pytest.approx(690.0)
    np.testing.assert_array_equal(cycle.inner.sheet_temperatures(), np.full((5, 7), amb))
    # 30 s at 120 W after 400 W: the elements cooled towards the idle state, still hotter than it
    now = cycle.inner.heater_temperatures()
    assert np.all(now < hot) and np.all(now > plain.heater_temperatures())
    np.testing.assert_array_equal(cycle.inner.powers(), np.full(15, 120.0))
    assert cycle.configuration()["production"] == {**settings.to_dict(), "sheet": 2}
    cycle.finish()
    np.testing.assert_array_equal(cycle.inner.powers(), np.zeros(15))


def test_sheet_cycle_refuses_a_plant_without_load_sheet_and_an_idle_power_above_p_max() -> None:
    from loop_harness import ModelPlant, fit_linear_model

    with pytest.raises(ValueError, match="cannot load a sheet"):
        SheetCyclePlant(ModelPlant(fit_linear_model()), ProductionSettings())
    with pytest.raises(ValueError, match=r"production.idle_power_w = 600: allowed \[0, 500\] W"):
        SheetCyclePlant(SimulatedPlant(_small()), ProductionSettings(idle_power_w=600.0))


def test_spread_is_max_minus_min_and_none_when_a_sheet_never_settled() -> None:
    per = [
        {"max_overshoot": 0.5, "settling_time_s": 180.0, "avg_error_after_1000s": 0.3, "max_error_after_1000s": 1.0},
        {"max_overshoot": 1.2, "settling_time_s": 204.0, "avg_error_after_1000s": 0.2, "max_error_after_1000s": 0.9},
    ]
    sp = production_spread(per)
    assert sp["settling_time_s_spread"] == 24.0 and sp["settling_time_s_worst"] == 204.0
    assert sp["max_overshoot_spread"] == pytest.approx(0.7) and sp["max_overshoot_worst"] == 1.2
    sp = production_spread([*per, {**per[0], "settling_time_s": None}])
    assert sp["settling_time_s_spread"] is None and sp["max_overshoot_worst"] == 1.2


# ----------------------------------------------------------------------------- thermorust run
def test_run_command_runs_the_shipped_production_scenario(tmp_path: Path) -> None:
    """production-lab-like at 60 s per sheet with a small nominal-plant model: five stored runs,
    per-sheet metrics equal to those recomputed from each run's rows, the spread across them."""
    from thermorust.experiments.pipeline import identify

    ident = identify(PlantConfig.default(), 1200, 0, tmp_path / "model")
    out, db = tmp_path / "out", tmp_path / "runs.sqlite"
    argv = ["run", "production-lab-like", "--model", str(ident.model_path), "--duration", "60"]
    assert main([*argv, "--store", str(db), "--out", str(out), "--no-progress", "--set", "np=10"]) == 0
    doc = json.loads((out / "metrics.json").read_text())
    prod = doc["production"]
    assert prod["settings"] == {"sheets": 5, "unload_s": 60.0, "idle_power_w": 100.0, "warmup_s": 600.0}
    assert doc["status"] == "completed" and len(prod["per_sheet"]) == 5 and prod["heat_s"] == 60.0
    own = []
    with RunStore(db) as store:
        assert store.run_ids() == doc["run_ids"]
        for i, sheet in enumerate(prod["per_sheet"]):
            run = store.load_run(sheet["run_id"])
            info = store.run_info(sheet["run_id"])
            assert info["scenario_name"] == f"production-lab-like sheet {i + 1}/5" and run.n_samples == 11
            assert info["plant_config"]["production"]["sheet"] == i + 1
            assert info["plant_config"]["optics"]["enabled"] is True  # the lab-like plant
            assert run.time_s[0] == 0.0 and run.time_s[-1] == pytest.approx(60.0)
            # a fresh sheet at ambient: uniform (the camera reads it warmer: the idling bank's reflection)
            first = run.temperatures_c[0]
            assert np.ptp(first) < 0.5 and 21.0 < first.mean() < 40.0, first
            m = compute_metrics(run.time_s, run.temperatures_c, run.reference_c, run.step_time_s, run.fallback)
            own.append(m)
            for key in ("max_overshoot", "settling_time_s", "avg_error_after_1000s"):
                assert sheet[key] == (None if m[key] is None else pytest.approx(m[key], rel=1e-12)), key
            assert (out / f"sheet-{i + 1}" / "report.md").is_file()
    overshoots = [m["max_overshoot"] for m in own]
    assert prod["spread"]["max_overshoot_spread"] == pytest.approx(max(overshoots) - min(overshoots))
    assert doc["max_overshoot"] == pytest.approx(max(overshoots))
    report = (out / "report.md").read_text()
    assert "# Production cycle: production-lab-like" in report and report.count("| completed |") == 5
    assert "a 600 s bank warm-up at 100 W per heater" in report


def test_a_production_scenario_is_not_run_as_one_closed_loop(tmp_path: Path) -> None:
    from loop_harness import fit_linear_model
    from thermorust.errors import UserInputError
    from thermorust.experiments.pipeline import run_scenario

    with RunStore(tmp_path / "r.sqlite") as store, pytest.raises(UserInputError, match=r"has a \[production\] table"):
        run_scenario(load_scenario("production-lab-like"), fit_linear_model(), "m.json", store)
