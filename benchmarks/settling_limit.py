"""How fast can the heat-up settle WITHOUT overshoot? Two estimates on the true simulator.

The full-power bound (:mod:`thermorust.analysis.settling_bound`) lets every zone overshoot; on a
map with hot and cool neighbours (``paper-sim``: 165 C zones next to 115 C ones) the cool zones'
heaters must be cut long before their zones arrive, and the hot zones lose their neighbours'
heat. This script measures what is left of the bound once overshoot is not allowed, with no
model error at all (the predictions come from the simulator itself, camera noise off):

``--mode mpc``: the controller's own QP (moves at ``--move-steps``, the output bound y <= r +
``--t-over`` at every step with a stiff slack, tracking weight 1, move weight 1e-4), its free
response simulated and its sensitivities taken by finite differences (25 W) on the simulator
at every sample. ``--deadzone B`` replaces tracking by the squared shortfall below r - B (plus
``--alpha-small`` times tracking): closer to "reach the band as early as possible".

``--mode openloop --tstar T``: one input trajectory for the whole heat-up (blocks of 12 s up to
480 s, then 60 s blocks up to 660 s) optimised by sequential linear programming on the
simulator (finite-difference sensitivities, a shrinking trust region), minimising the shortfall
below r - 10 C from T on, subject to y <= r + ``--t-over`` (linearised with a 0.05 C margin).
Prints every iteration's true overshoot and shortfall; a local method: "not found" is evidence,
not proof, that T is out of reach.

``--mode slp``: the time-optimal study of :mod:`thermorust.analysis.time_optimal` (every heater
free at every 6 s sample up to T plus a hold window, then the map's steady-state powers; pulse
sensitivities on the simulator; each LP maximises the smallest margin above r - 10 C from T on
with y <= r + ``--t-over`` at every sample, trust region, re-simulation after every LP). For
each ``--cases`` plant: the full-power bound (the shared implementation), then either one
target ``--tstar`` (or ``--ratio`` times that plant's bound, rounded down to the sample grid)
or, with ``--bisect``, a bisection on the sample grid between the bound and ``--t-high``,
warm-started from the best heat-up found. Prints the true margin at convergence, the LP's
prediction error on the last step, and the full-box LP's margin (the linear model with every
input free in [0, 500] W) with its re-simulation. A "found" is checked on the quantised camera
with the steady-state powers held to 1500 s; use ``--tail 900`` to keep the LP's bound over that
whole span (with 240 s a slow sheet mode can bring a zone back over the limit after the tail).

    python benchmarks/settling_limit.py --mode mpc --move-steps 0 8
    python benchmarks/settling_limit.py --mode mpc --move-steps 0 8 20 --np 40 --deadzone 8
    python benchmarks/settling_limit.py --mode openloop --tstar 330 --iterations 40   # ~10 min
    python benchmarks/settling_limit.py --mode slp --tstar 330 --t-over 0.3            # ~10-30 min
    python benchmarks/settling_limit.py --mode slp --tstar 342 --t-over 0.3 --tail 900
    python benchmarks/settling_limit.py --mode slp --bisect --t-high 366 --t-over 0.3
    python benchmarks/settling_limit.py --mode slp --ratio 1.25 --t-over 0.3 --cases h3 gap0.16
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import daqp
import numpy as np
from scipy.optimize import linprog

from thermorust.analysis.settling_bound import scenario_settling_bound
from thermorust.analysis.time_optimal import StudyResult, TimeOptimalStudy
from thermorust.config.plant import PlantConfig
from thermorust.config.scenario import plant_config
from thermorust.plant.simulated import SimulatedPlant

sys.path.insert(0, str(Path(__file__).resolve().parent))
from settling_bound import CASES, case_scenario  # noqa: E402  (the benchmark's own plant cases)

TS = 6.0  # s, the scenarios' sample time
P_MAX = 500.0


def _predictor(case: str) -> tuple[SimulatedPlant, SimulatedPlant, np.ndarray]:
    """The case's plant, a noise-free twin for predictions, and the reference map."""
    sc = case_scenario(case)
    cfg = plant_config(sc)
    data = cfg.to_dict()
    data["camera"]["netd_k"] = 0.0
    return SimulatedPlant(cfg, seed=sc.seed), SimulatedPlant(PlantConfig.from_dict(data), seed=1), sc.reference()


def _simulate(pred: SimulatedPlant, state: tuple[np.ndarray, np.ndarray], u: np.ndarray) -> np.ndarray:
    """Zone temperatures after each of the rows of u (one sample each) from ``state``."""
    pred.set_state(*state)
    out = np.empty((u.shape[0], pred.n_zones))
    for k in range(u.shape[0]):
        pred.apply(u[k])
        pred.advance(TS)
        out[k] = pred.zone_temperatures()
    return out


def _settling(t: np.ndarray, y: np.ndarray, r: np.ndarray, band: float = 10.0) -> tuple[float | None, list[float]]:
    """Settling time (analysis/metrics.py's definition) and each zone's own, within the run."""
    err = np.abs(r - y)
    per_zone = []
    for i in range(err.shape[1]):
        out = np.flatnonzero(err[:, i] > band)
        per_zone.append(
            float(t[out[-1] + 1]) if out.size and out[-1] + 1 < t.size else (0.0 if not out.size else np.nan)
        )
    inside = np.all(err <= band, axis=1)
    if not inside[-1]:
        return None, per_zone
    out = np.flatnonzero(~inside)
    return float(t[0 if not out.size else out[-1] + 1]), per_zone


def perfect_model_mpc(args: argparse.Namespace) -> None:
    plant, pred, r = _predictor(args.case)
    nu = ny = plant.n_zones
    steps = list(args.move_steps)
    n, nb = args.np, len(steps)
    beta, rho_lin, rho_quad = 1e-4, 1e5, 1e3
    lower = np.kron(np.tril(np.ones((nb, nb))), np.eye(nu))  # u_b = u_prev + sum_{i<=b} dv_i
    n_samples = int(args.duration / TS)
    ts, ys, us = [], [], []
    y = plant.zone_temperatures()
    u_prev = np.zeros(nu)
    t0 = time.perf_counter()
    for _ in range(n_samples):
        state = (plant.sheet_temperatures(), plant.heater_temperatures())
        base = np.tile(u_prev, (n, 1))
        y_free = _simulate(pred, state, base)
        phi = np.empty((n * ny, nb * nu))
        for b, s in enumerate(steps):
            for c in range(nu):
                pert = base.copy()
                delta = 25.0 if u_prev[c] <= P_MAX / 2 else -25.0
                pert[s:, c] += delta
                phi[:, b * nu + c] = ((_simulate(pred, state, pert) - y_free) / delta).ravel()
        ref = np.tile(r, n)
        nv = nb * nu
        nd = n * ny if args.deadzone else 0
        nz = nv + ny + nd
        h = np.zeros((nz, nz))
        g = np.zeros(nz)
        a_track = args.alpha_small if args.deadzone else 1.0
        h[:nv, :nv] = 2 * a_track * phi.T @ phi + 2 * beta * np.eye(nv)
        g[:nv] = 2 * a_track * phi.T @ (y_free.ravel() - ref)
        h[nv : nv + ny, nv : nv + ny] = 2 * rho_quad * np.eye(ny)
        g[nv : nv + ny] = rho_lin
        rows = [np.hstack([lower, np.zeros((nv, ny + nd))])]
        hi, lo = [P_MAX - np.tile(u_prev, nb)], [-np.tile(u_prev, nb)]
        # y_k <= r + t_over + s (every step, one slack per zone)
        rows.append(np.hstack([phi, -np.tile(np.eye(ny), (n, 1)), np.zeros((n * ny, nd))]))
        hi.append(ref + args.t_over - y_free.ravel())
        lo.append(np.full(n * ny, -1e30))
        rows.append(np.hstack([np.zeros((ny, nv)), np.eye(ny), np.zeros((ny, nd))]))
        hi.append(np.full(ny, 1e30))
        lo.append(np.zeros(ny))
        if nd:  # shortfall q >= (r - B) - y, q >= 0, cost |q|^2
            h[nv + ny :, nv + ny :] = 2 * np.eye(nd)
            rows.append(np.hstack([-phi, np.zeros((nd, ny)), -np.eye(nd)]))
            hi.append(y_free.ravel() - (ref - args.deadzone))
            lo.append(np.full(nd, -1e30))
            rows.append(np.hstack([np.zeros((nd, nv + ny)), np.eye(nd)]))
            hi.append(np.full(nd, 1e30))
            lo.append(np.zeros(nd))
        bu, bl = np.concatenate(hi), np.concatenate(lo)
        x, _, flag, _ = daqp.solve(h, g, np.vstack(rows), bu, bl, np.zeros(bu.size, dtype=np.int32))
        u = np.clip(u_prev + (x[:nu] if flag == 1 else 0.0), 0.0, P_MAX)
        ts.append(plant.time_s)
        ys.append(y)
        us.append(u)
        plant.apply(u)
        plant.advance(TS)
        y = plant.zone_temperatures()
        u_prev = u
    t, yy = np.array(ts), np.array(ys)
    settle, per_zone = _settling(t, yy, r)
    last = int(np.nanargmax(per_zone)) + 1
    print(
        f"perfect-model MPC on {args.case}: np {n}, moves at {steps}, t_over {args.t_over:g} C, "
        f"{'deadzone ' + format(args.deadzone, 'g') + ' C' if args.deadzone else 'tracking'}; "
        f"{n_samples} samples in {time.perf_counter() - t0:.0f} s (load {os.getloadavg()[0]:.1f})"
    )
    print(f"  settling {settle} s (last zone {last}), overshoot {np.max(yy - r):.3f} C")
    print("  per-zone settling [s]: " + " ".join(f"{v:g}" for v in per_zone))


def open_loop(args: argparse.Namespace) -> None:
    _, pred, r = _predictor(args.case)
    nu = ny = pred.n_zones
    state0 = (pred.sheet_temperatures(), pred.heater_temperatures())
    n = 110  # samples: 660 s, the plan must stay within the bound well past T
    starts = list(range(0, 80, 2)) + [80, 90, 100]
    nb = len(starts)
    block_of = np.searchsorted(starts, np.arange(n), side="right") - 1
    k_star = int(round(args.tstar / TS)) - 1  # row k holds y((k + 1) Ts)
    ub = np.full((nb, nu), P_MAX)  # start from full power
    trust = 150.0
    ref = np.tile(r, n)
    print(f"open-loop heat-up on {args.case}: settle by {args.tstar:g} s with overshoot <= {args.t_over:g} C?")
    for it in range(args.iterations):
        y = _simulate(pred, state0, ub[block_of])
        err = r - y
        over, short = float(np.max(-err)), float(np.max(np.maximum(0.0, err[k_star:] - 10.0)))
        print(
            f"  iteration {it:2d}: overshoot {over:6.3f} C, shortfall below r - 10 after T {short:6.3f} C", flush=True
        )
        if over <= args.t_over and short <= 0.0:
            print("  found: a heat-up within the band from T without exceeding the overshoot")
            return
        phi = np.empty((n * ny, nb * nu))
        for b in range(nb):
            for c in range(nu):
                pert = ub.copy()
                delta = 25.0 if pert[b, c] <= P_MAX / 2 else -25.0
                pert[b, c] += delta
                phi[:, b * nu + c] = ((_simulate(pred, state0, pert[block_of]) - y) / delta).ravel()
        rows = np.arange(k_star * ny, n * ny)
        nv, ns = nb * nu, rows.size
        cost = np.concatenate([np.zeros(nv), np.ones(ns), [1e3]])  # shortfall, then an overshoot slack
        yf = y.ravel()
        a_ub = np.vstack(
            [
                np.hstack([phi, np.zeros((n * ny, ns)), -np.ones((n * ny, 1))]),
                np.hstack([-phi[rows], -np.eye(ns), np.zeros((ns, 1))]),
            ]
        )
        b_ub = np.concatenate([ref + args.t_over - 0.05 - yf, yf[rows] - (ref[rows] - 10.0 + 0.05)])
        lo = np.maximum(-ub.ravel(), -trust)
        hi = np.minimum(P_MAX - ub.ravel(), trust)
        bounds = list(zip(lo, hi, strict=True)) + [(0.0, None)] * (ns + 1)
        res = linprog(cost, A_ub=a_ub, b_ub=b_ub, bounds=bounds, method="highs")
        if res.status != 0:
            print(f"  LP failed: {res.message}")
            return
        ub = np.clip(ub + res.x[:nv].reshape(nb, nu), 0.0, P_MAX)
        trust = max(0.7 * trust, 20.0)
    print(f"  not found in {args.iterations} iterations")


def _report(case: str, bound: float, res: StudyResult) -> None:
    last = res.iterations[-1] if res.iterations else None
    accepted = [it for it in res.iterations if it.accepted]
    err = accepted[-1].lin_error_c if accepted else float("nan")
    box = (
        f"full-box LP margin {res.box_margin_c:+.3f} C, re-simulated {res.box_resim_margin_c:+.3f} C with excess "
        f"{res.box_resim_excess_c:+.3f} C (lin. error {res.box_lin_error_c:.3f} C)"
        if res.box_margin_c is not None
        and res.box_resim_margin_c is not None
        and res.box_resim_excess_c is not None
        and res.box_lin_error_c is not None
        else "full-box LP: none"
    )
    print(
        f"  {case}: T {res.tstar_s:g} s ({res.tstar_s / bound:.3f}x the {bound:g} s bound): "
        f"{'FEASIBLE' if res.feasible else 'not found'}; true margin {res.margin_c:+.3f} C, excess over r + t_over "
        f"{res.excess_c:+.3f} C after {len(res.iterations)} LPs ({len(accepted)} accepted; last accepted step's "
        f"lin. error {err:.3f} C, last trust {last.trust_w if last else float('nan'):.1f} W); camera path: settling "
        f"{res.settling_s} s, overshoot {res.overshoot_c:.3f} C; {res.elapsed_s:.0f} s",
        flush=True,
    )
    print(f"    {box}", flush=True)


def _run(
    study: TimeOptimalStudy,
    case: str,
    bound: float,
    tstar: float,
    start: np.ndarray | None,
    args: argparse.Namespace,
    out: list[dict[str, object]],
) -> StudyResult:
    res = study.solve(tstar, start=start, iterations=args.iterations, verbose=args.verbose, checkpoint=args.checkpoint)
    _report(case, bound, res)
    out.append({"case": case, "bound_s": bound, **res.to_dict()})
    return res


def time_optimal(args: argparse.Namespace) -> None:
    out: list[dict[str, object]] = []
    for case in args.cases:
        sc = case_scenario(case)
        bound = scenario_settling_bound(sc).bound_s
        if bound is None:
            raise SystemExit(f"{case}: the map is not reached at full power within the scenario")
        study = TimeOptimalStudy(
            plant_config(sc),
            sc.reference(),
            sample_time_s=sc.sample_time_s,
            t_over_c=args.t_over,
            hold_s=args.hold,
            tail_s=args.tail,
        )
        ts = sc.sample_time_s
        print(
            f"time-optimal study on {case}: full-power bound {bound:g} s, overshoot limit r + {args.t_over:g} C, "
            f"hold {args.hold:g} s + tail {args.tail:g} s (load {os.getloadavg()[0]:.1f})",
            flush=True,
        )

        if not args.bisect:
            tstar = args.tstar if args.ratio is None else np.floor(args.ratio * bound / ts + 1e-9) * ts
            start = None if args.start is None else np.array(json.loads(Path(args.start).read_text()))
            _run(study, case, bound, float(tstar), start, args, out)
            continue
        lo, hi = int(round(bound / ts)) - 1, int(round(args.t_high / ts))  # lo: below the bound, infeasible
        best = _run(study, case, bound, hi * ts, None, args, out)
        if not best.feasible:
            print(f"  {case}: nothing found at the upper end {hi * ts:g} s; no bisection")
            continue
        while hi - lo > 1:
            mid = (lo + hi) // 2
            res = _run(study, case, bound, mid * ts, best.powers_w, args, out)
            if res.feasible:
                hi, best = mid, res
            else:
                lo = mid
        print(f"  {case}: smallest T found feasible {hi * ts:g} s = {hi * ts / bound:.3f}x the bound", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(out) + "\n", encoding="utf-8")
        print(f"wrote {args.json}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--mode", choices=("mpc", "openloop", "slp"), default="mpc")
    ap.add_argument("--case", choices=list(CASES), default="paper-sim")
    ap.add_argument("--cases", nargs="+", choices=list(CASES), default=["paper-sim"], help="slp: plants")
    ap.add_argument("--ratio", type=float, default=None, help="slp: target T = this times each plant's bound")
    ap.add_argument("--bisect", action="store_true", help="slp: bisect T between the bound and --t-high")
    ap.add_argument("--t-high", type=float, default=366.0, help="slp --bisect: upper end [s]")
    ap.add_argument("--hold", type=float, default=240.0, help="slp: free inputs this long after T [s]")
    ap.add_argument("--tail", type=float, default=240.0, help="slp: then the steady-state powers this long [s]")
    ap.add_argument("--verbose", action="store_true", help="slp: print every LP")
    ap.add_argument("--checkpoint", help="slp: write the free inputs after every accepted LP to this JSON file")
    ap.add_argument("--start", help="slp: start from the free inputs in this JSON file (a --checkpoint)")
    ap.add_argument("--json", help="slp: write every study to this JSON file")
    ap.add_argument("--np", type=int, default=20, help="mpc: prediction horizon [samples]")
    ap.add_argument("--move-steps", type=int, nargs="+", default=[0, 8], help="mpc: 0-based steps of the moves")
    ap.add_argument("--t-over", type=float, default=0.0, help="allowed overshoot [C] (openloop: 0.25 is the target's)")
    ap.add_argument("--deadzone", type=float, default=0.0, help="mpc: shortfall below r - B instead of tracking")
    ap.add_argument("--alpha-small", type=float, default=0.01, help="mpc with --deadzone: remaining tracking weight")
    ap.add_argument("--duration", type=float, default=540.0, help="mpc: closed-loop length [s]")
    ap.add_argument("--tstar", type=float, default=330.0, help="openloop: settling time to reach [s]")
    ap.add_argument("--iterations", type=int, default=40, help="openloop, slp: SLP iterations")
    args = ap.parse_args()
    steps = args.move_steps
    if steps[0] != 0 or any(b <= a for a, b in zip(steps, steps[1:], strict=False)) or steps[-1] >= args.np:
        raise SystemExit(f"--move-steps {steps}: strictly increasing from 0, each < --np {args.np}")
    {"mpc": perfect_model_mpc, "openloop": open_loop, "slp": time_optimal}[args.mode](args)


if __name__ == "__main__":
    main()
