"""Camera frames -> zone temperatures: the one zone-averaging path for simulated and real frames.

Frames are ``uint16[H, W]`` temperature-linear Mono14 counts (FLIR A35: PixelFormat Mono14,
TemperatureLinearMode on, TemperatureLinearResolution High), kelvin = counts * 0.04.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from thermorust import _core
from thermorust.config.plant import PlantConfig

KELVIN = 273.15


def zone_rois(config: PlantConfig) -> npt.NDArray[np.int64]:
    """ROIs of every zone from the geometry: int64[Z, 4] rows (row0, row1, col0, col1), half-open."""
    return np.asarray(_core.rois_from_config_json(config.to_json()))


def zone_means(frame: npt.ArrayLike, rois: npt.ArrayLike, kelvin_per_count: float = 0.04) -> npt.NDArray[np.float64]:
    """Mean temperature (deg C) of each ROI of a uint16[H, W] Mono14 frame (top 2 bits masked)."""
    f = np.asarray(frame)
    if f.dtype != np.uint16 or f.ndim != 2:
        raise ValueError(f"invalid frame: dtype {f.dtype}, ndim {f.ndim}: allowed a 2-D uint16 array")
    r = np.asarray(rois)
    if r.ndim != 2 or not np.issubdtype(r.dtype, np.integer):
        raise ValueError(f"invalid rois: dtype {r.dtype}, shape {r.shape}: allowed integer (n_zones, 4)")
    return np.asarray(
        _core.zone_means(np.ascontiguousarray(f), np.ascontiguousarray(r, dtype=np.int64), float(kelvin_per_count))
    )


def kelvin_to_counts(kelvin: npt.ArrayLike, kelvin_per_count: float = 0.04) -> npt.NDArray[np.uint16]:
    """Noise-free counts of a temperature field exactly as the simulated camera quantises them:
    round half up, via 48.16 fixed point, saturating at the Mono14 range."""
    t = np.asarray(kelvin, dtype=np.float64) * (1.0 / kelvin_per_count)
    fixed = np.round((t + 0.5) * 65536.0).astype(np.int64) >> 16
    return np.clip(fixed, 0, 0x3FFF).astype(np.uint16)


def counts_to_celsius(frame: npt.ArrayLike, kelvin_per_count: float = 0.04) -> npt.NDArray[np.float32]:
    """Every pixel of a temperature-linear frame in deg C (kelvin = counts * kelvin_per_count)."""
    counts = np.asarray(frame)
    return (counts.astype(np.float64) * kelvin_per_count - KELVIN).astype(np.float32)
