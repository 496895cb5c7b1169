"""The timeline of a scenario (schema version 2): events at given times.

Each ``[[events]]`` table of a scenario file has a time ``t_s`` (s from the start of the run) and
a ``kind``; zones and heaters are numbered from 1 as in the reports (zone = 3*row + col + 1)::

    [[events]]                   # reference change: a step, or a ramp at ramp_c_per_s
    t_s = 900.0
    kind = "reference"
    reference_c = 160.0          # one value for the listed zones, or one per listed zone
    zones = [1, 2, 3]            # optional; default every zone
    ramp_c_per_s = 0.5           # optional; default a step

    [[events]]                   # the shop's air: a linear change over over_s (0: a step)
    t_s = 1000.0
    kind = "ambient"
    ambient_c = 14.0
    over_s = 600.0

    [[events]]                   # a heater that does not act as commanded (not told to the controller)
    t_s = 0.0
    kind = "heater"
    heater = 8
    mode = "dead"                # "dead" | "degraded" (fraction = 0.85) | "stuck" (level_w = 250.0)
    until_s = 1200.0             # optional; default to the end of the run

    [[events]]                   # camera faults
    t_s = 0.0
    kind = "camera"
    mode = "drop"                # "drop" (probability per frame, until_s) | "freeze" (frames: how many
                                 # periods the last frame repeats) | "occlude" (zones read level_c,
                                 # default the ambient) | "hot" (zones read offset_c hotter)
    probability = 0.1

Validation is strict: an unknown key, kind or mode, a zone or heater out of range, a time outside
the run or a bad value raises ``ValueError`` naming the event, the key, the value and what is
allowed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

EVENT_KINDS = ("reference", "ambient", "heater", "camera")
HEATER_MODES = ("dead", "degraded", "stuck")
CAMERA_MODES = ("drop", "freeze", "occlude", "hot")
_KEYS = {
    "reference": ({"t_s", "kind", "reference_c"}, {"zones", "ramp_c_per_s"}),
    "ambient": ({"t_s", "kind", "ambient_c"}, {"over_s"}),
    "heater": ({"t_s", "kind", "heater", "mode"}, {"fraction", "level_w", "until_s"}),
    "camera": ({"t_s", "kind", "mode"}, {"probability", "frames", "zones", "level_c", "offset_c", "until_s"}),
}


@dataclass(frozen=True)
class ReferenceChange:
    t_s: float
    zones: tuple[int, ...]  # 0-based
    to_c: tuple[float, ...]  # one per zone of ``zones``
    ramp_c_per_s: float | None = None  # None: a step


@dataclass(frozen=True)
class AmbientChange:
    t_s: float
    to_c: float
    over_s: float = 0.0


@dataclass(frozen=True)
class HeaterFault:
    t_s: float
    heater: int  # 0-based
    mode: str
    fraction: float = 0.0  # delivered fraction of the command ("dead": 0, "degraded": given)
    level_w: float = 0.0  # "stuck": the power it delivers whatever the command
    until_s: float = math.inf

    def active(self, t: float) -> bool:
        return self.t_s - 1e-9 <= t < self.until_s - 1e-9

    def delivered(self, commanded_w: float) -> float:
        return self.level_w if self.mode == "stuck" else self.fraction * commanded_w


@dataclass(frozen=True)
class CameraFault:
    t_s: float
    mode: str
    probability: float = 0.0  # "drop"
    frames: int = 1  # "freeze"
    zones: tuple[int, ...] = ()  # "occlude", "hot" (0-based)
    level_c: float | None = None  # "occlude": None = the ambient
    offset_c: float = 0.0  # "hot"
    until_s: float = math.inf

    def active(self, t: float) -> bool:
        return self.t_s - 1e-9 <= t < self.until_s - 1e-9


Event = ReferenceChange | AmbientChange | HeaterFault | CameraFault


def _num(where: str, key: str, value: Any, lo: float = -math.inf, hi: float = math.inf, lo_open: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(float(value)):
        raise ValueError(f"{where}: {key} = {value!r} must be a finite number")
    v = float(value)
    if v < lo or v > hi or (lo_open and v == lo):
        low = f"({lo:g}" if lo_open else f"[{lo:g}"
        raise ValueError(f"{where}: {key} = {v:g} is outside the allowed range {low}, {hi:g}]")
    return v


def _index(where: str, key: str, value: Any, n: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= n:
        raise ValueError(f"{where}: {key} = {value!r} must be an integer in 1..{n}")
    return value - 1


def _indices(where: str, key: str, value: Any, n: int) -> tuple[int, ...]:
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence) or len(value) == 0:
        raise ValueError(f"{where}: {key} = {value!r} must be a non-empty list of numbers in 1..{n}")
    out = tuple(_index(where, f"{key}[{i}]", v, n) for i, v in enumerate(value))
    if len(set(out)) != len(out):
        raise ValueError(f"{where}: {key} = {list(value)} lists a number twice")
    return out


def parse_event(
    data: Any, i: int, *, n_zones: int, n_heaters: int | None, duration_s: float, ambient_c: float
) -> Event:
    """One ``[[events]]`` table, validated (``i`` numbers it in messages)."""
    where = f"events[{i}]"
    if not isinstance(data, Mapping):
        raise ValueError(f"{where} must be a table, got {data!r}")
    kind = data.get("kind")
    if kind not in EVENT_KINDS:
        raise ValueError(f"{where}: kind = {kind!r}; allowed: {list(EVENT_KINDS)}")
    where = f"events[{i}] ({kind})"
    required, optional = _KEYS[kind]
    missing = sorted(required - set(data))
    if missing:
        raise ValueError(f"{where}: missing key(s) {missing}")
    unknown = sorted(set(data) - required - optional)
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; allowed: {sorted(required | optional)}")
    t = _num(where, "t_s", data["t_s"], 0.0, duration_s)
    until = math.inf
    if "until_s" in data:
        until = _num(where, "until_s", data["until_s"], t, math.inf, lo_open=True)
    if kind == "reference":
        zones = _indices(where, "zones", data["zones"], n_zones) if "zones" in data else tuple(range(n_zones))
        raw = data["reference_c"]
        values = list(raw) if isinstance(raw, Sequence) and not isinstance(raw, (str, bytes)) else [raw] * len(zones)
        if len(values) != len(zones):
            raise ValueError(f"{where}: reference_c has {len(values)} values for {len(zones)} zones")
        to = tuple(_num(where, f"reference_c[{j}]", v, ambient_c, 400.0, lo_open=True) for j, v in enumerate(values))
        ramp = None
        if "ramp_c_per_s" in data:
            ramp = _num(where, "ramp_c_per_s", data["ramp_c_per_s"], 0.0, 100.0, lo_open=True)
        return ReferenceChange(t, zones, to, ramp)
    if kind == "ambient":
        to_c = _num(where, "ambient_c", data["ambient_c"], -40.0, min(60.0, ambient_c + 20.0))
        over = _num(where, "over_s", data.get("over_s", 0.0), 0.0, 1e7)
        return AmbientChange(t, to_c, over)
    if kind == "heater":
        n_h = n_heaters if n_heaters is not None else 10**6  # checked against the plant when it is built
        heater = _index(where, "heater", data["heater"], n_h)
        mode = data["mode"]
        if mode not in HEATER_MODES:
            raise ValueError(f"{where}: mode = {mode!r}; allowed: {list(HEATER_MODES)}")
        extra = {"degraded": "fraction", "stuck": "level_w"}.get(mode)
        for key in ("fraction", "level_w"):
            if key in data and key != extra:
                raise ValueError(f"{where}: {key} does not apply to mode {mode!r}")
        if extra is not None and extra not in data:
            raise ValueError(f"{where}: mode {mode!r} needs {extra}")
        fraction = _num(where, "fraction", data["fraction"], 0.0, 1.0) if mode == "degraded" else 0.0
        level = _num(where, "level_w", data["level_w"], 0.0, 1e5) if mode == "stuck" else 0.0
        return HeaterFault(t, heater, mode, fraction, level, until)
    mode = data["mode"]
    if mode not in CAMERA_MODES:
        raise ValueError(f"{where}: mode = {mode!r}; allowed: {list(CAMERA_MODES)}")
    wants = {
        "drop": {"probability"},
        "freeze": {"frames"},
        "occlude": {"zones", "level_c"},
        "hot": {"zones", "offset_c"},
    }
    for key in ("probability", "frames", "zones", "level_c", "offset_c"):
        if key in data and key not in wants[mode]:
            raise ValueError(f"{where}: {key} does not apply to mode {mode!r}")
    if mode == "drop":
        if "probability" not in data:
            raise ValueError(f"{where}: mode 'drop' needs probability")
        return CameraFault(
            t, mode, probability=_num(where, "probability", data["probability"], 0.0, 1.0), until_s=until
        )
    if mode == "freeze":
        frames = data.get("frames", 1)
        if isinstance(frames, bool) or not isinstance(frames, int) or not 1 <= frames <= 1000:
            raise ValueError(f"{where}: frames = {frames!r} must be an integer in 1..1000")
        return CameraFault(t, mode, frames=frames, until_s=until)
    if "zones" not in data:
        raise ValueError(f"{where}: mode {mode!r} needs zones")
    zones = _indices(where, "zones", data["zones"], n_zones)
    if mode == "occlude":
        level_c = _num(where, "level_c", data["level_c"], -40.0, 600.0) if "level_c" in data else None
        return CameraFault(t, mode, zones=zones, level_c=level_c, until_s=until)
    if "offset_c" not in data:
        raise ValueError(f"{where}: mode 'hot' needs offset_c")
    offset = _num(where, "offset_c", data["offset_c"], 0.0, 500.0, lo_open=True)
    return CameraFault(t, mode, zones=zones, offset_c=offset, until_s=until)


def event_to_dict(e: Event) -> dict[str, Any]:
    """The ``[[events]]`` table of an event (numbers from 1), the inverse of :func:`parse_event`."""
    if isinstance(e, ReferenceChange):
        d: dict[str, Any] = {"t_s": e.t_s, "kind": "reference", "zones": [z + 1 for z in e.zones]}
        d["reference_c"] = list(e.to_c)
        if e.ramp_c_per_s is not None:
            d["ramp_c_per_s"] = e.ramp_c_per_s
        return d
    if isinstance(e, AmbientChange):
        return {"t_s": e.t_s, "kind": "ambient", "ambient_c": e.to_c, "over_s": e.over_s}
    if isinstance(e, HeaterFault):
        d = {"t_s": e.t_s, "kind": "heater", "heater": e.heater + 1, "mode": e.mode}
        if e.mode == "degraded":
            d["fraction"] = e.fraction
        if e.mode == "stuck":
            d["level_w"] = e.level_w
    else:
        d = {"t_s": e.t_s, "kind": "camera", "mode": e.mode}
        if e.mode == "drop":
            d["probability"] = e.probability
        elif e.mode == "freeze":
            d["frames"] = e.frames
        else:
            d["zones"] = [z + 1 for z in e.zones]
            if e.mode == "occlude" and e.level_c is not None:
                d["level_c"] = e.level_c
            if e.mode == "hot":
                d["offset_c"] = e.offset_c
    if math.isfinite(e.until_s):
        d["until_s"] = e.until_s
    return d


class Timeline:
    """The reference map, ambient and faults of a scenario as functions of run time."""

    def __init__(self, reference_c: Sequence[float], ambient_c: float, events: Sequence[Event]) -> None:
        self.initial_reference = np.asarray(reference_c, dtype=np.float64)
        self.initial_ambient_c = float(ambient_c)
        order = sorted(range(len(events)), key=lambda j: events[j].t_s)  # stable: file order breaks ties
        self.events: tuple[Event, ...] = tuple(events[j] for j in order)
        self.reference_changes = tuple(e for e in self.events if isinstance(e, ReferenceChange))
        self.ambient_changes = tuple(e for e in self.events if isinstance(e, AmbientChange))
        self.heater_faults = tuple(e for e in self.events if isinstance(e, HeaterFault))
        self.camera_faults = tuple(e for e in self.events if isinstance(e, CameraFault))

    def reference_at(self, t: float) -> npt.NDArray[np.float64]:
        """The reference map at run time t (deg C, [Z]): a step takes effect at its time; a ramp
        moves at its rate from the map at its start towards its target. A later change of a zone
        replaces an earlier one from its own time on."""
        z = self.initial_reference.shape[0]
        t0 = np.zeros(z)
        v0 = self.initial_reference.copy()
        target = v0.copy()
        rate = np.full(z, np.inf)  # inf: a step (already at target)
        for e in self.reference_changes:
            if t < e.t_s - 1e-9:
                break
            for zone, to in zip(e.zones, e.to_c, strict=True):
                now = _segment(t0[zone], v0[zone], target[zone], rate[zone], e.t_s)
                t0[zone], v0[zone], target[zone] = e.t_s, now, to
                rate[zone] = np.inf if e.ramp_c_per_s is None else e.ramp_c_per_s
        return np.array([_segment(t0[i], v0[i], target[i], rate[i], t) for i in range(z)])

    def reference_trajectory(self, t: float, n: int, ts: float) -> npt.NDArray[np.float64]:
        """The maps at t + ts, ..., t + n ts ([n, Z]): what a predictive controller plans against."""
        return np.stack([self.reference_at(t + (k + 1) * ts) for k in range(n)])

    def ambient_at(self, t: float) -> float:
        a = self.initial_ambient_c
        for e in self.ambient_changes:
            if t < e.t_s - 1e-9:
                break
            if e.over_s <= 0.0:
                a = e.to_c
            else:
                frac = min(1.0, (t - e.t_s) / e.over_s)
                a = a + frac * (e.to_c - a)
        return a

    def phase_starts(self) -> list[float]:
        """Start times of the phases: 0 and every reference change (one phase per change time)."""
        starts = [0.0]
        for e in self.reference_changes:
            if e.t_s > starts[-1] + 1e-9:
                starts.append(e.t_s)
        return starts

    def is_static(self) -> bool:
        return not self.events


def _segment(t0: float, v0: float, target: float, rate: float, t: float) -> float:
    """Value at t of a ramp from v0 at t0 towards target at ``rate`` C/s (inf: a step)."""
    if math.isinf(rate):
        return float(target)
    move = rate * max(0.0, t - t0)
    return float(min(target, v0 + move) if target >= v0 else max(target, v0 - move))
