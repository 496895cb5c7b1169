"""How the pipeline's costs grow with the bank: 15, 48, 120 and 240 heaters, end to end.

Banks (heaters 0.122 x 0.06 m at pitch 0.15 x 0.1 m, one zone per heater, 0.025 m elements, the
sparse radiative coupling of radius COUPLING_RADIUS_M from 48 heaters; the
15-heater bank is the paper's default plant):

    48  = 8 x 6   on 1.2 x 0.6 m (48 x 24 grid)
    120 = 12 x 10 on 1.8 x 1.0 m (72 x 40 grid)
    240 = 16 x 15 on 2.4 x 1.5 m (96 x 60 grid)

Each size runs in its own process (so its peak resident memory is its own): the steady-state
inverse of a uniform 150 C map and a long open-loop run with those powers (the inverse's check),
the identification experiment, the NARX fit, the save, a fresh load (file + Rust model), and a
closed loop of the NARX-MPC on that map (metrics from :func:`run_closed_loop`). The parent prints
the table, the exponents b of cost ~ N^b fitted between 48 and 240 heaters, and a log-log plot.

The fit uses the default NARX structure: the whole bank for up to 24 zones (the paper's 15), a
neighbourhood of 3 heater pitches per zone above (identification/narx/neighbourhood.py). Banks
of at least ``--large-from`` heaters (default 240) run the large-bank preset
(``config/controller.py`` ``large_bank_overrides``: the shipped Np = 20, a per-zone Kalman
filter, no fault detector; the pipeline applies it from ``LARGE_BANK_ZONES`` zones anyway), the others the
shipped settings. ``identify_cpu_s`` is the
process's CPU time for experiment + fit + save: on a shared machine it moves less than wall time;
``experiment_cpu_s`` and ``fit_cpu_s`` split it at the pipeline's progress lines, and
``step_cpu_ms_p50`` / ``step_cpu_ms_p99`` are the CPU time of each controller step (the wall step
times are an upper bound under load). ``load_avg`` is the 1-minute load average at the start and
end of each size. ``--reuse`` keeps a size's earlier identification (``hN/model.json`` and its
figures in ``hN/row.json`` under ``--out``) and reruns only the load and the closed loop, so a
controller change is measured on the very same models.

    PYTHONPATH=python python benchmarks/scale.py                      # 15 48 120 240
    PYTHONPATH=python python benchmarks/scale.py --sizes 15,48 --samples 4000
    PYTHONPATH=python python benchmarks/scale.py --sizes 48,120,240 --out D --reuse   # closed loops again
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from thermorust.config.controller import LARGE_BANK_ZONES, large_bank_overrides

ROOT = Path(__file__).resolve().parents[1]
BANKS = {48: (8, 6), 120: (12, 10), 240: (16, 15)}  # heaters: (cols, rows)
REF_C = 150.0
#: the large-bank controller preset (forced from --large-from heaters); the shipped settings below
LARGE_BANK: dict[str, Any] = large_bank_overrides(LARGE_BANK_ZONES)
OPEN_LOOP_S = 6000.0
#: the sparse radiative coupling of the 48..240 banks (``solver.coupling_radius_m``): exact view
#: factors within 0.375 m of each heater face, the far field per tile; zones within 0.05 C of the
#: dense coupling over the identification experiment (benchmarks/sim_scale.py, RESULTS.md section 20)
COUPLING_RADIUS_M = 0.375


def bank_config(n: int) -> Any:
    from thermorust.config.plant import PlantConfig

    base = PlantConfig.default()
    if n == 15:
        return base
    if n not in BANKS:
        raise ValueError(f"heaters = {n}; allowed: 15, {', '.join(map(str, BANKS))}")
    cols, rows = BANKS[n]
    return base.replace(
        sheet={"length_x_m": 0.15 * cols, "width_y_m": 0.1 * rows, "nx": 6 * cols, "ny": 4 * rows},
        heaters={"rows": rows, "cols": cols, "pitch_x_m": 0.15, "pitch_y_m": 0.1, "face_x_m": 0.122, "face_y_m": 0.06},
        zones={"rows": rows, "cols": cols},
        solver={"coupling_radius_m": COUPLING_RADIUS_M},
    )


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kB


def identify_size(
    n: int, cfg: Any, samples: int, out: Path, identify: Any, steady_state_powers: Any, plant_cls: Any
) -> dict[str, Any]:
    """Steady state, its open-loop check, identification experiment + fit + save of one size."""
    res: dict[str, Any] = {"heaters": n, "samples": samples, "elements": cfg.sheet.nx * cfg.sheet.ny}
    res["load_avg_identify_start"] = os.getloadavg()[0]
    ref = np.full(n, REF_C)
    t0 = time.perf_counter()
    p_ss = steady_state_powers(cfg, ref)
    res["steady_s"] = time.perf_counter() - t0
    res["steady_powers_w"] = [float(p_ss.min()), float(p_ss.max())]
    with plant_cls(cfg, seed=0) as plant:
        plant.apply(p_ss)
        plant.advance(OPEN_LOOP_S)
        res["steady_vs_open_loop_c"] = float(np.max(np.abs(plant.zone_temperatures() - ref)))
    res["rss_before_identify_mb"] = _rss_mb()

    lines: list[tuple[str, float]] = []  # (progress line, process CPU time when it was said)
    t0 = time.perf_counter()
    c0 = time.process_time()
    ident = identify(cfg, samples, 0, out, say=lambda ln: lines.append((ln, time.process_time())))
    res["identify_total_s"] = time.perf_counter() - t0
    res["identify_cpu_s"] = time.process_time() - c0  # this process's CPU: less load-dependent
    c_exp = c0
    for ln, c in lines:  # "identification experiment ... in X s", "NARX fit in Y s"
        if "experiment" in ln:
            res["experiment_s"] = float(ln.rsplit(" in ", 1)[1].split()[0])
            res["experiment_cpu_s"] = c - c0
            c_exp = c
        if "NARX fit" in ln:
            res["fit_s"] = float(ln.rsplit(" in ", 1)[1].split()[0])
            res["fit_cpu_s"] = c - c_exp  # includes the dataset write (small)
    res["save_s"] = res["identify_total_s"] - res.get("experiment_s", 0.0) - res.get("fit_s", 0.0)
    res["peak_rss_identify_fit_save_mb"] = _rss_mb()
    res["model_mb"] = ident.model_path.stat().st_size / 1e6
    res["regressors"] = ident.model.n_regressors
    res["parameters"] = ident.model.n_parameters
    res["neighbourhood"] = ident.model.fit_info.get("neighbourhood")
    res["load_avg_identify_end"] = os.getloadavg()[0]
    return res


def one(n: int, samples: int, closed_loop_s: float, out: Path, large_from: int, reuse: bool = False) -> dict[str, Any]:
    from thermorust.config.scenario import Scenario
    from thermorust.experiments.closed_loop import run_closed_loop
    from thermorust.experiments.pipeline import identify, narx_mpc_for
    from thermorust.identification.narx import NarxModel
    from thermorust.plant.simulated import SimulatedPlant, steady_state_powers
    from thermorust.store.run_store import RunStore

    cfg = bank_config(n)
    ref = np.full(n, REF_C)
    row_path = out / "row.json"
    if reuse and row_path.exists() and (out / "model.json").exists():
        res = {k: v for k, v in json.loads(row_path.read_text()).items() if k in IDENTIFY_KEYS}
        res["reused_identification"] = True
    else:
        res = identify_size(n, cfg, samples, out, identify, steady_state_powers, SimulatedPlant)
        row_path.write_text(json.dumps(res))
    res["load_avg_start"] = os.getloadavg()[0]

    t0 = time.perf_counter()
    model = NarxModel.load(out / "model.json")
    res["load_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    model.to_rust()
    res["load_rust_s"] = time.perf_counter() - t0

    sc = Scenario(name=f"scale{n}", reference_c=tuple(ref.tolist()), duration_s=closed_loop_s, seed=1)
    with tempfile.TemporaryDirectory() as tmp:
        store = RunStore(Path(tmp) / "runs.sqlite")
        with SimulatedPlant(cfg, seed=1) as plant:
            overrides = LARGE_BANK if n >= large_from else None
            res["controller_overrides"] = overrides
            ctl = narx_mpc_for(sc, plant, model, out / "model.json", overrides)
            step_cpu: list[float] = []
            ctl_step = ctl.step

            def timed_step(y: Any, r: Any) -> Any:
                c = time.process_time()
                out_step = ctl_step(y, r)
                step_cpu.append(1e3 * (time.process_time() - c))
                return out_step

            ctl.step = timed_step  # type: ignore[method-assign]  # CPU time of each controller step
            t0, c0 = time.perf_counter(), time.process_time()
            run = run_closed_loop(plant, ctl, sc, store)
            res["closed_loop_wall_s"] = time.perf_counter() - t0
            res["closed_loop_cpu_s"] = time.process_time() - c0
    res["step_cpu_ms_p50"] = float(np.percentile(step_cpu, 50)) if step_cpu else None
    res["step_cpu_ms_p99"] = float(np.percentile(step_cpu, 99)) if step_cpu else None
    m = run.metrics
    res.update(
        status=run.status,
        step_ms_p50=m.get("step_ms_p50"),
        step_ms_p99=m.get("step_ms_p99"),
        avg_error_after_1000s=m.get("avg_error_after_1000s"),
        max_overshoot=m.get("max_overshoot"),
        fallback_steps=m.get("fallback_steps"),
    )
    res["peak_rss_mb"] = _rss_mb()
    res["load_avg_end"] = os.getloadavg()[0]
    return res


#: the identification figures a --reuse run carries over from the size's row.json
IDENTIFY_KEYS = (
    "heaters",
    "samples",
    "elements",
    "steady_s",
    "steady_powers_w",
    "steady_vs_open_loop_c",
    "rss_before_identify_mb",
    "identify_total_s",
    "identify_cpu_s",
    "experiment_s",
    "experiment_cpu_s",
    "fit_s",
    "fit_cpu_s",
    "save_s",
    "peak_rss_identify_fit_save_mb",
    "model_mb",
    "regressors",
    "parameters",
    "neighbourhood",
    "load_avg_identify_start",
    "load_avg_identify_end",
)


COLUMNS = [
    ("steady_s", "steady s"),
    ("experiment_s", "exper. s"),
    ("fit_s", "fit s"),
    ("save_s", "save s"),
    ("peak_rss_identify_fit_save_mb", "peak MB"),
    ("model_mb", "model MB"),
    ("parameters", "params"),
    ("load_s", "load s"),
    ("step_ms_p50", "step p50 ms"),
    ("step_ms_p99", "step p99 ms"),
    ("step_cpu_ms_p50", "step CPU p50"),
    ("step_cpu_ms_p99", "step CPU p99"),
    ("avg_error_after_1000s", "avg err C"),
    ("max_overshoot", "overshoot C"),
    ("steady_vs_open_loop_c", "ss vs OL C"),
]
FIT = [
    "experiment_s",
    "experiment_cpu_s",
    "fit_s",
    "fit_cpu_s",
    "identify_cpu_s",
    "peak_rss_identify_fit_save_mb",
    "model_mb",
    "parameters",
    "load_s",
    "step_ms_p50",
    "step_cpu_ms_p50",
    "steady_s",
]


def exponents(rows: list[dict[str, Any]]) -> dict[str, float]:
    """b of cost ~ N^b by least squares on log-log, over the sizes >= 48 that ran."""
    big = [r for r in rows if r["heaters"] >= 48]
    out = {}
    for key in FIT:
        pts = [(r["heaters"], r[key]) for r in big if r.get(key) and r[key] > 0]
        if len(pts) >= 2:
            x, y = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
            out[key] = float(np.polyfit(x, y, 1)[0])
    return out


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 5))
    n = np.array([r["heaters"] for r in rows], dtype=float)
    for key, label in COLUMNS[:9]:
        y = np.array([r.get(key) or np.nan for r in rows], dtype=float)
        ax.loglog(n, y, "o-", label=label)
    ax.loglog(n, n / n[0] * 0.1, "k:", label="~N (reference slope)")
    ax.set_xlabel("heaters (= zones)")
    ax.set_ylabel("cost (units per legend)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="15,48,120,240", help="comma-separated heater counts (15, 48, 120, 240)")
    ap.add_argument("--samples", type=int, default=12000, help="identification samples per size")
    ap.add_argument("--closed-loop-s", type=float, default=1500.0, help="closed-loop duration (s)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "out" / "scale")
    ap.add_argument(
        "--large-from", type=int, default=240, help="banks of at least this many heaters run the large-bank formulation"
    )
    ap.add_argument(
        "--reuse", action="store_true", help="keep each size's earlier model and identification figures (--out)"
    )
    ap.add_argument("--one", type=int, help=argparse.SUPPRESS)  # child: one size, JSON on stdout
    a = ap.parse_args()
    if a.one is not None:
        out = a.out / f"h{a.one}"
        out.mkdir(parents=True, exist_ok=True)
        print(json.dumps(one(a.one, a.samples, a.closed_loop_s, out, a.large_from, a.reuse)))
        return
    sizes = [int(s) for s in a.sizes.split(",")]
    for s in sizes:
        bank_config(s)  # refuses unknown sizes before anything runs
    a.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for n in sizes:
        cmd = [sys.executable, __file__, "--one", str(n), "--samples", str(a.samples)]
        cmd += ["--closed-loop-s", str(a.closed_loop_s), "--out", str(a.out), "--large-from", str(a.large_from)]
        cmd += ["--reuse"] if a.reuse else []
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if proc.returncode != 0:
            print(f"{n} heaters FAILED:\n{proc.stderr[-3000:]}", file=sys.stderr)
            continue
        rows.append(json.loads(proc.stdout.strip().splitlines()[-1]))
        print(json.dumps(rows[-1]), flush=True)
    (a.out / "scale.json").write_text(json.dumps({"rows": rows, "exponents": exponents(rows)}, indent=1))
    print("\n" + "heaters " + " ".join(f"{h:>12}" for _, h in COLUMNS))
    for r in rows:
        cells = [f"{r.get(k):12.3g}" if isinstance(r.get(k), float) else f"{r.get(k)!s:>12}" for k, _ in COLUMNS]
        print(f"{r['heaters']:7d} " + " ".join(cells))
    print("\nfitted exponents b (cost ~ N^b, 48..240 heaters):")
    for k, b in exponents(rows).items():
        print(f"  {k:32s} {b:5.2f}")
    if rows:
        plot(rows, a.out / "scale_loglog.png")
        print(f"\nplot: {a.out / 'scale_loglog.png'}")


if __name__ == "__main__":
    main()
