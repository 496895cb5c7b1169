"""Fit a MIMO NARX wavelet-network model on one or several experiments.

Each experiment contributes regressors built from its own samples only (no regressor ever spans
two experiments). Training uses the first ``train_fraction`` of every experiment, so the
held-out tail is what :func:`thermorust.identification.validation.validate` tests on.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from thermorust.identification.coverage import fingerprint
from thermorust.identification.domain import build_domain
from thermorust.identification.narx.model import TARGETS, NarxModel, build_regressors, filter_states
from thermorust.identification.narx.neighbourhood import default_radius, grids_from, neighbours, regressor_index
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
    # Heater filters (the heat stored in the elements, see narx/model.py): how many, and their
    # time constants (s); None identifies them from the data (identify_filter_time_constants).
    heater_filters: int = 0
    heater_filter_tau_s: tuple[float, ...] | None = None
    # Neighbourhood NARX (narx/neighbourhood.py): each zone's function sees the zones and heaters
    # within this many heater pitches; None = default_radius(zones) (the whole bank for small
    # banks, the paper's 15 included), inf = the whole bank. The grids (rows, cols) default to
    # the plant configuration the datasets carry.
    neighbourhood_radius: float | None = None
    zone_grid: tuple[int, int] | None = None
    heater_grid: tuple[int, int] | None = None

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
        if isinstance(self.heater_filters, bool) or not isinstance(self.heater_filters, int) or self.heater_filters < 0:
            raise ValueError(f"invalid heater_filters = {self.heater_filters!r}: allowed an integer >= 0")
        rad = self.neighbourhood_radius
        if rad is not None and (
            isinstance(rad, bool) or not isinstance(rad, (int, float)) or math.isnan(rad) or rad <= 0
        ):
            raise ValueError(
                f"invalid neighbourhood_radius = {rad!r}: allowed None (default), a number > 0 (heater pitches) or inf"
            )
        if (self.zone_grid is None) != (self.heater_grid is None):
            raise ValueError(
                f"zone_grid = {self.zone_grid!r}, heater_grid = {self.heater_grid!r}: give both (rows, cols) or neither"
            )
        if self.heater_filter_tau_s is not None:
            taus = tuple(self.heater_filter_tau_s)
            if len(taus) != self.heater_filters or not all(np.isfinite(t) and t > 0 for t in taus):
                raise ValueError(
                    f"invalid heater_filter_tau_s = {self.heater_filter_tau_s!r}: allowed None (identify) or "
                    f"{self.heater_filters} finite time constants > 0 (s), one per heater filter"
                )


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
    tau_search: dict[str, Any] | None = None
    if opts.heater_filters and opts.heater_filter_tau_s is None:
        taus, tau_search = identify_filter_time_constants(exps, opts)
    else:
        taus = tuple(opts.heater_filter_tau_s or ())
    poles = np.exp(-ts / np.asarray(taus, dtype=np.float64))
    z, h = exps[0].outputs_c.shape[1], exps[0].inputs_w.shape[1]
    na, nb = opts.output_lags, opts.input_lags
    trains: list[tuple[FloatArray, FloatArray, FloatArray]] = []
    for i, e in enumerate(exps):
        y, u = np.asarray(e.outputs_c, dtype=np.float64), np.asarray(e.inputs_w, dtype=np.float64)
        if y.shape[1] != z or u.shape[1] != h:
            raise ValueError(f"dataset {i} has {y.shape[1]} zones / {u.shape[1]} heaters; dataset 0 has {z} / {h}")
        if float(e.sample_time_s) != ts:
            raise ValueError(f"dataset {i} has sample_time_s = {e.sample_time_s}; dataset 0 has {ts}")
        if not (np.all(np.isfinite(y)) and np.all(np.isfinite(u))):
            raise ValueError(f"dataset {i} contains NaN or infinite samples")
        n_train = int(np.floor(opts.train_fraction * y.shape[0]))
        # filter states from the experiment's start (heaters cold): physical W, scaled like u below
        w = filter_states(u, poles)[:n_train] if taus else np.zeros((n_train, 0))
        trains.append((y[:n_train], u[:n_train], w))
    y_all = np.concatenate([t[0] for t in trains])
    u_all = np.concatenate([t[1] for t in trains])
    y_off, y_sc = y_all.mean(axis=0), y_all.std(axis=0)
    u_off, u_sc = u_all.mean(axis=0), u_all.std(axis=0)
    y_sc = np.where(y_sc > 1e-12, y_sc, 1.0)
    u_sc = np.where(u_sc > 1e-12, u_sc, 1.0)
    xs_parts, ts_parts = [], []
    for y, u, w in trains:
        ws = (w - np.tile(u_off, len(taus))) / np.tile(u_sc, len(taus))
        x, t = build_regressors((y - y_off) / y_sc, (u - u_off) / u_sc, na, nb, ws)
        xs_parts.append(x)
        ts_parts.append(t)
    xs = np.concatenate(xs_parts)
    targ = np.concatenate(ts_parts)
    if opts.target == "increment":
        targ = targ - xs[:, :z]
    n_samples = xs.shape[0]
    nf = len(taus)
    neighbourhood, index = _neighbourhoods(exps, opts, z, h, nf)
    if index is not None:
        outputs, zone_info, dims = _fit_local(xs, targ, index, y_sc, opts)
        t_basis = 0.0
        n_cand = int(max(d[2] for d in dims))
        nl_dims, lin_dims = int(max(d[0] for d in dims)), int(max(d[1] for d in dims))
    else:
        outputs, zone_info, t_basis, n_cand, nl_dims, lin_dims = _fit_global(xs, targ, y_sc, opts, t0)
    info = {
        "n_train_samples": n_samples,
        "n_experiments": len(exps),
        "n_candidates": n_cand,
        "nonlinear_dims": nl_dims,
        "linear_dims": lin_dims,
        "fit_seconds": time.perf_counter() - t0,
        "basis_seconds": t_basis,
        "options": _options_record(opts),
        "neighbourhood": neighbourhood,
        "zones": zone_info,
        # recognises the training experiments later (validate scores only their held-out tails)
        "training_fingerprints": [fingerprint(e.outputs_c, e.inputs_w) for e in exps],
    }
    if tau_search is not None:
        info["heater_filter_search"] = tau_search
    # the domain lives in the physical regressor, filter states included (the controller's X_op)
    x_phys = np.concatenate([build_regressors(y, u, na, nb, w)[0] for y, u, w in trains])
    dom = build_domain(x_phys, y_all, u_all)
    model = NarxModel(
        z,
        h,
        na,
        nb,
        ts,
        opts.target,
        y_off,
        y_sc,
        u_off,
        u_sc,
        outputs,
        info,
        input_filter_tau_s=tuple(taus),
        validity_domain=dom,
    )
    # bounded free run everywhere (identification/stability.py)
    info["stability"] = stabilize_linear_part(model, xs=xs, targets=targ)
    spread = x_phys[np.linspace(0, x_phys.shape[0] - 1, min(60, x_phys.shape[0])).astype(int)]
    info["stability"]["linearization_radius_max"] = float(linearization_radii(model, spread).max())
    return model


def _options_record(opts: FitOptions) -> dict[str, Any]:
    d = asdict(opts)
    rad = d.get("neighbourhood_radius")
    if rad is not None and not math.isfinite(rad):
        d["neighbourhood_radius"] = "inf"  # the model file is strict JSON (no Infinity)
    return d


def _neighbourhoods(
    exps: Sequence[Experiment], opts: FitOptions, z: int, h: int, nf: int
) -> tuple[dict[str, Any], list[npt.NDArray[np.int64]] | None]:
    """The fit's neighbourhood record and each zone's regressor positions (None: whole bank)."""
    radius = opts.neighbourhood_radius
    explicit = radius is not None
    rad = float(radius) if radius is not None else default_radius(z)
    if opts.zone_grid is not None and opts.heater_grid is not None:
        grids: tuple[tuple[int, int], tuple[int, int]] | None = (tuple(opts.zone_grid), tuple(opts.heater_grid))  # type: ignore[assignment]  # (rows, cols) pairs
    else:
        grids = grids_from(exps, z, h)
    rec: dict[str, Any] = {"radius": rad if math.isfinite(rad) else None, "zone_grid": None, "heater_grid": None}
    if not math.isfinite(rad):
        return rec, None
    if grids is None:
        if explicit:
            raise ValueError(
                f"neighbourhood_radius = {rad:g} needs the bank's grids: give zone_grid and heater_grid, or "
                "datasets that carry their plant configuration"
            )
        rec["radius"] = None  # grids unknown: the whole bank
        return rec, None
    (zr, zc), (hr, hc) = grids
    if zr * zc != z or hr * hc != h:
        raise ValueError(f"zone_grid {grids[0]} / heater_grid {grids[1]} do not match {z} zones / {h} heaters")
    zs, hs = neighbours(grids[0], grids[1], rad)
    rec.update(zone_grid=list(grids[0]), heater_grid=list(grids[1]))
    if all(a.size == z for a in zs) and all(b.size == h for b in hs):
        rec["radius"] = None  # the radius covers the bank: the global model
        return rec, None
    index = [regressor_index(a, b, z, h, opts.output_lags, opts.input_lags, nf) for a, b in zip(zs, hs, strict=True)]
    rec["zones_per_zone"] = [int(min(a.size for a in zs)), int(max(a.size for a in zs))]
    rec["heaters_per_zone"] = [int(min(b.size for b in hs)), int(max(b.size for b in hs))]
    rec["regressors_per_zone"] = [int(min(i.size for i in index)), int(max(i.size for i in index))]
    return rec, index


def _zone_function(
    basis: Any,
    phi: FloatArray,
    gram: FloatArray | None,
    h_j: FloatArray | None,
    e_lin_j: FloatArray,
    t_j: FloatArray,
    opts: FitOptions,
    shared: tuple[FloatArray, FloatArray, FloatArray],
    index: npt.NDArray[np.int64] | None,
) -> tuple[OutputFunction, list[float]]:
    """One zone's wavelet network: units by forward OLS, then the linear part from what they leave."""
    q_lin, lin_norms = basis.lin_basis, basis.lin_norms
    npl = q_lin.shape[1]
    sel: list[int] = []
    gcv: list[float] = []
    if phi.shape[1] and gram is not None and h_j is not None:
        res = forward_ols(gram, h_j, float(e_lin_j @ e_lin_j), t_j.shape[0], npl, opts.wavelet)
        sel, gcv = res.selected[: res.n_chosen], res.gcv
    a_units = np.zeros(0)
    rest = t_j
    if sel:
        # least squares on [lin, Phi_S]: units from the Gram system of the orthogonalised
        # candidates, then the linear part from what they leave
        g_ss = gram[np.ix_(sel, sel)]  # type: ignore[index]  # gram is set whenever sel is
        a_units = np.asarray(np.linalg.lstsq(g_ss, h_j[sel], rcond=1e-12)[0], dtype=np.float64)  # type: ignore[index]
        rest = rest - phi[:, sel] @ a_units
    theta_lin = (q_lin.T @ rest) / lin_norms
    coef = np.concatenate([theta_lin, a_units])
    q = basis.q_mat.shape[1]
    s_units, w_units = units_from_selection(basis, sel, coef[npl:]) if sel else (UnitSet.empty(q), UnitSet.empty(q))
    r, p, qm = shared
    return OutputFunction(float(coef[0]), r, p, coef[1:npl].copy(), qm, s_units, w_units, index), gcv


def _zone_record(f: OutputFunction, xs: FloatArray, t_j: FloatArray, gcv: list[float], y_sc: float) -> dict[str, Any]:
    resid = f.evaluate(xs) - t_j
    return {
        "units": f.n_units,
        "scaling_functions": len(f.scaling),
        "wavelets": len(f.wavelets),
        "gcv_min": float(min(gcv)) if gcv else None,
        "train_rmse_c": float(np.sqrt(np.mean(resid**2)) * y_sc),
        "regressors": f.n_inputs,
    }


def _fit_local(
    xs: FloatArray, targ: FloatArray, index: list[npt.NDArray[np.int64]], y_sc: FloatArray, opts: FitOptions
) -> tuple[list[OutputFunction], list[dict[str, Any]], list[tuple[int, int, int]]]:
    """Neighbourhood model: every zone's basis (PCA, whitening, candidates) on its own regressors.
    Memory is one zone's candidate matrix and Gram at a time, whatever the bank size."""
    nonlinear = opts.nonlinear and opts.wavelet.max_units > 0
    outputs: list[OutputFunction] = []
    zone_info: list[dict[str, Any]] = []
    dims: list[tuple[int, int, int]] = []
    for j, ix in enumerate(index):
        xl = np.ascontiguousarray(xs[:, ix])
        basis = build_basis(xl, opts.wavelet, nonlinear)
        t_j = targ[:, j]
        phi = candidate_matrix(basis)
        e_lin, gram, h_j = _linear_residual_and_gram(basis.lin_basis, t_j, phi)
        f, gcv = _zone_function(basis, phi, gram, h_j, e_lin, t_j, opts, (basis.r, basis.p, basis.q_mat), ix)
        if f.p.shape[0] == f.p.shape[1]:
            # full rank (the usual case for a small neighbourhood): P is orthogonal, so with
            # P' = I and L' = P L the function is the same and the file need not store P
            f = OutputFunction(f.offset, f.r, np.eye(f.p.shape[0]), f.p @ f.l_coef, f.q_mat, f.scaling, f.wavelets, ix)
        if opts.refine_iterations and f.n_units:
            from thermorust.identification.narx.refine import refine_output

            f = refine_output(f, xs, t_j, opts.refine_iterations)
        outputs.append(f)
        zone_info.append(_zone_record(f, xs, t_j, gcv, float(y_sc[j])))
        dims.append((int(basis.q_mat.shape[1]), int(basis.p.shape[1]), int(phi.shape[1])))
    return outputs, zone_info, dims


def _linear_residual_and_gram(
    q_lin: FloatArray, targ: FloatArray, phi: FloatArray
) -> tuple[FloatArray, FloatArray | None, FloatArray | None]:
    """The targets' residual after the linear columns q_lin (orthonormal), and the Gram matrix and
    right-hand side of the candidate units projected off those columns (None without candidates)."""
    e_lin = targ - q_lin @ (q_lin.T @ targ)
    if not phi.shape[1]:
        return e_lin, None, None
    phi_perp = phi - q_lin @ (q_lin.T @ phi)
    return e_lin, phi_perp.T @ phi_perp, phi_perp.T @ e_lin


def _fit_global(
    xs: FloatArray, targ: FloatArray, y_sc: FloatArray, opts: FitOptions, t0: float
) -> tuple[list[OutputFunction], list[dict[str, Any]], float, int, int, int]:
    """Every zone on the whole regressor: one basis and one candidate Gram shared by all zones."""
    z = targ.shape[1]
    basis = build_basis(xs, opts.wavelet, opts.nonlinear and opts.wavelet.max_units > 0)
    # The linear columns [1, (x - r) P] are orthogonal (PCA scores), so projections need no QR
    # and every solve below is small: few LAPACK calls on big arrays (they crawl when the BLAS
    # threads compete for busy cores).
    phi = candidate_matrix(basis)
    e_lin, gram, hmat = _linear_residual_and_gram(basis.lin_basis, targ, phi)
    t_basis = time.perf_counter() - t0

    outputs: list[OutputFunction] = []
    # one copy of the basis shared by every zone (the file stores it once too): per-zone copies
    # of P (n x n) were 2.8 GB at 240 zones
    shared = (basis.r.copy(), basis.p.copy(), basis.q_mat.copy())
    zone_info: list[dict[str, Any]] = []
    for j in range(z):
        h_j = hmat[:, j] if hmat is not None else None
        f, gcv = _zone_function(basis, phi, gram, h_j, e_lin[:, j], targ[:, j], opts, shared, None)
        if opts.refine_iterations and f.n_units:
            from thermorust.identification.narx.refine import refine_output

            f = refine_output(f, xs, targ[:, j], opts.refine_iterations)
        outputs.append(f)
        zone_info.append(_zone_record(f, xs, targ[:, j], gcv, float(y_sc[j])))
    return outputs, zone_info, t_basis, int(phi.shape[1]), int(basis.q_mat.shape[1]), int(basis.p.shape[1])


@dataclass
class _Segment:
    inputs_w: FloatArray
    outputs_c: FloatArray
    sample_time_s: float


#: candidate heater-filter time constants (s): 30 s .. 20 min, log-spaced (the element lags the
#: command by about 100-230 s; the sheet itself by several minutes)
TAU_GRID_S = tuple(float(v) for v in np.round(np.geomspace(30.0, 1200.0, 12), 1))
TAU_SCORE_HORIZON = 30  # N-step horizon (samples) the time constant is chosen on


def identify_filter_time_constants(
    datasets: Sequence[Experiment], opts: FitOptions, grid_s: Sequence[float] = TAU_GRID_S
) -> tuple[tuple[float, ...], dict[str, Any]]:
    """Heater-filter time constants from the TRAINING data only.

    Each filter's tau is picked in turn (greedily, the earlier ones fixed) on a grid: a linear ARX
    model with those filters is fitted on the first 80 % of each experiment's training part and
    scored by the RMSE of its ``TAU_SCORE_HORIZON``-step predictions on the last 20 % (the test
    25 % is never seen). Linear fits keep the search cheap; the wavelet network is fitted once,
    with the chosen constants.
    """
    from thermorust.identification.validation import n_step_predictions

    fits, scores = [], []
    for e in datasets:
        y, u = np.asarray(e.outputs_c, dtype=np.float64), np.asarray(e.inputs_w, dtype=np.float64)
        n_train = int(np.floor(opts.train_fraction * y.shape[0]))
        n_fit = int(np.floor(0.8 * n_train))
        fits.append(_Segment(u[:n_fit], y[:n_fit], float(e.sample_time_s)))
        scores.append((y[n_fit:n_train], u[n_fit:n_train], u[:n_fit]))
    chosen: list[float] = []
    table: list[dict[str, Any]] = []
    for _ in range(opts.heater_filters):
        best: tuple[float, float] | None = None
        for tau in grid_s:
            trial = (*chosen, float(tau))
            sub = FitOptions(
                output_lags=opts.output_lags,
                input_lags=opts.input_lags,
                nonlinear=False,
                train_fraction=1.0,
                heater_filters=len(trial),
                heater_filter_tau_s=trial,
            )
            model = fit_narx(fits, sub)
            sq, cnt = 0.0, 0
            for y_s, u_s, u_before in scores:
                if y_s.shape[0] <= model.max_lag + TAU_SCORE_HORIZON:
                    continue
                w_before = model.filter_states(u_before)[-1]
                pred = n_step_predictions(model, y_s, u_s, TAU_SCORE_HORIZON, w_before)[:, -1]
                ok = np.all(np.isfinite(pred), axis=1)
                tgt = y_s[model.max_lag + TAU_SCORE_HORIZON - 1 :][: int(ok.sum())]
                sq += float(np.sum((pred[ok][: tgt.shape[0]] - tgt) ** 2))
                cnt += tgt.size
            rmse = float(np.sqrt(sq / cnt)) if cnt else float("inf")
            table.append({"time_constants_s": list(trial), "rmse_c": rmse})
            if best is None or rmse < best[1]:
                best = (float(tau), rmse)
        if best is None:
            raise ValueError("no training data long enough to identify the heater filter time constants")
        chosen.append(best[0])
    return tuple(chosen), {"horizon": TAU_SCORE_HORIZON, "grid_s": list(grid_s), "trials": table}
