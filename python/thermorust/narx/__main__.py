"""Identification from the shell (the experiment -> dataset -> model file -> validation chain).

    python -m thermorust.narx generate --out exp0.npz [--seed 0] [--samples 20000]
    python -m thermorust.narx fit exp0.npz [exp1.npz ...] --out model.json [--linear]
    python -m thermorust.narx validate model.json exp0.npz --out-dir validation/
"""
from __future__ import annotations

import argparse
import json

from thermorust.dataset import generate_dataset, load_datasets
from thermorust.excitation import prbs_staircase
from thermorust.narx import FitOptions, NarxModel, WaveletOptions, fit_narx
from thermorust.validation import validate, write_validation


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m thermorust.narx", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    g = sub.add_parser("generate", help="run the PRBS staircase on the nominal simulator")
    g.add_argument("--out", required=True)
    g.add_argument("--seed", type=int, default=0, help="excitation and camera-noise seed")
    g.add_argument("--samples", type=int, default=None, help="default: the full staircase (20000)")
    f = sub.add_parser("fit", help="fit a NARX model on one or several experiments")
    f.add_argument("datasets", nargs="+")
    f.add_argument("--out", required=True)
    f.add_argument("--linear", action="store_true", help="linear ARX (no wavelet network)")
    f.add_argument("--lags", type=int, nargs=2, default=(2, 2), metavar=("NA", "NB"))
    f.add_argument("--units", type=int, default=WaveletOptions.max_units)
    f.add_argument("--nonlinear-dims", type=int, default=WaveletOptions.nonlinear_dims)
    f.add_argument("--refine", type=int, default=0, help="least-squares refinement evaluations per zone")
    v = sub.add_parser("validate", help="N-step and residual validation on the last 25 %%")
    v.add_argument("model")
    v.add_argument("dataset")
    v.add_argument("--out-dir", required=True)
    a = ap.parse_args(argv)
    if a.cmd == "generate":
        from thermorust.config import PlantConfig
        from thermorust.simulator import SimulatedPlant

        plant = SimulatedPlant(PlantConfig.default(), seed=a.seed)
        ds = generate_dataset(plant, prbs_staircase(plant.n_heaters, seed=a.seed, n_samples=a.samples),
                              plant_seed=a.seed)
        ds.save(a.out)
        print(f"{a.out}: {ds.n_samples} samples, {ds.n_zones} zones")
    elif a.cmd == "fit":
        opts = FitOptions(output_lags=a.lags[0], input_lags=a.lags[1], nonlinear=not a.linear,
                          wavelet=WaveletOptions(max_units=a.units, nonlinear_dims=a.nonlinear_dims),
                          refine_iterations=a.refine)
        m = fit_narx(load_datasets(a.datasets), opts)
        m.save(a.out)
        print(f"{a.out}: fitted in {m.fit_info['fit_seconds']:.1f} s, units per zone "
              f"{[z['units'] for z in m.fit_info['zones']]}")
    else:
        m = NarxModel.load(a.model)
        (ds,) = load_datasets([a.dataset])
        r = validate(m, ds)
        paths = write_validation(r, a.out_dir)
        print(json.dumps(r["summary"], indent=1))
        print("written:", ", ".join(str(p) for p in paths.values()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
