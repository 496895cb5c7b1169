"""The virtual rig and the real one, opened from a rig configuration as a :class:`RigPlant`.

Virtual rig: the heater link's :class:`~thermorust.rig.virtual.VirtualHeaterDevice` on a pty,
the simulator as the physics behind it, and a :class:`~thermorust.rig.cameras.SimulatedCamera`
rendering the simulator's camera, all behind the real :class:`~thermorust.rig.plant.RigPlant`,
:class:`~thermorust.rig.link.HeaterLink` and frame checks, time-scaled (``virtual.time_scale``
lab seconds per wall second) on a :class:`~thermorust.rig.clock.VirtualLabClock`, whose lab time
runs fast only while the host sleeps on it, so the host's compute takes as little lab time as on
the real rig instead of ``time_scale`` times its wall time. The simulator integrates, between any
two events, with the power of the levels the device actually holds (nothing while it hangs, off
after its silence timeout or a watchdog reset), through the calibration table and the heater-to-channel wiring.

Time-scaled, the firmware's silence timeout would be a few wall milliseconds; the virtual rig
therefore configures the device's longest timeout (60 s device time) unless ``link.silence_timeout_ms``
is set, and sends keep-alives at most 10 s of device time apart.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from thermorust.config.plant import PlantConfig
from thermorust.plant.simulated import SimulatedPlant
from thermorust.rig import protocol as P
from thermorust.rig import roi
from thermorust.rig.calibration import PowerCalibration
from thermorust.rig.cameras import Camera, ReplayCamera, SimulatedCamera
from thermorust.rig.clock import LabClock, VirtualLabClock
from thermorust.rig.config import RigConfig, RigConfigError
from thermorust.rig.link import MEGA_2560_USB_IDS, HeaterLink, parse_vid_pid
from thermorust.rig.plant import RigPlant
from thermorust.rig.virtual import VirtualHeaterDevice


class VirtualWorld:
    """The simulator driven by what the virtual device's SSR outputs would do, on its own clock."""

    def __init__(
        self, sim: SimulatedPlant, clock: VirtualLabClock, calibration: PowerCalibration, channels: tuple[int, ...]
    ) -> None:
        self.sim = sim
        self.clock = clock
        self.calibration = calibration
        self.channels = channels
        self.device: WorldDevice | None = None
        self._lock = threading.RLock()
        self._e0 = clock.elapsed()
        self._t_sim0 = sim.time_s

    def now(self) -> float:
        return self.clock.elapsed() - self._e0

    def _outputs(self) -> list[int]:
        d = self.device
        if d is None or d._hang_until is not None:
            return [0] * P.N_HEATERS
        return list(d.levels)

    def sync(self) -> None:
        """Integrate up to now with the levels held since the last sync, then take the current ones."""
        with self._lock:
            dt = self.now() - (self.sim.time_s - self._t_sim0)
            if dt > 0:
                self.sim.advance(dt)
            levels = self._outputs()
            # heater h is wired to channel channels[h]
            watts = [self.calibration.watts_of(levels[ch], ch) for ch in self.channels]
            self.sim.apply(np.minimum(np.asarray(watts), self.sim.p_max_w))

    def render(self, _t: float) -> npt.NDArray[np.uint16]:
        d = self.device
        if d is not None:
            with d._lock:
                d._tick()
                self.sync()
                return self.sim.read_frame()
        with self._lock:
            self.sync()
            return self.sim.read_frame()


class WorldDevice(VirtualHeaterDevice):
    """The virtual heater device, telling the world before and after any change of its outputs."""

    def __init__(self, world: VirtualWorld, **kwargs: Any) -> None:
        self.world = world
        super().__init__(**kwargs)
        world.device = self

    def handle_chunk(self, chunk: bytes) -> bytes | None:
        self.world.sync()
        reply = super().handle_chunk(chunk)
        self.world.sync()
        return reply

    def _tick(self) -> None:
        if hasattr(self, "world"):
            self.world.sync()
        super()._tick()
        if hasattr(self, "world"):
            self.world.sync()

    def hang(self) -> None:
        self.world.sync()
        super().hang()


@dataclass
class VirtualRig:
    """Handles on the virtual rig's parts, for tests and demonstrations (fault injection)."""

    device: WorldDevice
    world: VirtualWorld
    camera: SimulatedCamera

    @property
    def sim(self) -> SimulatedPlant:
        return self.world.sim

    def device_levels(self) -> list[int]:
        """The levels the device's outputs follow now (after its own timeouts; zeros while hung)."""
        with self.device._lock:
            self.device._tick()
            return self.world._outputs()


def _regions(config: RigConfig, rows: int, cols: int, default_corners: list[list[float]] | None) -> tuple[Any, Any]:
    cam = config.camera
    shape = (cam.height_px, cam.width_px)
    corners = [list(c) for c in config.roi.corners_px] or default_corners
    if not corners:
        raise RigConfigError(
            "roi.corners_px is empty: calibrate the regions first (`thermorust rig roi RIG --corners ...`)"
        )
    try:
        zones = roi.regions(corners, rows, cols, config.roi.fraction_x, config.roi.fraction_y, shape)
        sheet = roi.sheet_region(corners, shape)
    except ValueError as err:
        raise RigConfigError(str(err)) from err
    return zones, sheet


def open_virtual_rig(config: RigConfig | None = None, *, plant_config: PlantConfig | None = None) -> RigPlant:
    """The virtual rig as an open :class:`RigPlant` (``plant.virtual`` holds its parts)."""
    cfg = config if config is not None else RigConfig.virtual_rig()
    if not cfg.is_virtual:
        raise RigConfigError(f"rig {cfg.name!r} is not virtual (set virtual = true or a [virtual] table)")
    pc = plant_config if plant_config is not None else cfg.virtual.plant_config()
    if pc.n_heaters != P.N_HEATERS:
        raise RigConfigError(f"virtual.plant has {pc.n_heaters} heaters; the firmware drives {P.N_HEATERS}")
    if (pc.camera.width_px, pc.camera.height_px) != (cfg.camera.width_px, cfg.camera.height_px):
        raise RigConfigError(
            f"camera.width_px/height_px = {cfg.camera.width_px}x{cfg.camera.height_px} differ from the virtual plant's "
            f"camera {pc.camera.width_px}x{pc.camera.height_px}"
        )
    scale = cfg.virtual.time_scale
    clock = VirtualLabClock(scale)
    sim = SimulatedPlant(pc, seed=cfg.virtual.seed)
    world = VirtualWorld(sim, clock, cfg.calibration, cfg.virtual.heater_wiring or cfg.link.heater_channels)
    device = WorldDevice(world, time_scale=scale, clock=clock.elapsed)
    device.start()
    silence = cfg.link.silence_timeout_ms if cfg.link.silence_timeout_ms != P.DEFAULT_SILENCE_MS else P.MAX_SILENCE_MS
    link = HeaterLink(
        device.port,
        # the lab clock runs at 1x while the host waits for a reply, so the rig's own reply timeout
        # is the same time in device time as on the real rig (a hang is seen as a watchdog reset)
        reply_timeout_s=cfg.link.reply_timeout_s,
        retries=cfg.link.retries,
        keepalive_s=max(10.0 / scale, 0.005),
        silence_timeout_ms=silence,
        calibration=cfg.calibration,
    )
    camera: Camera
    if cfg.camera.kind == "replay":
        camera = ReplayCamera(cfg.camera.replay_file, clock)
    else:
        camera = SimulatedCamera(world.render, clock, cfg.camera.frame_period_s, pc.camera.kelvin_per_count)
    try:
        link.open()
        camera.open()
        zones, sheet = _regions(cfg, pc.zones.rows, pc.zones.cols, roi.default_corners(pc))
    except BaseException:
        link.close()
        device.close()
        raise
    plant = RigPlant(
        link,
        camera,
        cfg,
        clock,
        zones=zones,
        sheet=sheet,
        seed=cfg.virtual.seed,
        extra_configuration={"virtual_plant": pc.to_dict()},
        on_close=device.close,
    )
    if isinstance(camera, SimulatedCamera):
        plant.virtual = VirtualRig(device, world, camera)
    return plant


def open_real_rig(config: RigConfig) -> RigPlant:
    """The lab rig: the Mega on its port (or found by USB id) and the camera through GenTL."""
    from thermorust.rig.genicam import GenTLCamera

    clock = LabClock(1.0)
    lk = config.link
    link = HeaterLink(
        lk.port or None,
        usb_ids=[parse_vid_pid(lk.vid_pid)] if lk.vid_pid else MEGA_2560_USB_IDS,
        reply_timeout_s=lk.reply_timeout_s,
        retries=lk.retries,
        keepalive_s=lk.keepalive_s,
        silence_timeout_ms=lk.silence_timeout_ms,
        calibration=config.calibration,
    )
    camera: Camera
    if config.camera.kind == "replay":
        camera = ReplayCamera(config.camera.replay_file, clock)
    else:
        camera = GenTLCamera(
            config.camera, clock, formats=("Mono8",) if config.camera.kind == "genicam" else ("Mono14", "Mono16")
        )
    zones, sheet = _regions(config, config.roi.rows, config.roi.cols, None)
    link.open()
    try:
        camera.open()
    except BaseException:
        link.close()
        raise
    return RigPlant(link, camera, config, clock, zones=zones, sheet=sheet)


def load_rig_config(rig: str) -> RigConfig:
    """``virtual`` (the virtual rig at 60x) or a rig configuration TOML file."""
    if rig == "virtual":
        return RigConfig.virtual_rig()
    if not Path(rig).is_file():
        raise RigConfigError("no such file (give a rig configuration TOML or 'virtual')")
    return RigConfig.from_toml(rig)


def open_rig(config: RigConfig) -> RigPlant:
    return open_virtual_rig(config) if config.is_virtual else open_real_rig(config)
