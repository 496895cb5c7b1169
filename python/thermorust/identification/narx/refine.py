"""Optional iterative refinement of one wavelet-network output (MATLAB's "Iterative" option):
every parameter (offset, linear weights, unit coefficients, log-dilations, centres) is adjusted by
scipy's trust-region least squares on the one-step error, with the analytic Jacobian."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy.optimize import least_squares

from thermorust.identification.narx.wavenet import OutputFunction, UnitSet

FloatArray = npt.NDArray[np.float64]


def _pack(f: OutputFunction) -> FloatArray:
    parts = [np.array([f.offset]), f.l_coef]
    for u in (f.scaling, f.wavelets):
        parts += [u.coefficient, np.log(u.dilation), u.centre.ravel()]
    return np.concatenate(parts)


def _unpack(f: OutputFunction, theta: FloatArray) -> OutputFunction:
    q, p = f.q, f.l_coef.shape[0]
    pos = 1 + p
    sets = []
    for u in (f.scaling, f.wavelets):
        k = len(u)
        a = theta[pos : pos + k]
        b = np.exp(theta[pos + k : pos + 2 * k])
        c = theta[pos + 2 * k : pos + 2 * k + k * q].reshape(k, q)
        pos += k * (q + 2)
        sets.append(UnitSet(a.copy(), b.copy(), c.copy()))
    return OutputFunction(float(theta[0]), f.r, f.p, theta[1 : 1 + p].copy(), f.q_mat, sets[0], sets[1], f.index)


def refine_output(f: OutputFunction, xs: FloatArray, target: FloatArray, max_nfev: int) -> OutputFunction:
    """Refined copy of ``f``; kept only if it lowers the training error. ``xs``: full regressors."""
    xc = f.local(xs) - f.r
    xp = xc @ f.p
    z = xc @ f.q_mat
    q = f.q

    def resid(theta: FloatArray) -> FloatArray:
        return _unpack(f, theta).evaluate(xs, z) - target

    def jac(theta: FloatArray) -> FloatArray:
        g = _unpack(f, theta)
        cols = [np.ones((xs.shape[0], 1)), xp]
        for u, wavelet in ((g.scaling, False), (g.wavelets, True)):
            if not len(u):
                continue
            b2 = u.dilation**2
            diff = z[:, None, :] - u.centre[None, :, :]  # (N, K, q)
            rho = np.einsum("nkq,nkq->nk", diff, diff) * b2
            ex = np.exp(-0.5 * rho)
            val = (q - rho) * ex if wavelet else ex
            dval = -0.5 * ex * (2.0 + q - rho) if wavelet else -0.5 * ex  # d val / d rho
            cols.append(val)
            cols.append(u.coefficient * dval * 2.0 * rho)  # d/d log b: d rho/d log b = 2 rho
            dc = (u.coefficient * dval * b2)[:, :, None] * (-2.0) * diff  # d rho/d c = -2 b^2 (z - c)
            cols.append(dc.reshape(xs.shape[0], -1))
        return np.concatenate(cols, axis=1)

    theta0 = _pack(f)
    r0 = resid(theta0)
    # log-dilations stay within e^{+-4} of the OLS choice: an unbounded trust-region step can
    # overflow exp() and the units would leave the data
    lo = np.full(theta0.shape, -np.inf)
    hi = np.full(theta0.shape, np.inf)
    pos = 1 + f.l_coef.shape[0]
    for u in (f.scaling, f.wavelets):
        k = len(u)
        lo[pos + k : pos + 2 * k] = theta0[pos + k : pos + 2 * k] - 4.0
        hi[pos + k : pos + 2 * k] = theta0[pos + k : pos + 2 * k] + 4.0
        pos += k * (q + 2)
    sol = least_squares(resid, theta0, jac=jac, method="trf", max_nfev=max_nfev, x_scale="jac", bounds=(lo, hi))
    if float(sol.fun @ sol.fun) < float(r0 @ r0):
        return _unpack(f, sol.x)
    return f
