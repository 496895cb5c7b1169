"""Closed-loop scenarios: what to heat, to which map, for how long, on which plant.

A scenario is a TOML file with a ``schema_version``. The package ships ``paper-sim`` (the paper's
simulator reference map, nominal plant, ambient 21 C, 1500 s) and ``paper-lab-refs`` (the lab rig's
map run on the simulator); users write their own files with the same schema::

    schema_version = 1
    name = "my-run"
    description = "free text"
    duration_s = 1500.0          # closed-loop length; a multiple of sample_time_s
    sample_time_s = 6.0          # control period
    ambient_c = 21.0             # ambient and initial sheet temperature of the simulated plant
    reference_c = [165.5, ...]   # one entry per zone, zone order 1..Z
    snapshot_times_s = [100.0, 200.0, 900.0]   # sheet maps stored for the report (default: these,
                                               # those within duration_s)
    seed = 0                     # simulator noise seed
    plant_preset = "lab-like"    # optional: the shipped plant the [plant] keys apply to (default
                                 # the nominal plant; a --config file replaces it)

    [plant]                      # optional: overrides of thermorust.config.plant.PlantConfig keys
    [controller]                 # optional: overrides of ControllerSettings fields
    [production]                 # optional (schema 2): sheets heated in sequence, see
                                 # thermorust.config.production

Schema version 2 adds a timeline: ``[[events]]`` tables (reference steps and ramps, ambient
changes, heater and camera faults; see :mod:`thermorust.config.timeline`). ``reference_c`` and
``ambient_c`` are then the values at t = 0. Version 1 files (no events) still load. Schema
version 2 also takes a ``[production]`` table (:mod:`thermorust.config.production`): the run is
then a sequence of sheets, each heated and held for ``duration_s``; a production scenario has no
``[[events]]`` (their times would be ambiguous across sheets).

Unknown keys and impossible values raise ``ValueError`` naming the key, the value and what is
allowed.
"""

from __future__ import annotations

import copy
import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from thermorust.config.plant import PlantConfig
from thermorust.config.production import ProductionSettings
from thermorust.config.timeline import Event, Timeline, event_to_dict, parse_event

SCHEMA_VERSION = 2
SUPPORTED_VERSIONS = (1, 2)
_KNOWN_KEYS = {
    "events",
    "schema_version",
    "name",
    "description",
    "duration_s",
    "sample_time_s",
    "ambient_c",
    "reference_c",
    "snapshot_times_s",
    "seed",
    "plant",
    "controller",
    "production",
    "plant_preset",
}
# Thermoplastics degrade far below this; a reference above it is a typo, not a process.
MAX_REFERENCE_C = 400.0
PAPER_SNAPSHOT_TIMES_S = (100.0, 200.0, 900.0)


@dataclass(frozen=True)
class Scenario:
    """A validated closed-loop scenario (see the module docstring for the file schema)."""

    name: str
    reference_c: tuple[float, ...]
    duration_s: float = 1500.0
    sample_time_s: float = 6.0
    ambient_c: float = 21.0
    # None: the paper's 100, 200 and 900 s that fall within the run, resolved when validated
    snapshot_times_s: tuple[float, ...] = None  # type: ignore[assignment]  # None is replaced in __post_init__
    seed: int = 0
    description: str = ""
    plant: dict[str, Any] = field(default_factory=dict)
    controller: dict[str, Any] = field(default_factory=dict)
    # the timeline (schema 2): [[events]] tables as read, or parsed events
    events: tuple[Any, ...] = ()
    # production cycles (schema 2): the [production] table as read, or parsed settings; None: one sheet
    production: Any = None
    # a shipped plant (PlantConfig.preset) as the base of [plant]; None: the nominal plant
    plant_preset: str | None = None

    def __post_init__(self) -> None:
        _validate(self)

    @property
    def timeline(self) -> Timeline:
        return Timeline(self.reference_c, self.ambient_c, self.events)

    def reference_at(self, t: float) -> npt.NDArray[np.float64]:
        """The reference map at run time t (the timeline's; the constant map without events)."""
        return self.timeline.reference_at(t) if self.events else self.reference()

    @property
    def n_zones(self) -> int:
        return len(self.reference_c)

    @property
    def n_steps(self) -> int:
        """Number of control periods; the run records n_steps + 1 samples (t = 0 .. duration)."""
        return int(round(self.duration_s / self.sample_time_s))

    def reference(self) -> npt.NDArray[np.float64]:
        return np.asarray(self.reference_c, dtype=np.float64)

    def to_dict(self) -> dict[str, Any]:
        d = {
            "schema_version": SCHEMA_VERSION,
            "name": self.name,
            "description": self.description,
            "duration_s": self.duration_s,
            "sample_time_s": self.sample_time_s,
            "ambient_c": self.ambient_c,
            "reference_c": list(self.reference_c),
            "snapshot_times_s": list(self.snapshot_times_s),
            "seed": self.seed,
            "plant": copy.deepcopy(self.plant),
            "controller": copy.deepcopy(self.controller),
            "events": [event_to_dict(e) for e in self.events],
        }
        if self.production is not None:
            d["production"] = self.production.to_dict()
        if self.plant_preset is not None:
            d["plant_preset"] = self.plant_preset
        return d

    def with_overrides(self, **changes: Any) -> Scenario:
        """A copy with some fields replaced (validated again)."""
        data = self.to_dict()
        for key, value in changes.items():
            if key not in _KNOWN_KEYS or key == "schema_version":
                raise ValueError(f"unknown scenario field {key!r}; allowed: {sorted(_KNOWN_KEYS - {'schema_version'})}")
            data[key] = value
        if "duration_s" in changes and "snapshot_times_s" not in changes:
            # a shortened run keeps the snapshot times that still fall inside it
            data["snapshot_times_s"] = [t for t in data["snapshot_times_s"] if t <= float(changes["duration_s"])]
        return Scenario.from_dict(data)

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "scenario") -> Scenario:
        if not isinstance(data, dict):
            raise ValueError(f"{source}: expected a table of scenario keys, got {type(data).__name__}")
        unknown = sorted(set(data) - _KNOWN_KEYS)
        if unknown:
            raise ValueError(f"{source}: unknown key(s) {unknown}; allowed keys: {sorted(_KNOWN_KEYS)}")
        version = data.get("schema_version")
        if isinstance(version, bool) or version not in SUPPORTED_VERSIONS:
            raise ValueError(
                f"{source}: schema_version = {version!r} is not supported; "
                f"this thermorust reads schema_version = {' or '.join(map(str, SUPPORTED_VERSIONS))}"
            )
        for key, what in (("events", "[[events]]"), ("production", "[production]")):
            if version == 1 and key in data:
                raise ValueError(f"{source}: {what} need schema_version = 2 (this file says 1)")
        for required in ("name", "reference_c"):
            if required not in data:
                raise ValueError(f"{source}: missing required key {required!r}")
        kwargs: dict[str, Any] = {"name": data["name"], "reference_c": data["reference_c"]}
        keys = ("duration_s", "sample_time_s", "ambient_c", "snapshot_times_s", "seed", "description", "events")
        for key in (*keys, "production", "plant_preset"):
            if key in data:
                kwargs[key] = data[key]
        for key in ("plant", "controller"):
            if key in data:
                if not isinstance(data[key], dict):
                    raise ValueError(f"{source}: [{key}] must be a table, got {data[key]!r}")
                kwargs[key] = copy.deepcopy(data[key])
        try:
            return cls(**kwargs)
        except ValueError as err:
            raise ValueError(f"{source}: {err}") from None

    @classmethod
    def from_toml(cls, path: str | Path) -> Scenario:
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise ValueError(f"scenario file {str(path)!r} does not exist") from None
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as err:
            raise ValueError(f"scenario file {str(path)!r} is not valid TOML: {err}") from None
        return cls.from_dict(data, source=f"scenario file {str(path)!r}")


def _number(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name} = {value!r} must be a number")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} = {value!r} must be finite")
    return value


def _validate(s: Scenario) -> None:
    # frozen dataclass: normalise types through object.__setattr__ once, here.
    def put(name: str, value: Any) -> None:
        object.__setattr__(s, name, value)

    if not isinstance(s.name, str) or not s.name.strip():
        raise ValueError(f"name = {s.name!r} must be a non-empty string")
    if not isinstance(s.description, str):
        raise ValueError(f"description = {s.description!r} must be a string")
    if isinstance(s.reference_c, (str, bytes)) or not hasattr(s.reference_c, "__iter__"):
        raise ValueError(f"reference_c = {s.reference_c!r} must be a list of zone temperatures in deg C")
    refs = tuple(_number(f"reference_c[{i}]", v) for i, v in enumerate(s.reference_c))
    if len(refs) == 0:
        raise ValueError("reference_c = [] must hold one temperature per zone")
    put("reference_c", refs)
    ts = _number("sample_time_s", s.sample_time_s)
    if ts <= 0:
        raise ValueError(f"sample_time_s = {ts} must be > 0")
    put("sample_time_s", ts)
    dur = _number("duration_s", s.duration_s)
    if dur < ts:
        raise ValueError(f"duration_s = {dur} must be at least one sample_time_s ({ts})")
    n = dur / ts
    if abs(n - round(n)) > 1e-9 * max(1.0, n):
        raise ValueError(f"duration_s = {dur} must be a whole multiple of sample_time_s = {ts}")
    put("duration_s", dur)
    amb = _number("ambient_c", s.ambient_c)
    if not -40.0 <= amb <= 60.0:
        raise ValueError(f"ambient_c = {amb} is outside the plausible range [-40, 60] deg C")
    put("ambient_c", amb)
    for i, r in enumerate(refs):
        if not amb < r <= MAX_REFERENCE_C:
            raise ValueError(
                f"reference_c[{i}] (zone {i + 1}) = {r} must be above ambient_c = {amb} (a heater bank cannot cool) "
                f"and at most {MAX_REFERENCE_C} deg C"
            )
    if s.snapshot_times_s is None:
        put("snapshot_times_s", tuple(t for t in PAPER_SNAPSHOT_TIMES_S if t <= dur))
    if isinstance(s.snapshot_times_s, (str, bytes)) or not hasattr(s.snapshot_times_s, "__iter__"):
        raise ValueError(f"snapshot_times_s = {s.snapshot_times_s!r} must be a list of times in s")
    snaps = tuple(_number(f"snapshot_times_s[{i}]", v) for i, v in enumerate(s.snapshot_times_s))
    for i, t in enumerate(snaps):
        if not 0.0 <= t <= dur:
            raise ValueError(f"snapshot_times_s[{i}] = {t} must lie within [0, duration_s = {dur}]")
    if len(set(snaps)) != len(snaps):
        raise ValueError(f"snapshot_times_s = {list(snaps)} has repeated times")
    put("snapshot_times_s", tuple(sorted(snaps)))
    if isinstance(s.seed, bool) or not isinstance(s.seed, int) or s.seed < 0:
        raise ValueError(f"seed = {s.seed!r} must be a non-negative integer")
    if isinstance(s.events, (str, bytes, dict)) or not hasattr(s.events, "__iter__"):
        raise ValueError(f"events = {s.events!r} must be a list of [[events]] tables")
    if s.plant_preset is not None:
        if not isinstance(s.plant_preset, str):
            raise ValueError(f"plant_preset = {s.plant_preset!r} must be the name of a shipped plant")
        PlantConfig.preset(s.plant_preset)  # raises naming the shipped presets
    n_heaters = _n_heaters(s.plant, s.plant_preset)
    parsed: list[Event] = []
    for i, e in enumerate(s.events):
        if not isinstance(e, dict):  # already parsed (a copy of a validated scenario)
            e = event_to_dict(e)
        parsed.append(parse_event(e, i, n_zones=len(refs), n_heaters=n_heaters, duration_s=dur, ambient_c=amb))
    put("events", tuple(parsed))
    if s.production is not None:
        table = s.production.to_dict() if isinstance(s.production, ProductionSettings) else s.production
        put("production", ProductionSettings.from_dict(table, heat_s=dur))
        if parsed:
            raise ValueError(
                "[production] with [[events]]: allowed one of them (event times would be ambiguous across sheets)"
            )
    if not isinstance(s.controller, dict):
        raise ValueError(f"[controller] must be a table, got {s.controller!r}")
    from thermorust.control.mpc.narx_mpc import ControllerSettings

    try:  # checked here so that the error names the scenario file, not the run
        ControllerSettings.from_dict(s.controller)
    except (TypeError, ValueError) as err:
        raise ValueError(f"[controller]: {err}") from None


def _n_heaters(plant: Any, preset: str | None = None) -> int | None:
    """Heater count of the scenario's plant (None when the [plant] table cannot tell yet)."""
    try:
        base = PlantConfig.default() if preset is None else PlantConfig.preset(preset)
        data = _deep_merge(base.to_dict(), plant if isinstance(plant, dict) else {}, "")
        return PlantConfig.from_dict(data).n_heaters
    except (ValueError, TypeError, AttributeError):
        return None  # the plant table's own error is raised when the plant is built


def builtin_names() -> list[str]:
    """Names of the scenarios shipped with the package."""
    folder = resources.files("thermorust.config") / "scenarios"
    return sorted(p.name[: -len(".toml")] for p in folder.iterdir() if p.name.endswith(".toml"))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A shipped scenario by name (``paper-sim``) or a user TOML file by path."""
    text = str(name_or_path)
    path = Path(text)
    if path.suffix == ".toml" or path.exists():
        return Scenario.from_toml(path)
    names = builtin_names()
    if text not in names:
        raise ValueError(f"scenario {text!r} is neither a shipped scenario {names} nor an existing .toml file")
    resource = resources.files("thermorust.config") / "scenarios" / f"{text}.toml"
    data = tomllib.loads(resource.read_text(encoding="utf-8"))
    return Scenario.from_dict(data, source=f"shipped scenario {text!r}")


def _deep_merge(base: dict[str, Any], overrides: dict[str, Any], where: str) -> dict[str, Any]:
    """base with overrides applied; an override key the base does not have is a ValueError."""
    out = copy.deepcopy(base)
    for key, value in overrides.items():
        if key not in out:
            raise ValueError(f"unknown plant setting {where}{key!r}; allowed here: {sorted(out)}")
        if isinstance(out[key], dict):
            if not isinstance(value, dict):
                raise ValueError(f"plant setting {where}{key!r} must be a table, got {value!r}")
            out[key] = _deep_merge(out[key], value, f"{where}{key}.")
        else:
            out[key] = copy.deepcopy(value)
    return out


def plant_config(scenario: Scenario, base: PlantConfig | None = None) -> PlantConfig:
    """The simulator configuration of a scenario: ``base`` (default: the scenario's
    ``plant_preset``, else the nominal plant) with the scenario's [plant] overrides and its
    ambient temperature."""
    if base is None:
        base = PlantConfig.default() if scenario.plant_preset is None else PlantConfig.preset(scenario.plant_preset)
    data = _deep_merge(base.to_dict(), scenario.plant, "")
    env = data.get("environment")
    if not isinstance(env, dict) or "ambient_c" not in env:
        raise ValueError("the plant configuration has no environment.ambient_c to set from the scenario")
    env["ambient_c"] = scenario.ambient_c
    return PlantConfig.from_dict(data)
