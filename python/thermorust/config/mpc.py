"""The MPC core's settings (JSON schema of ``mpc_core::MpcSettings``) as Python dataclasses.

Every default is read from the Rust core at import (``_core.mpc_default_settings()``): the
shipped controller settings have one home, ``MpcSettings::default()`` in Rust. Validation is the
Rust core's too; its errors name the field, the value and what is allowed.

``constraint_steps`` has one meaning everywhere: ``"all"`` (every prediction step),
``"first_quarter_last"`` (steps 1, round(np/4) and np: 1, 5, 20 at np = 20; the default), or a
strictly increasing list of 1-based steps.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from thermorust import _core

PerChannel = float | Sequence[float]
ConstraintSteps = str | Sequence[int]

_RUST_DEFAULTS: dict[str, Any] = json.loads(_core.mpc_default_settings())
_SOLVER: dict[str, Any] = _RUST_DEFAULTS["solver"]
# the heater bound of the shipped settings (a scalar in the Rust default)
DEFAULT_U_MAX: float = float(_RUST_DEFAULTS["u_max"])


def rust_default_settings() -> dict[str, Any]:
    """``MpcSettings::default()`` of the Rust core, as JSON values (a fresh copy)."""
    return json.loads(_core.mpc_default_settings())


@dataclass
class SolverSettings:
    """QP solver choice, limits and tolerances (defaults from the Rust core).

    ``method="active_set"``: the dense dual active-set solver of mpc_core, warm started from the
    previous step; clarabel re-solves a step it fails on when ``clarabel_on_failure``.
    ``method="clarabel"``: clarabel's interior-point method only. The fields without an
    ``active_set_`` prefix are clarabel's.
    """

    method: Literal["active_set", "clarabel"] = _SOLVER["method"]
    clarabel_on_failure: bool = _SOLVER["clarabel_on_failure"]
    active_set_max_iter: int = _SOLVER["active_set_max_iter"]
    active_set_tol_feas: float = _SOLVER["active_set_tol_feas"]
    active_set_warm_start: bool = _SOLVER["active_set_warm_start"]
    max_iter: int = _SOLVER["max_iter"]
    time_limit_s: float | None = _SOLVER["time_limit_s"]
    tol_gap_abs: float = _SOLVER["tol_gap_abs"]
    tol_gap_rel: float = _SOLVER["tol_gap_rel"]
    tol_feas: float = _SOLVER["tol_feas"]
    accept_almost_solved: bool = _SOLVER["accept_almost_solved"]
    equilibrate: bool = _SOLVER["equilibrate"]
    iterative_refinement: bool = _SOLVER["iterative_refinement"]
    verbose: bool = _SOLVER["verbose"]
    # "qdldl", "auto", or "faer" (only if the extension was built with mpc_core's faer feature)
    direct_solve_method: str = _SOLVER["direct_solve_method"]
    static_regularization_constant: float = _SOLVER["static_regularization_constant"]
    max_threads: int = _SOLVER["max_threads"]
    # threads of the condensing for banks of >= 64 heaters (same results for any count; 2 pays
    # only with a spare core)
    condense_threads: int = _SOLVER["condense_threads"]

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "solver") -> SolverSettings:
        names = {f.name for f in dataclasses.fields(cls)}
        bad = sorted(set(d) - names)
        if bad:
            raise ValueError(f"unknown {where} setting(s) {bad}; allowed: {sorted(names)}")
        return cls(**d)


@dataclass
class MpcSettings:
    """The MPC core's settings (defaults from the Rust core; see the module docstring).

    Per-channel fields take a scalar (all channels) or one value per zone (alpha, t_over,
    t_under, terminal_tolerance) or per heater (beta, u_min, u_max, du_max).
    """

    np: int = _RUST_DEFAULTS["np"]
    nc: int = _RUST_DEFAULTS["nc"]
    # move blocking: the 0-based steps of the nc moves (first 0, increasing, < np); []: 0..nc-1
    move_steps: list[int] = field(default_factory=lambda: list(_RUST_DEFAULTS["move_steps"]))
    alpha: PerChannel = _RUST_DEFAULTS["alpha"]
    beta: PerChannel = _RUST_DEFAULTS["beta"]
    u_min: PerChannel = _RUST_DEFAULTS["u_min"]
    u_max: PerChannel = _RUST_DEFAULTS["u_max"]
    du_max: PerChannel | None = _RUST_DEFAULTS["du_max"]
    output_upper: bool = _RUST_DEFAULTS["output_upper"]
    t_over: PerChannel = _RUST_DEFAULTS["t_over"]
    t_under: PerChannel | None = _RUST_DEFAULTS["t_under"]
    constraint_steps: ConstraintSteps = _RUST_DEFAULTS["constraint_steps"]
    slack_linear: float = _RUST_DEFAULTS["slack_linear"]
    slack_quadratic: float = _RUST_DEFAULTS["slack_quadratic"]
    # the paper's terminal constraint |y_Np - r| <= tolerance [C], soft; None: off
    terminal_tolerance: PerChannel | None = _RUST_DEFAULTS["terminal_tolerance"]
    # penalty of the terminal slacks (apart from the output bound's)
    terminal_slack_linear: float = _RUST_DEFAULTS["terminal_slack_linear"]
    terminal_slack_quadratic: float = _RUST_DEFAULTS["terminal_slack_quadratic"]
    # supply circuits: [{"heaters": [0-based indices], "limit_w": W}], sum of their inputs <= limit
    circuits: list[dict[str, Any]] = field(default_factory=lambda: list(_RUST_DEFAULTS["circuits"]))
    screening: bool = _RUST_DEFAULTS["screening"]
    fallback: Literal["hold_previous", "all_off"] = _RUST_DEFAULTS["fallback"]
    solver: SolverSettings = field(default_factory=SolverSettings)

    @classmethod
    def criterion_bench(cls) -> MpcSettings:
        """The criterion benchmark case (Rust ``MpcSettings::criterion_bench``): Np 30, Nc 3, the
        output bound on every step."""
        return cls.from_dict(json.loads(_core.mpc_criterion_settings()))

    @classmethod
    def large_bank(cls, np: int = 5) -> MpcSettings:
        """The reduced formulation for hundreds of heaters (Rust ``MpcSettings::large_bank``):
        Nc = 1 and the output bound on steps 1, 5, 10, 20, Np (those <= Np)."""
        return cls.from_dict(json.loads(_core.mpc_large_bank_settings(np)))

    def resolved_constraint_steps(self) -> list[int]:
        """The prediction steps that carry the output bound, resolved by the Rust core."""
        return [int(k) for k in _core.mpc_resolved_constraint_steps(json.dumps(self.to_dict()))]

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        t = d["solver"].get("time_limit_s")
        if t is not None and t == float("inf"):
            d["solver"]["time_limit_s"] = None
        return jsonable(d, "settings")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> MpcSettings:
        d = dict(d)
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = set(d) - set(names)
        if unknown:
            raise ValueError(f"unknown MPC settings {sorted(unknown)}; allowed: {names}")
        solver = d.pop("solver", None)
        if isinstance(solver, Mapping):
            solver = SolverSettings.from_dict(solver)
        return cls(**d, solver=solver if solver is not None else SolverSettings())


def jsonable(v: Any, path: str) -> Any:
    """Plain JSON values; NaN/inf are refused here because JSON cannot carry them."""
    if isinstance(v, dict):
        return {k: jsonable(x, f"{path}.{k}" if path else str(k)) for k, x in v.items()}
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if isinstance(v, (list, tuple)):
        return [jsonable(x, f"{path}[{i}]") for i, x in enumerate(v)]
    if isinstance(v, (np.floating, np.integer, np.bool_)):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        raise ValueError(f"{path} = {v}; must be a finite number")
    return v
