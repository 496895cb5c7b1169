"""Run store: exact round trip, crash safety under SIGKILL, CSV and Parquet export."""

from __future__ import annotations

import csv
import math
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from thermorust.store.run_store import RunStore, Sample, sha256_file
from thermorust.store.signals import SignalSpec

NZ, NH = 3, 2
# A controller's declared signals: a per-zone vector with gaps, a per-heater one, two scalars.
SIGNALS = {
    "predicted_c": SignalSpec("zones", "C", column="Tnext_pred{i}_c"),
    "integrator_w": SignalSpec("heaters", "W", column="I{i}_w"),
    "iterations": SignalSpec("scalar", "1", dtype="int"),
    "solve_time_s": SignalSpec("scalar", "s"),
}


def _sample(k: int) -> Sample:
    # Values with long mantissas, so a lossy round trip shows.
    rng = np.random.default_rng(k)
    signals: dict[str, Any] = {
        "integrator_w": rng.uniform(-50, 50, NH),
        "iterations": k % 17,
        "solve_time_s": 1e-4 * (k + 1) / 3,
    }
    if k % 2:
        signals["predicted_c"] = rng.normal(100, 30, NZ)
    return Sample(
        k=k,
        time_s=6.0 * k,
        temperatures_c=rng.normal(100, 30, NZ),
        reference_c=np.array([150.0, 1.0 / 3.0, 120.125]),
        powers_w=rng.uniform(0, 500, NH),
        status="solved" if k % 5 else "max_iterations",
        step_time_s=2e-4 * (k + 1),
        fallback=k % 5 == 0,
        signals=signals,
    )


def _new_run(store: RunStore, model: Path | None = None) -> int:
    return store.create_run(
        scenario={"name": "t", "duration_s": 60.0},
        plant_config={"grid": [30, 20]},
        controller={"np": 20},
        n_zones=NZ,
        n_heaters=NH,
        sample_time_s=6.0,
        model_path=model,
        signals=SIGNALS,
    )


def _same(a: Sample, b: Sample) -> None:
    assert (a.k, a.time_s, a.status, a.fallback, a.step_time_s) == (b.k, b.time_s, b.status, b.fallback, b.step_time_s)
    for name in ("temperatures_c", "reference_c", "powers_w"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert sorted(a.signals) == sorted(b.signals)
    for name in a.signals:
        assert np.array_equal(np.asarray(a.signals[name]), np.asarray(b.signals[name])), name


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
        assert np.isnan(run.signals["predicted_c"][0]).all() and not np.isnan(run.signals["predicted_c"][1]).any()
        assert run.signals["integrator_w"].shape == (12, NH) and run.signals["iterations"].shape == (12,)
        assert run.signal_specs == SIGNALS and info["signals"]["iterations"]["dtype"] == "int"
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
        with pytest.raises(ValueError, match="signal 'gain' is not declared"):
            store.append_sample(rid, Sample(**{**bad.__dict__, "signals": {"gain": 1.0}}))
        with pytest.raises(ValueError, match=r"signal integrator_w must have shape \(2,\)"):
            store.append_sample(rid, Sample(**{**bad.__dict__, "signals": {"integrator_w": np.zeros(3)}}))
        with pytest.raises(ValueError, match="'iterations' = nan must be finite"):
            store.append_sample(rid, Sample(**{**bad.__dict__, "signals": {"iterations": math.nan}}))
        store.append_sample(rid, bad)
        with pytest.raises(sqlite3.IntegrityError, match="UNIQUE"):  # duplicate k: the primary key refuses it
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
        for row, s in zip(rows, store.iter_samples(rid), strict=False):
            assert float(row["time_s"]) == s.time_s
            assert [float(row[f"T{z + 1}_c"]) for z in range(NZ)] == s.temperatures_c.tolist()
            assert [float(row[f"P{h + 1}_w"]) for h in range(NH)] == s.powers_w.tolist()
            if "predicted_c" not in s.signals:
                assert math.isnan(float(row["Tnext_pred1_c"]))
            else:
                assert [float(row[f"Tnext_pred{z + 1}_c"]) for z in range(NZ)] == s.signals["predicted_c"].tolist()
            assert [float(row[f"I{h + 1}_w"]) for h in range(NH)] == s.signals["integrator_w"].tolist()
            assert (
                row["iterations"] == str(s.signals["iterations"])
                and float(row["solve_time_s"]) == s.signals["solve_time_s"]
            )
            assert row["status"] == s.status and int(row["fallback"]) == int(s.fallback)
        import pyarrow.parquet as pq

        t = pq.read_table(store.export_parquet(rid, tmp_path / "run.parquet"))
        assert t.num_rows == 5
        assert t.column("P2_w").to_pylist() == [s.powers_w[1] for s in store.iter_samples(rid)]
        assert t.column("iterations").to_pylist() == [k % 17 for k in range(5)]
        assert t.column("Tnext_pred1_c").to_pylist()[0] is None or math.isnan(t.column("Tnext_pred1_c").to_pylist()[0])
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
    code = (
        "import sys, time; from thermorust.store.run_store import RunStore\n"
        "start = float(sys.argv[2])\n"
        "while time.time() < start: pass\n"
        "with RunStore(sys.argv[1]) as s: s.run_ids()\n"
    )
    start = time.time() + 3.0
    procs = [
        subprocess.Popen([sys.executable, "-c", code, str(db), repr(start)], stderr=subprocess.PIPE) for _ in range(12)
    ]
    errors = [p.communicate(timeout=60)[1].decode() for p in procs]
    assert [p.returncode for p in procs] == [0] * 12, errors
    with RunStore(db) as store:
        assert store.run_ids() == []
