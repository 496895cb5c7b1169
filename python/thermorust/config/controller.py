"""NARX-MPC controller settings: the ``[controller]`` table of a scenario.

Costs are in deg C^2 (tracking) and W^2 (moves). Why the shipped values are what they are is
measured in ``benchmarks/RESULTS.md`` (section "Controller tuning").
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

DISTURBANCE_MODELS = ("equation", "none")
FALLBACKS = ("hold_previous", "all_off")
# MPC core settings these fields own: `extra` may not override them (u_max above the plant's
# limit, or a horizon the xi-model was not built for, would slip past the checks here).
_OWNED_MPC_KEYS = (
    "np",
    "nc",
    "alpha",
    "beta",
    "u_min",
    "u_max",
    "du_max",
    "output_upper",
    "t_over",
    "constraint_steps",
    "slack_linear",
    "slack_quadratic",
    "fallback",
    "solver",
)


@dataclass(frozen=True)
class ControllerSettings:
    """NARX-MPC settings. Defaults are tuned on ``paper-sim``.

    Costs are in deg C^2 (tracking) and W^2 (moves): beta = 1e-4 makes a 100 W move cost as much
    as a 1 deg C error held for one step.

    Why nc = 1 (one move, then held over the 2-minute horizon): the NARX model cannot see the
    heat stored in the ceramic heaters (their surface lags the command by minutes), so it
    under-predicts how far a zone keeps rising after its neighbours are cut; with nc >= 2 the QP
    plans "full power now, off later" and trusts that prediction, and overshoots. A held input
    must stay safe over the whole horizon, which cuts earlier. The output bound is imposed at
    steps 1, np/4 and np rather than at all np steps: nearly the same overshoot for far fewer QP
    rows. disturbance_gain = 0.5 low-pass filters the one-step residual: much lower lags the
    start-up transient; 0.5 keeps a margin against noisy residuals, which the autoregression
    amplifies over the horizon. The measurements behind each choice, with the
    ``benchmarks/loop_seeds.py --set ...`` command for each, are in ``benchmarks/RESULTS.md``
    (controller tuning study).
    """

    np: int = 20  # prediction horizon [samples] (20 x 6 s = 2 min)
    nc: int = 1  # control horizon [moves]; inputs held after nc (see the class notes)
    alpha: float = 1.0  # tracking weight [1/C^2]
    beta: float = 1e-4  # move weight [1/W^2]
    # prediction steps (1-based) that carry the soft output bound; None = 1, np/4 and np
    constraint_steps: tuple[int, ...] | None = None
    t_over: float = 0.0  # allowed overshoot above the reference [C] (paper: 0)
    slack_linear: float = 1e3  # soft output bound penalty, linear part
    slack_quadratic: float = 1e3  # soft output bound penalty, quadratic part
    du_max: float | None = None  # optional move limit [W per sample]
    fallback: str = "hold_previous"  # input applied when a solve fails: hold_previous | all_off
    # after this many consecutive failed steps every heater goes off, whatever `fallback` says:
    # holding a 500 W command while every solve fails would heat the sheet without feedback
    max_consecutive_fallbacks: int = 3
    disturbance: str = "equation"  # offset-free correction: equation | none
    disturbance_gain: float = 0.5  # filter gain of d in (0, 1]; 1 = newest residual only
    # QP solver: active_set (dense dual active set, warm started; clarabel re-solves a step it
    # fails on) or clarabel (interior point only)
    qp_method: str = "active_set"
    max_iter: int = 100  # clarabel interior-point iterations per solve
    solver_tol: float = 1e-6  # clarabel gap and feasibility tolerances (C, W scale)
    p_max_w: float = 500.0  # heater upper bound [W] (lower bound 0)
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
        for name, lo, strict in (
            ("alpha", 0.0, True),
            ("beta", 0.0, False),
            ("t_over", 0.0, False),
            ("slack_linear", 0.0, False),
            ("slack_quadratic", 0.0, False),
            ("p_max_w", 0.0, True),
            ("solver_tol", 0.0, True),
        ):
            v = getattr(self, name)
            if (
                isinstance(v, bool)
                or not isinstance(v, (int, float))
                or not math.isfinite(v)
                or v < lo
                or (strict and v == lo)
            ):
                raise ValueError(
                    f"controller setting {name} = {v!r} must be a finite number {'>' if strict else '>='} {lo}"
                )
        if self.constraint_steps is not None:
            steps = self.constraint_steps
            if (
                isinstance(steps, (str, bytes))
                or not hasattr(steps, "__iter__")
                or not steps
                or not all(isinstance(k, int) and not isinstance(k, bool) and 1 <= k <= self.np for k in steps)
            ):
                raise ValueError(
                    f"controller setting constraint_steps = {steps!r} must be a non-empty list of steps "
                    f"in 1..np = {self.np}"
                )
            object.__setattr__(self, "constraint_steps", tuple(sorted(set(steps))))
        if self.du_max is not None and (
            isinstance(self.du_max, bool)
            or not isinstance(self.du_max, (int, float))
            or not math.isfinite(self.du_max)
            or not self.du_max > 0
        ):
            raise ValueError(f"controller setting du_max = {self.du_max!r} must be a finite number > 0 or absent")
        if not isinstance(self.extra, dict):
            raise ValueError(f"controller setting extra = {self.extra!r} must be a table")
        owned = sorted(set(self.extra) & set(_OWNED_MPC_KEYS))
        if owned:
            raise ValueError(
                f"controller setting extra may not set {owned}: use the controller settings "
                f"themselves (p_max_w for u_max; u_min is 0)"
            )
        if self.fallback not in FALLBACKS:
            raise ValueError(f"controller setting fallback = {self.fallback!r}; allowed: {FALLBACKS}")
        if self.disturbance not in DISTURBANCE_MODELS:
            raise ValueError(f"controller setting disturbance = {self.disturbance!r}; allowed: {DISTURBANCE_MODELS}")
        if isinstance(self.disturbance_gain, bool) or not (
            isinstance(self.disturbance_gain, (int, float)) and 0.0 < self.disturbance_gain <= 1.0
        ):
            raise ValueError(f"controller setting disturbance_gain = {self.disturbance_gain!r} must be in (0, 1]")

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ControllerSettings:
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

    def with_overrides(self, overrides: dict[str, Any]) -> ControllerSettings:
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
            "solver": {
                "method": self.qp_method,
                "max_iter": int(self.max_iter),
                "tol_gap_abs": float(self.solver_tol),
                "tol_gap_rel": float(self.solver_tol),
                "tol_feas": float(self.solver_tol),
            },
        }
        if self.du_max is not None:
            s["du_max"] = float(self.du_max)
        s.update(self.extra)
        return s
