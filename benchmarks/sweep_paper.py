"""The shipped paper robustness study on the local pool: wall time, cells per minute (1 and 2
workers), worst case over reachable cells next to the paper's and the goal, and the fault
detector's false flags (every heater of these plants is healthy).

    PYTHONPATH=python python benchmarks/sweep_paper.py [--out DIR] [--samples N]

The model is the demo's: random-level identification on the nominal plant (12000 samples), nonlinear NARX.
"""

from __future__ import annotations

import argparse
import shutil
import time
from pathlib import Path

from thermorust.config.plant import PlantConfig
from thermorust.experiments.pipeline import DEMO_SAMPLES, identify
from thermorust.experiments.sweep import GOAL_WORST, PAPER_WORST, Study, run_sweep, worst_case


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="/tmp/thermorust-sweep-bench")
    ap.add_argument("--samples", type=int, default=DEMO_SAMPLES)
    args = ap.parse_args()
    out = Path(args.out)
    shutil.rmtree(out, ignore_errors=True)
    t0 = time.perf_counter()
    ident = identify(PlantConfig.default(), args.samples, 0, out / "model")
    print(f"identification + fit: {time.perf_counter() - t0:.1f} s")
    study = Study.from_toml("paper-robustness")
    n = len(study.cases())
    per_min = {}
    for workers in (2, 1):
        d = out / f"sweep-{workers}"
        res = run_sweep(study, ident.model_path, d, workers=workers)
        per_min[workers] = n / res.seconds * 60
        rate = per_min[workers]
        print(f"{workers} worker(s): {n} cells in {res.seconds:.1f} s = {rate:.1f} cells/min; {res.summary_path}")
    w = worst_case(res.rows)
    print(f"reachable {w['reachable_cases']}, unreachable {w['unreachable_cases']}")
    # every heater of these plants is healthy: any flag is a false one
    flagged = {r["case"]: r.get("heaters_flagged") for r in res.rows if r.get("heaters_flagged")}
    n_flags = sum(len(v) for v in flagged.values())
    print(f"false heater flags: {n_flags} in {len(flagged)} of {len(res.rows)} cells {flagged or ''}")
    for k in ("max_overshoot", "avg_error_after_1000s"):
        print(f"worst {k}: {w[k]:.3f} C ({w[k + '_case']}); paper < {PAPER_WORST[k]:g}; goal <= {GOAL_WORST[k]:g}")


if __name__ == "__main__":
    main()
