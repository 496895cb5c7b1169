"""RigPlant on the virtual rig: closed loop against SimulatedPlant, interlocks, resumable identification."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("serial")

from thermorust.config.plant import PlantConfig  # noqa: E402
from thermorust.experiments import pipeline  # noqa: E402
from thermorust.identification.narx import NarxModel  # noqa: E402
from thermorust.identification.narx.model import build_regressors  # noqa: E402
from thermorust.rig import interlocks as IL  # noqa: E402
from thermorust.rig import protocol as P  # noqa: E402
from thermorust.rig.config import RigConfig  # noqa: E402
from thermorust.rig.experiment import ExperimentLog, plan_excitation  # noqa: E402
from thermorust.rig.virtual_rig import open_virtual_rig  # noqa: E402
from thermorust.store.run_store import RunStore  # noqa: E402

# Time-scaled tests on a shared machine: the virtual rig's lab clock runs fast only while the host
# sleeps, so the host's compute is not multiplied by the time scale; overruns are only counted.
# The interlock tests time the trip in lab seconds and in samples.
SCALE = 60.0  # the closed-loop comparison (the 60x)
INTERLOCK_SCALE = 60.0
LENIENT = {"camera_silent_periods": 3.0, "overrun_limit_fraction": "false"}
CAMERA = {"frame_period_s": 1.5, "max_frame_age_s": 6.0}


def _rig_toml(path: Path, scale: float = SCALE, **interlocks: float | str) -> Path:
    lines = [f"[virtual]\ntime_scale = {scale}\n", "[camera]"]
    lines += [f"{k} = {v}" for k, v in CAMERA.items()]
    lines.append("\n[interlocks]")
    il = {**LENIENT, **interlocks}
    lines += [f"{k} = {v}" for k, v in il.items() if v is not None]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("model")
    return pipeline.identify(PlantConfig.default(), 1500, 0, out, linear=True).model_path


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[2] / "python")}
    return subprocess.run(
        [sys.executable, "-c", "import sys; from thermorust.cli import main; sys.exit(main())", *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )


def test_paper_lab_refs_on_the_virtual_rig_matches_the_simulator(model: Path, tmp_path: Path) -> None:
    rig = _rig_toml(tmp_path / "rig.toml", camera_silent_periods=6.0)  # no interlock under test here
    sim = _cli(
        "run",
        "paper-lab-refs",
        "--model",
        str(model),
        "--store",
        str(tmp_path / "s.sqlite"),
        "--out",
        str(tmp_path / "sim"),
        "--no-progress",
    )
    assert sim.returncode == 0, sim.stderr
    vr = _cli(
        "run",
        "paper-lab-refs",
        "--model",
        str(model),
        "--rig",
        str(rig),
        "--store",
        str(tmp_path / "r.sqlite"),
        "--out",
        str(tmp_path / "rig"),
        "--no-progress",
    )
    assert vr.returncode == 0, vr.stderr
    a = json.loads((tmp_path / "sim" / "metrics.json").read_text())
    b = json.loads((tmp_path / "rig" / "metrics.json").read_text())
    assert set(a) == set(b) and b["status"] == "completed" and b["n_samples"] == a["n_samples"] == 251
    assert (tmp_path / "rig" / "report.md").is_file()
    for key in ("avg_error_after_1000s", "max_error_after_1000s"):
        assert abs(a[key] - b[key]) <= 0.3, (key, a[key], b[key])
    # the virtual rig's lab clock runs at 1x while the host computes, so machine load does not
    # become plant time (before it did, at 60x: 1.71 C apart at load 5); the overshoot holds too
    assert abs(a["max_overshoot"] - b["max_overshoot"]) <= 0.3, (a["max_overshoot"], b["max_overshoot"])


def _tripping_run(tmp_path: Path, model: Path, inject, status: str, **interlocks: float) -> tuple[int, list[int]]:
    # the default silence limit, two frame periods (3 s < one 6 s period)
    cfg = RigConfig.from_toml(
        _rig_toml(tmp_path / "rig.toml", INTERLOCK_SCALE, **{"camera_silent_periods": 2.0, **interlocks})
    )
    scenario = pipeline.load_scenario_for_run("paper-lab-refs", 600.0)
    plant = open_virtual_rig(cfg, plant_config=PlantConfig.default())
    vr = plant.virtual
    nm = NarxModel.load(model)
    triggered: dict[str, float] = {}
    real_advance = plant.advance

    def advance(seconds: float) -> None:  # inject the fault once, 60 s into the run
        if "t" not in triggered and plant.time_s >= 60.0:
            triggered["t"] = plant.clock.now()  # lab time now (the schedule may be catching up)
            triggered["sample"] = plant.time_s / scenario.sample_time_s
            inject(vr, plant)
        real_advance(seconds)

    plant.advance = advance  # type: ignore[method-assign]
    with RunStore(tmp_path / "runs.sqlite") as store:
        result = pipeline.run_scenario(scenario, nm, model, store, plant=plant)
        run = store.load_run(result.run_id)
    assert result.status == status, result.status
    # within one control period of the fault, on the lab clock
    assert plant.tripped_at_s - triggered["t"] <= scenario.sample_time_s, (plant.tripped_at_s, triggered)
    # and in samples: the sample logged just before the fault is the last one
    assert run.n_samples == round(triggered["sample"]) + 1, (run.n_samples, triggered)
    if any(vr.device_levels()):  # a lost link (no STOP got through): wait out the device's silence timeout
        plant.clock.sleep_until(plant.tripped_at_s + P.MAX_SILENCE_MS / 1e3 + 1.0, record=False)
    return result.run_id, vr.device_levels()


def test_hot_region_trips_over_temperature(model: Path, tmp_path: Path) -> None:
    _, levels = _tripping_run(
        tmp_path,
        model,
        lambda vr, p: vr.camera.hot_spot((100, 104), (150, 154), 300.0),
        IL.OVER_TEMPERATURE,
        max_pixel_c=200.0,
    )
    assert levels == [0] * 15


def test_camera_that_stops_trips_camera_silent(model: Path, tmp_path: Path) -> None:
    _, levels = _tripping_run(tmp_path, model, lambda vr, p: vr.camera.stop(), IL.CAMERA_SILENT)
    assert levels == [0] * 15


def test_frozen_frame_trips_camera_frozen(model: Path, tmp_path: Path) -> None:
    _, levels = _tripping_run(tmp_path, model, lambda vr, p: vr.camera.freeze(), IL.CAMERA_FROZEN)
    assert levels == [0] * 15


def test_pty_closed_trips_link_lost_and_the_device_times_out(model: Path, tmp_path: Path) -> None:
    _, levels = _tripping_run(tmp_path, model, lambda vr, p: vr.device.unplug(), IL.LINK_LOST)
    assert levels == [0] * 15  # no STOP could reach it: its silence timeout (60 s device time) did


def test_watchdog_reset_trips_watchdog(model: Path, tmp_path: Path) -> None:
    run_id, levels = _tripping_run(tmp_path, model, lambda vr, p: vr.device.hang(), IL.WATCHDOG)
    assert levels == [0] * 15


def test_identify_on_the_virtual_rig_survives_sigkill_and_resumes(tmp_path: Path) -> None:
    rig = _rig_toml(tmp_path / "rig.toml", scale=400.0, camera_silent_periods=6.0)
    out = tmp_path / "ident"
    n = 300
    args = ["identify", "--rig", str(rig), "--samples", str(n), "--linear", "--out", str(out), "--no-progress"]
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[2] / "python")}
    proc = subprocess.Popen(
        [sys.executable, "-c", "import sys; from thermorust.cli import main; sys.exit(main())", *args],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    db = out / "experiment.sqlite"
    deadline = time.monotonic() + 60
    stored = 0
    while time.monotonic() < deadline and proc.poll() is None:
        if db.exists():
            try:
                with sqlite3.connect(db) as con:
                    stored = con.execute("SELECT COUNT(*) FROM samples").fetchone()[0]
            except sqlite3.OperationalError:
                stored = 0
            if stored >= 100:
                break
        time.sleep(0.02)
    assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    with sqlite3.connect(db) as con:
        kept = [r[0] for r in con.execute("SELECT k FROM samples ORDER BY k")]
    assert kept == list(range(len(kept))) and len(kept) >= 100 and len(kept) < n
    assert not (out / "model.json").exists()

    again = _cli(*args)
    assert again.returncode == 0, again.stderr
    log = ExperimentLog(db)
    try:
        segments = log.segments()
        sessions = log.sessions()
        rows = log.db.execute("SELECT k, inputs_w, factor FROM samples ORDER BY k").fetchall()
    finally:
        log.close()
    assert [s["first_k"] for s in sessions] == [0, len(kept)]
    assert [len(s[1]) for s in segments] == [len(kept), n - len(kept)]
    assert [r[0] for r in rows] == list(range(n))
    plan = plan_excitation(pipeline.DEFAULT_EXCITATION, 15, n, 0, 500.0)  # the CLI default input
    for k, inputs, factor in rows:  # the planned excitation, continued from the first missing sample
        assert np.allclose(json.loads(inputs), plan.powers_w[k] * factor), k
    model = NarxModel.load(out / "model.json")
    assert model.fit_info["n_experiments"] == 2
    na, nb = model.output_lags, model.input_lags
    expect = 0
    for _, _, y, u in segments:  # regressors built per segment: none spans the gap
        m = int(np.floor(0.75 * len(y)))
        expect += build_regressors(y[:m], u[:m], na, nb)[0].shape[0]
    assert model.fit_info["n_train_samples"] == expect
