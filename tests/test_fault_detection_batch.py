"""The heater fault detector's batched counterfactual predictions equal one-at-a-time simulation."""

from __future__ import annotations

from typing import Any

import numpy as np

from loop_harness import fit_linear_model
from thermorust.control.fault_detection import HeaterFaultDetector


class _OneRowAtATime:
    """The Rust model behind an interface without the batch call."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner

    def evaluate(self, x: Any) -> Any:
        return self.inner.evaluate(x)


def _one_heater_off(
    model: Any, y_hist: list[np.ndarray], u_hist: list[np.ndarray], j: int | None, n: int
) -> np.ndarray:
    # independent simulation: y(t-n) and older measured, then n open-loop steps with heater j off
    na, nb = model.output_lags, model.input_lags
    u = [v.copy() for v in u_hist]  # newest first: u(t-1), u(t-2), ...
    if j is not None:
        for lag in range(n):
            u[lag][j] = 0.0
    ys = [y_hist[n + i] for i in range(na)]  # newest first
    for s in range(n - 1, -1, -1):
        x = model.regressor(np.array(ys[:na][::-1]), np.array([u[s + i] for i in range(nb)][::-1]))
        ys = [model.predict(x), *ys]
    return ys[0]


def test_batched_predictions_equal_per_heater_simulation() -> None:
    model = fit_linear_model()
    rust = model.to_rust()
    rng = np.random.default_rng(4)
    n = 5
    fast = HeaterFaultDetector(rust, 3, 3, model.output_lags, model.input_lags, horizon=n)
    slow = HeaterFaultDetector(_OneRowAtATime(rust), 3, 3, model.output_lags, model.input_lags, horizon=n)
    y0 = np.full(3, 21.0)
    for det in (fast, slow):
        det.reset(y0)
    ys, us = [y0], []
    for _ in range(n + 4):
        u = rng.uniform(0, 300, 3)
        y = ys[-1] + rng.normal(0, 2, 3) + 0.01 * u
        for det in (fast, slow):
            det.update(y, u)
        us.append(u)
        ys.append(y)
    a, b = fast._predict_all(), slow._predict_all()  # noqa: SLF001 - the prediction under test
    np.testing.assert_array_equal(a, b)  # same rows through the batch call
    y_hist, u_hist = ys[::-1], us[::-1]
    for j in (None, 0, 1, 2):
        want = _one_heater_off(model, y_hist, u_hist, j, n)
        np.testing.assert_allclose(a[0 if j is None else j + 1], want, rtol=0, atol=1e-9)
