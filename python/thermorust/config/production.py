"""Production cycles: the ``[production]`` table of a scenario (schema version 2).

A production machine heats one sheet after another with the bank still hot from the last. A
scenario with this table runs ``sheets`` sheets in sequence; each sheet is one closed loop of the
scenario's ``duration_s`` (heating to the map and holding it: the hold time), then it is unloaded
and a new sheet at ambient is clamped while the bank idles::

    [production]
    sheets = 5                   # sheets heated in sequence, 1..1000
    unload_s = 60.0              # unload the hot sheet and clamp the next one (bank idling), >= 0
    idle_power_w = 100.0         # power per heater while no sheet is being heated, [0, p_max_w]
    warmup_s = 600.0             # bank warm-up at idle_power_w before the first sheet (default 0)

``warmup_s``: a real machine preheats its bank to the idle state before the first sheet is
loaded, so that the first sheet sees the bank every later sheet sees. 0 starts the first sheet
with a cold bank (the frame and the bank at ambient).

Unknown keys and bad values raise ``ValueError`` naming the key, the value and what is allowed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

MAX_SHEETS = 1000
_LIMITS = {"unload_s": (0.0, 1e6), "idle_power_w": (0.0, 1e6), "warmup_s": (0.0, 1e6)}


@dataclass(frozen=True)
class ProductionSettings:
    """See the module docstring. ``heat_s`` is the closed-loop time per sheet for the library
    call :func:`thermorust.experiments.production.run_production`; in a scenario it is the
    scenario's ``duration_s`` and the table does not take it."""

    sheets: int = 5
    unload_s: float = 60.0
    idle_power_w: float = 100.0
    warmup_s: float = 0.0
    heat_s: float = 1500.0

    def __post_init__(self) -> None:
        s = self.sheets
        if isinstance(s, bool) or not isinstance(s, int) or not 1 <= s <= MAX_SHEETS:
            raise ValueError(f"invalid production.sheets = {s!r}: allowed an integer in [1, {MAX_SHEETS}]")
        for name, (lo, hi) in {**_LIMITS, "heat_s": (1e-9, 1e7)}.items():
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"invalid production.{name} = {v!r}: allowed a number in [{lo:g}, {hi:g}]")
            object.__setattr__(self, name, float(v))

    @classmethod
    def from_dict(cls, d: Any, heat_s: float | None = None) -> ProductionSettings:
        """From a scenario's ``[production]`` table (``heat_s``: the scenario's duration_s)."""
        if not isinstance(d, Mapping):
            raise ValueError(f"invalid [production] = {d!r}: allowed a table of keys")
        allowed = {"sheets", "unload_s", "idle_power_w", "warmup_s"}
        if heat_s is None:
            allowed.add("heat_s")
        bad = sorted(set(d) - allowed)
        if bad:
            raise ValueError(f"unknown [production] key(s) {bad}: allowed {sorted(allowed)}")
        if "sheets" not in d:
            raise ValueError("[production] needs sheets = N (the number of sheets heated in sequence)")
        kwargs = dict(d)
        if heat_s is not None:
            kwargs["heat_s"] = heat_s
        return cls(**kwargs)

    def to_dict(self) -> dict[str, Any]:
        """The scenario table (without heat_s, which is the scenario's duration_s)."""
        d = asdict(self)
        d.pop("heat_s")
        return d

    def check_power(self, p_max_w: float) -> None:
        if self.idle_power_w > p_max_w:
            raise ValueError(f"invalid production.idle_power_w = {self.idle_power_w:g}: allowed [0, {p_max_w:g}] W")
