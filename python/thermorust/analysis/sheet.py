"""Whole-sheet measures beside the zone ones: overheating any part of the sheet ruins it.

Zone means hide hot spots between ROIs and at zone borders. Per sample, from the sheet field the
camera pixels see (on the simulator the noise-free field: each pixel inside the sheet sees one
element, so the element maximum is the pixel maximum without the noise's extreme-value bias):

- ``sheet_max_excess_c``: max over the sheet of T(x) - r(zone of x): the whole-sheet overshoot
  (negative while everything is below its map);
- ``sheet_zone_range_c``: the largest max - min of T within one zone (the spread within zones);
- ``sheet_zone_spread_c``: max - min over zones of (zone mean of T - r): the spread across zones.

Zones tile the sheet ``rows x cols`` (zone = row * cols + col, row along y), as the camera's.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from thermorust.store.signals import SignalSpec

SHEET_SIGNALS: dict[str, SignalSpec] = {
    "sheet_max_excess_c": SignalSpec(
        "scalar", "C", "max over the sheet of T - r of its zone (whole-sheet overshoot)", column="sheet_max_excess_c"
    ),
    "sheet_zone_range_c": SignalSpec(
        "scalar", "C", "largest max - min of T within one zone", column="sheet_zone_range_c"
    ),
    "sheet_zone_spread_c": SignalSpec(
        "scalar", "C", "max - min over zones of (zone mean of T - r)", column="sheet_zone_spread_c"
    ),
}


def zone_index(ny: int, nx: int, rows: int, cols: int) -> npt.NDArray[np.int64]:
    """Zone of every sheet element (ny, nx), by the element centre."""
    if min(ny, nx, rows, cols) < 1:
        raise ValueError(f"ny, nx, rows, cols = {(ny, nx, rows, cols)} must all be >= 1")
    r = np.minimum(((np.arange(ny) + 0.5) * rows / ny).astype(np.int64), rows - 1)
    c = np.minimum(((np.arange(nx) + 0.5) * cols / nx).astype(np.int64), cols - 1)
    return np.asarray(r[:, None] * cols + c[None, :], dtype=np.int64)


def sheet_measures(
    field_c: npt.ArrayLike, reference_c: npt.ArrayLike, zones: npt.NDArray[np.int64]
) -> dict[str, float]:
    """The three measures of one sheet field (deg C, (ny, nx)) against the zone map."""
    f = np.asarray(field_c, dtype=np.float64)
    r = np.asarray(reference_c, dtype=np.float64)
    if f.shape != zones.shape:
        raise ValueError(f"field shape {f.shape} does not match the zone index {zones.shape}")
    n = r.shape[0]
    if int(zones.max()) >= n:
        raise ValueError(f"the zone index has {int(zones.max()) + 1} zones, the reference {n}")
    excess = f - r[zones]
    flat, zflat = f.ravel(), zones.ravel()
    hi = np.full(n, -np.inf)
    lo = np.full(n, np.inf)
    np.maximum.at(hi, zflat, flat)
    np.minimum.at(lo, zflat, flat)
    counts = np.bincount(zflat, minlength=n)
    means = np.bincount(zflat, weights=flat, minlength=n) / np.maximum(counts, 1)
    have = counts > 0
    dev = (means - r)[have]
    return {
        "sheet_max_excess_c": float(excess.max()),
        "sheet_zone_range_c": float((hi - lo)[have].max()),
        "sheet_zone_spread_c": float(dev.max() - dev.min()),
    }
