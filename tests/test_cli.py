"""The thermorust CLI: argument errors, report/export of a stored run, and the demo end to end."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from thermorust.analysis.metrics import METRIC_KEYS, read_metrics
from thermorust.cli.app import main
from thermorust.store.run_store import RunStore, Sample


def _store_with_run(path: Path, n: int = 200, nz: int = 3, nh: int = 3) -> int:
    """A run whose samples follow a first-order approach to the references (known metrics)."""
    r = np.array([150.0, 120.0, 100.0])[:nz]
    with RunStore(path) as store:
        rid = store.create_run(
            scenario={"name": "synthetic", "description": "first-order approach"},
            plant_config={},
            controller={"np": 30},
            n_zones=nz,
            n_heaters=nh,
            sample_time_s=6.0,
        )
        for k in range(n):
            t = 6.0 * k
            y = r - (r - 21.0) * np.exp(-t / 150.0)
            store.append_sample(
                rid,
                Sample(
                    k=k,
                    time_s=t,
                    temperatures_c=y,
                    reference_c=r,
                    powers_w=np.full(nh, 250.0),
                    step_time_s=1e-3,
                    status="solved",
                ),
            )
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
    expect = _metrics_from_rows(db, rid)
    assert set(expect) == set(METRIC_KEYS)
    for key, value in expect.items():
        assert (m[key] is None) if value is None else m[key] == pytest.approx(value, rel=1e-9, abs=1e-12), key
    # the run is 1194 s long and settles: every metric is defined, and all steps took 1 ms
    assert None not in expect.values() and expect["step_ms_p99"] == pytest.approx(1.0)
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
        (["run", "paper-sim", "--model", "{tmp}/m.json", "--duration", "61"], "--duration 61: "),
    ],
)
def test_user_errors_exit_2_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], match: str
) -> None:
    db = tmp_path / "runs.sqlite"
    _store_with_run(db, n=5)
    argv = [a.format(db=db, tmp=tmp_path) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("thermorust: error:") and match in err


def test_an_internal_value_error_is_a_bug_not_a_user_error(monkeypatch: pytest.MonkeyPatch) -> None:
    import thermorust.cli.app as cli

    def broken(args: object) -> int:
        raise ValueError("operands could not be broadcast together")

    monkeypatch.setattr(cli, "cmd_simulate", broken)
    with pytest.raises(ValueError, match="broadcast"):  # a traceback, not "exit 2: user error"
        main(["simulate", "--out", "x.csv"])


def test_argparse_rejects_bad_numbers(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["demo", "--out", "x", "--samples", "-5"])
    assert exc.value.code == 2
    assert "--samples must be >= 1" in capsys.readouterr().err


def _metrics_from_rows(db: Path, run_id: int) -> dict[str, object]:
    """The paper's metrics straight from the store's sample rows (sqlite3 + plain Python), not via
    thermorust.analysis.metrics: a bug there or in RunStore.load_run cannot cancel out."""
    import sqlite3
    import statistics

    con = sqlite3.connect(db)
    rows = con.execute(
        "SELECT time_s, temperatures_c, reference_c, step_time_s, fallback FROM samples WHERE run_id = ? ORDER BY k",
        (run_id,),
    ).fetchall()
    con.close()
    errs = [[r - y for y, r in zip(json.loads(ty), json.loads(tr), strict=True)] for _, ty, tr, _, _ in rows]
    late = [abs(e) for (t, *_), es in zip(rows, errs, strict=True) if t >= 1000.0 - 1e-6 for e in es]
    settle = None
    for i in range(len(rows) - 1, -1, -1):  # walk back from the end while every zone is inside +-10 C
        if max(abs(e) for e in errs[i]) > 10.0:
            break
        settle = rows[i][0]
    ms = sorted(r[3] * 1e3 for r in rows if r[3] is not None)
    p99 = None
    if ms:
        pos = 0.99 * (len(ms) - 1)  # linear interpolation between order statistics (Hyndman & Fan 7)
        p99 = ms[int(pos)] + (ms[min(int(pos) + 1, len(ms) - 1)] - ms[int(pos)]) * (pos - int(pos))
    return {
        "avg_error_after_1000s": statistics.fmean(late) if late else None,
        "max_error_after_1000s": max(late) if late else None,
        "max_overshoot": max(0.0, max(-e for es in errs for e in es)),
        "settling_time_s": settle,
        "step_ms_mean": statistics.fmean(ms) if ms else None,
        "step_ms_p50": statistics.median(ms) if ms else None,
        "step_ms_p99": p99,
        "fallback_steps": sum(r[4] for r in rows),
    }


def test_demo_and_run_end_to_end_metrics_match_the_store(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Small demo (identify, fit, validate, closed loop, report), then `run` with its model."""
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--samples", "1200", "--duration", "120", "--no-progress"]) == 0
    for name in (
        "metrics.json",
        "validation.json",
        "report.md",
        "model.json",
        "zone_errors.png",
        "heater_inputs.png",
        "sheet_maps_sheet.png",
        "runs.sqlite",
    ):
        assert (out / name).is_file(), name
    assert "Model validation" in (out / "report.md").read_text()
    v = json.loads((out / "validation.json").read_text())
    assert v["n_zones"] == 15
    assert (
        main(
            [
                "validate",
                "--model",
                str(out / "model.json"),
                "--dataset",
                str(out / "dataset.npz"),
                "--out",
                str(tmp_path / "val"),
            ]
        )
        == 0
    )
    again = json.loads((tmp_path / "val" / "validation.json").read_text())
    # same model, same data; the demo's table also lists its second validation experiment
    assert {k: x for k, x in again.items() if k != "experiments"} == {k: x for k, x in v.items() if k != "experiments"}
    assert again["experiments"]["experiments"][0] == v["experiments"]["experiments"][0]
    assert len(v["experiments"]["experiments"]) == 2 and not v["experiments"]["experiments"][1]["training_data"]
    run_out = tmp_path / "run"
    db = tmp_path / "runs.sqlite"
    assert (
        main(
            [
                "run",
                "paper-sim",
                "--model",
                str(out / "model.json"),
                "--duration",
                "60",
                "--store",
                str(db),
                "--out",
                str(run_out),
                "--no-progress",
                "--set",
                "np=10",
            ]
        )
        == 0
    )
    for metrics_file, store_path in ((out / "metrics.json", out / "runs.sqlite"), (run_out / "metrics.json", db)):
        m = read_metrics(metrics_file)
        with RunStore(store_path) as store:
            run = store.load_run(m["run_id"])
            info = store.run_info(m["run_id"])
        assert info["status"] == "completed" and info["model_sha256"] and info["plant_kind"] == "SimulatedPlant"
        independent = _metrics_from_rows(store_path, m["run_id"])
        for stored in (m, info["metrics"]):  # metrics.json and the run store's own copy
            for key, value in independent.items():
                got = stored[key]
                assert (got is None) if value is None else got == pytest.approx(value, rel=1e-9, abs=1e-12), key
        assert m["fallback_steps"] == 0
        assert np.all((run.powers_w >= 0) & (run.powers_w <= 500))
    assert info["controller"]["np"] == 10 and run.n_samples == 11
    assert [t for t, kind, _ in run.snapshots if kind == "sheet_c"] == []  # 60 s run: no paper snapshot time inside
    m = read_metrics(out / "metrics.json")
    with RunStore(out / "runs.sqlite") as store:
        demo_run = store.load_run(m["run_id"])
    assert sorted({t for t, _, _ in demo_run.snapshots}) == [100.0]
    assert {k for _, k, _ in demo_run.snapshots} == {"camera_c", "sheet_c"}
    # A heater limit above the plant's is refused before any run is logged.
    capsys.readouterr()
    db2 = tmp_path / "refused.sqlite"
    for setting, match in (
        ("p_max_w=600", "p_max_w = 600 W exceeds the plant's heater limit 500 W"),
        ("u_max=600", "unknown controller setting(s) ['u_max']"),
    ):
        assert (
            main(
                [
                    "run",
                    "paper-sim",
                    "--model",
                    str(out / "model.json"),
                    "--duration",
                    "60",
                    "--store",
                    str(db2),
                    "--no-progress",
                    "--set",
                    setting,
                ]
            )
            == 2
        )
        assert match in capsys.readouterr().err
        with RunStore(db2) as store:
            assert store.run_ids() == []


def test_closed_loop_on_the_simulator_heats_to_the_map_and_settles(tmp_path: Path) -> None:
    """paper-sim for 600 s on the real simulator with a model from a 3000-sample (5 h) experiment:
    the loop must reach the map and settle, not just produce files. This seed measured 0.44 C
    overshoot, settling at 390 s and 0.72 C max error at 600 s; the bounds leave margin and are far
    from what a broken loop (wrong timing, wrong sign, saturated or idle heaters) gives."""
    from thermorust.config.plant import PlantConfig
    from thermorust.config.scenario import load_scenario
    from thermorust.experiments.pipeline import identify, run_scenario

    config = PlantConfig.default()
    # random levels, as measured above; the default coverage input at 3000 samples (half of it a
    # squeezed staircase) left one zone 2.15 C off at 600 s (benchmarks/RESULTS.md, issue 18)
    ident = identify(config, 3000, 0, tmp_path, excitation="random-levels")
    model, model_path = ident.model, ident.model_path
    scenario = load_scenario("paper-sim").with_overrides(duration_s=600.0)
    db = tmp_path / "runs.sqlite"
    with RunStore(db) as store:
        result = run_scenario(scenario, model, model_path, store, config=config, progress=False)
        run = store.load_run(result.run_id)
    m = _metrics_from_rows(db, result.run_id)
    assert result.status == "completed" and m["fallback_steps"] == 0
    err = np.abs(run.reference_c - run.temperatures_c)
    assert m["max_overshoot"] < 2.0
    assert m["settling_time_s"] is not None and m["settling_time_s"] <= 480.0
    assert err[-1].max() < 2.0 and err[-1].mean() < 0.6
    assert np.all(np.diff(err.mean(axis=1)[::10]) < 0.5)  # the mean error falls minute by minute
    assert run.powers_w[:10].mean() > 300.0  # cold start: heaters near full power


def test_simulate_writes_a_csv(tmp_path: Path) -> None:
    out = tmp_path / "sim.csv"
    assert main(["simulate", "--power", "300", "--duration", "120", "--out", str(out)]) == 0
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    assert data.shape == (20, 16) and data[0, 0] == 0.0 and data[-1, 0] == 114.0
    y = data[:, 1:]
    assert np.all(np.diff(y, axis=0) > 0.0)  # every zone heats up at every sample (noise ~0.01 C)
    assert np.all((y[-1] - y[0] > 5.0) & (y[-1] - y[0] < 20.0))  # 300 W for 2 min: a few C, not 100
    grid = y[-1].reshape(5, 3)  # zone = 3 * row + col: the bank is mirror-symmetric in x and in y
    assert np.allclose(grid[:, 0], grid[:, 2], atol=0.15) and np.allclose(grid, grid[::-1], atol=0.15)
    assert main(["simulate", "--power", "1,2", "--out", str(out)]) == 2
    assert main(["simulate", "--power", "600", "--out", str(out)]) == 2


def test_random_level_excitation_is_seeded_bounded_and_held() -> None:
    from thermorust.identification.excitation import random_levels

    a = random_levels(4, 3000, seed=7)
    b = random_levels(4, 3000, seed=7)
    c = random_levels(4, 3000, seed=8)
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
    assert random_levels(2, 500, seed=1, p_max_w=300.0).powers_w.max() == 300.0
    with pytest.raises(ValueError, match="min_hold_s"):
        random_levels(3, 100, seed=1, min_hold_s=3.0)


def test_staircase_follows_the_plant_heater_limit() -> None:
    from thermorust.identification.excitation import staircase_for_length

    s = staircase_for_length(3, 1000, seed=2, p_max_w=300.0)
    assert s.powers_w.min() == 0.0 and s.powers_w.max() == 300.0
    assert json.loads(s.to_json())["kind"] == "prbs_staircase"
    assert np.array_equal(
        staircase_for_length(3, 1000, seed=2).powers_w, staircase_for_length(3, 1000, seed=2, p_max_w=500.0).powers_w
    )
    assert staircase_for_length(3, 1000, seed=2).powers_w.max() == 500.0


def test_report_command_warns_about_a_run_that_never_finished(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    db = tmp_path / "runs.sqlite"
    with RunStore(db) as store:
        rid = store.create_run(
            scenario={"name": "x"}, plant_config={}, controller={}, n_zones=1, n_heaters=1, sample_time_s=6.0
        )
        store.append_sample(
            rid,
            Sample(
                k=0, time_s=0.0, temperatures_c=np.array([30.0]), reference_c=np.array([100.0]), powers_w=np.zeros(1)
            ),
        )
    assert main(["report", "latest", "--store", str(db), "--out", str(tmp_path / "r")]) == 0
    assert "run 1 is incomplete (status 'running'" in capsys.readouterr().err


def test_report_flags_incomplete_runs_and_shows_targets_only_for_paper_sim(tmp_path: Path) -> None:
    from thermorust.analysis.report import run_p_max_w, write_report

    db = tmp_path / "runs.sqlite"
    with RunStore(db) as store:
        rid = store.create_run(
            scenario={"name": "paper-sim"},
            plant_config={"heaters": {"p_max_w": 300.0}},
            controller={"p_max_w": 300.0},
            n_zones=2,
            n_heaters=2,
            sample_time_s=6.0,
        )
        for k in range(4):
            store.append_sample(
                rid,
                Sample(
                    k=k,
                    time_s=6.0 * k,
                    temperatures_c=np.array([30.0, 31.0]),
                    reference_c=np.array([100.0, 100.0]),
                    powers_w=np.full(2, 300.0),
                    step_time_s=1e-3,
                    status="solved",
                ),
            )
        # never finished: what a SIGKILLed process leaves behind
        text = write_report(store, rid, tmp_path / "a").read_text()
        info = store.run_info(rid)
        other = store.create_run(
            scenario={"name": "my-map"}, plant_config={}, controller={}, n_zones=2, n_heaters=2, sample_time_s=6.0
        )
        store.append_sample(
            other,
            Sample(
                k=0,
                time_s=0.0,
                temperatures_c=np.array([30.0, 31.0]),
                reference_c=np.array([100.0, 100.0]),
                powers_w=np.zeros(2),
            ),
        )
        store.finish_run(other, "completed")
        text_other = write_report(store, other, tmp_path / "b").read_text()
    assert "incomplete: the run never finished" in text and "sample 3 (t = 18 s)" in text
    assert "target (paper-sim)" in text
    assert "incomplete" not in text_other and "target (paper-sim)" not in text_other
    assert run_p_max_w(info) == 300.0 and run_p_max_w({"controller": {"p_max_w": 250}}) == 250.0
