"""Sweeps: study files, case expansion, a tiny grid on the local pool, resume after SIGKILL,
and the same grid on a Dask LocalCluster (127.0.0.1) giving the same table cell for cell."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from thermorust.analysis.metrics import compute_metrics
from thermorust.config.plant import PlantConfig
from thermorust.config.scenario import load_scenario, plant_config
from thermorust.experiments.pipeline import identify
from thermorust.experiments.sweep import ROW_METRICS, Study, case_scenario, read_ledger, run_sweep
from thermorust.store.run_store import RunStore

ROOT = Path(__file__).resolve().parents[1]
TINY = """
schema_version = 1
name = "tiny"
scenario = "paper-sim"
duration_s = 1020.0
[derived]
"environment.h_bot_w_m2k" = { from = "environment.h_top_w_m2k", factor = 0.2 }
[[grid]]
name = "h-d"
fixed = { "sheet.absorptivity" = 0.8 }
parameters = { "environment.h_top_w_m2k" = [5.0, 10.0], "heaters.gap_m" = [0.15, 0.17] }
"""
COMPARED = ("case", "params", "reachable", "unreachable_way", "status", "heaters_flagged", *ROW_METRICS)


def _table(rows: list[dict]) -> list[dict]:
    return [{k: r.get(k) for k in COMPARED} for r in rows]


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("sweep")
    (d / "tiny.toml").write_text(TINY, encoding="utf-8")
    identify(PlantConfig.default(), 3000, 0, d / "model", linear=True)
    return d


@pytest.fixture(scope="module")
def local(work: Path):
    return run_sweep(Study.from_toml(work / "tiny.toml"), work / "model" / "model.json", work / "local", workers=2)


def test_study_file_errors_name_the_input() -> None:
    base = {"schema_version": 1, "name": "s", "scenario": "paper-sim"}
    with pytest.raises(ValueError, match="'heaters.gapp'"):
        Study.from_dict({**base, "grid": [{"name": "g", "parameters": {"heaters.gapp": [0.1]}}]})
    with pytest.raises(ValueError, match="distinct"):
        Study.from_dict({**base, "grid": [{"name": "g", "parameters": {"heaters.gap_m": [0.1, 0.1]}}]})
    with pytest.raises(ValueError, match="low < high"):
        mc = {
            "name": "m",
            "count": 3,
            "parameters": {"heaters.gap_m": {"distribution": "uniform", "low": 1, "high": 0}},
        }
        Study.from_dict({**base, "monte_carlo": [mc]})
    with pytest.raises(ValueError, match="no \\[\\[grid\\]\\]"):
        Study.from_dict(base)


def test_shipped_study_is_the_papers_two_grids() -> None:
    s = Study.from_toml("paper-robustness")
    cases = s.cases()
    assert len(cases) >= 24
    hd = [c for c in cases if c.group == "h-d"]
    ha = [c for c in cases if c.group == "h-alpha"]
    assert {c.params["sheet.absorptivity"] for c in hd} == {0.8}
    assert {c.params["heaters.gap_m"] for c in ha} == {0.15}
    for c in cases:  # h_bot = h_top / 5 (the nominal plant's 5 and 1 W/m2K)
        assert c.params["environment.h_bot_w_m2k"] == pytest.approx(c.params["environment.h_top_w_m2k"] / 5)
    p = [
        (c.params["environment.h_top_w_m2k"], c.params["heaters.gap_m"], c.params["sheet.absorptivity"]) for c in cases
    ]
    assert p.count((5.0, 0.15, 0.8)) == 2  # each grid passes through the nominal plant


def test_case_scenario_sets_the_plant_keys() -> None:
    base = load_scenario("paper-sim")
    cfg = plant_config(case_scenario(base, {"heaters.gap_m": 0.13, "environment.ambient_c": 25.0}, 600.0))
    assert cfg.heaters.gap_m == 0.13 and cfg.environment.ambient_c == 25.0
    assert cfg.sheet == PlantConfig.default().sheet


def test_monte_carlo_draws_follow_the_seed() -> None:
    def study(seed: int) -> Study:
        mc = {
            "name": "mc",
            "seed": seed,
            "count": 200,
            "parameters": {"heaters.gap_m": {"distribution": "uniform", "low": 0.14, "high": 0.16}},
        }
        return Study.from_dict({"schema_version": 1, "name": "s", "scenario": "paper-sim", "monte_carlo": [mc]})

    a = [c.params["heaters.gap_m"] for c in study(3).cases()]
    assert a == [c.params["heaters.gap_m"] for c in study(3).cases()]
    assert a != [c.params["heaters.gap_m"] for c in study(4).cases()]
    assert 0.14 <= min(a) and max(a) < 0.16 and abs(np.mean(a) - 0.15) < 0.002  # 4 sigma of U(0.14, 0.16)/sqrt(200)


def test_local_pool_sweep_table_reachability_and_figures(local) -> None:
    rows = local.rows
    assert [r["case"] for r in rows] == [f"h-d-{i:04d}" for i in range(4)] and local.ran == 4
    by = {(r["params"]["environment.h_top_w_m2k"], r["params"]["heaters.gap_m"]): r for r in rows}
    # the nominal plant holds the paper map; a 0.17 m gap does not (analysis/reachability.py)
    assert by[(5.0, 0.15)]["reachable"] is True and by[(5.0, 0.17)]["reachable"] is False
    assert by[(5.0, 0.17)]["unreachable_way"]
    for r in rows:
        assert r["status"] == "completed"
        with RunStore(r["run_store"]) as st:  # the row's metrics are those of its stored run
            run = st.load_run(r["run_id"])
        m = compute_metrics(run.time_s, run.temperatures_c, run.reference_c)
        assert r["max_overshoot"] == pytest.approx(m["max_overshoot"])
        assert r["avg_error_after_1000s"] == pytest.approx(m["avg_error_after_1000s"])
        assert run.info["plant_config"]["heaters"]["gap_m"] == r["params"]["heaters.gap_m"]
    out = local.out_dir
    assert (out / "heatmap-h-d.png").stat().st_size > 10_000 and (out / "cases.csv").is_file()
    summary = (out / "summary.md").read_text(encoding="utf-8")
    assert "2 reachable, 2 unreachable" in summary and "< 7" in summary


def test_resume_refuses_another_study(work: Path, local) -> None:
    other = Study.from_dict(
        {
            "schema_version": 1,
            "name": "x",
            "scenario": "paper-sim",
            "grid": [{"name": "g", "parameters": {"heaters.gap_m": [0.15]}}],
        }
    )
    with pytest.raises(ValueError, match="another study"):
        run_sweep(other, work / "model" / "model.json", local.out_dir, workers=1)


def test_sigkill_then_restart_runs_only_the_missing_cases(work: Path, local) -> None:
    out = work / "killed"
    cmd = [sys.executable, "-c", "import sys; from thermorust.cli import main; sys.exit(main())", "sweep"]
    cmd += [str(work / "tiny.toml"), "--model", str(work / "model" / "model.json"), "--out", str(out)]
    env = {**os.environ, "PYTHONPATH": str(ROOT / "python")}
    proc = subprocess.Popen([*cmd, "--workers", "1", "--no-progress"], env=env, start_new_session=True)
    try:
        deadline = time.monotonic() + 240
        while len(read_ledger(out)) < 1 and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        first = len(read_ledger(out))
        assert 1 <= first < 4, f"kill came too late or too early: {first} cases done"
        os.killpg(proc.pid, signal.SIGKILL)  # the CLI and its pool worker, mid-case
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    first_rows = read_ledger(out)
    done = subprocess.run([*cmd, "--no-progress"], env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    rows = read_ledger(out)
    sessions = {r["session"] for r in first_rows}
    rerun = [r for r in rows if r["session"] not in sessions]
    assert len(rerun) == 4 - len(first_rows), "the restart ran cases that were already committed"
    assert sorted(r["case"] for r in rows) == [f"h-d-{i:04d}" for i in range(4)]
    assert f"({4 - len(first_rows)} run now)" in done.stdout
    final = sorted(rows, key=lambda r: r["case"])
    assert _table(final) == _table(local.rows)


def test_dask_local_cluster_gives_the_local_pool_table(work: Path, local) -> None:
    distributed = pytest.importorskip("distributed", reason="the 'sweep' extra (distributed) is not installed")
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        res = run_sweep(
            Study.from_toml(work / "tiny.toml"),
            work / "model" / "model.json",
            work / "dask",
            scheduler=cluster.scheduler_address,
        )
    assert res.ran == 4
    assert _table(res.rows) == _table(local.rows)
    assert json.loads((work / "dask" / "study.json").read_text())["study"]["name"] == "tiny"


def test_cli_bad_study_and_settings_exit_2(work: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from thermorust.cli import main

    bad = tmp_path / "bad.toml"
    bad.write_text(TINY.replace("heaters.gap_m", "heaters.gap"), encoding="utf-8")
    model = str(work / "model" / "model.json")
    assert main(["sweep", str(bad), "--model", model, "--out", str(tmp_path / "o")]) == 2
    assert "'heaters.gap'" in capsys.readouterr().err
    tiny = str(work / "tiny.toml")
    assert main(["sweep", tiny, "--model", model, "--out", str(tmp_path / "o"), "--set", "nope=1"]) == 2
    assert "nope" in capsys.readouterr().err
