"""The heat-up fault test on the physics model (control/heatup_fault.py): short simulated heat-ups
from cold at p_max, the true plant's faults as plant wrappers (the test is not told)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from thermorust.config.controller import ControllerSettings
from thermorust.config.plant import PlantConfig
from thermorust.config.timeline import HeaterFault
from thermorust.control.heatup_fault import HeatupFaultTest
from thermorust.control.mpc.physics_model import KELVIN, ZoneLumpedModel
from thermorust.plant.faults import HeaterFaultPlant
from thermorust.plant.simulated import SimulatedPlant


def _heatup(plant: Any, test: HeatupFaultTest, n: int, drop: frozenset[int] = frozenset()) -> dict[int, float]:
    """n samples at p_max from cold (frames in ``drop`` missing); the first flag time per heater."""
    plant.reset()
    y = plant.zone_temperatures()
    test.reset(y)
    u = np.full(plant.n_heaters, plant.p_max_w)
    prev = np.zeros(plant.n_heaters)
    flags: dict[int, float] = {}
    for k in range(n):
        for j in test.update(np.full(y.size, np.nan) if k in drop else y, prev):
            flags[j] = 6.0 * k
        plant.apply(u)
        plant.advance(6.0)
        prev = u
        y = plant.zone_temperatures()
    return flags


def _weak(cfg: PlantConfig, heater: int, fraction: float) -> HeaterFaultPlant:
    fault = HeaterFault(t_s=0.0, heater=heater, mode="degraded", fraction=fraction)
    return HeaterFaultPlant(SimulatedPlant(cfg, seed=3), [fault])


def test_a_weak_heater_fraction_is_recovered_and_only_it_is_flagged() -> None:
    """Heater 4 at 80 %: the estimated loss is the 0.2 the wrapper removes (linearization error
    a few hundredths), flagged by 120 s, and no other heater; a frame missing on the way does not
    stop it."""
    cfg = PlantConfig.default()
    test = HeatupFaultTest(cfg)
    flags = _heatup(_weak(cfg, 3, 0.8), test, 20, drop=frozenset({12}))
    assert list(flags) == [3] and flags[3] <= 120.0
    assert abs(test.loss[3] - 0.2) < 0.03
    assert np.all(np.abs(np.delete(test.loss, 3)) < 0.03)


def test_no_flag_on_a_healthy_heat_up_and_a_common_loss_is_the_bank_s() -> None:
    cfg = PlantConfig.default()
    test = HeatupFaultTest(cfg)
    assert _heatup(SimulatedPlant(cfg, seed=1), test, 25) == {}
    assert np.all(np.abs(test.loss) < 0.03)
    # every element at 88 % (a supply sag, or a configuration's gain error): one common loss
    sag = cfg.replace(heaters={"power_factor": (0.88,) * 15})
    test = HeatupFaultTest(cfg)
    assert _heatup(SimulatedPlant(sag, seed=1), test, 25) == {}
    assert abs(test.common - 0.12) < 0.03 and np.all(np.abs(test.loss) < 0.03)


def test_sensitivities_equal_finite_differences_of_the_physics_model() -> None:
    """S = dx/df against an independent finite difference of the nonlinear model (RK4) with one
    heater's power scaled, from cold under uneven commands."""
    cfg = PlantConfig.default()
    test = HeatupFaultTest(cfg)
    m = ZoneLumpedModel(cfg)
    rng = np.random.default_rng(0)
    u = rng.uniform(100.0, 500.0, size=(12, 15))
    y0 = np.full(15, 21.0)
    test.reset(y0)
    test.update(y0, np.zeros(15))  # the runner's first sample: the start itself, nothing applied
    for k in range(12):
        test.update(np.full(15, np.nan), u[k])  # no frames: the prediction alone
    x0 = np.concatenate([y0, np.full(15, 21.0)]) + KELVIN
    j, eps = 6, 1e-4
    up = u.copy()
    up[:, j] *= 1.0 + eps
    step = np.vstack([u, u[-1:]])
    stepp = np.vstack([up, up[-1:]])
    base = m.simulate(x0, step, 6.0, substeps=24)[-1]
    fd = (m.simulate(x0, stepp, 6.0, substeps=24)[-1] - base) / eps
    assert np.max(np.abs(test._s[:, j] - fd)) < 2e-3 * np.max(np.abs(fd))
    assert np.max(np.abs(test._x - base)) < 0.02  # the discretized prediction, within 20 mK


def test_not_from_rest_it_does_not_run_and_after_end_s_it_stops() -> None:
    cfg = PlantConfig.default()
    test = HeatupFaultTest(cfg, end_s=30.0)
    test.reset(np.full(15, 21.0), u0=np.full(15, 100.0))
    assert not test.active and test.update(np.full(15, 21.0), np.full(15, 100.0)) == frozenset()
    test.reset(np.full(15, 21.0))
    for _ in range(6):
        test.update(np.full(15, 21.0), np.zeros(15))
    assert not test.active and "ended" in test.reason


@pytest.mark.parametrize(
    ("kw", "word"),
    [
        ({"threshold": 0.0}, "threshold"),
        ({"threshold": 1.0}, "threshold"),
        ({"confirm": 0}, "confirm"),
        ({"end_s": -1.0}, "end_s"),
        ({"sample_time_s": float("nan")}, "sample_time_s"),
        ({"min_share_c": 0.0}, "min_share_c"),
        ({"max_common": 1.5}, "max_common"),
        ({"min_explained": 0.0}, "min_explained"),
    ],
)
def test_bad_settings_are_named(kw: dict[str, Any], word: str) -> None:
    with pytest.raises(ValueError, match=word):
        HeatupFaultTest(PlantConfig.default(), **kw)


def test_bad_controller_settings_are_named() -> None:
    for key, value in (("fault_heatup_threshold", 1.2), ("fault_heatup_end_s", 0.0), ("fault_heatup", "yes")):
        with pytest.raises(ValueError, match=key):
            ControllerSettings().with_overrides({key: value})
    with pytest.raises(ValueError, match="config"):
        HeatupFaultTest({"heaters": {}})  # type: ignore[arg-type]  # the wrong type on purpose


def test_a_residual_no_single_heater_explains_is_not_judged() -> None:
    """A healthy heat-up read through a camera error the model lacks (a checkerboard of +-1.5 C
    growing over 100 s: no heater's footprint has that shape). Without the explained-share check
    some heater's theta passes the threshold and it is flagged; with it, none."""
    cfg = PlantConfig.default()
    board = np.where(np.arange(15) % 2 == 0, 1.0, -1.0)

    class Camera(SimulatedPlant):
        def zone_temperatures(self) -> np.ndarray:
            return super().zone_temperatures() + 1.5 * board * min(self.time_s / 100.0, 1.0)

    loose = HeatupFaultTest(cfg, min_explained=1e-3)
    assert _heatup(Camera(cfg, seed=1), loose, 25) != {}  # theta alone passes the threshold
    assert _heatup(Camera(cfg, seed=1), HeatupFaultTest(cfg), 25) == {}


def test_a_failing_heat_up_test_ends_for_the_run_and_the_loop_goes_on(tmp_path: Any) -> None:
    from loop_harness import ModelPlant, fit_linear_model
    from thermorust.config.scenario import Scenario
    from thermorust.control.mpc.narx_mpc import NarxMpcController
    from thermorust.experiments.closed_loop import run_closed_loop
    from thermorust.store.run_store import RunStore

    small = PlantConfig.default().replace(heaters={"rows": 1, "cols": 3}, zones={"rows": 1, "cols": 3})

    class Broken(HeatupFaultTest):
        def update(self, *a: Any, **kw: Any) -> frozenset[int]:
            raise FloatingPointError("broken on purpose")

    ctrl = NarxMpcController(fit_linear_model(), ControllerSettings())
    ctrl.heatup_test = Broken(small)
    sc = Scenario(name="t", duration_s=60.0, sample_time_s=6.0, reference_c=(60.0, 60.0, 60.0))
    with RunStore(tmp_path / "r.sqlite") as store:
        res = run_closed_loop(ModelPlant(fit_linear_model()), ctrl, sc, store)
        run = store.load_run(res.run_id)
    assert run.n_samples == 11 and not ctrl.heatup_test.active and ctrl.heatup_test.reason == "failed"
