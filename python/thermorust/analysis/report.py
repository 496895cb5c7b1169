"""Run reports: ``report.md`` with the metrics beside the paper's NARX-MPC column, and figures.

The metrics are recomputed from the samples in the run store, so a report never disagrees with
the log it describes.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from thermorust.analysis.graphics import save_run_figures
from thermorust.analysis.metrics import METRIC_KEYS, PAPER_NARX_MPC, TARGETS, compute_metrics
from thermorust.store.run_store import RunData, RunStore

_LABELS = {
    "avg_error_after_1000s": ("average error after 1000 s", "\u00b0C"),
    "max_error_after_1000s": ("maximum error after 1000 s", "\u00b0C"),
    "max_overshoot": ("maximum overshoot", "\u00b0C"),
    "settling_time_s": ("settling time (\u00b110 \u00b0C)", "s"),
    "step_ms_mean": ("controller step, mean", "ms"),
    "step_ms_p50": ("controller step, median", "ms"),
    "step_ms_p99": ("controller step, p99", "ms"),
    "fallback_steps": ("fallback steps", ""),
}


def run_metrics(run: RunData) -> dict[str, Any]:
    """Metrics of a stored run, from its samples."""
    return compute_metrics(run.time_s, run.temperatures_c, run.reference_c, run.step_time_s, run.fallback)


def _fmt(v: Any) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, float):
        if abs(v) >= 100:
            return f"{v:.0f}"
        return f"{v:.3g}" if abs(v) < 10 else f"{v:.1f}"
    return str(v)


def _met(key: str, v: Any) -> str:
    if key not in TARGETS:
        return ""
    if v is None:
        return "no"
    return "yes" if v <= TARGETS[key] else "no"


TARGET_SCENARIO = "paper-sim"  # the targets are defined for this scenario (nominal plant) only


def metrics_table(metrics: dict[str, Any], with_targets: bool = True) -> str:
    """The metrics beside the paper's column; the target columns only where they apply (paper-sim)."""
    head = "| metric | this run | paper NARX-MPC (sim, Table III) |"
    rule = "|---|---|---|"
    if with_targets:
        head += " target (paper-sim) | met |"
        rule += "---|---|"
    lines = [head, rule]
    for key in METRIC_KEYS:
        label, unit = _LABELS[key]
        name = f"{label} [{unit}]" if unit else label
        paper = f"{PAPER_NARX_MPC[key]:g}" if key in PAPER_NARX_MPC else ""
        row = f"| {name} | {_fmt(metrics.get(key))} | {paper} |"
        if with_targets:
            target = f"\u2264 {TARGETS[key]:g}" if key in TARGETS else ""
            row += f" {target} | {_met(key, metrics.get(key))} |"
        lines.append(row)
    return "\n".join(lines)


def run_p_max_w(info: dict[str, Any], default: float = 500.0) -> float:
    """The heater limit of a stored run: the plant's, else the controller's, else ``default``."""
    heaters = (info.get("plant_config") or {}).get("heaters") or {}
    for v in (heaters.get("p_max_w"), (info.get("controller") or {}).get("p_max_w")):
        if isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0:
            return float(v)
    return default


def _status_note(info: dict[str, Any], run: RunData) -> list[str]:
    """A warning for runs that did not complete; a "running" run in a report was killed or is live."""
    last = f"sample {int(run.k[-1])} (t = {float(run.time_s[-1]):g} s)" if run.n_samples else "no sample"
    status = info["status"]
    if status == "running":
        text = (
            f"**incomplete: the run never finished** (status still 'running', last logged {last}): the process "
            "died (e.g. SIGKILL, power loss) or is still running. Metrics cover the logged samples only."
        )
    elif status in ("failed", "interrupted"):
        text = f"**incomplete: the run {status}** after {last}. Metrics cover the logged samples only."
    else:
        return []
    return [f"> {text}", ""]


PAPER_ZONE1_FIT = {1: 98.58, 10: 97.59, 30: 94.41, 50: 91.47, 80: 87.78, 100: 85.73}


def _validation_section(validation: dict[str, Any]) -> list[str]:
    """N-step-ahead fits of the NARX validation (thermorust.identification.validation) beside the paper's zone 1."""
    out = ["## Model validation (NARX, held-out test segment)", ""]
    n_step = validation.get("n_step")
    summary = validation.get("summary")
    if isinstance(n_step, dict) and isinstance(summary, dict):
        out += [
            "| N (steps ahead) | paper fit zone 1 [%] | paper fit mean / min [%] | MATLAB fit mean / min [%] "
            "| paper's zone 1 [%] |",
            "|---|---|---|---|---|",
        ]
        for h, row in summary.items():
            z1 = n_step.get(h, {}).get("paper_fit", [None])[0]
            paper = PAPER_ZONE1_FIT.get(int(h))
            out.append(
                f"| {h} | {_fmt(z1)} | {_fmt(row.get('paper_fit_mean'))} / {_fmt(row.get('paper_fit_min'))} "
                f"| {_fmt(row.get('matlab_fit_mean'))} / {_fmt(row.get('matlab_fit_min'))} "
                f"| {'' if paper is None else paper} |"
            )
        out += ["", "Paper fit = 100 (1 - RMSE / (max - min)); MATLAB fit = 100 (1 - |y - yhat| / |y - mean y|).", ""]
        res = validation.get("residuals")
        if isinstance(res, dict):
            share = res.get("autocorrelation_share_inside")
            if isinstance(share, list) and share:
                out += [
                    f"Residual autocorrelation inside the 99 % band: {100 * sum(share) / len(share):.0f} % of "
                    f"lags (mean over zones).",
                    "",
                ]
    else:
        out += ["```json", json.dumps(validation, indent=1, default=str)[:4000], "```", ""]
    return out


def _domain_section(run: Any) -> list[str]:
    """Steps where the model ran outside its validity domain (the controller's domain_distance)."""
    dist = run.signals.get("domain_distance")
    if dist is None:
        return []
    d = np.asarray(dist, dtype=np.float64)
    known = np.isfinite(d)
    outside = known & (d > 0)
    out = ["## Model validity", ""]
    if not outside.any():
        return out + [f"Every one of {int(known.sum())} steps linearized inside the model's validity domain.", ""]
    ks = [int(k) for k in np.asarray(run.k)[outside]]
    spans: list[list[int]] = []
    for k in ks:  # contiguous runs of flagged samples, for a short list
        if spans and k == spans[-1][1] + 1:
            spans[-1][1] = k
        else:
            spans.append([k, k])
    ts = float(run.info["sample_time_s"])
    listed = ", ".join(f"{a * ts:g}-{b * ts:g} s" if b > a else f"{a * ts:g} s" for a, b in spans[:20])
    n_known = max(int(known.sum()), 1)
    return out + [
        f"**The model extrapolated** at {len(ks)} of {n_known} steps ({100 * len(ks) / n_known:.1f} %): "
        f"its linearization regressor lay outside the region the identification data covered, by up to "
        f"{float(d[outside].max()):.2f} (whitened units; `domain_distance` signal). Flagged times: {listed}"
        + (" ..." if len(spans) > 20 else "")
        + ". Predictions there are the model's guess; identify on data that covers this operating range.",
        "",
    ]


def write_report(
    store: RunStore,
    run_id: int,
    out_dir: str | Path,
    validation: dict[str, Any] | None = None,
    p_max_w: float | None = None,
    scenario_metrics: dict[str, Any] | None = None,
) -> Path:
    """Figures + ``report.md`` for one stored run; returns the report path. ``scenario_metrics``:
    the timeline metrics (analysis/phases.py, with reachability), computed here if not given."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    run = store.load_run(run_id)
    metrics = run_metrics(run)
    info = run.info
    p_max = run_p_max_w(info) if p_max_w is None else float(p_max_w)
    figures = save_run_figures(run, out, p_max_w=p_max, settling_time_s=metrics["settling_time_s"])
    with_targets = info["scenario_name"] == TARGET_SCENARIO
    scenario = info.get("scenario") or {}
    lines = [
        f"# thermorust closed-loop run {run_id}: {info['scenario_name']}",
        "",
        f"- status: **{info['status']}** ({run.n_samples} samples, sample time {info['sample_time_s']:g} s)",
        f"- plant: {info['plant_kind']}, {info['n_heaters']} heaters, {info['n_zones']} zones",
        f"- started {info['started_utc']} UTC, finished {info.get('finished_utc') or 'n/a'}",
        f"- thermorust {info['package_version']}; model `{info.get('model_path') or 'n/a'}` "
        f"(sha256 `{(info.get('model_sha256') or 'n/a')[:16]}`)",
        f"- scenario: {scenario.get('description', '')}",
        "",
        *_status_note(info, run),
        "## Metrics",
        "",
        'Recomputed from the stored samples. Errors are r - T over all zones; "after 1000 s" uses every',
        "sample with t >= 1000 s; settling is the first time after which every zone stays within",
        "\u00b110 \u00b0C. The paper's step time (90 ms) was measured on the authors' setup; ours is the wall",
        "time of one controller step (linearize + condense + QP solve), monotonic clock, this machine.",
        "",
        metrics_table(metrics, with_targets),
        "",
    ]
    if not with_targets:
        lines += [f"(The project's targets are defined for the {TARGET_SCENARIO} scenario only.)", ""]
    from thermorust.analysis.phases import timeline_metrics, timeline_section

    lines += timeline_section(run, scenario_metrics if scenario_metrics is not None else timeline_metrics(run), out)
    ctrl = info.get("controller") or {}
    if ctrl:
        lines += ["## Controller settings", "", "| setting | value |", "|---|---|"]
        lines += [f"| {k} | {v} |" for k, v in ctrl.items()]
        lines.append("")
    if validation is not None:
        lines += _validation_section(validation)
    if figures:
        lines += ["## Figures", ""]
        for name, path in figures.items():
            lines += [f"![{name}]({path.name})", ""]
    lines += _domain_section(run)
    fallbacks = [int(k) for k, f in zip(run.k, run.fallback, strict=False) if f]
    if fallbacks:
        lines += ["## Fallback steps", "", f"Samples where the fallback input was applied: {fallbacks[:50]}", ""]
    path = out / "report.md"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path
