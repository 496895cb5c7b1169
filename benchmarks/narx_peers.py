"""Side-by-side identification benchmark on one dataset and one train/test split (75 / 25 %):

* thermorust wavelet-network NARX (default FitOptions),
* thermorust linear ARX (same class, nonlinearity off),
* SysIdentPy FROLS polynomial NARX, degree 2, one MISO model per zone (own output lags 1..2,
  all heater powers lags 1..2), least squares, AIC order selection among up to --frols-terms terms,

each scored by the same :func:`thermorust.identification.validation.validate` (N-step-ahead, paper measure and
MATLAB fit), plus the cost of one evaluate + linearize of the wavelet model in numpy and Rust.

    python benchmarks/narx_peers.py --dataset data.npz --json peers.json
    python benchmarks/narx_peers.py --samples 20000        # generate on the nominal simulator
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import numpy as np

from thermorust.identification.dataset import Dataset
from thermorust.identification.narx import FitOptions, NarxModel, fit_narx
from thermorust.identification.validation import validate

HORIZONS = (1, 10, 30, 50, 80, 100)


class PolyMisoNarx:
    """SysIdentPy FROLS models, one per zone, simulated jointly in numpy (batched N-step)."""

    def __init__(
        self,
        n_zones: int,
        n_heaters: int,
        terms: list[np.ndarray],
        theta: list[np.ndarray],
        y_off: np.ndarray,
        y_sc: np.ndarray,
        u_off: np.ndarray,
        u_sc: np.ndarray,
    ) -> None:
        self.n_zones, self.n_heaters = n_zones, n_heaters
        self.max_lag = 2
        self.terms, self.theta = terms, theta
        self.y_off, self.y_sc, self.u_off, self.u_sc = y_off, y_sc, u_off, u_sc

    @staticmethod
    def fit(ds: Dataset, train_fraction: float = 0.75, n_info_values: int = 10) -> PolyMisoNarx:
        from sysidentpy.basis_function import Polynomial
        from sysidentpy.model_structure_selection import FROLS
        from sysidentpy.parameter_estimation import LeastSquares

        k = int(np.floor(train_fraction * ds.n_samples))
        y, u = ds.outputs_c[:k], ds.inputs_w[:k]
        y_off, y_sc = y.mean(0), y.std(0)
        u_off, u_sc = u.mean(0), u.std(0)
        u_sc = np.where(u_sc > 0, u_sc, 1.0)
        us = (u - u_off) / u_sc
        terms, theta = [], []
        for j in range(ds.n_zones):
            m = FROLS(
                ylag=2,
                xlag=[[1, 2]] * ds.n_heaters,
                basis_function=Polynomial(degree=2),
                estimator=LeastSquares(),
                order_selection=True,
                n_info_values=n_info_values,
                info_criteria="aic",
            )
            m.fit(X=us, y=((y[:, j] - y_off[j]) / y_sc[j])[:, None])
            terms.append(np.asarray(m.final_model))
            theta.append(np.asarray(m.theta).ravel())
            print(f"  FROLS zone {j + 1}: {terms[-1].shape[0]} terms", flush=True)
        return PolyMisoNarx(ds.n_zones, ds.n_heaters, terms, theta, y_off, y_sc, u_off, u_sc)

    def _factor(self, code: int, ys: list[np.ndarray], us: list[np.ndarray], j: int) -> np.ndarray | float:
        if code == 0:
            return 1.0
        var, lag = divmod(int(code), 1000)
        return ys[lag - 1][:, j] if var == 1 else us[lag - 1][:, var - 2]

    def simulate_batch(self, y_init: np.ndarray, u: np.ndarray) -> np.ndarray:
        b, n = u.shape[0], u.shape[1]
        ys_all = (np.concatenate([y_init, np.zeros((b, n - 2, self.n_zones))], axis=1) - self.y_off) / self.y_sc
        us_all = (u - self.u_off) / self.u_sc
        for k in range(2, n):
            ys = [ys_all[:, k - 1], ys_all[:, k - 2]]
            us = [us_all[:, k - 1], us_all[:, k - 2]]
            for j in range(self.n_zones):
                acc = np.zeros(b)
                for row, th in zip(self.terms[j], self.theta[j], strict=False):
                    val: np.ndarray | float = th
                    for code in row:
                        val = val * self._factor(code, ys, us, j)
                    acc = acc + val
                ys_all[:, k, j] = acc
        return ys_all * self.y_sc + self.y_off


def table(name: str, r: dict[str, Any], fit_s: float) -> str:
    lines = [f"{name}  (fit {fit_s:.1f} s)", "   N | paper min  paper mean | MATLAB min  MATLAB mean"]
    for h in map(str, r["horizons"]):
        s = r["summary"][h]
        lines.append(
            f"{h:>4} | {s['paper_fit_min']:9.2f}  {s['paper_fit_mean']:10.2f} | "
            f"{s['matlab_fit_min']:10.2f}  {s['matlab_fit_mean']:11.2f}"
        )
    return "\n".join(lines)


def eval_cost(model: NarxModel, x: np.ndarray, reps: int = 300) -> dict[str, float]:
    rust = model.to_rust()
    t = time.perf_counter()
    for _ in range(reps):
        model.linearize(x)
    t_np = (time.perf_counter() - t) / reps
    t = time.perf_counter()
    for _ in range(reps):
        rust.linearize(x)
    t_rs = (time.perf_counter() - t) / reps
    return {"numpy_linearize_us": t_np * 1e6, "rust_linearize_us": t_rs * 1e6, "ratio_numpy_over_rust": t_np / t_rs}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", help="dataset .npz; default: generate on the nominal simulator")
    ap.add_argument("--samples", type=int, default=20000, help="samples to generate when no --dataset")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--skip-sysidentpy", action="store_true")
    ap.add_argument(
        "--frols-terms",
        type=int,
        default=10,
        help="SysIdentPy n_info_values: most terms tried per zone (AIC picks among them); "
        "FROLS cost grows fast with it (~25 s per zone at 10 on 15000 samples)",
    )
    ap.add_argument("--json", help="write all results to this file")
    a = ap.parse_args(argv)
    if a.dataset:
        ds = Dataset.load(a.dataset)
    else:
        from thermorust.config.plant import PlantConfig
        from thermorust.identification.dataset import generate_dataset
        from thermorust.identification.excitation import prbs_staircase
        from thermorust.plant.simulated import SimulatedPlant

        plant = SimulatedPlant(PlantConfig.default(), seed=a.seed)
        ds = generate_dataset(plant, prbs_staircase(plant.n_heaters, seed=a.seed, n_samples=a.samples))
    print(f"dataset: {ds.n_samples} samples, {ds.n_zones} zones, {ds.n_heaters} heaters; test = last 25 %")
    out: dict[str, Any] = {"n_samples": ds.n_samples}
    for name, opts in (("wavelet NARX", FitOptions()), ("linear ARX", FitOptions(nonlinear=False))):
        t = time.perf_counter()
        m = fit_narx(ds, opts)
        fit_s = time.perf_counter() - t
        r = validate(m, ds, HORIZONS)
        print(table(name, r, fit_s), "\n")
        out[name] = {
            "fit_seconds": fit_s,
            "summary": r["summary"],
            "n_step": r["n_step"],
            "units": [z["units"] for z in m.fit_info["zones"]],
        }
        if name == "wavelet NARX":
            x, _ = m.build_regressors(ds.outputs_c, ds.inputs_w)
            cost = eval_cost(m, x[len(x) // 2])
            out["eval_cost"] = cost
            print(
                "one evaluate + jacobian + linearize: numpy {numpy_linearize_us:.1f} us, "
                "Rust {rust_linearize_us:.1f} us "
                "(numpy / Rust = {ratio_numpy_over_rust:.1f}x; Rust time includes the Python call)\n".format(**cost)
            )
    if not a.skip_sysidentpy:
        t = time.perf_counter()
        pm = PolyMisoNarx.fit(ds, n_info_values=a.frols_terms)
        fit_s = time.perf_counter() - t
        r = validate(pm, ds, HORIZONS)
        print(table("SysIdentPy FROLS polynomial NARX (degree 2, MISO per zone)", r, fit_s), "\n")
        out["sysidentpy FROLS"] = {
            "fit_seconds": fit_s,
            "summary": r["summary"],
            "n_step": r["n_step"],
            "terms": [int(t.shape[0]) for t in pm.terms],
        }
    if a.json:
        with open(a.json, "w", encoding="utf-8") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
