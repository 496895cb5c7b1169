"""Where the steady-state error and the input chatter of ``paper-sim`` come from (issue 12 item 5).

    PYTHONPATH=python python benchmarks/regulation_noise.py --model /tmp/x/model.json [--set key=value ...]

(``--model`` from ``thermorust demo --out /tmp/x``.) It runs the closed loop with the same steps
as the runner and, for every sample, also records the noise-free zone means: the sheet field
averaged over the pixels of each ROI, through the camera's own pixel-to-element map. It prints:

- the zone-mean noise: the closed form sqrt(NETD^2 + q^2/12)/sqrt(n) beside the RMS of measured
  minus noise-free zone means;
- the average error after 1000 s on the measured and on the noise-free zone means, and its mean
  (r - T, signed): the steady offset;
- the mean |du| per heater per step after 1000 s;
- the controller's gain from the measured zone temperatures to the heater commands at a late
  sample (finite differences of one step, the controller's state restored after each), as
  singular values in W/C;
- the CPU time of one Kalman update on this model (the work regulation adds to a step).
"""

from __future__ import annotations

import argparse
import copy
import time
from typing import Any

import numpy as np

from thermorust.analysis.metrics import compute_metrics, late_mask
from thermorust.config.overrides import parse_overrides
from thermorust.config.plant import PlantConfig
from thermorust.config.scenario import load_scenario
from thermorust.control.estimation import OutputKalman, plant_zone_noise_c
from thermorust.experiments.pipeline import narx_mpc_for
from thermorust.identification.narx import NarxModel
from thermorust.plant.simulated import SimulatedPlant

STATE = ("_y_hist", "_u_hist", "_w", "_d_hat", "_u_guess", "_k", "_n_fallbacks", "_jac_lags", "_regulating", "_inside")


def roi_means(plant: SimulatedPlant) -> Any:
    """Noise-free ROI means: each frame pixel sees the sheet element under its centre."""
    cam = plant.config.camera
    ny, nx = plant.sheet_temperatures().shape
    idx = []
    for r0, r1, c0, c1 in plant.rois:
        rows, cols = np.arange(r0, r1) + 0.5, np.arange(c0, c1) + 0.5
        iy = np.floor((rows - cam.sheet_top_px) / (cam.sheet_bottom_px - cam.sheet_top_px) * ny).astype(int)
        ix = np.floor((cols - cam.sheet_left_px) / (cam.sheet_right_px - cam.sheet_left_px) * nx).astype(int)
        idx.append((iy, ix))
    return lambda field: np.array([field[np.ix_(iy, ix)].mean() for iy, ix in idx])


def gain(ctrl: Any, y: np.ndarray, r: np.ndarray, eps: float = 0.01) -> np.ndarray:
    """du/dy of one step, by finite differences; the controller's state is restored each time."""
    saved = {n: copy.deepcopy(getattr(ctrl, n)) for n in STATE}
    kf = ctrl._kf.state() if ctrl._kf is not None else None
    active = ctrl._kf_active

    def restore() -> None:
        for n, v in saved.items():
            setattr(ctrl, n, copy.deepcopy(v))
        ctrl._kf_active = active
        if kf is not None:
            ctrl._kf.restore(kf)

    u0 = ctrl.step(y, r).u
    restore()
    g = np.zeros((len(u0), len(y)))
    for j in range(len(y)):
        yy = y.copy()
        yy[j] += eps
        g[:, j] = (ctrl.step(yy, r).u - u0) / eps
        restore()
    return g


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", required=True)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--gain-at", type=float, default=1320.0, help="time of the gain measurement, s")
    args = ap.parse_args()
    scenario = load_scenario("paper-sim")
    model = NarxModel.load(args.model)
    plant = SimulatedPlant(PlantConfig.default(), seed=scenario.seed)
    overrides = {"fault_detection": False, **parse_overrides(args.set)}  # the detector does not act
    ctrl = narx_mpc_for(scenario, plant, model, args.model, overrides)
    true_of = roi_means(plant)
    ts = scenario.sample_time_s
    plant.reset()
    y = plant.zone_temperatures()
    ctrl.reset(y)
    t_s, ys, yt, us, g = [], [], [], [], None
    for k in range(scenario.n_steps + 1):
        t = k * ts
        if k:
            y = plant.zone_temperatures()
        r = scenario.reference_at(t)
        if g is None and t >= args.gain_at:
            g = gain(ctrl, y, r)
        truth = true_of(plant.sheet_temperatures())
        u = ctrl.step(y, r).u
        plant.apply(u)
        t_s.append(t)
        ys.append(y)
        yt.append(truth)
        us.append(u)
        if k < scenario.n_steps:
            plant.advance(ts)
    t_a, y_a, yt_a, u_a = map(np.asarray, (t_s, ys, yt, us))
    ref = np.asarray(scenario.reference_c)
    late = late_mask(t_a)
    meas, true = compute_metrics(t_a, y_a, ref), compute_metrics(t_a, yt_a, ref)
    sigma = plant_zone_noise_c(plant)
    assert sigma is not None
    print(f"overrides: {overrides}")
    print(
        f"zone-mean noise: closed form {sigma.min():.5f}..{sigma.max():.5f} C, "
        f"measured - noise-free RMS {np.sqrt(np.mean((y_a - yt_a) ** 2)):.5f} C"
    )
    print(
        f"avg error after 1000 s: measured {meas['avg_error_after_1000s']:.4f} C, "
        f"noise-free {true['avg_error_after_1000s']:.4f} C; mean r - T (signed): measured "
        f"{np.mean((ref - y_a)[late]):.4f} C, noise-free {np.mean((ref - yt_a)[late]):.4f} C"
    )
    print(
        f"max error after 1000 s {meas['max_error_after_1000s']:.4f} C, overshoot {meas['max_overshoot']:.4f} C, "
        f"settling {meas['settling_time_s']} s"
    )
    du = np.abs(np.diff(u_a, axis=0))[late_mask(t_a[:-1])]
    print(f"mean |du| per heater per step after 1000 s: {du.mean():.2f} W")
    if g is not None:
        sv = np.linalg.svd(g, compute_uv=False)
        print(
            f"gain du/dy at t = {args.gain_at:g} s: diagonal {np.diag(g).min():.0f}..{np.diag(g).max():.0f} W/C, "
            f"singular values {sv.max():.0f}..{sv.min():.0f} W/C; "
            f"std of du per heater from white zone noise through it: "
            f"{np.sqrt(2) * sigma.mean() * np.sqrt((g**2).sum(1)).mean():.1f} W"
        )
    if ctrl._jac_lags is None:  # a measured-only run keeps none: linearize once for the timing
        x = ctrl._regressor(ctrl._y_hist, ctrl._u_hist)
        c = np.asarray(ctrl.narx.jacobian(x))
        ctrl._jac_lags = [c[:, k * ctrl.n_zones : (k + 1) * ctrl.n_zones] for k in range(ctrl.na)]
    print(f"one Kalman update: {kalman_cost_ms(ctrl):.3f} ms CPU")


def kalman_cost_ms(ctrl: Any, n: int = 2000) -> float:
    """CPU time of one :class:`OutputKalman` update with the controller's latest Jacobian."""
    s = ctrl.settings
    kf = OutputKalman(ctrl.n_zones, ctrl.na, 0.0013, s.kalman_process_c, s.kalman_disturbance_c)
    lags = ctrl._jac_lags or [np.eye(ctrl.n_zones)] * ctrl.na
    y = np.asarray(ctrl._y_hist[0])
    kf.reset(y)
    for _ in range(100):
        kf.update(y, lags, y)
    t0 = time.process_time()
    for _ in range(n):
        kf.update(y, lags, y)
    return 1e3 * (time.process_time() - t0) / n


if __name__ == "__main__":
    main()
