"""Heater filters in the NARX regressor (the heat stored in the elements): the recurrence, the
time constant identified from data, model file version 2 and the backward reading of version 1
(numpy and Rust readers), Rust vs numpy, and the NARX-MPC's state model with filter states."""

from __future__ import annotations

import json

import numpy as np
import pytest

from narx_testsystem import linear_dataset
from thermorust._core import WaveletNarx
from thermorust.identification.dataset import Dataset
from thermorust.identification.narx import FitOptions, ModelFileError, NarxModel, fit_narx
from thermorust.identification.narx.fit import TAU_GRID_S
from thermorust.identification.narx.io import as_version
from thermorust.identification.validation import n_step_predictions

TAU_TRUE = 160.4  # a grid point of TAU_GRID_S, so the search can find it exactly
A_T = 0.9  # zone pole per 6 s sample


def element_dataset(n: int = 3000, seed: int = 0) -> Dataset:
    """One zone per heater (2 and 2) driven only through a first-order element of time constant
    TAU_TRUE: T(t) = A_T T(t-1) + g w(t-1) + c, w(k) = a w(k-1) + (1 - a) u(k), w = 0 before u[0]."""
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.uniform(0, 500, size=(-(-n // 20), 2)), 20, axis=0)[:n]
    a = np.exp(-6.0 / TAU_TRUE)
    w = np.zeros(2)
    y = np.empty((n, 2))
    y[0] = 21.0
    gain = np.array([[0.02, 0.004], [0.005, 0.018]])
    for k in range(n - 1):
        w = a * w + (1 - a) * u[k]  # state after u[k]: enters T(k+1)
        y[k + 1] = A_T * y[k] + gain @ w + (1 - A_T) * 21.0
    return Dataset(u, y, 6.0)


def test_filter_states_follow_the_recurrence() -> None:
    m = fit_narx(linear_dataset(400), FitOptions(nonlinear=False, heater_filters=1, heater_filter_tau_s=(60.0,)))
    a = np.exp(-6.0 / 60.0)
    assert np.isclose(m.filter_poles[0], a)
    u = np.array([[100.0, 0.0], [200.0, 50.0], [300.0, 50.0]])
    w = m.filter_states(u)
    want = np.zeros(2)
    for k in range(3):
        want = a * want + (1 - a) * u[k]
        assert np.allclose(w[k], want, rtol=0, atol=1e-12)
    # from a given state
    w2 = m.filter_states(u[1:], w[0])
    assert np.allclose(w2, w[1:], rtol=0, atol=1e-12)
    assert m.n_regressors == 2 * 2 + 2 * (2 + 1)
    assert m.regressor_names()[-2:] == ["w0[tau=60s](t-1)", "w1[tau=60s](t-1)"]


def test_the_time_constant_is_identified_and_the_n_step_fit_improves() -> None:
    # one lag each: the element is a state only the filter can carry (two lags could absorb it)
    ds = element_dataset()
    plain = fit_narx(ds, FitOptions(output_lags=1, input_lags=1, nonlinear=False))
    filt = fit_narx(ds, FitOptions(output_lags=1, input_lags=1, nonlinear=False, heater_filters=1))
    assert filt.input_filter_tau_s == (TAU_TRUE,)
    assert TAU_TRUE in TAU_GRID_S
    trials = filt.fit_info["heater_filter_search"]["trials"]
    best = min(trials, key=lambda t: t["rmse_c"])
    assert best["time_constants_s"] == [TAU_TRUE] and best["rmse_c"] < 1e-6  # the true structure: exact
    # 50-step predictions on the held-out quarter: the filter model is exact, the plain one is not
    k0 = int(0.75 * ds.n_samples)
    y, u = ds.outputs_c[k0:], ds.inputs_w[k0:]
    w_before = filt.filter_states(ds.inputs_w[:k0])[-1]
    p_f = n_step_predictions(filt, y, u, 50, w_before)[:, -1]
    p_p = n_step_predictions(plain, y, u, 50)[:, -1]
    t = np.arange(p_f.shape[0]) + filt.max_lag + 49  # target of start s
    ok = t < y.shape[0]
    err_f = np.max(np.abs(p_f[ok] - y[t[ok]]))
    err_p = np.max(np.abs(p_p[ok] - y[t[ok]]))
    assert err_f < 1e-6 < 0.1 < err_p


@pytest.fixture(scope="module")
def filt_model() -> NarxModel:
    return fit_narx(element_dataset(1500), FitOptions(heater_filters=1, heater_filter_tau_s=(120.0,)))


def test_simulate_with_filter_state_matches_step_by_step_prediction(filt_model: NarxModel) -> None:
    m = filt_model
    rng = np.random.default_rng(2)
    u = rng.uniform(0, 500, (14, 2))
    y0 = np.array([[40.0, 45.0], [41.0, 46.0]])
    w_before = np.array([150.0, 260.0])
    sim = m.simulate(y0, u, w_before)
    a = m.filter_poles[0]
    w = w_before.copy()
    ys = list(y0)
    for k in range(14):
        w = a * w + (1 - a) * u[k]  # after u[k]
        if k + 1 >= 2 and k + 1 < 14:
            x = np.concatenate([ys[k], ys[k - 1], u[k], u[k - 1], w])
            ys.append(m.predict(x))
    assert np.allclose(sim, np.array(ys), rtol=0, atol=1e-12)


def test_version_2_round_trip_and_rust_matches_numpy(filt_model: NarxModel) -> None:
    m = filt_model
    d = json.loads(m.to_json())
    assert d["version"] == 4 and d["input_filters"] == {"time_constants_s": [120.0]}
    back = NarxModel.from_json(m.to_json())
    assert back.input_filter_tau_s == (120.0,) and back.to_json() == m.to_json()
    r = m.to_rust()
    assert np.allclose(r.filter_poles, m.filter_poles, rtol=0, atol=1e-15)
    x = m.regressor(np.array([[50.0, 55.0], [52.0, 56.0]]), np.full((20, 2), 300.0))
    assert np.max(np.abs(r.evaluate(x) - m.predict(x))) < 1e-10
    assert np.max(np.abs(r.jacobian(x) - m.jacobian(x))) < 1e-10
    for a, b in zip(r.linearize(x), m.linearize(x), strict=True):
        assert np.max(np.abs(np.asarray(a) - b), initial=0.0) < 1e-10
    # the linearized state model steps the filter: w+ = a w + (1 - a) u
    a_mat, b_mat, c, _, e, f = m.linearize(x)
    u = np.array([100.0, 400.0])
    nxt = a_mat @ x + b_mat @ u + e
    assert np.allclose(nxt[-2:], m.filter_poles[0] * x[-2:] + (1 - m.filter_poles[0]) * u, rtol=0, atol=1e-9)
    assert np.allclose(np.asarray(r.shift(x, m.predict(x), u)), nxt, rtol=0, atol=1e-9)


def test_version_1_files_are_read_by_both_readers() -> None:
    m = fit_narx(linear_dataset(400), FitOptions(nonlinear=False))
    d = as_version(json.loads(m.to_json()), 1)
    text = json.dumps(d)
    old = NarxModel.from_json(text)
    assert old.input_filter_tau_s == () and old.n_regressors == m.n_regressors
    x = m.regressor(np.full((2, 2), 30.0), np.full((2, 2), 100.0))
    assert np.array_equal(old.predict(x), m.predict(x))
    r = WaveletNarx.from_json(text)
    assert list(r.filter_poles) == [] and np.max(np.abs(r.evaluate(x) - m.predict(x))) < 1e-12
    # version 2 must list its filters; an unknown version is refused by both
    d2 = as_version(json.loads(m.to_json()), 2)
    del d2["input_filters"]
    for bad, match in ((d2, "input_filters"), ({**d, "version": 5}, "version")):
        with pytest.raises(ModelFileError, match=match):
            NarxModel.from_json(json.dumps(bad))
        with pytest.raises(ValueError, match=match):
            WaveletNarx.from_json(json.dumps(bad))


def test_bad_filter_options_name_the_field() -> None:
    with pytest.raises(ValueError, match="heater_filter_tau_s"):
        FitOptions(heater_filters=1, heater_filter_tau_s=(-5.0,)).validate()
    with pytest.raises(ValueError, match="heater_filters"):
        FitOptions(heater_filters=-1).validate()
    d = json.loads(fit_narx(linear_dataset(300), FitOptions(nonlinear=False)).to_json())
    d["input_filters"] = {"time_constants_s": [0.0]}
    with pytest.raises(ModelFileError, match="time_constants_s"):
        NarxModel.from_json(json.dumps(d))


def test_narx_mpc_predicts_through_the_filter_states_and_reports_the_terminal_slack() -> None:
    """A linear model with a heater filter: the controller's prediction of the next sample is the
    model's own F(X_{t+1}) with X_{t+1}'s filter entry a w(t-1) + (1 - a) u(t), computed here by
    the recurrence from the applied inputs; the step record names the terminal slack."""
    from thermorust.config.controller import ControllerSettings
    from thermorust.control.mpc.narx_mpc import NarxMpcController

    ds = element_dataset(1500)
    m = fit_narx(ds, FitOptions(nonlinear=False, heater_filters=1, heater_filter_tau_s=(TAU_TRUE,)))
    s = ControllerSettings(np=10, nc=2, disturbance="none", terminal_tolerance=5.0, terminal_slack_linear=1.0)
    ctrl = NarxMpcController(m, s)
    assert "terminal_slack" in ctrl.signals and ctrl.describe()["heater_filter_tau_s"] == [TAU_TRUE]
    r = np.array([80.0, 70.0])
    y_hist = [np.full(2, 21.0), np.full(2, 21.0)]
    ctrl.reset(y_hist[-1])
    a = m.filter_poles[0]
    w = np.zeros(2)  # heaters cold: the controller's reset state (u0 = 0)
    u_prev = np.zeros(2)
    for k in range(25):
        y = y_hist[-1]
        step = ctrl.step(y, r)
        assert step.signals["terminal_slack"] >= 0.0 and not step.fallback
        w_next = a * w + (1 - a) * step.u
        x_next = np.concatenate([y, y_hist[-2], step.u, u_prev, w_next])
        want = m.predict(x_next)
        assert np.allclose(step.signals["predicted_c"], want, rtol=0, atol=1e-8), k
        y_hist.append(want)  # the plant is the model
        w, u_prev = w_next, step.u
    # from 21 C the 1-minute horizon cannot end within 5 C of r: the terminal slack is in use
    first = NarxMpcController(m, s)
    first.reset(np.full(2, 21.0))
    assert first.step(np.full(2, 21.0), r).signals["terminal_slack"] > 1.0
