"""The rig as a :class:`~thermorust.plant.protocol.Plant`: heater link + camera + lab clock + interlocks.

- ``apply``: validated watts -> the heater-to-channel map -> levels through the calibration ->
  SET_LEVELS (acknowledged).
- ``advance``: waits on the :class:`~thermorust.rig.clock.LabClock` to an absolute deadline
  (``time_s`` is the schedule: the sum of the advances since ``reset``), watching every camera
  frame and polling the firmware meanwhile; overruns are counted and logged, and one beyond the
  configured fraction of the period ends the run (status ``overrun``).
- ``read_frame`` / ``zone_temperatures``: a fresh validated frame, zones through the one
  ``zone_means`` path on the calibrated polygon regions.
- ``close``: STOP, link and camera closed, on every path (``with``).

Any interlock (:mod:`thermorust.rig.interlocks`) commands every heater off and raises
:class:`~thermorust.rig.interlocks.InterlockTripped`, whose status the runner records.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt

from thermorust.plant.camera import KELVIN, PolygonRegions, zone_means
from thermorust.plant.protocol import PlantBase
from thermorust.rig import interlocks as IL
from thermorust.rig import protocol as P
from thermorust.rig.cameras import Camera, CameraError, CameraTimeout, FrameError, FrameValidator
from thermorust.rig.clock import LabClock
from thermorust.rig.config import RigConfig
from thermorust.rig.link import HeaterLink, LinkError

log = logging.getLogger(__name__)


class RigPlant(PlantBase):
    """The heater bank behind ``link``, seen by ``camera``, on ``clock``.

    ``zones``: each zone's pixel region; ``sheet``: the sheet's region (the over-temperature
    interlock watches every pixel in it). ``seed``: the virtual rig's simulator seed (None on the
    real rig). ``on_close``: called after the heaters are off (the virtual rig stops its world).
    """

    def __init__(
        self,
        link: HeaterLink,
        camera: Camera,
        config: RigConfig,
        clock: LabClock,
        *,
        zones: PolygonRegions,
        sheet: PolygonRegions,
        seed: int | None = None,
        extra_configuration: dict[str, Any] | None = None,
        on_close: Callable[[], None] | None = None,
    ) -> None:
        self.link = link
        self.camera = camera
        self.config = config
        self.clock = clock
        self.zones = zones
        self.sheet = sheet
        self._seed = seed
        self._extra = extra_configuration or {}
        self._on_close = on_close
        cam = config.camera
        self._kpc = float(camera.kelvin_per_count)
        self.validator = FrameValidator(
            cam.width_px,
            cam.height_px,
            self._kpc,
            max_age_s=cam.max_frame_age_s,
            plausible_c=(cam.plausible_min_c, cam.plausible_max_c),
            formats=("Mono14", "Mono8") if cam.kind == "genicam" else ("Mono14",),
        )
        self.watch = IL.CameraWatch(config.interlocks.camera_silent_periods * cam.frame_period_s)
        self._limit_counts = int(np.floor((config.interlocks.max_pixel_c + KELVIN) / self._kpc))
        self._channels = np.asarray(config.link.heater_channels, dtype=np.intp)
        self._commanded = np.zeros(P.N_HEATERS)
        self._t = 0.0
        self._frame: npt.NDArray[np.uint16] | None = None
        self._frame_time = -np.inf
        self._next_link_check = 0.0
        self._trips0 = 0
        self._closed = False
        self.tripped: IL.InterlockTripped | None = None
        self.tripped_at_s = float("nan")  # lab time of the trip
        self._watch_mark = 0.0  # lab time up to which camera silence has been accounted
        self.frames_read = 0
        self.virtual: Any = None  # the virtual rig's parts (thermorust.rig.virtual_rig.VirtualRig), else None

    # ---- Plant interface --------------------------------------------------------------------------
    @property
    def n_heaters(self) -> int:
        return P.N_HEATERS

    @property
    def n_zones(self) -> int:
        return self.zones.n_zones

    @property
    def p_max_w(self) -> float:
        return float(self.config.p_max_w)

    @property
    def kelvin_per_count(self) -> float:
        return self._kpc

    @property
    def time_s(self) -> float:
        return self._t

    @property
    def seed(self) -> int | None:
        return self._seed

    def configuration(self) -> dict[str, Any]:
        version = self.link.version
        return {
            "rig": self.config.to_dict(),
            "camera": self.camera.describe(),
            "firmware": None if version is None else ".".join(map(str, version.firmware)),
            **self._extra,
        }

    def commanded_w(self) -> npt.NDArray[np.float64]:
        """The heater powers (W) last accepted by the firmware (zeros after a stop)."""
        return self._commanded.copy()

    def reset(self) -> None:
        """Heaters off, clock restarted at 0, frame checks restarted, one fresh frame read."""
        self._check_usable()
        self._stop_heaters()
        self.clock.start()
        self._t = 0.0
        self.validator.reset()
        self.watch.reset(self.clock.now())
        status = self._link(self.link.status)
        self._trips0 = status.watchdog_trips
        self._next_link_check = self.clock.now() + self.config.interlocks.link_check_s
        self._fresh_frame()

    def apply(self, powers_w: npt.ArrayLike) -> None:
        p = np.asarray(powers_w, dtype=np.float64)
        if p.ndim != 1 or p.shape[0] != self.n_heaters:
            raise ValueError(f"invalid powers_w: shape {p.shape}, expected ({self.n_heaters},)")
        if not np.all(np.isfinite(p)) or np.any(p < 0) or np.any(p > self.p_max_w):
            raise ValueError(f"invalid powers_w = {p.tolist()}: allowed finite values in [0, {self.p_max_w:g}] W")
        self._check_usable()
        watts = np.zeros(P.N_HEATERS)
        watts[self._channels] = p  # heater h is wired to firmware channel heater_channels[h]
        ack = self._link(lambda: self.link.set_watts(watts.tolist()))
        self._commanded = p.copy()
        if ack.off_reason != P.OffReason.NONE and np.any(p > 0):
            self._trip(
                IL.LINK_LOST, f"firmware did not take the levels (off reason {P.OffReason(ack.off_reason).name})"
            )

    def advance(self, seconds: float) -> None:
        s = float(seconds)
        if not (np.isfinite(s) and s >= 0):
            raise ValueError(f"invalid seconds = {seconds!r}: allowed a finite number >= 0")
        self._check_usable()
        deadline = self._t + s
        if s > 0:
            try:
                self.clock.check_start(deadline, s, self.config.interlocks.overrun_limit_fraction)
            except IL.PlantStopped:
                self._stop_heaters()
                raise
        self._watch_mark = self.clock.now()
        while self.clock.now() < deadline:
            now = self.clock.now()
            if now >= self._next_link_check:
                self._check_link()
            wait = min(deadline, self._next_link_check) - now
            if wait <= 0:
                continue
            self._watch_camera(wait)
        self.clock.sleep_until(deadline)
        self._t = deadline

    def read_frame(self) -> npt.NDArray[np.uint16]:
        """The latest valid frame (a new one if the last is older than a frame period)."""
        self._check_usable()
        if self._frame is None or self.clock.now() - self._frame_time > self.config.camera.frame_period_s:
            self._fresh_frame()
        assert self._frame is not None
        return self._frame.copy()

    def zone_temperatures(self) -> npt.NDArray[np.float64]:
        """Zone means of a valid frame taken at or after the current sample instant (``time_s``)."""
        self._check_usable()
        frame = self._frame
        if frame is None or self._frame_time < self._t:
            frame = self._fresh_frame()
        return zone_means(frame, self.zones, self._kpc)

    def close(self) -> None:
        """STOP, then the link, the camera and the virtual world closed. Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self._commanded = np.zeros(P.N_HEATERS)
            self.link.close()  # sends STOP; on a lost link the firmware's silence timeout turns them off
        finally:
            try:
                self.camera.close()
            finally:
                if self._on_close is not None:
                    self._on_close()

    # ---- internals ------------------------------------------------------------------------------
    def _check_usable(self) -> None:
        if self._closed:
            raise RuntimeError("RigPlant is closed (heaters off); open the rig again to continue")
        if self.tripped is not None:
            raise RuntimeError(f"RigPlant stopped by an interlock ({self.tripped}); open the rig again") from None

    def _link(self, call: Callable[[], Any]) -> Any:
        try:
            return call()
        except LinkError as err:
            self._trip(IL.LINK_LOST, str(err))

    def _stop_heaters(self) -> None:
        self._commanded = np.zeros(P.N_HEATERS)
        try:
            self.link.stop()
        except LinkError as err:
            log.error("STOP failed (%s): the firmware's silence timeout must turn the heaters off", err)

    def _trip(self, status: str, what: str) -> Any:
        self._stop_heaters()
        err = IL.InterlockTripped(status, what)
        self.tripped = err
        self.tripped_at_s = self.clock.now()
        log.error("interlock %s: %s (heaters commanded off)", status, what)
        raise err

    def _check_link(self) -> None:
        self._next_link_check = self.clock.now() + self.config.interlocks.link_check_s
        if self.link.keepalive_error is not None:
            self._trip(IL.LINK_LOST, f"keep-alive failed: {self.link.keepalive_error}")
        status = self._link(self.link.status)
        verdict = IL.link_verdict(status, self._trips0, bool(np.any(self._commanded > 0)))
        if verdict is not None:
            self._trip(*verdict)

    def _watch_camera(self, budget_s: float) -> None:
        """Grab and check frames for up to ``budget_s`` lab seconds (at least one attempt)."""
        try:
            frame = self.camera.grab(min(budget_s, self.watch.silent_limit_s))
            counts = self.validator.check(frame, self.clock.now())
        except (CameraTimeout, FrameError) as err:
            reason = err.reason if isinstance(err, FrameError) else "silent"
            now = self.clock.now()
            waited, self._watch_mark = now - self._watch_mark, now  # link polls included, pauses between watches not
            status = self.watch.bad(reason, waited)
            if status is not None:
                self._trip(status, f"no valid camera frame in {self.watch.waited_s:.2f} s of waiting ({err})")
            return
        except CameraError as err:
            self._trip(IL.CAMERA_SILENT, str(err))
        self._accept(counts)

    def _accept(self, counts: npt.NDArray[np.uint16]) -> None:
        self._watch_mark = self.clock.now()
        self.watch.good(self._watch_mark)
        self._frame = counts
        self._frame_time = self.clock.now()
        self.frames_read += 1
        hot = counts.ravel()[self.sheet.indices[0]]
        peak = int(hot.max())
        if peak > self._limit_counts:
            self._trip(
                IL.OVER_TEMPERATURE,
                f"sheet pixel at {peak * self._kpc - KELVIN:.1f} C above the limit "
                f"interlocks.max_pixel_c = {self.config.interlocks.max_pixel_c:g} C",
            )

    def _fresh_frame(self) -> npt.NDArray[np.uint16]:
        """The next valid frame; trips the camera interlock if none comes within the silence limit."""
        t_start = self._watch_mark = self.clock.now()
        n = self.frames_read
        while self.frames_read == n:
            self._watch_camera(max(self.watch.silent_limit_s - (self.clock.now() - t_start), 1e-3))
        assert self._frame is not None
        return self._frame
