"""The demo model validated on experiments of other kinds and seeds (issue 18), side by side.

Identifies the demo model (default excitation, 12000 samples, seed 0) unless ``--model`` is
given, generates the paper's staircase of seed 5 (20000 samples), random levels of seed 7 (12000)
and a full-range PRBS of seed 9 (12000, band 0..500 W, 120 s clock), and prints each one's ranges,
its share of regressors outside the validity domain and the worst-zone N-step fits:

    python benchmarks/validity.py --out /tmp/validity
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from thermorust.config.plant import PlantConfig
from thermorust.experiments.pipeline import DEMO_SAMPLES, identify, validate_on
from thermorust.identification.dataset import generate_dataset
from thermorust.identification.excitation import prbs_staircase, random_levels, staircase_for_length
from thermorust.identification.narx import NarxModel
from thermorust.plant.simulated import SimulatedPlant


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", help="model file (default: identify the demo model into OUT/model)")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    out = Path(args.out)
    config = PlantConfig.default()
    t0 = time.perf_counter()
    if args.model:
        model = NarxModel.load(args.model)
        datasets, names = [], []
    else:
        ident = identify(config, DEMO_SAMPLES, 0, out / "model")
        model, datasets, names = ident.model, [ident.dataset], ["own tail"]
    plans = {
        "staircase seed 5": (5, lambda h: staircase_for_length(h, 20000, 5)),
        "random levels seed 7": (7, lambda h: random_levels(h, 12000, 7)),
        "full-range PRBS seed 9": (
            9,
            lambda h: prbs_staircase(h, band_w=500, rise_w=0, lo_max_w=0, min_hold_s=120, seed=9, n_samples=12000),
        ),
    }
    for name, (seed, make) in plans.items():
        with SimulatedPlant(config, seed=seed) as plant:
            datasets.append(generate_dataset(plant, make(plant.n_heaters)))
        names.append(name)
    v = validate_on(model, datasets, [n.replace(" ", "_") for n in names], out / "validation")
    print(v.table_text)
    print(f"{time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
