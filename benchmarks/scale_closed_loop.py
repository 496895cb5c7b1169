"""One closed loop of a saved NARX model on its bank's uniform map (issue 15's 240-heater loop).

Loads MODEL (a ``model.json`` fitted on one of ``benchmarks/scale.py``'s banks, which gives the
plant), runs the NARX-MPC from ``narx_mpc_for`` (the shipped settings, the large-bank preset from
150 zones, then the OVERRIDES JSON of ControllerSettings fields) for 1500 s on the uniform
``REF_C`` map, and prints one JSON line: CPU time of the whole loop (controller + plant
simulation; on a shared machine the wall times are an upper bound), the CPU time of each
controller step (``step_cpu_ms_p50`` / ``_p99``, and ``step_cpu_ms_p50_regulating`` over the
samples from 600 s, when the map is held), the wall step times, the tracking metrics and the
1-minute load average. Heater flags are logged on stderr.

    PYTHONPATH=python:benchmarks nice python benchmarks/scale_closed_loop.py MODEL '{"np": 20}'
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from scale import REF_C, bank_config
from thermorust.config.scenario import Scenario
from thermorust.experiments.closed_loop import run_closed_loop
from thermorust.experiments.pipeline import narx_mpc_for
from thermorust.identification.narx import NarxModel
from thermorust.plant.simulated import SimulatedPlant
from thermorust.store.run_store import RunStore

METRICS = ("step_ms_p50", "step_ms_p99", "avg_error_after_1000s", "max_error_after_1000s", "max_overshoot")


def main(argv: list[str]) -> None:
    if len(argv) not in (1, 2):
        raise SystemExit("usage: scale_closed_loop.py MODEL [OVERRIDES_JSON]")
    path = Path(argv[0])
    over = json.loads(argv[1]) if len(argv) > 1 else {}
    model = NarxModel.load(path)
    n = model.n_zones
    sc = Scenario(name=f"scale{n}", reference_c=tuple([REF_C] * n), duration_s=1500.0, seed=1)
    with tempfile.TemporaryDirectory() as tmp:
        store = RunStore(Path(tmp) / "runs.sqlite")
        with SimulatedPlant(bank_config(n), seed=1) as plant:
            ctl = narx_mpc_for(sc, plant, model, path, over)
            step_cpu: list[float] = []
            ctl_step = ctl.step

            def timed_step(y: object, r: object) -> object:
                c = time.process_time()
                res = ctl_step(y, r)  # type: ignore[arg-type]
                step_cpu.append(1e3 * (time.process_time() - c))
                return res

            ctl.step = timed_step  # type: ignore[method-assign,assignment]  # CPU time of each step
            load0 = os.getloadavg()[0]
            c0, t0 = time.process_time(), time.perf_counter()
            run = run_closed_loop(plant, ctl, sc, store)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    m = run.metrics
    samples = round(sc.duration_s / sc.sample_time_s)
    out = {"overrides": over, "status": run.status, "closed_loop_wall_s": wall, "closed_loop_cpu_s": cpu}
    out["cpu_ms_per_sample"] = 1000.0 * cpu / samples
    held = step_cpu[round(600.0 / sc.sample_time_s) :]
    out["step_cpu_ms_p50"] = float(np.percentile(step_cpu, 50))
    out["step_cpu_ms_p99"] = float(np.percentile(step_cpu, 99))
    out["step_cpu_ms_p50_regulating"] = float(np.percentile(held, 50)) if held else None
    out["load_avg"] = [load0, os.getloadavg()[0]]
    out.update({k: m.get(k) for k in (*METRICS, "settling_time_s", "fallback_steps")})
    print(json.dumps(out))


if __name__ == "__main__":
    main(sys.argv[1:])
