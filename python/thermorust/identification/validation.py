"""Validation of an identified NARX model on the held-out tail of an experiment (paper V-A).

* N-step-ahead prediction: from the measured outputs just before each start, the model runs
  N steps on the measured inputs with its own outputs fed back; every test sample is scored at
  every horizon for which its whole history lies inside the test segment.
* Per zone, both measures: the paper's 100 (1 - RMSE / (max - min)) and MATLAB's ``compare``
  fit 100 (1 - |y - yhat| / |y - mean y|).
* Residual analysis as MATLAB ``resid``: autocorrelation of the one-step residuals and their
  cross-correlation with each input over lags -25..25, 99 % bands (+-2.58 / sqrt(N) for the
  autocorrelation; +-2.58 sqrt(sum_k r_e(k) r_u(k) / N) for the cross-correlation, the variance
  of a sample cross-correlation of two independent series), and the share of lags inside.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
Z99 = 2.5758293035489004  # two-sided 99 % normal quantile
DEFAULT_HORIZONS = (1, 10, 30, 50, 80, 100)


def paper_fit(y: FloatArray, yhat: FloatArray) -> FloatArray:
    """100 (1 - RMSE / (max - min)) per column."""
    rmse = np.sqrt(np.mean((y - yhat) ** 2, axis=0))
    span = np.ptp(y, axis=0)
    return 100.0 * (1.0 - rmse / np.where(span > 0, span, np.nan))


def matlab_fit(y: FloatArray, yhat: FloatArray) -> FloatArray:
    """100 (1 - |y - yhat| / |y - mean(y)|) per column (MATLAB compare / goodnessOfFit NRMSE)."""
    num = np.linalg.norm(y - yhat, axis=0)
    den = np.linalg.norm(y - y.mean(axis=0), axis=0)
    return 100.0 * (1.0 - num / np.where(den > 0, den, np.nan))


def n_step_predictions(
    model: Any, y: FloatArray, u: FloatArray, n_max: int, w_before: FloatArray | None = None
) -> FloatArray:
    """P[s, k] = prediction of y[m + s + k] made k+1 steps ahead from measured y[s .. s+m-1].

    Shape (S, n_max, Z) with S = len(y) - m; predictions past the end of the data are NaN.
    A model with heater filters starts each window from the filter state of the measured inputs
    (``w_before``: the state before u[0], default 0 W).
    """
    m = model.max_lag
    n = y.shape[0]
    starts = n - m
    pad = np.concatenate([u, np.repeat(u[-1:], n_max, axis=0)])
    y0 = np.stack([y[s : s + m] for s in range(starts)])
    u_b = np.stack([pad[s : s + m + n_max] for s in range(starts)])
    w0 = None
    if getattr(model, "n_filters", 0):
        w_seq = model.filter_states(u, w_before)
        first = np.zeros(w_seq.shape[1]) if w_before is None else np.asarray(w_before, dtype=np.float64)
        w0 = np.vstack([first[None], w_seq[: starts - 1]])  # state before u[s] for every start s
    sim = (model.simulate_batch(y0, u_b, w0) if w0 is not None else model.simulate_batch(y0, u_b))[:, m:]
    idx = np.arange(starts)[:, None] + m + np.arange(n_max)[None, :]
    sim[idx >= n] = np.nan
    return sim


def correlation(a: FloatArray, b: FloatArray, max_lag: int) -> FloatArray:
    """r(tau) = sum_t a(t) b(t - tau) / sqrt(sum a^2 sum b^2), tau = -max_lag..max_lag (means removed)."""
    a = a - a.mean()
    b = b - b.mean()
    n = a.shape[0]
    den = np.sqrt(np.dot(a, a) * np.dot(b, b))
    out = np.empty(2 * max_lag + 1)
    for i, tau in enumerate(range(-max_lag, max_lag + 1)):
        if tau >= 0:
            out[i] = np.dot(a[tau:], b[: n - tau])
        else:
            out[i] = np.dot(a[: n + tau], b[-tau:])
    return out / den if den > 0 else np.zeros_like(out)


def validate(
    model: Any,
    dataset: Any,
    horizons: Sequence[int] = DEFAULT_HORIZONS,
    *,
    test_fraction: float = 0.25,
    max_lag: int = 25,
) -> dict[str, Any]:
    """Score ``model`` on the last ``test_fraction`` of ``dataset`` (1: all of it, for an experiment
    the model was not fitted on); see the module docstring.

    Returns a JSON-ready dict plus ``series`` (numpy arrays for the figures, not written to JSON).
    """
    hz = sorted({int(h) for h in horizons})
    if not hz or hz[0] < 1:
        raise ValueError(f"horizons = {list(horizons)}; need integers >= 1")
    if not 0.0 < test_fraction <= 1.0:
        raise ValueError(f"test_fraction = {test_fraction}; must be in (0, 1] (1: the whole experiment)")
    y_all = np.asarray(dataset.outputs_c, dtype=np.float64)
    u_all = np.asarray(dataset.inputs_w, dtype=np.float64)
    if y_all.shape[1] != model.n_zones or u_all.shape[1] != model.n_heaters:
        raise ValueError(
            f"dataset has {y_all.shape[1]} zones / {u_all.shape[1]} heaters; "
            f"the model {model.n_zones} / {model.n_heaters}"
        )
    k0 = int(np.floor((1.0 - test_fraction) * y_all.shape[0]))
    y, u = y_all[k0:], u_all[k0:]
    m = model.max_lag
    if y.shape[0] <= m + hz[-1]:
        raise ValueError(f"test segment has {y.shape[0]} samples; need more than max_lag + {hz[-1]}")
    # heater filters: their state at the test start comes from the measured inputs before it
    w_before = model.filter_states(u_all[:k0])[-1] if getattr(model, "n_filters", 0) else None
    pred = n_step_predictions(model, y, u, hz[-1], w_before)
    per_h: dict[str, Any] = {}
    for h in hz:
        # start s predicts target t = m + s + h - 1 from measured y[s .. s+m-1]: all inside the test segment
        yh = pred[:, h - 1]
        t = np.arange(pred.shape[0]) + m + h - 1
        ok = t < y.shape[0]
        yt, yp = y[t[ok]], yh[ok]
        per_h[str(h)] = {
            "paper_fit": paper_fit(yt, yp).tolist(),
            "matlab_fit": matlab_fit(yt, yp).tolist(),
            "rmse_c": np.sqrt(np.mean((yt - yp) ** 2, axis=0)).tolist(),
            "n_samples": int(ok.sum()),
        }
    one = pred[:, 0]
    y1 = y[m:]
    resid = y1 - one
    n_res = resid.shape[0]
    z, nh = model.n_zones, model.n_heaters
    auto = np.stack([correlation(resid[:, j], resid[:, j], max_lag) for j in range(z)])
    auto_band = Z99 / np.sqrt(n_res)
    lag0 = max_lag
    auto_inside = np.abs(np.delete(auto, lag0, axis=1)) <= auto_band
    u1 = u[m:]
    cross = np.zeros((z, nh, 2 * max_lag + 1))
    cross_band = np.zeros((z, nh))
    for h in range(nh):
        au = correlation(u1[:, h], u1[:, h], max_lag)
        for j in range(z):
            cross[j, h] = correlation(resid[:, j], u1[:, h], max_lag)
            cross_band[j, h] = Z99 * np.sqrt(max(float(np.dot(auto[j], au)), 0.0) / n_res)
    cross_inside = np.abs(cross) <= cross_band[:, :, None]
    summary = {
        h: {
            "paper_fit_min": float(np.min(per_h[str(h)]["paper_fit"])),
            "paper_fit_mean": float(np.mean(per_h[str(h)]["paper_fit"])),
            "matlab_fit_min": float(np.min(per_h[str(h)]["matlab_fit"])),
            "matlab_fit_mean": float(np.mean(per_h[str(h)]["matlab_fit"])),
        }
        for h in map(str, hz)
    }
    return {
        "horizons": hz,
        "n_zones": z,
        "n_heaters": nh,
        "test_start_index": k0,
        "test_samples": int(y.shape[0]),
        "sample_time_s": float(dataset.sample_time_s),
        "n_step": per_h,
        "summary": summary,
        "residuals": {
            "lags": list(range(-max_lag, max_lag + 1)),
            "rmse_c": np.sqrt(np.mean(resid**2, axis=0)).tolist(),
            "autocorrelation": auto.tolist(),
            "autocorrelation_band": float(auto_band),
            "autocorrelation_share_inside": auto_inside.mean(axis=1).tolist(),
            "cross_correlation_diag": [cross[j, j % nh].tolist() for j in range(z)],
            "cross_correlation_band": cross_band.tolist(),
            "cross_correlation_share_inside": cross_inside.mean(axis=2).tolist(),
            "cross_correlation_share_inside_all": float(cross_inside.mean()),
        },
        "series": {"time_s": (np.arange(m, y.shape[0]) + k0) * float(dataset.sample_time_s), "y": y1, "yhat_1": one},
    }


def _grid(n: int) -> tuple[int, int]:
    cols = 3 if n >= 3 else n
    return -(-n // cols), cols


def write_validation(result: dict[str, Any], out_dir: str | Path) -> dict[str, Path]:
    """validation.json and the figures (PNG) into ``out_dir``; returns the written paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    js = {k: v for k, v in result.items() if k != "series"}
    paths["json"] = out / "validation.json"
    paths["json"].write_text(json.dumps(js, indent=1, allow_nan=True), encoding="utf-8")
    z = result["n_zones"]
    rows, cols = _grid(z)
    s = result.get("series")
    if s is not None:
        fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 2.3 * rows), sharex=True, squeeze=False)
        tm = s["time_s"] / 60.0
        for j in range(z):
            ax = axes[j // cols][j % cols]
            ax.plot(tm, s["y"][:, j], color="tab:blue", lw=0.8, label="data")
            ax.plot(tm, s["yhat_1"][:, j], color="tab:red", lw=0.6, label="NARX 1-step")
            ax2 = ax.twinx()
            ax2.plot(tm, s["y"][:, j] - s["yhat_1"][:, j], color="gold", lw=0.5)
            ax2.tick_params(labelsize=6)
            ax.set_title(f"zone {j + 1}", fontsize=8)
            ax.tick_params(labelsize=6)
        axes[0][0].legend(fontsize=6)
        for ax in axes.ravel()[z:]:
            ax.axis("off")
        fig.supxlabel("time [min]  (yellow: error, right axis [C])", fontsize=8)
        fig.supylabel("zone temperature [C]", fontsize=8)
        fig.tight_layout()
        paths["one_step"] = out / "one_step_prediction.png"
        fig.savefig(paths["one_step"], dpi=110)
        plt.close(fig)
    res = result["residuals"]
    lags = np.asarray(res["lags"])
    for key, name, band in (
        ("autocorrelation", "residual_autocorrelation.png", None),
        ("cross_correlation_diag", "residual_input_crosscorrelation.png", "cross"),
    ):
        fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 2.0 * rows), sharex=True, squeeze=False)
        for j in range(z):
            ax = axes[j // cols][j % cols]
            r = np.asarray(res[key][j])
            b = (
                res["autocorrelation_band"]
                if band is None
                else res["cross_correlation_band"][j][j % result["n_heaters"]]
            )
            ax.stem(lags, r, basefmt=" ", markerfmt=".")
            ax.axhspan(-b, b, color="tab:cyan", alpha=0.25)
            ax.set_title(
                f"zone {j + 1}" + ("" if band is None else f", input {j % result['n_heaters'] + 1}"), fontsize=8
            )
            ax.tick_params(labelsize=6)
        for ax in axes.ravel()[z:]:
            ax.axis("off")
        fig.supxlabel("lag [samples]", fontsize=8)
        fig.tight_layout()
        paths[key] = out / name
        fig.savefig(paths[key], dpi=110)
        plt.close(fig)
    fig, ax = plt.subplots(figsize=(5, 3.2))
    hz = result["horizons"]
    for j in range(z):
        ax.plot(hz, [result["n_step"][str(h)]["paper_fit"][j] for h in hz], marker=".", lw=0.8)
    ax.set_xlabel("prediction horizon N [samples]")
    ax.set_ylabel("100 (1 - RMSE / range)")
    fig.tight_layout()
    paths["horizon"] = out / "n_step_fit.png"
    fig.savefig(paths["horizon"], dpi=110)
    plt.close(fig)
    return paths
