"""The operator's stop request: store schema 3 and the closed-loop runner's poll (no browser)."""

from __future__ import annotations

import sqlite3
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from thermorust.config.scenario import load_scenario
from thermorust.experiments.closed_loop import STOPPED_BY_OPERATOR, run_closed_loop
from thermorust.plant.simulated import SimulatedPlant
from thermorust.store.run_store import RUN_STATUSES, RunStore
from thermorust.store.schema import SCHEMA_VERSION
from watch_harness import PIController


def _run(store: RunStore) -> int:
    return store.create_run(scenario={"name": "s"}, plant_config={}, controller={}, n_zones=2, n_heaters=2,
                            sample_time_s=6.0)  # fmt: skip


def test_a_version_2_store_gains_the_stop_request_table(tmp_path: Path) -> None:
    db = tmp_path / "v2.sqlite"
    with RunStore(db) as store:
        _run(store)
    with sqlite3.connect(db) as con:  # make it what schema 2 wrote
        con.execute("DROP TABLE stop_requests")
        con.execute("UPDATE store_meta SET value='2' WHERE key='schema_version'")
    with RunStore(db) as store:
        assert SCHEMA_VERSION == 3
        assert store.db.execute("SELECT value FROM store_meta WHERE key='schema_version'").fetchone() == ("3",)
        assert store.stop_requested(1) is None
        assert store.request_stop(1, "test")


def test_only_a_running_run_takes_a_stop_request_and_the_first_is_kept(tmp_path: Path) -> None:
    with RunStore(tmp_path / "s.sqlite") as store:
        a, b = _run(store), _run(store)
        assert store.request_stop(a, "first")
        assert not store.request_stop(a, "second")
        assert store.stop_requested(a) == {"requested_utc": store.stop_requested(a)["requested_utc"], "source": "first"}
        store.finish_run(b, "completed")
        assert not store.request_stop(b, "late")
        assert store.stop_requested(b) is None
        assert STOPPED_BY_OPERATOR in RUN_STATUSES
        with pytest.raises(ValueError, match="does not exist"):
            store.request_stop(99, "nobody")


class _StopsAt(PIController):
    """A controller whose k-th step stands in for the operator: it writes the stop request."""

    def __init__(self, store: RunStore, at: int, n: int, p_max: float) -> None:
        super().__init__(n, p_max)
        self.store, self.at, self.k = store, at, 0

    def step(self, y: Any, reference: Any) -> Any:
        if self.k == self.at:
            (run_id,) = self.store.db.execute("SELECT MAX(run_id) FROM runs").fetchone()
            assert self.store.request_stop(run_id, "test operator")
        self.k += 1
        return super().step(y, reference)


class _Recording(SimulatedPlant):
    def __init__(self) -> None:
        super().__init__()
        self.applied: list[np.ndarray] = []

    def apply(self, powers_w: Any) -> None:
        self.applied.append(np.asarray(powers_w, dtype=np.float64).copy())
        super().apply(powers_w)


def test_the_runner_turns_every_heater_off_at_the_next_period(tmp_path: Path) -> None:
    scenario = load_scenario("paper-sim").with_overrides(duration_s=300.0)
    with RunStore(tmp_path / "runs.sqlite") as store, _Recording() as plant:
        ctl = _StopsAt(store, at=5, n=plant.n_zones, p_max=plant.p_max_w)
        result = run_closed_loop(plant, ctl, scenario, store)
        run = store.load_run(result.run_id)
        assert result.status == STOPPED_BY_OPERATOR
        assert store.run_info(result.run_id)["status"] == STOPPED_BY_OPERATOR
        # the request was written during step 5: sample 6 is the stop, logged with every heater off
        assert run.k.tolist() == list(range(7))
        assert run.status[-1] == "stopped" and np.all(run.powers_w[-1] == 0.0)
        assert np.all(run.powers_w[5] > 0.0)
        assert np.all(plant.applied[-1] == 0.0) and len(plant.applied) == 7
        assert store.stop_requested(result.run_id)["source"] == "test operator"
