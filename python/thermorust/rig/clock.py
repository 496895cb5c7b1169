"""The lab clock: absolute deadlines on the monotonic clock, optionally time-scaled.

Sample k is due at ``t0 + k * Ts`` (lab seconds, ``time_scale`` lab seconds per wall second), not
at "the end of the last wait + Ts", so the compute time of each step and the sleep's own lateness
never accumulate: over hours the schedule does not drift. A wait that starts past its deadline
is an overrun: counted, logged, and, if later than the configured limit, an error
(:class:`OverrunError`) that ends the run.
"""

from __future__ import annotations

import logging
import math
import threading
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
    """``now()`` in lab seconds since :meth:`start`; :meth:`sleep_until` sleeps to an absolute deadline.

    :meth:`elapsed` is the lab time since the clock was made, which :meth:`start` does not restart
    (devices and cameras that outlive a run keep their own schedule on it).
    """

    def __init__(self, time_scale: float = 1.0, monotonic: Callable[[], float] = time.monotonic) -> None:
        if not time_scale > 0:
            raise ValueError(f"invalid time_scale = {time_scale!r}: allowed > 0")
        self.time_scale = float(time_scale)
        self._mono = monotonic
        self._w0 = monotonic()
        self._t0 = 0.0  # elapsed() at start()
        self.stats = ClockStats()

    def elapsed(self) -> float:
        return (self._mono() - self._w0) * self.time_scale

    def start(self) -> None:
        self._t0 = self.elapsed()
        self.stats = ClockStats()

    def now(self) -> float:
        return self.elapsed() - self._t0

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
        self.sleep_until_elapsed(deadline_s + self._t0)
        late = self.now() - deadline_s
        if record:
            self.stats.lateness_s.append(late)
        return late

    def sleep_until_elapsed(self, target_s: float) -> None:
        """Sleep until :meth:`elapsed` reaches ``target_s``."""
        wall = self._w0 + target_s / self.time_scale
        _sleep_to_wall(wall, self._mono)


def _sleep_to_wall(wall: float, mono: Callable[[], float]) -> None:
    while True:
        remaining = wall - mono()
        if remaining <= 0:
            return
        if remaining > SPIN_S:
            time.sleep(remaining - SPIN_S)


class VirtualLabClock(LabClock):
    """The virtual rig's clock: lab time runs ``time_scale`` times the wall clock only while the
    host sleeps on it (waiting for a deadline or a camera frame), and stops exactly at the time
    slept to; the rest of the time (the controller's compute, a store commit, a link round trip)
    it runs at the wall clock's rate, as on the real rig.

    A time-scaled clock that always ran fast would turn a wall millisecond of compute or
    scheduling lag into ``time_scale`` lab milliseconds: at 60x on a loaded machine, 30 ms of lag
    is 1.8 s of a 6 s period during which the plant runs on the old inputs. On the real rig that
    compute is a few milliseconds of a 6 s period; here too. The simulator, the virtual device and
    the simulated camera all take their time from :meth:`elapsed`.
    """

    def __init__(self, time_scale: float = 1.0, monotonic: Callable[[], float] = time.monotonic) -> None:
        super().__init__(time_scale, monotonic)
        self._lock = threading.Lock()
        self._e_mark = 0.0  # elapsed() at the wall time _w_mark
        self._w_mark = self._w0
        self._rate = 1.0
        self._cap = math.inf

    def _elapsed_locked(self) -> float:
        return min(self._e_mark + (self._mono() - self._w_mark) * self._rate, self._cap)

    def elapsed(self) -> float:
        with self._lock:
            return self._elapsed_locked()

    def _rebase(self, rate: float, cap: float) -> None:
        e = self._elapsed_locked()
        self._e_mark, self._w_mark, self._rate, self._cap = e, self._mono(), rate, cap

    def sleep_until_elapsed(self, target_s: float) -> None:
        with self._lock:
            start = self._elapsed_locked()
            if target_s <= start:
                return
            self._rebase(self.time_scale, target_s)
            wall = self._w_mark + (target_s - start) / self.time_scale
        try:
            _sleep_to_wall(wall, self._mono)
        finally:
            with self._lock:
                self._rebase(1.0, math.inf)
