"""The condensed MPC QP: Rust/clarabel optimum against DAQP on the very same QP, bounds, closed form."""

from __future__ import annotations

import daqp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from thermorust.control.mpc.linear import LinearMpc, MpcSettings, SolverSettings, StateSpaceArrays


def random_model(rng: np.random.Generator, nx: int, nu: int, ny: int, with_d: bool) -> StateSpaceArrays:
    a = rng.uniform(-1, 1, (nx, nx))
    a *= 0.9 / np.linalg.norm(a, 2)
    return StateSpaceArrays(
        A=a,
        B=rng.uniform(-1, 1, (nx, nu)),
        C=rng.uniform(-1, 1, (ny, nx)),
        D=0.3 * rng.uniform(-1, 1, (ny, nu)) if with_d else np.zeros((ny, nu)),
        e=rng.uniform(-1, 1, nx),
        f=rng.uniform(-1, 1, ny),
    )


def simulate(m: StateSpaceArrays, x0, u_prev, du: np.ndarray, np_: int, dist, move_steps=None) -> np.ndarray:
    """y_1..y_Np by forward simulation, du of shape [Nc, nu] (inputs held after Nc); move j is
    made at step move_steps[j] (default j)."""
    x = np.array(x0, float)
    u = np.array(u_prev, float)
    at = {s: j for j, s in enumerate(range(du.shape[0]) if move_steps is None else move_steps)}
    ys = []
    for k in range(np_ + 1):
        if k in at:
            u = u + du[at[k]]
        if k >= 1:
            ys.append(m.C @ x + m.D @ u + m.f + dist)
        x = m.A @ x + m.B @ u + m.e
    return np.array(ys)


@st.composite
def problems(draw):
    seed = draw(st.integers(0, 2**32 - 1))
    nx = draw(st.integers(1, 6))
    nu = draw(st.integers(1, 4))
    ny = draw(st.integers(1, 4))
    np_ = draw(st.integers(2, 10))
    nc = draw(st.integers(1, min(np_, 4)))
    with_d = draw(st.booleans())
    du_max = draw(st.sampled_from([None, 0.3, 1.0]))
    t_under = draw(st.sampled_from([None, 0.5]))
    steps = draw(st.sampled_from(["all", "some"]))
    method = draw(st.sampled_from(["active_set", "clarabel"]))
    terminal = draw(st.sampled_from([None, 0.2]))
    circuit = draw(st.booleans())
    # move blocking: the moves after the first at distinct later steps
    blocked = nc >= 2 and np_ > nc and draw(st.booleans())
    move_steps = [0, *sorted(draw(st.permutations(range(1, np_)))[: nc - 1])] if blocked else []
    return seed, nx, nu, ny, np_, nc, with_d, du_max, t_under, steps, method, terminal, circuit, move_steps


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(problems())
def test_optimum_matches_daqp_and_bounds_hold(p) -> None:
    seed, nx, nu, ny, np_, nc, with_d, du_max, t_under, steps, method, terminal, circuit, move_steps = p
    rng = np.random.default_rng(seed)
    m = random_model(rng, nx, nu, ny, with_d)
    constraint_steps = "all" if steps == "all" else sorted(set(rng.integers(1, np_ + 1, 3).tolist()))
    # a supply circuit over the first heaters, its limit between their floor (-1 each) and their maximum
    k_c = 1 + nu // 2
    # (without move limits: a circuit below u_prev's sum minus the allowed first move is infeasible)
    circuits = (
        [{"heaters": list(range(k_c)), "limit_w": float(rng.uniform(-0.8, 0.8) * k_c)}]
        if circuit and du_max is None
        else []
    )
    s = MpcSettings(
        np=np_,
        nc=nc,
        move_steps=move_steps,
        alpha=rng.uniform(0.5, 2.0, ny).tolist(),
        beta=rng.uniform(0.01, 0.5, nu).tolist(),
        u_min=-1.0,
        u_max=1.0,
        du_max=du_max,
        t_over=0.1,
        t_under=t_under,
        constraint_steps=constraint_steps,
        slack_linear=10.0,
        slack_quadratic=10.0,
        terminal_tolerance=terminal,
        circuits=circuits,
        solver=SolverSettings(method=method, tol_gap_abs=1e-9, tol_gap_rel=1e-9, tol_feas=1e-9),  # checked to 1e-5
    )
    x0 = rng.uniform(-1, 1, nx)
    u_prev = rng.uniform(-1, 1, nu)
    r = rng.uniform(-1, 1, ny)
    dist = rng.uniform(-0.3, 0.3, ny)
    mpc = LinearMpc(s)
    qp = mpc.condensed_qp(m, x0, u_prev, r, dist)
    res = mpc.step(m, x0, u_prev, r, dist)
    assert res.status == "solved" and not res.fallback and res.qp_method == method

    # DAQP on the identical QP (dense active set, not an interior-point method).
    x, fval, exitflag, _ = daqp.solve(
        qp.H, qp.g, qp.A, qp.b, np.full(qp.b.size, -1e30), np.zeros(qp.b.size, dtype=np.int32)
    )
    assert exitflag == 1
    ref = fval + qp.constant
    assert abs(res.objective - ref) <= 1e-5 * max(1.0, abs(ref)), (res.objective, ref)

    # Bounds on the raw (unclipped) plan, and predictions = simulation of that plan.
    u_raw = u_prev + np.cumsum(res.du_sequence, axis=0)
    assert np.all(u_raw <= 1.0 + 1e-7) and np.all(u_raw >= -1.0 - 1e-7)
    if du_max is not None:
        assert np.all(np.abs(res.du_sequence) <= du_max + 1e-7)
    for c in circuits:
        assert np.all(u_raw[:, c["heaters"]].sum(axis=1) <= c["limit_w"] + 1e-7)
    y_sim = simulate(m, x0, u_prev, res.du_sequence, np_, dist, move_steps or None)
    np.testing.assert_allclose(res.y_pred, y_sim, rtol=1e-9, atol=1e-9)
    ks = np.arange(np_) if constraint_steps == "all" else np.array(constraint_steps) - 1
    viol_up = (res.y_pred[ks] - (r + 0.1)).max(axis=0)
    viol = np.maximum(viol_up, 0.0)
    if t_under is not None:
        viol = np.maximum(viol, ((r - t_under) - res.y_pred[ks]).max(axis=0))
    assert viol.max() <= res.max_slack + 1e-7

    # The reported objective is that of z = [du, optimal slacks] on the exported QP.
    z = [res.du_sequence.ravel()]
    z.append(np.maximum(viol_up, 0.0))
    if t_under is not None:
        z.append(np.maximum(((r - t_under) - res.y_pred[ks]).max(axis=0), 0.0))
    if terminal is not None:
        t_viol = np.maximum(np.abs(res.y_pred[-1] - r) - terminal, 0.0)
        assert qp.n_slack_terminal == ny and abs(res.terminal_slack - t_viol.max()) <= 1e-6 * (1 + t_viol.max())
        z.append(t_viol)
    else:
        assert qp.n_slack_terminal == 0 and res.terminal_slack == 0.0
    zz = np.concatenate(z)
    assert abs(qp.objective(zz) - res.objective) <= 1e-5 * max(1.0, abs(ref))
    assert np.all(qp.A @ zz <= qp.b + 1e-6)


def _daqp_objective(qp) -> float:
    _, fval, flag, _ = daqp.solve(
        qp.H, qp.g, qp.A, qp.b, np.full(qp.b.size, -1e30), np.zeros(qp.b.size, dtype=np.int32)
    )
    assert flag == 1
    return float(fval + qp.constant)


@pytest.mark.parametrize("method", ["active_set", "clarabel"])
def test_terminal_constraint_binds_and_matches_daqp(method: str) -> None:
    """From 21 C with a heavy move weight the plan ends the 2-minute horizon far below r; the
    paper's terminal constraint |y_Np - r| <= 5 C forces more power now, in both solvers."""
    m = thermal_plant()
    x0, u0, r = [21.0, 21.0], [0.0, 0.0], [150.0, 140.0]
    tight = SolverSettings(method=method, tol_gap_abs=1e-9, tol_gap_rel=1e-9, tol_feas=1e-9)
    base = {"np": 20, "nc": 2, "beta": 1.0, "solver": tight}
    free = LinearMpc(MpcSettings(**base)).step(m, x0, u0, r)
    assert np.max(np.abs(free.y_pred[-1] - r)) > 10.0 and free.terminal_slack == 0.0
    mpc = LinearMpc(MpcSettings(**base, terminal_tolerance=5.0))
    res = mpc.step(m, x0, u0, r)
    assert res.status == "solved" and res.terminal_slack < 1e-6
    assert np.all(np.abs(res.y_pred[-1] - r) <= 5.0 + 1e-6)
    assert np.all(res.u > free.u + 1.0)  # the constraint changed the plan
    qp = mpc.condensed_qp(m, x0, u0, r)
    ref = _daqp_objective(qp)
    assert abs(res.objective - ref) <= 1e-5 * max(1.0, abs(ref))
    # z = [du (4) | s_up (2) | s_t (2)]: each slack block carries its own penalty
    priced = LinearMpc(
        MpcSettings(**base, terminal_tolerance=5.0, terminal_slack_linear=7.0, terminal_slack_quadratic=3.0)
    )
    q2 = priced.condensed_qp(m, x0, u0, r)
    assert q2.n_du == 4 and q2.n_slack_upper == 2 and q2.n_slack_terminal == 2
    np.testing.assert_array_equal(np.diag(q2.H)[4:], [2e3, 2e3, 6.0, 6.0])
    np.testing.assert_array_equal(q2.g[4:], [1e3, 1e3, 7.0, 7.0])
    # against a reference trajectory the terminal constraint holds at the map of step Np
    traj = np.tile(r, (20, 1))
    traj[-1] += 10.0
    res_t = mpc.step(m, x0, u0, traj.ravel())
    assert res_t.terminal_slack < 1e-6 and np.all(np.abs(res_t.y_pred[-1] - traj[-1]) <= 5.0 + 1e-6)
    # out of reach (inputs capped at 60 W): solved on the slack, which the result reports
    capped = LinearMpc(MpcSettings(**base, u_max=60.0, terminal_tolerance=5.0))
    res = capped.step(m, x0, u0, r)
    viol = np.max(np.abs(res.y_pred[-1] - r) - 5.0)
    assert res.status == "solved" and viol > 1.0 and abs(res.terminal_slack - viol) < 1e-5 * viol
    assert abs(res.objective - _daqp_objective(capped.condensed_qp(m, x0, u0, r))) <= 1e-5 * abs(res.objective)


@pytest.mark.parametrize("method", ["active_set", "clarabel"])
def test_circuit_limit_binds_and_matches_daqp(method: str) -> None:
    """Both heaters on one 300 W circuit: the heat-up would use 2 x 500 W; the plan keeps the
    circuit's sum at 300 W on every move, at DAQP's optimum."""
    m = thermal_plant()
    x0, u0, r = [21.0, 21.0], [0.0, 0.0], [120.0, 110.0]
    tight = SolverSettings(method=method, tol_gap_abs=1e-9, tol_gap_rel=1e-9, tol_feas=1e-9)
    base = {"np": 20, "nc": 3, "solver": tight}
    free = LinearMpc(MpcSettings(**base)).step(m, x0, u0, r)
    assert free.u.sum() > 900.0
    mpc = LinearMpc(MpcSettings(**base, circuits=[{"heaters": [0, 1], "limit_w": 300.0}]))
    res = mpc.step(m, x0, u0, r)
    assert res.status == "solved"
    sums = res.u_sequence.sum(axis=1)
    assert np.all(sums <= 300.0 + 1e-6) and sums[0] > 300.0 - 1e-4
    qp = mpc.condensed_qp(m, x0, u0, r)
    ref = _daqp_objective(qp)
    assert abs(res.objective - ref) <= 1e-5 * max(1.0, abs(ref))
    with pytest.raises(ValueError, match=r"circuits\[0\]\.heaters"):
        LinearMpc(MpcSettings(**base, circuits=[{"heaters": [0, 5], "limit_w": 300.0}])).step(m, x0, u0, r)


@pytest.mark.parametrize("move_steps", [[], [0, 4, 9]])
def test_unconstrained_equals_closed_form_least_squares(move_steps: list[int]) -> None:
    rng = np.random.default_rng(7)
    nx, nu, ny, np_, nc = 5, 3, 2, 12, 3
    m = random_model(rng, nx, nu, ny, True)
    alpha, beta = np.array([1.0, 3.0]), np.array([0.1, 0.2, 0.05])
    x0, u_prev, r, dist = rng.normal(size=nx), rng.normal(size=nu), rng.normal(size=ny), rng.normal(size=ny)
    mpc = LinearMpc(
        MpcSettings(
            np=np_,
            nc=nc,
            move_steps=move_steps,
            alpha=alpha.tolist(),
            beta=beta.tolist(),
            u_min=-1e9,
            u_max=1e9,
            output_upper=False,
        )
    )
    res = mpc.step(m, x0, u_prev, r, dist)
    steps = move_steps or None
    y0 = simulate(m, x0, u_prev, np.zeros((nc, nu)), np_, dist, steps).ravel()
    cols = []
    for j in range(nc * nu):
        e = np.zeros(nc * nu)
        e[j] = 1.0
        cols.append(simulate(m, x0, u_prev, e.reshape(nc, nu), np_, dist, steps).ravel() - y0)
    phi = np.column_stack(cols)
    w = np.sqrt(np.tile(alpha, np_))
    lhs = np.vstack([phi * w[:, None], np.diag(np.sqrt(np.tile(beta, nc)))])
    rhs = np.concatenate([w * (np.tile(r, np_) - y0), np.zeros(nc * nu)])
    du = np.linalg.lstsq(lhs, rhs, rcond=None)[0]
    np.testing.assert_allclose(res.du_sequence.ravel(), du, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(res.u, u_prev + du[:nu], rtol=1e-6, atol=1e-6)
    assert res.status == "solved" and res.max_slack == 0.0


def thermal_plant() -> StateSpaceArrays:
    """Two coupled first-order zones (6 s sample), ambient 21 C, gains in C/W."""
    a = np.array([[0.95, 0.01], [0.01, 0.95]])
    b = np.array([[0.02, 0.004], [0.004, 0.02]])
    return StateSpaceArrays(
        A=a, B=b, C=np.eye(2), D=np.zeros((2, 2)), e=(np.eye(2) - a) @ np.full(2, 21.0), f=np.zeros(2)
    )


def test_unreachable_bound_uses_slack_reachable_does_not() -> None:
    m = thermal_plant()
    mpc = LinearMpc(MpcSettings(np=15, nc=2))
    res = mpc.step(m, [160.0, 150.0], [100.0, 100.0], [120.0, 120.0])
    assert res.status == "solved" and not res.fallback
    assert res.max_slack > 10.0
    np.testing.assert_allclose(res.u, 0.0, atol=1e-5)
    res = mpc.step(m, [60.0, 70.0], [100.0, 100.0], [120.0, 120.0])
    assert res.status == "solved" and res.max_slack < 1e-6
    assert np.all(res.y_pred <= 120.0 + 1e-6)


def test_closed_loop_offset_free_with_output_disturbance() -> None:
    from thermorust.control.mpc.linear import output_disturbance

    m = thermal_plant()
    d_true = np.array([4.0, -3.0])
    r = np.array([120.0, 110.0])
    mpc = LinearMpc({"np": 20, "nc": 3, "t_over": 1.0})
    x, u = np.full(2, 21.0), np.zeros(2)
    for _ in range(300):
        y = m.C @ x + m.f + d_true
        d = output_disturbance(m, x, u, y)
        res = mpc.step(m, x, u, r, disturbance=d)
        assert not res.fallback
        u = res.u
        x = m.A @ x + m.B @ u + m.e
    np.testing.assert_allclose(m.C @ x + d_true, r, atol=1e-4)
    # The solver is rebuilt only when the screening working set grows; otherwise updated in place.
    assert mpc.solver_setups <= 5


def test_failed_solve_returns_flagged_fallback() -> None:
    m = thermal_plant()
    mpc = LinearMpc({"np": 10, "nc": 2, "solver": {"method": "clarabel", "max_iter": 1}})
    res = mpc.step(m, [60.0, 70.0], [520.0, 100.0], [120.0, 120.0])
    assert res.fallback and res.status == "max_iterations"
    np.testing.assert_array_equal(res.u, [500.0, 100.0])
    mpc = LinearMpc({"np": 10, "nc": 2, "fallback": "all_off", "solver": {"method": "clarabel", "max_iter": 1}})
    res = mpc.step(m, [60.0, 70.0], [300.0, 100.0], [120.0, 120.0])
    assert res.fallback
    np.testing.assert_array_equal(res.u, [0.0, 0.0])
    np.testing.assert_array_equal(res.u_sequence, np.zeros((2, 2)))


def test_screening_matches_full_problem_and_daqp() -> None:
    """clarabel with constraint generation, clarabel on all rows and the warm-started active set
    all return DAQP's optimum of the full QP, over a heat-up."""
    m = thermal_plant()
    r = np.array([120.0, 110.0])
    # the output bound on every step, and clarabel at 1e-8 (the shipped 1e-6 is looser than this check)
    base = {"np": 25, "nc": 3, "t_over": 0.2, "du_max": 80.0, "constraint_steps": "all"}
    tight = {"tol_gap_abs": 1e-8, "tol_gap_rel": 1e-8, "tol_feas": 1e-8}
    active_set = LinearMpc(base)
    screened = LinearMpc({**base, "solver": {"method": "clarabel", **tight}})
    full = LinearMpc({**base, "screening": False, "solver": {"method": "clarabel", **tight}})
    x, u = np.full(2, 21.0), np.zeros(2)
    for _ in range(60):
        a = screened.step(m, x, u, r)
        b = full.step(m, x, u, r)
        c = active_set.step(m, x, u, r)
        assert c.qp_method == "active_set" and c.status == "solved"
        qp = full.condensed_qp(m, x, u, r)
        _, fval, flag, _ = daqp.solve(
            qp.H, qp.g, qp.A, qp.b, np.full(qp.b.size, -1e30), np.zeros(qp.b.size, dtype=np.int32)
        )
        assert flag == 1
        ref = fval + qp.constant
        assert abs(a.objective - ref) <= 1e-5 * max(1.0, abs(ref))
        assert abs(b.objective - ref) <= 1e-5 * max(1.0, abs(ref))
        assert abs(c.objective - ref) <= 1e-5 * max(1.0, abs(ref))
        u = a.u
        x = m.A @ x + m.B @ u + m.e
    assert full.solver_setups == 1


if __name__ == "__main__":
    pytest.main([__file__])


def test_model_memory_order_does_not_change_the_step():
    """The core copies a Fortran-ordered model without a transpose and a C-ordered one with;
    a strided view is made contiguous first. All three are the same model: the same bits."""
    rng = np.random.default_rng(3)
    m = random_model(rng, 7, 3, 4, with_d=True)
    x0, u_prev, ref = rng.uniform(-1, 1, 7), rng.uniform(0, 1, 3), rng.uniform(-1, 1, 4)
    wide = np.zeros((7, 14))
    wide[:, ::2] = m.A  # a non-contiguous view of A below
    orders = {
        "C": m,
        "F": StateSpaceArrays(*(np.asfortranarray(v) for v in (m.A, m.B, m.C, m.D)), e=m.e, f=m.f),
        "strided": StateSpaceArrays(A=wide[:, ::2], B=m.B, C=m.C, D=m.D, e=m.e, f=m.f),
    }
    assert orders["F"].A.flags.f_contiguous and not orders["F"].A.flags.c_contiguous
    assert not orders["strided"].A.flags.c_contiguous and not orders["strided"].A.flags.f_contiguous
    s = MpcSettings(np=6, nc=2, u_min=0.0, u_max=1.0, output_upper=False)
    results = {k: LinearMpc(s).step(v, x0, u_prev, ref) for k, v in orders.items()}
    for k in ("F", "strided"):
        assert np.array_equal(results[k].u, results["C"].u), k
        assert np.array_equal(results[k].y_pred, results["C"].y_pred), k
