"""NARX-MPC controller step time on paper-sim, with its breakdown, side by side with the paper.

One controller step = re-linearize the NARX model (Rust) + build the xi-model (numpy) + condense
and solve the QP (Rust; the dense active-set solver by default, `--qp-method clarabel` for the
interior-point path). The closed loop runs on the nominal simulator; every step's wall time and
the QP solver's own solve time are recorded, and the NARX pieces are timed alone on the
same regressors, in Rust and in numpy.

    python benchmarks/loop_step.py --model model.json
    python benchmarks/loop_step.py --samples 12000        # identify a model first (as the demo does)
    python benchmarks/loop_step.py --model model.json --set fault_detection=false

Prints mean / p50 / p99 in ms, the share of each part, and the ratios to the paper's 90 ms and
to this project's 1 ms target. Numbers depend on machine load: the load average is printed too.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from thermorust.config.controller import ControllerSettings
from thermorust.config.mpc import SolverSettings
from thermorust.config.overrides import parse_overrides
from thermorust.config.scenario import load_scenario
from thermorust.control.mpc.narx_mpc import NarxMpcController
from thermorust.experiments.closed_loop import run_closed_loop
from thermorust.identification.narx import NarxModel
from thermorust.plant.simulated import simulated_plant
from thermorust.store.run_store import RunStore

PAPER_STEP_MS = 90.0
TARGET_STEP_MS = 1.0


def _stats(ms: np.ndarray) -> str:
    return f"mean {ms.mean():7.3f}  p50 {np.median(ms):7.3f}  p99 {np.percentile(ms, 99):7.3f}"


class _Counting:
    """Counts the controller's calls into the NARX model (so the breakdown assumes nothing)."""

    def __init__(self, inner: object) -> None:
        self.inner = inner
        self.calls = {"jacobian": 0, "evaluate": 0, "evaluate_rows": 0}

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        self.calls["jacobian"] += 1
        return self.inner.jacobian(x)

    def evaluate(self, x: np.ndarray) -> np.ndarray:
        self.calls["evaluate"] += 1
        return self.inner.evaluate(x)

    def evaluate_rows(self, x: np.ndarray) -> np.ndarray:
        # the fault detector's batched call: without it the detector falls back to one call per row
        self.calls["evaluate_rows"] += 1
        return self.inner.evaluate_rows(x)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", help="NARX model.json (default: identify one on the simulator)")
    ap.add_argument("--samples", type=int, default=12000)
    ap.add_argument("--repeat", type=int, default=300, help="timing repetitions of the NARX pieces")
    ap.add_argument("--qp-method", choices=("active_set", "clarabel"), default="active_set")
    ap.add_argument("--set", action="append", metavar="KEY=VALUE", help="controller setting override (repeatable)")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="thermorust-bench-"))
    if args.model:
        model_path = Path(args.model)
    else:
        from thermorust.config.plant import PlantConfig
        from thermorust.experiments.pipeline import identify

        model_path = identify(PlantConfig.default(), args.samples, 0, tmp).model_path
    model = NarxModel.load(model_path)
    scenario = load_scenario("paper-sim")
    qp_method = args.qp_method
    settings = ControllerSettings(solver=SolverSettings(method=qp_method)).with_overrides(parse_overrides(args.set))
    ctrl = NarxMpcController(model, settings, model_path=str(model_path))
    counter = _Counting(ctrl.narx)
    ctrl.narx = counter
    # CPU time of each step as well: on a loaded machine the wall time mostly measures waiting
    cpu_ms: list[float] = []
    wall_step = ctrl.step

    def timed_step(y: np.ndarray, reference: np.ndarray) -> object:
        c0 = time.process_time()
        out = wall_step(y, reference)
        cpu_ms.append((time.process_time() - c0) * 1e3)
        return out

    ctrl.step = timed_step  # type: ignore[method-assign]  # the instance's step, timed
    with RunStore(tmp / "runs.sqlite") as store:
        res = run_closed_loop(simulated_plant(scenario), ctrl, scenario, store, model_path=model_path)
        run = store.load_run(res.run_id)
    step_ms = run.step_time_s * 1e3
    solve_ms = run.signals["solve_time_s"] * 1e3

    # The NARX pieces alone, on regressors built from the loop's own samples (the model's lags).
    core, xs = counter.inner, []
    na, nb = model.output_lags, model.input_lags
    for k in range(max(na, nb), run.n_samples, max(1, run.n_samples // 50)):
        xs.append(model.regressor(run.temperatures_c[k - na : k], run.powers_w[k - nb : k]))
    n_jac = counter.calls["jacobian"] / run.n_samples  # calls per step, as the controller made them
    n_eval = counter.calls["evaluate"] / run.n_samples
    reps = max(1, args.repeat // len(xs))

    def per_call_ms(fn) -> float:
        t0 = time.perf_counter()
        for _ in range(reps):
            for x in xs:
                fn(x)
        return (time.perf_counter() - t0) / (reps * len(xs)) * 1e3

    lin_rust = n_jac * per_call_ms(core.jacobian) + n_eval * per_call_ms(core.evaluate)
    lin_numpy = n_jac * per_call_ms(model.jacobian) + n_eval * per_call_ms(model.predict)
    other = step_ms.mean() - solve_ms.mean() - lin_rust

    load = os.getloadavg()
    print(
        f"paper-sim closed loop, {run.n_samples} steps, model {model_path} (load average {load[0]:.1f} on "
        f"{os.cpu_count()} cores)"
    )
    print(f"  controller step [ms]       {_stats(step_ms)}")
    print(f"  controller step CPU [ms]   {_stats(np.asarray(cpu_ms))}")
    print(
        f"  {'QP solve (' + qp_method + ') [ms]':<26} {_stats(solve_ms)}   "
        f"({100 * solve_ms.mean() / step_ms.mean():.0f} % of the step)"
    )
    print(
        f"  NARX {n_jac:g} jacobian + {n_eval:g} evaluate per step: Rust {lin_rust:.4f} ms   "
        f"numpy {lin_numpy:.4f} ms   (numpy / Rust = {lin_numpy / lin_rust:.1f}x)"
    )
    print(f"  rest (xi-model, condensing, bindings) {other:.3f} ms")
    print(
        f"  ratio to the paper's {PAPER_STEP_MS:g} ms: {PAPER_STEP_MS / step_ms.mean():.0f}x faster;"
        f" to the {TARGET_STEP_MS:g} ms target: {step_ms.mean() / TARGET_STEP_MS:.2f}x"
    )
    print(f"  metrics: {res.metrics}")


if __name__ == "__main__":
    main()
