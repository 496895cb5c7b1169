"""The heater fault detector: its incremental residuals equal open-loop simulation, it finds a dead
heater within a bound in samples and flags nothing on fault-free runs.

Expected residuals come from an independent open-loop simulation with the model's own
``regressor``/``predict`` (exact for a linear model, where the detector's linearization is exact).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from loop_harness import REF, ModelPlant, fit_linear_model
from thermorust.config.controller import ControllerSettings
from thermorust.config.scenario import Scenario
from thermorust.config.timeline import HeaterFault
from thermorust.control.fault_detection import HeaterFaultDetector
from thermorust.control.mpc.narx_mpc import NarxMpcController
from thermorust.experiments.closed_loop import run_closed_loop
from thermorust.plant.faults import HeaterFaultPlant
from thermorust.store.run_store import RunStore

TS = 6.0


class _Spy(HeaterFaultDetector):
    """Records every completed chain's residual and sensitivities with the sample it ended on."""

    def __init__(self, *a: Any, **kw: Any) -> None:
        super().__init__(*a, **kw)
        self.k = -1
        self.seen: list[tuple[int, np.ndarray, np.ndarray]] = []

    def update(self, y: Any, u: Any) -> frozenset[int]:
        self.k += 1
        return super().update(y, u)

    def _test(self, e: np.ndarray, s: np.ndarray) -> frozenset[int]:
        self.seen.append((self.k, e.copy(), s.copy()))
        return super()._test(e, s)


def _open_loop(model: Any, ys: list[np.ndarray], us: list[np.ndarray], k: int, n: int, off: int | None) -> np.ndarray:
    """y(k) predicted from the measured y(k-n), y(k-n-1), ... and the inputs, heater ``off``'s
    inputs all zero (us[i] acts over [i, i+1); ys[i] measured at sample i)."""
    na, nb = model.output_lags, model.input_lags
    u = np.array(us, dtype=float)
    if off is not None:
        u[:, off] = 0.0
    sim = {i: ys[i] for i in range(k - n - na + 1, k - n + 1)}
    for t in range(k - n + 1, k + 1):
        y_hist = np.array([sim[t - na + i] for i in range(na)])  # oldest first
        u_hist = np.array([u[t - nb + i] for i in range(nb)])
        sim[t] = model.predict(model.regressor(y_hist, u_hist))
    return sim[k]


def test_incremental_residuals_equal_open_loop_simulation_and_a_gap_closes_chains() -> None:
    model = fit_linear_model()
    z, h, n = model.n_zones, model.n_heaters, 5
    det = _Spy(model.to_rust(), z, h, model.output_lags, model.input_lags, horizon=n)
    rng = np.random.default_rng(4)
    ys = [np.full(z, 21.0)] * 3  # samples -2, -1, 0 at rest (u = 0 before 0); updates from sample 1
    us = [np.zeros(h)] * 2
    det.reset(ys[-1])
    det.k = 0
    gap, na, last = 14, model.output_lags, 25
    for _ in range(last):
        u = rng.uniform(0, 400, h)
        us.append(u)
        y = ys[-1] + rng.normal(0, 1, z) + 0.01 * u
        ys.append(y)
        det.update(np.full(z, np.nan) if det.k + 1 == gap else y, u)
    assert det.seen, "no chain completed"
    ends = [k for k, _, _ in det.seen]
    # one chain opens per measured sample once na are measured and ends n samples later; the
    # gap closes the open ones and the next opens na samples after it
    want = [k for k in range(1 + n, last + 1) if not gap <= k < gap + na + n]
    assert ends == want
    for k, e, s in det.seen:
        kk = k + 2  # index into ys/us (two samples of rest before sample 0)
        nominal = _open_loop(model, ys, us, kk, n, None)
        np.testing.assert_allclose(e, ys[kk] - nominal, rtol=0, atol=1e-8)
        for j in range(h):
            np.testing.assert_allclose(s[:, j], nominal - _open_loop(model, ys, us, kk, n, j), rtol=0, atol=1e-8)


def _loop(duration: float) -> Scenario:
    return Scenario.from_dict(
        {"schema_version": 2, "name": "loop", "reference_c": REF.tolist(), "duration_s": duration, "events": []}
    )


def _first_flag(plant: Any, tmp_path: Path, duration: float) -> tuple[frozenset[int], Any]:
    ctrl = NarxMpcController(fit_linear_model(), ControllerSettings())
    with RunStore(tmp_path / "r.sqlite") as store:
        res = run_closed_loop(plant, ctrl, _loop(duration), store)
        return ctrl.flagged_heaters, store.load_run(res.run_id)


@pytest.mark.parametrize("t_fault", [0.0, 300.0])
def test_dead_heater_flagged_within_the_bound_in_samples(tmp_path: Path, t_fault: float) -> None:
    # exact model: the fault is the only mismatch. Bound: a chain must span the fault (horizon),
    # the window fill with such chains (window) and the flag be confirmed (confirm)
    s = ControllerSettings()
    plant = HeaterFaultPlant(ModelPlant(fit_linear_model()), [HeaterFault(t_fault, 1, "dead")])
    flagged, run = _first_flag(plant, tmp_path, t_fault + 300.0)
    assert flagged == frozenset({1})
    first = run.time_s[np.flatnonzero(run.signals["heater_fault"][:, 1] > 0.5)[0]]
    assert t_fault < first <= t_fault + (s.fault_horizon + s.fault_window + s.fault_confirm) * TS
    assert run.signals["heater_loss"][-1, 1] > 0.8  # it delivers nothing of its command


def test_no_flag_on_a_fault_free_exact_model(tmp_path: Path) -> None:
    flagged, run = _first_flag(ModelPlant(fit_linear_model()), tmp_path, 900.0)
    assert flagged == frozenset() and not np.any(run.signals["heater_fault"] > 0)


def test_bad_detector_settings_are_named() -> None:
    m = fit_linear_model()
    with pytest.raises(ValueError, match="min_delivered"):
        HeaterFaultDetector(m.to_rust(), 3, 3, 2, 2, min_delivered=0.0)
    with pytest.raises(ValueError, match="fault_min_delivered"):
        ControllerSettings(fault_min_delivered=1.5)
