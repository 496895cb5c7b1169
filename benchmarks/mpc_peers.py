"""The identical condensed MPC QP solved by the Rust step (via the bindings; the default active-set
solver and the clarabel path), cvxpy with CLARABEL written as a Python user would (parametrised
problem), OSQP and DAQP.

    python benchmarks/mpc_peers.py [--zones-rows 5 --zones-cols 3 --np 30 --nc 3] [--json FILE]

The model is the stable coupled thermal model in the NARX shape used by `cargo bench -p mpc_core`
(2 output lags, 2 input lags, nx = 4 * zones), re-linearized each step (two operating points
alternate). The Rust time is the whole controller step (condensing + QP update + solve); the peers
get the condensed QP matrices for free (built outside their timers), so the ratios favour them.
The Rust active-set solver warm-starts from the previous step, whose QP is the other
linearization's (as a controller does from one sample to the next); DAQP is called cold.
Ratios are peer time / Rust (active-set) time.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from thermorust.control.mpc.linear import LinearMpc, MpcSettings, SolverSettings, StateSpaceArrays

PAPER_MAP = [165.5, 130.3, 118.2, 167.5, 127.6, 117.0, 165.4, 125.5, 114.8, 166.9, 129.8, 117.1, 167.0, 136.3, 119.7]


def narx_thermal(rows: int, cols: int, t_amb: float = 21.0, skew: float = 0.0) -> StateSpaceArrays:
    """Same construction as mpc_core::testmodel::narx_thermal."""
    n = rows * cols
    rr, cc = np.divmod(np.arange(n), cols)
    d2 = (rr[:, None] - rr[None, :]) ** 2 + (cc[:, None] - cc[None, :]) ** 2
    adj = np.exp(-(d2 - 1.0))
    np.fill_diagonal(adj, 0.0)
    p1, p2, kappa = 0.97, 0.5, 0.01
    a1 = (p1 + p2) * np.eye(n) - kappa * np.diag(adj.sum(1)) + kappa * adj
    a2 = -p1 * p2 * np.eye(n)
    g = 0.5 * (1.0 - (p1 + p2) + p1 * p2) / 1.5
    w = 1.0 + skew * (((np.arange(n) * 7919) % 13) / 13.0 - 0.5)
    b1 = g * w[:, None] * (np.eye(n) + 0.3 * adj)
    b2 = 0.5 * b1
    leak = 1.0 - (p1 + p2) + p1 * p2
    c0 = np.full(n, leak * t_amb)
    j = np.hstack([a1, a2, b1, b2])
    nx = 4 * n
    a = np.zeros((nx, nx))
    a[:n] = j
    a[n : 2 * n, :n] = np.eye(n)
    a[3 * n :, 2 * n : 3 * n] = np.eye(n)
    b = np.zeros((nx, n))
    b[2 * n : 3 * n] = np.eye(n)
    e = np.zeros(nx)
    e[:n] = c0
    return StateSpaceArrays(A=a, B=b, C=j, D=np.zeros((n, n)), e=e, f=c0)


def median_time(fn: Callable[[int], Any], reps: int) -> tuple[float, Any]:
    ts, out = [], None
    for k in range(reps):
        t0 = time.perf_counter()
        out = fn(k)
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--zones-rows", type=int, default=5)
    ap.add_argument("--zones-cols", type=int, default=3)
    ap.add_argument("--np", type=int, default=30)
    ap.add_argument("--nc", type=int, default=3)
    ap.add_argument("--constraint-steps", type=str, default=None, help="comma-separated 1-based steps (default: all)")
    ap.add_argument("--reps", type=int, default=30)
    ap.add_argument("--skip", type=str, default="", help="comma-separated peers to skip: cvxpy,osqp,daqp")
    ap.add_argument("--json", type=str, default=None)
    args = ap.parse_args(argv)
    skip = set(filter(None, args.skip.split(",")))

    rows, cols = args.zones_rows, args.zones_cols
    n = rows * cols
    models = [narx_thermal(rows, cols, skew=0.0), narx_thermal(rows, cols, skew=0.2)]
    r = np.array([PAPER_MAP[i % 15] for i in range(n)])
    u_prev = np.full(n, 200.0)
    y = r - 20.0
    x0 = np.concatenate([y, y, u_prev, u_prev])
    steps = None if args.constraint_steps is None else [int(s) for s in args.constraint_steps.split(",")]
    settings = MpcSettings(np=args.np, nc=args.nc, constraint_steps=steps)
    mpc = LinearMpc(settings)
    qps = [mpc.condensed_qp(m, x0, u_prev, r) for m in models]

    results: dict[str, dict[str, float]] = {}
    objs: dict[str, list[float]] = {}
    for name, method in (("rust", "active_set"), ("rust_clarabel", "clarabel")):
        ctl = LinearMpc(
            MpcSettings(np=args.np, nc=args.nc, constraint_steps=steps, solver=SolverSettings(method=method))
        )
        t, res = median_time(lambda k, ctl=ctl: ctl.step(models[k % 2], x0, u_prev, r), args.reps)
        assert res.status == "solved" and res.qp_method == method, (res.status, res.qp_method)
        results[name] = {"median_s": t}
        objs[name] = [ctl.step(m, x0, u_prev, r).objective for m in models]
    t_rust = results["rust"]["median_s"]

    if "daqp" not in skip:
        import daqp

        def run_daqp(k: int) -> Any:
            q = qps[k % 2]
            return daqp.solve(q.H, q.g, q.A, q.b, np.full(q.b.size, -1e30), np.zeros(q.b.size, dtype=np.int32))

        t, _ = median_time(run_daqp, args.reps)
        results["daqp"] = {"median_s": t}
        objs["daqp"] = [run_daqp(k)[1] + qps[k].constant for k in range(2)]

    if "osqp" not in skip:
        import osqp
        import scipy.sparse as sp

        prob = osqp.OSQP()
        q0 = qps[0]
        prob.setup(
            sp.csc_matrix(np.triu(q0.H)),
            q0.g,
            sp.csc_matrix(q0.A),
            np.full(q0.b.size, -np.inf),
            q0.b,
            verbose=False,
            eps_abs=1e-6,
            eps_rel=1e-6,
            polish=True,
            max_iter=20000,
        )

        def run_osqp(k: int) -> Any:
            q = qps[k % 2]
            prob.update(q=q.g, u=q.b, Px=sp.triu(sp.csc_matrix(q.H)).tocsc().data, Ax=sp.csc_matrix(q.A).data)
            return prob.solve()

        # The matrix values are converted outside the timer too (only the update + solve is timed).
        pre = [(sp.triu(sp.csc_matrix(q.H)).tocsc().data, sp.csc_matrix(q.A).data) for q in qps]

        def run_osqp_pre(k: int) -> Any:
            q = qps[k % 2]
            prob.update(q=q.g, u=q.b, Px=pre[k % 2][0], Ax=pre[k % 2][1])
            return prob.solve()

        t, _ = median_time(run_osqp_pre, args.reps)
        results["osqp"] = {"median_s": t}
        objs["osqp"] = [run_osqp_pre(k).info.obj_val + qps[k].constant for k in range(2)]

    if "cvxpy" not in skip:
        import cvxpy as cp

        # As a Python user writes it: predictions y = y0 + Phi du as parameters, constraints in
        # terms of u and y, one slack per zone (the same QP as the Rust core builds).
        nu, ny, np_, nc = n, n, args.np, args.nc
        ks = list(range(np_)) if steps is None else [s - 1 for s in steps]
        phi = cp.Parameter((np_ * ny, nc * nu))
        y0 = cp.Parameter(np_ * ny)
        up = cp.Parameter(nu)
        du = cp.Variable(nc * nu)
        s_up = cp.Variable(ny)
        alpha, beta = 1.0, settings.beta
        ypred = y0 + phi @ du
        rr = np.tile(r, np_)
        cost = alpha * cp.sum_squares(ypred - rr) + beta * cp.sum_squares(du)
        cost += settings.slack_linear * cp.sum(s_up) + settings.slack_quadratic * cp.sum_squares(s_up)
        cons = [s_up >= 0]
        for kk in range(nc):
            uk = up + sum(du[j * nu : (j + 1) * nu] for j in range(kk + 1))
            cons += [uk <= 500.0, uk >= 0.0]
        rows_c = np.concatenate([np.arange(k * ny, (k + 1) * ny) for k in ks])
        cons += [ypred[rows_c] - cp.hstack([s_up] * len(ks)) <= np.tile(r, len(ks)) + 0.0]
        problem = cp.Problem(cp.Minimize(cost), cons)

        def run_cvxpy(k: int) -> float:
            q = qps[k % 2]
            phi.value = q.phi
            y0.value = q.y0
            up.value = u_prev
            return problem.solve(solver=cp.CLARABEL)

        run_cvxpy(0)  # compile once (DPP), as a user's first call would
        t, _ = median_time(run_cvxpy, max(5, args.reps // 3))
        results["cvxpy_clarabel"] = {"median_s": t}
        objs["cvxpy_clarabel"] = [run_cvxpy(k) for k in range(2)]

    for v in results.values():
        v["ratio_vs_rust"] = v["median_s"] / t_rust
    print(
        f"MPC step, {n} heaters x {n} zones, nx = {4 * n}, Np = {args.np}, Nc = {args.nc}, "
        f"constrained steps = {'all' if steps is None else steps}; median of {args.reps} steps"
    )
    print(f"{'solver':<16} {'median':>12} {'ratio vs rust':>14}   objective (two linearizations)")
    for name, v in results.items():
        o = objs.get(name, [])
        print(
            f"{name:<16} {v['median_s'] * 1e3:>9.3f} ms {v['ratio_vs_rust']:>14.2f}   "
            + "  ".join(f"{x:.6e}" for x in o)
        )
    ref = objs["rust"]
    for name, o in objs.items():
        rel = max(abs(a - b) / max(1.0, abs(b)) for a, b in zip(o, ref, strict=False))
        if rel > 1e-4:
            print(f"WARNING: {name} objective differs from rust by {rel:.2e} (relative)", file=sys.stderr)
    if args.json:
        payload = {
            "version": 1,
            "schema": "thermorust.bench.mpc_peers/1",
            "config": {
                "heaters": n,
                "zones": n,
                "nx": 4 * n,
                "np": args.np,
                "nc": args.nc,
                "constraint_steps": steps,
                "reps": args.reps,
            },
            "median_s": {k: v["median_s"] for k, v in results.items()},
            "ratio_vs_rust": {k: v["ratio_vs_rust"] for k, v in results.items()},
        }
        with open(args.json, "w") as fh:
            json.dump(payload, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
