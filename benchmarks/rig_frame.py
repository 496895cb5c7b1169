"""Per-frame cost on the rig's path for a 320 x 256 Mono14 frame: validation (size, format,
counter, age, bit-identical, range) + the over-temperature check over the sheet + zone means
(the one ``zone_means`` path), with rectangle ROIs (the simulator's, averaged in Rust) and with
polygon ROIs (the rig's, from four perspective corners). Median and p99 over N frames, with the
machine's load average (``os.getloadavg()``). Goal: <= 1 ms per frame.

usage: PYTHONPATH=python python benchmarks/rig_frame.py [--frames 3000]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import numpy.typing as npt

from thermorust.config.plant import PlantConfig
from thermorust.plant.camera import KELVIN, PolygonRegions, zone_means, zone_rois
from thermorust.rig import roi
from thermorust.rig.cameras import Frame, FrameValidator

W, H, KPC = 320, 256, 0.04
CORNERS = [[14.0, 22.0], [306.0, 30.0], [298.0, 236.0], [22.0, 228.0]]  # a sheet seen at an angle


def load() -> str:
    return "/".join(f"{x:.2f}" for x in os.getloadavg())


def run(regions: npt.NDArray[np.int64] | PolygonRegions, sheet_idx: np.ndarray, frames: np.ndarray) -> np.ndarray:
    v = FrameValidator(W, H, KPC, max_age_s=0.5, plausible_c=(-30.0, 560.0), formats=("Mono14",))
    limit = int(np.floor((180.0 + KELVIN) / KPC))
    times = np.empty(len(frames))
    for i, counts in enumerate(frames):
        f = Frame(counts, i, 0.0)
        t = time.perf_counter()
        c = v.check(f, 0.0)
        if int(c.ravel()[sheet_idx].max()) > limit:
            raise SystemExit("over temperature in the benchmark frames")
        zone_means(c, regions, KPC)
        times[i] = time.perf_counter() - t
    return times


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=3000)
    a = ap.parse_args()
    if a.frames < 100:
        raise SystemExit("--frames: allowed >= 100")
    rng = np.random.default_rng(0)
    base = np.full((H, W), int((120.0 + KELVIN) / KPC), dtype=np.int32)
    frames = np.clip(base + rng.integers(-3, 4, size=(a.frames, H, W)), 0, 0x3FFF).astype(np.uint16)
    pc = PlantConfig.default()
    rect = zone_rois(pc)
    sheet_rect = roi.sheet_region(roi.default_corners(pc), (H, W)).indices[0]
    polys = roi.regions(CORNERS, 5, 3, 0.6, 0.6, (H, W))
    sheet_poly = roi.sheet_region(CORNERS, (H, W)).indices[0]
    l0 = load()
    print(f"{a.frames} frames {W} x {H}, load {l0}")
    for name, regions, sheet in (("rectangles (Rust)", rect, sheet_rect), ("polygons", polys, sheet_poly)):
        run(regions, sheet, frames[:50])  # warm up
        cpu0 = time.process_time()
        t = np.sort(run(regions, sheet, frames)) * 1e3
        cpu = (time.process_time() - cpu0) / len(frames) * 1e3  # not inflated by being descheduled
        print(
            f"validation + over-temperature + zone means, {name}: median {np.median(t):.3f} ms, "
            f"p99 {t[int(0.99 * len(t))]:.3f} ms, max {t[-1]:.3f} ms (wall); CPU {cpu:.3f} ms a frame"
        )
    print(f"load at the end {load()}")


if __name__ == "__main__":
    main()
