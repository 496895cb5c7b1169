"""The virtual rig against the simulator: ``thermorust run paper-lab-refs --model M --rig virtual``
(60x) and the same scenario on SimulatedPlant (same seed, same plant configuration): the rig
run's wall time (goal < 60 s) and the differences of the metrics (goal within 0.3 C), with the
machine's load average (``os.getloadavg()``) before and after each run.

usage: PYTHONPATH=python python benchmarks/rig_virtual.py [--model M] [--rig virtual] [--runs 1] [--out DIR]
Without --model a linear model is identified on the simulator first (1500 samples, seed 0).
Needs the rig extra.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

KEYS = ("avg_error_after_1000s", "max_error_after_1000s", "max_overshoot")


def load() -> str:
    return "/".join(f"{x:.2f}" for x in os.getloadavg())


def cli(*args: str) -> tuple[float, str, str]:
    """Wall time of one ``thermorust`` command, and the load average before and after it."""
    before = load()
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-c", "import sys; from thermorust.cli import main; sys.exit(main())", *args],
        capture_output=True,
        text=True,
    )
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"thermorust {' '.join(args)} failed ({proc.returncode}):\n{proc.stderr}")
    return wall, before, load()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", help="a model.json (default: identify a linear one on the simulator)")
    ap.add_argument("--rig", default="virtual", help="virtual, or a virtual rig TOML")
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--out", help="directory for the runs (default: a temporary one)")
    a = ap.parse_args()
    out = Path(a.out or tempfile.mkdtemp(prefix="rig_virtual_"))
    out.mkdir(parents=True, exist_ok=True)
    model = a.model
    if model is None:
        from thermorust.config.plant import PlantConfig
        from thermorust.experiments import pipeline

        model = str(pipeline.identify(PlantConfig.default(), 1500, 0, out / "model", linear=True).model_path)
    common = ("run", "paper-lab-refs", "--model", model, "--no-progress")
    wall, l0, l1 = cli(*common, "--store", str(out / "sim.sqlite"), "--out", str(out / "sim"))
    print(f"simulator: {wall:.1f} s wall (load {l0} -> {l1})")
    sim = json.loads((out / "sim" / "metrics.json").read_text())
    print(f"{'run':>4} {'wall s':>7} {'load before -> after':>32} " + " ".join(f"{k:>28}" for k in KEYS))
    for i in range(a.runs):
        d = out / f"rig{i}"
        wall, l0, l1 = cli(*common, "--rig", a.rig, "--store", str(out / f"rig{i}.sqlite"), "--out", str(d))
        rig = json.loads((d / "metrics.json").read_text())
        assert rig["n_samples"] == sim["n_samples"], (rig["n_samples"], sim["n_samples"])
        cells = [f"{rig[k]:.3f} vs {sim[k]:.3f} ({rig[k] - sim[k]:+.3f})" for k in KEYS]
        print(f"{i:>4} {wall:>7.1f} {l0 + ' -> ' + l1:>32} " + " ".join(f"{c:>28}" for c in cells))
    print(f"status {rig['status']}, {rig['n_samples']} samples; runs in {out}")


if __name__ == "__main__":
    main()
