"""Cameras on one interface: frames, their validation, a replaying camera and a simulated camera.

A :class:`Camera` delivers :class:`Frame` objects (temperature-linear counts, the camera's frame
counter, the lab time of arrival). :class:`FrameValidator` decides whether a frame is a reading:
size, format, a frame counter that advances, age, bit-identical content (a frozen sensor; a
real microbolometer never repeats a frame bit for bit, NETD ~0.05 K) and a plausible range. A
frozen or late frame is an error, never a reading.

The GenICam driver (FLIR A35 and any GenTL camera) is :mod:`thermorust.rig.genicam`; the camera
replaying stored frames and the camera fed by the simulator are here, so everything downstream
of the camera is tested without one.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
import numpy.typing as npt

from thermorust.plant.camera import KELVIN
from thermorust.rig.clock import LabClock

MONO14_MASK = 0x3FFF


class CameraError(RuntimeError):
    """The camera failed (could not open, configure or deliver)."""


class CameraTimeout(CameraError):
    """No frame within the fetch timeout: the camera is silent."""


class FrameError(CameraError):
    """A frame that is not a reading; ``reason`` is one of size, format, frozen, late, range."""

    def __init__(self, reason: str, what: str) -> None:
        super().__init__(f"invalid camera frame ({reason}): {what}")
        self.reason = reason


@dataclass(frozen=True)
class Frame:
    counts: npt.NDArray[np.uint16]  # (H, W) temperature-linear counts, kelvin = counts * kelvin_per_count
    frame_id: int  # the camera's frame counter
    time_s: float  # lab time of arrival
    pixel_format: str = "Mono14"


class Camera(Protocol):
    kelvin_per_count: float

    def open(self) -> None: ...

    def grab(self, timeout_s: float) -> Frame:
        """The next frame newer than the last one grabbed; CameraTimeout after ``timeout_s`` (lab s)."""
        ...

    def describe(self) -> dict[str, object]:
        """What the camera is and what it accepted (JSON-serialisable)."""
        ...

    def close(self) -> None: ...


def to_counts(data: npt.ArrayLike, width: int, height: int, pixel_format: str) -> npt.NDArray[np.uint16]:
    """A buffer's pixels as uint16 counts (H, W).

    Mono14 arrives in 16-bit words with the top two bits zero; a Mono16 buffer (a camera left in
    Mono16) is masked with 0x3FFF, as the A35's temperature-linear output is 14 bits wide. Mono8
    (simulators such as TLSimu) is widened; it is not radiometric, which the driver states.
    """
    a = np.asarray(data)
    if a.size != width * height:
        raise FrameError("size", f"{a.size} pixels in a {width} x {height} {pixel_format} buffer")
    a = a.reshape(height, width)
    if pixel_format == "Mono14":
        out = a.astype(np.uint16, copy=True)
        if out.max(initial=0) > MONO14_MASK:
            raise FrameError("format", f"Mono14 buffer holds values above 0x3FFF (max {int(out.max()):#x})")
        return out
    if pixel_format == "Mono16":
        return (a.astype(np.uint16) & MONO14_MASK).astype(np.uint16)
    if pixel_format == "Mono8":
        return a.astype(np.uint16)
    raise FrameError("format", f"pixel format {pixel_format!r}: allowed Mono14, Mono16 (masked 0x3FFF), Mono8")


class FrameValidator:
    """Checks each frame against the previous one; raises :class:`FrameError`."""

    def __init__(
        self,
        width: int,
        height: int,
        kelvin_per_count: float,
        *,
        max_age_s: float,
        plausible_c: tuple[float, float],
        formats: tuple[str, ...] = ("Mono14", "Mono16"),
    ) -> None:
        self.shape = (height, width)
        self.kelvin_per_count = kelvin_per_count
        self.max_age_s = max_age_s
        self.formats = formats
        self.plausible_counts = tuple(int(round((c + KELVIN) / kelvin_per_count)) for c in plausible_c)
        self.plausible_c = plausible_c
        self._last_id: int | None = None
        self._last: npt.NDArray[np.uint16] | None = None

    def reset(self) -> None:
        self._last_id = None
        self._last = None

    def check(self, frame: Frame, now_s: float) -> npt.NDArray[np.uint16]:
        c = frame.counts
        if frame.pixel_format not in self.formats:
            raise FrameError("format", f"pixel format {frame.pixel_format!r}; allowed {list(self.formats)}")
        if not isinstance(c, np.ndarray) or c.dtype != np.uint16 or c.shape != self.shape:
            raise FrameError(
                "size", f"{getattr(c, 'dtype', '?')} {getattr(c, 'shape', '?')}; expected uint16 {self.shape}"
            )
        age = now_s - frame.time_s
        if age > self.max_age_s:
            raise FrameError("late", f"frame {frame.frame_id} is {age:.3f} s old (limit {self.max_age_s:g} s)")
        if self._last_id is not None and frame.frame_id <= self._last_id:
            raise FrameError("frozen", f"frame counter {frame.frame_id} did not advance past {self._last_id}")
        if self._last is not None and np.array_equal(c, self._last):
            raise FrameError("frozen", f"frame {frame.frame_id} is bit-identical to the previous frame")
        lo, hi = int(c.min()), int(c.max())
        if lo < self.plausible_counts[0] or hi > self.plausible_counts[1]:
            k = self.kelvin_per_count
            raise FrameError(
                "range",
                f"pixels {lo * k - KELVIN:.1f}..{hi * k - KELVIN:.1f} C outside the plausible "
                f"{self.plausible_c[0]:g}..{self.plausible_c[1]:g} C",
            )
        self._last_id = frame.frame_id
        self._last = c
        return c


# ---------------------------------------------------------------------------------------- replay
def save_frames(path: str | Path, frames: npt.ArrayLike, times_s: npt.ArrayLike, kelvin_per_count: float) -> None:
    """Frames (N, H, W) uint16 and their lab times, as the replaying camera reads them (npz)."""
    f = np.asarray(frames)
    if f.dtype != np.uint16 or f.ndim != 3:
        raise ValueError(f"invalid frames: {f.dtype} {f.shape}; allowed uint16 (N, H, W)")
    t = np.asarray(times_s, dtype=np.float64)
    if t.shape != (f.shape[0],) or np.any(np.diff(t) <= 0):
        raise ValueError(f"invalid times_s: shape {t.shape}; allowed ({f.shape[0]},) increasing")
    np.savez_compressed(path, frames=f, times_s=t, kelvin_per_count=np.float64(kelvin_per_count))


class ReplayCamera:
    """Replays stored frames on the lab clock: frame i is available from lab time ``times_s[i]``;
    past the last frame the camera is silent (:class:`CameraTimeout`)."""

    def __init__(self, path: str | Path, clock: LabClock) -> None:
        with np.load(path, allow_pickle=False) as z:
            self.frames = np.asarray(z["frames"], dtype=np.uint16)
            self.times_s = np.asarray(z["times_s"], dtype=np.float64)
            self.kelvin_per_count = float(z["kelvin_per_count"])
        self.path = str(path)
        self.clock = clock
        self._next = 0

    def open(self) -> None:
        self._next = 0

    def grab(self, timeout_s: float) -> Frame:
        give_up = self.clock.now() + timeout_s
        now = self.clock.now()
        i = int(np.searchsorted(self.times_s, now, side="right")) - 1  # the latest frame due
        i = max(i, self._next)
        if i >= len(self.frames) or self.times_s[i] > give_up:
            self.clock.sleep_until(min(give_up, self.times_s[-1] + timeout_s), record=False)
            raise CameraTimeout(
                f"replay {self.path}: no frame within {timeout_s:g} s (frames end at {self.times_s[-1]:g} s)"
            )
        if self.times_s[i] > now:
            self.clock.sleep_until(float(self.times_s[i]), record=False)
        self._next = i + 1
        return Frame(self.frames[i].copy(), i, self.clock.now())

    def describe(self) -> dict[str, object]:
        return {"kind": "replay", "file": self.path, "frames": len(self.frames)}

    def close(self) -> None:
        pass


# ------------------------------------------------------------------------------------- simulated
class SimulatedCamera:
    """Frames rendered from a simulated world at a fixed frame period on the lab clock.

    ``render(t)`` returns the counts of the world at lab time ``t`` (the virtual rig brings its
    simulator up to ``t`` first). Faults for tests and demonstrations: :meth:`stop` (silent),
    :meth:`freeze` (the counter advances, the image does not), :meth:`hot_spot` (a region shown at
    a fixed temperature).
    """

    def __init__(
        self,
        render: Callable[[float], npt.NDArray[np.uint16]],
        clock: LabClock,
        frame_period_s: float,
        kelvin_per_count: float = 0.04,
    ) -> None:
        self.render = render
        self.clock = clock
        self.frame_period_s = float(frame_period_s)
        self.kelvin_per_count = kelvin_per_count
        self._last_index = -1
        self._last_due: float | None = None
        self._lock = threading.Lock()
        self._stopped = False
        self._frozen: npt.NDArray[np.uint16] | None = None
        self._freeze_next = False
        self._hot: tuple[tuple[int, int, int, int], int] | None = None

    def open(self) -> None:
        self._last_index = -1
        self._last_due = None

    def stop(self) -> None:
        self._stopped = True

    def freeze(self) -> None:
        self._freeze_next = True

    def hot_spot(self, rows: tuple[int, int], cols: tuple[int, int], temperature_c: float) -> None:
        counts = int(round((temperature_c + KELVIN) / self.kelvin_per_count))
        self._hot = ((rows[0], rows[1], cols[0], cols[1]), counts)

    def clear_faults(self) -> None:
        self._stopped = False
        self._frozen = None
        self._freeze_next = False
        self._hot = None

    def grab(self, timeout_s: float) -> Frame:
        # frames are due at whole frame periods of lab time since the clock's start, so on a
        # sample period that is a multiple of the frame period a frame arrives at every deadline
        clock, period = self.clock, self.frame_period_s
        now = clock.now()
        if self._last_due is not None and now < self._last_due:
            self._last_due = None  # the lab clock was restarted (RigPlant.reset)
        slot = math.ceil(now / period - 1e-9)
        if self._last_due is not None:
            slot = max(slot, round(self._last_due / period) + 1)
        due = slot * period
        k = 1 if self._last_due is None else max(1, round((due - self._last_due) / period))
        give_up = now + timeout_s
        if self._stopped or due > give_up:
            clock.sleep_until(give_up, record=False)
            raise CameraTimeout(f"simulated camera: no frame within {timeout_s:g} s")
        clock.sleep_until(due, record=False)
        index = self._last_index + k
        with self._lock:
            if self._frozen is not None:
                counts = self._frozen.copy()
            else:
                counts = np.asarray(self.render(due), dtype=np.uint16).copy()
                if self._hot is not None:
                    (r0, r1, c0, c1), value = self._hot
                    counts[r0:r1, c0:c1] = value
                if self._freeze_next:
                    self._frozen = counts.copy()
            self._last_index = index
            self._last_due = due
        return Frame(counts, index, self.clock.now())

    def describe(self) -> dict[str, object]:
        return {"kind": "simulated", "frame_period_s": self.frame_period_s, "kelvin_per_count": self.kelvin_per_count}

    def close(self) -> None:
        pass
