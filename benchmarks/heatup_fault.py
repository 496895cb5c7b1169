"""The heat-up fault test on the physics model (control/heatup_fault.py): replays and its cost.

    PYTHONPATH=python python benchmarks/heatup_fault.py --model M [--cost]

(``--model`` from ``thermorust demo --out D`` or ``thermorust identify``.) Records 300 s closed
loops of the NARX-MPC with ``fault_detection = false`` (so no flag changes the loop): paper-sim,
weak-heater, dead-heater, eight corners of the paper-robustness sweep (h_top 2.5 / 10 with gap
0.13 / 0.17 m, and with absorptivity 0.7 / 0.9) and the lab-like plant (lab-like-lab-refs), then
replays each through :class:`HeatupFaultTest` twice: on the plant's own configuration (what the
pipeline gives it) and on the nominal configuration (a plant that is not the configured one).
Per run: flags with their time and loss, the common loss, the largest theta of a healthy heater
over the run (the scenario's faulty heater left out), the share of the residual the flagged
heater explains, and the CPU time per active update. ``--cost`` adds the side by side in the loop:
paper-sim, 1500 s, ``fault_heatup`` on / off alternating (4 each, one process): the thread CPU of
each controller step (the test's first 26 steps and the rest), the wall step mean, and the thread
CPU inside the test.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from thermorust.config.plant import PlantConfig
from thermorust.control.heatup_fault import HeatupFaultTest
from thermorust.control.mpc.narx_mpc import NarxMpcController
from thermorust.experiments import pipeline
from thermorust.identification.narx import NarxModel
from thermorust.store.run_store import RunStore

CELLS = {
    "h2.5 d0.13": (2.5, 0.13, 0.8),
    "h2.5 d0.17": (2.5, 0.17, 0.8),
    "h10 d0.13": (10.0, 0.13, 0.8),
    "h10 d0.17": (10.0, 0.17, 0.8),
    "h2.5 a0.7": (2.5, 0.15, 0.7),
    "h2.5 a0.9": (2.5, 0.15, 0.9),
    "h10 a0.7": (10.0, 0.15, 0.7),
    "h10 a0.9": (10.0, 0.15, 0.9),
}
FAULTY = {"weak-heater": 7, "dead-heater": 8}


def _record(model: NarxModel, path: str, store: RunStore) -> dict[str, tuple[Any, PlantConfig]]:
    runs: dict[str, tuple[Any, PlantConfig]] = {}
    jobs = [(n, n) for n in ("paper-sim", "weak-heater", "dead-heater")]
    jobs += [(f"sweep {k}", "paper-sim") for k in CELLS]
    jobs.append(("lab-like-lab-refs", "lab-like-lab-refs"))
    for label, name in jobs:
        sc = pipeline.load_scenario_for_run(name).with_overrides(duration_s=300.0)
        cfg = None
        if label.startswith("sweep "):
            h, d, a = CELLS[label[6:]]
            cfg = PlantConfig.default().replace(
                environment={"h_top_w_m2k": h, "h_bot_w_m2k": h / 5.0}, heaters={"gap_m": d}, sheet={"absorptivity": a}
            )
        r = pipeline.run_scenario(sc, model, path, store, config=cfg, overrides={"fault_detection": False})
        own = cfg or (PlantConfig.preset("lab-like") if name.startswith("lab-like") else PlantConfig.default())
        runs[label] = (store.load_run(r.run_id), own)
    return runs


def _replay(run: Any, cfg: PlantConfig, faulty: int | None = None) -> dict[str, Any]:
    test = HeatupFaultTest(cfg)
    y, u = run.temperatures_c, run.powers_w
    test.reset(y[0])
    flags: dict[int, tuple[float, float]] = {}
    healthy = -np.inf
    cpu, n = 0.0, 0
    explained: list[float] = []
    for k in range(y.shape[0]):
        if not test.active:
            break
        c0 = time.process_time()
        new = test.update(y[k], u[k - 1] if k else np.zeros(u.shape[1]))
        cpu += time.process_time() - c0
        n += 1
        for j in new:
            flags[j + 1] = (float(run.time_s[k]), float(test.loss[j]))
            explained.append(test.explained)
        others = [j for j in range(u.shape[1]) if j + 1 not in flags and j + 1 != faulty]
        healthy = max(healthy, float(np.max(test.loss[others])))
    return {
        "flags": flags,
        "common": test.common,
        "healthy": healthy,
        "explained": explained,
        "cpu_ms": 1e3 * cpu / max(n, 1),
    }


def _cost(model: NarxModel, path: str, out: Path, runs: int = 4) -> None:
    """In one process, ``fault_heatup`` on / off alternating: thread CPU of every controller step
    (split at the test's 25 samples) and inside the test itself."""
    sc = pipeline.load_scenario_for_run("paper-sim")
    steps: list[list[float]] = []  # thread CPU per controller step, per run
    inside: list[float] = []  # thread CPU inside HeatupFaultTest.update, per run
    plain_update, plain_step = HeatupFaultTest.update, NarxMpcController.step

    def timed_update(self: HeatupFaultTest, *a: Any, **kw: Any) -> frozenset[int]:
        c0 = time.thread_time()
        try:
            return plain_update(self, *a, **kw)
        finally:
            inside[-1] += time.thread_time() - c0

    def timed_step(self: NarxMpcController, *a: Any, **kw: Any) -> Any:
        c0 = time.thread_time()
        try:
            return plain_step(self, *a, **kw)
        finally:
            steps[-1].append(time.thread_time() - c0)

    HeatupFaultTest.update = timed_update  # type: ignore[method-assign]  # instrumented for this measure only
    NarxMpcController.step = timed_step  # type: ignore[method-assign]
    rows: dict[bool, list[tuple[float, float, float, float]]] = {True: [], False: []}
    try:
        with RunStore(out / "cost.sqlite") as store:
            for i in range(2 * runs):
                on = i % 2 == 0
                inside.append(0.0)
                steps.append([])
                r = pipeline.run_scenario(sc, model, path, store, overrides={"fault_heatup": on})
                c = 1e3 * np.asarray(steps[-1])
                wall = 1e3 * float(np.mean(store.load_run(r.run_id).step_time_s))
                rows[on].append((float(c[:26].mean()), float(c[26:].mean()), float(c.mean()), wall))
    finally:
        HeatupFaultTest.update, NarxMpcController.step = plain_update, plain_step  # type: ignore[method-assign]
    for on in (True, False):
        a = np.asarray(rows[on])
        cols = [f"{a[:, k].min():.2f}-{a[:, k].max():.2f}" for k in range(4)]
        print(
            f"paper-sim 1500 s, fault_heatup {'on ' if on else 'off'} ({runs} runs): controller step thread CPU, "
            f"first 26 steps {cols[0]} ms, later {cols[1]} ms, whole run {cols[2]} ms; wall step mean {cols[3]} ms"
        )
    on_runs = inside[::2]
    print(
        f"thread CPU inside the heat-up test per run: {', '.join(f'{1e3 * v:.1f}' for v in on_runs)} ms "
        f"= {1e3 * float(np.median(on_runs)) / sc.n_steps:.3f} ms per step of {sc.n_steps} (median)"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--model", required=True)
    ap.add_argument("--cost", action="store_true")
    args = ap.parse_args()
    model = NarxModel.load(args.model)
    out = Path(tempfile.mkdtemp(prefix="heatup_fault_"))
    with RunStore(out / "runs.sqlite") as store:
        runs = _record(model, args.model, store)
    print(
        "run | configuration | flags (heater: time s, loss) | common loss | max healthy theta | "
        "explained share at the flag | CPU/update ms"
    )
    for label, (run, own) in runs.items():
        for which, cfg in (("own", own), ("nominal", PlantConfig.default())):
            if which == "nominal" and label in ("paper-sim", *FAULTY):
                continue  # the same configuration
            r = _replay(run, cfg, FAULTY.get(label))
            fl = ", ".join(f"{j}: {t:.0f} s, {v:.3f}" for j, (t, v) in r["flags"].items()) or "-"
            ex = ", ".join(f"{v:.2f}" for v in r["explained"]) or "-"
            cols = f"{r['common']:+.3f} | {r['healthy']:+.3f} | {ex} | {r['cpu_ms']:.3f}"
            print(f"{label} | {which} | {fl} | {cols}")
    if args.cost:
        _cost(model, args.model, out)


if __name__ == "__main__":
    main()
