"""Simulator speed: the identification-sized job in Rust and in the numpy reference, side by side.

Job: 20000 samples of 6 s on a 30 x 20 grid, camera zone temperatures every sample, inputs a
band-stepped random binary sequence (docs/design.md section 3). The numpy reference
(tests/sim_reference.py, same equations, vectorised) runs a shorter slice and is scaled
linearly to the full job; the output says so. Sag runs use the default Chebyshev view
factors re-evaluated every internal step, and the exact C-13 recomputation every step on a
slice (scaled).

    python benchmarks/sim_speed.py [--samples 20000] [--numpy-samples 300] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from sim_reference import ReferenceCamera, ReferencePlant, zone_means_np  # noqa: E402
from thermorust.config.plant import PlantConfig  # noqa: E402
from thermorust.plant.simulated import SimulatedPlant  # noqa: E402


def excitation(n: int, n_heaters: int, seed: int = 0) -> np.ndarray:
    """Random binary per heater between lo and lo + 100 W, lo stepping 0..400..0 over the run."""
    rng = np.random.default_rng(seed)
    levels = np.r_[np.arange(0, 500, 100), np.arange(300, -1, -100)]
    lo = levels[np.minimum((np.arange(n) * len(levels)) // n, len(levels) - 1)]
    bits = rng.integers(0, 2, size=(n, n_heaters))
    return lo[:, None] + 100.0 * bits


def cpu() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_utime


def timed(fn) -> tuple[float, float]:  # type: ignore[no-untyped-def]
    w, c = time.perf_counter(), cpu()
    fn()
    return time.perf_counter() - w, cpu() - c


def run_numpy(cfg: PlantConfig, u: np.ndarray, ts: float) -> np.ndarray:
    ref = ReferencePlant(cfg.to_dict())
    cam = ReferenceCamera(cfg.to_dict())
    rois = SimulatedPlant(cfg).rois
    out = np.empty((len(u), cfg.n_zones))
    for k in range(len(u)):
        out[k] = zone_means_np(cam.frame(ref.t, 0, k), rois)
        ref.p = u[k]
        ref.advance(ts)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--samples", type=int, default=20000)
    ap.add_argument("--numpy-samples", type=int, default=300)
    ap.add_argument("--sag-exact-samples", type=int, default=300)
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args()
    ts = 6.0
    cfg = PlantConfig.default()
    u = excitation(a.samples, cfg.n_heaters)

    plant = SimulatedPlant(cfg)
    rust_wall, rust_cpu = timed(lambda: plant.run_sequence(u, ts))

    n_np = min(a.numpy_samples, a.samples)
    # Same slice in both for a like-for-like check of the result too.
    y_np: list[np.ndarray] = []
    np_wall, np_cpu = timed(lambda: y_np.append(run_numpy(cfg, u[:n_np], ts)))
    y_rust = SimulatedPlant(cfg).run_sequence(u[:n_np], ts)
    max_diff = float(np.abs(y_np[0] - y_rust).max())
    scale = a.samples / n_np

    # Sag: hot start and inputs in [250, 500] W keep the sheet above the glass transition for
    # the whole run, so the sag amplitude and every view factor change at every internal step.
    sag_cfg = cfg.replace(sag={"enabled": True})
    hot = np.full((cfg.sheet.ny, cfg.sheet.nx), 120.0)
    u_sag = 250.0 + 0.5 * u
    sag = SimulatedPlant(sag_cfg)
    sag.set_state(hot, np.full(cfg.n_heaters, 400.0))
    y_sag: list[np.ndarray] = []
    sag_wall, sag_cpu = timed(lambda: y_sag.append(sag.run_sequence(u_sag, ts)))
    sag_min_zone = float(y_sag[0].min())
    n_ex = min(a.sag_exact_samples, a.samples)
    ex = SimulatedPlant(cfg.replace(sag={"enabled": True, "exact_view_factors": True}))
    ex.set_state(hot, np.full(cfg.n_heaters, 400.0))
    ex_wall, ex_cpu = timed(lambda: ex.run_sequence(u_sag[:n_ex], ts))
    ex_scale = a.samples / n_ex

    steps = int(round(ts / plant.dt_s))
    print(
        f"job: {a.samples} samples x {ts} s, 30 x 20 grid, internal dt {plant.dt_s} s ({steps} steps/sample), "
        "camera zone means every sample"
    )
    print(f"{'run':44s} {'wall [s]':>10s} {'cpu [s]':>10s}")
    print(f"{'rust':44s} {rust_wall:10.3f} {rust_cpu:10.3f}")
    print(f"{f'numpy reference ({n_np} samples x {scale:.1f})':44s} {np_wall * scale:10.3f} {np_cpu * scale:10.3f}")
    print(f"{'rust, sag (Chebyshev VF every step)':44s} {sag_wall:10.3f} {sag_cpu:10.3f}")
    print(
        f"{f'rust, sag (exact C-13 every step, {n_ex} x {ex_scale:.1f})':44s} "
        f"{ex_wall * ex_scale:10.3f} {ex_cpu * ex_scale:10.3f}"
    )
    ratio = np_wall * scale / rust_wall
    print(f"numpy / rust (wall): {ratio:.1f}x; max |zone diff| rust vs numpy on the slice: {max_diff:.2e} C")
    print(
        f"sag runs: coldest zone sample {sag_min_zone:.1f} C (glass transition {cfg.sag.glass_transition_c} C), "
        f"final sag {sag.sag_amplitude_m * 1000:.1f} mm"
    )
    print("targets: rust <= 2 s, >= 30x numpy, sag <= 20 s")
    if a.json:
        a.json.write_text(
            json.dumps(
                {
                    "rust_s": rust_wall,
                    "numpy_s": np_wall * scale,
                    "ratio": ratio,
                    "rust_sag_s": sag_wall,
                    "rust_sag_exact_s": ex_wall * ex_scale,
                    "rust_cpu_s": rust_cpu,
                    "numpy_cpu_s": np_cpu * scale,
                    "rust_sag_cpu_s": sag_cpu,
                    "samples": a.samples,
                    "numpy_samples": n_np,
                    "numpy_scaled": True,
                    "max_zone_diff_c": max_diff,
                },
                indent=2,
            )
        )


if __name__ == "__main__":
    main()
