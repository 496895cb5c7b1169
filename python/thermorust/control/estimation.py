"""Measurements the controller can trust, and what it does without one.

- :class:`FrameGuard` (used by the runner) refuses a frame that is missing, non-finite,
  implausible, or *frozen*: bit-identical zone means to the previous frame. Camera noise (NETD
  ~0.05 K, quantisation 0.04 K) makes two real frames with 15 identical zone means practically
  impossible, while a camera or driver that repeats its buffer delivers exactly that.
- :class:`MeasurementHold` (used by a model-based controller) bridges a refused frame with the
  model's prediction of this sample, for at most ``max_missing`` consecutive samples; one more
  raises :class:`SafeStop`, after which the runner turns every heater off and ends the run.

A refused frame is passed to the controller as an all-NaN measurement (the Controller protocol's
"no valid measurement this sample").
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


class SafeStop(RuntimeError):
    """The controller cannot go on safely (no valid measurement for too long): heaters off, end."""


class FrameGuard:
    """Decides whether this sample's zone temperatures may be used; remembers the last frame."""

    def __init__(self, low_c: float = -40.0, high_c: float = 600.0) -> None:
        if not low_c < high_c:
            raise ValueError(f"low_c = {low_c} must be below high_c = {high_c}")
        self.low_c, self.high_c = float(low_c), float(high_c)
        self._last: FloatArray | None = None
        self.refused = 0

    def reset(self) -> None:
        self._last = None
        self.refused = 0

    def check(self, y: npt.ArrayLike | None) -> str | None:
        """None when ``y`` is usable, else the reason it is refused (``None`` input: no frame)."""
        if y is None:
            reason: str | None = "frame dropped"
        else:
            a = np.asarray(y, dtype=np.float64)
            if not np.all(np.isfinite(a)):
                reason = "non-finite zone temperatures"
            elif np.any(a < self.low_c) or np.any(a > self.high_c):
                reason = f"zone temperatures outside the plausible [{self.low_c:g}, {self.high_c:g}] C"
            elif self._last is not None and a.shape == self._last.shape and np.array_equal(a, self._last):
                reason = "frozen frame (identical to the previous one)"
            else:
                reason = None
            if reason is None or reason.startswith("frozen"):
                self._last = a.copy()
        if reason is not None:
            self.refused += 1
        return reason


def missing(y: npt.ArrayLike) -> bool:
    """True for the all-NaN "no valid measurement" of the Controller protocol."""
    return bool(np.all(np.isnan(np.asarray(y, dtype=np.float64))))


class MeasurementHold:
    """Counts consecutive samples without a measurement and allows up to ``max_missing``."""

    def __init__(self, max_missing: int) -> None:
        if isinstance(max_missing, bool) or not isinstance(max_missing, int) or max_missing < 0:
            raise ValueError(f"max_missing = {max_missing!r} must be an integer >= 0")
        self.max_missing = max_missing
        self.consecutive = 0
        self.total = 0

    def reset(self) -> None:
        self.consecutive = 0
        self.total = 0

    def measured(self) -> None:
        self.consecutive = 0

    def bridge(self, prediction: FloatArray) -> FloatArray:
        """The estimate to use for a missing sample, or :class:`SafeStop` past the limit."""
        self.consecutive += 1
        self.total += 1
        if self.consecutive > self.max_missing:
            raise SafeStop(
                f"no valid camera frame for {self.consecutive} consecutive samples "
                f"(max_missing_frames = {self.max_missing}): heaters off"
            )
        if not np.all(np.isfinite(prediction)):
            raise SafeStop("no valid camera frame and a non-finite model prediction: heaters off")
        return np.asarray(prediction, dtype=np.float64).copy()
