"""Closed-loop runner: sample timing, logging, snapshots, and heaters off on every exit path."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from loop_harness import REF, ModelPlant, fit_linear_model
from thermorust.analysis.metrics import METRIC_KEYS
from thermorust.config.controller import ControllerSettings
from thermorust.config.scenario import Scenario
from thermorust.control.mpc.narx_mpc import NarxMpcController
from thermorust.experiments.closed_loop import run_closed_loop
from thermorust.store.run_store import RunStore


@pytest.fixture(scope="module")
def linear_model() -> Any:
    return fit_linear_model()


def _scenario(duration: float = 120.0, snaps: tuple[float, ...] = (0.0, 10.0, 60.0)) -> Scenario:
    return Scenario(name="t", reference_c=tuple(REF), duration_s=duration, snapshot_times_s=snaps)


def _metrics_by_hand(run: Any) -> dict[str, Any]:
    """The paper's metrics from the stored arrays with plain loops (not thermorust.analysis.metrics):
    e = r - T; mean / max |e| over samples with t >= 1000 s (1 us slack), max(0, T - r), the first
    sample time after which every zone stays within +-10 C, step-time mean and percentiles by
    linear interpolation between order statistics; None where a run cannot define them."""
    n, z = run.temperatures_c.shape
    ref = [[float(run.reference_c[k][i]) for i in range(z)] for k in range(n)]
    err = [[ref[k][i] - float(run.temperatures_c[k][i]) for i in range(z)] for k in range(n)]
    late = [abs(err[k][i]) for k in range(n) if run.time_s[k] >= 1000.0 - 1e-6 for i in range(z)]
    settle = None
    for k in range(n - 1, -1, -1):  # walk back from the end while every zone is inside the band
        if any(abs(e) > 10.0 for e in err[k]):
            break
        settle = float(run.time_s[k])
    ms = sorted(float(s) * 1e3 for s in run.step_time_s)

    def pct(q: float) -> float:
        h = (len(ms) - 1) * q / 100.0
        lo = int(h)
        return ms[lo] if lo + 1 >= len(ms) else ms[lo] + (h - lo) * (ms[lo + 1] - ms[lo])

    return {
        "avg_error_after_1000s": sum(late) / len(late) if late else None,
        "max_error_after_1000s": max(late) if late else None,
        "max_overshoot": max(max(0.0, -e) for row in err for e in row),
        "settling_time_s": settle,
        "step_ms_mean": sum(ms) / len(ms) if ms else None,
        "step_ms_p50": pct(50) if ms else None,
        "step_ms_p99": pct(99) if ms else None,
        "fallback_steps": sum(1 for f in run.fallback if f),
    }


def test_run_logs_every_sample_and_ends_with_heaters_off(linear_model: Any, tmp_path: Path) -> None:
    plant = ModelPlant(linear_model)
    ctrl = NarxMpcController(linear_model, ControllerSettings(np=20, nc=3))
    with RunStore(tmp_path / "r.sqlite") as store:
        res = run_closed_loop(plant, ctrl, _scenario(), store)
        run = store.load_run(res.run_id)
    assert res.status == "completed" and res.n_samples == 21 == run.n_samples
    assert np.array_equal(run.time_s, 6.0 * np.arange(21))
    assert plant.closed == 1 and np.array_equal(plant.applied[-1], np.zeros(3))
    # sample k logs the command applied at k: the plant saw exactly the logged inputs, in order
    assert np.array_equal(np.array(plant.applied[:-1]), run.powers_w)
    assert [t for t, kind, _ in run.snapshots] == [0.0, 10.0, 60.0]
    assert all(kind == "camera_c" for _, kind, _ in run.snapshots)
    t10 = run.snapshots[1][2]
    # the 10 s frame shows the zone temperatures after sample 1 (the harness steps whole samples)
    assert t10[0] == pytest.approx(run.temperatures_c[1], abs=0.03)
    expect = _metrics_by_hand(run)
    assert set(expect) == set(METRIC_KEYS)
    for got in (res.metrics, run.info["metrics"]):  # what the runner returned and what the store holds
        for key, value in expect.items():
            assert (got[key] is None) if value is None else got[key] == pytest.approx(value, rel=1e-9, abs=1e-12), key
    # a 120 s run: nothing "after 1000 s" exists (None), yet the fast harness plant settles in it
    assert expect["avg_error_after_1000s"] is None and expect["max_error_after_1000s"] is None
    assert expect["settling_time_s"] is not None and 0.0 < expect["settling_time_s"] < 120.0
    assert run.info["status"] == "completed" and run.info["plant_kind"] == "ModelPlant"
    assert run.info["controller"]["np"] == 20 and np.all(run.step_time_s > 0)
    assert run.info["controller"]["constraint_steps"] == [1, 5, 20]  # the steps used, not None


class _Exploding:
    """Wraps a controller and raises at sample ``at``."""

    def __init__(self, inner: NarxMpcController, at: int, exc: BaseException) -> None:
        self.inner, self.at, self.exc, self.k = inner, at, exc, 0

    def __getattr__(self, name: str) -> Any:  # the Controller protocol's properties, from the wrapped one
        return getattr(self.inner, name)

    def reset(self, y0: Any) -> None:
        self.inner.reset(y0)

    def step(self, y: Any, r: Any) -> Any:
        if self.k == self.at:
            raise self.exc
        self.k += 1
        return self.inner.step(y, r)


@pytest.mark.parametrize("exc, status", [(RuntimeError("camera lost"), "failed"), (KeyboardInterrupt(), "interrupted")])
def test_failures_leave_heaters_off_and_the_log_consistent(
    linear_model: Any, tmp_path: Path, exc: BaseException, status: str
) -> None:
    plant = ModelPlant(linear_model)
    ctrl = _Exploding(NarxMpcController(linear_model, ControllerSettings(np=20, nc=3)), 5, exc)
    with RunStore(tmp_path / "r.sqlite") as store:
        with pytest.raises(type(exc)):
            run_closed_loop(plant, ctrl, _scenario(), store)
        info = store.run_info(store.resolve("latest"))
        run = store.load_run(store.resolve("latest"))
    assert plant.closed == 1 and np.array_equal(plant.applied[-1], np.zeros(3))
    assert info["status"] == status and info["n_samples"] == 5
    # the metrics of the samples logged before the failure, stored with the failed run
    for key, value in _metrics_by_hand(run).items():
        got = info["metrics"][key]
        assert (got is None) if value is None else got == pytest.approx(value, rel=1e-9, abs=1e-12), key


def test_zone_count_mismatch_is_refused(linear_model: Any, tmp_path: Path) -> None:
    bad = Scenario(name="t", reference_c=(100.0, 100.0), duration_s=60.0)
    with RunStore(tmp_path / "r.sqlite") as store, pytest.raises(ValueError, match="2 zone references.*3 zones"):
        run_closed_loop(ModelPlant(linear_model), NarxMpcController(linear_model), bad, store)


KILLED_RUN = """
import sys
sys.path.insert(0, {tests!r})
import loop_harness as t
from thermorust.config.controller import ControllerSettings
from thermorust.control.mpc.narx_mpc import NarxMpcController
from thermorust.experiments.closed_loop import run_closed_loop
from thermorust.config.scenario import Scenario
from thermorust.store.run_store import RunStore
model = t.fit_linear_model()
scenario = Scenario(name="long", reference_c=tuple(t.REF), duration_s=60000.0, snapshot_times_s=())
with RunStore({db!r}) as store:
    run_closed_loop(t.ModelPlant(model), NarxMpcController(model, ControllerSettings(np=20, nc=3)), scenario, store)
"""


def signal_run_after_samples(code: str, db: Path, n_samples: int, sig: int) -> Any:
    """Run ``code`` in a subprocess; once its run has stored ``n_samples`` samples, send ``sig``."""
    import subprocess
    import sys
    import time

    proc = subprocess.Popen([sys.executable, "-c", code])
    try:
        deadline = time.monotonic() + 60
        n = 0
        while n < n_samples and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.2)
            if db.exists():
                with RunStore(db) as store:
                    ids = store.run_ids()
                    n = store.run_info(ids[-1])["n_samples"] if ids else 0
        assert n >= n_samples, "the run did not get going"
        proc.send_signal(sig)
        proc.wait(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    return proc


def test_sigkilled_closed_loop_keeps_every_committed_sample_intact(linear_model: Any, tmp_path: Path) -> None:
    import signal

    db = tmp_path / "runs.sqlite"
    code = KILLED_RUN.format(tests=str(Path(__file__).parent), db=str(db))
    proc = signal_run_after_samples(code, db, 30, signal.SIGKILL)
    assert proc.returncode == -signal.SIGKILL
    with RunStore(db) as store:
        rid = store.resolve("latest")
        info = store.run_info(rid)
        run = store.load_run(rid)
    assert info["status"] == "running" and run.n_samples >= 30
    assert np.array_equal(run.k, np.arange(run.n_samples))
    # The plant and controller are deterministic: replaying the same loop must reproduce every
    # committed sample exactly (timings aside).
    plant = ModelPlant(linear_model)
    ctrl = NarxMpcController(linear_model, ControllerSettings(np=20, nc=3))
    plant.reset()
    ctrl.reset(plant.zone_temperatures())
    for k in range(run.n_samples):
        y = plant.zone_temperatures()
        st = ctrl.step(y, REF)
        assert np.array_equal(run.temperatures_c[k], y) and np.array_equal(run.powers_w[k], st.u), k
        assert np.array_equal(run.signals["disturbance_c"][k], st.signals["disturbance_c"]), k
        plant.apply(st.u)
        plant.advance(6.0)


@pytest.mark.parametrize(
    "case, match",
    [
        ("sample_time", "identified at sample_time_s = 6 s but scenario 't' runs at sample_time_s = 3 s"),
        ("heaters", "n_heaters = 3 but the plant has 4"),
        ("p_max", "p_max_w = 600 W exceeds the plant's heater limit p_max_w = 500 W"),
    ],
)
def test_incompatible_model_or_limits_are_refused_before_a_run_is_created(
    linear_model: Any, tmp_path: Path, case: str, match: str
) -> None:
    plant = ModelPlant(linear_model)
    settings = ControllerSettings(np=20, nc=3, p_max_w=600.0 if case == "p_max" else 500.0)
    ctrl = NarxMpcController(linear_model, settings)
    scenario = _scenario()
    if case == "sample_time":
        scenario = Scenario(name="t", reference_c=tuple(REF), duration_s=120.0, sample_time_s=3.0)
    if case == "heaters":
        plant = type("FourHeaterPlant", (ModelPlant,), {"n_heaters": property(lambda self: 4)})(linear_model)
    with RunStore(tmp_path / "r.sqlite") as store:
        with pytest.raises(ValueError, match=match):
            run_closed_loop(plant, ctrl, scenario, store)
        assert store.run_ids() == []  # nothing half-made in the store
    assert plant.applied == []  # the plant was never commanded


def test_the_heater_bounds_have_one_key_each() -> None:
    # u_max and u_min are not controller settings: p_max_w is the upper bound, 0 the lower one
    for key, value in (("u_max", 600.0), ("u_min", -10.0)):
        with pytest.raises(ValueError, match=rf"unknown controller setting\(s\) \['{key}'\]"):
            ControllerSettings.from_dict({key: value})
    mpc = ControllerSettings(p_max_w=400.0).mpc_settings()
    assert (mpc["u_min"], mpc["u_max"]) == (0.0, 400.0)
    assert ControllerSettings(screening=False).mpc_settings()["screening"] is False


class _ClosingFails(ModelPlant):
    def close(self) -> None:
        super().close()
        raise OSError("serial port gone")


def test_close_raising_still_finishes_the_run_and_surfaces_the_error(linear_model: Any, tmp_path: Path) -> None:
    plant = _ClosingFails(linear_model)
    with RunStore(tmp_path / "r.sqlite") as store:
        with pytest.raises(OSError, match="serial port gone"):
            run_closed_loop(
                plant,
                NarxMpcController(linear_model, ControllerSettings(np=20, nc=3)),
                _scenario(duration=30.0, snaps=()),
                store,
            )
        info = store.run_info(store.resolve("latest"))
    assert info["status"] == "failed" and info["n_samples"] == 6 and info["metrics"] is not None


def test_close_raising_does_not_hide_the_original_error(linear_model: Any, tmp_path: Path) -> None:
    plant = _ClosingFails(linear_model)
    ctrl = _Exploding(NarxMpcController(linear_model, ControllerSettings(np=20, nc=3)), 3, RuntimeError("camera lost"))
    with RunStore(tmp_path / "r.sqlite") as store:
        with pytest.raises(RuntimeError, match="camera lost"):
            run_closed_loop(plant, ctrl, _scenario(), store)
        assert store.run_info(store.resolve("latest"))["status"] == "failed"


class _InterruptedAdvance(ModelPlant):
    def advance(self, seconds: float) -> None:
        if self.time_s >= 24.0:
            raise KeyboardInterrupt
        super().advance(seconds)


def test_ctrl_c_during_advance_turns_heaters_off(linear_model: Any, tmp_path: Path) -> None:
    plant = _InterruptedAdvance(linear_model)
    with RunStore(tmp_path / "r.sqlite") as store:
        with pytest.raises(KeyboardInterrupt):
            run_closed_loop(plant, NarxMpcController(linear_model, ControllerSettings(np=20, nc=3)), _scenario(), store)
        info = store.run_info(store.resolve("latest"))
    assert plant.closed == 1 and np.array_equal(plant.applied[-1], np.zeros(3))
    assert info["status"] == "interrupted" and info["n_samples"] == 5


class _FineCamera(ModelPlant):
    """A camera at 0.01 K per count (not the A35's 0.04)."""

    kelvin_per_count = 0.01

    def read_frame(self) -> np.ndarray:
        return np.round((np.tile(self._y[0], (4, 1)) + 273.15) / 0.01).astype(np.uint16)


def test_snapshots_use_the_plant_camera_scale(linear_model: Any, tmp_path: Path) -> None:
    plant = _FineCamera(linear_model)
    with RunStore(tmp_path / "r.sqlite") as store:
        res = run_closed_loop(
            plant,
            NarxMpcController(linear_model, ControllerSettings(np=20, nc=3)),
            _scenario(duration=30.0, snaps=(0.0, 12.0)),
            store,
        )
        run = store.load_run(res.run_id)
    for (t, _, frame), k in zip(run.snapshots, (0, 2), strict=False):
        assert frame[0] == pytest.approx(run.temperatures_c[k], abs=0.006), t


TERMINATED_RUN = """
import sys
sys.path.insert(0, {tests!r})
import loop_harness as t
from thermorust.cli.app import terminate_on_sigterm
from thermorust.config.controller import ControllerSettings
from thermorust.control.mpc.narx_mpc import NarxMpcController
from thermorust.experiments.closed_loop import run_closed_loop
from thermorust.config.scenario import Scenario
from thermorust.store.run_store import RunStore

class MarkedPlant(t.ModelPlant):
    def close(self):
        super().close()
        open({marker!r}, "w").write("heaters off")

model = t.fit_linear_model()
scenario = Scenario(name="long", reference_c=tuple(t.REF), duration_s=60000.0, snapshot_times_s=())
with terminate_on_sigterm(), RunStore({db!r}) as store:
    try:
        run_closed_loop(MarkedPlant(model), NarxMpcController(model, ControllerSettings(np=20, nc=3)), scenario, store)
    except SystemExit as stop:
        sys.exit(stop.code)
"""


def test_sigterm_turns_heaters_off_and_marks_the_run_terminated(tmp_path: Path) -> None:
    import signal

    db, marker = tmp_path / "runs.sqlite", tmp_path / "closed.txt"
    code = TERMINATED_RUN.format(tests=str(Path(__file__).parent), db=str(db), marker=str(marker))
    proc = signal_run_after_samples(code, db, 10, signal.SIGTERM)
    assert proc.returncode == 128 + signal.SIGTERM
    assert marker.read_text() == "heaters off"
    with RunStore(db) as store:
        info = store.run_info(store.resolve("latest"))
    assert info["status"] == "terminated" and info["n_samples"] >= 10
