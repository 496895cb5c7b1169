"""Production cycles: a sequence of sheets on one machine, the bank hot from the last sheet.

Each cycle heats a sheet from ambient to the reference map under closed-loop control for
``heat_s`` (heating and hold), then unloads it; during ``unload_s`` the bank idles at
``idle_power_w`` per heater while a new sheet at ambient is clamped (``load_sheet``); then the
controller heats the next sheet. The controller is reset on each new sheet with that sheet's
first reading, as a production line restarts its loop per part. Metrics are per sheet (time from
that sheet's start) and the spread across sheets.

The cycle is the ``[production]`` table of a scenario TOML (its own table, beside the scenario's
timeline), e.g.::

    [production]
    sheets = 5
    heat_s = 1500.0
    unload_s = 60.0
    idle_power_w = 100.0
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from thermorust.analysis.metrics import compute_metrics
from thermorust.control.protocol import Controller
from thermorust.plant.simulated import SimulatedPlant


@dataclass(frozen=True)
class ProductionSettings:
    sheets: int = 5
    heat_s: float = 1500.0
    unload_s: float = 60.0
    idle_power_w: float = 100.0

    def __post_init__(self) -> None:
        if isinstance(self.sheets, bool) or not isinstance(self.sheets, int) or not 1 <= self.sheets <= 1000:
            raise ValueError(f"invalid production.sheets = {self.sheets!r}: allowed an integer in [1, 1000]")
        for name, lo, hi in (("heat_s", 1e-9, 1e7), ("unload_s", 0.0, 1e6), ("idle_power_w", 0.0, 1e6)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (lo <= v <= hi):
                raise ValueError(f"invalid production.{name} = {v!r}: allowed a number in [{lo:g}, {hi:g}]")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ProductionSettings:
        if not isinstance(d, Mapping):
            raise ValueError(f"invalid production = {d!r}: allowed a table of keys")
        allowed = {"sheets", "heat_s", "unload_s", "idle_power_w"}
        bad = sorted(set(d) - allowed)
        if bad:
            raise ValueError(f"unknown production keys {bad}: allowed {sorted(allowed)}")
        return cls(**dict(d))


@dataclass
class SheetRecord:
    time_s: np.ndarray
    temperatures_c: np.ndarray
    powers_w: np.ndarray
    metrics: dict[str, Any]


def run_production(
    plant: SimulatedPlant,
    controller: Controller,
    reference_c: np.ndarray,
    settings: ProductionSettings,
    sample_time_s: float,
) -> tuple[list[SheetRecord], dict[str, Any]]:
    """Run the cycle; returns every sheet's samples and metrics, and the spread across sheets.
    Heaters are off on every exit path."""
    if settings.idle_power_w > plant.p_max_w:
        raise ValueError(f"invalid production.idle_power_w = {settings.idle_power_w}: allowed [0, {plant.p_max_w}]")
    ref = np.asarray(reference_c, dtype=np.float64)
    n_steps = int(round(settings.heat_s / sample_time_s))
    records: list[SheetRecord] = []
    try:
        plant.reset()
        for sheet in range(settings.sheets):
            if sheet > 0:
                plant.apply(np.full(plant.n_heaters, float(settings.idle_power_w)))
                plant.advance(settings.unload_s)
                plant.load_sheet()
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
    """Cycle-to-cycle figures: worst overshoot and the max - min of each metric across sheets
    (settling-time spread None if any sheet never settled)."""
    out: dict[str, Any] = {"sheets": len(per_sheet)}
    for key in ("max_overshoot", "avg_error_after_1000s", "settling_time_s"):
        raw = [m.get(key) for m in per_sheet]
        vals = [float(v) for v in raw if v is not None]
        if len(vals) != len(raw) or not vals:
            out[f"{key}_spread"] = None
            out[f"{key}_worst"] = None
            continue
        out[f"{key}_spread"] = max(vals) - min(vals)
        out[f"{key}_worst"] = max(vals)
    return out
