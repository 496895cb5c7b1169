"""The GenICam camera driver (``harvesters``, a GenTL producer): the FLIR A35, or any GenTL camera.

:func:`configure_a35` writes the A35's radiometric settings to a node map and reads back what
the camera accepted, refusing to run on any difference. It works on the small :class:`NodeMap`
interface, so the logic is tested on a hand-written node map (``tests/rig``); the FLIR node map
itself (its node names and enumeration entries, checked against FLIR's Ax5 GenICam documentation)
can only be checked on the camera: ``thermorust rig check`` prints the read-back.

:class:`GenTLCamera` opens a camera by serial number (or the first one found) through a producer
(``.cti``) given by path or environment variable, configures it, and delivers frames on the
:class:`~thermorust.rig.cameras.Camera` interface; the plumbing (discovery, configuration,
acquisition, fetch timeout) is tested on the ``TLSimu.cti`` producer of the ``genicam`` wheel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from thermorust.rig.cameras import CameraError, CameraTimeout, Frame, to_counts
from thermorust.rig.clock import LabClock
from thermorust.rig.config import KELVIN_OFFSET, CameraSettings


class CameraConfigError(CameraError):
    """The camera did not accept a setting (or has no such node)."""


class NodeMap(Protocol):
    def has(self, name: str) -> bool: ...

    def get(self, name: str) -> Any: ...

    def set(self, name: str, value: Any) -> None: ...


class HarvestersNodeMap:
    """:class:`NodeMap` over a harvesters / genicam node map."""

    def __init__(self, node_map: Any) -> None:
        self._nm = node_map

    def has(self, name: str) -> bool:
        try:
            getattr(self._nm, name)
        except Exception:  # genicam raises its own LogicalErrorException for unknown nodes
            return False
        return True

    def get(self, name: str) -> Any:
        return getattr(self._nm, name).value

    def set(self, name: str, value: Any) -> None:
        getattr(self._nm, name).value = value


@dataclass(frozen=True)
class NodeSetting:
    node: str
    value: Any
    tolerance: float = 0.0  # floats: accepted read-back difference


def a35_settings(s: CameraSettings) -> list[NodeSetting]:
    """The A35 node settings of a camera configuration, in the order they are written (the
    format first: the camera rejects temperature-linear output in a non-14-bit format)."""
    return [
        NodeSetting("PixelFormat", "Mono14"),
        NodeSetting("CMOSBitDepth", "bit14bit"),
        NodeSetting("TemperatureLinearMode", "On"),
        NodeSetting("TemperatureLinearResolution", s.resolution),
        NodeSetting("SensorGainMode", s.effective_gain_mode),
        NodeSetting("ObjectEmissivity", float(s.emissivity), 1e-3),
        NodeSetting("ReflectedTemperature", float(s.reflected_temperature_c) + KELVIN_OFFSET, 0.05),  # kelvin
    ]


def _same(want: Any, got: Any, tol: float) -> bool:
    if isinstance(want, float):
        return isinstance(got, (int, float)) and math.isfinite(got) and abs(float(got) - want) <= tol
    if isinstance(want, str) and isinstance(got, bool):  # some firmware exposes On/Off as a boolean
        return got is (want == "On")
    return bool(got == want)


def configure(nodes: NodeMap, settings: list[NodeSetting]) -> dict[str, Any]:
    """Write each setting, read all back; CameraConfigError listing every node the camera did not
    take (missing, refused, or read back differently). Returns the read-back."""
    problems: list[str] = []
    for s in settings:
        if not nodes.has(s.node):
            problems.append(f"{s.node}: no such node")
            continue
        value = s.value
        if isinstance(value, str) and value in ("On", "Off") and isinstance(nodes.get(s.node), bool):
            value = value == "On"
        try:
            nodes.set(s.node, value)
        except Exception as err:  # the producer's own exception types
            problems.append(f"{s.node} = {s.value!r} refused: {err}")
    readback: dict[str, Any] = {}
    for s in settings:
        if not nodes.has(s.node):
            continue
        got = nodes.get(s.node)
        readback[s.node] = got
        if not _same(s.value, got, s.tolerance) and not any(p.startswith(s.node) for p in problems):
            problems.append(f"{s.node}: wrote {s.value!r}, camera reports {got!r}")
    if problems:
        raise CameraConfigError("camera refused its configuration: " + "; ".join(problems))
    return readback


def configure_a35(nodes: NodeMap, s: CameraSettings) -> dict[str, Any]:
    return configure(nodes, a35_settings(s))


class GenTLCamera:
    """A camera through harvesters. ``kind`` flir-a35 configures and checks the A35 settings and
    accepts Mono14 (or Mono16, masked); ``genicam`` leaves the camera as it is and accepts the
    formats given (TLSimu delivers Mono8)."""

    def __init__(
        self,
        settings: CameraSettings,
        clock: LabClock,
        *,
        formats: tuple[str, ...] = ("Mono14", "Mono16"),
        extra_nodes: list[NodeSetting] | None = None,
    ) -> None:
        self.settings = settings
        self.clock = clock
        self.formats = formats
        self.extra_nodes = extra_nodes or []
        self.kelvin_per_count = settings.kelvin_per_count
        self.readback: dict[str, Any] = {}
        self.device: dict[str, Any] = {}
        self._h: Any = None
        self._ia: Any = None

    def open(self) -> None:
        try:
            from harvesters.core import Harvester
        except ImportError as err:  # pragma: no cover - only without the rig extra
            raise CameraError("the camera needs harvesters: pip install 'thermorust[rig]'") from err
        producer = self.settings.producer_path()
        h = Harvester()
        try:
            h.add_file(producer, check_existence=True)
            h.update()
            infos = list(h.device_info_list)
            if not infos:
                raise CameraError(f"no camera found through the GenTL producer {producer}")
            serial = self.settings.serial
            index = 0
            if serial:
                serials = [getattr(d, "serial_number", "") for d in infos]
                if serial not in serials:
                    raise CameraError(f"no camera with serial {serial!r} (found {serials}) through {producer}")
                index = serials.index(serial)
            d = infos[index]
            self.device = {
                k: str(getattr(d, k, "")) for k in ("vendor", "model", "serial_number", "version", "display_name")
            }
            self.device["producer"] = producer
            ia = h.create(index)
            self._h, self._ia = h, ia
            nodes = HarvestersNodeMap(ia.remote_device.node_map)
            wanted = (a35_settings(self.settings) if self.settings.kind == "flir-a35" else []) + self.extra_nodes
            self.readback = configure(nodes, wanted)
            ia.start()
        except BaseException:
            self.close()
            h.reset()
            raise

    def grab(self, timeout_s: float) -> Frame:
        if self._ia is None:
            raise CameraError("camera not open")
        from genicam.gentl import TimeoutException

        try:
            with self._ia.fetch(timeout=timeout_s / self.clock.time_scale) as buf:
                c = buf.payload.components[0]
                fmt = str(c.data_format)
                if fmt not in self.formats:
                    raise CameraError(f"camera delivers {fmt}; allowed {list(self.formats)}")
                counts = to_counts(np.asarray(c.data), int(c.width), int(c.height), fmt)
                frame_id = int(buf.frame_id)
        except TimeoutException as err:
            raise CameraTimeout(
                f"camera {self.device.get('serial_number', '')}: no frame within {timeout_s:g} s"
            ) from err
        return Frame(counts, frame_id, self.clock.now(), "Mono14" if fmt in ("Mono14", "Mono16") else fmt)

    def describe(self) -> dict[str, object]:
        return {"kind": self.settings.kind, **self.device, "readback": {k: str(v) for k, v in self.readback.items()}}

    def close(self) -> None:
        ia, h = self._ia, self._h
        self._ia = self._h = None
        if ia is not None:
            try:
                ia.stop()
            finally:
                ia.destroy()
        if h is not None:
            h.reset()
