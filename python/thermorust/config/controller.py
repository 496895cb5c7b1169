"""NARX-MPC controller settings: the ``[controller]`` table of a scenario.

The fields the MPC core owns (horizons, weights, bounds, constraint steps, the QP solver) take
their defaults from the Rust core (``MpcSettings::default()``, read through the bindings by
:mod:`thermorust.config.mpc`); the NARX-MPC's own fields (disturbance estimate, the all-off rule)
are defined here. Costs are in deg C^2 (tracking) and W^2 (moves).
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from typing import Any

from thermorust import _core
from thermorust.config.mpc import DEFAULT_U_MAX, ConstraintSteps, MpcSettings, PerChannel, SolverSettings, jsonable

_CORE = MpcSettings()  # the Rust core's defaults
DISTURBANCE_MODELS = ("equation", "none")
ESTIMATORS = ("measured", "kalman", "scheduled")
FALLBACKS = ("hold_previous", "all_off")
QP_METHODS = ("active_set", "clarabel")
FAULT_ACTIONS = ("flag", "remove")
# the MPC core settings the approach phase may change (the formulation of the heat-up)
APPROACH_KEYS = ("nc", "move_steps", "alpha", "beta", "constraint_steps", "t_over", "slack_linear", "slack_quadratic")


@dataclass(frozen=True)
class ControllerSettings:
    """NARX-MPC settings. Defaults are tuned on ``paper-sim``.

    Costs are in deg C^2 (tracking) and W^2 (moves): beta = 1e-4 makes a 100 W move cost as much
    as a 1 deg C error held for one step.

    Why nc = 1 (one move, then held over the 2-minute horizon): with nc >= 2 and the shipped
    slack penalty the QP plans its own overshoot (during the heat-up the tracking cost outweighs
    the slack); a stiff penalty removes it on most models but not all and settles no faster. A
    held input must stay safe over the whole horizon, which cuts early and tolerates the model's
    far-horizon errors (docs/design.md section 4.5). The output bound is imposed at
    steps 1, np/4 and np rather than at all np steps: nearly the same overshoot for far fewer QP
    rows. disturbance_gain = 0.5 low-pass filters the one-step residual: much lower lags the
    start-up transient; 0.5 keeps a margin against noisy residuals, which the autoregression
    amplifies over the horizon. Once regulating (every zone within regulation_band_c for
    regulation_dwell samples), a Kalman estimate replaces the raw zone means and the QP uses
    regulation_beta and regulation_t_over: in steady state beta = 1e-4 turned camera noise into
    10-20 W moves, and t_over = 0 on noisy predictions held the zones about 0.03 C below r. The
    measurements behind each choice, with the
    ``benchmarks/loop_seeds.py --set ...`` command for each, are in ``benchmarks/RESULTS.md``
    (controller tuning study; the regulation schedule in the issue 12 section).
    """

    np: int = _CORE.np  # prediction horizon [samples] (20 x 6 s = 2 min)
    nc: int = _CORE.nc  # control horizon [moves]; inputs held after nc (see the class notes)
    # move blocking: the 0-based prediction steps of the nc moves, e.g. [0, 8]; empty: 0..nc-1
    move_steps: tuple[int, ...] = tuple(_CORE.move_steps)
    alpha: PerChannel = _CORE.alpha  # tracking weight [1/C^2], scalar or per zone
    beta: PerChannel = _CORE.beta  # move weight [1/W^2], scalar or per heater
    # prediction steps that carry the soft output bound: "first_quarter_last", "all" or a list
    constraint_steps: ConstraintSteps = _CORE.constraint_steps
    t_over: PerChannel = _CORE.t_over  # allowed overshoot above the reference [C] (paper: 0)
    t_under: PerChannel | None = _CORE.t_under  # optional soft lower band below the reference [C]
    slack_linear: float = _CORE.slack_linear  # soft output bound penalty, linear part
    slack_quadratic: float = _CORE.slack_quadratic  # soft output bound penalty, quadratic part
    du_max: PerChannel | None = _CORE.du_max  # optional move limit [W per sample]
    # the paper's terminal constraint |T_i(t + Np) - r_i| <= tolerance [C] (paper: 5), soft; None: off
    terminal_tolerance: PerChannel | None = _CORE.terminal_tolerance
    terminal_slack_linear: float = _CORE.terminal_slack_linear  # terminal slack penalty, linear part
    terminal_slack_quadratic: float = _CORE.terminal_slack_quadratic  # terminal slack penalty, quadratic part
    # heaters sharing a supply circuit: ({"heaters": [0-based heater indices], "limit_w": W}, ...);
    # the sum of a circuit's commands stays <= limit_w (the rig sets them from its configuration)
    circuits: tuple[dict[str, Any], ...] = tuple(_CORE.circuits)
    screening: bool = _CORE.screening  # clarabel path: solve with the likely-active rows first
    fallback: str = _CORE.fallback  # input applied when a solve fails: hold_previous | all_off
    p_max_w: float = DEFAULT_U_MAX  # heater upper bound [W] (lower bound 0)
    solver: SolverSettings = field(default_factory=SolverSettings)  # [controller.solver] table
    # after this many consecutive failed steps every heater goes off, whatever `fallback` says:
    # holding a 500 W command while every solve fails would heat the sheet without feedback
    max_consecutive_fallbacks: int = 3
    disturbance: str = "equation"  # offset-free correction: equation | none
    disturbance_gain: float = 0.5  # filter gain of d in (0, 1]; 1 = newest residual only
    # moves smaller than this (W) are not made: the heater keeps its command. Camera noise drives
    # small moves in steady state; 0 = off
    du_deadband_w: float = 0.0
    # What the prediction starts from (control/estimation.py, docs/design.md section 4.1):
    # "measured": the raw zone means, d filtered with disturbance_gain; "kalman": an extended
    # Kalman filter of the zone temperatures and d on the model; "scheduled": measured during
    # the approach, the Kalman filter once regulating (needs regulation_band_c)
    estimator: str = "scheduled"
    # zone-mean noise std [C], scalar or per zone; None: from the plant's camera (NETD over the
    # pixels of each zone; without one, the A35's 0.05 K over 1600 pixels: 0.0013 C)
    measurement_noise_c: PerChannel | None = None
    kalman_process_c: float = 2e-4  # std of the model's one-step error on T [C per sample]
    kalman_disturbance_c: float = 7e-4  # std of the disturbance's random walk [C per sample]
    # one small filter per zone (cross-zone error covariances dropped): O(Z) per sample instead of
    # O(Z^3); the large-bank preset (large_bank_overrides) turns it on
    kalman_decoupled: bool = False
    # Regulation schedule: once every zone has been within regulation_band_c of its map for
    # regulation_dwell samples (and the planned reference moves by less than the band), the QP uses
    # regulation_beta and regulation_t_over; beyond twice the band it is back to beta and t_over.
    # None: no schedule. In regulation the errors are hundredths of a degree, so beta = 1e-4 turns
    # camera noise into 10-20 W moves, and t_over = 0 holds the noisy far-horizon predictions
    # below r, so the zones sit about 0.03 C under it (RESULTS.md, issue 12 section).
    regulation_band_c: float | None = 1.0
    regulation_dwell: int = 10
    regulation_beta: PerChannel | None = 4e-4  # move weight in regulation [1/W^2]; None: beta
    regulation_t_over: PerChannel | None = 0.2  # output bound above r in regulation [C]; None: t_over
    # in regulation, while any zone's |r - T| exceeds this [C], the move weight is beta again (a
    # move penalty scheduled on the tracking error); None: regulation_beta throughout
    regulation_beta_error_c: float | None = 0.1
    # heaters (numbered from 1) declared out of service: an upper bound of zero in the QP
    out_of_service: tuple[int, ...] = ()
    # samples without a valid frame bridged by the model's prediction; one more stops safely
    max_missing_frames: int = 3
    # approach phase (issue 17): from reset until every zone is within approach_end_c of its
    # reference (or approach_max_s has passed), the QP runs with these overrides of the MPC
    # core's settings (e.g. {"nc": 2, "move_steps": [0, 12]}); then with the settings above, for
    # good. Empty: one formulation throughout
    approach: dict[str, Any] = field(default_factory=dict)
    approach_end_c: float = 1.0  # [C] the approach ends once every zone has r - T <= this
    approach_max_s: float = 900.0  # [s] and at the latest after this long
    # plan against the reference trajectory over the horizon (ramps), not only today's map
    reference_preview: bool = True
    # residual-based detection of heaters that do not act as commanded (control/fault_detection.py)
    fault_detection: bool = True
    # flag when a heater's estimated lost fraction, and its loss above the bank's relative to what
    # the bank delivers, both exceed this
    fault_threshold: float = 0.8
    fault_horizon: int = 8  # samples of open-loop prediction per test (48 s at 6 s)
    fault_window: int = 4  # tests per estimate
    fault_confirm: int = 3  # consecutive estimates above the threshold before a flag
    # no test while the bank delivers less than this fraction of the model's expectation (cold elements)
    fault_min_delivered: float = 0.45
    # the saturated heat-up's single-heater test (control/fault_detection.py): flag the heater that
    # best explains the window's residual beside the bank's common loss when its loss exceeds this
    # fraction of the model's expectation, once the bank delivers this fraction
    fault_saturated_threshold: float = 0.5
    fault_saturated_min_delivered: float = 0.4
    # the heat-up test on the configured plant's physics model (control/heatup_fault.py): from a
    # run that starts from rest, flag the heater whose delivered fraction is more than this below
    # the bank's, until fault_heatup_end_s; needs the plant's configuration (off without one)
    fault_heatup: bool = True
    fault_heatup_threshold: float = 0.1
    fault_heatup_end_s: float = 150.0
    # what a flag does: "flag" (report only) or "remove" (out of service when mostly lost: the
    # model then no longer counts on it). Report only by default: a false flag from a weak model
    # would otherwise take a healthy heater away (benchmarks/RESULTS.md section 15)
    fault_action: str = "flag"
    # after a flag (or for a declared out-of-service heater), track the nearest map reachable with
    # those heaters at zero (a reference governor; needs the configured plant,
    # analysis/reachability.py governor_map). Off by default, as fault_action
    fault_retarget: bool = False

    def __post_init__(self) -> None:
        if isinstance(self.solver, dict):
            object.__setattr__(self, "solver", SolverSettings.from_dict(self.solver, "controller.solver"))
        if not isinstance(self.solver, SolverSettings):
            raise ValueError(f"controller setting solver = {self.solver!r} must be a table of solver settings")
        if isinstance(self.constraint_steps, list):
            object.__setattr__(self, "constraint_steps", tuple(self.constraint_steps))
        object.__setattr__(self, "circuits", _circuits(self.circuits))
        if not isinstance(self.approach, dict):
            raise ValueError(f"controller setting approach = {self.approach!r} must be a table of MPC settings")
        bad = sorted(set(self.approach) - set(APPROACH_KEYS))
        if bad:
            raise ValueError(f"controller setting approach has key(s) {bad}; allowed: {list(APPROACH_KEYS)}")
        for name in ("approach_end_c", "approach_max_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= 0):
                raise ValueError(f"controller setting {name} = {v!r} must be a finite number >= 0")
        if isinstance(self.move_steps, list):
            object.__setattr__(self, "move_steps", tuple(self.move_steps))
        ms = self.move_steps
        if not isinstance(ms, tuple) or any(isinstance(v, bool) or not isinstance(v, int) for v in ms):
            raise ValueError(f"controller setting move_steps = {ms!r} must be a list of integer steps")
        if isinstance(self.out_of_service, list):
            object.__setattr__(self, "out_of_service", tuple(self.out_of_service))
        oos = self.out_of_service
        if not isinstance(oos, tuple) or any(isinstance(h, bool) or not isinstance(h, int) or h < 1 for h in oos):
            raise ValueError(f"controller setting out_of_service = {oos!r} must be a list of heater numbers >= 1")
        if len(set(oos)) != len(oos):
            raise ValueError(f"controller setting out_of_service = {list(oos)} lists a heater twice")
        for name in ("max_missing_frames",):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"controller setting {name} = {v!r} must be an integer >= 0")
        for name in ("reference_preview", "fault_detection", "fault_retarget", "kalman_decoupled", "fault_heatup"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"controller setting {name} = {getattr(self, name)!r} must be true or false")
        db = self.du_deadband_w
        if isinstance(db, bool) or not isinstance(db, (int, float)) or not (math.isfinite(db) and db >= 0):
            raise ValueError(f"controller setting du_deadband_w = {db!r} must be a finite number >= 0")
        ft = self.fault_threshold
        if isinstance(ft, bool) or not isinstance(ft, (int, float)) or not 0.0 < ft < 1.0:
            raise ValueError(f"controller setting fault_threshold = {ft!r} must be in (0, 1)")
        for name in ("fault_min_delivered", "fault_saturated_min_delivered"):
            fd = getattr(self, name)
            if isinstance(fd, bool) or not isinstance(fd, (int, float)) or not 0.0 < fd <= 1.0:
                raise ValueError(f"controller setting {name} = {fd!r} must be in (0, 1]")
        fs = self.fault_saturated_threshold
        if isinstance(fs, bool) or not isinstance(fs, (int, float)) or not 0.0 < fs < 1.0:
            raise ValueError(f"controller setting fault_saturated_threshold = {fs!r} must be in (0, 1)")
        fh = self.fault_heatup_threshold
        if isinstance(fh, bool) or not isinstance(fh, (int, float)) or not 0.0 < fh < 1.0:
            raise ValueError(f"controller setting fault_heatup_threshold = {fh!r} must be in (0, 1)")
        fe = self.fault_heatup_end_s
        if isinstance(fe, bool) or not isinstance(fe, (int, float)) or not (math.isfinite(fe) and fe > 0):
            raise ValueError(f"controller setting fault_heatup_end_s = {fe!r} must be a finite number > 0")
        if self.fault_action not in FAULT_ACTIONS:
            raise ValueError(f"controller setting fault_action = {self.fault_action!r}; allowed: {FAULT_ACTIONS}")
        for name in (
            "np",
            "nc",
            "max_consecutive_fallbacks",
            "fault_horizon",
            "fault_window",
            "fault_confirm",
            "regulation_dwell",
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"controller setting {name} = {v!r} must be an integer >= 1")
        p = self.p_max_w
        if isinstance(p, bool) or not isinstance(p, (int, float)) or not math.isfinite(p) or p <= 0:
            raise ValueError(f"controller setting p_max_w = {p!r} must be a finite number > 0")
        if self.estimator not in ESTIMATORS:
            raise ValueError(f"controller setting estimator = {self.estimator!r}; allowed: {ESTIMATORS}")
        if self.estimator == "scheduled" and self.regulation_band_c is None:
            raise ValueError(
                'controller setting estimator = "scheduled" needs regulation_band_c (when regulation starts); '
                'use "measured" or "kalman" without a schedule'
            )
        for name in ("kalman_process_c", "kalman_disturbance_c"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= 0):
                raise ValueError(f"controller setting {name} = {v!r} must be a finite number >= 0")
        band = self.regulation_band_c
        if band is not None and (
            isinstance(band, bool) or not isinstance(band, (int, float)) or not (math.isfinite(band) and band > 0)
        ):
            raise ValueError(f"controller setting regulation_band_c = {band!r} must be a finite number > 0 or none")
        be = self.regulation_beta_error_c
        if be is not None and (
            isinstance(be, bool) or not isinstance(be, (int, float)) or not (math.isfinite(be) and be > 0)
        ):
            raise ValueError(f"controller setting regulation_beta_error_c = {be!r} must be a finite number > 0 or none")
        for name in ("regulation_beta", "regulation_t_over"):
            v = getattr(self, name)
            if isinstance(v, list):
                object.__setattr__(self, name, tuple(v))
        mn = self.measurement_noise_c
        if mn is not None:
            values = mn if isinstance(mn, (list, tuple)) else [mn]
            if isinstance(mn, list):
                object.__setattr__(self, "measurement_noise_c", tuple(mn))
            if not values or any(
                isinstance(x, bool) or not isinstance(x, (int, float)) or not (math.isfinite(x) and x > 0)
                for x in values
            ):
                raise ValueError(
                    f"controller setting measurement_noise_c = {mn!r} must be a number > 0 or a list of them"
                )
        if self.disturbance not in DISTURBANCE_MODELS:
            raise ValueError(f"controller setting disturbance = {self.disturbance!r}; allowed: {DISTURBANCE_MODELS}")
        g = self.disturbance_gain
        if isinstance(g, bool) or not (isinstance(g, (int, float)) and 0.0 < g <= 1.0):
            raise ValueError(f"controller setting disturbance_gain = {g!r} must be in (0, 1]")
        # JSON would carry a wrong type or name to the Rust core as a bare serde message: name them here
        for name in (
            "alpha",
            "beta",
            "t_over",
            "t_under",
            "slack_linear",
            "slack_quadratic",
            "du_max",
            "terminal_tolerance",
            "terminal_slack_linear",
            "terminal_slack_quadratic",
        ):
            v = getattr(self, name)
            values = v if isinstance(v, (list, tuple)) else [v]
            if v is not None and any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in values):
                raise ValueError(f"controller setting {name} = {v!r} must be a number or a list of numbers")
        if self.fallback not in FALLBACKS:
            raise ValueError(f"controller setting fallback = {self.fallback!r}; allowed: {FALLBACKS}")
        if self.solver.method not in QP_METHODS:
            raise ValueError(f"controller setting solver.method = {self.solver.method!r}; allowed: {QP_METHODS}")
        try:  # the Rust core validates what it owns; its message names the field and the value
            _core.MpcController(json.dumps(self.mpc_settings()))
        except ValueError as err:  # also a non-finite number, named by mpc_settings
            raise ValueError(f"controller setting {err}") from None
        if self.approach:
            try:
                self.approach_settings()
            except ValueError as err:
                raise ValueError(f"in the approach table: {err}") from None
        for name, core_name in (("regulation_beta", "beta"), ("regulation_t_over", "t_over")):
            v = getattr(self, name)
            if v is None:
                continue
            values = v if isinstance(v, (list, tuple)) else [v]
            if any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in values):
                raise ValueError(f"controller setting {name} = {v!r} must be a number or a list of numbers")
            try:
                _core.MpcController(json.dumps({**self.mpc_settings(), core_name: jsonable(v, name)}))
            except ValueError as err:
                raise ValueError(f"controller setting {name} (as {err})") from None

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ControllerSettings:
        """From a scenario's [controller] table; unknown keys are a ValueError naming them."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"unknown controller setting(s) {unknown}; allowed: {sorted(names)}")
        return cls(**data)

    def to_dict(self) -> dict[str, Any]:
        return jsonable(dataclasses.asdict(self), "controller")

    def with_overrides(self, overrides: dict[str, Any]) -> ControllerSettings:
        """A copy with ``overrides`` applied; a ``solver`` or ``approach`` table is merged into the
        current one (an empty ``approach`` table turns the approach phase off)."""
        data = self.to_dict()
        for key, value in overrides.items():
            if key in ("solver", "approach") and isinstance(value, dict) and value:
                data[key] = {**data[key], **value}
            else:
                data[key] = value
        return ControllerSettings.from_dict(data)

    def approach_settings(self) -> ControllerSettings | None:
        """The settings of the approach phase (these with ``approach`` applied), or None when the
        controller has one formulation throughout."""
        if not self.approach:
            return None
        data = {**self.to_dict(), **self.approach, "approach": {}}
        return ControllerSettings.from_dict(data)

    def regulation_settings(self, error_large: bool = False) -> ControllerSettings | None:
        """The settings of the regulation phase's QP (beta and t_over replaced; with
        ``error_large``, beta kept), or None without a schedule or when they equal these."""
        if self.regulation_band_c is None:
            return None
        beta = self.beta if self.regulation_beta is None or error_large else self.regulation_beta
        t_over = self.t_over if self.regulation_t_over is None else self.regulation_t_over
        if beta == self.beta and t_over == self.t_over:
            return None
        # the copy only configures the QP of the regulation phase: no schedule of its own
        return dataclasses.replace(self, beta=beta, t_over=t_over, regulation_band_c=None, estimator="measured")

    def output_constraint_steps(self) -> tuple[int, ...]:
        """The prediction steps that carry the output bound, as the Rust core resolves them."""
        return tuple(MpcSettings.from_dict(self.mpc_settings()).resolved_constraint_steps())

    def mpc_settings(self) -> dict[str, Any]:
        """The MPC core's settings (JSON schema of mpc_core::MpcSettings)."""
        s = {
            "np": self.np,
            "nc": self.nc,
            "move_steps": list(self.move_steps),
            "alpha": self.alpha,
            "beta": self.beta,
            "u_min": 0.0,
            "u_max": self.p_max_w,
            "du_max": self.du_max,
            "output_upper": True,
            "t_over": self.t_over,
            "t_under": self.t_under,
            "constraint_steps": list(self.constraint_steps)
            if isinstance(self.constraint_steps, tuple)
            else self.constraint_steps,
            "slack_linear": self.slack_linear,
            "slack_quadratic": self.slack_quadratic,
            "terminal_tolerance": self.terminal_tolerance,
            "terminal_slack_linear": self.terminal_slack_linear,
            "terminal_slack_quadratic": self.terminal_slack_quadratic,
            "circuits": [dict(c) for c in self.circuits],
            "screening": self.screening,
            "fallback": self.fallback,
            "solver": dataclasses.asdict(self.solver),
        }
        return jsonable(s, "")


#: banks of at least this many zones get :func:`large_bank_overrides` in the pipeline
LARGE_BANK_ZONES = 150


def large_bank_overrides(n_zones: int) -> dict[str, Any]:
    """The documented large-bank defaults (applied by the pipeline before the scenario's
    [controller] table and --set, which may override them), or {} below :data:`LARGE_BANK_ZONES`.

    Measured on the identified 240-zone model (benchmarks/RESULTS.md section 20): the full Kalman
    filter costs about 100 ms CPU per sample at 240 zones (dense 720 x 720 covariance), the
    per-zone filter well under 1 ms, with the same tracking; its disturbance random walk
    2e-3 C per sample (7e-4 shipped) removes the zones' offsets faster: average error after
    1000 s 0.057 instead of 0.106 C (one run, seed 1); the heater fault detector raised 48
    false flags in a fault-free run (its 8-step open-loop predictions are too poor at this size)
    and cost more than the QP, so it is off unless asked for. The horizon stays the shipped one:
    Np = 10 halved the condensing but doubled the tracking error (0.24 against 0.11 C).
    """
    if isinstance(n_zones, bool) or not isinstance(n_zones, int) or n_zones < 1:
        raise ValueError(f"n_zones = {n_zones!r} must be an integer >= 1")
    if n_zones < LARGE_BANK_ZONES:
        return {}
    return {"kalman_decoupled": True, "kalman_disturbance_c": 2e-3, "fault_detection": False}


def _circuits(value: Any) -> tuple[dict[str, Any], ...]:
    """Circuits as a tuple of {"heaters": [int, ...], "limit_w": float}; a bad entry names itself."""
    if isinstance(value, dict) or not isinstance(value, (list, tuple)):
        raise ValueError(
            f'controller setting circuits = {value!r} must be a list of {{"heaters": [...], "limit_w": W}} tables'
        )
    out = []
    for i, c in enumerate(value):
        if not isinstance(c, dict) or set(c) != {"heaters", "limit_w"}:
            raise ValueError(
                f'controller setting circuits[{i}] = {c!r} must be a table with exactly "heaters" and "limit_w"'
            )
        heaters, limit = c["heaters"], c["limit_w"]
        if not isinstance(heaters, (list, tuple)) or any(
            isinstance(h, bool) or not isinstance(h, int) or h < 0 for h in heaters
        ):
            raise ValueError(f"controller setting circuits[{i}].heaters = {heaters!r} must be heater indices >= 0")
        if isinstance(limit, bool) or not isinstance(limit, (int, float)) or not math.isfinite(limit) or limit < 0:
            raise ValueError(f"controller setting circuits[{i}].limit_w = {limit!r} must be a finite number >= 0")
        out.append({"heaters": [int(h) for h in heaters], "limit_w": float(limit)})
    return tuple(out)


def plant_circuits(configuration: Any) -> tuple[dict[str, Any], ...]:
    """The supply circuits a plant's ``configuration()`` declares (the rig file's ``[power]``
    table, under ``rig``); none for a plant that declares none (the simulator)."""
    rig = configuration.get("rig") if isinstance(configuration, dict) else None
    power = rig.get("power") if isinstance(rig, dict) else None
    if not isinstance(power, dict):
        return ()
    circuits, limits = power.get("circuits", []), power.get("circuit_limits_w", [])
    return _circuits([{"heaters": list(c), "limit_w": w} for c, w in zip(circuits, limits, strict=True)])
