"""Closed-loop performance metrics of the paper (section VI-B; docs/design.md section 5).

With e_i(t) = r_i - T_i(t) over zones i and samples t:

- ``avg_error_after_1000s``: mean |e_i(t)| over all zones and samples with t >= 1000 s
- ``max_error_after_1000s``: max |e_i(t)| over the same set
- ``max_overshoot``: max over zones and all samples of max(0, T_i(t) - r_i)
- ``settling_time_s``: the first sample time after which every zone stays within +-10 C
- ``step_ms_mean/p50/p99``: wall time of one controller step (linearize + build + solve)
- ``fallback_steps``: steps where the controller applied its fallback input

Metrics that a run cannot define (a run shorter than 1000 s, a run that never settles) are
``None`` (``null`` in JSON), never a made-up number.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

METRIC_KEYS = (
    "avg_error_after_1000s",
    "max_error_after_1000s",
    "max_overshoot",
    "settling_time_s",
    "step_ms_mean",
    "step_ms_p50",
    "step_ms_p99",
    "fallback_steps",
)

# The paper's NARX-MPC column, simulator, nominal plant (Table III).
PAPER_NARX_MPC = {
    "avg_error_after_1000s": 0.7,
    "max_error_after_1000s": 1.4,
    "max_overshoot": 2.0,
    "settling_time_s": 560.0,
    "step_ms_mean": 90.0,
}
# This project's acceptance targets for paper-sim on the nominal plant.
TARGETS = {
    "avg_error_after_1000s": 0.35,
    "max_error_after_1000s": 1.0,
    "max_overshoot": 1.0,
    "settling_time_s": 450.0,
    "step_ms_mean": 1.0,
    "fallback_steps": 0,
}


def late_mask(time_s: npt.ArrayLike, after_s: float = 1000.0) -> npt.NDArray[np.bool_]:
    """Samples counted as "after 1000 s": t >= after_s, with 1 us of slack because a plant clock
    that sums 6 s steps may land a hair below 1000. The metrics and the zoom figure both use it."""
    return np.asarray(time_s, dtype=np.float64) >= after_s - 1e-6


def settling_time(time_s: npt.ArrayLike, error: npt.ArrayLike, band: float = 10.0) -> float | None:
    """First time after which every zone's |error| stays <= band until the end of the run.

    ``error`` is [N, Z] (or [N]). Returns None when the last sample is outside the band.
    """
    t = np.asarray(time_s, dtype=np.float64)
    e = np.abs(np.asarray(error, dtype=np.float64))
    if e.ndim == 1:
        e = e[:, None]
    if e.shape[0] != t.shape[0]:
        raise ValueError(f"error has {e.shape[0]} samples but time_s has {t.shape[0]}")
    if t.size == 0:
        return None
    inside = np.all(e <= band, axis=1)
    if not inside[-1]:
        return None
    outside = np.flatnonzero(~inside)
    first = 0 if outside.size == 0 else int(outside[-1]) + 1
    return float(t[first])


def compute_metrics(
    time_s: npt.ArrayLike,
    temperatures_c: npt.ArrayLike,
    reference_c: npt.ArrayLike,
    step_time_s: npt.ArrayLike | None = None,
    fallback: npt.ArrayLike | None = None,
    *,
    after_s: float = 1000.0,
    band_c: float = 10.0,
) -> dict[str, Any]:
    """The metrics above from one run's samples.

    ``temperatures_c`` is [N, Z]; ``reference_c`` is [Z] (constant) or [N, Z]; ``step_time_s``
    and ``fallback`` are [N] (missing -> the step metrics are None / 0).
    """
    t = np.asarray(time_s, dtype=np.float64)
    y = np.asarray(temperatures_c, dtype=np.float64)
    if t.ndim != 1:
        raise ValueError(f"time_s must be 1-D, got shape {t.shape}")
    if y.ndim != 2 or y.shape[0] != t.shape[0]:
        raise ValueError(f"temperatures_c must be [N={t.shape[0]}, Z], got shape {y.shape}")
    r = np.asarray(reference_c, dtype=np.float64)
    if r.ndim == 1:
        if r.shape[0] != y.shape[1]:
            raise ValueError(f"reference_c has {r.shape[0]} zones, temperatures_c has {y.shape[1]}")
        r = np.broadcast_to(r, y.shape)
    elif r.shape != y.shape:
        raise ValueError(f"reference_c must be [Z] or [N, Z] = {y.shape}, got {r.shape}")
    if not (np.all(np.isfinite(y)) and np.all(np.isfinite(r)) and np.all(np.isfinite(t))):
        raise ValueError("time_s, temperatures_c and reference_c must be finite")
    err = r - y
    late = late_mask(t, after_s)
    out: dict[str, Any] = {}
    if np.any(late):
        out["avg_error_after_1000s"] = float(np.mean(np.abs(err[late])))
        out["max_error_after_1000s"] = float(np.max(np.abs(err[late])))
    else:
        out["avg_error_after_1000s"] = None
        out["max_error_after_1000s"] = None
    out["max_overshoot"] = float(np.max(np.maximum(0.0, -err))) if err.size else None
    out["settling_time_s"] = settling_time(t, err, band_c)
    if step_time_s is not None and np.asarray(step_time_s).size:
        ms = np.asarray(step_time_s, dtype=np.float64) * 1e3
        out["step_ms_mean"] = float(np.mean(ms))
        out["step_ms_p50"] = float(np.percentile(ms, 50))
        out["step_ms_p99"] = float(np.percentile(ms, 99))
    else:
        out["step_ms_mean"] = out["step_ms_p50"] = out["step_ms_p99"] = None
    out["fallback_steps"] = int(np.count_nonzero(np.asarray(fallback, dtype=bool))) if fallback is not None else 0
    return out


def write_metrics(metrics: dict[str, Any], path: str | Path) -> Path:
    """``metrics.json``: the keys of METRIC_KEYS first, any extra (run id, scenario) after."""
    path = Path(path)
    ordered = {k: metrics.get(k) for k in METRIC_KEYS}
    ordered.update({k: v for k, v in metrics.items() if k not in ordered})
    for k, v in ordered.items():
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"metric {k} = {v} is not finite")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(ordered, indent=2) + "\n", encoding="utf-8")
    return path


def read_metrics(path: str | Path) -> dict[str, Any]:
    return json.loads(Path(path).read_text(encoding="utf-8"))
