"""Metrics of a run over its timeline: per phase, whole sheet, energy, input smoothness, faults.

The paper's definitions stay in :mod:`thermorust.analysis.metrics`; this module adds what a
scenario with events needs, from the stored samples only:

- **phases**: phase i runs from the i-th reference change (phase 0 from t = 0) to the next. Within
  it, against the map of each sample: ``max_overshoot`` (max of T - r, >= 0), ``settling_1c_s`` and
  ``settling_10c_s`` (from the phase start, the first time after which every zone stays within
  +-1 C, +-10 C until the phase ends; None if it never does: a +-10 C band would call a 20 C step
  settled halfway), ``avg_error`` and ``max_error`` over the phase's samples after it settled
  within 1 C (None if it never did);
- **whole sheet** (signals of :mod:`thermorust.analysis.sheet`): the largest excess of any part of
  the sheet over its zone's map, and the spreads within and across zones after 1000 s;
- **energy**: sum of the applied powers times the sample time (each command is held one period);
- **smoothness**: mean |u_k - u_{k-1}| per heater per step over the steps with t_{k-1} >= 1000 s;
- **faults**: when each heater was first flagged, refused frames, samples the controller bridged.

Samples without a valid frame (``frame_valid`` = 0) are left out of the temperature metrics:
their logged temperatures are the controller's estimate, not a measurement.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from thermorust.analysis.metrics import late_mask, settling_time
from thermorust.store.run_store import RunData

FloatArray = npt.NDArray[np.float64]


def phase_starts(run: RunData) -> list[float]:
    """Phase start times of a stored run: its scenario's reference changes inside the run."""
    from thermorust.config.scenario import Scenario

    data = run.info.get("scenario") or {}
    try:
        starts = Scenario.from_dict(data).timeline.phase_starts()
    except (ValueError, TypeError, KeyError):
        starts = [0.0]  # an old or foreign scenario record: one phase
    end = float(run.time_s[-1]) if run.n_samples else 0.0
    return [t for t in starts if t <= end + 1e-9]


def _valid(run: RunData) -> npt.NDArray[np.bool_]:
    fv = run.signals.get("frame_valid")
    if fv is None:
        return np.ones(run.n_samples, dtype=bool)
    return np.asarray(np.nan_to_num(fv, nan=1.0) > 0.5)


def phase_metrics(run: RunData) -> list[dict[str, Any]]:
    t, y, r = run.time_s, run.temperatures_c, run.reference_c
    valid = _valid(run)
    starts = phase_starts(run)
    out = []
    for i, t0 in enumerate(starts):
        t1 = starts[i + 1] if i + 1 < len(starts) else np.inf
        m = (t >= t0 - 1e-6) & (t < t1 - 1e-6) & valid
        if not np.any(m):
            continue
        err = r[m] - y[m]
        tt = t[m] - t0
        s1 = settling_time(tt, err, 1.0)
        s10 = settling_time(tt, err, 10.0)
        after = tt >= (s1 if s1 is not None else np.inf)
        out.append(
            {
                "phase": i,
                "start_s": float(t0),
                "end_s": float(t[m][-1]),
                "reference_c": r[m][-1].tolist(),
                "max_overshoot": float(np.max(np.maximum(0.0, -err))),
                "settling_1c_s": s1,
                "settling_10c_s": s10,
                "avg_error_settled": float(np.mean(np.abs(err[after]))) if np.any(after) else None,
                "max_error_settled": float(np.max(np.abs(err[after]))) if np.any(after) else None,
            }
        )
    return out


def smoothness(run: RunData, after_s: float = 1000.0) -> float | None:
    """Mean |du| per heater per step (W) over the steps that start at t >= after_s."""
    if run.n_samples < 2:
        return None
    du = np.abs(np.diff(run.powers_w, axis=0))
    m = late_mask(run.time_s[:-1], after_s)
    return float(np.mean(du[m])) if np.any(m) else None


def energy_kwh(run: RunData) -> float:
    """Energy the heaters were commanded over the run (each sample's command held one period)."""
    if run.n_samples < 2:
        return 0.0
    dt = np.diff(run.time_s)
    return float(np.sum(run.powers_w[:-1].sum(axis=1) * dt) / 3.6e6)


def sheet_metrics(run: RunData, after_s: float = 1000.0) -> dict[str, Any]:
    # the same keys for every run (None without a sheet field, e.g. the rig): metrics compare key by key
    out: dict[str, Any] = {
        "sheet_max_overshoot": None,
        "sheet_zone_range_after_1000s": None,
        "sheet_zone_spread_after_1000s": None,
    }
    ex = run.signals.get("sheet_max_excess_c")
    if ex is None or not np.any(np.isfinite(ex)):
        return out
    out["sheet_max_overshoot"] = float(max(0.0, np.nanmax(ex)))
    late = late_mask(run.time_s, after_s)
    for key in ("sheet_zone_range_c", "sheet_zone_spread_c"):
        v = run.signals.get(key)
        if v is not None and np.any(np.isfinite(v[late])):
            out[f"{key.removesuffix('_c')}_after_1000s"] = float(np.nanmean(v[late]))
    return out


def fault_metrics(run: RunData) -> dict[str, Any]:
    out: dict[str, Any] = {}
    valid = _valid(run)
    out["frames_refused"] = int(np.count_nonzero(~valid))
    meas = run.signals.get("measured")
    if meas is not None:
        out["samples_bridged"] = int(np.count_nonzero(np.nan_to_num(meas, nan=1.0) < 0.5))
    flags = run.signals.get("heater_fault")
    if flags is not None:
        first = {}
        f = np.nan_to_num(flags, nan=0.0) > 0.5
        for j in range(f.shape[1]):
            hit = np.flatnonzero(f[:, j])
            if hit.size:
                first[str(j + 1)] = float(run.time_s[hit[0]])
        out["heater_flags"] = first  # heater number -> first time flagged, s
    gov = run.signals.get("governed_c")
    if gov is not None:
        moved = np.flatnonzero(np.any(np.abs(np.nan_to_num(gov - run.reference_c)) > 1e-9, axis=1))
        if moved.size:  # the reference governor retargeted: the map the QP tracked from then on
            late = late_mask(run.time_s, 1000.0) & np.all(np.isfinite(gov), axis=1)
            out["retarget"] = {
                "first_s": float(run.time_s[moved[0]]),
                "governed_c": gov[-1].tolist(),
                "max_error_vs_governed_after_1000s": (
                    np.max(np.abs(gov[late] - run.temperatures_c[late]), axis=0).tolist() if late.any() else None
                ),
            }
    return out


def timeline_metrics(run: RunData) -> dict[str, Any]:
    """Everything above, for metrics.json."""
    return {
        "mean_abs_du_after_1000s_w": smoothness(run),
        "energy_kwh": energy_kwh(run),
        **sheet_metrics(run),
        **fault_metrics(run),
        "phases": phase_metrics(run),
    }


def _events(run: RunData) -> list[dict[str, Any]]:
    ev = (run.info.get("scenario") or {}).get("events") or []
    return [e for e in ev if isinstance(e, dict)]


def timeline_figure(run: RunData, path: Any) -> Any:
    """Zone temperatures against the (time-varying) reference, and the heater powers, with the
    scenario's events and the fault flags marked."""
    from thermorust.analysis.graphics import plt

    fig, (ax, bx) = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True, constrained_layout=True)
    t = run.time_s
    cmap = plt.get_cmap("tab20")
    for z in range(run.temperatures_c.shape[1]):
        ax.plot(t, run.temperatures_c[:, z], color=cmap(z % 20), lw=0.9)
        ax.plot(t, run.reference_c[:, z], color=cmap(z % 20), lw=0.7, ls="--")
    for h in range(run.powers_w.shape[1]):
        bx.plot(t, run.powers_w[:, h], color=cmap(h % 20), lw=0.7)
    colors = {"reference": "k", "ambient": "tab:blue", "heater": "tab:red", "camera": "tab:purple"}
    for e in _events(run):
        kind = str(e.get("kind"))
        for a in (ax, bx):
            a.axvline(float(e.get("t_s", 0.0)), color=colors.get(kind, "0.5"), ls=":", lw=1.0)
        ax.annotate(kind, (float(e.get("t_s", 0.0)), ax.get_ylim()[1]), fontsize=7, rotation=90, va="top")
    for heater, tf in fault_metrics(run).get("heater_flags", {}).items():
        bx.axvline(tf, color="tab:red", lw=1.2)
        bx.annotate(f"heater {heater} flagged", (tf, bx.get_ylim()[1]), fontsize=7, rotation=90, va="top")
    valid = _valid(run)
    if np.any(~valid):
        ax.plot(
            t[~valid],
            np.full(np.count_nonzero(~valid), np.nanmin(run.temperatures_c)),
            "x",
            color="tab:purple",
            ms=4,
            label="frame refused",
        )
        ax.legend(loc="lower right", fontsize=8)
    ax.set_ylabel("zone T (solid), reference (dashed) [\u00b0C]")
    bx.set_ylabel("heater power [W]")
    bx.set_xlabel("time [s]")
    ax.set_title("Timeline: events (dotted), fault flags (solid red)")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _f(v: Any, nd: int = 2) -> str:
    return "n/a" if v is None else (f"{v:.{nd}f}" if isinstance(v, float) else str(v))


def timeline_section(run: RunData, metrics: dict[str, Any], out_dir: Any) -> list[str]:
    """The report's "Timeline" section (markdown lines), with its figure written to out_dir."""
    from pathlib import Path

    lines = ["## Timeline", ""]
    events = _events(run)
    if events:
        lines += ["| t [s] | event |", "|---|---|"]
        for e in events:
            desc = ", ".join(f"{k} = {v}" for k, v in e.items() if k not in ("t_s", "kind"))
            lines.append(f"| {float(e['t_s']):g} | {e['kind']}: {desc} |")
        lines.append("")
    phases = metrics.get("phases") or []
    if phases:
        lines += [
            "Per phase (from each reference change; overshoot against the new map, settling within \u00b11 \u00b0C):",
            "",
            "| phase | from [s] | max overshoot [\u00b0C] | settling \u00b11 \u00b0C [s] "
            "| settling \u00b110 \u00b0C [s] "
            "| avg / max error once settled [\u00b0C] | reachable |",
            "|---|---|---|---|---|---|---|",
        ]
        reach = metrics.get("reachability")
        if not isinstance(reach, list):  # "not checked: why"
            lines += [f"Reachability {reach}", ""] if reach else []
            reach = []
        for p in phases:
            rr = next((x for x in reach if abs(x.get("start_s", -1) - p["start_s"]) < 1e-6), None)
            ok = "n/a" if rr is None else ("yes" if rr["plant"]["reachable"] else "no")
            lines.append(
                f"| {p['phase']} | {p['start_s']:g} | {_f(p['max_overshoot'])} | {_f(p['settling_1c_s'], 0)} "
                f"| {_f(p['settling_10c_s'], 0)} | {_f(p['avg_error_settled'])} / {_f(p['max_error_settled'])} | {ok} |"
            )
        lines.append("")
        for rr in reach:
            lines.append(f"- reachability from {rr['start_s']:g} s (plant as run): {rr['plant']['summary']}")
        lines.append("")
    lines += [
        "| whole run | value |",
        "|---|---|",
        f"| max overshoot of any part of the sheet [\u00b0C] | {_f(metrics.get('sheet_max_overshoot'))} |",
        f"| spread within zones after 1000 s (mean of the largest range) [\u00b0C] "
        f"| {_f(metrics.get('sheet_zone_range_after_1000s'))} |",
        f"| spread across zones after 1000 s (mean) [\u00b0C] | {_f(metrics.get('sheet_zone_spread_after_1000s'))} |",
        f"| energy [kWh] | {_f(metrics.get('energy_kwh'), 3)} |",
        f"| input smoothness: mean abs du per heater per step after 1000 s [W] "
        f"| {_f(metrics.get('mean_abs_du_after_1000s_w'))} |",
        f"| frames refused / samples bridged | {metrics.get('frames_refused', 0)} "
        f"/ {metrics.get('samples_bridged', 'n/a')} |",
        f"| heaters flagged (first time, s) | {metrics.get('heater_flags') or 'none'} |",
    ]
    rt = metrics.get("retarget")
    if rt:
        gaps = np.asarray(rt["governed_c"]) - run.reference_c[-1]
        far = ", ".join(f"zone {i + 1} ({g:+.2f} \u00b0C)" for i, g in enumerate(gaps) if abs(g) > 0.05) or "none"
        lines.append(
            f"| retargeted to the nearest reachable map at [s] / its zones off the reference "
            f"| {rt['first_s']:g} / {far} |"
        )
    lines += [
        "",
    ]
    fig = timeline_figure(run, Path(out_dir) / "timeline.png")
    lines += ["![timeline](timeline.png)", ""]
    del fig
    return lines
