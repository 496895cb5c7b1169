"""Linear MPC (paper eq. 7) on the Rust core: the condensed QP, solved by a dense active-set
method (default) or by clarabel's interior-point method.

    mpc = LinearMpc(MpcSettings(np=30, nc=3, alpha=1.0, beta=1e-4))  # thermorust.config.mpc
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

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from thermorust import _core
from thermorust.config.mpc import MpcSettings, SolverSettings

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
    terminal_slack: float
    """Largest terminal-constraint violation |y_Np - r| - tolerance over the zones (C); 0 when off."""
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
    """minimise 1/2 z'Hz + g'z + constant  s.t.  A z <= b;  z = [du (Nc*nu), slacks] (upper, lower,
    terminal)."""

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
    n_slack_terminal: int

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
        a = np.asarray(v, dtype=np.float64)
        if not (a.flags.c_contiguous or a.flags.f_contiguous):
            # either order is taken without a copy (Fortran order is the core's own layout)
            a = np.ascontiguousarray(a)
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
