"""The simulator's cost at scale: the identification experiment, dense and sparse coupling side by side.

For each bank of ``benchmarks/scale.py`` (15, 48, 120, 240 heaters) the pipeline's identification
experiment (the default ``coverage`` excitation, seed 0, ``--samples`` samples of 6 s through
``generate_dataset``, i.e. ``run_sequence``) runs on the plant with the dense radiative coupling
(``solver.coupling_radius_m = 0``, every view factor exact) and with the sparse one (``--radius``,
the far field per tile: ``docs/design.md`` 2.3). Reported per size and layout: CPU time of the
experiment (this process's ``time.process_time``, which counts the camera worker thread of
``run_sequence`` too), the coupling's exact pairs and far-field share; and, sparse against dense:
the largest and mean zone temperature difference over the whole experiment (same seed, so the
camera noise cancels and what is left is the coupling), the steady-state powers of a uniform
150 C map (largest relative difference), and the zones after a 6000 s open-loop run of each plant
with the dense plant's steady powers. The exponents b of experiment CPU ~ N^b are least-squares
fits over 48, 120 and 240 heaters.

    OMP_NUM_THREADS=1 PYTHONPATH=python:benchmarks nice -n 5 python benchmarks/sim_scale.py
    PYTHONPATH=python:benchmarks python benchmarks/sim_scale.py --sizes 15,48 --samples 2000 --radius 0.3,0.45
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from scale import REF_C, bank_config
from thermorust.config.plant import PlantConfig
from thermorust.identification.dataset import generate_dataset
from thermorust.identification.excitation import coverage_levels
from thermorust.plant.simulated import SimulatedPlant, steady_state_powers

OPEN_LOOP_S = 6000.0


def with_radius(cfg: PlantConfig, radius: float) -> PlantConfig:
    return cfg.replace(solver={"coupling_radius_m": radius})


def experiment(cfg: PlantConfig, samples: int) -> tuple[np.ndarray, float, dict[str, float]]:
    """Zone temperatures of the identification experiment and its CPU time (s)."""
    with SimulatedPlant(cfg, seed=0) as plant:
        exc = coverage_levels(plant.n_heaters, samples, 0, p_max_w=plant.p_max_w)
        c0 = time.process_time()
        ds = generate_dataset(plant, exc)
        cpu = time.process_time() - c0
        summary = plant.coupling_summary()
    return np.asarray(ds.outputs_c), cpu, summary


def open_loop(cfg: PlantConfig, powers: np.ndarray) -> np.ndarray:
    with SimulatedPlant(cfg, seed=0) as plant:
        plant.apply(powers)
        plant.advance(OPEN_LOOP_S)
        return np.asarray(plant.zone_temperatures())


def one_size(n: int, samples: int, radii: list[float]) -> list[dict[str, Any]]:
    dense_cfg = bank_config(n).replace(solver={"coupling_radius_m": 0.0})
    rows = []
    y_dense, cpu, summ = experiment(dense_cfg, samples)
    ref = np.full(n, REF_C)
    t0 = time.process_time()
    p_dense = np.asarray(steady_state_powers(dense_cfg, ref))
    steady_cpu = time.process_time() - t0
    z_dense = open_loop(dense_cfg, p_dense)
    rows.append(
        {"heaters": n, "radius_m": 0.0, "experiment_cpu_s": cpu, "steady_cpu_s": steady_cpu, **summ}
        | {"open_loop_vs_ref_c": float(np.max(np.abs(z_dense - ref)))}
    )
    for r in radii:
        cfg = with_radius(dense_cfg, r)
        y, cpu, summ = experiment(cfg, samples)
        t0 = time.process_time()
        p = np.asarray(steady_state_powers(cfg, ref))
        steady_cpu = time.process_time() - t0
        z = open_loop(cfg, p_dense)
        d = np.abs(y - y_dense)
        rows.append(
            {
                "heaters": n,
                "radius_m": r,
                "experiment_cpu_s": cpu,
                "steady_cpu_s": steady_cpu,
                **summ,
                "experiment_dzone_max_c": float(d.max()),
                "experiment_dzone_mean_c": float(d.mean()),
                "steady_power_rel_max": float(np.max(np.abs(p - p_dense) / p_dense)),
                "open_loop_dzone_max_c": float(np.max(np.abs(z - z_dense))),
            }
        )
    return rows


def exponents(rows: list[dict[str, Any]], radius: float) -> float | None:
    pts = [(r["heaters"], r["experiment_cpu_s"]) for r in rows if r["radius_m"] == radius and r["heaters"] >= 48]
    if len(pts) < 2:
        return None
    x, y = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
    return float(np.polyfit(x, y, 1)[0])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="15,48,120,240")
    ap.add_argument("--samples", type=int, default=12000)
    ap.add_argument("--radius", default="0.45", help="sparse coupling radii (m), comma-separated")
    ap.add_argument("--out", type=Path, default=None, help="write the rows as JSON here")
    a = ap.parse_args()
    sizes = [int(s) for s in a.sizes.split(",")]
    radii = [float(s) for s in a.radius.split(",")]
    rows: list[dict[str, Any]] = []
    print(f"load average at start {os.getloadavg()[0]:.1f}; {a.samples} samples per experiment")
    for n in sizes:
        for row in one_size(n, a.samples, radii):
            rows.append(row)
            print(json.dumps({k: (round(v, 5) if isinstance(v, float) else v) for k, v in row.items()}), flush=True)
    print(f"load average at end {os.getloadavg()[0]:.1f}")
    print(
        "\n| heaters | radius m | exact pairs | far share max / mean | experiment CPU s | steady CPU s "
        "| max / mean |dzone| over the experiment C | steady powers max rel | 6000 s open loop max |dzone| C |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        dz = f"{r['experiment_dzone_max_c']:.4f} / {r['experiment_dzone_mean_c']:.5f}" if r["radius_m"] else "–"
        sp = f"{r['steady_power_rel_max']:.2e}" if r["radius_m"] else "–"
        ol = f"{r['open_loop_dzone_max_c']:.4f}" if r["radius_m"] else "–"
        print(
            f"| {r['heaters']} | {r['radius_m'] or 'dense'} | {int(r['exact_pairs'])} | "
            f"{r['far_share_max']:.4f} / {r['far_share_mean']:.4f} | {r['experiment_cpu_s']:.2f} | "
            f"{r['steady_cpu_s']:.3f} | {dz} | {sp} | {ol} |"
        )
    print("\nexperiment CPU exponent b (~ N^b, least squares over 48..240):")
    for rad in [0.0, *radii]:
        b = exponents(rows, rad)
        if b is not None:
            print(f"  {'dense' if rad == 0 else f'radius {rad} m'}: {b:.2f}")
    if a.out:
        a.out.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
