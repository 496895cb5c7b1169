"""One policy-training variant against its teacher on paper-sim: trains the learned policy with
the given ImitationOptions (JSON) and runs the NARX-MPC and the policy through `compare`.

    python benchmarks/policy_training.py --model runs/ident/model.json --out runs/p1 '{"dead_zone_c": 0.5}'
    python benchmarks/policy_training.py --model M --out D '{"integral_time_s": null}'   # no integral term

Prints both rows' metrics, the ratio of the average errors and the training time (wall and CPU).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

from thermorust.config.scenario import load_scenario
from thermorust.experiments.compare import compare
from thermorust.experiments.imitation import ImitationOptions
from thermorust.identification.narx import NarxModel

KEYS = ("avg_error_after_1000s", "max_error_after_1000s", "max_overshoot", "settling_time_s", "step_ms_mean")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--scenario", default="paper-sim")
    ap.add_argument("options", nargs="?", default="{}", help="ImitationOptions as JSON")
    args = ap.parse_args()
    opts = json.loads(args.options)
    for key in ("hidden", "integral_band_c", "integral_rest_dy_c", "damping_grid"):
        if opts.get(key) is not None:
            opts[key] = tuple(opts[key])
    t0, c0 = time.perf_counter(), time.process_time()
    res = compare(
        load_scenario(args.scenario),
        NarxModel.load(args.model),
        args.model,
        Path(args.out),
        controllers=("narx-mpc", "learned"),
        imitation=ImitationOptions(**opts),
        say=print,
    )
    rows = {r.key: r.metrics for r in res.rows}
    for key, m in rows.items():
        print(key, {k: m.get(k) for k in KEYS})
    ratio = rows["learned"]["avg_error_after_1000s"] / rows["narx-mpc"]["avg_error_after_1000s"]
    print(f"average error ratio learned / NARX-MPC: {ratio:.2f}")
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    print(f"total {wall:.0f} s wall, {cpu:.0f} s CPU; load average {os.getloadavg()}")


if __name__ == "__main__":
    main()
