"""NARX-MPC: re-linearize the NARX model every sample, solve the condensed linear MPC, apply u_0.

Timing (sample k at t_k = k Ts, NARX regressor X_t = [T(t-1..t-na), u(t-1..t-nb)], T(t) = F(X_t)):

- at t the controller has measured T(t) (this sample), T(t-1), ... and knows u(t-1), u(t-2), ...;
  the decision is u(t), which acts over [t, t + Ts) and first shows in T(t+1) = F(X_{t+1}).
- The MPC state is what is known at t without the decision:
  xi_t = [T(t), ..., T(t-na+1), u(t-1), ..., u(t-nb+1), w(t-1)],
  so X_{t+1} = [xi_t's outputs, u(t), xi_t's inputs, a w(t-1) + (1 - a) u(t)] and the prediction
  starts from the measured T(t), not from the model's guess of it. w are the model's heater
  filters (the heat stored in the elements; none in a version-1 model): states of the MPC model,
  w+ = a w + (1 - a) u, so the plan sees a power cut act on the zones only as the elements cool.
- The model is linearized (in Rust) at X_op = [T(t), ..., u_guess(t), u(t-1), ...], the regressor
  the first prediction will actually use, with u_guess(t) the previous plan's move for t. Then
  T(k+1) ~ C X_{k+1} + f + d with C = dF/dX(X_op), f = F(X_op) - C X_op.
- Offset-free tracking: d = T(t) - F(X_t), the measured minus the model-predicted output of this
  sample, held over the horizon (optionally low-pass filtered). It enters every predicted step's
  output update, so an operating point where the model's one-step prediction is biased by -d is
  predicted, with the current input, to stay where the plant is (d fed only to the output and
  not through the autoregression would predict a drift of about d / (1 - sum of AR gains)).
- Regulation (``estimator = "scheduled"``, the default): once every zone has been within
  ``regulation_band_c`` of its map for ``regulation_dwell`` samples, T(t), its lags and d come
  from :class:`~thermorust.control.estimation.OutputKalman` (an EKF on this model, the camera's
  zone-mean noise as R) instead of the raw zone means, and the QP uses ``regulation_beta`` and
  ``regulation_t_over``: camera noise no longer drives 10-20 W moves, and the bound no longer
  holds the zones below r (docs/design.md section 4.1). The approach is unchanged.

Through faults (docs/scenarios.md):
- a sample without a valid frame (the runner passes all NaN: dropped, frozen or implausible)
  is bridged by the model's prediction of it, F(X_t) + d, with d held, for at most
  ``max_missing_frames`` samples; one more raises :class:`~thermorust.control.estimation.SafeStop`;
- heaters out of service (declared in ``out_of_service``, or detected and ``fault_action =
  "remove"``) get an upper bound of zero in the QP, so their neighbours take over;
- :class:`~thermorust.control.fault_detection.HeaterFaultDetector` watches the multi-step residuals
  for a heater that does not act as commanded and flags it (signals ``heater_fault``,
  ``heater_loss`` and ``heater_deviation``);
- with ``reference_preview`` and a :attr:`reference_plan`, the QP tracks the reference
  trajectory over the horizon (a ramp is planned, not chased);
- a reference governor: once a heater is flagged or from the start for one declared out of
  service (``fault_retarget``), when a :attr:`retarget`
  is set (the pipeline sets it from the configured plant, analysis/reachability.py), the QP
  tracks the nearest map reachable with the flagged heaters at zero instead of the scenario's
  map (signal ``governed_c``), recomputed when the reference moves by more than
  ``GOVERNOR_MOVE_C``; each retarget is logged and listed in :attr:`retargets`.

A failed or non-finite solve never leaves the heaters undefined: the MPC core returns its
fallback input (hold the previous input, or all off), and a numerical failure in the step (a
non-finite linearization, estimate or input: ``ArithmeticError``, ``numpy.linalg.LinAlgError``)
gives the same fallback here; both are flagged in the returned step and logged. Any other
exception is a bug or a bad argument and propagates (the runner still turns every heater off).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import numpy.typing as npt

from thermorust.config.controller import ControllerSettings
from thermorust.control.estimation import (
    DEFAULT_NETD_K,
    DEFAULT_ROI_PIXELS,
    MeasurementHold,
    OutputKalman,
    missing,
    zone_mean_noise_c,
)
from thermorust.control.fault_detection import HeaterFaultDetector
from thermorust.control.heatup_fault import HeatupFaultTest
from thermorust.control.mpc.linear import LinearMpc, MpcSettings
from thermorust.control.protocol import ControlStep, SignalSpec
from thermorust.identification.domain import domain_of
from thermorust.plant.protocol import Capability

log = logging.getLogger(__name__)
FloatArray = npt.NDArray[np.float64]

# Failures of the numbers, not of the program: these fall back to the safe input.
NUMERICAL_FAILURES: tuple[type[BaseException], ...] = (ArithmeticError, np.linalg.LinAlgError)

NARX_MPC_SIGNALS: Mapping[str, SignalSpec] = {
    "predicted_c": SignalSpec(
        "zones",
        "C",
        "model prediction, made at this sample, of the next sample's zone temperatures",
        column="Tnext_pred{i}_c",
    ),
    "disturbance_c": SignalSpec("zones", "C", "output-disturbance estimate held over the horizon", column="d{i}_c"),
    "iterations": SignalSpec(
        "scalar",
        "1",
        "QP solver iterations (active-set add/drop steps or interior-point iterations)",
        column="iterations",
        dtype="int",
    ),
    "solve_time_s": SignalSpec("scalar", "s", "wall time of the QP solve", column="solve_time_s"),
    "max_slack": SignalSpec("scalar", "C", "largest slack of the soft output bound", column="max_slack"),
    "terminal_slack": SignalSpec(
        "scalar",
        "C",
        "largest slack of the terminal constraint |T(t+Np) - r| <= tolerance (0 when it is off or holds)",
        column="terminal_slack",
    ),
    "domain_distance": SignalSpec(
        "scalar",
        "1",
        "how far the linearization regressor lies outside the model's validity domain (whitened units; 0 inside)",
        column="domain_distance",
    ),
    "estimate_c": SignalSpec(
        "zones", "C", "zone temperatures the step used: the measurement, or the model's bridge", column="Test{i}_c"
    ),
    "measured": SignalSpec("scalar", "1", "1 when the step had a valid frame, 0 when it bridged", column="measured"),
    "regulating": SignalSpec(
        "scalar", "1", "1 when the step used the regulation settings (regulation_band_c)", column="regulating"
    ),
    "heater_loss": SignalSpec(
        "heaters", "1", "estimated fraction of its command a heater fails to deliver", column="loss{i}"
    ),
    "heater_deviation": SignalSpec(
        "heaters",
        "1",
        "a heater's loss above the bank's common loss, relative to what the bank delivers",
        column="lossdev{i}",
    ),
    "heater_fault": SignalSpec("heaters", "1", "1 once a heater is flagged as faulty", column="fault{i}", dtype="int"),
    "governed_c": SignalSpec(
        "zones",
        "C",
        "the map the QP tracks: the reference, or the nearest reachable map once a heater is flagged",
        column="Rgov{i}_c",
    ),
    "out_of_service": SignalSpec(
        "heaters", "1", "1 for a heater held at zero (declared or removed)", column="oos{i}", dtype="int"
    ),
}


GOVERNOR_MOVE_C = 1.0  # the governor recomputes its map when the reference moves more than this


class NarxMpcController:
    """The paper's controller on a :class:`thermorust.identification.narx.NarxModel`.

    ``reset(y0)`` before the first step (the plant is taken at rest: past outputs = y0, past
    inputs = 0); then ``step(y, reference)`` once per sample returns the :class:`ControlStep`.
    """

    def __init__(
        self, model: Any, settings: ControllerSettings | None = None, *, model_path: str | None = None
    ) -> None:
        self.settings = settings or ControllerSettings()
        self.model = model
        self.model_path = model_path
        self.n_zones = int(model.n_zones)
        self.n_heaters = int(model.n_heaters)
        self.na = int(model.output_lags)
        self.nb = int(model.input_lags)
        self.nf = int(getattr(model, "n_filters", 0))
        self._poles = np.repeat(np.asarray(model.filter_poles, dtype=np.float64), self.n_heaters) if self.nf else None
        self._core = model.to_rust()
        self._domain = domain_of(model)  # None for a model file without a validity domain
        bad = [h for h in self.settings.out_of_service if h > self.n_heaters]
        if bad:
            raise ValueError(f"controller setting out_of_service = {bad}: the model has heaters 1..{self.n_heaters}")
        self._declared_oos = frozenset(h - 1 for h in self.settings.out_of_service)
        #: reference governor: (map, per-heater upper bounds W) -> the nearest reachable map
        #: (an object with ``nearest_c`` and ``summary()``, analysis/reachability.py); None: off
        self.retarget: Callable[[FloatArray, FloatArray], Any] | None = None
        #: the heat-up fault test on the configured plant's physics model
        #: (control/heatup_fault.py HeatupFaultTest; set by the pipeline); None: off
        self.heatup_test: HeatupFaultTest | None = None
        self._oos = set(self._declared_oos)
        self._mpc = make_mpc(self.settings, self.n_heaters, self._oos)
        self._reg_settings = self.settings.regulation_settings()
        # regulation with a zone off by more than regulation_beta_error_c: beta, regulation_t_over
        self._reg_large_settings = (
            self.settings.regulation_settings(error_large=True)
            if self.settings.regulation_beta_error_c is not None
            else None
        )
        self._mpc_reg, self._mpc_reg_large = self._make_reg()
        # the heat-up's own formulation (settings.approach), until the zones arrive
        self._approach = self.settings.approach_settings()
        self._mpc_approach = make_mpc(self._approach, self.n_heaters, self._oos) if self._approach else None
        #: the reference trajectory over the horizon as a function of the step index (set by the
        #: pipeline from the scenario's timeline): k -> [np, Z] maps for samples k+1 .. k+np
        self.reference_plan: Callable[[int], npt.NDArray[np.float64]] | None = None
        z, h, na, nb, nf = self.n_zones, self.n_heaters, self.na, self.nb, self.nf
        self._nxi = z * na + h * (nb - 1) + h * nf
        # Constant parts of the xi-model: output shift and input shift.
        self._a = np.zeros((self._nxi, self._nxi))
        self._b = np.zeros((self._nxi, h))
        for k in range(1, na):
            self._a[k * z : (k + 1) * z, (k - 1) * z : k * z] = np.eye(z)
        oy = z * na
        if nb >= 2:
            self._b[oy : oy + h, :] = np.eye(h)
            for k in range(1, nb - 1):
                self._a[oy + k * h : oy + (k + 1) * h, oy + (k - 1) * h : oy + k * h] = np.eye(h)
        if self._poles is not None:  # heater filters: w+ = a w + (1 - a) u
            ow = oy + h * (nb - 1)
            self._a[ow:, ow:] = np.diag(self._poles)
            self._b[ow:, :] = np.tile(np.eye(h), (nf, 1)) * (1.0 - self._poles)[:, None]
        # the xi-model handed to the MPC: these constant rows plus the first z rows, rewritten in
        # place every step (a fresh nxi x nxi copy per step costs milliseconds at 240 heaters); in
        # Fortran order, the MPC core's own layout, which it then copies without a transpose
        self._a_step = np.array(self._a, order="F")
        self._b_step = np.array(self._b, order="F")
        self._c = np.zeros((z, self._nxi), order="F")
        self._c[:, :z] = np.eye(z)
        self._d = np.zeros((z, h), order="F")
        self._f = np.zeros(z)
        self.reset(np.zeros(z))

    # ------------------------------------------------------------------ state
    def reset(self, y0: npt.ArrayLike, u0: npt.ArrayLike | None = None) -> None:
        """Start a run at rest: T(t-j) = y0 for every lag, u(t-j) = u0 (default 0)."""
        y0 = self._check_y(y0)
        u0 = (
            np.zeros(self.n_heaters)
            if u0 is None
            else np.clip(np.asarray(u0, dtype=np.float64), 0, self.settings.p_max_w)
        )
        self._y_hist = np.tile(y0, (self.na, 1))  # rows: T(t-1), ..., T(t-na)   (newest first)
        self._u_hist = np.tile(u0, (self.nb, 1))  # rows: u(t-1), ..., u(t-nb)
        self._w = np.tile(u0, self.nf)  # heater-filter states w(t-1): u0 held for ever
        self._d_hat = np.zeros(self.n_zones)
        self._u_guess = u0.copy()  # previous plan's move for this sample
        self._n_fallbacks = 0  # consecutive failed steps so far
        self._k = 0  # steps since reset
        self._approaching = self._approach is not None
        self._regulating = False
        self._inside = 0  # consecutive samples with every zone inside the regulation band
        self._hold = MeasurementHold(self.settings.max_missing_frames)
        self._kf: OutputKalman | None = None
        self._jac_lags: list[FloatArray] | None = None  # dF/dT(t-1..t-na) of the latest linearization
        if self.settings.estimator in ("kalman", "scheduled"):
            s = self.settings
            noise = (
                zone_mean_noise_c(DEFAULT_NETD_K, 0.04, [DEFAULT_ROI_PIXELS])
                if s.measurement_noise_c is None
                else np.asarray(s.measurement_noise_c, dtype=np.float64)
            )
            if noise.size not in (1, self.n_zones):
                raise ValueError(
                    f"controller setting measurement_noise_c has {noise.size} values; "
                    f"allowed: one, or one per zone ({self.n_zones})"
                )
            self._kf = OutputKalman(
                self.n_zones,
                self.na,
                noise,
                s.kalman_process_c,
                s.kalman_disturbance_c,
                with_disturbance=s.disturbance == "equation",
                decoupled=s.kalman_decoupled,
            )
            self._kf.reset(np.tile(y0, (self.na, 1)))
        self._kf_active = self._kf is not None and self.settings.estimator == "kalman"
        self._detector = HeaterFaultDetector(
            self._core,
            self.n_zones,
            self.n_heaters,
            self.na,
            self.nb,
            threshold=self.settings.fault_threshold,
            min_delivered=self.settings.fault_min_delivered,
            horizon=self.settings.fault_horizon,
            window=self.settings.fault_window,
            confirm=self.settings.fault_confirm,
            filter_poles=np.asarray(self.model.filter_poles) if self.nf else (),
            p_max_w=float(self.settings.p_max_w),
            saturated_threshold=self.settings.fault_saturated_threshold,
            saturated_min_delivered=self.settings.fault_saturated_min_delivered,
        )
        self._detector.reset(y0, u0)
        if self.heatup_test is not None and self.settings.fault_heatup:
            self.heatup_test.reset(y0, u0)
        self._gov_upper: FloatArray | None = None  # heater bounds of the governor's map
        if self._declared_oos and self.settings.fault_retarget and self.retarget is not None:
            self._gov_upper = np.full(self.n_heaters, float(self.settings.p_max_w))
            self._gov_upper[sorted(self._declared_oos)] = 0.0  # declared out of service: retarget from the start
        self._gov_for: FloatArray | None = None  # the reference its offset was computed for
        self._gov_offset = np.zeros(self.n_zones)
        #: retargets so far: {"step", "heaters", "reference_c", "governed_c", "summary", "seconds"}
        self.retargets: list[dict[str, Any]] = []
        if self._oos != set(self._declared_oos):
            self._oos = set(self._declared_oos)
            self._rebuild_mpcs()

    def observe_applied(self, u: npt.ArrayLike) -> None:
        """The plant got ``u`` instead of this step's decision (imitation training lets a learner
        drive): the next regressor records what was applied."""
        a = np.asarray(u, dtype=np.float64)
        if a.shape != (self.n_heaters,) or not np.all(np.isfinite(a)):
            raise ValueError(f"applied input must be {self.n_heaters} finite powers, got {a.tolist()}")
        self._u_hist[0] = np.clip(a, 0.0, self.settings.p_max_w)

    def _check_y(self, y: npt.ArrayLike, allow_missing: bool = False) -> FloatArray:
        a = np.asarray(y, dtype=np.float64)
        if a.shape != (self.n_zones,):
            raise ValueError(f"zone temperatures must have shape ({self.n_zones},), got {a.shape}")
        if allow_missing and missing(a):
            return a
        if not np.all(np.isfinite(a)):
            raise ValueError(f"zone temperatures must be finite, got {a.tolist()}")
        return a

    def _regressor(self, y_rows: FloatArray, u_rows: FloatArray) -> FloatArray:
        return np.concatenate([y_rows.ravel(), u_rows.ravel(), self._w])

    @property
    def narx(self) -> Any:
        """What the step calls for F and dF/dX (``evaluate``, ``jacobian``): the model's Rust twin,
        or its numpy methods. Settable, e.g. to count or time the calls."""
        return self._core

    @narx.setter
    def narx(self, core: Any) -> None:
        self._core = core

    @property
    def mpc(self) -> Any:
        """The linear MPC each step solves (:class:`LinearMpc`). Settable, e.g. to a solver with
        other limits; it must keep the settings' horizon."""
        return self._mpc

    @mpc.setter
    def mpc(self, mpc: Any) -> None:
        self._mpc = mpc
        self._mpc_reg = self._mpc_reg_large = None  # the solver set here serves every phase

    def _make_reg(self) -> tuple[LinearMpc | None, LinearMpc | None]:
        """The regulation QPs: small errors, and a zone beyond regulation_beta_error_c."""
        small = None if self._reg_settings is None else make_mpc(self._reg_settings, self.n_heaters, self._oos)
        large = (
            None if self._reg_large_settings is None else make_mpc(self._reg_large_settings, self.n_heaters, self._oos)
        )
        return small, large

    @property
    def regulating(self) -> bool:
        """True while the regulation schedule's settings are in use."""
        return self._regulating

    @property
    def p_max_w(self) -> float:
        return float(self.settings.p_max_w)

    @property
    def requires(self) -> frozenset[Capability]:
        return frozenset()  # zone temperatures only: what the camera gives

    @property
    def signals(self) -> Mapping[str, SignalSpec]:
        return NARX_MPC_SIGNALS

    @property
    def sample_time_s(self) -> float:
        """The model's sample time: the only control period it predicts correctly."""
        return float(self.model.sample_time_s)

    @property
    def out_of_service(self) -> frozenset[int]:
        """Heaters (0-based) currently held at zero."""
        return frozenset(self._oos)

    @property
    def flagged_heaters(self) -> frozenset[int]:
        """Heaters (0-based) the residual-based detector has flagged so far."""
        return self._detector.flagged

    def describe(self) -> dict[str, Any]:
        # constraint_steps: the steps actually constrained (the default None resolved)
        return {
            **self.settings.to_dict(),
            "constraint_steps": list(self.settings.output_constraint_steps()),
            "controller": "narx-mpc",
            "model_path": self.model_path,
            "output_lags": self.na,
            "input_lags": self.nb,
            "heater_filter_tau_s": list(getattr(self.model, "input_filter_tau_s", ())),
        }

    # ------------------------------------------------------------------- step
    def step(self, y: npt.ArrayLike, reference: npt.ArrayLike) -> ControlStep:
        """Decide u(t) from the measured T(t) and the reference map."""
        t_start = time.perf_counter()
        y = self._check_y(y, allow_missing=True)
        r = np.asarray(reference, dtype=np.float64)
        if r.shape != (self.n_zones,) or not np.all(np.isfinite(r)):
            raise ValueError(f"reference must be {self.n_zones} finite temperatures, got {r!r}")
        s = self.settings
        z, h = self.n_zones, self.n_heaters
        u_prev = self._u_hist[0].copy()
        d_saved = self._d_hat.copy()
        pred = None
        distance = None
        x_t = self._regressor(self._y_hist, self._u_hist)  # X_t: predicts T(t)
        measured = not missing(y)
        kf_saved = self._kf.state() if self._kf is not None else None
        y_meas = y
        f_t: FloatArray | None = None
        if measured:
            self._hold.measured()
        else:  # bridge with the model's prediction of this sample; SafeStop past the limit
            f_t = np.asarray(self._core.evaluate(x_t), dtype=np.float64)
            y = self._hold.bridge(f_t + self._d_hat)
        kf_failed = False
        # "scheduled": the raw zone means during the approach, the filter once regulating
        use_kf = self._kf is not None and (s.estimator == "kalman" or self._regulating)
        if self._kf is not None and not use_kf:
            self._kf_active = False
        if self._kf is not None and use_kf:
            if not self._kf_active:  # start from the histories and the disturbance estimate so far
                self._kf.reset(self._y_hist, self._d_hat)
                self._kf_active = True
                kf_saved = self._kf.state()
            # the filtered T(t) replaces the raw zone mean (or the bridge) from here on
            if f_t is None:
                f_t = np.asarray(self._core.evaluate(x_t), dtype=np.float64)
            if self._jac_lags is None:
                c_t = np.asarray(self._core.jacobian(x_t), dtype=np.float64)
                self._jac_lags = [c_t[:, k * z : (k + 1) * z] for k in range(self.na)]
            try:
                y = self._kf.update(f_t, self._jac_lags, y_meas if measured else None)
                self._d_hat = self._kf.d.copy()
            except NUMERICAL_FAILURES:
                log.exception("Kalman update failed; the step uses the measurement and the last estimate")
                self._kf.restore(kf_saved)  # type: ignore[arg-type]  # set above whenever _kf is
                kf_failed = True
        if s.fault_detection:
            self._watch_heaters(y_meas if measured else np.full(z, np.nan), u_prev)
        r_plan = r
        if s.reference_preview and self.reference_plan is not None:
            r_plan = np.asarray(self.reference_plan(self._k), dtype=np.float64)
            if r_plan.shape != (s.np, z) or not np.all(np.isfinite(r_plan)):
                raise ValueError(f"reference_plan({self._k}) must be [{s.np}, {z}] finite maps, got {r_plan.shape}")
        if self._gov_upper is not None:
            if self._gov_for is None or np.max(np.abs(r - self._gov_for)) > GOVERNOR_MOVE_C:
                self._govern(r)
            r_plan = r_plan + self._gov_offset  # the same offset over the horizon
        r_track = r + self._gov_offset  # the map the QP tracks (the governor's, once it retargets)
        try:
            # X_op = [T(t), ..., T(t-na+1), u_guess(t), u(t-1), ..., u(t-nb+1), w_guess(t)]: the
            # regressor the first prediction uses (w_guess = a w(t-1) + (1 - a) u_guess); xi_t is
            # X_op without u_guess, with w(t-1) in place of w_guess.
            oy = z * self.na
            ou = oy + h * self.nb  # start of the filter states in X
            x_op = np.empty_like(x_t)
            x_op[:z] = y
            x_op[z:oy] = x_t[: oy - z]
            x_op[oy : oy + h] = self._u_guess
            x_op[oy + h : ou] = x_t[oy : ou - h]
            if self.nf:
                assert self._poles is not None
                x_op[ou:] = self._poles * self._w + (1.0 - self._poles) * np.tile(self._u_guess, self.nf)
            xi = np.concatenate((x_op[:oy], x_op[oy + h : ou], self._w))
            if self._domain is not None:
                distance = float(self._domain.distance(x_op))
            # Linearization at X_op: C = dF/dX, f = F(X_op) - C X_op (the affine term of paper eq. 6)
            with_jac = getattr(self._core, "evaluate_with_jacobian", None)
            if with_jac is not None:  # one pass of the model for F(X_op) and dF/dX (same numbers)
                f_val, c_op = with_jac(x_op)
                c_op = np.asarray(c_op, dtype=np.float64)
            else:
                c_op = np.asarray(self._core.jacobian(x_op), dtype=np.float64)
                f_val = self._core.evaluate(x_op)
            f_op = np.asarray(f_val, dtype=np.float64) - c_op @ x_op
            if self._kf is not None:
                self._jac_lags = [c_op[:, k * z : (k + 1) * z] for k in range(self.na)]
            if use_kf:
                pass  # d is a state of the filter
            elif s.disturbance == "equation" and measured:  # a bridged sample holds d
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
            mpc = self._mpc
            if s.regulation_band_c is not None:
                self._regulating = self._in_regulation(y, r_track, r_plan)
                if self._regulating and self._mpc_reg is not None:
                    mpc = self._mpc_reg
                    be = s.regulation_beta_error_c
                    if be is not None and self._mpc_reg_large is not None and float(np.max(np.abs(r_track - y))) > be:
                        mpc = self._mpc_reg_large  # a real error: correct it at the approach's move weight
            # the approach ends when every zone has arrived, when regulation starts (every zone in
            # the band for the dwell: a model biased against the plant may hold a zone further
            # below the stiff bound than approach_end_c), or after approach_max_s
            if self._approaching and (
                np.all(r - y <= s.approach_end_c)
                or self._regulating
                or self._k * self.sample_time_s >= s.approach_max_s
            ):
                self._approaching = False  # for good: the settings above from here on
            s_qp = s
            if self._approaching and self._mpc_approach is not None and self._approach is not None:
                mpc, s_qp = self._mpc_approach, self._approach  # the heat-up's formulation first
            res = mpc.step((a, b, self._c, self._d, e, self._f), xi, u_prev, r_plan.reshape(-1))
            u = np.asarray(res.u, dtype=np.float64)
            status = str(res.status)
            fallback = bool(res.fallback)
            iterations = int(res.iterations)
            solve_time = float(res.solve_time_s)
            max_slack = float(res.max_slack)
            terminal_slack = float(res.terminal_slack)
            y_pred = np.asarray(res.y_pred, dtype=np.float64)
            pred = y_pred[0] if y_pred.size and np.all(np.isfinite(y_pred[0])) else None
            useq = np.asarray(res.u_sequence, dtype=np.float64)
            # the plan's input for the next sample: the second move only if it is made at step 1
            second_at_1 = useq.shape[0] > 1 and (not s_qp.move_steps or s_qp.move_steps[1] == 1)
            next_guess = useq[1] if (not fallback and second_at_1) else u
            if not np.all(np.isfinite(u)):
                raise FloatingPointError(f"MPC returned a non-finite input {u.tolist()}")
        except NUMERICAL_FAILURES as err:  # numerical trouble in the step: fall back, never undefined
            log.exception("controller step failed; applying the %s fallback input", s.fallback)
            self._d_hat = d_saved
            if self._kf is not None and kf_saved is not None:
                self._kf.restore(kf_saved)
                kf_failed = True
            u = u_prev if s.fallback == "hold_previous" else np.zeros(h)
            status, fallback, iterations, solve_time, max_slack, terminal_slack = (
                f"error: {type(err).__name__}: {err}",
                True,
                0,
                0.0,
                0.0,
                0.0,
            )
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
        if s.du_deadband_w > 0 and not fallback:
            small = np.abs(u - u_prev) < s.du_deadband_w
            u = np.where(small, u_prev, u)
        if self._oos:
            u[sorted(self._oos)] = 0.0  # the QP bound already says so; a fallback input might not
        # Shift the histories: this sample's T(t) and u(t) become the newest past values.
        if use_kf and self._kf is not None:
            if kf_failed:  # the filter kept its previous state: this sample's T(t) enters as used
                self._kf.lags = np.vstack([y[None, :], self._kf.lags[:-1]])
            self._y_hist = self._kf.lags.copy()  # the filtered T(t), ..., T(t-na+1)
        else:
            self._y_hist = np.vstack([y[None, :], self._y_hist[:-1]])
        self._u_hist = np.vstack([u[None, :], self._u_hist[:-1]])
        if self.nf:
            assert self._poles is not None
            self._w = self._poles * self._w + (1.0 - self._poles) * np.tile(u, self.nf)
        self._u_guess = np.clip(np.asarray(next_guess, dtype=np.float64), 0.0, s.p_max_w)
        signals: dict[str, float | int | FloatArray] = {
            "disturbance_c": self._d_hat.copy(),
            "iterations": iterations,
            "solve_time_s": solve_time,
            "max_slack": max_slack,
            "terminal_slack": terminal_slack,
            "estimate_c": y.copy(),
            "measured": 1.0 if measured else 0.0,
            "regulating": 1.0 if self._regulating else 0.0,
            "heater_loss": self._detector.loss.copy(),
            "heater_deviation": self._detector.deviation.copy(),
            "heater_fault": np.array([1.0 if j in self._detector.flagged else 0.0 for j in range(h)]),
            "out_of_service": np.array([1.0 if j in self._oos else 0.0 for j in range(h)]),
            "governed_c": r_track,
        }
        self._k += 1
        if pred is not None:
            signals["predicted_c"] = pred
        if distance is not None:
            signals["domain_distance"] = distance
        return ControlStep(
            u=u, status=status, fallback=fallback, step_time_s=time.perf_counter() - t_start, signals=signals
        )

    def _rebuild_mpcs(self) -> None:
        """New QPs for a changed set of heaters out of service."""
        self._mpc = make_mpc(self.settings, self.n_heaters, self._oos)
        self._mpc_reg, self._mpc_reg_large = self._make_reg()
        if self._approach is not None:
            self._mpc_approach = make_mpc(self._approach, self.n_heaters, self._oos)

    @property
    def approaching(self) -> bool:
        """True while the approach phase's formulation (``settings.approach``) runs."""
        return self._approaching

    def _in_regulation(self, y: FloatArray, r: FloatArray, r_plan: FloatArray) -> bool:
        """Regulation while every zone is within the band of its map (entered at the band, left
        beyond twice it) and the planned reference does not move by more than the band."""
        band = float(self.settings.regulation_band_c or 0.0)
        err = float(np.max(np.abs(r - y)))
        moves = float(np.max(np.abs(np.asarray(r_plan).reshape(-1, self.n_zones) - r)))
        if moves > band:
            self._inside = 0
            return False
        if self._regulating:
            if err <= 2.0 * band:
                return True
            self._inside = 0
            return False
        self._inside = self._inside + 1 if err <= band else 0
        return self._inside >= self.settings.regulation_dwell

    def _watch_heaters(self, y: FloatArray, u_last: FloatArray) -> None:
        """Feed the detector this sample; on a new flag with ``fault_action = "remove"``, take a
        mostly lost heater (loss >= 0.5) out of service."""
        new = self._detector.update(y, u_last)
        ht = self.heatup_test
        if ht is not None and ht.active and self.settings.fault_heatup:
            try:
                found = ht.update(y, u_last, known=self._detector.flagged) - self._detector.flagged
            except NUMERICAL_FAILURES:  # a failing test must not stop the loop: it ends for this run
                log.exception("heat-up fault test failed; it is off for the rest of this run")
                ht.active, ht.reason, found = False, "failed", frozenset()
            if found:
                self._detector.mark({j: float(ht.loss[j]) for j in found})
                new = new | found
        if new and self.settings.fault_action == "remove":
            lost = {j for j in new if self._detector.loss[j] >= 0.5}
            if lost - self._oos:
                log.warning("heaters %s taken out of service (detected fault)", sorted(j + 1 for j in lost))
                self._oos |= lost
                self._rebuild_mpcs()
        for j in new:
            log.warning(
                "heater %d flagged: it delivers about %.0f %% less than commanded", j + 1, 100 * self._detector.loss[j]
            )
        if new and self.settings.fault_retarget and self.retarget is not None:
            upper = np.full(self.n_heaters, float(self.settings.p_max_w))
            # a flagged heater still in service and mostly working (loss < 0.5, as fault_action
            # "remove" judges) keeps what it delivers; a mostly lost one counts as zero
            loss = self._detector.loss
            weak = [j for j in self._detector.flagged - self._oos if loss[j] < 0.5]
            upper[sorted(self._detector.flagged | self._oos)] = 0.0
            upper[weak] = float(self.settings.p_max_w) * np.clip(1.0 - loss[weak], 0.0, 1.0)
            self._gov_upper = upper
            self._gov_for = None  # recomputed in this step, for its reference

    def _govern(self, r: FloatArray) -> None:
        """The reference governor's map for reference r with the flagged heaters at zero."""
        assert self.retarget is not None and self._gov_upper is not None
        t0 = time.perf_counter()
        try:
            res = self.retarget(r.copy(), self._gov_upper.copy())
            nearest = np.asarray(res.nearest_c, dtype=np.float64)
            if nearest.shape != r.shape or not np.all(np.isfinite(nearest)):
                raise ValueError(f"retarget returned {nearest!r} for a map of {r.size} zones")
            summary = str(res.summary())
        except (ArithmeticError, np.linalg.LinAlgError, ValueError) as err:  # keep the scenario's map
            log.exception("reference governor failed; tracking the scenario's map")
            nearest, summary = r.copy(), f"failed: {type(err).__name__}: {err}"
        self._gov_for, self._gov_offset = r.copy(), nearest - r
        entry = {
            "step": self._k,
            "heaters": [int(j) + 1 for j in np.flatnonzero(self._gov_upper == 0.0)],
            # flagged heaters still in service, bounded by what they deliver (W)
            "bounded_w": {
                int(j) + 1: float(self._gov_upper[j])
                for j in np.flatnonzero((self._gov_upper > 0.0) & (self._gov_upper < float(self.settings.p_max_w)))
            },
            "reference_c": r.tolist(),
            "governed_c": nearest.tolist(),
            "summary": summary,
            "seconds": time.perf_counter() - t0,
        }
        self.retargets.append(entry)
        log.warning(
            "retargeted to the nearest reachable map with heaters %s at zero%s: %s",
            entry["heaters"],
            "".join(f", heater {j} at {w:.0f} W" for j, w in entry["bounded_w"].items()),
            entry["summary"],
        )

    def _xi_model(self, c_op: FloatArray, f_aff: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """xi+ = A xi + B u + e from T(t+1) = C X_{t+1} + f_aff,
        X_{t+1} = [xi outputs, u, xi inputs, a w + (1 - a) u] (w: the filter states of xi).

        A and B are the controller's own buffers: their first z rows (every column of them) are
        rewritten here each call, the rest is the constant shift/filter part."""
        z, h, na = self.n_zones, self.n_heaters, self.na
        oy = z * na
        ou = oy + h * self.nb
        a = self._a_step
        b = self._b_step
        a[:z, :oy] = c_op[:, :oy]  # dT(t+1)/dT(t..t-na+1)
        a[:z, oy : ou - h] = c_op[:, oy + h : ou]  # dT(t+1)/du(t-1..t-nb+1)
        b[:z, :] = c_op[:, oy : oy + h]  # dT(t+1)/du(t)
        if self.nf:  # through w(t) = a w(t-1) + (1 - a) u(t)
            assert self._poles is not None
            c_w = c_op[:, ou:]
            a[:z, ou - h :] = c_w * self._poles[None, :]
            b[:z, :] += (c_w * (1.0 - self._poles)[None, :]).reshape(z, self.nf, h).sum(axis=1)
        e = np.zeros(self._nxi)
        e[:z] = f_aff
        return a, b, e


def make_mpc(settings: ControllerSettings, n_heaters: int | None = None, out_of_service: Any = ()) -> LinearMpc:
    """The MPC part: :class:`LinearMpc` (Rust core, keeps its QP solver between steps). The
    output disturbance is already in the xi-model's affine term, so none is passed. Heaters in
    ``out_of_service`` (0-based) get an upper bound of zero."""
    core = settings.mpc_settings()
    if out_of_service:
        if n_heaters is None:
            raise ValueError("make_mpc: out_of_service needs n_heaters")
        core["u_max"] = [0.0 if j in out_of_service else float(settings.p_max_w) for j in range(n_heaters)]
    return LinearMpc(MpcSettings.from_dict(core))
