"""Run reports: ``report.md`` with the metrics beside the paper's NARX-MPC column, and figures.

The metrics are recomputed from the samples in the run store, so a report never disagrees with
the log it describes.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from thermorust.graphics import save_run_figures
from thermorust.metrics import METRIC_KEYS, PAPER_NARX_MPC, TARGETS, compute_metrics
from thermorust.store import RunData, RunStore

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


def metrics_table(metrics: dict[str, Any]) -> str:
    lines = [
        "| metric | this run | paper NARX-MPC (sim, Table III) | target | met |",
        "|---|---|---|---|---|",
    ]
    for key in METRIC_KEYS:
        label, unit = _LABELS[key]
        name = f"{label} [{unit}]" if unit else label
        paper = f"{PAPER_NARX_MPC[key]:g}" if key in PAPER_NARX_MPC else ""
        target = f"\u2264 {TARGETS[key]:g}" if key in TARGETS else ""
        lines.append(f"| {name} | {_fmt(metrics.get(key))} | {paper} | {target} | {_met(key, metrics.get(key))} |")
    return "\n".join(lines)


def _validation_section(validation: dict[str, Any]) -> list[str]:
    """A compact view of the NARX validation result (whatever keys it carries)."""
    out = ["## Model validation", ""]
    table = _fit_table(validation)
    if table:
        out += table
    else:
        out += ["```json", json.dumps(validation, indent=1, default=str)[:4000], "```"]
    return out + [""]


def _fit_table(validation: dict[str, Any]) -> list[str]:
    """Mean over zones of each per-horizon fit list found in the validation dict."""
    rows = []
    for key, value in validation.items():
        if not isinstance(value, dict):
            continue
        cells = []
        for horizon, per_zone in value.items():
            if isinstance(per_zone, list) and per_zone and all(isinstance(v, (int, float)) for v in per_zone):
                cells.append((str(horizon), sum(per_zone) / len(per_zone), per_zone[0]))
        if cells:
            rows.append((key, cells))
    if not rows:
        return []
    out: list[str] = []
    for key, cells in rows:
        out += [f"**{key}** (mean over zones; zone 1 in brackets)", "",
                "| N | " + " | ".join(h for h, _, _ in cells) + " |",
                "|---|" + "---|" * len(cells),
                "| fit [%] | " + " | ".join(f"{m:.2f} ({z1:.2f})" for _, m, z1 in cells) + " |", ""]
    return out


def write_report(
    store: RunStore,
    run_id: int,
    out_dir: str | Path,
    validation: dict[str, Any] | None = None,
    p_max_w: float = 500.0,
) -> Path:
    """Figures + ``report.md`` for one stored run; returns the report path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    run = store.load_run(run_id)
    metrics = run_metrics(run)
    figures = save_run_figures(run, out, p_max_w=p_max_w, settling_time_s=metrics["settling_time_s"])
    info = run.info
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
        "## Metrics",
        "",
        "Recomputed from the stored samples. Errors are r - T over all zones; \"after 1000 s\" uses every",
        "sample with t >= 1000 s; settling is the first time after which every zone stays within",
        "\u00b110 \u00b0C. The paper's step time (90 ms) was measured on the authors' setup; ours is the wall",
        "time of one controller step (linearize + condense + QP solve), monotonic clock, this machine.",
        "",
        metrics_table(metrics),
        "",
    ]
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
    fallbacks = [int(k) for k, f in zip(run.k, run.fallback) if f]
    if fallbacks:
        lines += ["## Fallback steps", "", f"Samples where the fallback input was applied: {fallbacks[:50]}", ""]
    path = out / "report.md"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path
