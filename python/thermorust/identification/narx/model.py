"""MIMO NARX model: one wavelet-network output function per zone on a shared regressor.

Regressor layout (physical units, deg C and W), for output lags na, input lags nb and heater
filters with time constants tau_1..tau_nf:

    X_t = [T(t-1) (Z values), ..., T(t-na), u(t-1) (H values), ..., u(t-nb), w_1(t-1), ..., w_nf(t-1)]

and T(t) = F(X_t). w_f is a first-order filter of each heater's power, the heat stored in the
ceramic element (its surface lags the command by minutes, far beyond nb samples):

    w_f(k) = a_f w_f(k-1) + (1 - a_f) u(k),   a_f = exp(-Ts / tau_f),   w_f = 0 W before a run

so w_f(t-1) summarises u(t-1), u(t-2), ... (unit DC gain: w_f holds u once u has been held).
w_f is scaled with the power's offset and scale. Internally every regressor entry and output is
scaled, (v - offset) / scale, with the offsets and scales of the training data. With
``target == "increment"`` each output function models the scaled increment T_j(t) - T_j(t-1) and
the model adds T_j(t-1) back.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from thermorust._core import WaveletNarx
from thermorust.identification.narx import io
from thermorust.identification.narx.linearize import linearize
from thermorust.identification.narx.wavenet import OutputFunction

FloatArray = npt.NDArray[np.float64]

TARGETS = ("level", "increment")


def _as_2d(name: str, value: npt.ArrayLike, ncols: int) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != ncols:
        raise ValueError(f"{name} has shape {arr.shape}; expected (rows, {ncols})")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or infinite values; all entries must be finite")
    return arr


@dataclass
class NarxModel:
    """Identified MIMO NARX model (see the module docstring for the regressor layout)."""

    n_zones: int
    n_heaters: int
    output_lags: int
    input_lags: int
    sample_time_s: float
    target: str
    y_offset: FloatArray
    y_scale: FloatArray
    u_offset: FloatArray
    u_scale: FloatArray
    outputs: list[OutputFunction]
    fit_info: dict[str, Any] = field(default_factory=dict)
    #: heater-filter time constants tau_f (s); empty: the plain NARX of file version 1
    input_filter_tau_s: tuple[float, ...] = ()
    # where the training data lay (thermorust.identification.domain.ValidityDomain); None for old files
    validity_domain: Any = None
    _groups: list[tuple[OutputFunction, list[int]]] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.target not in TARGETS:
            raise ValueError(f"target = {self.target!r}; allowed: {TARGETS}")
        if self.output_lags < 1 or self.input_lags < 1:
            raise ValueError(f"output_lags = {self.output_lags}, input_lags = {self.input_lags}; both must be >= 1")
        for name, arr, n in (
            ("y_offset", self.y_offset, self.n_zones),
            ("y_scale", self.y_scale, self.n_zones),
            ("u_offset", self.u_offset, self.n_heaters),
            ("u_scale", self.u_scale, self.n_heaters),
        ):
            a = np.asarray(arr, dtype=np.float64)
            if a.shape != (n,) or not np.all(np.isfinite(a)):
                raise ValueError(f"{name} must be {n} finite values, got shape {a.shape}")
            setattr(self, name, a)
        if np.any(self.y_scale <= 0) or np.any(self.u_scale <= 0):
            raise ValueError("y_scale and u_scale must be > 0")
        self.input_filter_tau_s = tuple(float(t) for t in self.input_filter_tau_s)
        for i, tau in enumerate(self.input_filter_tau_s):
            if not (np.isfinite(tau) and tau > 0):
                raise ValueError(f"invalid input_filter_tau_s[{i}] = {tau!r}: allowed a finite number > 0 (s)")
        if len(self.outputs) != self.n_zones:
            raise ValueError(f"{len(self.outputs)} output functions for n_zones = {self.n_zones}")
        for j, f in enumerate(self.outputs):
            if f.index is None and f.n_inputs != self.n_regressors:
                raise ValueError(
                    f"output function {j} takes {f.n_inputs} regressors; the layout has {self.n_regressors}"
                )
            if f.index is not None:
                idx = f.index
                if idx.shape != (f.n_inputs,) or (idx.size and (idx.min() < 0 or idx.max() >= self.n_regressors)):
                    raise ValueError(
                        f"output function {j}: regressor index {idx.tolist()} must hold {f.n_inputs} positions "
                        f"in 0..{self.n_regressors - 1}"
                    )
                if np.any(np.diff(idx) <= 0):
                    raise ValueError(f"output function {j}: regressor index must be strictly increasing")
        # outputs that share centring, whitening and neighbourhood evaluate (x - r) Q once
        self._groups = []
        for j, f in enumerate(self.outputs):
            for head, members in self._groups:
                same_index = (head.index is None and f.index is None) or (
                    head.index is not None and f.index is not None and np.array_equal(head.index, f.index)
                )
                if same_index and np.array_equal(head.r, f.r) and np.array_equal(head.q_mat, f.q_mat):
                    members.append(j)
                    break
            else:
                self._groups.append((f, [j]))

    # ----------------------------------------------------------------- layout
    @property
    def lags(self) -> tuple[int, int]:
        """(output lags, input lags)."""
        return (self.output_lags, self.input_lags)

    @property
    def max_lag(self) -> int:
        return max(self.output_lags, self.input_lags)

    @property
    def n_filters(self) -> int:
        return len(self.input_filter_tau_s)

    @property
    def filter_poles(self) -> FloatArray:
        """a_f = exp(-Ts / tau_f) per filter."""
        return np.exp(-float(self.sample_time_s) / np.asarray(self.input_filter_tau_s, dtype=np.float64))

    @property
    def n_regressors(self) -> int:
        return self.n_zones * self.output_lags + self.n_heaters * (self.input_lags + self.n_filters)

    def filter_states(self, u: npt.ArrayLike, w_before: npt.ArrayLike | None = None) -> FloatArray:
        """Heater-filter states after each input: (N, H) -> (N, nf*H); row k = [w_1(k), ..., w_nf(k)].

        ``w_before`` (nf*H,) is the state before u[0] (default 0 W: heaters cold).
        """
        uu = _as_2d("u", u, self.n_heaters)
        return filter_states(uu, self.filter_poles, w_before)

    @property
    def is_neighbourhood(self) -> bool:
        """True when some zone's function sees only part of the regressor (file version 4)."""
        return any(f.index is not None for f in self.outputs)

    @property
    def n_parameters(self) -> int:
        """Stored numbers of the output functions (offsets, L, units; each distinct basis once;
        an identity P, as a full-rank neighbourhood basis has, is not stored)."""
        seen: set[int] = set()
        total = 0
        for f in self.outputs:
            total += 1 + f.l_coef.size + sum(u.coefficient.size * (2 + f.q) for u in (f.scaling, f.wavelets))
            if id(f.r) not in seen:  # a shared basis is one array object (fit and file alike)
                seen.add(id(f.r))
                total += f.r.size + f.q_mat.size + (0 if _is_identity(f.p) else f.p.size)
        return total

    @property
    def is_linear(self) -> bool:
        return all(f.n_units == 0 for f in self.outputs)

    def regressor_names(self) -> list[str]:
        names = [f"T{j}(t-{k})" for k in range(1, self.output_lags + 1) for j in range(self.n_zones)]
        names += [f"u{h}(t-{k})" for k in range(1, self.input_lags + 1) for h in range(self.n_heaters)]
        names += [f"w{h}[tau={tau:g}s](t-1)" for tau in self.input_filter_tau_s for h in range(self.n_heaters)]
        return names

    @property
    def x_offset(self) -> FloatArray:
        nu = self.input_lags + self.n_filters
        return np.concatenate([np.tile(self.y_offset, self.output_lags), np.tile(self.u_offset, nu)])

    @property
    def x_scale(self) -> FloatArray:
        nu = self.input_lags + self.n_filters
        return np.concatenate([np.tile(self.y_scale, self.output_lags), np.tile(self.u_scale, nu)])

    def regressor(self, y_hist: npt.ArrayLike, u_hist: npt.ArrayLike) -> FloatArray:
        """X_t from past outputs and inputs; the LAST row of each is the most recent (t-1).

        y_hist: (>= output_lags, n_zones) deg C; u_hist: (>= input_lags, n_heaters) W. The heater
        filters run over all of u_hist from 0 W (the history starts with the heaters cold).
        """
        y = _as_2d("y_hist", y_hist, self.n_zones)
        u = _as_2d("u_hist", u_hist, self.n_heaters)
        if y.shape[0] < self.output_lags or u.shape[0] < self.input_lags:
            raise ValueError(
                f"y_hist has {y.shape[0]} rows and u_hist {u.shape[0]}; need >= {self.output_lags} and "
                f">= {self.input_lags}"
            )
        ys = [y[-k] for k in range(1, self.output_lags + 1)]
        us = [u[-k] for k in range(1, self.input_lags + 1)]
        ws = [self.filter_states(u)[-1]] if self.n_filters else []
        return np.concatenate(ys + us + ws)

    def build_regressors(self, y: npt.ArrayLike, u: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """All regressors of one experiment: X (N - max_lag, n) and targets T(t) (N - max_lag, Z).

        The experiment starts with the heaters cold (filter states 0 W before u[0]).
        """
        uu = _as_2d("u", u, self.n_heaters)
        w = self.filter_states(uu) if self.n_filters else None
        return build_regressors(_as_2d("y", y, self.n_zones), uu, self.output_lags, self.input_lags, w)

    # ------------------------------------------------------------- evaluation
    def _check_x(self, regressor: npt.ArrayLike) -> tuple[FloatArray, bool]:
        x = np.asarray(regressor, dtype=np.float64)
        single = x.ndim == 1
        x2 = x[None, :] if single else x
        if x2.ndim != 2 or x2.shape[1] != self.n_regressors:
            raise ValueError(
                f"regressor has shape {x.shape}; expected ({self.n_regressors},) or (N, {self.n_regressors})"
            )
        if not np.all(np.isfinite(x2)):
            raise ValueError("regressor contains NaN or infinite values")
        return x2, single

    def _scaled_outputs(self, xs: FloatArray) -> FloatArray:
        g = np.empty((xs.shape[0], self.n_zones))
        for head, members in self._groups:
            z = (head.local(xs) - head.r) @ head.q_mat if head.q else None
            for j in members:
                g[:, j] = self.outputs[j].evaluate(xs, z)
        if self.target == "increment":
            g += xs[:, : self.n_zones]
        return g

    def predict(self, regressor: npt.ArrayLike) -> FloatArray:
        """One-step prediction T(t) = F(X_t): (n,) -> (Z,) or (N, n) -> (N, Z), deg C."""
        x, single = self._check_x(regressor)
        xs = (x - self.x_offset) / self.x_scale
        y = self.y_offset + self.y_scale * self._scaled_outputs(xs)
        return y[0] if single else y

    def jacobian(self, regressor: npt.ArrayLike) -> FloatArray:
        """dT(t)/dX_t in physical units, analytic: (n,) -> (Z, n)."""
        x, single = self._check_x(regressor)
        if not single:
            raise ValueError("jacobian takes one regressor of shape (n,)")
        xs = (x - self.x_offset) / self.x_scale
        jac = np.zeros((self.n_zones, self.n_regressors))
        for j, f in enumerate(self.outputs):
            if f.index is None:
                jac[j] = f.gradient(xs)[0]
            else:  # zero outside the zone's neighbourhood
                jac[j, f.index] = f.local_gradient(xs)[0]
        if self.target == "increment":
            jac[np.arange(self.n_zones), np.arange(self.n_zones)] += 1.0
        return jac * self.y_scale[:, None] / self.x_scale[None, :]

    def simulate(self, y_init: npt.ArrayLike, u: npt.ArrayLike, w_before: npt.ArrayLike | None = None) -> FloatArray:
        """Free-run simulation (model output fed back).

        y_init: (max_lag, Z) outputs at times 0..max_lag-1; u: (N, H) inputs at times 0..N-1
        (u[k] acts over [k, k+1)). Returns (N, Z): rows < max_lag are y_init, row k >= max_lag is
        the model output driven by u[k-1], u[k-2], ... and its own past outputs. ``w_before``
        (nf*H,): the heater-filter state before u[0] (default 0 W).
        """
        y0 = _as_2d("y_init", y_init, self.n_zones)
        uu = _as_2d("u", u, self.n_heaters)
        m = self.max_lag
        if y0.shape[0] != m:
            raise ValueError(f"y_init has {y0.shape[0]} rows; expected max_lag = {m}")
        if uu.shape[0] < m:
            raise ValueError(f"u has {uu.shape[0]} rows; need at least max_lag = {m}")
        wb = None if w_before is None else np.asarray(w_before, dtype=np.float64)[None]
        return self.simulate_batch(y0[None], uu[None], wb)[0]

    def simulate_batch(self, y_init: FloatArray, u: FloatArray, w_before: FloatArray | None = None) -> FloatArray:
        """simulate() for B experiments at once: y_init (B, max_lag, Z), u (B, N, H) -> (B, N, Z);
        w_before (B, nf*H) the heater-filter states before u[:, 0] (default 0 W)."""
        nb, m = y_init.shape[0], self.max_lag
        n = u.shape[1]
        out = np.empty((nb, n, self.n_zones))
        out[:, :m] = y_init
        na, ni, nf, h = self.output_lags, self.input_lags, self.n_filters, self.n_heaters
        if nf:
            if w_before is None:
                w = np.zeros((nb, nf * h))
            else:
                w = np.asarray(w_before, dtype=np.float64)
                if w.shape != (nb, nf * h):
                    raise ValueError(f"w_before has shape {w.shape}; expected ({nb}, {nf * h})")
            a_rep = np.repeat(self.filter_poles, h)
            w_seq = np.empty((nb, n, nf * h))  # w_seq[:, k]: state after u[:, k]
            for k in range(n):
                w = a_rep * w + (1.0 - a_rep) * np.tile(u[:, k], (1, nf))
                w_seq[:, k] = w
        for k in range(m, n):
            parts = [out[:, k - i] for i in range(1, na + 1)] + [u[:, k - i] for i in range(1, ni + 1)]
            if nf:
                parts.append(w_seq[:, k - 1])
            x = np.concatenate(parts, axis=1)
            xs = (x - self.x_offset) / self.x_scale
            out[:, k] = self.y_offset + self.y_scale * self._scaled_outputs(xs)
        return out

    # ---------------------------------------------------------- linearization
    def linearize(self, regressor: npt.ArrayLike) -> tuple[FloatArray, ...]:
        """Affine state-space model at X_op: see :func:`thermorust.identification.narx.linearize.linearize`."""
        return linearize(self, regressor)

    # ---------------------------------------------------------------- files
    def to_dict(self) -> dict[str, Any]:
        return io.model_to_dict(self)

    def to_json(self) -> str:
        return io.model_to_json(self)

    @classmethod
    def from_dict(cls, d: Any, source: str = "<string>") -> NarxModel:
        """From a model file's JSON object; a bad file raises ModelFileError naming the field."""
        fields = io.model_fields_from_dict(d, source)
        try:
            return cls(**fields)
        except ValueError as exc:
            raise io.ModelFileError(f"model file {source}: {exc}") from None

    @classmethod
    def from_json(cls, text: str, source: str = "<string>") -> NarxModel:
        return cls.from_dict(io.parse_model_json(text, source), source)

    def save(self, path: str | Path) -> None:
        """Write the model file; through a temporary file and a rename, so an interrupted save
        (SIGTERM, Ctrl-C) leaves the old file or none, never half of one."""
        path = Path(path)
        tmp = path.with_name(path.name + ".part")
        try:
            tmp.write_text(self.to_json(), encoding="utf-8")
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)

    @classmethod
    def load(cls, path: str | Path) -> NarxModel:
        return cls.from_json(Path(path).read_text(encoding="utf-8"), source=str(path))

    def to_rust(self) -> WaveletNarx:
        """The same model as ``thermorust._core.WaveletNarx`` (evaluate, jacobian, linearize in Rust)."""
        return WaveletNarx.from_json(self.to_json())


def _is_identity(p: FloatArray) -> bool:
    return p.shape[0] == p.shape[1] and bool(np.array_equal(p, np.eye(p.shape[0])))


def filter_states(u: FloatArray, poles: npt.ArrayLike, w_before: npt.ArrayLike | None = None) -> FloatArray:
    """w_f(k) = a_f w_f(k-1) + (1 - a_f) u(k) for each pole a_f: (N, H) -> (N, nf*H), filter-major."""
    a = np.asarray(poles, dtype=np.float64).ravel()
    n, h = u.shape
    nf = a.shape[0]
    w = np.zeros(nf * h) if w_before is None else np.asarray(w_before, dtype=np.float64).copy()
    if w.shape != (nf * h,):
        raise ValueError(f"w_before has shape {w.shape}; expected ({nf * h},)")
    a_rep = np.repeat(a, h)
    out = np.empty((n, nf * h))
    u_rep = np.tile(u, (1, nf))
    for k in range(n):
        w = a_rep * w + (1.0 - a_rep) * u_rep[k]
        out[k] = w
    return out


def build_regressors(
    y: FloatArray, u: FloatArray, na: int, nb: int, w: FloatArray | None = None
) -> tuple[FloatArray, FloatArray]:
    """Regressors and targets of ONE experiment (never across experiment boundaries).

    ``w`` (N, nf*H): heater-filter states, row k after u[k] (:func:`filter_states`); T(t) gets w(t-1).
    """
    m = max(na, nb)
    n = y.shape[0]
    if y.shape[0] != u.shape[0]:
        raise ValueError(f"y has {y.shape[0]} samples but u has {u.shape[0]}; they must match")
    if n <= m:
        raise ValueError(f"an experiment has {n} samples; at least max_lag + 1 = {m + 1} are needed")
    parts = [y[m - k : n - k] for k in range(1, na + 1)] + [u[m - k : n - k] for k in range(1, nb + 1)]
    if w is not None and w.shape[1]:
        if w.shape[0] != n:
            raise ValueError(f"w has {w.shape[0]} samples but y has {n}; they must match")
        parts.append(w[m - 1 : n - 1])
    return np.concatenate(parts, axis=1), y[m:].copy()
