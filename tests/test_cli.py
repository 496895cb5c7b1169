"""The thermorust CLI: argument errors, report/export of a stored run, and the demo end to end."""
from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from thermorust.cli import main
from thermorust.metrics import compute_metrics, read_metrics
from thermorust.store import RunStore, Sample


def _store_with_run(path: Path, n: int = 200, nz: int = 3, nh: int = 3) -> int:
    """A run whose samples follow a first-order approach to the references (known metrics)."""
    r = np.array([150.0, 120.0, 100.0])[:nz]
    with RunStore(path) as store:
        rid = store.create_run(scenario={"name": "synthetic", "description": "first-order approach"},
                               plant_config={}, controller={"np": 30}, n_zones=nz, n_heaters=nh, sample_time_s=6.0)
        for k in range(n):
            t = 6.0 * k
            y = r - (r - 21.0) * np.exp(-t / 150.0)
            store.append_sample(rid, Sample(k=k, time_s=t, temperatures_c=y, reference_c=r,
                                            powers_w=np.full(nh, 250.0), step_time_s=1e-3, status="solved"))
        store.add_snapshot(rid, 100.0, "camera_c", np.random.default_rng(0).normal(100, 5, (16, 20)))
        store.finish_run(rid, "completed")
    return rid


def test_report_and_export_of_a_stored_run(tmp_path: Path) -> None:
    db = tmp_path / "runs.sqlite"
    rid = _store_with_run(db)
    out = tmp_path / "report"
    assert main(["report", "latest", "--store", str(db), "--out", str(out)]) == 0
    m = read_metrics(out / "metrics.json")
    with RunStore(db) as store:
        run = store.load_run(rid)
    expect = compute_metrics(run.time_s, run.temperatures_c, run.reference_c, run.step_time_s, run.fallback)
    for key, value in expect.items():
        assert m[key] == pytest.approx(value) if value is not None else m[key] is None
    # the settling time of a first-order approach is where (r - 21) e^{-t/150} first drops to 10
    tau_settle = 150.0 * np.log((150.0 - 21.0) / 10.0)
    assert tau_settle <= m["settling_time_s"] < tau_settle + 6.0
    text = (out / "report.md").read_text()
    assert "paper NARX-MPC" in text and "| 0.7 |" in text and "560" in text
    for fig in ("zone_errors.png", "heater_inputs.png", "sheet_maps_camera.png"):
        assert (out / fig).stat().st_size > 1000, fig
    csv_path = tmp_path / "run.csv"
    assert main(["export", str(rid), "--store", str(db), "--out", str(csv_path)]) == 0
    with open(csv_path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 200 and float(rows[-1]["T1_c"]) == run.temperatures_c[-1, 0]
    pq_path = tmp_path / "run.parquet"
    assert main(["export", "latest", "--store", str(db), "--out", str(pq_path)]) == 0
    import pyarrow.parquet as pq

    assert pq.read_table(pq_path).num_rows == 200


@pytest.mark.parametrize(
    "argv, match",
    [
        (["report", "7", "--store", "{db}", "--out", "{tmp}/o"], "run 7 does not exist"),
        (["report", "seven", "--store", "{db}", "--out", "{tmp}/o"], "run id"),
        (["export", "1", "--store", "{tmp}/missing.sqlite", "--out", "{tmp}/x.csv"], "no such run store"),
        (["run", "paper-simm", "--model", "{tmp}/m.json"], "paper-sim"),
        (["run", "{tmp}/nope.toml", "--model", "{tmp}/m.json"], "does not exist"),
        (["validate", "--model", "{tmp}/m.json", "--dataset", "{tmp}/d.npz", "--out", "{tmp}/v"], "--model"),
    ],
)
def test_user_errors_exit_2_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str],
                                          match: str) -> None:
    db = tmp_path / "runs.sqlite"
    _store_with_run(db, n=5)
    argv = [a.format(db=db, tmp=tmp_path) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("thermorust: error:") and match in err


def test_argparse_rejects_bad_numbers(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["demo", "--out", "x", "--samples", "-5"])
    assert exc.value.code == 2
    assert "--samples must be >= 1" in capsys.readouterr().err


def test_demo_and_run_end_to_end_metrics_match_the_store(tmp_path: Path) -> None:
    """Small demo (identify, fit, validate, closed loop, report), then `run` with its model."""
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--samples", "1200", "--duration", "120", "--no-progress"]) == 0
    for name in ("metrics.json", "validation.json", "report.md", "model.json", "zone_errors.png",
                 "heater_inputs.png", "sheet_maps_sheet.png", "runs.sqlite"):
        assert (out / name).is_file(), name
    assert "Model validation" in (out / "report.md").read_text()
    v = json.loads((out / "validation.json").read_text())
    assert v["n_zones"] == 15
    assert main(["validate", "--model", str(out / "model.json"), "--dataset", str(out / "dataset.npz"),
                 "--out", str(tmp_path / "val")]) == 0
    assert json.loads((tmp_path / "val" / "validation.json").read_text()) == v  # same model, same data
    run_out = tmp_path / "run"
    db = tmp_path / "runs.sqlite"
    assert main(["run", "paper-sim", "--model", str(out / "model.json"), "--duration", "60", "--store", str(db),
                 "--out", str(run_out), "--no-progress", "--set", "np=10"]) == 0
    for metrics_file, store_path in ((out / "metrics.json", out / "runs.sqlite"), (run_out / "metrics.json", db)):
        m = read_metrics(metrics_file)
        with RunStore(store_path) as store:
            run = store.load_run(m["run_id"])
            info = store.run_info(m["run_id"])
        assert info["status"] == "completed" and info["model_sha256"] and info["plant_kind"] == "SimulatedPlant"
        recomputed = compute_metrics(run.time_s, run.temperatures_c, run.reference_c, run.step_time_s, run.fallback)
        assert {k: m[k] for k in recomputed} == recomputed
        assert m["fallback_steps"] == 0
        assert np.all((run.powers_w >= 0) & (run.powers_w <= 500))
    assert info["controller"]["np"] == 10 and run.n_samples == 11
    assert [t for t, kind, _ in run.snapshots if kind == "sheet_c"] == []  # 60 s run: no paper snapshot time inside
    with RunStore(out / "runs.sqlite") as store:
        snaps = store.load_run(read_metrics(out / "metrics.json")["run_id"]).snapshots
    assert sorted({t for t, _, _ in snaps}) == [100.0] and {k for _, k, _ in snaps} == {"camera_c", "sheet_c"}


def test_simulate_writes_a_csv(tmp_path: Path) -> None:
    out = tmp_path / "sim.csv"
    assert main(["simulate", "--power", "300", "--duration", "120", "--out", str(out)]) == 0
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    assert data.shape == (20, 16) and np.all(np.diff(data[:, 1]) >= -0.2)  # heating up from ambient
    assert main(["simulate", "--power", "1,2", "--out", str(out)]) == 2
    assert main(["simulate", "--power", "600", "--out", str(out)]) == 2


def test_random_level_excitation_is_seeded_bounded_and_held() -> None:
    from thermorust.cli import random_level_excitation

    a = random_level_excitation(4, 3000, seed=7)
    b = random_level_excitation(4, 3000, seed=7)
    c = random_level_excitation(4, 3000, seed=8)
    assert np.array_equal(a.powers_w, b.powers_w) and not np.array_equal(a.powers_w, c.powers_w)
    u = a.powers_w
    assert u.shape == (3000, 4) and u.min() >= 0.0 and u.max() <= 500.0
    for h in range(4):
        change = np.flatnonzero(np.diff(u[:, h]) != 0) + 1
        holds = np.diff(np.concatenate([[0], change]))
        assert holds.min() >= 5  # held at least min_hold_s = 30 s = 5 samples
        assert np.mean(np.isin(u[:, h], (0.0, 500.0))) > 0.1  # the extremes are visited
        assert 100 < u[:, h].mean() < 400
    assert json.loads(a.to_json())["kind"] == "random_levels"
    s = random_level_excitation(3, 100, seed=1, startup_s=(60.0, 120.0))
    assert np.all(s.powers_w[:10] == 500.0)
    with pytest.raises(ValueError, match="min_hold_s"):
        random_level_excitation(3, 100, seed=1, min_hold_s=3.0)
