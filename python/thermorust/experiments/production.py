"""Production cycles: a sequence of sheets on one machine, the bank hot from the last sheet.

Each cycle heats a sheet from ambient to the reference map under closed-loop control for
``heat_s`` (heating and hold; in a scenario its ``duration_s``), then unloads it; during
``unload_s`` the bank idles at ``idle_power_w`` per heater while a new sheet at ambient is
clamped (``load_sheet``); then the controller heats the next sheet. Before the first sheet the
bank can warm up at the idle power for ``warmup_s`` (a real machine's preheat: then the first
sheet meets the bank the later ones meet). The controller is reset on each new sheet with that
sheet's first reading, as a production line restarts its loop per part. Metrics are per sheet
(time from that sheet's start) and the spread across sheets.

Two entry points:

- :func:`run_production`: the loop as a library call (no store), for studies;
- :func:`run_production_scenario`: a scenario with a ``[production]`` table
  (:mod:`thermorust.config.production`), each sheet one closed loop of the ordinary runner
  (:func:`~thermorust.experiments.closed_loop.run_closed_loop`: frame guard, operator stop,
  signals) stored as its own run; :func:`write_production_outputs` writes per-sheet reports and
  the cycle's ``metrics.json`` and ``report.md``. ``thermorust run`` calls both.

The sheets of a scenario see the plant through :class:`SheetCyclePlant`: ``next_sheet()``
before each sheet's run changes the sheet (warm-up or unload, then a fresh sheet), the runner's
``reset()`` restarts the clock at 0, and ``close()`` turns every heater off at the end of a sheet
(the next ``next_sheet()`` sets the idle power). The inner plant is closed, heaters off, when
the cycle ends on any path.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from thermorust.analysis.metrics import compute_metrics, write_metrics
from thermorust.config.production import ProductionSettings
from thermorust.config.scenario import Scenario
from thermorust.control.protocol import Controller
from thermorust.errors import UserInputError, user_input
from thermorust.plant.faults import PlantWrapper
from thermorust.plant.protocol import Plant
from thermorust.store.run_store import RunStore

__all__ = [
    "ProductionResult",
    "ProductionSettings",
    "SheetCyclePlant",
    "production_spread",
    "run_production",
    "run_production_scenario",
    "write_production_outputs",
]


def _change_sheet(plant: Any, settings: ProductionSettings, first: bool) -> None:
    """Before a sheet: the warm-up (first sheet) or the unload (later ones) with the bank at the
    idle power, then a fresh sheet at ambient. No warm-up: the first sheet is the reset plant's."""
    idle = np.full(plant.n_heaters, float(settings.idle_power_w))
    seconds = settings.warmup_s if first else settings.unload_s
    if first and seconds <= 0.0:
        return
    plant.apply(idle)
    if seconds > 0.0:
        plant.advance(seconds)
    plant.load_sheet()


class SheetCyclePlant(PlantWrapper):
    """The plant one sheet of a production cycle sees (see the module docstring).

    ``inner`` must offer ``load_sheet()`` (the simulator does; on the rig an operator loads the
    sheet, which this wrapper cannot do)."""

    def __init__(self, inner: Plant, settings: ProductionSettings) -> None:
        if not callable(getattr(inner, "load_sheet", None)):
            name = type(inner).__name__
            raise ValueError(f"inner = {name} cannot load a sheet (no load_sheet()): allowed a plant that can")
        settings.check_power(inner.p_max_w)
        super().__init__(inner)
        self.settings = settings
        self.sheet = 0  # sheets started so far (1 = the first)
        self._t0 = 0.0

    @property
    def time_s(self) -> float:
        return self.inner.time_s - self._t0

    def configuration(self) -> dict[str, Any]:
        return {**super().configuration(), "production": {**self.settings.to_dict(), "sheet": self.sheet}}

    def next_sheet(self) -> None:
        """Change to the next sheet: the first resets the inner plant (and warms the bank up),
        each later one unloads the last sheet and clamps a new one."""
        if self.sheet == 0:
            self.inner.reset()
        _change_sheet(self.inner, self.settings, first=self.sheet == 0)
        self.sheet += 1
        self._t0 = self.inner.time_s

    def reset(self) -> None:
        """Restart the clock at 0 for this sheet (the runner's reset at the start of a run); the
        inner plant is reset only if no sheet has been started yet."""
        if self.sheet == 0:
            self.inner.reset()
        self._t0 = self.inner.time_s

    def close(self) -> None:
        """End of a sheet: every heater off (the inner plant stays open for the next sheet)."""
        self.inner.apply(np.zeros(self.n_heaters))

    def finish(self) -> None:
        """End of the cycle: the inner plant closed (heaters off)."""
        self.inner.close()


@dataclass
class SheetRecord:
    time_s: npt.NDArray[np.float64]
    temperatures_c: npt.NDArray[np.float64]
    powers_w: npt.NDArray[np.float64]
    metrics: dict[str, Any]


def run_production(
    plant: Any,
    controller: Controller,
    reference_c: npt.ArrayLike,
    settings: ProductionSettings,
    sample_time_s: float,
) -> tuple[list[SheetRecord], dict[str, Any]]:
    """Run the cycle on a plant with ``load_sheet()``; returns every sheet's samples and metrics,
    and the spread across sheets. Heaters are off on every exit path."""
    settings.check_power(plant.p_max_w)
    ref = np.asarray(reference_c, dtype=np.float64)
    n_steps = int(round(settings.heat_s / sample_time_s))
    records: list[SheetRecord] = []
    try:
        plant.reset()
        for sheet in range(settings.sheets):
            _change_sheet(plant, settings, first=sheet == 0)
            t0 = plant.time_s
            y = np.asarray(plant.zone_temperatures(), dtype=np.float64)
            controller.reset(y)
            ts, ys, us = [], [], []
            for k in range(n_steps + 1):
                if k > 0:
                    y = np.asarray(plant.zone_temperatures(), dtype=np.float64)
                u = np.asarray(controller.step(y, ref).u, dtype=np.float64)
                plant.apply(u)
                ts.append(plant.time_s - t0)
                ys.append(y)
                us.append(u)
                if k < n_steps:
                    plant.advance(sample_time_s)
            t_arr, y_arr = np.asarray(ts), np.asarray(ys)
            records.append(SheetRecord(t_arr, y_arr, np.asarray(us), compute_metrics(t_arr, y_arr, ref)))
    finally:
        plant.close()
    return records, production_spread([r.metrics for r in records])


def production_spread(per_sheet: list[dict[str, Any]]) -> dict[str, Any]:
    """Cycle-to-cycle figures: the worst (largest) value and the max - min of each metric across
    sheets (None for a metric some sheet lacks, e.g. a settling time when a sheet never settled)."""
    out: dict[str, Any] = {"sheets": len(per_sheet)}
    for key in ("max_overshoot", "avg_error_after_1000s", "max_error_after_1000s", "settling_time_s"):
        raw = [m.get(key) for m in per_sheet]
        vals = [float(v) for v in raw if v is not None]
        if len(vals) != len(raw) or not vals:
            out[f"{key}_spread"] = None
            out[f"{key}_worst"] = None
            continue
        out[f"{key}_spread"] = max(vals) - min(vals)
        out[f"{key}_worst"] = max(vals)
    return out


@dataclass
class ProductionResult:
    """One production scenario: a stored run per sheet, in order, and the cycle's figures."""

    scenario: Scenario
    settings: ProductionSettings
    run_ids: list[int]
    statuses: list[str]
    per_sheet: list[dict[str, Any]]
    spread: dict[str, Any]
    store_path: Path
    metrics: dict[str, Any] = field(default_factory=dict)

    @property
    def status(self) -> str:
        """completed when every sheet completed, else the first other status (the cycle stopped there)."""
        return next((s for s in self.statuses if s != "completed"), "completed")


def cycle_metrics(per_sheet: list[dict[str, Any]]) -> dict[str, Any]:
    """The cycle's paper metrics: the worst sheet's for the errors, overshoot and settling time
    (None if a sheet never settled), the mean step time and the total of fallback steps."""
    out: dict[str, Any] = {}
    for key in ("avg_error_after_1000s", "max_error_after_1000s", "max_overshoot", "settling_time_s"):
        raw = [m.get(key) for m in per_sheet]
        worst = [float(v) for v in raw if v is not None]
        out[key] = max(worst) if worst and len(worst) == len(raw) else None
    for key in ("step_ms_mean", "step_ms_p50", "step_ms_p99"):
        times = [float(m[key]) for m in per_sheet if m.get(key) is not None]
        out[key] = float(np.mean(times)) if times else None
    out["fallback_steps"] = int(sum(int(m.get("fallback_steps") or 0) for m in per_sheet))
    return out


def run_production_scenario(
    scenario: Scenario,
    model: Any,
    model_path: str | Path,
    store: RunStore,
    *,
    config: Any = None,
    overrides: dict[str, Any] | None = None,
    progress: bool = False,
    plant: Plant | None = None,
) -> ProductionResult:
    """The scenario's ``[production]`` cycle with the NARX-MPC controller on the simulator built
    from the scenario and ``config`` (or on ``plant``, which must offer ``load_sheet()``)."""
    from thermorust.experiments.closed_loop import run_closed_loop
    from thermorust.experiments.pipeline import narx_mpc_for
    from thermorust.plant.faults import scenario_plant

    settings = scenario.production
    if not isinstance(settings, ProductionSettings):
        raise UserInputError(f"scenario {scenario.name!r} has no [production] table")
    if plant is None:
        with user_input(f"scenario {scenario.name!r} [plant]"):
            plant = scenario_plant(scenario, config)
    run_ids: list[int] = []
    statuses: list[str] = []
    per_sheet: list[dict[str, Any]] = []
    try:
        with user_input(f"scenario {scenario.name!r} [production]"):
            cycle = SheetCyclePlant(plant, settings)
        controller = narx_mpc_for(scenario, cycle, model, model_path, overrides)
        for i in range(settings.sheets):
            with user_input(f"scenario {scenario.name!r}"):
                sheet_scenario = scenario.with_overrides(name=f"{scenario.name} sheet {i + 1}/{settings.sheets}")
            cycle.next_sheet()
            r = run_closed_loop(cycle, controller, sheet_scenario, store, progress=progress, model_path=model_path)
            run_ids.append(r.run_id)
            statuses.append(r.status)
            per_sheet.append(dict(r.metrics))
            if r.status != "completed":
                break  # an operator's stop, a safe stop or the plant's own: the line stops
    finally:
        plant.close()  # heaters off on every exit path
    spread = production_spread(per_sheet)
    return ProductionResult(
        scenario, settings, run_ids, statuses, per_sheet, spread, store.path, metrics=cycle_metrics(per_sheet)
    )


def write_production_outputs(store: RunStore, result: ProductionResult, out_dir: Path) -> Path:
    """``sheet-N/`` (each sheet's metrics.json, report.md and figures), then the cycle's
    ``metrics.json`` (the worst sheet's paper metrics, per-sheet metrics, spread) and
    ``report.md``; returns the report path."""
    from thermorust.experiments.pipeline import write_run_outputs

    out_dir.mkdir(parents=True, exist_ok=True)
    sheets = []
    for i, run_id in enumerate(result.run_ids):
        d = out_dir / f"sheet-{i + 1}"
        write_run_outputs(store, run_id, d)
        sheet_metrics = json.loads((d / "metrics.json").read_text(encoding="utf-8"))
        sheets.append({"sheet": i + 1, "run_id": run_id, "status": result.statuses[i], **sheet_metrics})
    doc: dict[str, Any] = {
        **result.metrics,
        "scenario": result.scenario.name,
        "status": result.status,
        "run_ids": result.run_ids,
        "store": str(store.path),
        "production": {
            "settings": result.settings.to_dict(),
            "heat_s": result.settings.heat_s,
            "sheets_run": len(result.run_ids),
            "spread": result.spread,
            "per_sheet": sheets,
        },
    }
    write_metrics(doc, out_dir / "metrics.json")
    report = out_dir / "report.md"
    report.write_text(_report_text(result, sheets), encoding="utf-8")
    return report


def _fmt(v: Any, digits: int = 2) -> str:
    return "-" if v is None else f"{float(v):.{digits}f}"


def _report_text(result: ProductionResult, sheets: list[dict[str, Any]]) -> str:
    s = result.settings
    warm = f"a {s.warmup_s:g} s bank warm-up at {s.idle_power_w:g} W per heater" if s.warmup_s > 0 else "no warm-up"
    lines = [
        f"# Production cycle: {result.scenario.name}",
        "",
        f"{s.sheets} sheets of {s.heat_s:g} s (heating and hold), {s.unload_s:g} s unload/load with the bank "
        f"at {s.idle_power_w:g} W per heater, {warm} before the first sheet. Status: {result.status} "
        f"({len(result.run_ids)} of {s.sheets} sheets run). Store: `{result.store_path}`.",
        "",
        "| sheet | run | status | overshoot C | settling s | avg err > 1000 s C | max err > 1000 s C | report |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for m in sheets:
        lines.append(
            f"| {m['sheet']} | {m['run_id']} | {m['status']} | {_fmt(m.get('max_overshoot'))} | "
            f"{_fmt(m.get('settling_time_s'), 0)} | {_fmt(m.get('avg_error_after_1000s'))} | "
            f"{_fmt(m.get('max_error_after_1000s'))} | [sheet-{m['sheet']}/report.md](sheet-{m['sheet']}/report.md) |"
        )
    sp = result.spread
    lines += [
        "",
        "Across sheets (worst / spread = max - min):",
        "",
        "| metric | worst | spread |",
        "|---|---|---|",
    ]
    for key, label in (
        ("max_overshoot", "overshoot C"),
        ("settling_time_s", "settling time s"),
        ("avg_error_after_1000s", "average error after 1000 s C"),
        ("max_error_after_1000s", "maximum error after 1000 s C"),
    ):
        lines.append(f"| {label} | {_fmt(sp.get(key + '_worst'))} | {_fmt(sp.get(key + '_spread'))} |")
    lines.append("")
    return "\n".join(lines)
