"""Named signals: what a controller reports beside the core columns of every sample.

A controller declares each signal once (a scalar, or one value per zone or heater, with its unit
and its export column name); the store records, per sample, the values the step carried.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

SignalValue = float | int | npt.NDArray[np.float64]


@dataclass(frozen=True)
class SignalSpec:
    """A named signal a controller reports each step: a scalar, or one value per zone or heater."""

    size: Literal["scalar", "zones", "heaters"]
    unit: str
    description: str = ""
    # CSV/Parquet column names: a vector signal's columns are column.format(i=zone or heater number)
    column: str = ""
    dtype: Literal["float", "int"] = "float"  # how exports write it (counts are integers)

    def __post_init__(self) -> None:
        if self.size not in ("scalar", "zones", "heaters"):
            raise ValueError(f"signal size = {self.size!r}; allowed: 'scalar', 'zones', 'heaters'")
        if self.dtype not in ("float", "int"):
            raise ValueError(f"signal dtype = {self.dtype!r}; allowed: 'float', 'int'")

    def length(self, n_zones: int, n_heaters: int) -> int:
        return {"scalar": 1, "zones": n_zones, "heaters": n_heaters}[self.size]

    def to_dict(self) -> dict[str, str]:
        return {
            "size": self.size,
            "unit": self.unit,
            "description": self.description,
            "column": self.column,
            "dtype": self.dtype,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> SignalSpec:
        return cls(
            size=d["size"],
            unit=d["unit"],
            description=d.get("description", ""),
            column=d.get("column", ""),
            dtype=d.get("dtype", "float"),
        )
