"""Stable extrapolation of a NARX model: a stable linear part, and the linearization's spectral radius.

Each output function is F(x) = (x - r) theta + d + (bounded radial units). Far from the data the
units vanish and the free run is the linear recursion alone; near it they add a bounded term. So if
the linear part's output recursion T(t) = A_1 T(t-1) + ... + A_na T(t-na) + (inputs) is stable
(companion spectral radius < 1), the free-run simulation stays bounded for every bounded input,
anywhere: no clipping of the model's output is needed.

A short or narrow experiment can give an unstable linear part (its poles pushed past 1 by the
units that absorb the dynamics near the data). :func:`stabilize_linear_part` then pulls only the
offending poles onto ``max_radius`` and rebuilds the autoregressive blocks from the eigenpairs;
if that is ill-conditioned, it contracts them, A_k -> c^k A_k, which scales every pole by c exactly
(det(l^na - c A_1 l^(na-1) - ... - c^na A_na) = c^(na Z) det((l/c)^na - A_1 (l/c)^(na-1) - ...)).
The input coefficients and offsets are then re-fitted on the training data.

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
    theta = np.stack([f.theta_full(model.n_regressors) for f in model.outputs])  # scaled units, (Z, n)
    if model.target == "increment":
        theta[np.arange(z), np.arange(z)] += 1.0
    # every lag of zone j shares y_scale[j]: the scaled companion is similar to the physical one
    return float(np.max(np.abs(np.linalg.eigvals(_companion(theta, z, na)))))


def linearization_radii(model: Any, regressors: npt.ArrayLike) -> FloatArray:
    """Spectral radius of the linearized output recursion at each regressor (N, n) -> (N,)."""
    x = np.atleast_2d(np.asarray(regressors, dtype=np.float64))
    z, na = model.n_zones, model.output_lags
    return np.array([np.max(np.abs(np.linalg.eigvals(_companion(model.jacobian(xi), z, na)))) for xi in x])


def stabilize_linear_part(
    model: Any,
    max_radius: float = MAX_RADIUS,
    xs: FloatArray | None = None,
    targets: FloatArray | None = None,
) -> dict[str, Any]:
    """Contract the linear part's poles to ``max_radius`` if they lie outside; in place.

    With the scaled training regressors ``xs`` and output-function targets ``targets`` (as the
    fit builds them), the input coefficients and offsets are then re-fitted by least squares with
    the contracted autoregressive part and the units fixed: the contraction alone moves the
    steady-state gain, which the refit restores as far as the inputs can.
    Returns what was done (radius before and after, the factor c; c = 1 when already stable).
    """
    if not 0.0 < max_radius < 1.0:
        raise ValueError(f"invalid max_radius = {max_radius!r}: allowed value in (0, 1)")
    before = linear_part_radius(model)
    info: dict[str, Any] = {"linear_radius_before": before, "contraction": 1.0, "linear_radius": before}
    if before < max_radius:
        return info
    z, na = model.n_zones, model.output_lags
    moved = _clamp_poles(model, max_radius, z, na)
    radius = linear_part_radius(model)
    # A neighbourhood model keeps only its own entries of the rebuilt (dense) blocks, which
    # moves the clamped poles a little: clamp again rather than contract every pole (a uniform
    # c = 0.99 turns a 100-minute time constant into a 10-minute one)
    for _ in range(12 if getattr(model, "is_neighbourhood", False) else 0):
        if radius < max_radius + 1e-9:
            break
        again = _clamp_poles(model, max_radius, z, na)
        if again == 0:
            break
        moved += again
        radius = linear_part_radius(model)
    c_total = 1.0
    for _ in range(8):  # clamping ill-conditioned modes, or the projection on span(P), can leave a rest
        if radius < max_radius + 1e-9:
            break
        c = max_radius / radius
        _contract(model, c, z, na)
        c_total *= c
        radius = linear_part_radius(model)
    if xs is not None and targets is not None:
        _refit_inputs(model, xs, targets)
    info.update(
        {
            "poles_moved": moved,
            "contraction": c_total,
            "linear_radius": radius,
            "inputs_refitted": xs is not None,
        }
    )
    return info


def _ar_blocks(model: Any) -> FloatArray:
    """The output recursion's blocks [A_1 .. A_na] (Z, Z na), scaled units, increment included."""
    z, na = model.n_zones, model.output_lags
    blocks = np.stack([f.theta_full(model.n_regressors)[: z * na] for f in model.outputs])
    if model.target == "increment":
        blocks[:, :z] += np.eye(z)
    return blocks


def _set_ar_blocks(model: Any, blocks: FloatArray) -> None:
    z, na = model.n_zones, model.output_lags
    new = blocks.copy()
    if model.target == "increment":
        new[:, :z] -= np.eye(z)
    for j, f in enumerate(model.outputs):
        theta = f.theta_full(model.n_regressors)
        theta[: z * na] = new[j]
        # P spans every non-null direction of the training regressors: L = P^T theta keeps the
        # part the data can see (a neighbourhood function keeps its own entries only)
        f.set_theta_full(theta)


def _clamp_poles(model: Any, max_radius: float, z: int, na: int) -> int:
    """Pull only the poles at or outside ``max_radius`` onto it (angle kept), keeping every
    eigenvector: the block companion is rebuilt from its eigenpairs, [A_1 .. A_na] = W L'^na V'^-1
    with V'_i = [l'^(na-1) w_i; ...; w_i]. The slow stable modes, the plant's time constants, stay
    as fitted. Returns how many poles moved (0: left to the uniform contraction)."""
    a = _companion(_ar_blocks(model), z, na)
    lam, vec = np.linalg.eig(a)
    bad = np.abs(lam) >= max_radius
    if not bad.any():
        return 0
    lam2 = np.where(bad, lam * (max_radius / np.where(bad, np.abs(lam), 1.0)), lam)
    w = vec[-z:, :]  # the last block of each eigenvector
    v2 = np.concatenate([w * lam2[None, :] ** (na - 1 - k) for k in range(na)], axis=0)
    if np.linalg.cond(v2) > 1e10:  # (nearly) repeated eigenvalues: no eigenbasis to rebuild from
        return 0
    blocks = (w * lam2[None, :] ** na) @ np.linalg.inv(v2)
    if np.max(np.abs(blocks.imag)) > 1e-8 * max(np.max(np.abs(blocks.real)), 1.0):
        return 0
    _set_ar_blocks(model, np.asarray(blocks.real))
    return int(bad.sum())


def _refit_inputs(model: Any, xs: FloatArray, targets: FloatArray) -> None:
    n_ar = model.n_zones * model.output_lags  # the layout puts every output lag first
    for j, f in enumerate(model.outputs):
        theta = f.p @ f.l_coef  # over the function's own entries
        xc = f.local(xs) - f.r
        units = f.evaluate(xs) - (xc @ theta + f.offset)
        ar = (np.arange(xc.shape[1]) if f.index is None else f.index) < n_ar
        rest = targets[:, j] - units - xc[:, ar] @ theta[ar]
        a = np.column_stack([np.ones(xs.shape[0]), xc[:, ~ar]])
        coef = np.linalg.lstsq(a, rest, rcond=None)[0]
        theta[~ar] = coef[1:]
        f.offset = float(coef[0])
        f.l_coef = f.p.T @ theta
        f.__post_init__()


def _contract(model: Any, c: float, z: int, na: int) -> None:
    """A_k -> c^k A_k: every pole scaled by c."""
    blocks = _ar_blocks(model)
    for k in range(na):
        blocks[:, k * z : (k + 1) * z] *= c ** (k + 1)
    _set_ar_blocks(model, blocks)
