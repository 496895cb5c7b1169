"""Watts to heater levels: a monotone calibration table (default linear, 500 W at level 255)."""

from __future__ import annotations

import bisect
from collections.abc import Sequence
from dataclasses import dataclass, field


@dataclass(frozen=True)
class PowerCalibration:
    """Piecewise-linear map between level (0..255) and mean electrical power in watts.

    ``levels`` and ``watts`` are the measured points, both increasing, starting at level 0. The
    default is the paper's P = u/255 * 500 W. One table serves all heaters unless ``per_heater``
    holds a table per heater.
    """

    levels: Sequence[float] = (0.0, 255.0)
    watts: Sequence[float] = (0.0, 500.0)
    per_heater: Sequence[PowerCalibration] | None = field(default=None)

    def __post_init__(self) -> None:
        if len(self.levels) != len(self.watts) or len(self.levels) < 2:
            raise ValueError("calibration needs matching level and watt lists of two points or more")
        if self.levels[0] != 0 or any(b <= a for a, b in zip(self.levels, self.levels[1:], strict=False)):
            raise ValueError("calibration levels must start at 0 and increase strictly")
        if any(b <= a for a, b in zip(self.watts, self.watts[1:], strict=False)):
            raise ValueError("calibration watts must increase strictly")
        if self.levels[-1] > 255:
            raise ValueError("calibration levels must be within 0..255")

    @property
    def max_watts(self) -> float:
        return float(self.watts[-1])

    def _table(self, heater: int) -> PowerCalibration:
        return self.per_heater[heater] if self.per_heater is not None else self

    def level(self, watts: float, heater: int = 0) -> int:
        """The level whose power is closest to ``watts`` (clamped to the table's range)."""
        t = self._table(heater)
        w = min(max(float(watts), float(t.watts[0])), float(t.watts[-1]))
        i = min(max(bisect.bisect_right(list(t.watts), w) - 1, 0), len(t.watts) - 2)
        w0, w1, l0, l1 = t.watts[i], t.watts[i + 1], t.levels[i], t.levels[i + 1]
        return round(l0 + (w - w0) * (l1 - l0) / (w1 - w0))

    def levels_for(self, watts: Sequence[float]) -> list[int]:
        return [self.level(w, h) for h, w in enumerate(watts)]

    def watts_of(self, level: int, heater: int = 0) -> float:
        t = self._table(heater)
        lv = min(max(float(level), 0.0), float(t.levels[-1]))
        i = min(max(bisect.bisect_right(list(t.levels), lv) - 1, 0), len(t.levels) - 2)
        l0, l1, w0, w1 = t.levels[i], t.levels[i + 1], t.watts[i], t.watts[i + 1]
        return float(w0 + (lv - l0) * (w1 - w0) / (l1 - l0))
