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

from thermorust.controller import ControllerSettings, NarxMpcController
from thermorust.dataset import Dataset
from thermorust.excitation import prbs_staircase
from thermorust.narx import FitOptions, fit_narx

Z = 3
A1, A2 = 1.3, -0.32  # poles 0.97 and 0.33: a 200 s time constant at 6 s
G = 0.012 * np.array([[1.0, 0.3, 0.05], [0.3, 1.0, 0.3], [0.05, 0.3, 1.0]])
C0 = (1 - A1 - A2) * 21.0  # rest at 21 C with heaters off
REF = np.array([150.0, 120.0, 100.0])


def arx_step(y1: np.ndarray, y2: np.ndarray, u1: np.ndarray) -> np.ndarray:
    return A1 * y1 + A2 * y2 + G @ u1 + C0


@pytest.fixture(scope="module")
def linear_model() -> Any:
    ex = prbs_staircase(Z, stage_minutes=30.0, min_hold_s=36.0, seed=1)
    u = ex.powers_w
    y = np.empty((u.shape[0], Z))
    y[0] = y[1] = 21.0
    for k in range(2, u.shape[0]):
        y[k] = arx_step(y[k - 1], y[k - 2], u[k - 1])
    return fit_narx(Dataset(u, y, 6.0), FitOptions(nonlinear=False, train_fraction=1.0))


class ModelPlant:
    """Plant protocol on top of a NARX model: T(t+1) = F(X_{t+1}) + bias (whole samples only)."""

    def __init__(self, model: Any, bias: np.ndarray | None = None, ts: float = 6.0) -> None:
        self.model, self.ts = model, ts
        self.bias = np.zeros(model.n_zones) if bias is None else bias
        self.applied: list[np.ndarray] = []
        self.closed = 0
        self.reset()

    n_heaters = property(lambda self: self.model.n_heaters)
    n_zones = property(lambda self: self.model.n_zones)
    p_max_w = property(lambda self: 500.0)
    time_s = property(lambda self: self._t)

    def reset(self) -> None:
        m = self.model
        self._y = [np.full(m.n_zones, 21.0)] * m.output_lags
        self._u = [np.zeros(m.n_heaters)] * m.input_lags
        self._cmd = np.zeros(m.n_heaters)
        self._t = 0.0
        self._pending = 0.0

    def apply(self, powers_w: Any) -> None:
        p = np.asarray(powers_w, dtype=float)
        assert p.shape == (self.n_heaters,) and np.all(p >= 0) and np.all(p <= 500.0), p
        self._cmd = p.copy()
        self.applied.append(self._cmd)

    def advance(self, seconds: float) -> None:
        self._pending += seconds
        self._t += seconds
        while self._pending >= self.ts - 1e-9:
            self._pending -= self.ts
            self._u = [self._cmd] + self._u[:-1]
            x = self.model.regressor(np.array(self._y[::-1]), np.array(self._u[::-1]))
            self._y = [self.model.predict(x) + self.bias] + self._y[:-1]

    def zone_temperatures(self) -> np.ndarray:
        return self._y[0].copy()

    def read_frame(self) -> np.ndarray:
        return np.round((np.tile(self._y[0], (4, 1)) + 273.15) / 0.04).astype(np.uint16)

    def close(self) -> None:
        self._cmd = np.zeros(self.n_heaters)
        self.applied.append(self._cmd)
        self.closed += 1

    def __enter__(self) -> "ModelPlant":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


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
    preds = np.array([s.predicted_c for s in steps[:-1]])
    assert np.max(np.abs(preds - ys[1:])) < 1e-6
    assert all(not s.fallback and s.status == "solved" for s in steps)
    assert np.all(us >= 0) and np.all(us <= 500)
    assert np.max(np.abs(np.array([s.disturbance_c for s in steps]))) < 1e-6  # plant == model


def test_constant_bias_is_removed_by_the_disturbance_estimate(linear_model: Any) -> None:
    bias = np.array([0.4, -0.3, 0.2])  # added to every sample: a one-step model error
    plant = ModelPlant(linear_model, bias)
    ys, _, steps = _loop(NarxMpcController(linear_model, ControllerSettings(np=20, nc=3)), plant, 200)
    assert np.max(np.abs(ys[-20:] - REF)) < 0.05
    assert steps[-1].disturbance_c == pytest.approx(bias, abs=1e-6)
    ys_none, _, _ = _loop(NarxMpcController(linear_model, ControllerSettings(np=20, nc=3, disturbance="none")),
                          plant, 200)
    assert np.max(np.abs(ys_none[-20:] - REF)) > 0.15  # without it the bias shows as an offset


@pytest.mark.parametrize("settings", [ControllerSettings(),
                                      ControllerSettings(np=30, nc=3, constraint_steps=tuple(range(1, 31)))])
def test_reference_is_tracked_without_overshoot_on_the_nominal_model(linear_model: Any,
                                                                      settings: ControllerSettings) -> None:
    ys, us, _ = _loop(NarxMpcController(linear_model, settings), ModelPlant(linear_model), 150)
    assert np.max(ys - REF) < 0.05  # plant == model: the soft bound y <= r holds
    assert np.max(np.abs(ys[-10:] - REF)) < 0.05
    assert np.min(us) >= 0.0 and np.max(us) <= 500.0
    if settings.nc == 3:
        assert np.max(us) == pytest.approx(500.0, abs=1e-3)  # saturates at first: the input bound holds


def test_solver_failure_falls_back_flagged_and_logged(linear_model: Any, caplog: pytest.LogCaptureFixture) -> None:
    ctrl = NarxMpcController(linear_model, ControllerSettings(np=20, nc=3, max_iter=1))
    ctrl.reset(np.full(Z, 21.0))
    with caplog.at_level(logging.WARNING, logger="thermorust.controller"):
        st = ctrl.step(np.full(Z, 21.0), REF)
    assert st.fallback and st.status != "solved"
    assert np.array_equal(st.u, np.zeros(Z))  # hold_previous from rest
    assert any("fallback" in r.message for r in caplog.records)


def test_exception_inside_the_step_gives_the_fallback(linear_model: Any, caplog: pytest.LogCaptureFixture) -> None:
    ctrl = NarxMpcController(linear_model, ControllerSettings(np=20, nc=3, fallback="all_off"))
    ctrl.reset(np.full(Z, 21.0))
    st = ctrl.step(np.full(Z, 21.0), REF)
    assert not st.fallback and np.max(st.u) > 0

    class Broken:
        def evaluate(self, x: Any) -> Any:
            return np.zeros(Z)

        def jacobian(self, x: Any) -> Any:
            raise FloatingPointError("singular Jacobian")

    ctrl._core = Broken()
    with caplog.at_level(logging.ERROR, logger="thermorust.controller"):
        st = ctrl.step(np.full(Z, 22.0), REF)
    assert st.fallback and "singular Jacobian" in st.status
    assert np.array_equal(st.u, np.zeros(Z))
    assert any("fallback" in r.message for r in caplog.records)


@pytest.mark.parametrize(
    "kwargs, match",
    [({"np": 0}, "np = 0"), ({"nc": 5, "np": 4}, "nc = 5"), ({"beta": -1.0}, "beta"),
     ({"fallback": "warm"}, "fallback"), ({"disturbance": "kalman"}, "disturbance"),
     ({"disturbance_gain": 0.0}, "disturbance_gain")],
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
