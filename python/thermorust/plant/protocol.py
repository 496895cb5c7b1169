"""One plant interface, two implementations: the simulator and the lab rig.

A closed-loop run, its log and its report only ever see a :class:`Plant`, as TCLab's
``TCLab`` and ``TCLabModel`` share one interface. Every implementation turns all heaters
off in :meth:`Plant.close`, and ``with plant:`` guarantees that on every exit path.
"""
from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt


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

    def reset(self) -> None:
        """Back to the initial state (simulator) or heaters off and clock restarted (rig)."""

    def apply(self, powers_w: npt.ArrayLike) -> None:
        """Command every heater, in W, held until the next call. Validated: finite, 0..p_max_w."""

    def advance(self, seconds: float) -> None:
        """Let time pass with the current commands (simulator: integrate; rig: wait)."""

    def read_frame(self) -> npt.NDArray[np.uint16]:
        """One radiometric camera frame: temperature-linear counts, kelvin = counts * kelvin_per_count."""

    def zone_temperatures(self) -> npt.NDArray[np.float64]:
        """Zone temperatures in deg C, from a fresh frame through the one zone-averaging path."""

    def close(self) -> None:
        """All heaters off and resources released. Idempotent."""

    def __enter__(self) -> "Plant": ...

    def __exit__(self, *exc: object) -> None: ...
