"""Closed-loop runner: sample timing, logging, snapshots, and heaters off on every exit path."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from test_loop_controller import REF, ModelPlant, linear_model  # noqa: F401  (fixture)
from thermorust.controller import ControllerSettings, NarxMpcController
from thermorust.metrics import compute_metrics
from thermorust.runner import run_closed_loop
from thermorust.scenario import Scenario
from thermorust.store import RunStore


def _scenario(duration: float = 120.0, snaps: tuple[float, ...] = (0.0, 10.0, 60.0)) -> Scenario:
    return Scenario(name="t", reference_c=tuple(REF), duration_s=duration, snapshot_times_s=snaps)


def test_run_logs_every_sample_and_ends_with_heaters_off(linear_model: Any, tmp_path: Path) -> None:  # noqa: F811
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
    expect = compute_metrics(run.time_s, run.temperatures_c, run.reference_c, run.step_time_s, run.fallback)
    assert res.metrics == expect == run.info["metrics"]
    assert run.info["status"] == "completed" and run.info["plant_kind"] == "ModelPlant"
    assert run.info["controller"]["np"] == 20 and np.all(run.step_time_s > 0)


class _Exploding:
    """Wraps a controller and raises at sample ``at``."""

    def __init__(self, inner: NarxMpcController, at: int, exc: BaseException) -> None:
        self.inner, self.at, self.exc, self.k = inner, at, exc, 0

    def reset(self, y0: Any) -> None:
        self.inner.reset(y0)

    def describe(self) -> dict[str, Any]:
        return self.inner.describe()

    def step(self, y: Any, r: Any) -> Any:
        if self.k == self.at:
            raise self.exc
        self.k += 1
        return self.inner.step(y, r)


@pytest.mark.parametrize("exc, status", [(RuntimeError("camera lost"), "failed"), (KeyboardInterrupt(), "interrupted")])
def test_failures_leave_heaters_off_and_the_log_consistent(linear_model: Any, tmp_path: Path,  # noqa: F811
                                                           exc: BaseException, status: str) -> None:
    plant = ModelPlant(linear_model)
    ctrl = _Exploding(NarxMpcController(linear_model, ControllerSettings(np=20, nc=3)), 5, exc)
    with RunStore(tmp_path / "r.sqlite") as store:
        with pytest.raises(type(exc)):
            run_closed_loop(plant, ctrl, _scenario(), store)
        info = store.run_info(store.resolve("latest"))
    assert plant.closed == 1 and np.array_equal(plant.applied[-1], np.zeros(3))
    assert info["status"] == status and info["n_samples"] == 5
    assert info["metrics"]["max_overshoot"] is not None


def test_zone_count_mismatch_is_refused(linear_model: Any, tmp_path: Path) -> None:  # noqa: F811
    bad = Scenario(name="t", reference_c=(100.0, 100.0), duration_s=60.0)
    with RunStore(tmp_path / "r.sqlite") as store, pytest.raises(ValueError, match="2 zone references.*3 zones"):
        run_closed_loop(ModelPlant(linear_model), NarxMpcController(linear_model), bad, store)


KILLED_RUN = """
import sys
sys.path.insert(0, {tests!r})
import test_loop_controller as t
from thermorust.controller import ControllerSettings, NarxMpcController
from thermorust.runner import run_closed_loop
from thermorust.scenario import Scenario
from thermorust.store import RunStore
model = t.linear_model.__wrapped__()
scenario = Scenario(name="long", reference_c=tuple(t.REF), duration_s=60000.0, snapshot_times_s=())
with RunStore({db!r}) as store:
    run_closed_loop(t.ModelPlant(model), NarxMpcController(model, ControllerSettings(np=20, nc=3)), scenario, store)
"""


def test_sigkilled_closed_loop_keeps_every_committed_sample_intact(linear_model: Any, tmp_path: Path) -> None:  # noqa: F811
    import signal
    import subprocess
    import sys
    import time

    db = tmp_path / "runs.sqlite"
    code = KILLED_RUN.format(tests=str(Path(__file__).parent), db=str(db))
    proc = subprocess.Popen([sys.executable, "-c", code])
    try:
        deadline = time.monotonic() + 60
        n = 0
        while n < 30 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.2)
            if db.exists():
                with RunStore(db) as store:
                    ids = store.run_ids()
                    n = store.run_info(ids[-1])["n_samples"] if ids else 0
        assert n >= 30, "the run did not get going"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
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
        assert np.array_equal(run.disturbance_c[k], st.disturbance_c), k
        plant.apply(st.u)
        plant.advance(6.0)
