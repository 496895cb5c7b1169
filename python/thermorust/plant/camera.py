"""Camera frames -> zone temperatures: the one zone-averaging path for simulated and real frames.

Frames are ``uint16[H, W]`` temperature-linear Mono14 counts (FLIR A35: PixelFormat Mono14,
TemperatureLinearMode on, TemperatureLinearResolution High), kelvin = counts * 0.04.

A zone's region is either a pixel rectangle (the simulator's ROIs, averaged in Rust) or a
polygon (the rig's ROIs through a perspective transform, :class:`PolygonRegions`); both go through
:func:`zone_means`, with the same masking and the same arithmetic (integer sum of counts, then
mean * kelvin_per_count - 273.15).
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


class PolygonRegions:
    """Zone regions as polygons in pixel coordinates (x right, y down): a pixel belongs to a zone
    when its centre lies inside the zone's polygon (convex, either winding). Holds each zone's
    flat pixel indices for a frame of ``shape`` (H, W)."""

    def __init__(self, polygons: npt.ArrayLike, shape: tuple[int, int]) -> None:
        polys = np.asarray(polygons, dtype=np.float64)
        if polys.ndim != 3 or polys.shape[2] != 2 or polys.shape[1] < 3 or not np.all(np.isfinite(polys)):
            raise ValueError(f"invalid polygons: shape {polys.shape}: allowed finite (n_zones, n_vertices >= 3, 2)")
        h, w = int(shape[0]), int(shape[1])
        if h < 1 or w < 1:
            raise ValueError(f"invalid shape = {shape}: allowed (height >= 1, width >= 1)")
        self.polygons = polys
        self.shape = (h, w)
        ys, xs = np.mgrid[0:h, 0:w]
        px, py = xs.ravel() + 0.5, ys.ravel() + 0.5
        self.indices: list[npt.NDArray[np.intp]] = []
        for z, poly in enumerate(polys):
            # inside a convex polygon: on the same side of every edge (half-open on the far edges)
            x0, y0 = poly[:, 0], poly[:, 1]
            x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
            cross = (x1 - x0)[:, None] * (py - y0[:, None]) - (y1 - y0)[:, None] * (px - x0[:, None])
            inside = np.all(cross > 0, axis=0) | np.all(cross < 0, axis=0)
            idx = np.flatnonzero(inside)
            if idx.size == 0:
                raise ValueError(
                    f"invalid polygons: zone {z} ({poly.tolist()}) covers no pixel centre of a {w} x {h} frame"
                )
            self.indices.append(idx)

    @property
    def n_zones(self) -> int:
        return len(self.indices)

    def mask(self) -> npt.NDArray[np.bool_]:
        """Pixels of any zone, (H, W)."""
        m = np.zeros(self.shape[0] * self.shape[1], dtype=bool)
        for idx in self.indices:
            m[idx] = True
        return m.reshape(self.shape)


def zone_means(
    frame: npt.ArrayLike, rois: npt.ArrayLike | PolygonRegions, kelvin_per_count: float = 0.04
) -> npt.NDArray[np.float64]:
    """Mean temperature (deg C) of each ROI of a uint16[H, W] Mono14 frame (top 2 bits masked).

    ``rois``: int (n_zones, 4) rectangles (row0, row1, col0, col1), half-open, or
    :class:`PolygonRegions`."""
    f = np.asarray(frame)
    if f.dtype != np.uint16 or f.ndim != 2:
        raise ValueError(f"invalid frame: dtype {f.dtype}, ndim {f.ndim}: allowed a 2-D uint16 array")
    if isinstance(rois, PolygonRegions):
        if f.shape != rois.shape:
            raise ValueError(f"invalid frame: shape {f.shape}; the regions were made for {rois.shape}")
        if not (np.isfinite(kelvin_per_count) and kelvin_per_count > 0):
            raise ValueError(f"invalid kelvin_per_count = {kelvin_per_count}: allowed a finite value > 0")
        flat = f.ravel()
        sums = np.array([int(np.sum(flat[idx] & 0x3FFF, dtype=np.uint64)) for idx in rois.indices], dtype=np.float64)
        sizes = np.array([idx.size for idx in rois.indices], dtype=np.float64)
        return sums / sizes * float(kelvin_per_count) - KELVIN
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
