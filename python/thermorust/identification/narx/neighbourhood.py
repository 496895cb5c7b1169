"""Neighbourhood NARX structure: which regressors each zone's output function sees.

A zone's temperature depends on the heaters above it and the zones next to it; far ones act
through the near ones a sample later. So zone j's function takes only the lags of the zones and
heaters within ``radius`` of it on the bank, and the parameters, the model file and the
linearization's nonzeros grow linearly with the bank instead of quadratically.

Distances are in heater pitches: zone (row, col) of a rows_z x cols_z grid sits at
((col + 0.5) / cols_z, (row + 0.5) / rows_z) of the sheet, heater (row, col) of the bank likewise,
and a distance is sqrt((dx cols_h)^2 + (dy rows_h)^2) in those fractions (for one zone per heater:
the grid distance, neighbours at 1, diagonal ones at 1.41). Indices are row-major
(index = row * cols + col), as in :mod:`thermorust.config.plant`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

IntArray = npt.NDArray[np.int64]

#: Banks up to this many zones get the whole bank in every neighbourhood by default (the paper's
#: 15: its model stays the global one); larger banks get :data:`LARGE_BANK_RADIUS`.
WHOLE_BANK_MAX_ZONES = 24
#: default radius for large banks (heater pitches): the 29 zones and heaters within 3 pitches of
#: an interior zone (116 regressors at 2 + 2 lags). On the 48-heater bank radius 2 (13) left an
#: unstable linear part and a loop 0.20 C off after 1000 s, radius 3 a stable one and 0.008 C
#: (benchmarks/RESULTS.md section 20)
LARGE_BANK_RADIUS = 3.0


def default_radius(n_zones: int) -> float:
    """The radius the fit uses when none is given: the whole bank (inf) for small banks."""
    return math.inf if n_zones <= WHOLE_BANK_MAX_ZONES else LARGE_BANK_RADIUS


def _centres(rows: int, cols: int) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    r, c = np.divmod(np.arange(rows * cols), cols)
    return (c + 0.5) / cols, (r + 0.5) / rows


def neighbours(
    zone_grid: tuple[int, int], heater_grid: tuple[int, int], radius: float
) -> tuple[list[IntArray], list[IntArray]]:
    """For each zone, the zones and the heaters within ``radius`` heater pitches (ascending)."""
    (zr, zc), (hr, hc) = zone_grid, heater_grid
    for name, (r, c) in (("zone_grid", zone_grid), ("heater_grid", heater_grid)):
        if isinstance(r, bool) or isinstance(c, bool) or int(r) != r or int(c) != c or r < 1 or c < 1:
            raise ValueError(f"invalid {name} = {(r, c)!r}: allowed (rows, cols), integers >= 1")
    if not (isinstance(radius, (int, float)) and radius > 0):
        raise ValueError(f"invalid neighbourhood_radius = {radius!r}: allowed a number > 0 (heater pitches) or inf")
    zx, zy = _centres(zr, zc)
    hx, hy = _centres(hr, hc)
    eps = 1e-9  # grid distances are exact multiples; keep a radius of 2 including distance 2
    d_zz = np.hypot((zx[:, None] - zx[None, :]) * hc, (zy[:, None] - zy[None, :]) * hr)
    d_zh = np.hypot((zx[:, None] - hx[None, :]) * hc, (zy[:, None] - hy[None, :]) * hr)
    zones = [np.flatnonzero(d_zz[j] <= radius + eps).astype(np.int64) for j in range(zr * zc)]
    heaters = []
    for j in range(zr * zc):
        h = np.flatnonzero(d_zh[j] <= radius + eps)
        if h.size == 0:  # a zone between heaters wider apart than the radius: its nearest heater
            h = np.array([int(np.argmin(d_zh[j]))])
        heaters.append(h.astype(np.int64))
    return zones, heaters


def regressor_index(
    zones: IntArray, heaters: IntArray, n_zones: int, n_heaters: int, na: int, nb: int, nf: int
) -> IntArray:
    """Positions in the full regressor X_t (layout of :mod:`thermorust.identification.narx.model`)
    of the lags of ``zones`` and ``heaters``, ascending."""
    oy = n_zones * na
    parts = [k * n_zones + zones for k in range(na)]
    parts += [oy + k * n_heaters + heaters for k in range(nb + nf)]
    return np.concatenate(parts).astype(np.int64)


def grids_from(
    experiments: Sequence[Any], n_zones: int, n_heaters: int
) -> tuple[tuple[int, int], tuple[int, int]] | None:
    """(zone grid, heater grid) from the plant configuration a dataset carries, if it matches."""
    for e in experiments:
        cfg = getattr(e, "plant_config", None)
        if not isinstance(cfg, dict):
            continue
        try:
            z = (int(cfg["zones"]["rows"]), int(cfg["zones"]["cols"]))
            h = (int(cfg["heaters"]["rows"]), int(cfg["heaters"]["cols"]))
        except (KeyError, TypeError, ValueError):
            continue
        if z[0] * z[1] == n_zones and h[0] * h[1] == n_heaters:
            return z, h
    return None
