"""Plant configuration: a frozen dataclass tree mirroring the Rust ``sheet_sim::PlantConfig``.

The tree is passed to Rust as JSON and validated there too (serde ``deny_unknown_fields`` plus
range checks), so Python and Rust cannot disagree on what a valid plant is. Defaults are the
paper's Table I, the robustness study's nominal values and a fit of the heater element model to
Ceramicx FTE-500 curves (``crates/sheet_sim/tools/fit_heater.py``).
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from thermorust import _core

SCHEMA_VERSION = 1
#: Shipped plant presets (``PlantConfig.preset(name)``).
PRESETS_DIR = Path(__file__).parent / "plants"

#: The paper's simulator reference map, zones 1..15 (zone index = 3*row + col), deg C.
PAPER_SIM_REFERENCE_C: tuple[float, ...] = (
    165.5,
    130.3,
    118.2,
    167.5,
    127.6,
    117.0,
    165.4,
    125.5,
    114.8,
    166.9,
    129.8,
    117.1,
    167.0,
    136.3,
    119.7,
)
#: The paper's lab-rig reference map (ambient 21 C), zones 1..15, deg C.
PAPER_LAB_REFERENCE_C: tuple[float, ...] = (
    83.0,
    66.0,
    51.0,
    84.0,
    70.0,
    55.0,
    85.0,
    75.0,
    56.0,
    85.0,
    71.0,
    54.0,
    83.0,
    66.0,
    53.0,
)


@dataclass(frozen=True)
class SheetConfig:
    length_x_m: float = 0.75
    width_y_m: float = 0.5
    thickness_m: float = 0.002
    nx: int = 30
    ny: int = 20
    density_kg_m3: float = 1380.0
    specific_heat_j_kgk: float = 1465.0
    conductivity_w_mk: float = 0.18
    #: gray body: absorptivity = emissivity of the sheet
    absorptivity: float = 0.8


@dataclass(frozen=True)
class HeaterConfig:
    """Bank of rows (along y) x cols (along x) heaters; heater index = row * cols + col."""

    rows: int = 5
    cols: int = 3
    pitch_x_m: float = 0.25
    pitch_y_m: float = 0.1
    face_x_m: float = 0.245
    face_y_m: float = 0.06
    gap_m: float = 0.15
    offset_x_m: float = 0.0
    offset_y_m: float = 0.0
    emissivity: float = 0.95
    #: effective radiating area / face area; 1.4 reaches the paper map with power headroom (benchmarks/RESULTS.md)
    area_factor: float = 1.4
    p_max_w: float = 500.0
    #: loss a (theta^4 - Ta^4) + b (theta - Ta) and thermal mass: fit to Ceramicx curves
    loss_rad_w_k4: float = 8.401e-10
    loss_lin_w_k: float = 0.3456
    heat_capacity_j_k: float = 164.9
    #: per-heater spread: heat received = factor x commanded power; () = 1.0 for every heater,
    #: otherwise one value per heater in (0, 2] (checked in Rust, message names the index)
    power_factor: tuple[float, ...] = ()
    #: per-heater emissivity spread (x emissivity) and reflector/back-loss factors; () = 1.0 each
    emissivity_factor: tuple[float, ...] = ()
    loss_factor: tuple[float, ...] = ()


@dataclass(frozen=True)
class ZoneConfig:
    """Zones tile the sheet rows x cols; zone index = row * cols + col; ROI = central fraction."""

    rows: int = 5
    cols: int = 3
    roi_fraction_x: float = 0.6
    roi_fraction_y: float = 0.6


@dataclass(frozen=True)
class EnvironmentConfig:
    ambient_c: float = 21.0
    h_top_w_m2k: float = 5.0
    h_bot_w_m2k: float = 1.0


@dataclass(frozen=True)
class SagConfig:
    """d_i = d + s sin(pi x/Lx) sin(pi y/Ly), s = max_m (1 - exp(-(T_mean - Tg)/scale)) above Tg."""

    enabled: bool = False
    max_m: float = 0.03
    glass_transition_c: float = 80.0
    softening_scale_k: float = 40.0
    #: False: per-pair Chebyshev interpolant of the exact view factors in the gap (~1e-13)
    exact_view_factors: bool = False


@dataclass(frozen=True)
class CameraConfig:
    """FLIR A35-like; the sheet appears in pixel rectangle [left, right) x [top, bottom)."""

    width_px: int = 320
    height_px: int = 256
    kelvin_per_count: float = 0.04
    netd_k: float = 0.05
    sheet_left_px: float = 0.0
    sheet_right_px: float = 320.0
    sheet_top_px: float = 24.0
    sheet_bottom_px: float = 232.0


@dataclass(frozen=True)
class SolverConfig:
    #: fixed explicit internal step; must not exceed the stability limit (error otherwise)
    dt_s: float = 1.0
    #: 0: dense radiative coupling (every view factor exact; the default). > 0: sparse coupling, exact
    #: pairs within this distance (m) of each heater face, the far field per tile (docs/design.md 2.3)
    coupling_radius_m: float = 0.0


@dataclass(frozen=True)
class ConvectionConfig:
    """h_i = (h_top + h_bot)(1 + edge_gain exp(-d_i/edge_length)) + 2 h_draught(x_i) (laminar
    flat plate, draught along +x from x = 0); defaults: uniform. Air at a 350 K film."""

    edge_gain: float = 0.0
    edge_length_m: float = 0.05
    draught_speed_m_s: float = 0.0
    air_conductivity_w_mk: float = 0.030
    air_viscosity_m2_s: float = 20.92e-6
    air_prandtl: float = 0.700


@dataclass(frozen=True)
class ClampConfig:
    """Clamp frame on the edge strip through a contact conductance; lumped frame mass."""

    enabled: bool = False
    contact_width_m: float = 0.02
    contact_conductance_w_m2k: float = 200.0
    frame_heat_capacity_j_k: float = 4000.0
    frame_loss_w_k: float = 1.5


@dataclass(frozen=True)
class BurstConfig:
    """SSR burst firing in the plant, the firmware's schedule (rig/burst.py)."""

    enabled: bool = False
    window_halfcycles: int = 255
    mains_hz: int = 50


@dataclass(frozen=True)
class OpticsConfig:
    """Camera realism: pinhole pose, blur, emissivity mismatch, reflections, frame jitter."""

    enabled: bool = False
    position_m: tuple[float, ...] = (0.0, 0.0, 0.84375)
    target_m: tuple[float, ...] = (0.0, 0.0, 0.0)
    focal_px: float = 360.0
    blur_sigma_px: float = 0.0
    camera_emissivity: float = 1.0
    sheet_emissivity: float = 1.0
    bank_reflection_fraction: float = 0.0
    frame_jitter_s: float = 0.0


_SECTIONS: dict[str, type] = {
    "sheet": SheetConfig,
    "heaters": HeaterConfig,
    "zones": ZoneConfig,
    "environment": EnvironmentConfig,
    "sag": SagConfig,
    "camera": CameraConfig,
    "solver": SolverConfig,
    "convection": ConvectionConfig,
    "clamp": ClampConfig,
    "burst": BurstConfig,
    "optics": OpticsConfig,
}


def _coerce(section: str, cls: type, name: str, value: Any) -> Any:
    want = {f.name: f.type for f in fields(cls)}[name]
    where = f"{section}.{name}"
    if want.startswith("tuple[float"):
        if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple)):
            raise ValueError(f"invalid {where} = {value!r}: allowed a list of numbers")
        return tuple(_number(f"{where}[{i}]", v) for i, v in enumerate(value))
    if want == "bool":
        if not isinstance(value, bool):
            raise ValueError(f"invalid {where} = {value!r}: allowed true or false")
        return value
    if want == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"invalid {where} = {value!r}: allowed an integer")
        return value
    return _number(where, value)


def _number(where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"invalid {where} = {value!r}: allowed a number")
    if not math.isfinite(value):
        # JSON cannot carry it to Rust, so it is caught here.
        raise ValueError(f"invalid {where} = {value}: allowed a finite number")
    return float(value)


def _lists(items: list[tuple[str, Any]]) -> dict[str, Any]:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in items}


@dataclass(frozen=True)
class PlantConfig:
    """Complete plant description; ``to_dict``/``from_dict`` round-trip exactly."""

    schema_version: int = SCHEMA_VERSION
    sheet: SheetConfig = field(default_factory=SheetConfig)
    heaters: HeaterConfig = field(default_factory=HeaterConfig)
    zones: ZoneConfig = field(default_factory=ZoneConfig)
    environment: EnvironmentConfig = field(default_factory=EnvironmentConfig)
    sag: SagConfig = field(default_factory=SagConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    solver: SolverConfig = field(default_factory=SolverConfig)
    convection: ConvectionConfig = field(default_factory=ConvectionConfig)
    clamp: ClampConfig = field(default_factory=ClampConfig)
    burst: BurstConfig = field(default_factory=BurstConfig)
    optics: OpticsConfig = field(default_factory=OpticsConfig)

    def __post_init__(self) -> None:
        # Rust is the single judge of physical validity; raises ValueError naming the value.
        _core.validate_config_json(self.to_json())

    @classmethod
    def default(cls) -> PlantConfig:
        return cls()

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> PlantConfig:
        """Build from a (possibly partial) nested dict; missing keys take defaults."""
        if not isinstance(d, Mapping):
            raise ValueError(f"invalid config: expected a mapping, got {type(d).__name__}")
        unknown = sorted(set(d) - set(_SECTIONS) - {"schema_version"})
        if unknown:
            raise ValueError(f"unknown config keys {unknown}: allowed {['schema_version', *_SECTIONS]}")
        version = d.get("schema_version", SCHEMA_VERSION)
        if version != SCHEMA_VERSION:
            raise ValueError(f"invalid schema_version = {version!r}: allowed {SCHEMA_VERSION}")
        kwargs: dict[str, Any] = {"schema_version": SCHEMA_VERSION}
        for section, sub_cls in _SECTIONS.items():
            sub = d.get(section, {})
            if not isinstance(sub, Mapping):
                raise ValueError(f"invalid {section} = {sub!r}: allowed a table of keys")
            names = {f.name for f in fields(sub_cls)}
            bad = sorted(set(sub) - names)
            if bad:
                raise ValueError(f"unknown config keys {[f'{section}.{k}' for k in bad]}: allowed {sorted(names)}")
            kwargs[section] = sub_cls(**{k: _coerce(section, sub_cls, k, v) for k, v in sub.items()})
        return cls(**kwargs)

    @classmethod
    def preset(cls, name: str) -> PlantConfig:
        """A shipped plant by name: ``nominal`` (the defaults) or a TOML under config/plants/."""
        if name == "nominal":
            return cls()
        path = PRESETS_DIR / f"{name}.toml"
        if not name.replace("-", "").replace("_", "").isalnum() or not path.is_file():
            names = ["nominal", *sorted(p.stem for p in PRESETS_DIR.glob("*.toml"))]
            raise ValueError(f"invalid plant preset = {name!r}: allowed {names}")
        return cls.from_toml(path)

    @classmethod
    def from_toml(cls, path: str | Path) -> PlantConfig:
        with open(path, "rb") as f:
            return cls.from_dict(tomllib.load(f))

    @classmethod
    def from_json(cls, text: str) -> PlantConfig:
        return cls.from_dict(json.loads(text))

    def to_dict(self) -> dict[str, Any]:
        # Lists, not tuples, so the dict equals what JSON/TOML give back.
        return dataclasses.asdict(self, dict_factory=_lists)

    def to_json(self) -> str:
        return json.dumps(self.to_dict())

    def replace(self, **sections: Mapping[str, Any]) -> PlantConfig:
        """Copy with some fields changed, e.g. ``cfg.replace(sheet={"nx": 60})``."""
        d = self.to_dict()
        for section, changes in sections.items():
            if section not in _SECTIONS:
                raise ValueError(f"unknown config keys ['{section}']: allowed {list(_SECTIONS)}")
            d[section].update(changes)
        return PlantConfig.from_dict(d)

    @property
    def n_heaters(self) -> int:
        return self.heaters.rows * self.heaters.cols

    @property
    def n_zones(self) -> int:
        return self.zones.rows * self.zones.cols
