"""Supply circuits: from the plant's configuration (the rig file's [power] table) into the
NARX-MPC's QP, binding in a closed loop."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from loop_harness import REF, ModelPlant, fit_linear_model
from thermorust.config.controller import ControllerSettings, plant_circuits
from thermorust.config.scenario import Scenario
from thermorust.experiments.pipeline import narx_mpc_for

LIMIT_W = 450.0


class CircuitPlant(ModelPlant):
    """The harness plant, declaring the rig's supply circuits in its configuration."""

    def configuration(self) -> dict[str, Any]:
        return {"rig": {"power": {"circuits": [[0, 1], [2]], "circuit_limits_w": [LIMIT_W, 500.0]}}}


def test_plant_circuits_read_from_the_configuration() -> None:
    assert plant_circuits({"rig": {"power": {"circuits": [[0, 1]], "circuit_limits_w": [300]}}}) == (
        {"heaters": [0, 1], "limit_w": 300.0},
    )
    assert plant_circuits({"sheet": {}}) == ()  # the simulator declares none
    with pytest.raises(ValueError, match=r"circuits\[0\].limit_w"):
        ControllerSettings(circuits=({"heaters": [0], "limit_w": -1.0},))
    with pytest.raises(ValueError, match=r"circuits\[0\]"):
        ControllerSettings(circuits=({"heaters": [0]},))


def test_the_circuit_limit_binds_on_every_sample_of_a_heat_up() -> None:
    model = fit_linear_model()
    plant = CircuitPlant(model)
    scenario = Scenario(name="circuits", reference_c=tuple(REF), duration_s=240.0)
    ctrl = narx_mpc_for(scenario, plant, model, "model.json", {"nc": 2})
    assert ctrl.settings.circuits == ({"heaters": [0, 1], "limit_w": LIMIT_W}, {"heaters": [2], "limit_w": 500.0})
    free = narx_mpc_for(scenario, plant, model, "model.json", {"nc": 2, "circuits": []})
    y = plant.zone_temperatures()
    ctrl.reset(y)
    free.reset(y)
    assert free.step(y, REF).u[:2].sum() > LIMIT_W + 100.0  # without the circuit the heat-up wants more
    sums = []
    for _ in range(40):
        step = ctrl.step(plant.zone_temperatures(), REF)
        assert not step.fallback
        sums.append(step.u[:2].sum())
        plant.apply(step.u)
        plant.advance(6.0)
    sums_a = np.array(sums)
    assert np.all(sums_a <= LIMIT_W + 1e-6)
    assert np.sum(sums_a > LIMIT_W - 1e-3) >= 5  # it binds through the heat-up


def test_rig_file_power_table_round_trips_and_names_bad_values() -> None:
    pytest.importorskip("cobs", reason="the rig configuration needs the [rig] extra")
    from thermorust.rig.config import RigConfig, RigConfigError

    cfg = RigConfig.from_dict(
        {"power": {"circuits": [list(range(8)), list(range(8, 15))], "circuit_limits_w": [4000, 3500]}}
    )
    assert cfg.power.controller_circuits() == [
        {"heaters": list(range(8)), "limit_w": 4000.0},
        {"heaters": list(range(8, 15)), "limit_w": 3500.0},
    ]
    import tomllib

    back = RigConfig.from_dict(tomllib.loads(cfg.to_toml()))
    assert back.power == cfg.power
    assert plant_circuits({"rig": cfg.to_dict()}) == tuple(cfg.power.controller_circuits())
    with pytest.raises(RigConfigError, match="power.circuit_limits_w"):
        RigConfig.from_dict({"power": {"circuits": [[0, 1]], "circuit_limits_w": []}})
    with pytest.raises(RigConfigError, match=r"power.circuits\[0\]"):
        RigConfig.from_dict({"power": {"circuits": [[0, 0]], "circuit_limits_w": [100.0]}})
