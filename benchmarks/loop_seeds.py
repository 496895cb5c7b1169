"""Closed-loop quality across identification seeds and excitation kinds (paper-sim, nominal plant).

For every excitation kind and seed: run the identification experiment on the simulator, fit the
NARX model, run the ``paper-sim`` closed loop with the default controller settings (or ``--set``
overrides) and record the paper's metrics. Prints one row per model plus the range per kind;
``--json FILE`` writes every row. The controller tuning figures in ``benchmarks/RESULTS.md`` come
from this script:

    python benchmarks/loop_seeds.py                         # coverage, random-levels, staircase; seeds 0-4
    python benchmarks/loop_seeds.py --kinds staircase --seeds 0 1 --samples 20000
    python benchmarks/loop_seeds.py --set nc=3 --json /tmp/nc3.json
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any

from thermorust.analysis.metrics import TARGETS
from thermorust.analysis.phases import smoothness
from thermorust.config.overrides import parse_overrides
from thermorust.config.plant import PlantConfig
from thermorust.config.scenario import load_scenario
from thermorust.experiments.pipeline import DEMO_SAMPLES, EXCITATIONS, identify, run_scenario
from thermorust.store.run_store import RunStore

COLUMNS = (
    "avg_error_after_1000s",
    "max_error_after_1000s",
    "max_overshoot",
    "settling_time_s",
    "step_ms_mean",
    "fallback_steps",
    "mean_abs_du_after_1000s_w",
)
SHORT = ("avg err", "max err", "overshoot", "settle s", "step ms", "fallbk", "|du| W")


def _fmt(v: Any) -> str:
    return "n/a" if v is None else (f"{v:.3f}" if isinstance(v, float) else str(v))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--kinds", nargs="+", choices=EXCITATIONS, default=["coverage", "random-levels", "staircase"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    ap.add_argument(
        "--samples", type=int, default=DEMO_SAMPLES, help=f"identification samples (default {DEMO_SAMPLES})"
    )
    ap.add_argument("--scenario", default="paper-sim")
    ap.add_argument("--set", action="append", metavar="KEY=VALUE", help="controller setting override (repeatable)")
    ap.add_argument("--json", help="write every row to this JSON file")
    args = ap.parse_args()
    overrides = parse_overrides(args.set)
    config = PlantConfig.default()
    scenario = load_scenario(args.scenario)
    tmp = Path(tempfile.mkdtemp(prefix="thermorust-seeds-"))
    rows: list[dict[str, Any]] = []
    print(
        f"{args.scenario}, {args.samples} identification samples, overrides {overrides or 'none'}, "
        f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"
    )
    print(f"{'excitation':<14} {'seed':>4}  " + "  ".join(f"{s:>9}" for s in SHORT) + "  wall s")
    for kind in args.kinds:
        for seed in args.seeds:
            t0 = time.perf_counter()
            out = tmp / f"{kind}-{seed}"
            ident = identify(config, args.samples, seed, out, excitation=kind)
            model, model_path = ident.model, ident.model_path
            with RunStore(out / "runs.sqlite") as store:
                res = run_scenario(
                    scenario, model, model_path, store, config=config, overrides=overrides, progress=False
                )
                du = smoothness(store.load_run(res.run_id))  # mean |du| per heater per step, t >= 1000 s
            row = {"excitation": kind, "seed": seed, "samples": args.samples, "status": res.status, **res.metrics}
            row["mean_abs_du_after_1000s_w"] = du
            rows.append(row)
            print(
                f"{kind:<14} {seed:>4}  "
                + "  ".join(f"{_fmt(row[c]):>9}" for c in COLUMNS)
                + f"  {time.perf_counter() - t0:6.1f}",
                flush=True,
            )
    print("\nrange per excitation (min .. max); targets: " + ", ".join(f"{k} <= {v:g}" for k, v in TARGETS.items()))
    for kind in args.kinds:
        mine = [r for r in rows if r["excitation"] == kind]
        parts = []
        for c, s in zip(COLUMNS, SHORT, strict=False):
            vals = [r[c] for r in mine if r[c] is not None]
            missing = len(mine) - len(vals)
            rng = f"{min(vals):.3g} .. {max(vals):.3g}" if vals else "n/a"
            parts.append(f"{s} {rng}" + (f" ({missing} n/a)" if missing else ""))
        print(f"  {kind:<14} " + "; ".join(parts))
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1) + "\n", encoding="utf-8")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
