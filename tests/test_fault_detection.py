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
    with pytest.raises(ValueError, match="fault_saturated_threshold"):
        ControllerSettings(fault_saturated_threshold=1.0)
    with pytest.raises(ValueError, match="fault_saturated_min_delivered"):
        ControllerSettings(fault_saturated_min_delivered=0.0)
    with pytest.raises(ValueError, match="p_max_w"):
        HeaterFaultDetector(m.to_rust(), 3, 3, 2, 2, p_max_w=-1.0)


# --------------------------------------------------------------------------- reference governor
class _Nearest:
    """The nearest reachable map of the harness's ARX system in closed form: y_ss = 21 + G u / 0.02
    (loop_harness: A1 + A2 = 0.98), box-constrained least squares over u."""

    def __init__(self) -> None:
        self.calls: list[tuple[np.ndarray, np.ndarray]] = []

    def __call__(self, r: np.ndarray, upper: np.ndarray) -> Any:
        from scipy.optimize import lsq_linear

        from loop_harness import G

        self.calls.append((r.copy(), upper.copy()))
        gain = G / (1.0 - 1.3 + 0.32)
        u = lsq_linear(gain, r - 21.0, bounds=(np.zeros(3), np.maximum(upper, 1e-9))).x
        nearest = 21.0 + gain @ u

        class _Res:
            nearest_c = nearest

            @staticmethod
            def summary() -> str:
                return "closed form"

        return _Res()


def test_governor_retargets_to_the_constrained_least_squares_map_and_the_loop_holds_it(tmp_path: Path) -> None:
    plant = HeaterFaultPlant(ModelPlant(fit_linear_model()), [HeaterFault(0.0, 1, "dead")])
    ctrl = NarxMpcController(fit_linear_model(), ControllerSettings(fault_retarget=True))
    nearest = _Nearest()
    ctrl.retarget = nearest
    with RunStore(tmp_path / "r.sqlite") as store:
        res = run_closed_loop(plant, ctrl, _loop(900.0), store)
        run = store.load_run(res.run_id)
    assert ctrl.flagged_heaters == frozenset({1}) and len(nearest.calls) == 1
    r, upper = nearest.calls[0]
    np.testing.assert_array_equal(r, REF)
    np.testing.assert_array_equal(upper, [500.0, 0.0, 500.0])
    want = nearest(REF, upper).nearest_c
    assert np.max(np.abs(want - REF)) > 1.0  # the map is out of reach with heater 2 dead
    k = int(np.flatnonzero(run.signals["heater_fault"][:, 1] > 0.5)[0])
    np.testing.assert_allclose(run.signals["governed_c"][:k], run.reference_c[:k])  # no governor before
    np.testing.assert_allclose(run.signals["governed_c"][k:], np.tile(want, (run.n_samples - k, 1)), atol=1e-9)
    assert ctrl.retargets[0]["heaters"] == [2]
    np.testing.assert_allclose(run.temperatures_c[-1], want, atol=0.2)  # and the loop holds that map


def test_governor_map_reaches_the_reachable_zones_and_overheats_none() -> None:
    from thermorust.analysis.reachability import _Forward, check_reachability, governor_map
    from thermorust.config.plant import PlantConfig
    from thermorust.plant.simulated import steady_state

    small = PlantConfig.default().replace(sheet={"nx": 7, "ny": 5}, heaters={"gap_m": 0.08})
    r = _Forward(small, 4000.0)(np.full(15, 250.0))  # reachable by construction, nominal heaters
    upper = np.full(15, 500.0)
    upper[7] = 0.0  # the centre heater dead
    plain = check_reachability(small, r, upper)
    gov = governor_map(small, r, upper)
    assert not gov.reachable and np.max(plain.nearest_c - r) > 1.0  # the plain map overheats a zone
    assert np.all(gov.nearest_c <= r + 0.05)  # the governor's overheats none
    near = np.abs(plain.nearest_c - r) <= 1.0
    assert near.sum() >= 6 and np.all(np.abs(gov.nearest_c - r)[near] < 0.1)
    assert gov.nearest_c[7] < r[7] - 1.0  # the dead heater's own zone stays out of reach
    # held by powers inside the bounds, says the independent Newton inverse
    p = np.asarray(steady_state(small, gov.nearest_c)["powers_w"])
    assert np.all(p > -1.0) and np.all(p < upper + 1.0) and abs(p[7]) < 1.0


@pytest.mark.parametrize("seed", [0, 2])
def test_on_the_simulator_no_false_flag_from_cold_and_a_dead_heater_found_within_120_s(
    tmp_path: Path, seed: int
) -> None:
    """Reduced size: a demo-sized model (the default coverage experiment, 12000 samples; seed 2's
    model found the dead heater only at 264 s before the saturated heat-up test), paper-sim for
    600 s (the heat-up from cold, with most heaters at p_max, is where model error is largest)
    dead-heater for 240 s and weak-heater for 150 s. Full runs and the robustness sweep: benchmarks/scenario_events.py,
    benchmarks/RESULTS.md section 15."""
    from thermorust.config.plant import PlantConfig
    from thermorust.experiments.pipeline import DEMO_SAMPLES, identify, load_scenario_for_run, run_scenario

    ident = identify(PlantConfig.default(), DEMO_SAMPLES, seed, tmp_path / "model")
    first: dict[str, dict[int, float]] = {}
    for name, duration in (("paper-sim", 600.0), ("dead-heater", 240.0), ("weak-heater", 150.0)):
        with RunStore(tmp_path / f"{name}.sqlite") as store:
            res = run_scenario(
                load_scenario_for_run(name, duration),
                ident.model,
                ident.model_path,
                store,
                overrides={"fault_retarget": False},
            )
            f = store.load_run(res.run_id).signals["heater_fault"] > 0.5
            t = store.load_run(res.run_id).time_s
        first[name] = {j + 1: float(t[np.flatnonzero(f[:, j])[0]]) for j in range(f.shape[1]) if f[:, j].any()}
    assert first["paper-sim"] == {}
    assert list(first["dead-heater"]) == [8] and first["dead-heater"][8] <= 120.0
    # heater 7 at 85 %: the heat-up test on the configured plant's physics model (control/heatup_fault.py)
    assert list(first["weak-heater"]) == [7] and first["weak-heater"][7] <= 120.0


def test_declared_out_of_service_heater_is_retargeted_from_the_start(tmp_path: Path) -> None:
    ctrl = NarxMpcController(fit_linear_model(), ControllerSettings(out_of_service=(2,), fault_retarget=True))
    nearest = _Nearest()
    ctrl.retarget = nearest
    with RunStore(tmp_path / "r.sqlite") as store:
        res = run_closed_loop(ModelPlant(fit_linear_model()), ctrl, _loop(60.0), store)
        run = store.load_run(res.run_id)
    assert len(nearest.calls) == 1
    np.testing.assert_array_equal(nearest.calls[0][1], [500.0, 0.0, 500.0])
    want = nearest(REF, nearest.calls[0][1]).nearest_c
    np.testing.assert_allclose(run.signals["governed_c"], np.tile(want, (run.n_samples, 1)), atol=1e-9)


def test_a_failing_governor_keeps_the_scenario_map(tmp_path: Path) -> None:
    def broken(r: np.ndarray, upper: np.ndarray) -> Any:
        raise ValueError("steady state: no solution")

    ctrl = NarxMpcController(fit_linear_model(), ControllerSettings(out_of_service=(2,), fault_retarget=True))
    ctrl.retarget = broken
    with RunStore(tmp_path / "r.sqlite") as store:
        res = run_closed_loop(ModelPlant(fit_linear_model()), ctrl, _loop(60.0), store)
        run = store.load_run(res.run_id)
    assert res.status == "completed" and len(ctrl.retargets) == 1  # tried once, not every step
    assert ctrl.retargets[0]["summary"].startswith("failed: ValueError")
    np.testing.assert_allclose(run.signals["governed_c"], run.reference_c)


# --------------------------------------------------------------------------- saturated heat-up test
def _saturated_detector(h: int, z: int, **kw: Any) -> _Spy:
    """A detector whose bank has been at p_max for ever (reset with u0 = p_max), so its saturated
    test runs on every window fed to ``_test``."""
    det = _Spy(fit_linear_model().to_rust(), z, h, 2, 2, p_max_w=500.0, window=3, confirm=2, **kw)
    det.reset(np.full(z, 21.0), np.full(h, 500.0))
    return det


def _glr_by_least_squares(es: list[np.ndarray], ss: list[np.ndarray], flagged: list[int]) -> tuple[float, np.ndarray]:
    """Independent definition: the common loss c from least squares on g = S 1 alone, and per heater
    j the loss theta_j of the stacked fit e = -(c' g + sum_f l_f s_f + theta_j s_j) (np.linalg.lstsq),
    with the fall in the residual sum of squares it brings over the fit without s_j."""
    e = np.concatenate(es)
    s = np.vstack(ss)
    g = s.sum(axis=1)
    c = float(np.linalg.lstsq(g[:, None], -e, rcond=None)[0][0])
    base = np.column_stack([g] + [s[:, f] for f in flagged])
    rss0 = float(np.sum((e + base @ np.linalg.lstsq(base, -e, rcond=None)[0]) ** 2))
    out = np.full((s.shape[1], 2), np.nan)
    for j in range(s.shape[1]):
        if j in flagged:
            continue
        m = np.column_stack([base, s[:, j]])
        x = np.linalg.lstsq(m, -e, rcond=None)[0]
        out[j] = x[-1], rss0 - float(np.sum((e + m @ x) ** 2))
    return c, out


@pytest.mark.parametrize("flagged", [[], [3]])
def test_saturated_test_equals_stacked_least_squares_and_flags_the_best_heater(flagged: list[int]) -> None:
    h, z = 5, 6
    rng = np.random.default_rng(12)
    det = _saturated_detector(h, z)
    det.flagged = frozenset(flagged)
    # a common 0.2, heater 3 at +0.55 (0.75 in all: below the joint fit's threshold 0.8, so only the
    # saturated test can flag it)
    loss = np.array([0.0, 0.0, 0.55, 0.9 if flagged else 0.0, 0.0]) + 0.2
    es, ss = [], []
    for _ in range(det.window + det.confirm - 1):
        s = rng.uniform(0.5, 3.0, (z, h))
        e = -s @ loss + rng.normal(0.0, 0.05, z)
        es.append(e)
        ss.append(s)
        new = det._test(e, s)
        if len(es) >= det.window:
            c, want = _glr_by_least_squares(es[-det.window :], ss[-det.window :], flagged)
            ok = np.isfinite(want[:, 0])
            np.testing.assert_allclose(det.saturated_loss[ok], want[ok, 0] / (1.0 - c), rtol=1e-9, atol=1e-12)
            assert int(np.nanargmax(want[:, 1])) == 2  # the largest fall names heater 3 (index 2)
    assert new == frozenset({2})  # confirmed in `confirm` consecutive windows, then flagged
    # latched at least at its loss against what the bank delivers, so `fault_action = "remove"` acts
    assert det.loss[2] >= 0.55 / (1.0 - 0.2) - 0.1 > 0.5


def test_saturated_test_ignores_a_common_loss_and_waits_for_saturation() -> None:
    h, z = 5, 6
    rng = np.random.default_rng(3)
    det = _saturated_detector(h, z)
    for _ in range(8):  # every heater 40 % short (the elements still warming): a common loss only
        s = rng.uniform(0.5, 3.0, (z, h))
        assert det._test(-s @ np.full(h, 0.4), s) == frozenset()
        np.testing.assert_allclose(det.saturated_loss, 0.0, atol=1e-9)
    cold = _saturated_detector(h, z)  # the same single-heater loss while the bank delivers < 40 %
    warm = _saturated_detector(h, z)
    idle = _Spy(fit_linear_model().to_rust(), z, h, 2, 2, p_max_w=500.0, window=3, confirm=2)
    idle.reset(np.full(z, 21.0))  # commands at zero: not saturated, the test does not run
    for _ in range(6):
        s = rng.uniform(0.5, 3.0, (z, h))
        loss = np.array([0.0, 0.0, 0.7, 0.0, 0.0])
        assert cold._test(-s @ (loss + 0.65), s) == frozenset()
        warm._test(-s @ loss, s)
        assert idle._test(-s @ loss, s) == frozenset() and not idle.saturated_loss.any()
    assert not cold.saturated_loss.any() and warm.flagged == frozenset({2})


@pytest.mark.parametrize("filters", [0, 1])
def test_native_chains_equal_the_numpy_chains(filters: int) -> None:
    """The chains in Rust (mpc_core::fault_chains) and the numpy path are the same method: equal
    residuals and sensitivities sample by sample, a missing frame included, with and without a
    heater filter."""
    from thermorust import _core

    if not hasattr(_core, "FaultChains"):
        pytest.skip("this build of thermorust._core has no FaultChains")
    from loop_harness import arx_step
    from thermorust.identification.dataset import Dataset
    from thermorust.identification.excitation import prbs_staircase
    from thermorust.identification.narx.fit import FitOptions, fit_narx

    if filters:
        ex = prbs_staircase(3, stage_minutes=30.0, min_hold_s=36.0, seed=1)
        u = ex.powers_w
        y = np.full((u.shape[0], 3), 21.0)
        for k in range(2, u.shape[0]):
            y[k] = arx_step(y[k - 1], y[k - 2], u[k - 1])
        opts = FitOptions(nonlinear=False, train_fraction=1.0, heater_filters=1, heater_filter_tau_s=(60.0,))
        model = fit_narx(Dataset(u, y, 6.0), opts)
    else:
        model = fit_linear_model()
    core, z, h = model.to_rust(), model.n_zones, model.n_heaters
    poles = np.asarray(model.filter_poles)
    assert poles.size == filters
    dets = [
        _Spy(core, z, h, model.output_lags, model.input_lags, horizon=5, filter_poles=poles, native=native)
        for native in (True, False)
    ]
    rng = np.random.default_rng(7)
    yk = np.full(z, 21.0)
    for d in dets:
        d.reset(yk, np.full(h, 100.0))
    for k in range(40):
        uk = rng.uniform(0, 500, h)
        yk = yk + rng.normal(0, 1, z) + 0.01 * uk
        meas = np.full(z, np.nan) if k == 17 else yk
        assert dets[0].update(meas, uk) == dets[1].update(meas, uk)
    assert len(dets[0].seen) == len(dets[1].seen) > 20
    for (ka, ea, sa), (kb, eb, sb) in zip(dets[0].seen, dets[1].seen, strict=True):
        assert ka == kb
        np.testing.assert_allclose(ea, eb, rtol=1e-10, atol=1e-9)
        np.testing.assert_allclose(sa, sb, rtol=1e-10, atol=1e-9)
