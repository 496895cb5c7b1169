"""Where a trained learned policy's loop ends on a scenario: runs it closed loop on the simulator
and prints, after ``--after`` s, the average error, per zone the error's mean and standard
deviation, the network's move and the integral term (W per sample, mean of |.|), the largest
integral weight g, the heaters' range, and the network's own d(move)/de for each zone's heater
against K_I's diagonal (W/C per sample), and per --window the mean |e| (a transient or steady?).
For a position-form policy (version 4) the network's
part is a level, not a move: it prints the network's level |N| and the integral state |z| (W),
their change per sample, and d(N_j)/de_j is a proportional gain (W/C).

    python benchmarks/policy_rest_diagnosis.py runs/pG/policy.json --ki-scale 1
"""

from __future__ import annotations

import argparse

import numpy as np

from thermorust.config.scenario import load_scenario
from thermorust.control.baselines.learned import (
    E_FINE,
    E_SCALE,
    LearnedPolicyController,
    MlpPolicy,
    integral_term,
    integral_weight,
    zone_weights,
)
from thermorust.plant.simulated import simulated_plant


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("policy")
    ap.add_argument("--scenario", default="paper-sim")
    ap.add_argument("--ki-scale", type=float, default=1.0, help="K_I times this at inference")
    ap.add_argument("--after", type=float, default=1000.0)
    ap.add_argument("--duration", type=float, default=None, help="closed loop this long (default: the scenario's)")
    ap.add_argument("--window", type=float, default=300.0, help="mean |e| and the largest std per window of this")
    args = ap.parse_args()
    sc = load_scenario(args.scenario)
    pol = MlpPolicy.load(args.policy)
    if pol.integral_gain is not None:
        pol.integral_gain = pol.integral_gain * args.ki_scale
    ctl = LearnedPolicyController(pol)
    r, ts, z, p = sc.reference(), sc.sample_time_s, pol.n_zones, pol.p_max_w
    errs, nets, ints, gs, us, all_e = [], [], [], [], [], []
    duration = sc.duration_s if args.duration is None else args.duration
    with simulated_plant(sc) as plant:
        y = np.asarray(plant.zone_temperatures())
        ctl.reset(y)
        for k in range(int(round(duration / ts))):
            x = ctl.features(y, r)
            if pol.position:  # the network's level and the integral state, W
                it = ctl.integral_state.copy()
            elif pol.integral_gain is None:
                it = np.zeros(pol.n_heaters)
            else:
                it = integral_term(x, pol.integral_gain, z, pol.gated)
            u = np.asarray(ctl.step(y, r).u)
            all_e.append(r - y)
            if k * ts >= args.after:
                errs.append(r - y)
                nets.append((pol.forward(x) if pol.position else pol.forward(x) - it) * p)
                ints.append(it * p)
                gs.append(float(zone_weights(x, z).min() if pol.gated else integral_weight(x, z, pol.integral_band_c)))
                us.append(u)
            plant.apply(u)
            plant.advance(ts)
            y = np.asarray(plant.zone_temperatures())
        x = ctl.features(y, r)
    e = np.asarray(errs)
    ea, w = np.asarray(all_e), max(1, int(round(args.window / ts)))
    for a in range(0, len(ea), w):  # is the error still falling (a transient) or steady?
        blk = ea[a : a + w]
        print(
            f"  t {a * ts:5.0f}-{(a + len(blk)) * ts:5.0f} s: mean |e| {np.mean(np.abs(blk)):.4f} C, "
            f"largest zone std {blk.std(axis=0).max():.3f} C"
        )
    print(f"average error after {args.after:.0f} s: {np.mean(np.abs(e)):.4f} C (K_I x {args.ki_scale})")
    print("error mean per zone (C):", np.round(e.mean(axis=0), 3).tolist())
    print("error std per zone (C): ", np.round(e.std(axis=0), 3).tolist())
    if pol.position:
        print(
            f"network level |N| mean {np.mean(np.abs(nets)):.2f} W, change per sample |dN| "
            f"{np.mean(np.abs(np.diff(nets, axis=0))):.3f} W; integral state |z| mean {np.mean(np.abs(ints)):.2f} W, "
            f"|dz| {np.mean(np.abs(np.diff(ints, axis=0))):.4f} W; "
            f"heater moves |du| {np.mean(np.abs(np.diff(us, axis=0))):.3f} W"
        )
    else:
        print(
            f"network move |.| mean {np.mean(np.abs(nets)):.2f} W/sample; "
            f"integral term |.| mean {np.mean(np.abs(ints)):.3f}"
        )
    print(f"integral weight g: min {min(gs):.2f}; heaters {np.min(us):.1f}-{np.max(us):.1f} W of {p:.0f}")
    slope = np.empty(z)
    fine = pol.fine_error_c if pol.position else E_FINE
    for j in range(z):  # central difference of the raw network in zone j's error, at the last state
        xp, xm = x.copy(), x.copy()
        e_j = x[j] * E_SCALE
        xp[j], xp[z + j] = (e_j + 1e-3) / E_SCALE, np.tanh((e_j + 1e-3) / fine)
        xm[j], xm[z + j] = (e_j - 1e-3) / E_SCALE, np.tanh((e_j - 1e-3) / fine)
        slope[j] = (pol.network(xp)[j] - pol.network(xm)[j]) / 2e-3 * p
    unit = "W/C, a proportional gain" if pol.position else "W/C per sample"
    print(f"network d(N_j)/de_j ({unit}):", np.round(slope, 1).tolist())
    if pol.integral_gain is not None:
        print("K_I diagonal (W/C per sample):        ", np.round(np.diag(pol.integral_gain) * p, 3).tolist())


if __name__ == "__main__":
    main()
