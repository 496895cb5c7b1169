"""The lab clock: absolute deadlines on the monotonic clock, optionally time-scaled.

Sample k is due at ``t0 + k * Ts`` (lab seconds, ``time_scale`` lab seconds per wall second), not
at "the end of the last wait + Ts", so the compute time of each step and the sleep's own lateness
never accumulate: over hours the schedule does not drift. A wait that starts past its deadline
is an overrun: counted, logged, and, if later than the configured limit, an error
(:class:`OverrunError`) that ends the run.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from thermorust.plant.protocol import PlantStopped

log = logging.getLogger(__name__)

#: the final stretch of a wait is spun on the clock instead of slept (sleep wakes up late)
SPIN_S = 0.0015


class OverrunError(PlantStopped):
    """A sample started later than the allowed fraction of a sample period."""

    def __init__(self, late_s: float, limit_s: float, deadline_s: float) -> None:
        super().__init__(
            "overrun",
            f"lab clock overrun: {late_s:.3f} s late for the deadline at {deadline_s:.3f} s "
            f"(limit {limit_s:.3f} s; raise interlocks.overrun_limit_fraction on a loaded machine)",
        )
        self.late_s = late_s


@dataclass
class ClockStats:
    overruns: int = 0
    worst_overrun_s: float = 0.0
    #: wake-up lateness of the last 100 000 waits, lab seconds (the deadline jitter)
    lateness_s: deque[float] = field(default_factory=lambda: deque(maxlen=100_000))


class LabClock:
    """``now()`` in lab seconds since :meth:`start`; :meth:`wait_until` sleeps to an absolute deadline."""

    def __init__(self, time_scale: float = 1.0, monotonic: Callable[[], float] = time.monotonic) -> None:
        if not time_scale > 0:
            raise ValueError(f"invalid time_scale = {time_scale!r}: allowed > 0")
        self.time_scale = float(time_scale)
        self._mono = monotonic
        self._t0 = monotonic()
        self.stats = ClockStats()

    def start(self) -> None:
        self._t0 = self._mono()
        self.stats = ClockStats()

    def now(self) -> float:
        return (self._mono() - self._t0) * self.time_scale

    def wall_of(self, lab_s: float) -> float:
        """The monotonic wall time of lab time ``lab_s``."""
        return self._t0 + lab_s / self.time_scale

    def check_start(self, deadline_s: float, period_s: float, limit_fraction: float | None) -> float:
        """Called when a wait for ``deadline_s`` begins: lateness (lab s, 0 if on time); counts and
        logs an overrun, raises :class:`OverrunError` past ``limit_fraction * period_s``."""
        late = self.now() - deadline_s
        if late <= 0:
            return 0.0
        self.stats.overruns += 1
        self.stats.worst_overrun_s = max(self.stats.worst_overrun_s, late)
        log.warning(
            "lab clock overrun %d: %.3f s late for the deadline at %.3f s", self.stats.overruns, late, deadline_s
        )
        if limit_fraction is not None and late > limit_fraction * period_s:
            raise OverrunError(late, limit_fraction * period_s, deadline_s)
        return late

    def sleep_until(self, deadline_s: float, *, record: bool = True) -> float:
        """Sleep to lab time ``deadline_s``; returns (and records) the wake-up lateness in lab seconds."""
        wall = self.wall_of(deadline_s)
        while True:
            remaining = wall - self._mono()
            if remaining <= 0:
                break
            if remaining > SPIN_S:
                time.sleep(remaining - SPIN_S)
        late = self.now() - deadline_s
        if record:
            self.stats.lateness_s.append(late)
        return late
