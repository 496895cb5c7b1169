"""Fit a MIMO NARX wavelet-network model on one or several experiments.

Each experiment contributes regressors built from its own samples only (no regressor ever spans
two experiments). Training uses the first ``train_fraction`` of every experiment, so the
held-out tail is what :func:`thermorust.identification.validation.validate` tests on.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from thermorust.identification.coverage import fingerprint
from thermorust.identification.domain import build_domain
from thermorust.identification.narx.model import TARGETS, NarxModel, build_regressors
from thermorust.identification.narx.wavenet import (
    OutputFunction,
    UnitSet,
    WaveletOptions,
    build_basis,
    candidate_matrix,
    forward_ols,
    units_from_selection,
)
from thermorust.identification.stability import linearization_radii, stabilize_linear_part

FloatArray = npt.NDArray[np.float64]


class Experiment(Protocol):
    """What the fit needs from a dataset (thermorust.identification.dataset.Dataset satisfies it)."""

    @property
    def inputs_w(self) -> FloatArray: ...

    @property
    def outputs_c(self) -> FloatArray: ...

    @property
    def sample_time_s(self) -> float: ...


@dataclass
class FitOptions:
    """Model structure and fitting settings. ``nonlinear=False`` gives the linear ARX model."""

    output_lags: int = 2
    input_lags: int = 2
    nonlinear: bool = True
    # "level" fits T(t); "increment" fits T(t) - T(t-1). With the linear part fitted jointly the
    # two are the same least-squares problem; the option exists for refinement and comparison.
    target: str = "level"
    train_fraction: float = 0.75
    wavelet: WaveletOptions = field(default_factory=WaveletOptions)
    refine_iterations: int = 0  # scipy least_squares evaluations per output after OLS; 0 = off

    def validate(self) -> None:
        if self.output_lags < 1 or self.input_lags < 1:
            raise ValueError(f"output_lags = {self.output_lags}, input_lags = {self.input_lags}; both must be >= 1")
        if self.target not in TARGETS:
            raise ValueError(f"target = {self.target!r}; allowed: {TARGETS}")
        if not 0.0 < self.train_fraction <= 1.0:
            raise ValueError(f"train_fraction = {self.train_fraction}; must be in (0, 1]")
        w = self.wavelet
        if w.levels < 1 or w.max_units < 0 or w.max_candidates_per_level < 1 or w.gcv_penalty <= 0:
            raise ValueError(f"wavelet options out of range: {w}")
        if self.refine_iterations < 0:
            raise ValueError(f"refine_iterations = {self.refine_iterations}; must be >= 0")


def _experiments(datasets: Experiment | Sequence[Experiment]) -> list[Experiment]:
    if isinstance(datasets, Sequence):
        out = list(datasets)
    else:
        out = [datasets]
    if not out:
        raise ValueError("datasets is empty; give at least one experiment")
    return out


def fit_narx(datasets: Experiment | Sequence[Experiment], options: FitOptions | None = None) -> NarxModel:
    """Identify the NARX model (wavelet network per zone, or linear ARX with nonlinear=False)."""
    opts = options or FitOptions()
    opts.validate()
    t0 = time.perf_counter()
    exps = _experiments(datasets)
    ts = float(exps[0].sample_time_s)
    z, h = exps[0].outputs_c.shape[1], exps[0].inputs_w.shape[1]
    na, nb = opts.output_lags, opts.input_lags
    trains: list[tuple[FloatArray, FloatArray]] = []
    for i, e in enumerate(exps):
        y, u = np.asarray(e.outputs_c, dtype=np.float64), np.asarray(e.inputs_w, dtype=np.float64)
        if y.shape[1] != z or u.shape[1] != h:
            raise ValueError(f"dataset {i} has {y.shape[1]} zones / {u.shape[1]} heaters; dataset 0 has {z} / {h}")
        if float(e.sample_time_s) != ts:
            raise ValueError(f"dataset {i} has sample_time_s = {e.sample_time_s}; dataset 0 has {ts}")
        if not (np.all(np.isfinite(y)) and np.all(np.isfinite(u))):
            raise ValueError(f"dataset {i} contains NaN or infinite samples")
        n_train = int(np.floor(opts.train_fraction * y.shape[0]))
        trains.append((y[:n_train], u[:n_train]))
    y_all = np.concatenate([t[0] for t in trains])
    u_all = np.concatenate([t[1] for t in trains])
    y_off, y_sc = y_all.mean(axis=0), y_all.std(axis=0)
    u_off, u_sc = u_all.mean(axis=0), u_all.std(axis=0)
    y_sc = np.where(y_sc > 1e-12, y_sc, 1.0)
    u_sc = np.where(u_sc > 1e-12, u_sc, 1.0)
    xs_parts, ts_parts = [], []
    for y, u in trains:
        x, t = build_regressors((y - y_off) / y_sc, (u - u_off) / u_sc, na, nb)
        xs_parts.append(x)
        ts_parts.append(t)
    xs = np.concatenate(xs_parts)
    targ = np.concatenate(ts_parts)
    if opts.target == "increment":
        targ = targ - xs[:, :z]
    n_samples = xs.shape[0]

    basis = build_basis(xs, opts.wavelet, opts.nonlinear and opts.wavelet.max_units > 0)
    # The linear columns [1, (x - r) P] are orthogonal (PCA scores), so projections need no QR
    # and every solve below is small: few LAPACK calls on big arrays (they crawl when the BLAS
    # threads compete for busy cores).
    q_lin, lin_norms = basis.lin_basis, basis.lin_norms
    e_lin = targ - q_lin @ (q_lin.T @ targ)
    phi = candidate_matrix(basis)
    if phi.shape[1]:
        phi_perp = phi - q_lin @ (q_lin.T @ phi)
        gram = phi_perp.T @ phi_perp
        hmat = phi_perp.T @ e_lin
        del phi_perp
    t_basis = time.perf_counter() - t0

    outputs: list[OutputFunction] = []
    zone_info: list[dict[str, Any]] = []
    npl = q_lin.shape[1]
    for j in range(z):
        sel: list[int] = []
        gcv: list[float] = []
        if phi.shape[1]:
            res = forward_ols(gram, hmat[:, j], float(e_lin[:, j] @ e_lin[:, j]), n_samples, npl, opts.wavelet)
            sel, gcv = res.selected[: res.n_chosen], res.gcv
        a_units = np.zeros(0)
        rest = targ[:, j]
        if sel:
            # least squares on [lin, Phi_S]: units from the Gram system of the orthogonalised
            # candidates, then the linear part from what they leave
            g_ss = gram[np.ix_(sel, sel)]
            a_units = np.asarray(np.linalg.lstsq(g_ss, hmat[sel, j], rcond=1e-12)[0], dtype=np.float64)
            rest = rest - phi[:, sel] @ a_units
        theta_lin = (q_lin.T @ rest) / lin_norms
        coef = np.concatenate([theta_lin, a_units])
        s_units, w_units = (
            units_from_selection(basis, sel, coef[npl:])
            if sel
            else (UnitSet.empty(basis.q_mat.shape[1]), UnitSet.empty(basis.q_mat.shape[1]))
        )
        f = OutputFunction(
            float(coef[0]), basis.r.copy(), basis.p.copy(), coef[1:npl].copy(), basis.q_mat.copy(), s_units, w_units
        )
        if opts.refine_iterations and f.n_units:
            from thermorust.identification.narx.refine import refine_output

            f = refine_output(f, xs, targ[:, j], opts.refine_iterations)
        resid = f.evaluate(xs) - targ[:, j]
        outputs.append(f)
        zone_info.append(
            {
                "units": f.n_units,
                "scaling_functions": len(f.scaling),
                "wavelets": len(f.wavelets),
                "gcv_min": float(min(gcv)) if gcv else None,
                "train_rmse_c": float(np.sqrt(np.mean(resid**2)) * y_sc[j]),
            }
        )
    info = {
        "n_train_samples": n_samples,
        "n_experiments": len(exps),
        "n_candidates": int(phi.shape[1]),
        "nonlinear_dims": int(basis.q_mat.shape[1]),
        "linear_dims": int(basis.p.shape[1]),
        "fit_seconds": time.perf_counter() - t0,
        "basis_seconds": t_basis,
        "options": asdict(opts),
        "zones": zone_info,
        # recognises the training experiments later (validate scores only their held-out tails)
        "training_fingerprints": [fingerprint(e.outputs_c, e.inputs_w) for e in exps],
    }
    x_phys = np.concatenate([build_regressors(y, u, na, nb)[0] for y, u in trains])
    dom = build_domain(x_phys, y_all, u_all)
    model = NarxModel(z, h, na, nb, ts, opts.target, y_off, y_sc, u_off, u_sc, outputs, info, dom)
    # bounded free run everywhere (identification/stability.py)
    info["stability"] = stabilize_linear_part(model, xs=xs, targets=targ)
    spread = x_phys[np.linspace(0, x_phys.shape[0] - 1, min(60, x_phys.shape[0])).astype(int)]
    info["stability"]["linearization_radius_max"] = float(linearization_radii(model, spread).max())
    return model
