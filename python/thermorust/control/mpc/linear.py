"""Linear MPC (paper eq. 7) on the Rust core: the condensed QP, solved by a dense active-set
method (default) or by clarabel's interior-point method.

    mpc = LinearMpc(MpcSettings(np=30, nc=3, alpha=1.0, beta=1e-4))
    res = mpc.step(model, x0, u_prev, reference, disturbance=d)
    apply(res.u)

`model` is a :class:`StateSpaceArrays` (x+ = A x + B u + e, y = C x + D u + f), any object with
attributes ``A, B, C, D, e, f``, or a sequence ``(A, B, C, D, e, f)``. The controller keeps its
solver between steps: the active-set method starts from the previous step's active set; clarabel
(``SolverSettings(method="clarabel")``) only updates its QP data when the sparsity pattern is
unchanged (same dimensions and settings), which is the case for a model re-linearized each step.
``MpcResult.qp_method`` says which solver produced a result.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from thermorust import _core

__all__ = [
    "CondensedQp",
    "LinearMpc",
    "MpcResult",
    "MpcSettings",
    "SolverSettings",
    "StateSpaceArrays",
    "output_disturbance",
]

FloatArray = NDArray[np.float64]
PerChannel = float | Sequence[float]


@dataclass
class SolverSettings:
    """QP solver choice, limits and tolerances.

    ``method="active_set"`` (default): the dense dual active-set solver of mpc_core, warm
    started from the previous step; clarabel re-solves a step it fails on when
    ``clarabel_on_failure``. ``method="clarabel"``: clarabel's interior-point method only. The
    remaining fields without an ``active_set_`` prefix are clarabel's.
    """

    method: Literal["active_set", "clarabel"] = "active_set"
    clarabel_on_failure: bool = True
    active_set_max_iter: int = 2000
    active_set_tol_feas: float = 1e-9
    active_set_warm_start: bool = True
    max_iter: int = 100
    time_limit_s: float | None = None
    tol_gap_abs: float = 1e-8
    tol_gap_rel: float = 1e-8
    tol_feas: float = 1e-8
    accept_almost_solved: bool = False
    equilibrate: bool = True
    iterative_refinement: bool = False
    verbose: bool = False
    # "qdldl", "auto", or "faer" (only if the extension was built with mpc_core's faer feature).
    direct_solve_method: str = "qdldl"
    static_regularization_constant: float = 1e-8
    max_threads: int = 1


@dataclass
class MpcSettings:
    """Controller settings; validated by the Rust core (errors name the field and the value).

    Per-channel fields take a scalar (all channels) or one value per zone (alpha, t_over,
    t_under) or per heater (beta, u_min, u_max, du_max). ``constraint_steps`` are the 1-based
    prediction steps that carry the soft output bounds (None = all Np steps).
    """

    np: int = 30
    nc: int = 3
    alpha: PerChannel = 1.0
    beta: PerChannel = 1e-4
    u_min: PerChannel = 0.0
    u_max: PerChannel = 500.0
    du_max: PerChannel | None = None
    output_upper: bool = True
    t_over: PerChannel = 0.0
    t_under: PerChannel | None = None
    constraint_steps: Sequence[int] | None = None
    slack_linear: float = 1e3
    slack_quadratic: float = 1e3
    screening: bool = True
    fallback: Literal["hold_previous", "all_off"] = "hold_previous"
    solver: SolverSettings = field(default_factory=SolverSettings)

    @classmethod
    def large_bank(cls, np: int = 5) -> MpcSettings:
        """The reduced formulation for hundreds of heaters (Rust ``MpcSettings::large_bank``):
        Nc = 1 and the output bound on steps 1, 5, 10, 20, Np (those <= Np)."""
        steps = sorted({k for k in (1, 5, 10, 20, np) if 1 <= k <= np})
        return cls(np=np, nc=1, constraint_steps=steps)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        t = d["solver"].get("time_limit_s")
        if t is not None and t == float("inf"):
            d["solver"]["time_limit_s"] = None
        return _jsonable(d, "settings")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> MpcSettings:
        d = dict(d)
        unknown = set(d) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ValueError(
                f"unknown MPC settings {sorted(unknown)}; allowed: {[f.name for f in dataclasses.fields(cls)]}"
            )
        solver = d.pop("solver", None)
        if isinstance(solver, Mapping):
            names = {f.name for f in dataclasses.fields(SolverSettings)}
            bad = set(solver) - names
            if bad:
                raise ValueError(f"unknown solver settings {sorted(bad)}; allowed: {sorted(names)}")
            solver = SolverSettings(**solver)
        return cls(**d, solver=solver if solver is not None else SolverSettings())


def _jsonable(v: Any, path: str) -> Any:
    """Plain JSON values; NaN/inf are refused here because JSON cannot carry them."""
    if isinstance(v, dict):
        return {k: _jsonable(x, f"{path}.{k}") for k, x in v.items()}
    if isinstance(v, np.ndarray):
        v = v.tolist()
    if isinstance(v, (list, tuple)):
        return [_jsonable(x, f"{path}[{i}]") for i, x in enumerate(v)]
    if isinstance(v, (np.floating, np.integer, np.bool_)):
        v = v.item()
    if isinstance(v, float) and not np.isfinite(v):
        raise ValueError(f"{path} = {v}; must be a finite number")
    return v


@dataclass
class StateSpaceArrays:
    """x+ = A x + B u + e,  y = C x + D u + f."""

    A: FloatArray
    B: FloatArray
    C: FloatArray
    D: FloatArray
    e: FloatArray
    f: FloatArray


@dataclass
class MpcResult:
    u: FloatArray
    """First input u_0 (W), the command to apply now."""
    u_sequence: FloatArray
    """[Nc, nu] inputs u_0..u_{Nc-1} (held after Nc)."""
    y_pred: FloatArray
    """[Np, ny] predicted outputs y_1..y_Np for that sequence."""
    status: str
    iterations: int
    """Active-set add/drop steps, or clarabel interior-point iterations."""
    solve_time_s: float
    fallback: bool
    max_slack: float
    du_sequence: FloatArray
    step_time_s: float
    objective: float
    solver_rebuilt: bool
    solves: int
    """QP solves in this step (clarabel: > 1 while screening grows its working set)."""
    qp_method: str
    """Solver that produced this result: "active_set", or "clarabel" (chosen, or taking over)."""


@dataclass
class CondensedQp:
    """minimise 1/2 z'Hz + g'z + constant  s.t.  A z <= b;  z = [du (Nc*nu), slacks]."""

    H: FloatArray
    g: FloatArray
    constant: float
    A: FloatArray
    b: FloatArray
    y0: FloatArray
    phi: FloatArray
    n_du: int
    n_slack_upper: int
    n_slack_lower: int

    def objective(self, z: ArrayLike) -> float:
        z = np.asarray(z, dtype=float)
        return float(0.5 * z @ self.H @ z + self.g @ z + self.constant)


ModelLike = StateSpaceArrays | Sequence[ArrayLike] | Any


def _model_arrays(model: ModelLike) -> tuple[FloatArray, ...]:
    if isinstance(model, (tuple, list)):
        if len(model) != 6:
            raise ValueError(f"model sequence has {len(model)} entries; expected (A, B, C, D, e, f)")
        parts = list(model)
    else:
        parts = []
        for name in ("A", "B", "C", "D", "e", "f"):
            v = getattr(model, name, None)
            if v is None:
                v = getattr(model, name.lower(), None)
            if v is None:
                raise ValueError(f"model has no attribute {name!r}; pass StateSpaceArrays or (A, B, C, D, e, f)")
            parts.append(v)
    out = []
    for name, v, nd in zip(("A", "B", "C", "D", "e", "f"), parts, (2, 2, 2, 2, 1, 1), strict=False):
        a = np.ascontiguousarray(v, dtype=np.float64)
        if a.ndim != nd:
            raise ValueError(f"model matrix {name} has {a.ndim} dimensions (shape {a.shape}); expected {nd}")
        out.append(a)
    return tuple(out)


def _vec(name: str, v: ArrayLike) -> FloatArray:
    a = np.ascontiguousarray(v, dtype=np.float64)
    if a.ndim == 0:
        a = a.reshape(1)
    if a.ndim != 1:
        raise ValueError(f"{name} must be one-dimensional, got shape {a.shape}")
    return a


class LinearMpc:
    """Condensed linear MPC; one instance per control loop (it keeps the solver between steps)."""

    def __init__(self, settings: MpcSettings | Mapping[str, Any] | None = None) -> None:
        if settings is None:
            settings = MpcSettings()
        elif isinstance(settings, Mapping):
            settings = MpcSettings.from_dict(settings)
        elif not isinstance(settings, MpcSettings):
            raise ValueError(f"settings must be MpcSettings or a dict, got {type(settings).__name__}")
        self.settings: MpcSettings = settings
        self._core = _core.MpcController(json.dumps(settings.to_dict()))

    def _args(
        self, model: ModelLike, x0: ArrayLike, u_prev: ArrayLike, reference: ArrayLike, disturbance: ArrayLike | None
    ) -> tuple[Any, ...]:
        a, b, c, d, e, f = _model_arrays(model)
        dist = None if disturbance is None else _vec("disturbance", disturbance)
        return (a, b, c, d, e, f, _vec("x0", x0), _vec("u_prev", u_prev), _vec("reference", reference), dist)

    def step(
        self,
        model: ModelLike,
        x0: ArrayLike,
        u_prev: ArrayLike,
        reference: ArrayLike,
        disturbance: ArrayLike | None = None,
    ) -> MpcResult:
        """Solve one step. The GIL is released during condensing and the solve.

        ``disturbance`` is the output-disturbance estimate (measured minus model output, see
        :func:`output_disturbance`), held over the horizon; None means zero.
        """
        r = self._core.step(*self._args(model, x0, u_prev, reference, disturbance))
        return MpcResult(**r)

    def condensed_qp(
        self,
        model: ModelLike,
        x0: ArrayLike,
        u_prev: ArrayLike,
        reference: ArrayLike,
        disturbance: ArrayLike | None = None,
    ) -> CondensedQp:
        """The condensed QP of this step in the moves du, dense (clarabel solves it as is; the
        active-set solver solves the same QP written in the inputs u)."""
        return CondensedQp(**self._core.condensed_qp(*self._args(model, x0, u_prev, reference, disturbance)))

    @property
    def solver_setups(self) -> int:
        """How many times a clarabel solver was built (0 while the active-set method solves every
        step; stays 1 on the clarabel path when data updates are reused)."""
        return int(self._core.solver_setups())


def output_disturbance(model: ModelLike, x: ArrayLike, u: ArrayLike, y_measured: ArrayLike) -> FloatArray:
    """d = y_measured - (C x + D u + f): the output-disturbance estimate for offset-free MPC."""
    a, b, c, d, e, f = _model_arrays(model)
    return np.asarray(
        _core.mpc_output_disturbance(a, b, c, d, e, f, _vec("x", x), _vec("u", u), _vec("y_measured", y_measured))
    )
