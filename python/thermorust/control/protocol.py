"""One controller interface and one record of a control step, for every kind of controller.

The runner, the store and the reports depend only on these. What every step has (the input,
a status, whether the safe fallback was applied, the wall time of the step) is a field of
:class:`ControlStep`; what only some controllers have (an MPC's prediction, its solver
iterations, a PI's integrator state) is a *named signal*, declared once by the controller in
:attr:`Controller.signals` and recorded by the store under that name, so no controller fills
another's columns.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from thermorust.plant.protocol import Capability
from thermorust.store.signals import SignalSpec, SignalValue

FloatArray = npt.NDArray[np.float64]
__all__ = ["ControlStep", "Controller", "SignalSpec", "SignalValue", "check_signals"]


@dataclass(frozen=True)
class ControlStep:
    """What a controller returns for one sample.

    ``signals`` maps names declared in the controller's :attr:`Controller.signals` to a float
    (scalar signals) or an array (per-zone or per-heater signals). A signal the controller has no
    value for this step (an MPC prediction after a failed solve) is left out.
    """

    u: FloatArray
    status: str = "ok"
    fallback: bool = False
    step_time_s: float = 0.0
    signals: Mapping[str, SignalValue] = field(default_factory=dict)

    def signal(self, name: str) -> SignalValue | None:
        return self.signals.get(name)


@runtime_checkable
class Controller(Protocol):
    """What the runner needs from a controller (NARX-MPC, adaptive MPC, PI, a learned policy)."""

    @property
    def n_zones(self) -> int: ...

    @property
    def n_heaters(self) -> int: ...

    @property
    def sample_time_s(self) -> float | None:
        """The only control period the controller is valid for, or None if it adapts to any."""
        ...

    @property
    def p_max_w(self) -> float:
        """The highest heater command the controller may issue, W."""
        ...

    @property
    def requires(self) -> frozenset[Capability]:
        """Plant capabilities the controller needs (adaptive MPC: heater temperatures)."""
        ...

    @property
    def signals(self) -> Mapping[str, SignalSpec]:
        """The named signals each :class:`ControlStep` may carry."""
        ...

    def reset(self, y0: FloatArray) -> None: ...

    def step(self, y: FloatArray, reference: FloatArray) -> ControlStep: ...

    def describe(self) -> dict[str, Any]:
        """Settings and model identity for the run log (JSON-serialisable)."""
        ...


def check_signals(step: ControlStep, specs: Mapping[str, SignalSpec], n_zones: int, n_heaters: int) -> None:
    """Every signal of ``step`` is declared, has its declared length and is finite."""
    for name, value in step.signals.items():
        spec = specs.get(name)
        if spec is None:
            raise ValueError(
                f"control step carries signal {name!r}, which the controller does not declare "
                f"(declared: {sorted(specs)})"
            )
        a = np.asarray(value, dtype=np.float64).reshape(-1)
        n = spec.length(n_zones, n_heaters)
        if a.shape != (n,):
            raise ValueError(f"signal {name!r} has {a.size} values; declared {spec.size} ({n})")
        if not all(math.isfinite(v) for v in a.tolist()):
            raise ValueError(f"signal {name!r} has non-finite values: {a.tolist()}")
