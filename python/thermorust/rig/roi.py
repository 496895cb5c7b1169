"""ROI calibration: the sheet's four corners in a camera frame -> each zone's polygon.

The camera looks at the sheet at an angle, so a zone's rectangle on the sheet is a
quadrilateral in the image. With the four sheet corners in pixels, in the order of the sheet
coordinates (0, 0), (Lx, 0), (Lx, Ly), (0, Ly), the perspective transform (homography) from the
unit square to the image maps each zone's central fraction (as configured) to its polygon. The
polygons become :class:`~thermorust.plant.camera.PolygonRegions`, averaged by the one
``zone_means`` path. :func:`draw_overlay` draws them over the frame for the operator to check.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt

from thermorust.config.plant import PlantConfig
from thermorust.plant.camera import PolygonRegions, counts_to_celsius

UNIT_SQUARE = ((0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0))


def homography(src: npt.ArrayLike, dst: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """The 3x3 perspective transform mapping the four points ``src`` onto ``dst`` (h33 = 1)."""
    s, d = np.asarray(src, dtype=np.float64), np.asarray(dst, dtype=np.float64)
    if s.shape != (4, 2) or d.shape != (4, 2):
        raise ValueError(f"invalid corners: shapes {s.shape} and {d.shape}; allowed four (x, y) points each")
    a = np.zeros((8, 8))
    b = np.zeros(8)
    for i, ((x, y), (u, v)) in enumerate(zip(s, d, strict=True)):
        a[2 * i] = (x, y, 1, 0, 0, 0, -u * x, -u * y)
        a[2 * i + 1] = (0, 0, 0, x, y, 1, -v * x, -v * y)
        b[2 * i], b[2 * i + 1] = u, v
    if abs(np.linalg.det(a)) < 1e-12:
        raise ValueError(f"invalid corners {d.tolist()}: three of them are collinear (no perspective transform)")
    h = np.linalg.solve(a, b)
    return np.append(h, 1.0).reshape(3, 3)


def apply_homography(h: npt.NDArray[np.float64], points: npt.ArrayLike) -> npt.NDArray[np.float64]:
    p = np.asarray(points, dtype=np.float64)
    q = np.c_[p, np.ones(len(p))] @ h.T
    return q[:, :2] / q[:, 2:3]


def check_corners(corners_px: Sequence[Sequence[float]], shape: tuple[int, int]) -> npt.NDArray[np.float64]:
    c = np.asarray(corners_px, dtype=np.float64)
    if c.shape != (4, 2) or not np.all(np.isfinite(c)):
        raise ValueError(f"invalid roi.corners_px = {np.asarray(corners_px).tolist()}: allowed four [x, y] pixel pairs")
    h, w = shape
    if np.any(c[:, 0] < 0) or np.any(c[:, 0] > w) or np.any(c[:, 1] < 0) or np.any(c[:, 1] > h):
        raise ValueError(f"invalid roi.corners_px = {c.tolist()}: allowed points inside the {w} x {h} frame")
    # a convex quadrilateral, corners in order (either winding)
    e = np.roll(c, -1, axis=0) - c
    cross = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]
    if not (np.all(cross > 0) or np.all(cross < 0)):
        raise ValueError(
            f"invalid roi.corners_px = {c.tolist()}: allowed the corners of a convex quadrilateral in the order "
            "sheet (0,0), (Lx,0), (Lx,Ly), (0,Ly)"
        )
    return c


def zone_polygons(
    corners_px: Sequence[Sequence[float]],
    rows: int,
    cols: int,
    fraction_x: float = 0.6,
    fraction_y: float = 0.6,
    shape: tuple[int, int] = (256, 320),
) -> npt.NDArray[np.float64]:
    """(rows*cols, 4, 2) polygons of the zones' central fractions, zone index = row * cols + col
    (row along the sheet's y, col along its x), in pixel coordinates."""
    h = homography(UNIT_SQUARE, check_corners(corners_px, shape))
    out = np.empty((rows * cols, 4, 2))
    for r in range(rows):
        for c in range(cols):
            cx, cy = (c + 0.5) / cols, (r + 0.5) / rows
            hx, hy = 0.5 * fraction_x / cols, 0.5 * fraction_y / rows
            square = [(cx - hx, cy - hy), (cx + hx, cy - hy), (cx + hx, cy + hy), (cx - hx, cy + hy)]
            out[r * cols + c] = apply_homography(h, square)
    return out


def default_corners(config: PlantConfig) -> list[list[float]]:
    """The sheet rectangle of a plant configuration's (simulated) camera."""
    c = config.camera
    return [
        [c.sheet_left_px, c.sheet_top_px],
        [c.sheet_right_px, c.sheet_top_px],
        [c.sheet_right_px, c.sheet_bottom_px],
        [c.sheet_left_px, c.sheet_bottom_px],
    ]


def regions(
    corners_px: Sequence[Sequence[float]],
    rows: int,
    cols: int,
    fraction_x: float,
    fraction_y: float,
    shape: tuple[int, int],
) -> PolygonRegions:
    return PolygonRegions(zone_polygons(corners_px, rows, cols, fraction_x, fraction_y, shape), shape)


def sheet_region(corners_px: Sequence[Sequence[float]], shape: tuple[int, int]) -> PolygonRegions:
    """The whole sheet as one region (the over-temperature interlock watches every sheet pixel)."""
    return PolygonRegions(np.asarray([check_corners(corners_px, shape)]), shape)


def draw_overlay(
    frame: npt.ArrayLike,
    polygons: npt.ArrayLike,
    path: str | Path,
    kelvin_per_count: float = 0.04,
    corners_px: Sequence[Sequence[float]] | None = None,
) -> Path:
    """The frame in deg C with each zone's polygon and number drawn over it, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    img = counts_to_celsius(frame, kelvin_per_count)
    polys = np.asarray(polygons, dtype=np.float64)
    fig, ax = plt.subplots(figsize=(7, 5.6))
    try:
        im = ax.imshow(img, cmap="inferno")
        fig.colorbar(im, ax=ax, label="deg C")
        if corners_px is not None:
            c = np.asarray(corners_px, dtype=np.float64)
            ax.plot(*np.r_[c, c[:1]].T, color="cyan", lw=1, ls="--")
        for z, poly in enumerate(polys):
            ax.plot(*np.r_[poly, poly[:1]].T, color="white", lw=1)
            cx, cy = poly.mean(axis=0)
            ax.text(cx, cy, str(z + 1), color="white", ha="center", va="center", fontsize=8)
        ax.set_title("zone regions (numbered 1..n as in reports)")
        out = Path(path)
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=100)
    finally:
        plt.close(fig)
    return out
