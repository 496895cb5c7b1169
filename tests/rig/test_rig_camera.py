"""Camera: A35 configuration logic on a hand-written node map, Mono14/Mono16 conversion, frame
validation, ROI polygons, and the harvesters plumbing on the genicam wheel's TLSimu producer."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from thermorust.config.plant import PlantConfig
from thermorust.plant.camera import zone_means, zone_rois
from thermorust.plant.simulated import SimulatedPlant
from thermorust.rig import roi
from thermorust.rig.cameras import Frame, FrameError, FrameValidator, to_counts
from thermorust.rig.clock import LabClock
from thermorust.rig.config import CameraSettings
from thermorust.rig.genicam import CameraConfigError, configure_a35


class HandNodeMap:
    """A35-like node map: enumerations with their entries, floats the camera rounds, read-only nodes."""

    def __init__(self, **overrides: Any) -> None:
        self.enums = {
            "PixelFormat": ["Mono8", "Mono14", "Mono16"],
            "CMOSBitDepth": ["bit8bit", "bit14bit"],
            "TemperatureLinearMode": ["Off", "On"],
            "TemperatureLinearResolution": ["Low", "High"],
            "SensorGainMode": ["HighGainMode", "LowGainMode"],
        }
        self.values: dict[str, Any] = {
            "PixelFormat": "Mono8",
            "CMOSBitDepth": "bit8bit",
            "TemperatureLinearMode": "Off",
            "TemperatureLinearResolution": "Low",
            "SensorGainMode": "LowGainMode",
            "ObjectEmissivity": 1.0,
            "ReflectedTemperature": 293.15,
        }
        self.read_only: set[str] = set()
        self.values.update(overrides)

    def has(self, name: str) -> bool:
        return name in self.values

    def get(self, name: str) -> Any:
        return self.values[name]

    def set(self, name: str, value: Any) -> None:
        if name in self.read_only:
            raise PermissionError(f"{name} is not writable")
        if name in self.enums and value not in self.enums[name]:
            raise ValueError(f"{value!r} is not an entry of {name}")
        self.values[name] = round(value, 2) if isinstance(value, float) else value  # the camera keeps 2 decimals


def test_a35_configuration_is_written_and_read_back() -> None:
    nm = HandNodeMap()
    back = configure_a35(nm, CameraSettings(emissivity=0.92, reflected_temperature_c=25.0, expected_max_c=120.0))
    assert back["PixelFormat"] == "Mono14" and back["CMOSBitDepth"] == "bit14bit"
    assert back["TemperatureLinearMode"] == "On" and back["TemperatureLinearResolution"] == "High"
    assert back["SensorGainMode"] == "HighGainMode"  # 120 C is inside HighGainMode's range
    assert back["ObjectEmissivity"] == 0.92 and back["ReflectedTemperature"] == pytest.approx(298.15)
    assert configure_a35(HandNodeMap(), CameraSettings(expected_max_c=300.0))["SensorGainMode"] == "LowGainMode"


def test_a35_configuration_refuses_what_the_camera_did_not_accept() -> None:
    nm = HandNodeMap()
    nm.read_only.add("TemperatureLinearMode")
    with pytest.raises(CameraConfigError, match="TemperatureLinearMode"):
        configure_a35(nm, CameraSettings())
    with pytest.raises(CameraConfigError, match="ObjectEmissivity: wrote 0.955"):  # rounded to 0.96 by the camera
        configure_a35(HandNodeMap(), CameraSettings(emissivity=0.955))
    nm = HandNodeMap()
    del nm.values["SensorGainMode"]
    with pytest.raises(CameraConfigError, match="SensorGainMode: no such node"):
        configure_a35(nm, CameraSettings())
    nm = HandNodeMap(TemperatureLinearMode=False)  # firmware exposing the mode as a boolean
    del nm.enums["TemperatureLinearMode"]
    assert configure_a35(nm, CameraSettings())["TemperatureLinearMode"] is True


def test_mono14_and_mono16_buffers_become_counts() -> None:
    rng = np.random.default_rng(0)
    counts = rng.integers(0, 0x4000, size=(256, 320), dtype=np.uint16)
    assert np.array_equal(to_counts(counts.ravel(), 320, 256, "Mono14"), counts)
    mono16 = counts | (rng.integers(0, 4, size=counts.shape, dtype=np.uint16) << 14)  # junk in the top 2 bits
    assert np.array_equal(to_counts(mono16.ravel(), 320, 256, "Mono16"), counts)
    with pytest.raises(FrameError, match="above 0x3FFF"):
        to_counts(mono16.ravel(), 320, 256, "Mono14")
    with pytest.raises(FrameError, match="size"):
        to_counts(counts.ravel()[:-1], 320, 256, "Mono14")
    with pytest.raises(FrameError, match="RGB8"):
        to_counts(counts.ravel(), 320, 256, "RGB8")


def test_frame_validation_rejects_frozen_late_malformed_and_implausible_frames() -> None:
    v = FrameValidator(320, 256, 0.04, max_age_s=0.5, plausible_c=(-30.0, 560.0))
    base = np.full((256, 320), 7400, dtype=np.uint16)  # 22.85 C
    v.check(Frame(base, 1, 10.0), 10.1)
    with pytest.raises(FrameError, match="did not advance") as e:
        v.check(Frame(base + 1, 1, 10.2), 10.2)
    assert e.value.reason == "frozen"
    with pytest.raises(FrameError, match="bit-identical"):
        v.check(Frame(base.copy(), 2, 10.2), 10.2)
    with pytest.raises(FrameError, match="old") as e:
        v.check(Frame(base + 2, 3, 10.0), 11.0)
    assert e.value.reason == "late"
    with pytest.raises(FrameError, match="expected uint16"):
        v.check(Frame(base[:, :300].copy(), 4, 10.3), 10.3)
    hot = base + 3
    hot[0, 0] = 0x3FFF  # 382 C is plausible; 1 count is not
    v.check(Frame(hot, 5, 10.4), 10.4)
    cold = base + 4
    cold[5, 5] = 1
    with pytest.raises(FrameError, match="plausible"):
        v.check(Frame(cold, 6, 10.5), 10.5)


def test_roi_polygons_of_the_simulated_camera_are_its_rectangles_and_perspective_maps_corners() -> None:
    cfg = PlantConfig.default()
    sim = SimulatedPlant(cfg, seed=1)
    sim.apply(np.linspace(0, 500, 15))
    sim.advance(300)
    frame = sim.read_frame()
    regions = roi.regions(roi.default_corners(cfg), 5, 3, 0.6, 0.6, (256, 320))
    assert np.array_equal(zone_means(frame, regions), zone_means(frame, zone_rois(cfg)))  # the same pixels, same sum
    corners = [[40.0, 30.0], [290.0, 20.0], [300.0, 240.0], [20.0, 230.0]]  # a camera looking at an angle
    h = roi.homography(roi.UNIT_SQUARE, corners)
    assert np.allclose(roi.apply_homography(h, roi.UNIT_SQUARE), corners)
    polys = roi.zone_polygons(corners, 5, 3, 1.0, 1.0)
    assert np.allclose(polys[0][0], corners[0]) and np.allclose(polys[14][2], corners[2])
    with pytest.raises(ValueError, match="convex"):
        roi.zone_polygons([corners[0], corners[2], corners[1], corners[3]], 5, 3)


def test_overlay_png(tmp_path: Path) -> None:
    cfg = PlantConfig.default()
    frame = SimulatedPlant(cfg).read_frame()
    polys = roi.zone_polygons(roi.default_corners(cfg), 5, 3)
    png = roi.draw_overlay(frame, polys, tmp_path / "roi.png", 0.04, roi.default_corners(cfg))
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# ---------------------------------------------------------------------------- TLSimu (genicam wheel)
def _tlsimu() -> str:
    genicam = pytest.importorskip("genicam", reason="the genicam wheel (test extra) ships TLSimu.cti")
    pytest.importorskip("harvesters")
    path = Path(genicam.__file__).parent / "TLSimu.cti"
    if not path.is_file():
        pytest.skip("this genicam wheel has no TLSimu.cti")
    return str(path)


def test_harvesters_plumbing_on_tlsimu(monkeypatch: pytest.MonkeyPatch) -> None:
    from thermorust.rig.cameras import CameraTimeout
    from thermorust.rig.genicam import GenTLCamera, NodeSetting

    cti = _tlsimu()
    monkeypatch.setenv("THERMORUST_GENTL_PRODUCER", cti)  # the producer from the environment
    settings = CameraSettings(kind="genicam", serial="SN_InterfaceB_0", width_px=512, height_px=512)
    cam = GenTLCamera(settings, LabClock(1.0), formats=("Mono8",), extra_nodes=[NodeSetting("TriggerMode", "Off")])
    cam.open()
    try:
        assert cam.device["serial_number"] == "SN_InterfaceB_0" and cam.device["producer"] == cti
        assert cam.readback == {"TriggerMode": "Off"}
        frames = [cam.grab(2.0) for _ in range(3)]
        assert all(f.counts.shape == (512, 512) and f.counts.dtype == np.uint16 for f in frames)
        assert frames[0].frame_id < frames[1].frame_id < frames[2].frame_id
        # the camera goes quiet: triggered acquisition with no trigger
        cam._ia.stop()
        cam._ia.remote_device.node_map.TriggerMode.value = "On"
        cam._ia.start()
        with pytest.raises(CameraTimeout):
            cam.grab(0.3)
    finally:
        cam.close()
    with pytest.raises(Exception, match="no camera with serial"):
        GenTLCamera(CameraSettings(kind="genicam", serial="nope", gentl_producer=cti), LabClock()).open()
    with pytest.raises(CameraConfigError, match="PixelFormat"):  # TLSimu cannot do the A35's Mono14
        GenTLCamera(CameraSettings(kind="flir-a35", gentl_producer=cti), LabClock()).open()
    assert os.environ["THERMORUST_GENTL_PRODUCER"] == cti
