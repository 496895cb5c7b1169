"""The rig configuration file (TOML): link, heater wiring, watts calibration, camera, ROI, interlocks.

One file describes one physical rig (``docs/rig.md`` shows a complete example)::

    schema_version = 1
    name = "lab-rig"
    [link]
    port = "/dev/ttyACM0"            # or vid_pid = "2341:0042"; neither: the one Mega found by USB id
    heater_channels = [0, 1, ..., 14]  # heater h (plant index, zone h lies under it) -> firmware channel
    [calibration]
    levels = [0, 255]
    watts = [0, 500]                 # P = u/255 * 500 W unless measured otherwise
    [camera]
    serial = ""                      # "" = the first camera found
    gentl_producer = ""              # .cti path; "" = $THERMORUST_GENTL_PRODUCER, then $GENICAM_GENTL64_PATH
    emissivity = 0.95
    reflected_temperature_c = 21.0
    [roi]
    corners_px = [[x, y], [x, y], [x, y], [x, y]]   # sheet corners: (x=0,y=0), (Lx,0), (Lx,Ly), (0,Ly)
    [interlocks]
    max_pixel_c = 180.0
    [power]                          # heaters sharing an AC supply circuit (0-based plant indices)
    circuits = [[0, 1, 2, 3, 4, 5, 6, 7], [8, 9, 10, 11, 12, 13, 14]]
    circuit_limits_w = [4000.0, 3500.0]   # the controller keeps each circuit's sum below its limit

``RigConfig.virtual()`` is the virtual rig's configuration (``--rig virtual``): a pty device,
the simulator and a simulated camera, time-scaled. Every error names the key, the value and what
is allowed.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from thermorust.config.plant import PlantConfig
from thermorust.rig import protocol as P
from thermorust.rig.calibration import PowerCalibration

SCHEMA_VERSION = 1
GAIN_MODES = ("auto", "HighGainMode", "LowGainMode")
RESOLUTIONS = {"High": 0.04, "Low": 0.4}  # TemperatureLinearResolution -> K per count
HIGH_GAIN_MAX_C = 135.0  # A35 HighGainMode covers -25..135 C; LowGainMode up to 550 C
LOW_GAIN_MAX_C = 550.0
PRODUCER_ENV = ("THERMORUST_GENTL_PRODUCER", "GENICAM_GENTL64_PATH")
KELVIN_OFFSET = 273.15


class RigConfigError(ValueError):
    """A rig configuration value that cannot be used; the message names key, value and allowed."""


def _bad(key: str, value: Any, allowed: str) -> RigConfigError:
    return RigConfigError(f"invalid {key} = {value!r}: allowed {allowed}")


def _number(key: str, value: Any, lo: float = -math.inf, hi: float = math.inf, open_lo: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise _bad(key, value, "a finite number")
    ok = (value > lo if open_lo else value >= lo) and value <= hi
    if not ok:
        raise _bad(key, value, f"a number in {'(' if open_lo else '['}{lo:g}, {hi:g}]")
    return float(value)


@dataclass(frozen=True)
class LinkSettings:
    port: str = ""  # "" : discover by vid_pid (or the Mega's USB ids)
    vid_pid: str = ""  # "2341:0042"
    heater_channels: tuple[int, ...] = tuple(range(P.N_HEATERS))
    reply_timeout_s: float = 0.1
    retries: int = 3
    keepalive_s: float = 1.0
    silence_timeout_ms: int = P.DEFAULT_SILENCE_MS

    def __post_init__(self) -> None:
        ch = tuple(self.heater_channels)
        if sorted(ch) != sorted(set(ch)) or any(
            isinstance(c, bool) or not isinstance(c, int) or not 0 <= c < P.N_HEATERS for c in ch
        ):
            raise _bad("link.heater_channels", list(ch), f"distinct integers in 0..{P.N_HEATERS - 1}")
        object.__setattr__(self, "heater_channels", ch)
        if self.vid_pid:
            v, _, p = self.vid_pid.partition(":")
            try:
                int(v, 16), int(p, 16)
            except ValueError:
                raise _bad("link.vid_pid", self.vid_pid, 'hexadecimal "VID:PID", e.g. "2341:0042"') from None
        _number("link.reply_timeout_s", self.reply_timeout_s, 0, 10, open_lo=True)
        _number("link.keepalive_s", self.keepalive_s, 0, 30, open_lo=True)
        ms = self.silence_timeout_ms
        if isinstance(ms, bool) or not isinstance(ms, int) or not P.MIN_SILENCE_MS <= ms <= P.MAX_SILENCE_MS:
            raise _bad("link.silence_timeout_ms", ms, f"an integer in {P.MIN_SILENCE_MS}..{P.MAX_SILENCE_MS}")


@dataclass(frozen=True)
class CameraSettings:
    kind: str = "flir-a35"  # flir-a35 | genicam (any GenTL camera, e.g. TLSimu) | simulated | replay
    serial: str = ""
    gentl_producer: str = ""
    replay_file: str = ""  # kind = replay: an .npz of frames (see thermorust.rig.cameras.ReplayCamera)
    width_px: int = 320
    height_px: int = 256
    resolution: str = "High"
    gain_mode: str = "auto"  # auto: HighGainMode if the expected maximum is <= 135 C, else LowGainMode
    expected_max_c: float = 135.0
    emissivity: float = 0.95
    reflected_temperature_c: float = 21.0
    frame_period_s: float = 1.0 / 30.0  # the acquisition frame period the driver sets and checks
    max_frame_age_s: float = 0.5
    plausible_min_c: float = -30.0
    plausible_max_c: float = 560.0
    fetch_timeout_s: float = 1.0

    def __post_init__(self) -> None:
        kinds = ("flir-a35", "genicam", "simulated", "replay")
        if self.kind not in kinds:
            raise _bad("camera.kind", self.kind, " | ".join(kinds))
        if self.resolution not in RESOLUTIONS:
            raise _bad("camera.resolution", self.resolution, " | ".join(RESOLUTIONS))
        if self.gain_mode not in GAIN_MODES:
            raise _bad("camera.gain_mode", self.gain_mode, " | ".join(GAIN_MODES))
        for name in ("width_px", "height_px"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise _bad(f"camera.{name}", v, "an integer >= 1")
        _number("camera.emissivity", self.emissivity, 0.01, 1.0)
        _number("camera.reflected_temperature_c", self.reflected_temperature_c, -50, 500)
        _number("camera.frame_period_s", self.frame_period_s, 0, 60, open_lo=True)
        _number("camera.max_frame_age_s", self.max_frame_age_s, 0, 600, open_lo=True)
        _number("camera.fetch_timeout_s", self.fetch_timeout_s, 0, 600, open_lo=True)
        lo = _number("camera.plausible_min_c", self.plausible_min_c, -273.15, 2000)
        _number("camera.plausible_max_c", self.plausible_max_c, lo, 2000, open_lo=True)
        mx = LOW_GAIN_MAX_C if self.gain_mode != "HighGainMode" else HIGH_GAIN_MAX_C
        _number("camera.expected_max_c", self.expected_max_c, -25, mx)

    @property
    def kelvin_per_count(self) -> float:
        return RESOLUTIONS[self.resolution]

    @property
    def effective_gain_mode(self) -> str:
        if self.gain_mode != "auto":
            return self.gain_mode
        return "HighGainMode" if self.expected_max_c <= HIGH_GAIN_MAX_C else "LowGainMode"

    @property
    def range_max_c(self) -> float:
        """Top of the measurement range of the chosen gain mode."""
        return HIGH_GAIN_MAX_C if self.effective_gain_mode == "HighGainMode" else LOW_GAIN_MAX_C

    def producer_path(self) -> str:
        """The GenTL producer (.cti): the setting, else the environment; error naming both if neither."""
        if self.gentl_producer:
            return self.gentl_producer
        for var in PRODUCER_ENV:
            for part in os.environ.get(var, "").split(os.pathsep):
                if part.endswith(".cti") and Path(part).is_file():
                    return part
                if part and Path(part).is_dir():
                    found = sorted(Path(part).glob("*.cti"))
                    if found:
                        return str(found[0])
        raise RigConfigError(
            f"no GenTL producer: set camera.gentl_producer to a .cti file or one of ${' / $'.join(PRODUCER_ENV)}"
        )


@dataclass(frozen=True)
class RoiSettings:
    """Sheet corners in pixels (x right, y down) in the order sheet (0,0), (Lx,0), (Lx,Ly), (0,Ly);
    empty: the sheet rectangle of the plant configuration's camera. ``zones``: the zone polygons
    computed by ``thermorust rig roi`` (kept for the record; recomputed from the corners)."""

    corners_px: tuple[tuple[float, float], ...] = ()
    rows: int = 5
    cols: int = 3
    fraction_x: float = 0.6
    fraction_y: float = 0.6
    zones: tuple[tuple[tuple[float, float], ...], ...] = ()

    def __post_init__(self) -> None:
        c = tuple(tuple(float(v) for v in p) for p in self.corners_px)
        if c and (len(c) != 4 or any(len(p) != 2 or not all(math.isfinite(v) for v in p) for p in c)):
            raise _bad("roi.corners_px", self.corners_px, "four [x, y] pixel pairs")
        object.__setattr__(self, "corners_px", c)
        object.__setattr__(self, "zones", tuple(tuple(tuple(float(v) for v in p) for p in z) for z in self.zones))
        for name in ("rows", "cols"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise _bad(f"roi.{name}", v, "an integer >= 1")
        _number("roi.fraction_x", self.fraction_x, 0, 1, open_lo=True)
        _number("roi.fraction_y", self.fraction_y, 0, 1, open_lo=True)


@dataclass(frozen=True)
class InterlockSettings:
    max_pixel_c: float = 180.0  # any sheet pixel above: heaters off, run ends "interlock_over_temperature"
    camera_silent_periods: float = 2.0  # no valid new frame for this many camera frame periods
    link_check_s: float = 1.0  # firmware status poll while waiting (feeds the silence timer too)
    overrun_limit_fraction: float | None = 0.5  # stop when a sample starts later than this x Ts; false/None: never
    derate_margin_c: float = 15.0  # identification: powers scale down within this of the limit

    def __post_init__(self) -> None:
        _number("interlocks.max_pixel_c", self.max_pixel_c, 0, 2000, open_lo=True)
        _number("interlocks.camera_silent_periods", self.camera_silent_periods, 1, 1000)
        _number("interlocks.link_check_s", self.link_check_s, 0, 60, open_lo=True)
        if self.overrun_limit_fraction is False:  # TOML has no null: false switches the limit off
            object.__setattr__(self, "overrun_limit_fraction", None)
        if self.overrun_limit_fraction is not None:
            _number("interlocks.overrun_limit_fraction", self.overrun_limit_fraction, 0, 1e6, open_lo=True)
        _number("interlocks.derate_margin_c", self.derate_margin_c, 0, 500, open_lo=True)


@dataclass(frozen=True)
class PowerSettings:
    """Supply circuits: the heaters on each AC circuit and the circuit's power limit (W). The
    NARX-MPC keeps the sum of each circuit's commands within its limit (a constraint of its QP)."""

    circuits: tuple[tuple[int, ...], ...] = ()
    circuit_limits_w: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        circ = tuple(tuple(c) for c in self.circuits)
        if len(circ) != len(self.circuit_limits_w):
            raise _bad("power.circuit_limits_w", list(self.circuit_limits_w), f"one limit per circuit ({len(circ)})")
        for i, c in enumerate(circ):
            if (
                not c
                or len(set(c)) != len(c)
                or any(isinstance(h, bool) or not isinstance(h, int) or not 0 <= h < P.N_HEATERS for h in c)
            ):
                raise _bad(f"power.circuits[{i}]", list(c), f"distinct heater indices in 0..{P.N_HEATERS - 1}")
        for i, w in enumerate(self.circuit_limits_w):
            _number(f"power.circuit_limits_w[{i}]", w, 0, 1e6, open_lo=True)
        object.__setattr__(self, "circuits", circ)

    def controller_circuits(self) -> list[dict[str, Any]]:
        """The circuits as the controller setting ``circuits`` takes them."""
        return [
            {"heaters": list(c), "limit_w": float(w)} for c, w in zip(self.circuits, self.circuit_limits_w, strict=True)
        ]


@dataclass(frozen=True)
class VirtualSettings:
    """Only for the virtual rig: the simulated plant behind the pty device, and the time scale."""

    time_scale: float = 60.0
    seed: int = 0
    plant: Mapping[str, Any] = field(default_factory=dict)  # PlantConfig overrides (sections)
    #: how the virtual rig's heaters are really wired (heater h on channel heater_wiring[h]);
    #: empty: as link.heater_channels says. Differing from it is a wiring mistake `rig check` finds.
    heater_wiring: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        _number("virtual.time_scale", self.time_scale, 0, 10_000, open_lo=True)
        w = tuple(self.heater_wiring)
        if w and (
            sorted(w) != list(range(P.N_HEATERS)) or any(isinstance(c, bool) or not isinstance(c, int) for c in w)
        ):
            raise _bad("virtual.heater_wiring", list(w), f"empty, or each channel 0..{P.N_HEATERS - 1} once")
        object.__setattr__(self, "heater_wiring", w)
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise _bad("virtual.seed", self.seed, "an integer >= 0")

    def plant_config(self) -> PlantConfig:
        try:
            return PlantConfig.from_dict(dict(self.plant))
        except ValueError as err:
            raise RigConfigError(f"virtual.plant: {err}") from err


_SECTIONS: dict[str, type] = {
    "link": LinkSettings,
    "camera": CameraSettings,
    "roi": RoiSettings,
    "interlocks": InterlockSettings,
    "power": PowerSettings,
    "virtual": VirtualSettings,
}


@dataclass(frozen=True)
class RigConfig:
    schema_version: int = SCHEMA_VERSION
    name: str = "rig"
    is_virtual: bool = False
    link: LinkSettings = field(default_factory=LinkSettings)
    calibration: PowerCalibration = field(default_factory=PowerCalibration)
    camera: CameraSettings = field(default_factory=CameraSettings)
    roi: RoiSettings = field(default_factory=RoiSettings)
    interlocks: InterlockSettings = field(default_factory=InterlockSettings)
    power: PowerSettings = field(default_factory=PowerSettings)
    virtual: VirtualSettings = field(default_factory=VirtualSettings)

    @classmethod
    def virtual_rig(cls, time_scale: float = 60.0, **sections: Mapping[str, Any]) -> RigConfig:
        """The virtual rig: pty device + simulator + simulated camera, time-scaled."""
        d: dict[str, Any] = {"name": "virtual", "virtual": True, **{k: dict(v) for k, v in sections.items()}}
        d.setdefault("virtual_settings", {})
        vs = dict(d.pop("virtual_settings"))
        vs.setdefault("time_scale", time_scale)
        d["virtual_settings"] = vs
        return cls.from_dict(d)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> RigConfig:
        if not isinstance(d, Mapping):
            raise RigConfigError(f"invalid rig configuration: expected a table, got {type(d).__name__}")
        d = dict(d)
        virtual_table = d.pop("virtual_settings", None)
        is_virtual = d.pop("virtual", False)
        if isinstance(is_virtual, Mapping):  # TOML: [virtual] table marks a virtual rig
            virtual_table, is_virtual = is_virtual, True
        if not isinstance(is_virtual, bool):
            raise _bad("virtual", is_virtual, "true/false or a [virtual] table")
        allowed = {"schema_version", "name", "calibration", *_SECTIONS}
        unknown = sorted(set(d) - allowed)
        if unknown:
            raise RigConfigError(f"unknown rig configuration keys {unknown}: allowed {sorted(allowed)}")
        version = d.get("schema_version", SCHEMA_VERSION)
        if version != SCHEMA_VERSION:
            raise _bad("schema_version", version, str(SCHEMA_VERSION))
        kwargs: dict[str, Any] = {
            "name": str(d.get("name", "virtual" if is_virtual else "rig")),
            "is_virtual": is_virtual,
        }
        tables = {k: d.get(k, {}) for k in _SECTIONS if k != "virtual"}
        tables["virtual"] = virtual_table or {}
        if is_virtual:
            cam = dict(tables["camera"])
            cam.setdefault("kind", "simulated")
            cam.setdefault("frame_period_s", 1.0)  # lab seconds; the time scale divides it on the wall clock
            cam.setdefault("max_frame_age_s", 3.0)
            tables["camera"] = cam
        for section, sub_cls in _SECTIONS.items():
            sub = tables[section]
            if not isinstance(sub, Mapping):
                raise _bad(section, sub, "a table of keys")
            names = {f.name for f in fields(sub_cls)}
            bad = sorted(set(sub) - names)
            if bad:
                raise RigConfigError(
                    f"unknown rig configuration keys {[f'{section}.{k}' for k in bad]}: allowed {sorted(names)}"
                )
            try:
                kwargs[section] = sub_cls(**_tuples(dict(sub)))
            except TypeError as err:
                raise RigConfigError(f"[{section}]: {err}") from err
        cal = d.get("calibration", {})
        if not isinstance(cal, Mapping) or set(cal) - {"levels", "watts", "per_heater"}:
            raise _bad("calibration", cal, "a table with levels = [...] and watts = [...] (and per_heater)")
        try:
            per = cal.get("per_heater")
            kwargs["calibration"] = PowerCalibration(
                tuple(cal.get("levels", (0.0, 255.0))),
                tuple(cal.get("watts", (0.0, 500.0))),
                None if per is None else tuple(PowerCalibration(tuple(t["levels"]), tuple(t["watts"])) for t in per),
            )
        except (ValueError, KeyError, TypeError) as err:
            raise RigConfigError(f"invalid calibration: {err}") from err
        if kwargs["camera"].kind in ("flir-a35", "genicam") and is_virtual:
            raise _bad("camera.kind", kwargs["camera"].kind, "simulated or replay on a virtual rig")
        return cls(**kwargs)

    @classmethod
    def from_toml(cls, path: str | Path) -> RigConfig:
        try:
            with open(path, "rb") as f:
                data = tomllib.load(f)
        except tomllib.TOMLDecodeError as err:
            raise RigConfigError(f"{path}: not valid TOML ({err})") from err
        return cls.from_dict(data)

    @property
    def p_max_w(self) -> float:
        return self.calibration.max_watts

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["calibration"] = {"levels": list(self.calibration.levels), "watts": list(self.calibration.watts)}
        d["virtual_settings"] = d.pop("virtual")
        d["virtual"] = d.pop("is_virtual")
        d["virtual_settings"]["plant"] = dict(self.virtual.plant)
        return _lists(d)

    def to_toml(self) -> str:
        """The configuration as TOML (what ``thermorust rig roi`` writes back)."""
        return _toml(self.to_dict())


def _tuples(d: dict[str, Any]) -> dict[str, Any]:
    return {k: (tuple(_tuples_v(x) for x in v) if isinstance(v, list) else v) for k, v in d.items()}


def _tuples_v(v: Any) -> Any:
    return tuple(_tuples_v(x) for x in v) if isinstance(v, list) else v


def _lists(v: Any) -> Any:
    if isinstance(v, Mapping):
        return {k: _lists(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_lists(x) for x in v]
    return v


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _toml(d: Mapping[str, Any], prefix: str = "") -> str:
    lines = [f"{k} = {_toml_value(v)}" for k, v in d.items() if not isinstance(v, Mapping) and v is not None]
    out = "\n".join(lines) + ("\n" if lines else "")
    for k, v in d.items():
        if isinstance(v, Mapping):
            name = f"{prefix}{k}"
            out += f"\n[{name}]\n" + _toml(v, name + ".")
    return out
