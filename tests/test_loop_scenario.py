"""Scenario files: the shipped ones load, bad files fail with the key named."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from thermorust.config.scenario import Scenario, builtin_names, load_scenario

PAPER_SIM = [165.5, 130.3, 118.2, 167.5, 127.6, 117, 165.4, 125.5, 114.8, 166.9, 129.8, 117.1, 167, 136.3, 119.7]
PAPER_LAB = [83, 66, 51, 84, 70, 55, 85, 75, 56, 85, 71, 54, 83, 66, 53]


def test_shipped_scenarios_carry_the_paper_maps() -> None:
    assert {"paper-sim", "paper-lab-refs"} <= set(builtin_names())
    sim = load_scenario("paper-sim")
    assert np.array_equal(sim.reference(), PAPER_SIM)
    assert (sim.duration_s, sim.sample_time_s, sim.ambient_c, sim.n_steps) == (1500.0, 6.0, 21.0, 250)
    assert sim.snapshot_times_s == (100.0, 200.0, 900.0)
    lab = load_scenario("paper-lab-refs")
    assert np.array_equal(lab.reference(), PAPER_LAB)


def _write(tmp_path: Path, body: str) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(body, encoding="utf-8")
    return p


GOOD = 'schema_version = 1\nname = "mine"\nduration_s = 60.0\nreference_c = [50.0, 60.0]\n'


def test_user_file_roundtrip(tmp_path: Path) -> None:
    s = load_scenario(_write(tmp_path, GOOD + "[controller]\nbeta = 0.5\n"))
    assert s.n_zones == 2 and s.n_steps == 10 and s.controller == {"beta": 0.5}
    assert Scenario.from_dict(s.to_dict()) == s
    assert s.with_overrides(duration_s=120.0).n_steps == 20


@pytest.mark.parametrize(
    "body, match",
    [
        (GOOD + "durration_s = 3\n", "durration_s"),
        (GOOD.replace("schema_version = 1", "schema_version = 3"), "schema_version"),
        (GOOD.replace("duration_s = 60.0", "duration_s = 61.0"), "multiple of sample_time_s"),
        (GOOD.replace("[50.0, 60.0]", "[50.0, 10.0]"), r"reference_c\[1\].*ambient"),
        (GOOD.replace("[50.0, 60.0]", "[50.0, 900.0]"), r"reference_c\[1\]"),
        (GOOD.replace("[50.0, 60.0]", '[50.0, "hot"]'), r"reference_c\[1\]"),
        (GOOD + "sample_time_s = -6.0\n", "sample_time_s"),
        (GOOD + "snapshot_times_s = [10.0, 100.0]\n", r"snapshot_times_s\[1\]"),
        (GOOD + "seed = -1\n", "seed"),
        (GOOD + "ambient_c = 400\n", "ambient_c"),
        (GOOD.replace('name = "mine"\n', ""), "name"),
        (GOOD + "plant = 3\n", r"\[plant\]"),
        ("schema_version = 1\nname = [", "not valid TOML"),
        (GOOD + "[controller]\nhorizon = 3\n", r"scenario file .*s\.toml.*\[controller\].*'horizon'"),
        (GOOD + "[controller]\ndu_max = inf\n", r"scenario file .*\[controller\].*du_max = inf; must be a finite"),
        (GOOD + "[controller]\ndisturbance_gain = true\n", r"\[controller\].*disturbance_gain = True"),
    ],
)
def test_bad_files_name_the_problem(tmp_path: Path, body: str, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        load_scenario(_write(tmp_path, body))


def test_unknown_name_lists_the_shipped_ones() -> None:
    with pytest.raises(ValueError, match="paper-sim"):
        load_scenario("paper-simm")


def test_plant_overrides_and_ambient_reach_the_simulator_config(tmp_path: Path) -> None:
    from thermorust.config.scenario import plant_config
    from thermorust.plant.simulated import simulated_plant

    body = GOOD.replace("[50.0, 60.0]", "[50.0] ") + "ambient_c = 25.0\n[plant.environment]\nh_top_w_m2k = 7.5\n"
    body = body.replace("reference_c = [50.0] ", "reference_c = " + str([60.0] * 15))
    s = load_scenario(_write(tmp_path, body))
    cfg = plant_config(s)
    assert cfg.environment.h_top_w_m2k == 7.5 and cfg.environment.ambient_c == 25.0
    with simulated_plant(s) as plant:
        assert plant.n_zones == 15
        assert np.allclose(plant.zone_temperatures(), 25.0, atol=0.2)  # starts at the scenario's ambient
    bad = s.with_overrides(plant={"environment": {"h_top": 7.5}})
    with pytest.raises(ValueError, match=r"environment\.'h_top'"):
        plant_config(bad)
    with pytest.raises(ValueError, match="'heaterz'"):
        plant_config(s.with_overrides(plant={"heaterz": {}}))
