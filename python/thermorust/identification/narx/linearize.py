"""Affine state-space model of a NARX model at an operating point (paper eqs. 3-6).

State X_t = regressor = [T(t-1), ..., T(t-na), u(t-1), ..., u(t-nb), w_1(t-1), ..., w_nf(t-1)]
(w_f the heater filters, w_f(t) = a_f w_f(t-1) + (1 - a_f) u(t)). The shift structure is
X_{t+1} = S X_t + B1 y_t + B2 u_t, and y_t = F(X_t) ~ F(X_op) + F_X (X_t - X_op) = C X_t + f with
C = F_X(X_op), f = F(X_op) - C X_op. Substituting y_t into the shift:

    x+ = (S + B1 C) x + B2 u + B1 f,     y = C x + f,     D = 0

(the StateSpace convention x+ = A x + B u + e, y = C x + D u + f). The affine terms keep the
prediction right away from equilibrium: at x = X_op the model's y equals F(X_op) exactly.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    from thermorust.identification.narx.model import NarxModel

FloatArray = npt.NDArray[np.float64]


def shift_matrices(
    n_zones: int, n_heaters: int, na: int, nb: int, filter_poles: npt.ArrayLike = ()
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """S (n, n), B1 (n, Z), B2 (n, H) of the regressor shift (heater filters: S = a_f I, B2 = (1 - a_f) I)."""
    poles = np.asarray(filter_poles, dtype=np.float64).ravel()
    n = n_zones * na + n_heaters * (nb + poles.shape[0])
    s = np.zeros((n, n))
    b1 = np.zeros((n, n_zones))
    b2 = np.zeros((n, n_heaters))
    z, h, oy = n_zones, n_heaters, n_zones * na
    b1[:z, :z] = np.eye(z)
    for k in range(1, na):
        s[k * z : (k + 1) * z, (k - 1) * z : k * z] = np.eye(z)
    b2[oy : oy + h, :] = np.eye(h)
    for k in range(1, nb):
        s[oy + k * h : oy + (k + 1) * h, oy + (k - 1) * h : oy + k * h] = np.eye(h)
    for f, a in enumerate(poles):
        o = oy + (nb + f) * h
        s[o : o + h, o : o + h] = a * np.eye(h)
        b2[o : o + h, :] = (1.0 - a) * np.eye(h)
    return s, b1, b2


def linearize(model: NarxModel, regressor: npt.ArrayLike) -> tuple[FloatArray, ...]:
    """(A, B, C, D, e, f) of the affine state-space model at X_op = regressor (physical units)."""
    x_op = np.asarray(regressor, dtype=np.float64)
    if x_op.shape != (model.n_regressors,):
        raise ValueError(f"regressor has shape {x_op.shape}; expected ({model.n_regressors},)")
    y_op = model.predict(x_op)
    c = model.jacobian(x_op)
    f = y_op - c @ x_op
    s, b1, b2 = shift_matrices(model.n_zones, model.n_heaters, model.output_lags, model.input_lags, model.filter_poles)
    a = s + b1 @ c
    d = np.zeros((model.n_zones, model.n_heaters))
    e = b1 @ f
    return a, b2, c, d, e, f
