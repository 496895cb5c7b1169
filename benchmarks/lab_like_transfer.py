"""Sim-to-rig transfer study on the lab-like plant (docs/lab-like-plant.md), with production cycles.

1. NARX models identified on the nominal plant and on the lab-like plant (same excitation, seed).
2. Both run with the shipped NARX-MPC settings on the lab-like plant, lab reference map
   (scenario paper-lab-refs), beside the paper's Table IV (rig: overshoot 5.3 C, average error
   after 1000 s 1 C; paper's simulator 0.5 C overshoot): the figures before any tuning.
3. Why the nominal model fails (``--diagnose``): the same model with one imperfection of the
   lab-like plant removed at a time, on the nominal plant itself, and with only the estimator
   gain lowered. Diagnosis only: the lab-like plant itself is never changed for a result.
4. The transfer procedure (thermorust.experiments.transfer): a 2.5 h on-plant experiment, the
   model updated on it, the estimator gain lowered, a 4-minute horizon; the updated model on the
   lab-like plant.
5. Five sheets in sequence on the lab-like plant with the lab-like model, without and with the
   bank warm-up of the shipped ``production-lab-like`` scenario: per-sheet overshoot and the
   spread of settling times.

    PYTHONPATH=python python benchmarks/lab_like_transfer.py [--samples N] [--seeds 0,1,...]
        [--sheets K] [--diagnose] [--ablate] [--no-production] [--out DIR]

No tuning of the plant: the preset's magnitudes are fixed from sources.
"""

from __future__ import annotations

import argparse
import logging
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from thermorust.config.plant import PlantConfig
from thermorust.config.production import ProductionSettings
from thermorust.config.scenario import Scenario, load_scenario
from thermorust.experiments.pipeline import identify, narx_mpc_for, run_scenario
from thermorust.experiments.production import run_production
from thermorust.experiments.transfer import TransferSettings, transfer
from thermorust.identification.dataset import Dataset
from thermorust.plant.simulated import SimulatedPlant
from thermorust.store.run_store import RunStore

PAPER_TABLE_IV = {"paper simulator": (0.5, None), "paper lab rig": (5.3, 1.0)}
DIAGNOSIS: dict[str, tuple[str, dict[str, Any], dict[str, Any]]] = {
    # label: (base plant, plant changes, controller overrides)
    "nominal model on the nominal plant": ("nominal", {}, {}),
    "lab-like, no bank reflection": ("lab-like", {"optics": {"bank_reflection_fraction": 0.0}}, {}),
    "lab-like, emissivity matched (0.95)": ("lab-like", {"optics": {"sheet_emissivity": 0.95}}, {}),
    "lab-like, ideal camera (optics off)": ("lab-like", {"optics": {"enabled": False}}, {}),
    "lab-like, continuous power (burst off)": ("lab-like", {"burst": {"enabled": False}}, {}),
    "lab-like, estimator gain 0.2 only": ("lab-like", {}, {"disturbance_gain": 0.2}),
}


FULL = "transferred (2.5 h on-plant update, gain 0.2, np 40)"
ABLATIONS: dict[str, tuple[bool, dict[str, Any]]] = {
    # label: (updated model?, controller overrides)
    FULL: (True, TransferSettings().controller_overrides()),
    "  without the lower estimator gain (0.5)": (True, {"np": 40}),
    "  without the longer horizon (np 20)": (True, {"disturbance_gain": 0.2}),
    "  without the model update": (False, TransferSettings().controller_overrides()),
}


def _cfg(base: str, changes: dict[str, Any]) -> PlantConfig:
    cfg = PlantConfig.default() if base == "nominal" else PlantConfig.preset(base)
    return cfg.replace(**changes) if changes else cfg


def _row(r: Any) -> dict[str, float | None]:
    m = r.metrics
    return {
        "overshoot_c": m["max_overshoot"],
        "avg_error_after_1000s_c": m["avg_error_after_1000s"],
        "settling_time_s": m["settling_time_s"],
    }


def _fmt(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}"


def _print_rows(title: str, rows: dict[str, list[dict[str, float | None]]]) -> None:
    print(f"\n{title}")
    print(f"{'':44s} {'overshoot C':>24s} {'avg err >1000 s C':>24s} {'settling s':>24s}")
    for k, vs in rows.items():
        cells = [
            " ".join(_fmt(v[c]) for v in vs) for c in ("overshoot_c", "avg_error_after_1000s_c", "settling_time_s")
        ]
        print(f"{k:44s} {cells[0]:>24s} {cells[1]:>24s} {cells[2]:>24s}")


def _production(
    lab: PlantConfig, scenario: Scenario, ident: Any, settings: ProductionSettings, label: str
) -> dict[str, Any]:
    plant = SimulatedPlant(lab, seed=scenario.seed)
    ctrl = narx_mpc_for(scenario, plant, ident.model, ident.model_path)
    recs, spread = run_production(plant, ctrl, scenario.reference(), settings, scenario.sample_time_s)
    print(
        f"\nproduction ({label}): {settings.sheets} sheets, {settings.heat_s:g} s each, {settings.unload_s:g} s "
        f"unload at {settings.idle_power_w:g} W/heater, warm-up {settings.warmup_s:g} s"
    )
    for i, rec in enumerate(recs):
        m = rec.metrics
        print(
            f"  sheet {i + 1}: overshoot {m['max_overshoot']:.2f} C, settling {m['settling_time_s']} s, "
            f"avg err >1000 s {_fmt(m['avg_error_after_1000s'])} C"
        )
    print(
        f"  spread: settling {spread['settling_time_s_spread']} s, worst overshoot "
        f"{_fmt(spread['max_overshoot_worst'])} C, overshoot spread {_fmt(spread['max_overshoot_spread'])} C"
    )
    return spread


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=3000, help="identification samples per plant")
    ap.add_argument("--seeds", default="0", help="identification seeds, comma-separated (one row entry each)")
    ap.add_argument("--sheets", type=int, default=5)
    ap.add_argument("--duration", type=float, default=1500.0, help="closed-loop seconds per run / sheet")
    ap.add_argument("--diagnose", action="store_true", help="also the diagnosis rows (part 3)")
    ap.add_argument("--ablate", action="store_true", help="also the procedure with one of its steps left out")
    ap.add_argument("--no-production", action="store_true")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args(argv)
    logging.getLogger("thermorust.control.mpc.narx_mpc").setLevel(logging.ERROR)  # fault-detector flags
    out = a.out or Path(tempfile.mkdtemp(prefix="lab_like_"))
    seeds = [int(s) for s in a.seeds.split(",")]
    lab = PlantConfig.preset("lab-like")
    scenario = load_scenario("paper-lab-refs")
    if a.duration != scenario.duration_s:
        scenario = scenario.with_overrides(duration_s=a.duration)
    store = RunStore(out / "runs.sqlite")
    before: dict[str, list[dict[str, float | None]]] = {
        "nominal model on lab-like": [],
        "lab-like model on lab-like": [],
    }
    diagnosis: dict[str, list[dict[str, float | None]]] = {k: [] for k in DIAGNOSIS}
    after: dict[str, list[dict[str, float | None]]] = {k: [] for k in ABLATIONS if a.ablate or k == FULL}
    checks = []
    idents: dict[tuple[str, int], Any] = {}
    for seed in seeds:
        for name, cfg in (("nominal", PlantConfig.default()), ("lab-like", lab)):
            t0 = time.perf_counter()
            idents[name, seed] = identify(cfg, a.samples, seed, out / f"model-{name}-s{seed}")
            print(f"identified on {name}, seed {seed}: {a.samples} samples in {time.perf_counter() - t0:.0f} s")
        for name in ("nominal", "lab-like"):
            ident = idents[name, seed]
            before[f"{name} model on lab-like"].append(
                _row(run_scenario(scenario, ident.model, ident.model_path, store, config=lab))
            )
        nom = idents["nominal", seed]
        if a.diagnose:
            for label, (base, changes, overrides) in DIAGNOSIS.items():
                r = run_scenario(
                    scenario, nom.model, nom.model_path, store, config=_cfg(base, changes), overrides=overrides
                )
                diagnosis[label].append(_row(r))
        t0 = time.perf_counter()
        sources = [Dataset.load(p) for p in sorted((out / f"model-nominal-s{seed}").glob("dataset*.npz"))]
        tr = transfer(nom.model, sources, lab, out / f"transfer-s{seed}", TransferSettings(seed=100 + seed))
        checks.append((seed, tr.check_source, tr.check_target, tr.check_updated, time.perf_counter() - t0))
        for label in after:
            updated, overrides = ABLATIONS[label]
            model, path = (tr.model, tr.model_path) if updated else (nom.model, nom.model_path)
            r = run_scenario(scenario, model, path, store, config=lab, overrides=overrides)
            after[label].append(_row(r))
    print(f"\nlab reference map, {a.duration:g} s, lab-like plant; one entry per seed {seeds}")
    _print_rows("before any tuning (shipped settings)", before)
    for k, (o, e) in PAPER_TABLE_IV.items():
        print(f"{k + ' (Table IV)':44s} {o:>24.2f} {'-' if e is None else f'{e:.2f}':>24s}")
    if a.diagnose:
        _print_rows("diagnosis: the nominal model, one imperfection removed at a time", diagnosis)
    _print_rows("after the transfer procedure", after)
    print("\non-plant check (one-step residual RMSE worst zone C / share outside the validity domain):")
    for seed, src, tgt, upd, secs in checks:
        print(
            f"  seed {seed}: nominal model on nominal data {src['rmse_worst_c']:.3f} / "
            f"{src['outside_domain_share']:.3f}; on the on-plant experiment {tgt['rmse_worst_c']:.3f} / "
            f"{tgt['outside_domain_share']:.3f} "
            f"(mean bias {tgt['bias_mean_c']:+.3f}); updated model there {upd['rmse_worst_c']:.3f}; {secs:.0f} s"
        )
    result: dict[str, Any] = {"before": before, "diagnosis": diagnosis, "after": after}
    if not a.no_production:
        shipped = load_scenario("production-lab-like").production
        ident = idents["lab-like", seeds[0]]
        for label, warm in (("no warm-up", 0.0), ("shipped warm-up", shipped.warmup_s)):
            settings = ProductionSettings(
                sheets=a.sheets,
                heat_s=a.duration,
                unload_s=shipped.unload_s,
                idle_power_w=shipped.idle_power_w,
                warmup_s=warm,
            )
            result[f"production, {label}"] = _production(lab, scenario, ident, settings, label)
    return result


if __name__ == "__main__":
    np.set_printoptions(precision=2)
    main()
