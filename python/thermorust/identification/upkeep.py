"""Model upkeep from stored closed-loop runs: their samples are input/output data too.

* :func:`run_dataset` turns a stored run into a :class:`Dataset` (zone temperatures measured at
  k Ts before the powers of sample k act, the store's convention and the datasets').
* :func:`residual_drift` scores the model's one-step residuals y(t) - F(X_t) on each run, in run
  order, and fits a straight line through each zone's residual RMSE over the runs: a slope that
  stands out against the scatter says the plant has moved away from the model (ageing heaters,
  another material) before the closed loop shows it.
* :func:`refit` fits a new model on identification experiments plus stored runs; re-validate it
  with :func:`thermorust.identification.coverage.validate_experiments`.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

import numpy as np

from thermorust.identification.dataset import Dataset
from thermorust.identification.domain import domain_of
from thermorust.identification.narx import FitOptions, NarxModel, fit_narx


def run_dataset(store: Any, run_id: int) -> Dataset:
    """The stored run as a dataset (its samples in order; a run too short for the model's lags is
    rejected by the fit or the residual computation, naming it)."""
    run = store.load_run(run_id)
    info = run.info
    return Dataset(
        inputs_w=np.asarray(run.powers_w, dtype=np.float64),
        outputs_c=np.asarray(run.temperatures_c, dtype=np.float64),
        sample_time_s=float(info["sample_time_s"]),
        plant_config_json=json.dumps(info.get("plant_config") or {}),
        excitation_json=json.dumps({"kind": "closed_loop_run", "run_id": run_id, "scenario": info["scenario_name"]}),
    )


def one_step_residuals(model: NarxModel, dataset: Dataset) -> np.ndarray:
    """y(t) - F(X_t) from measured regressors: (N - max_lag, Z) deg C."""
    if dataset.n_samples <= model.max_lag:
        raise ValueError(f"dataset has {dataset.n_samples} samples; need more than max_lag = {model.max_lag}")
    x, y = model.build_regressors(dataset.outputs_c, dataset.inputs_w)
    return np.asarray(y - model.predict(x))


def residual_drift(model: NarxModel, store: Any, run_ids: Sequence[int]) -> dict[str, Any]:
    """Per run: one-step residual RMSE and mean per zone, share of steps outside the validity
    domain; over the runs: per-zone least-squares slope of the RMSE (deg C per run) and its
    standard error. Runs shorter than the model's lags are skipped and listed."""
    if not run_ids:
        raise ValueError("run_ids is empty; give at least one stored run")
    dom = domain_of(model)
    rows, skipped = [], []
    for rid in run_ids:
        ds = run_dataset(store, rid)
        if ds.n_samples <= model.max_lag + 1:
            skipped.append(int(rid))
            continue
        res = one_step_residuals(model, ds)
        x, _ = model.build_regressors(ds.outputs_c, ds.inputs_w)
        row: dict[str, Any] = {
            "run_id": int(rid),
            "scenario": store.run_info(rid)["scenario_name"],
            "n_residuals": int(res.shape[0]),
            "rmse_c": np.sqrt(np.mean(res**2, axis=0)).tolist(),
            "mean_c": res.mean(axis=0).tolist(),
        }
        row["rmse_worst_c"] = float(max(row["rmse_c"]))
        if dom is not None:
            row["extrapolated_share"] = float(np.mean(np.asarray(dom.distance(x)) > 0))
        rows.append(row)
    out: dict[str, Any] = {"runs": rows, "skipped_runs": skipped}
    if len(rows) >= 3:
        idx = np.arange(len(rows), dtype=np.float64)
        rmse = np.array([r["rmse_c"] for r in rows])  # (runs, Z)
        a = np.column_stack([np.ones_like(idx), idx])
        coef, *_ = np.linalg.lstsq(a, rmse, rcond=None)
        fit = a @ coef
        dof = len(rows) - 2
        s2 = np.sum((rmse - fit) ** 2, axis=0) / dof
        se = np.sqrt(s2 / np.sum((idx - idx.mean()) ** 2))
        slope = coef[1]
        # |t| > 3: a trend well outside the run-to-run scatter
        t = np.divide(slope, se, out=np.full_like(slope, np.inf), where=se > 0)
        out["drift"] = {
            "rmse_slope_c_per_run": slope.tolist(),
            "rmse_slope_stderr": se.tolist(),
            "zones_drifting": [int(j + 1) for j in np.flatnonzero((slope > 0) & (np.abs(t) > 3.0))],
        }
    else:
        out["drift"] = None  # a slope needs at least three runs
    return out


def refit(datasets: Sequence[Dataset], options: FitOptions | None = None) -> NarxModel:
    """A new model from identification experiments and/or stored runs (each its own experiment)."""
    # closed-loop runs are short: train on all of each, the runs themselves re-validate it
    opts = options or FitOptions(train_fraction=1.0)
    return fit_narx(list(datasets), opts)


def format_drift(result: dict[str, Any]) -> str:
    lines = [f"{'run':>5} {'scenario':<20} {'samples':>7} {'worst rmse C':>12} {'extrap.':>8}"]
    for r in result["runs"]:
        ex = r.get("extrapolated_share")
        lines.append(
            f"{r['run_id']:>5} {r['scenario'][:20]:<20} {r['n_residuals']:>7} {r['rmse_worst_c']:>12.4f} "
            f"{'n/a' if ex is None else format(100 * ex, '.1f') + ' %':>8}"
        )
    d = result["drift"]
    if d is None:
        lines.append("drift: needs at least three runs")
    else:
        worst = int(np.argmax(np.abs(d["rmse_slope_c_per_run"])))
        lines.append(
            f"drift: largest RMSE slope {d['rmse_slope_c_per_run'][worst]:+.4f} C/run (zone {worst + 1}, "
            f"std. error {d['rmse_slope_stderr'][worst]:.4f}); zones drifting: {d['zones_drifting'] or 'none'}"
        )
    if result["skipped_runs"]:
        lines.append(f"skipped (too short): {result['skipped_runs']}")
    return "\n".join(lines)
