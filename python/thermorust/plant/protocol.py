"""One plant interface for the simulator, the lab rig and every wrapper around them.

A closed-loop run, its log and its report only ever see a :class:`Plant`, as TCLab's ``TCLab``
and ``TCLabModel`` share one interface. Abilities that only some plants have (heater surface
temperatures, the true sheet field, running a whole input sequence at once) are declared in
:attr:`Plant.capabilities`; callers test membership instead of probing attributes, and a plant
asked for an ability it did not declare raises :class:`UnsupportedCapability`.

Every implementation turns all heaters off in :meth:`Plant.close`, and ``with plant:``
guarantees that on every exit path.
"""

from __future__ import annotations

import enum
from typing import Any, Protocol, Self, runtime_checkable

import numpy as np
import numpy.typing as npt


class Capability(enum.StrEnum):
    """Optional abilities a plant may declare."""

    HEATER_TEMPERATURES = "heater_temperatures"  # heater surface temperatures (adaptive MPC needs them)
    SHEET_TEMPERATURES = "sheet_temperatures"  # the true sheet field, not what the camera sees
    RUN_SEQUENCE = "run_sequence"  # a whole open-loop input sequence in one call


class UnsupportedCapability(RuntimeError):
    """A plant was asked for an ability it does not declare."""

    def __init__(self, plant: object, capability: Capability) -> None:
        super().__init__(
            f"{type(plant).__name__} does not provide {capability.value!r} "
            f"(its capabilities: {sorted(c.value for c in getattr(plant, 'capabilities', ()))})"
        )
        self.capability = capability


class FrameUnavailable(RuntimeError):
    """No camera frame this sample (dropped, timed out): the caller holds its estimate or stops."""


@runtime_checkable
class Plant(Protocol):
    """What the controller, the runner and the historian need from a heater bank + camera."""

    @property
    def n_heaters(self) -> int: ...

    @property
    def n_zones(self) -> int: ...

    @property
    def p_max_w(self) -> float:
        """Upper bound of each heater command in W (lower bound is 0)."""
        ...

    @property
    def kelvin_per_count(self) -> float:
        """Camera scale of :meth:`read_frame`: kelvin = counts * kelvin_per_count (A35: 0.04)."""
        ...

    @property
    def time_s(self) -> float:
        """Seconds since :meth:`reset` (simulated time, or wall time on the rig)."""
        ...

    @property
    def capabilities(self) -> frozenset[Capability]:
        """The optional abilities this plant provides."""
        ...

    @property
    def seed(self) -> int | None:
        """The seed of the plant's randomness (camera noise), or None for a physical plant."""
        ...

    def configuration(self) -> dict[str, Any]:
        """A JSON-serialisable description for provenance (plant configuration; {} if none)."""
        ...

    def reset(self) -> None:
        """Back to the initial state (simulator) or heaters off and clock restarted (rig)."""

    def apply(self, powers_w: npt.ArrayLike) -> None:
        """Command every heater, in W, held until the next call. Validated: finite, 0..p_max_w."""

    def advance(self, seconds: float) -> None:
        """Let time pass with the current commands (simulator: integrate; rig: wait)."""

    def read_frame(self) -> npt.NDArray[np.uint16]:
        """One radiometric camera frame: temperature-linear counts, kelvin = counts * kelvin_per_count."""
        ...

    def zone_temperatures(self) -> npt.NDArray[np.float64]:
        """Zone temperatures in deg C, from a fresh frame through the one zone-averaging path."""
        ...

    def heater_temperatures(self) -> npt.NDArray[np.float64]:
        """Heater surface temperatures, deg C (only with ``Capability.HEATER_TEMPERATURES``)."""
        ...

    def sheet_temperatures(self) -> npt.NDArray[np.float64]:
        """The true sheet field, deg C, (ny, nx) (only with ``Capability.SHEET_TEMPERATURES``)."""
        ...

    def run_sequence(self, powers_w: npt.ArrayLike, sample_time_s: float = 6.0) -> npt.NDArray[np.float64]:
        """Zone temperatures measured before each row of ``powers_w`` is applied for one sample
        (only with ``Capability.RUN_SEQUENCE``)."""
        ...

    def close(self) -> None:
        """All heaters off and resources released. Idempotent."""

    def __enter__(self) -> Self: ...

    def __exit__(self, *exc: object) -> None: ...


class PlantBase:
    """Shared behaviour of Plant implementations: undeclared abilities raise, ``with`` closes."""

    @property
    def capabilities(self) -> frozenset[Capability]:
        return frozenset()

    @property
    def seed(self) -> int | None:
        return None

    def configuration(self) -> dict[str, Any]:
        return {}

    def close(self) -> None:
        raise NotImplementedError

    def heater_temperatures(self) -> npt.NDArray[np.float64]:
        raise UnsupportedCapability(self, Capability.HEATER_TEMPERATURES)

    def sheet_temperatures(self) -> npt.NDArray[np.float64]:
        raise UnsupportedCapability(self, Capability.SHEET_TEMPERATURES)

    def run_sequence(self, powers_w: npt.ArrayLike, sample_time_s: float = 6.0) -> npt.NDArray[np.float64]:
        raise UnsupportedCapability(self, Capability.RUN_SEQUENCE)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class PlantStopped(RuntimeError):
    """Raised by a plant that ended the run itself (an interlock, a clock overrun) after turning
    every heater off; the closed-loop runner records :attr:`status` as the run's status (one of
    :data:`thermorust.store.run_store.RUN_STATUSES`)."""

    status: str = "failed"

    def __init__(self, status: str, what: str) -> None:
        super().__init__(f"{status}: {what}")
        self.status = status
        self.what = what
