"""Settling time against the full-power bound, on the paper's maps and perturbed plants.

For every plant case the full-power settling bound (every heater at p_max from t = 0; the time
the last zone reaches r - 10 C, zone temperatures through the camera path:
:mod:`thermorust.analysis.settling_bound`) is computed once. For every identification seed a
NARX model is identified on the NOMINAL plant (the demo's experiment: random levels, 12000
samples) and the closed loop runs on every case with the default controller settings (or
``--set`` overrides): the settling time, its ratio to that plant's bound, the overshoot and the
errors after 1000 s. Perturbed plants are the robustness study's (h_top with h_bot = h_top / 5,
gap, absorptivity), all able to hold the paper's map within [0, 500] W.

    python benchmarks/settling_bound.py                          # all cases, seeds 0-4 (long)
    python benchmarks/settling_bound.py --seeds 0 --cases paper-sim h3 gap0.16
    python benchmarks/settling_bound.py --set nc=2 --json /tmp/bound.json
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any

from thermorust.analysis.settling_bound import scenario_settling_bound
from thermorust.config.overrides import parse_overrides
from thermorust.config.plant import PlantConfig
from thermorust.config.scenario import Scenario, load_scenario
from thermorust.experiments.pipeline import DEMO_SAMPLES, identify, run_scenario
from thermorust.store.run_store import RunStore

# case -> (scenario, plant overrides)
CASES: dict[str, tuple[str, dict[str, Any]]] = {
    "paper-sim": ("paper-sim", {}),
    "paper-lab-refs": ("paper-lab-refs", {}),
    "h3": ("paper-sim", {"environment": {"h_top_w_m2k": 3.0, "h_bot_w_m2k": 0.6}}),
    "h8": ("paper-sim", {"environment": {"h_top_w_m2k": 8.0, "h_bot_w_m2k": 1.6}}),
    "gap0.12": ("paper-sim", {"heaters": {"gap_m": 0.12}}),
    "gap0.16": ("paper-sim", {"heaters": {"gap_m": 0.16}}),
    "alpha0.7": ("paper-sim", {"sheet": {"absorptivity": 0.7}}),
    "alpha0.9": ("paper-sim", {"sheet": {"absorptivity": 0.9}}),
}


def case_scenario(name: str) -> Scenario:
    scen, plant = CASES[name]
    s = load_scenario(scen)
    return s.with_overrides(plant=plant) if plant else s


def _fmt(v: Any, spec: str = ".3f") -> str:
    return "n/a" if v is None else format(v, spec)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", nargs="+", choices=list(CASES), default=list(CASES))
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    ap.add_argument("--samples", type=int, default=DEMO_SAMPLES, help=f"identification samples ({DEMO_SAMPLES})")
    ap.add_argument("--set", action="append", metavar="KEY=VALUE", help="controller setting override (repeatable)")
    ap.add_argument("--json", help="write every row to this JSON file")
    args = ap.parse_args()
    overrides = parse_overrides(args.set)
    config = PlantConfig.default()
    scenarios = {c: case_scenario(c) for c in args.cases}
    bounds = {c: scenario_settling_bound(s) for c, s in scenarios.items()}
    print(
        f"{len(args.cases)} cases, seeds {args.seeds}, {args.samples} identification samples (nominal plant), "
        f"overrides {overrides or 'none'}, load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"
    )
    print("full-power bound (last zone to r - 10 C): " + ", ".join(f"{c} {bounds[c].bound_s:g} s" for c in bounds))
    head = f"{'case':<15}{'seed':>5}{'bound s':>9}{'settle s':>10}{'ratio':>8}{'overshoot':>11}{'avg err':>9}"
    print(head + f"{'max err':>9}{'step ms':>9}{'fallbk':>8}")
    tmp = Path(tempfile.mkdtemp(prefix="thermorust-bound-"))
    rows: list[dict[str, Any]] = []
    for seed in args.seeds:
        t0 = time.perf_counter()
        ident = identify(config, args.samples, seed, tmp / f"seed{seed}")
        for case, scen in scenarios.items():
            with RunStore(tmp / f"seed{seed}" / f"{case}.sqlite") as store:
                res = run_scenario(scen, ident.model, ident.model_path, store, config=config, overrides=overrides)
            m = res.metrics
            b = bounds[case]
            row = {
                "case": case,
                "seed": seed,
                "status": res.status,
                "bound_s": b.bound_s,
                "ratio": b.ratio(m["settling_time_s"]),
                **m,
            }
            rows.append(row)
            print(
                f"{case:<15}{seed:>5}{_fmt(b.bound_s, 'g'):>9}{_fmt(m['settling_time_s'], 'g'):>10}"
                f"{_fmt(row['ratio']):>8}{_fmt(m['max_overshoot']):>11}{_fmt(m['avg_error_after_1000s']):>9}"
                f"{_fmt(m['max_error_after_1000s']):>9}{_fmt(m['step_ms_mean']):>9}{m['fallback_steps']:>8}",
                flush=True,
            )
        print(f"  (seed {seed}: {time.perf_counter() - t0:.0f} s)", flush=True)
    print("\nworst over seeds per case: ratio, overshoot, settling")
    for case in args.cases:
        mine = [r for r in rows if r["case"] == case]
        ratios = [r["ratio"] for r in mine if r["ratio"] is not None]
        settles = [r["settling_time_s"] for r in mine if r["settling_time_s"] is not None]
        missing = len(mine) - len(ratios)
        print(
            f"  {case:<15} ratio {_fmt(max(ratios) if ratios else None)}"
            + (f" ({missing} never settled)" if missing else "")
            + f", overshoot {max(r['max_overshoot'] for r in mine):.3f} C"
            + (f", settling {min(settles):g}..{max(settles):g} s" if settles else "")
        )
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1) + "\n", encoding="utf-8")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
