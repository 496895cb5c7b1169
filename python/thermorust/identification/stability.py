"""Stable extrapolation of a NARX model: a stable linear part, and the linearization's spectral radius.

Each output function is F(x) = (x - r) theta + d + (bounded radial units). Far from the data the
units vanish and the free run is the linear recursion alone; near it they add a bounded term. So if
the linear part's output recursion T(t) = A_1 T(t-1) + ... + A_na T(t-na) + (inputs) is stable
(companion spectral radius < 1), the free-run simulation stays bounded for every bounded input,
anywhere: no clipping of the model's output is needed.

A short or narrow experiment can give an unstable linear part (its poles pushed past 1 by the
units that absorb the dynamics near the data). :func:`stabilize_linear_part` then contracts the
autoregressive blocks, A_k -> c^k A_k, which scales every pole by c exactly
(det(l^na - c A_1 l^(na-1) - ... - c^na A_na) = c^(na Z) det((l/c)^na - A_1 (l/c)^(na-1) - ...)),
to ``max_radius``. The offset needs no change: the training regressors are centred at r.

:func:`linearization_radii` is the check over the operating range: the spectral radius of the
output recursion of the model linearized (analytic Jacobian) at given regressors.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
MAX_RADIUS = 0.995  # poles a little inside the unit circle: the sheet always loses heat


def _companion(blocks: FloatArray, z: int, na: int) -> FloatArray:
    """Companion matrix of T(t) = sum_k blocks[:, (k-1)Z : kZ] T(t-k)."""
    a = np.zeros((z * na, z * na))
    a[:z] = blocks[:, : z * na]
    if na > 1:
        a[z:, : z * (na - 1)] = np.eye(z * (na - 1))
    return a


def linear_part_radius(model: Any) -> float:
    """Spectral radius of the output recursion of the model's linear part (units removed)."""
    z, na = model.n_zones, model.output_lags
    theta = np.stack([f.p @ f.l_coef for f in model.outputs])  # scaled units, (Z, n)
    if model.target == "increment":
        theta[np.arange(z), np.arange(z)] += 1.0
    # every lag of zone j shares y_scale[j]: the scaled companion is similar to the physical one
    return float(np.max(np.abs(np.linalg.eigvals(_companion(theta, z, na)))))


def linearization_radii(model: Any, regressors: npt.ArrayLike) -> FloatArray:
    """Spectral radius of the linearized output recursion at each regressor (N, n) -> (N,)."""
    x = np.atleast_2d(np.asarray(regressors, dtype=np.float64))
    z, na = model.n_zones, model.output_lags
    return np.array([np.max(np.abs(np.linalg.eigvals(_companion(model.jacobian(xi), z, na)))) for xi in x])


def stabilize_linear_part(model: Any, max_radius: float = MAX_RADIUS) -> dict[str, Any]:
    """Contract the linear part's poles to ``max_radius`` if they lie outside; in place.

    Returns what was done (radius before and after, the factor c; c = 1 when already stable).
    """
    if not 0.0 < max_radius < 1.0:
        raise ValueError(f"invalid max_radius = {max_radius!r}: allowed value in (0, 1)")
    before = linear_part_radius(model)
    info: dict[str, Any] = {"linear_radius_before": before, "contraction": 1.0, "linear_radius": before}
    if before < max_radius:
        return info
    z, na = model.n_zones, model.output_lags
    c_total, radius = 1.0, before
    for _ in range(8):  # projecting back on span(P) can leave a little outside: contract again
        if radius < max_radius + 1e-9:
            break
        c = max_radius / radius
        _contract(model, c, z, na)
        c_total *= c
        radius = linear_part_radius(model)
    info.update({"contraction": c_total, "linear_radius": radius})
    return info


def _contract(model: Any, c: float, z: int, na: int) -> None:
    for j, f in enumerate(model.outputs):
        theta = f.p @ f.l_coef
        for k in range(1, na + 1):
            blk = slice((k - 1) * z, k * z)
            if model.target == "increment" and k == 1:
                # the model adds T_j(t-1) back: contract the whole lag-1 coefficient, identity included
                e = np.zeros(z)
                e[j] = 1.0
                theta[blk] = c * (theta[blk] + e) - e
            else:
                theta[blk] *= c**k
        # P spans every non-null direction of the training regressors: L = P^T theta keeps the
        # contracted part the data can see
        f.l_coef = f.p.T @ theta
        f.__post_init__()
