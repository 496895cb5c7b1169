"""Where a large bank's controller step goes: CPU time per step, split into the Rust MPC step and
the rest, over the regimes of one closed loop; optionally records every MPC step for replay.

Loads MODEL (a ``model.json`` of one of ``benchmarks/scale.py``'s banks), builds the NARX-MPC as
the pipeline does (``narx_mpc_for``: the shipped settings, the large-bank preset from 150 zones,
then the OVERRIDES JSON), runs STEPS samples on the uniform ``REF_C`` map and prints, for sample
ranges (heat-up, approach, regulation), the medians of the controller step's CPU time, of the
``LinearMpc.step`` call's CPU time and of its active-set iterations. With ``--dump DIR`` every
``LinearMpc.step`` call is written as ``DIR/stepNNNN.bin`` (little-endian: u64 nx, nu, ny,
len(reference); A, B, C, D each as u64 nnz, nnz u64 column-major indices, nnz f64 values; then
f64 e, f, x0, u_prev, reference) plus ``stepNNNN.json`` (that controller's settings), which
``cargo run --release -p mpc_core --example mpc_replay -- DIR`` replays phase by phase.

    PYTHONPATH=python:benchmarks python benchmarks/scale_step_profile.py MODEL --steps 250 --dump DIR
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

import thermorust.control.mpc.linear as lin
from scale import REF_C, bank_config
from thermorust.config.scenario import Scenario
from thermorust.experiments.pipeline import narx_mpc_for
from thermorust.identification.narx import NarxModel
from thermorust.plant.simulated import SimulatedPlant

RANGES = ((0, 20), (20, 110), (110, 1_000_000))


def write_step(fp: BinaryIO, mats: tuple[Any, ...], x0: Any, u_prev: Any, reference: Any) -> None:
    """One MPC step in the format `mpc_replay` reads (see the module docs)."""
    a, b, c, d, e, f = mats
    ref = np.asarray(reference, dtype="<f8")
    np.array([b.shape[0], b.shape[1], c.shape[0], ref.size], dtype="<u8").tofile(fp)
    for m in (a, b, c, d):
        flat = np.asarray(m, dtype="<f8").reshape(-1, order="F")
        idx = np.flatnonzero(flat)
        np.array([idx.size], dtype="<u8").tofile(fp)
        idx.astype("<u8").tofile(fp)
        flat[idx].tofile(fp)
    for v in (e, f, x0, u_prev, ref):
        np.asarray(v, dtype="<f8").tofile(fp)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("model", type=Path)
    ap.add_argument("--steps", type=int, default=250, help="closed-loop samples")
    ap.add_argument("--overrides", default="{}", help="JSON of ControllerSettings fields")
    ap.add_argument("--dump", type=Path, help="write every MPC step here for mpc_replay")
    a = ap.parse_args()
    if a.steps < 1:
        raise ValueError(f"--steps = {a.steps}; must be >= 1")
    model = NarxModel.load(a.model)
    n = model.n_zones
    sc = Scenario(name=f"scale{n}", reference_c=tuple([REF_C] * n), duration_s=6.0 * a.steps, seed=1)
    k_now = [0]
    mpc_rows: list[tuple[int, float, int]] = []  # (sample, CPU ms of LinearMpc.step, iterations)
    step_orig = lin.LinearMpc.step

    def timed_mpc_step(self: lin.LinearMpc, mdl: Any, x0: Any, u_prev: Any, reference: Any, dist: Any = None) -> Any:
        c0 = time.process_time()
        res = step_orig(self, mdl, x0, u_prev, reference, dist)
        mpc_rows.append((k_now[0], 1e3 * (time.process_time() - c0), int(res.iterations)))
        if a.dump is not None:
            a.dump.mkdir(parents=True, exist_ok=True)
            with open(a.dump / f"step{k_now[0]:04d}.bin", "wb") as fp:
                write_step(fp, lin._model_arrays(mdl), x0, u_prev, reference)
            (a.dump / f"step{k_now[0]:04d}.json").write_text(json.dumps(self.settings.to_dict()))
        return res

    lin.LinearMpc.step = timed_mpc_step  # type: ignore[method-assign]  # times (and records) each call
    ctl_cpu: list[tuple[int, float]] = []
    ref = np.full(n, REF_C)
    with SimulatedPlant(bank_config(n), seed=1) as plant:
        ctl = narx_mpc_for(sc, plant, model, a.model, json.loads(a.overrides))
        y = plant.zone_temperatures()
        ctl.reset(y)
        for k in range(a.steps):
            k_now[0] = k
            c0 = time.process_time()
            st = ctl.step(y, ref)
            ctl_cpu.append((k, 1e3 * (time.process_time() - c0)))
            plant.apply(st.u)
            plant.advance(6.0)
            y = plant.zone_temperatures()
    t, r = np.array(ctl_cpu), np.array(mpc_rows)
    for lo, hi in RANGES:
        m, mr = (t[:, 0] >= lo) & (t[:, 0] < hi), (r[:, 0] >= lo) & (r[:, 0] < hi)
        if m.any() and mr.any():
            print(
                f"samples {lo}-{min(hi, a.steps)}: controller step CPU p50 {np.median(t[m, 1]):.1f} ms, "
                f"LinearMpc.step CPU p50 {np.median(r[mr, 1]):.1f} ms, iterations p50 {np.median(r[mr, 2]):.0f}"
            )
    print(
        f"all: controller step CPU p50 {np.median(t[:, 1]):.1f} ms; final max |r - T| {np.max(np.abs(y - ref)):.3f} C"
    )


if __name__ == "__main__":
    main()
