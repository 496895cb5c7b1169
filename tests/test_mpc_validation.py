"""LinearMpc input validation: every bad input is a ValueError naming the parameter and value."""

from __future__ import annotations

import numpy as np
import pytest

from thermorust.control.mpc.linear import LinearMpc, MpcSettings, StateSpaceArrays


def model() -> StateSpaceArrays:
    return StateSpaceArrays(
        A=0.9 * np.eye(3), B=np.ones((3, 2)), C=np.ones((2, 3)), D=np.zeros((2, 2)), e=np.zeros(3), f=np.zeros(2)
    )


ARGS = dict(x0=np.zeros(3), u_prev=np.zeros(2), reference=np.ones(2))


def step(mpc: LinearMpc, m=None, **kw):
    a = dict(ARGS)
    a.update(kw)
    return mpc.step(model() if m is None else m, **a)


@pytest.mark.parametrize(
    "settings, message",
    [
        (dict(np=5, nc=6), "settings.nc = 6"),
        (dict(np=0), "settings.np = 0"),
        (dict(alpha=-1.0), "settings.alpha[0] = -1"),
        (dict(beta=[0.1, -0.5]), "settings.beta[1] = -0.5"),
        (dict(u_min=10.0, u_max=5.0), "settings.u_min[0] = 10"),
        (dict(du_max=0.0), "settings.du_max[0] = 0"),
        (dict(np=10, constraint_steps=[0, 2]), "settings.constraint_steps[0] = 0"),
        (dict(slack_linear=-1.0), "settings.slack_linear = -1"),
        (dict(fallback="explode"), "unknown variant `explode`"),
        (dict(alpha=float("nan")), "settings.alpha"),
        (dict(solver=dict(direct_solve_method="mkl")), "settings.solver.direct_solve_method"),
        (dict(solver=dict(static_regularization_constant=-1.0)), "settings.solver.static_regularization_constant = -1"),
        (dict(solver=dict(method="osqp")), "unknown variant `osqp`, expected `active_set` or `clarabel`"),
        (dict(solver=dict(active_set_max_iter=0)), "settings.solver.active_set_max_iter = 0"),
        (dict(solver=dict(active_set_tol_feas=0.0)), "settings.solver.active_set_tol_feas = 0"),
    ],
)
def test_bad_settings(settings: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("]", r"\]")):
        LinearMpc(settings)


def test_unknown_setting_is_rejected() -> None:
    with pytest.raises(ValueError, match="unknown MPC settings"):
        LinearMpc({"horizon": 3})
    with pytest.raises(ValueError, match=r"unknown solver setting\(s\) \[.iters.\]"):
        LinearMpc({"solver": {"iters": 3}})


def test_dimension_mismatches() -> None:
    mpc = LinearMpc(MpcSettings(np=5, nc=2))
    with pytest.raises(ValueError, match="x0 has length 2, expected 3"):
        step(mpc, x0=np.zeros(2))
    with pytest.raises(ValueError, match="u_prev has length 3, expected 2"):
        step(mpc, u_prev=np.zeros(3))
    with pytest.raises(ValueError, match="reference has length 1"):
        step(mpc, reference=np.ones(1))
    with pytest.raises(ValueError, match="disturbance has length 4"):
        step(mpc, disturbance=np.zeros(4))
    m = model()
    m.B = np.ones((2, 2))
    with pytest.raises(ValueError, match=r"model matrix B has shape \(2, 2\), expected \(3, 2\)"):
        step(mpc, m)
    m = model()
    m.A = np.ones(3)
    with pytest.raises(ValueError, match="model matrix A has 1 dimensions"):
        step(mpc, m)
    with pytest.raises(ValueError, match=r"settings.beta has 3 entries"):
        step(LinearMpc(MpcSettings(np=5, nc=2, beta=[1.0, 1.0, 1.0])))


@pytest.mark.parametrize("name", ["A", "B", "C", "D", "e", "f"])
def test_nan_in_model(name: str) -> None:
    m = model()
    arr = getattr(m, name).copy()
    arr.flat[-1] = np.nan
    setattr(m, name, arr)
    with pytest.raises(ValueError, match=f"{name}.* = NaN"):
        step(LinearMpc(), m)


@pytest.mark.parametrize("arg", ["x0", "u_prev", "reference", "disturbance"])
def test_nan_in_measurements(arg: str) -> None:
    n = {"x0": 3, "u_prev": 2, "reference": 2, "disturbance": 2}[arg]
    v = np.ones(n)
    v[1] = np.nan
    with pytest.raises(ValueError, match=rf"{arg}\[1\] = NaN"):
        step(LinearMpc(), **{arg: v})


def test_model_as_tuple_and_settings_defaults() -> None:
    m = model()
    mpc = LinearMpc()
    res = mpc.step((m.A, m.B, m.C, m.D, m.e, m.f), **ARGS)
    assert res.u_sequence.shape == (1, 2) and res.y_pred.shape == (20, 2)  # the shipped Np 20, Nc 1
    assert res.status == "solved"
    with pytest.raises(ValueError, match="expected \\(A, B, C, D, e, f\\)"):
        mpc.step((m.A, m.B), **ARGS)


def test_large_bank_settings_solve() -> None:
    s = MpcSettings.large_bank(5)
    assert (s.np, s.nc, list(s.constraint_steps)) == (5, 1, [1, 5])
    res = step(LinearMpc(s))
    assert res.status == "solved" and not res.fallback
    assert res.u_sequence.shape == (1, 2)
