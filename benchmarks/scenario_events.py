"""Scenarios over time: the issue's targets on the shipped event scenarios, side by side.

    PYTHONPATH=python python benchmarks/scenario_events.py --model /tmp/x/model.json [--set key=value ...]

(``--model`` from ``thermorust demo --out /tmp/x``.) Runs paper-sim, step-up, evening, dead-heater,
weak-heater and flaky-camera with the NARX-MPC on the simulator and prints, per target, the
figure measured; then the reachability report of the paper map on the far-gap, high-convection
plant (h_top 10, gap 0.18 m).
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from thermorust.analysis.reachability import check_reachability
from thermorust.config.overrides import parse_overrides
from thermorust.config.plant import PlantConfig
from thermorust.experiments import pipeline
from thermorust.identification.narx import NarxModel
from thermorust.store.run_store import RunStore

NAMES = ("paper-sim", "step-up", "evening", "dead-heater", "weak-heater", "flaky-camera")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--model", required=True)
    ap.add_argument("--set", action="append", default=[])
    args = ap.parse_args()
    model = NarxModel.load(args.model)
    overrides = parse_overrides(args.set)
    out = Path(tempfile.mkdtemp(prefix="scenario_events_"))
    res: dict[str, dict] = {}
    runs = {}
    with RunStore(out / "runs.sqlite") as store:
        for name in NAMES:
            sc = pipeline.load_scenario_for_run(name)
            r = pipeline.run_scenario(sc, model, args.model, store, overrides=overrides)
            pipeline.write_run_outputs(store, r.run_id, out / name)
            res[name] = json.loads((out / name / "metrics.json").read_text())
            runs[name] = store.load_run(r.run_id)
    print(f"outputs in {out}")
    m = res["step-up"]["phases"][-1]
    print(
        f"step-up, after the 900 s step: overshoot {m['max_overshoot']:.2f} C (<= 1), settling +-1 C "
        f"{m['settling_1c_s']} s (<= 300)"
    )
    ev = runs["evening"]
    w = ev.time_s >= 1000.0
    print(f"evening, t >= 1000 s: max |r - T| {np.max(np.abs(ev.reference_c[w] - ev.temperatures_c[w])):.2f} C (<= 1)")
    for name in ("dead-heater", "weak-heater"):
        run, met = runs[name], res[name]
        late = run.time_s >= 1000.0
        over = float(np.max(run.temperatures_c - run.reference_c))
        err = np.max(np.abs(run.reference_c[late] - run.temperatures_c[late]), axis=0)
        reach = met["reachability"][0]["plant"]
        gaps = {g["zone"]: g["gap_c"] for g in reach["zone_gaps"]}
        reachable_zones = [z for z in range(1, 16) if abs(gaps.get(z, 0.0)) <= 1.0]
        worst = max(float(err[z - 1]) for z in reachable_zones)
        print(
            f"{name}: max T - r {over:.2f} C (<= 1); reachable zones (nearest-map gap <= 1 C) {reachable_zones}: "
            f"max |err| after 1000 s {worst:.2f} C (<= 1); zone errors after 1000 s max {np.round(err, 2).tolist()}; "
            f"flags {met['heater_flags']} (<= 120 s); reachability: {reach['summary']}"
        )
        rt = met.get("retarget")
        if rt:
            gov = np.asarray(rt["governed_c"])
            gap = gov - run.reference_c[-1]
            unreach = [i + 1 for i in range(gap.size) if abs(gap[i]) > 1.0]
            vs_gov = np.asarray(rt["max_error_vs_governed_after_1000s"])
            print(
                f"  {name} retargeted at {rt['first_s']:g} s; governed map off the reference by "
                f"{np.round(gap, 2).tolist()} (unreachable, > 1 C: zones {unreach}); after 1000 s max |err| vs the "
                f"governed map {np.round(vs_gov, 2).tolist()} (max {vs_gov.max():.2f}), vs the original map: zones "
                f"other than {unreach} max {max(float(err[z]) for z in range(gap.size) if z + 1 not in unreach):.2f} C"
            )
    fl, ps = res["flaky-camera"], res["paper-sim"]
    keys = ("avg_error_after_1000s", "max_error_after_1000s", "max_overshoot", "settling_time_s")
    print(
        "flaky-camera vs paper-sim: "
        + ", ".join(f"{k} {fl[k]:.3g} vs {ps[k]:.3g}" for k in keys)
        + f"; frames refused {fl['frames_refused']}, samples bridged {fl['samples_bridged']}"
    )
    false = {n: res[n]["heater_flags"] for n in ("paper-sim", "step-up", "evening", "flaky-camera")}
    print(f"false heater flags on fault-free scenarios: {false}")
    print(
        f"paper-sim input smoothness mean |du| after 1000 s: {ps['mean_abs_du_after_1000s_w']:.2f} W (<= 3); "
        f"sheet max overshoot {ps.get('sheet_max_overshoot', float('nan')):.2f} C; energy {ps['energy_kwh']:.3f} kWh"
    )
    cfg = PlantConfig.default().replace(environment={"h_top_w_m2k": 10.0, "h_bot_w_m2k": 2.0}, heaters={"gap_m": 0.18})
    sc = pipeline.load_scenario_for_run("paper-sim")
    print("far gap, h_top 10: " + check_reachability(cfg, sc.reference()).summary())


if __name__ == "__main__":
    main()
