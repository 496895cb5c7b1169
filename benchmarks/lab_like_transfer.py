"""Sim-to-rig transfer study on the lab-like plant (docs/lab-like-plant.md), with production cycles.

1. NARX models identified on the nominal plant and on the lab-like plant (same excitation, seed).
2. Both run with the shipped NARX-MPC settings on the lab-like plant, lab reference map
   (scenario paper-lab-refs), beside the paper's Table IV (rig: overshoot 5.3 C, average error
   after 1000 s 1 C; paper's simulator 0.5 C overshoot).
3. Five sheets in sequence on the lab-like plant with the lab-like model: per-sheet overshoot and
   the spread of settling times.

    PYTHONPATH=python python benchmarks/lab_like_transfer.py [--samples N] [--sheets K] [--out DIR]

No controller tuning happens here: the shipped settings and the preset's fixed magnitudes.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from thermorust.config.plant import PlantConfig
from thermorust.config.scenario import load_scenario
from thermorust.experiments.pipeline import identify, narx_mpc_for, run_scenario
from thermorust.experiments.production import ProductionSettings, run_production
from thermorust.plant.simulated import SimulatedPlant
from thermorust.store.run_store import RunStore

PAPER_TABLE_IV = {"paper simulator": (0.5, None), "paper lab rig": (5.3, 1.0)}


def main(argv: list[str] | None = None) -> dict[str, dict[str, float | None]]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=3000, help="identification samples per plant")
    ap.add_argument("--sheets", type=int, default=5)
    ap.add_argument("--duration", type=float, default=1500.0, help="closed-loop seconds per run / sheet")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args(argv)
    out = a.out or Path(tempfile.mkdtemp(prefix="lab_like_"))
    lab = PlantConfig.preset("lab-like")
    scenario = load_scenario("paper-lab-refs")
    if a.duration != scenario.duration_s:
        d = scenario.to_dict()
        d["duration_s"] = a.duration
        d["snapshot_times_s"] = [t for t in d.get("snapshot_times_s", []) if t <= a.duration]
        scenario = type(scenario).from_dict(d)
    rows: dict[str, dict[str, float | None]] = {}
    models = {}
    for name, cfg in (("nominal", PlantConfig.default()), ("lab-like", lab)):
        t0 = time.perf_counter()
        models[name] = identify(cfg, a.samples, 0, out / f"model-{name}")
        print(f"identified on {name}: {a.samples} samples in {time.perf_counter() - t0:.0f} s")
    store = RunStore(out / "runs.sqlite")
    for name, ident in models.items():
        r = run_scenario(scenario, ident.model, ident.model_path, store, config=lab)
        rows[f"{name} model on lab-like"] = {
            "overshoot_c": r.metrics["max_overshoot"],
            "avg_error_after_1000s_c": r.metrics["avg_error_after_1000s"],
            "settling_time_s": r.metrics["settling_time_s"],
        }
    print(f"\nlab reference map, {a.duration:g} s, lab-like plant")
    print(f"{'':34s} {'overshoot C':>12s} {'avg err >1000 s C':>18s} {'settling s':>11s}")
    for k, v in rows.items():
        fmt = lambda x: "-" if x is None else f"{x:.2f}"  # noqa: E731  # table formatting only
        cells = [fmt(v["overshoot_c"]), fmt(v["avg_error_after_1000s_c"]), fmt(v["settling_time_s"])]
        print(f"{k:34s} {cells[0]:>12s} {cells[1]:>18s} {cells[2]:>11s}")
    for k, (o, e) in PAPER_TABLE_IV.items():
        print(f"{k + ' (Table IV)':34s} {o:>12.2f} {'-' if e is None else f'{e:.2f}':>18s} {'-':>11s}")
    # Production: the lab-like model, five sheets, bank hot from the last.
    plant = SimulatedPlant(lab, seed=scenario.seed)
    ident = models["lab-like"]
    ctrl = narx_mpc_for(scenario, plant, ident.model, ident.model_path)
    settings = ProductionSettings(sheets=a.sheets, heat_s=a.duration, unload_s=60.0, idle_power_w=100.0)
    recs, spread = run_production(plant, ctrl, scenario.reference(), settings, scenario.sample_time_s)
    print(f"\nproduction: {a.sheets} sheets, {a.duration:g} s each, 60 s unload at 100 W/heater")
    for i, rec in enumerate(recs):
        m = rec.metrics
        print(
            f"  sheet {i + 1}: overshoot {m['max_overshoot']:.2f} C, settling {m['settling_time_s']} s, "
            f"avg err >1000 s {m['avg_error_after_1000s']}"
        )
    print(f"  spread: {spread}")
    rows["production"] = {k: v for k, v in spread.items() if isinstance(v, float)}
    return rows


if __name__ == "__main__":
    main()
