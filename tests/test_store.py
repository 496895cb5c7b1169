"""Run store: exact round trip, crash safety under SIGKILL, CSV and Parquet export."""
from __future__ import annotations

import csv
import math
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from thermorust.store.run_store import RunStore, Sample, sha256_file

NZ, NH = 3, 2


def _sample(k: int) -> Sample:
    # Values with long mantissas, so a lossy round trip shows.
    rng = np.random.default_rng(k)
    return Sample(
        k=k, time_s=6.0 * k,
        temperatures_c=rng.normal(100, 30, NZ), reference_c=np.array([150.0, 1.0 / 3.0, 120.125]),
        powers_w=rng.uniform(0, 500, NH), predicted_c=rng.normal(100, 30, NZ) if k % 2 else None,
        disturbance_c=rng.normal(0, 1, NZ), status="solved" if k % 5 else "max_iterations",
        iterations=k % 17, solve_time_s=1e-4 * (k + 1), step_time_s=2e-4 * (k + 1), fallback=k % 5 == 0,
        max_slack=0.1 * k,
    )


def _new_run(store: RunStore, model: Path | None = None) -> int:
    return store.create_run(scenario={"name": "t", "duration_s": 60.0}, plant_config={"grid": [30, 20]},
                            controller={"np": 20}, n_zones=NZ, n_heaters=NH, sample_time_s=6.0,
                            model_path=model)


def _same(a: Sample, b: Sample) -> None:
    assert (a.k, a.time_s, a.status, a.iterations, a.fallback) == (b.k, b.time_s, b.status, b.iterations, b.fallback)
    assert (a.solve_time_s, a.step_time_s, a.max_slack) == (b.solve_time_s, b.step_time_s, b.max_slack)
    for name in ("temperatures_c", "reference_c", "powers_w", "predicted_c", "disturbance_c"):
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            assert np.array_equal(x, y), name


def test_roundtrip_is_exact_and_metadata_kept(tmp_path: Path) -> None:
    model = tmp_path / "model.json"
    model.write_text('{"format": "x"}')
    with RunStore(tmp_path / "runs.sqlite") as store:
        rid = _new_run(store, model)
        for k in range(12):
            store.append_sample(rid, _sample(k))
        store.add_snapshot(rid, 100.0, "sheet_c", np.arange(6, dtype=float).reshape(2, 3) + 0.5)
        store.finish_run(rid, "completed", {"max_overshoot": 1.5})
    with RunStore(tmp_path / "runs.sqlite") as store:
        assert store.resolve("latest") == rid
        info = store.run_info(rid)
        assert info["status"] == "completed" and info["n_samples"] == 12
        assert info["model_sha256"] == sha256_file(model) and len(info["model_sha256"]) == 64
        assert info["scenario"] == {"name": "t", "duration_s": 60.0} and info["controller"] == {"np": 20}
        assert info["metrics"] == {"max_overshoot": 1.5}
        for k, s in enumerate(store.iter_samples(rid)):
            _same(s, _sample(k))
        run = store.load_run(rid)
        assert run.temperatures_c.shape == (12, NZ) and run.powers_w.shape == (12, NH)
        assert np.isnan(run.predicted_c[0]).all() and not np.isnan(run.predicted_c[1]).any()
        [(t, kind, f)] = run.snapshots
        assert t == 100.0 and kind == "sheet_c" and np.array_equal(f, np.arange(6).reshape(2, 3) + 0.5)


def test_bad_samples_and_ids_are_rejected(tmp_path: Path) -> None:
    with RunStore(tmp_path / "runs.sqlite") as store:
        rid = _new_run(store)
        bad = _sample(0)
        with pytest.raises(ValueError, match=r"powers_w must have shape \(2,\)"):
            store.append_sample(rid, Sample(**{**bad.__dict__, "powers_w": np.zeros(3)}))
        with pytest.raises(ValueError, match="temperatures_c has non-finite"):
            store.append_sample(rid, Sample(**{**bad.__dict__, "temperatures_c": np.array([1.0, np.nan, 2.0])}))
        with pytest.raises(ValueError, match="run 99 does not exist"):
            store.append_sample(99, bad)
        with pytest.raises(ValueError, match="'latest'"):
            store.resolve("last")
        with pytest.raises(ValueError, match="status"):
            store.finish_run(rid, "done")
        store.append_sample(rid, bad)
        with pytest.raises(Exception):  # duplicate k: the primary key refuses it
            store.append_sample(rid, bad)
        assert store.run_info(rid)["n_samples"] == 1
    (tmp_path / "junk.sqlite").write_bytes(b"not a database at all" * 100)
    with pytest.raises(ValueError, match="not a thermorust run store"):
        RunStore(tmp_path / "junk.sqlite")


WRITER = textwrap.dedent(
    """
    import sys, time
    sys.path.insert(0, {tests!r})
    from test_store import _new_run, _sample
    from thermorust.store.run_store import RunStore
    store = RunStore({db!r})
    rid = _new_run(store)
    k = 0
    while True:
        store.append_sample(rid, _sample(k))
        k += 1
        if k == 40:
            print("ready", flush=True)
    """
)


def test_sigkill_mid_run_loses_at_most_the_sample_in_flight(tmp_path: Path) -> None:
    db = tmp_path / "runs.sqlite"
    code = WRITER.format(tests=str(Path(__file__).parent), db=str(db))
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
        time.sleep(0.3)  # let it write more, then kill it inside whatever it is doing
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    with RunStore(db) as store:
        rid = store.resolve("latest")
        info = store.run_info(rid)
        assert info["status"] == "running"  # never finished: visible as such
        samples = list(store.iter_samples(rid))
        assert len(samples) >= 40 and info["n_samples"] == len(samples)
        assert [s.k for s in samples] == list(range(len(samples)))  # no gaps, no torn rows
        for s in samples:
            _same(s, _sample(s.k))


def test_csv_and_parquet_exports_match_the_store(tmp_path: Path) -> None:
    with RunStore(tmp_path / "runs.sqlite") as store:
        rid = _new_run(store)
        for k in range(5):
            store.append_sample(rid, _sample(k))
        p = store.export_csv(rid, tmp_path / "run.csv")
        with open(p, newline="") as fh:
            rows = list(csv.DictReader(fh))
        assert len(rows) == 5
        for row, s in zip(rows, store.iter_samples(rid)):
            assert float(row["time_s"]) == s.time_s
            assert [float(row[f"T{z + 1}_c"]) for z in range(NZ)] == s.temperatures_c.tolist()
            assert [float(row[f"P{h + 1}_w"]) for h in range(NH)] == s.powers_w.tolist()
            if s.predicted_c is None:
                assert math.isnan(float(row["Tnext_pred1_c"]))
            assert row["status"] == s.status and int(row["fallback"]) == int(s.fallback)
        import pyarrow.parquet as pq

        t = pq.read_table(store.export_parquet(rid, tmp_path / "run.parquet"))
        assert t.num_rows == 5
        assert t.column("P2_w").to_pylist() == [s.powers_w[1] for s in store.iter_samples(rid)]
        assert b"thermorust_run" in t.schema.metadata


def test_parquet_without_pyarrow_says_how_to_install(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "pyarrow", None)
    monkeypatch.setitem(sys.modules, "pyarrow.parquet", None)
    with RunStore(tmp_path / "runs.sqlite") as store:
        rid = _new_run(store)
        with pytest.raises(ImportError, match=r"pip install 'thermorust\[export\]'"):
            store.export_parquet(rid, tmp_path / "run.parquet")


def test_many_processes_opening_one_new_store_at_once_all_succeed(tmp_path: Path) -> None:
    # A reader may open the store while the run that creates it is still creating it.
    import subprocess
    import sys

    db = tmp_path / "new.sqlite"
    # Every process imports first, then all open the store at the same instant.
    code = ("import sys, time; from thermorust.store.run_store import RunStore\n"
            "start = float(sys.argv[2])\n"
            "while time.time() < start: pass\n"
            "with RunStore(sys.argv[1]) as s: s.run_ids()\n")
    start = time.time() + 3.0
    procs = [subprocess.Popen([sys.executable, "-c", code, str(db), repr(start)], stderr=subprocess.PIPE)
             for _ in range(12)]
    errors = [p.communicate(timeout=60)[1].decode() for p in procs]
    assert [p.returncode for p in procs] == [0] * 12, errors
    with RunStore(db) as store:
        assert store.run_ids() == []
