"""NARX-MPC controller on plants that ARE a NARX model, so predictions can be checked exactly.

The fitted models here come from a known linear ARX system (noise-free, so the linear fit is exact
to rounding); the plant harness advances that model itself. With plant == model, the controller's
one-step prediction must equal the next measurement (this pins the timing: an off-by-one in the
regressor or in which input acts when breaks it), and with a constant output bias the
equation-error disturbance estimate must remove the steady-state error.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
import pytest

from loop_harness import REF, ModelPlant, Z, arx_step, fit_linear_model
from thermorust.config.controller import ControllerSettings
from thermorust.control.mpc.narx_mpc import NarxMpcController, make_mpc


@pytest.fixture(scope="module")
def linear_model() -> Any:
    return fit_linear_model()


def _loop(ctrl: NarxMpcController, plant: ModelPlant, n: int) -> tuple[np.ndarray, np.ndarray, list[Any]]:
    plant.reset()
    ctrl.reset(plant.zone_temperatures())
    ys, us, steps = [], [], []
    for _ in range(n):
        y = plant.zone_temperatures()
        st = ctrl.step(y, REF)
        plant.apply(st.u)
        plant.advance(6.0)
        ys.append(y)
        us.append(st.u)
        steps.append(st)
    return np.array(ys), np.array(us), steps


def test_fitted_linear_model_is_the_arx_system(linear_model: Any) -> None:
    y1, y2, u1 = np.array([80.0, 60.0, 40.0]), np.array([79.0, 60.5, 39.0]), np.array([300.0, 0.0, 120.0])
    x = linear_model.regressor(np.array([y2, y1]), np.array([np.zeros(3), u1]))
    assert linear_model.predict(x) == pytest.approx(arx_step(y1, y2, u1), abs=1e-6)


def test_one_step_prediction_equals_the_next_measurement(linear_model: Any) -> None:
    ctrl = NarxMpcController(linear_model, ControllerSettings(np=20, nc=3))
    ys, us, steps = _loop(ctrl, ModelPlant(linear_model), 60)
    preds = np.array([s.signals["predicted_c"] for s in steps[:-1]])
    assert np.max(np.abs(preds - ys[1:])) < 1e-6
    assert all(not s.fallback and s.status == "solved" for s in steps)
    assert np.all(us >= 0) and np.all(us <= 500)
    assert np.max(np.abs(np.array([s.signals["disturbance_c"] for s in steps]))) < 1e-6  # plant == model


def test_constant_bias_is_removed_by_the_disturbance_estimate(linear_model: Any) -> None:
    bias = np.array([0.4, -0.3, 0.2])  # added to every sample: a one-step model error
    plant = ModelPlant(linear_model, bias)
    ys, _, steps = _loop(NarxMpcController(linear_model, ControllerSettings(np=20, nc=3)), plant, 200)
    assert np.max(np.abs(ys[-20:] - REF)) < 0.05
    assert steps[-1].signals["disturbance_c"] == pytest.approx(bias, abs=1e-6)
    ys_none, _, _ = _loop(
        NarxMpcController(linear_model, ControllerSettings(np=20, nc=3, disturbance="none")), plant, 200
    )
    assert np.max(np.abs(ys_none[-20:] - REF)) > 0.15  # without it the bias shows as an offset


@pytest.mark.parametrize(
    "settings", [ControllerSettings(), ControllerSettings(np=30, nc=3, constraint_steps=tuple(range(1, 31)))]
)
def test_reference_is_tracked_without_overshoot_on_the_nominal_model(
    linear_model: Any, settings: ControllerSettings
) -> None:
    ys, us, _ = _loop(NarxMpcController(linear_model, settings), ModelPlant(linear_model), 150)
    assert np.max(ys - REF) < 0.05  # plant == model: the soft bound y <= r holds
    assert np.max(np.abs(ys[-10:] - REF)) < 0.05
    assert np.min(us) >= 0.0 and np.max(us) <= 500.0
    if settings.nc == 3:
        assert np.max(us) == pytest.approx(500.0, abs=1e-3)  # saturates at first: the input bound holds


APPROACH = {"nc": 2, "move_steps": [0, 10], "constraint_steps": "all", "slack_linear": 1e5}


def _approach_loop(ctrl: NarxMpcController, plant: ModelPlant, n: int) -> tuple[np.ndarray, list[bool]]:
    plant.reset()
    ctrl.reset(plant.zone_temperatures())
    ys, flags = [], []
    for _ in range(n):
        y = plant.zone_temperatures()
        st = ctrl.step(y, REF)
        flags.append(ctrl.approaching)
        assert not st.fallback
        plant.apply(st.u)
        plant.advance(6.0)
        ys.append(y)
    return np.array(ys), flags


def test_approach_phase_ends_when_every_zone_has_arrived(linear_model: Any) -> None:
    settings = ControllerSettings(approach=APPROACH, approach_end_c=1.0)
    approach = settings.approach_settings()
    assert approach is not None and (approach.nc, approach.move_steps, approach.approach) == (2, (0, 10), {})
    ctrl = NarxMpcController(linear_model, settings)
    ys, flags = _approach_loop(ctrl, ModelPlant(linear_model), 150)
    # the first sample with every zone within 1 C below its reference (or above) ends the phase
    arrived = int(np.flatnonzero(np.all(REF - ys <= 1.0, axis=1))[0])
    assert arrived > 5 and flags == [k < arrived for k in range(150)]
    assert np.max(ys - REF) < 0.05  # plant == model: no overshoot in either phase
    assert np.max(np.abs(ys[-10:] - REF)) < 0.05
    # at the latest after approach_max_s
    ctrl = NarxMpcController(linear_model, ControllerSettings(approach=APPROACH, approach_max_s=30.0))
    _, flags = _approach_loop(ctrl, ModelPlant(linear_model), 10)
    assert flags == [True] * 5 + [False] * 5  # the step at t = 5 * 6 s = 30 s is the first regulation step
    # an empty table turns it off, also as an override
    assert ControllerSettings(approach=APPROACH).with_overrides({"approach": {}}).approach_settings() is None


def test_solver_failure_falls_back_flagged_and_logged(linear_model: Any, caplog: pytest.LogCaptureFixture) -> None:
    ctrl = NarxMpcController(linear_model, ControllerSettings(np=20, nc=3))
    ctrl.reset(np.full(Z, 21.0))
    first = ctrl.step(np.full(Z, 21.0), REF)
    assert not first.fallback and np.max(first.u) > 100.0  # heating: holding it is not "off"
    starved = ctrl.settings.with_overrides({"solver": {"method": "clarabel", "max_iter": 1}})  # cannot converge
    ctrl.mpc = make_mpc(starved)
    with caplog.at_level(logging.WARNING, logger="thermorust.control.mpc.narx_mpc"):
        st = ctrl.step(np.full(Z, 22.0), REF)
    assert st.fallback and st.status != "solved"
    assert np.array_equal(st.u, first.u)  # hold_previous: the last applied input
    assert any("fallback" in r.message for r in caplog.records)


class _NanModel:
    """Wraps the Rust model; evaluate() returns NaN on chosen calls."""

    def __init__(self, inner: Any) -> None:
        self.inner, self.nan = inner, False

    def evaluate(self, x: Any) -> Any:
        v = np.asarray(self.inner.evaluate(x), dtype=float)
        return np.full_like(v, np.nan) if self.nan else v

    def jacobian(self, x: Any) -> Any:
        return self.inner.jacobian(x)


def test_one_nan_from_the_model_does_not_stop_the_controller(linear_model: Any) -> None:
    ctrl = NarxMpcController(linear_model, ControllerSettings(np=20, nc=3))
    ctrl.narx = wrapped = _NanModel(ctrl.narx)
    plant = ModelPlant(linear_model, bias=np.array([0.4, -0.3, 0.2]))
    plant.reset()
    ctrl.reset(plant.zone_temperatures())
    steps = []
    for k in range(40):
        wrapped.nan = k == 10
        st = ctrl.step(plant.zone_temperatures(), REF)
        steps.append(st)
        plant.apply(st.u)
        plant.advance(6.0)
    assert steps[10].fallback and "non-finite" in steps[10].status
    assert np.all(np.isfinite(steps[10].signals["disturbance_c"]))  # the estimate kept its last finite value
    assert np.array_equal(steps[10].signals["disturbance_c"], steps[9].signals["disturbance_c"])
    assert not any(s.fallback for s in steps[11:])  # recovered at the next sample
    assert all(np.all(np.isfinite(s.signals["disturbance_c"])) and np.all(np.isfinite(s.u)) for s in steps)


def test_a_non_finite_solver_output_gives_the_fallback(linear_model: Any) -> None:
    ctrl = NarxMpcController(linear_model, ControllerSettings(np=20, nc=3))
    ctrl.reset(np.full(Z, 21.0))
    first = ctrl.step(np.full(Z, 21.0), REF)
    real = ctrl.mpc

    class NanSolver:
        def step(self, *args: Any) -> Any:
            import dataclasses

            res = real.step(*args)
            return dataclasses.replace(res, u=np.full(Z, np.nan))

    ctrl.mpc = NanSolver()
    st = ctrl.step(np.full(Z, 22.0), REF)
    assert st.fallback and "non-finite input" in st.status and np.array_equal(st.u, first.u)
    ctrl.mpc = real
    assert not ctrl.step(np.full(Z, 22.5), REF).fallback


def test_repeated_fallbacks_end_in_all_heaters_off(linear_model: Any) -> None:
    ctrl = NarxMpcController(linear_model, ControllerSettings(np=20, nc=3, max_consecutive_fallbacks=3))
    ctrl.reset(np.full(Z, 21.0))
    first = ctrl.step(np.full(Z, 21.0), REF)
    assert np.max(first.u) > 100.0
    wrapped = _NanModel(ctrl.narx)
    ctrl.narx = wrapped
    wrapped.nan = True
    held = [ctrl.step(np.full(Z, 22.0), REF) for _ in range(5)]
    assert all(s.fallback for s in held)
    assert np.array_equal(held[0].u, first.u) and np.array_equal(held[1].u, first.u)  # held twice
    for s in held[2:]:  # the third consecutive failure and after: off
        assert np.array_equal(s.u, np.zeros(Z)) and "all off after" in s.status
    wrapped.nan = False
    ok = ctrl.step(np.full(Z, 22.0), REF)
    assert not ok.fallback and np.max(ok.u) > 0  # a good solve takes over again
    with pytest.raises(ValueError, match="max_consecutive_fallbacks"):
        ControllerSettings(max_consecutive_fallbacks=0)


def test_numerical_failure_inside_the_step_gives_the_fallback(
    linear_model: Any, caplog: pytest.LogCaptureFixture
) -> None:
    ctrl = NarxMpcController(linear_model, ControllerSettings(np=20, nc=3, fallback="all_off"))
    ctrl.reset(np.full(Z, 21.0))
    st = ctrl.step(np.full(Z, 21.0), REF)
    assert not st.fallback and np.max(st.u) > 0

    class Broken:
        def evaluate(self, x: Any) -> Any:
            return np.zeros(Z)

        def jacobian(self, x: Any) -> Any:
            raise FloatingPointError("singular Jacobian")

    ctrl.narx = Broken()
    with caplog.at_level(logging.ERROR, logger="thermorust.control.mpc.narx_mpc"):
        st = ctrl.step(np.full(Z, 22.0), REF)
    assert st.fallback and "singular Jacobian" in st.status
    assert np.array_equal(st.u, np.zeros(Z))
    assert any("fallback" in r.message for r in caplog.records)


def test_a_programming_error_inside_the_step_propagates(linear_model: Any) -> None:
    ctrl = NarxMpcController(linear_model, ControllerSettings(np=20, nc=3))
    ctrl.reset(np.full(Z, 21.0))

    class WrongShape:
        def evaluate(self, x: Any) -> Any:
            return np.zeros(Z + 1)  # a bug, not a numerical failure

        def jacobian(self, x: Any) -> Any:
            return np.zeros((Z + 1, x.shape[0]))

    ctrl.narx = WrongShape()
    with pytest.raises(ValueError):
        ctrl.step(np.full(Z, 22.0), REF)


def test_a_model_without_its_rust_twin_is_refused_not_substituted(linear_model: Any) -> None:
    class NoTwin:
        def __getattr__(self, name: str) -> Any:
            return getattr(linear_model, name)

        def to_rust(self) -> Any:
            raise ImportError("thermorust._core was built without WaveletNarx")

    with pytest.raises(ImportError, match="WaveletNarx"):
        NarxMpcController(NoTwin())


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"np": 0}, "np = 0"),
        ({"nc": 5, "np": 4}, "nc = 5"),
        ({"beta": -1.0}, "beta"),
        ({"fallback": "warm"}, "fallback"),
        ({"disturbance": "kalman"}, "disturbance"),
        ({"disturbance_gain": 0.0}, "disturbance_gain"),
        ({"disturbance_gain": True}, "disturbance_gain = True"),
        ({"du_max": float("inf")}, "du_max = inf; must be a finite"),
        ({"du_max": True}, "du_max = True"),
        ({"solver": {"method": "osqp"}}, "osqp"),
        ({"solver": {"max_itr": 5}}, r"unknown controller.solver setting\(s\) \['max_itr'\]"),
        ({"constraint_steps": None}, "constraint_steps"),
        ({"constraint_steps": [0, 5]}, r"constraint_steps\[0\]"),
        ({"nc": 2, "move_steps": [1, 5]}, "move_steps"),
        ({"nc": 3, "move_steps": [0, 5]}, "move_steps"),
        ({"nc": 2, "move_steps": [0, 20]}, "move_steps"),
        ({"approach": {"horizon": 3}}, r"approach has key\(s\) \['horizon'\]"),
        ({"approach": {"nc": 2, "move_steps": [0, 0]}}, "move_steps"),
        ({"approach_end_c": -1.0}, "approach_end_c"),
    ],
)
def test_bad_settings_are_named(kwargs: dict[str, Any], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        ControllerSettings(**kwargs)


def test_unknown_setting_from_a_scenario_table() -> None:
    with pytest.raises(ValueError, match="unknown controller setting.*'horizon'"):
        ControllerSettings.from_dict({"horizon": 10})
    assert ControllerSettings.from_dict({"beta": 2e-4}).beta == 2e-4


def test_bad_measurements_are_rejected(linear_model: Any) -> None:
    ctrl = NarxMpcController(linear_model)
    with pytest.raises(ValueError, match="shape"):
        ctrl.step(np.zeros(4), REF)
    with pytest.raises(ValueError, match="finite"):
        ctrl.step(np.array([1.0, np.nan, 2.0]), REF)


def test_approach_phase_ends_when_regulation_starts(linear_model: Any) -> None:
    # the approach's bound 0.5 C below r keeps every zone short of approach_end_c = 0.1 C, so only
    # the start of regulation (every zone within regulation_band_c for the dwell) can end it
    table = {**APPROACH, "t_over": -0.5}
    ctrl = NarxMpcController(linear_model, ControllerSettings(approach=table, approach_end_c=0.1))
    plant = ModelPlant(linear_model)
    plant.reset()
    ctrl.reset(plant.zone_temperatures())
    flags, regulating, ys = [], [], []
    for _ in range(150):
        y = plant.zone_temperatures()
        st = ctrl.step(y, REF)
        flags.append(ctrl.approaching)
        regulating.append(ctrl.regulating)
        plant.apply(st.u)
        plant.advance(6.0)
        ys.append(y)
    first = regulating.index(True)
    assert 10 < first < 150 and flags == [k < first for k in range(150)]
    assert np.all(np.max(REF - np.array(ys[:first]), axis=1) > 0.1)  # no zone map reached before
