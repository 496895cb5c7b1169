"""NARX-MPC: re-linearize the NARX model every sample, solve the condensed linear MPC, apply u_0.

Timing (sample k at t_k = k Ts, NARX regressor X_t = [T(t-1..t-na), u(t-1..t-nb)], T(t) = F(X_t)):

- at t the controller has measured T(t) (this sample), T(t-1), ... and knows u(t-1), u(t-2), ...;
  the decision is u(t), which acts over [t, t + Ts) and first shows in T(t+1) = F(X_{t+1}).
- The MPC state is what is known at t without the decision:
  xi_t = [T(t), ..., T(t-na+1), u(t-1), ..., u(t-nb+1)],
  so X_{t+1} = [xi_t's outputs, u(t), xi_t's inputs] and the prediction starts from the
  measured T(t), not from the model's guess of it.
- The model is linearized (in Rust) at X_op = [T(t), ..., u_guess(t), u(t-1), ...], the regressor
  the first prediction will actually use, with u_guess(t) the previous plan's move for t. Then
  T(k+1) ~ C X_{k+1} + f + d with C = dF/dX(X_op), f = F(X_op) - C X_op.
- Offset-free tracking: d = T(t) - F(X_t), the measured minus the model-predicted output of this
  sample, held over the horizon (optionally low-pass filtered). It enters every predicted step's
  output update, so an operating point where the model's one-step prediction is biased by -d is
  predicted, with the current input, to stay where the plant is (d fed only to the output and
  not through the autoregression would predict a drift of about d / (1 - sum of AR gains)).

A failed or non-finite solve never leaves the heaters undefined: the MPC core returns its
fallback input (hold the previous input, or all off), and any exception in the step gives the
same fallback here; both are flagged in the returned step and logged.
"""
from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

log = logging.getLogger(__name__)
FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class ControlStep:
    """What a controller returns for one sample."""

    u: npt.NDArray[np.float64]
    predicted_c: npt.NDArray[np.float64] | None = None  # model prediction of y_{k+1}
    disturbance_c: npt.NDArray[np.float64] | None = None
    status: str = "solved"
    iterations: int = 0
    solve_time_s: float = 0.0
    step_time_s: float = 0.0
    fallback: bool = False
    max_slack: float = 0.0


DISTURBANCE_MODELS = ("equation", "none")
FALLBACKS = ("hold_previous", "all_off")
# MPC core settings these fields own: `extra` may not override them (u_max above the plant's
# limit, or a horizon the xi-model was not built for, would slip past the checks here).
_OWNED_MPC_KEYS = ("np", "nc", "alpha", "beta", "u_min", "u_max", "du_max", "output_upper", "t_over",
                   "constraint_steps", "slack_linear", "slack_quadratic", "fallback", "solver")


@dataclass(frozen=True)
class ControllerSettings:
    """NARX-MPC settings. Defaults are tuned on ``paper-sim``.

    Costs are in deg C^2 (tracking) and W^2 (moves): beta = 1e-4 makes a 100 W move cost as much
    as a 1 deg C error held for one step.

    The figures below are from ``benchmarks/loop_seeds.py`` (paper-sim, nominal plant, models from
    12000-sample random-level experiments, seeds 0-4 unless said; 2-core machine under load,
    2026-12-14); rerun it with the ``--set`` shown to check them.

    Why nc = 1 (one move, then held over the 2-minute horizon): the NARX model cannot see the
    heat stored in the ceramic heaters (their surface lags the command by ~100-230 s), so it
    under-predicts how far a zone keeps rising after its neighbours are cut. With nc >= 2 the QP
    plans "full power now, off later" and trusts that prediction: ``--set nc=3 --seeds 0 1 2``
    gave 2.9-4.5 C overshoot (and a 2.1-2.7 ms step). A held input must stay safe over the whole
    horizon, which cuts earlier: the defaults gave 0.09-0.26 C overshoot, 0.026-0.039 C average
    and 0.14-0.19 C maximum error after 1000 s, settling 372-408 s, 0.80-0.83 ms per step.
    The output bound is imposed at steps 1, 5 and 20, not all 20: all 20 steps
    (``--set constraint_steps=[1,...,20]``) gave slightly less overshoot (0.03-0.14 C), the same
    errors and settling within 0.01 C / 0 s, but a 3.1-4.3 ms step (7x more output rows).
    disturbance_gain = 0.5 low-pass filters the one-step residual: 0.05 lags the start-up
    transient (``--set disturbance_gain=0.05 --seeds 0 1 2``: 2.7-5.1 C overshoot); 1.0 gave
    0.06-0.20 C on seeds 0-2, as good as 0.5 there; 0.5 is kept as a margin against noisier
    models' residuals, which the autoregression amplifies over the horizon.
    """

    np: int = 20                 # prediction horizon [samples] (20 x 6 s = 2 min)
    nc: int = 1                  # control horizon [moves]; inputs held after nc (see the class notes)
    alpha: float = 1.0           # tracking weight [1/C^2]
    beta: float = 1e-4           # move weight [1/W^2]
    # prediction steps (1-based) that carry the soft output bound; None = 1, np/4 and np
    constraint_steps: tuple[int, ...] | None = None
    t_over: float = 0.0          # allowed overshoot above the reference [C] (paper: 0)
    slack_linear: float = 1e3    # soft output bound penalty, linear part
    slack_quadratic: float = 1e3  # soft output bound penalty, quadratic part
    du_max: float | None = None  # optional move limit [W per sample]
    fallback: str = "hold_previous"  # input applied when a solve fails: hold_previous | all_off
    # after this many consecutive failed steps every heater goes off, whatever `fallback` says:
    # holding a 500 W command while every solve fails would heat the sheet without feedback
    max_consecutive_fallbacks: int = 3
    disturbance: str = "equation"    # offset-free correction: equation | none
    disturbance_gain: float = 0.5    # filter gain of d in (0, 1]; 1 = newest residual only
    # QP solver: active_set (dense dual active set, warm started; clarabel re-solves a step it
    # fails on) or clarabel (interior point only)
    qp_method: str = "active_set"
    max_iter: int = 100              # clarabel interior-point iterations per solve
    solver_tol: float = 1e-6         # clarabel gap and feasibility tolerances (C, W scale)
    p_max_w: float = 500.0           # heater upper bound [W] (lower bound 0)
    extra: dict[str, Any] = field(default_factory=dict)  # passed through to the MPC core settings

    def __post_init__(self) -> None:
        def positive_int(name: str) -> None:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"controller setting {name} = {v!r} must be an integer >= 1")

        positive_int("np")
        positive_int("nc")
        positive_int("max_iter")
        positive_int("max_consecutive_fallbacks")
        if self.nc > self.np:
            raise ValueError(f"controller setting nc = {self.nc} must be <= np = {self.np}")
        if self.qp_method not in ("active_set", "clarabel"):
            raise ValueError(f"controller setting qp_method = {self.qp_method!r} must be 'active_set' or 'clarabel'")
        for name, lo, strict in (("alpha", 0.0, True), ("beta", 0.0, False), ("t_over", 0.0, False),
                                 ("slack_linear", 0.0, False), ("slack_quadratic", 0.0, False),
                                 ("p_max_w", 0.0, True), ("solver_tol", 0.0, True)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < lo or (strict and v == lo):
                raise ValueError(f"controller setting {name} = {v!r} must be a finite number {'>' if strict else '>='} {lo}")
        if self.constraint_steps is not None:
            steps = self.constraint_steps
            if (isinstance(steps, (str, bytes)) or not hasattr(steps, "__iter__") or not steps
                    or not all(isinstance(k, int) and not isinstance(k, bool) and 1 <= k <= self.np for k in steps)):
                raise ValueError(
                    f"controller setting constraint_steps = {steps!r} must be a non-empty list of steps in 1..np = {self.np}"
                )
            object.__setattr__(self, "constraint_steps", tuple(sorted(set(steps))))
        if self.du_max is not None and (isinstance(self.du_max, bool) or not isinstance(self.du_max, (int, float))
                                        or not math.isfinite(self.du_max) or not self.du_max > 0):
            raise ValueError(f"controller setting du_max = {self.du_max!r} must be a finite number > 0 or absent")
        if not isinstance(self.extra, dict):
            raise ValueError(f"controller setting extra = {self.extra!r} must be a table")
        owned = sorted(set(self.extra) & set(_OWNED_MPC_KEYS))
        if owned:
            raise ValueError(f"controller setting extra may not set {owned}: use the controller settings "
                             f"themselves (p_max_w for u_max; u_min is 0)")
        if self.fallback not in FALLBACKS:
            raise ValueError(f"controller setting fallback = {self.fallback!r}; allowed: {FALLBACKS}")
        if self.disturbance not in DISTURBANCE_MODELS:
            raise ValueError(f"controller setting disturbance = {self.disturbance!r}; allowed: {DISTURBANCE_MODELS}")
        if isinstance(self.disturbance_gain, bool) or not (isinstance(self.disturbance_gain, (int, float))
                                                           and 0.0 < self.disturbance_gain <= 1.0):
            raise ValueError(f"controller setting disturbance_gain = {self.disturbance_gain!r} must be in (0, 1]")

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "ControllerSettings":
        """From a scenario's [controller] table; unknown keys are a ValueError naming them."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"unknown controller setting(s) {unknown}; allowed: {sorted(names)}")
        return cls(**data)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        if d["constraint_steps"] is not None:
            d["constraint_steps"] = list(d["constraint_steps"])
        return d

    def with_overrides(self, overrides: dict[str, Any]) -> "ControllerSettings":
        return ControllerSettings.from_dict({**self.to_dict(), **overrides})

    def output_constraint_steps(self) -> tuple[int, ...]:
        if self.constraint_steps is not None:
            return self.constraint_steps
        return tuple(sorted({1, max(1, int(round(self.np * 0.25))), self.np}))

    def mpc_settings(self) -> dict[str, Any]:
        """The MPC core's settings (JSON schema of mpc_core::MpcSettings)."""
        s: dict[str, Any] = {
            "np": self.np,
            "nc": self.nc,
            "alpha": float(self.alpha),
            "beta": float(self.beta),
            "u_min": 0.0,
            "u_max": float(self.p_max_w),
            "output_upper": True,
            "t_over": float(self.t_over),
            "constraint_steps": list(self.output_constraint_steps()),
            "slack_linear": float(self.slack_linear),
            "slack_quadratic": float(self.slack_quadratic),
            "fallback": self.fallback,
            "solver": {"method": self.qp_method, "max_iter": int(self.max_iter), "tol_gap_abs": float(self.solver_tol),
                       "tol_gap_rel": float(self.solver_tol), "tol_feas": float(self.solver_tol)},
        }
        if self.du_max is not None:
            s["du_max"] = float(self.du_max)
        s.update(self.extra)
        return s


class NarxMpcController:
    """The paper's controller on a :class:`thermorust.identification.narx.NarxModel`.

    ``reset(y0)`` before the first step (the plant is taken at rest: past outputs = y0, past
    inputs = 0); then ``step(y, reference)`` once per sample returns the :class:`ControlStep`.
    """

    def __init__(self, model: Any, settings: ControllerSettings | None = None, *,
                 model_path: str | None = None) -> None:
        self.settings = settings or ControllerSettings()
        self.model = model
        self.model_path = model_path
        self.n_zones = int(model.n_zones)
        self.n_heaters = int(model.n_heaters)
        self.na = int(model.output_lags)
        self.nb = int(model.input_lags)
        self._core = _rust_or_python(model)
        self._mpc = make_mpc(self.settings)
        z, h, na, nb = self.n_zones, self.n_heaters, self.na, self.nb
        self._nxi = z * na + h * (nb - 1)
        # Constant parts of the xi-model: output shift and input shift.
        self._a = np.zeros((self._nxi, self._nxi))
        self._b = np.zeros((self._nxi, h))
        for k in range(1, na):
            self._a[k * z:(k + 1) * z, (k - 1) * z:k * z] = np.eye(z)
        oy = z * na
        if nb >= 2:
            self._b[oy:oy + h, :] = np.eye(h)
            for k in range(1, nb - 1):
                self._a[oy + k * h:oy + (k + 1) * h, oy + (k - 1) * h:oy + k * h] = np.eye(h)
        self._c = np.zeros((z, self._nxi))
        self._c[:, :z] = np.eye(z)
        self._d = np.zeros((z, h))
        self._f = np.zeros(z)
        self.reset(np.zeros(z))

    # ------------------------------------------------------------------ state
    def reset(self, y0: npt.ArrayLike, u0: npt.ArrayLike | None = None) -> None:
        """Start a run at rest: T(t-j) = y0 for every lag, u(t-j) = u0 (default 0)."""
        y0 = self._check_y(y0)
        u0 = np.zeros(self.n_heaters) if u0 is None else np.clip(np.asarray(u0, dtype=np.float64), 0, self.settings.p_max_w)
        self._y_hist = np.tile(y0, (self.na, 1))        # rows: T(t-1), ..., T(t-na)   (newest first)
        self._u_hist = np.tile(u0, (self.nb, 1))        # rows: u(t-1), ..., u(t-nb)
        self._d_hat = np.zeros(self.n_zones)
        self._u_guess = u0.copy()                       # previous plan's move for this sample
        self._n_fallbacks = 0                           # consecutive failed steps so far

    def _check_y(self, y: npt.ArrayLike) -> FloatArray:
        a = np.asarray(y, dtype=np.float64)
        if a.shape != (self.n_zones,):
            raise ValueError(f"zone temperatures must have shape ({self.n_zones},), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"zone temperatures must be finite, got {a.tolist()}")
        return a

    def _regressor(self, y_rows: FloatArray, u_rows: FloatArray) -> FloatArray:
        return np.concatenate([y_rows.ravel(), u_rows.ravel()])

    @property
    def narx(self) -> Any:
        """What the step calls for F and dF/dX (``evaluate``, ``jacobian``): the model's Rust twin,
        or its numpy methods. Settable, e.g. to count or time the calls."""
        return self._core

    @narx.setter
    def narx(self, core: Any) -> None:
        self._core = core

    @property
    def sample_time_s(self) -> float:
        """The model's sample time: the only control period it predicts correctly."""
        return float(self.model.sample_time_s)

    def describe(self) -> dict[str, Any]:
        # constraint_steps: the steps actually constrained (the default None resolved)
        return {**self.settings.to_dict(), "constraint_steps": list(self.settings.output_constraint_steps()),
                "controller": "narx-mpc", "model_path": self.model_path,
                "output_lags": self.na, "input_lags": self.nb}

    # ------------------------------------------------------------------- step
    def step(self, y: npt.ArrayLike, reference: npt.ArrayLike) -> ControlStep:
        """Decide u(t) from the measured T(t) and the reference map."""
        t_start = time.perf_counter()
        y = self._check_y(y)
        r = np.asarray(reference, dtype=np.float64)
        if r.shape != (self.n_zones,) or not np.all(np.isfinite(r)):
            raise ValueError(f"reference must be {self.n_zones} finite temperatures, got {r!r}")
        s = self.settings
        z, h = self.n_zones, self.n_heaters
        u_prev = self._u_hist[0].copy()
        d_saved = self._d_hat.copy()
        pred = None
        try:
            x_t = self._regressor(self._y_hist, self._u_hist)       # X_t: predicts T(t)
            # X_op = [T(t), ..., T(t-na+1), u_guess(t), u(t-1), ..., u(t-nb+1)]: the regressor the
            # first prediction uses; xi_t is X_op without u_guess.
            oy = z * self.na
            x_op = np.empty_like(x_t)
            x_op[:z] = y
            x_op[z:oy] = x_t[:oy - z]
            x_op[oy:oy + h] = self._u_guess
            x_op[oy + h:] = x_t[oy:x_t.shape[0] - h]
            xi = np.concatenate((x_op[:oy], x_op[oy + h:]))
            # Linearization at X_op: C = dF/dX, f = F(X_op) - C X_op (the affine term of paper eq. 6)
            c_op = np.asarray(self._core.jacobian(x_op), dtype=np.float64)
            f_op = np.asarray(self._core.evaluate(x_op), dtype=np.float64) - c_op @ x_op
            if s.disturbance == "equation":
                d_raw = y - np.asarray(self._core.evaluate(x_t), dtype=np.float64)
                d_new = self._d_hat + s.disturbance_gain * (d_raw - self._d_hat)
                # keep only a finite estimate: one NaN would otherwise poison every later step
                if not np.all(np.isfinite(d_new)):
                    raise FloatingPointError(f"non-finite disturbance estimate {d_new.tolist()}")
                self._d_hat = d_new
            elif s.disturbance == "none":
                self._d_hat = np.zeros(z)
            if not (np.all(np.isfinite(c_op)) and np.all(np.isfinite(f_op))):
                raise FloatingPointError("non-finite linearization (Jacobian or affine term)")
            a, b, e = self._xi_model(np.asarray(c_op), np.asarray(f_op) + self._d_hat)
            res = self._mpc.step((a, b, self._c, self._d, e, self._f), xi, u_prev, r)
            u = np.asarray(res.u, dtype=np.float64)
            status = str(res.status)
            fallback = bool(res.fallback)
            iterations = int(res.iterations)
            solve_time = float(res.solve_time_s)
            max_slack = float(res.max_slack)
            y_pred = np.asarray(res.y_pred, dtype=np.float64)
            pred = y_pred[0] if y_pred.size and np.all(np.isfinite(y_pred[0])) else None
            useq = np.asarray(res.u_sequence, dtype=np.float64)
            next_guess = useq[1] if (not fallback and useq.shape[0] > 1) else u
            if not np.all(np.isfinite(u)):
                raise FloatingPointError(f"MPC returned a non-finite input {u.tolist()}")
        except Exception as err:  # numerical trouble anywhere in the step: fall back, never undefined
            log.exception("controller step failed; applying the %s fallback input", s.fallback)
            self._d_hat = d_saved
            u = u_prev if s.fallback == "hold_previous" else np.zeros(h)
            status, fallback, iterations, solve_time, max_slack = f"error: {type(err).__name__}: {err}", True, 0, 0.0, 0.0
            pred = None
            next_guess = u
        else:
            if fallback:
                log.warning("MPC solve ended with status %s; applied the %s fallback input", status, s.fallback)
        self._n_fallbacks = self._n_fallbacks + 1 if fallback else 0
        if self._n_fallbacks >= s.max_consecutive_fallbacks:
            log.error("%d consecutive controller fallbacks: all heaters off until a solve succeeds", self._n_fallbacks)
            u = np.zeros(h)
            next_guess = u
            status = f"{status}; all off after {self._n_fallbacks} consecutive fallbacks"
        u = np.clip(u, 0.0, s.p_max_w)
        # Shift the histories: this sample's T(t) and u(t) become the newest past values.
        self._y_hist = np.vstack([y[None, :], self._y_hist[:-1]])
        self._u_hist = np.vstack([u[None, :], self._u_hist[:-1]])
        self._u_guess = np.clip(np.asarray(next_guess, dtype=np.float64), 0.0, s.p_max_w)
        return ControlStep(
            u=u, predicted_c=pred, disturbance_c=self._d_hat.copy(), status=status, iterations=iterations,
            solve_time_s=solve_time, step_time_s=time.perf_counter() - t_start, fallback=fallback,
            max_slack=max_slack,
        )

    def _xi_model(self, c_op: FloatArray, f_aff: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """xi+ = A xi + B u + e from T(t+1) = C X_{t+1} + f_aff, X_{t+1} = [xi outputs, u, xi inputs]."""
        z, h, na = self.n_zones, self.n_heaters, self.na
        oy = z * na
        a = self._a.copy()
        b = self._b.copy()
        a[:z, :oy] = c_op[:, :oy]                 # dT(t+1)/dT(t..t-na+1)
        a[:z, oy:] = c_op[:, oy + h:]             # dT(t+1)/du(t-1..t-nb+1)
        b[:z, :] = c_op[:, oy:oy + h]             # dT(t+1)/du(t)
        e = np.zeros(self._nxi)
        e[:z] = f_aff
        return a, b, e


class _PythonNarx:
    """The NARX model's own (numpy) jacobian/evaluate, for models without a Rust twin."""

    def __init__(self, model: Any) -> None:
        self.jacobian = model.jacobian
        self.evaluate = model.predict


def _rust_or_python(model: Any) -> Any:
    try:
        return model.to_rust()
    except (ImportError, AttributeError) as err:
        log.warning("no Rust twin of the NARX model (%s); linearizing in numpy, which is slower", err)
        return _PythonNarx(model)


def make_mpc(settings: ControllerSettings) -> Any:
    """The MPC part: :class:`thermorust.control.mpc.linear.LinearMpc` (Rust core, keeps its QP solver between
    steps). The output disturbance is already in the xi-model's affine term, so none is passed."""
    from thermorust.control.mpc.linear import LinearMpc, MpcSettings

    return LinearMpc(MpcSettings.from_dict(settings.mpc_settings()))
