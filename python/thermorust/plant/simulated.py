"""The simulated plant: the Rust sheet/heater/camera model behind the
:class:`~thermorust.plant.protocol.Plant` interface."""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from thermorust import _core
from thermorust.config.plant import PlantConfig
from thermorust.config.scenario import Scenario, plant_config
from thermorust.plant.camera import zone_means
from thermorust.plant.protocol import Capability, PlantBase


def _powers_1d(powers_w: npt.ArrayLike, n: int) -> npt.NDArray[np.float64]:
    p = np.ascontiguousarray(powers_w, dtype=np.float64)
    if p.ndim != 1 or p.shape[0] != n:
        raise ValueError(f"invalid powers_w: shape {p.shape}, expected ({n},)")
    return p


class SimulatedPlant(PlantBase):
    """Sheet under a heater bank, observed by an A35-like camera, integrated in Rust.

    State starts at ambient with heaters off. ``seed`` fixes the camera noise: frame k of a
    run is the same whichever path (``read_frame``, ``zone_temperatures``, ``run_sequence``)
    captures it.
    """

    def __init__(self, config: PlantConfig | None = None, seed: int = 0) -> None:
        self._config = config if config is not None else PlantConfig.default()
        if not isinstance(self._config, PlantConfig):
            raise ValueError(f"invalid config: {type(config).__name__}, expected PlantConfig or None")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= int(seed) < 2**64:
            raise ValueError(f"invalid seed = {seed!r}: allowed an integer in [0, 2**64)")
        self._seed = int(seed)
        self._sim = _core.SheetSimulator(self._config.to_json(), self._seed)
        self._rois = np.asarray(self._sim.rois())
        self._closed = False

    # --- Plant interface -------------------------------------------------------------------
    @property
    def config(self) -> PlantConfig:
        return self._config

    @property
    def capabilities(self) -> frozenset[Capability]:
        return frozenset(Capability)

    @property
    def seed(self) -> int:
        return self._seed

    def configuration(self) -> dict[str, Any]:
        return self._config.to_dict()

    @property
    def n_heaters(self) -> int:
        return int(self._sim.n_heaters)

    @property
    def n_zones(self) -> int:
        return int(self._sim.n_zones)

    @property
    def p_max_w(self) -> float:
        return float(self._config.heaters.p_max_w)

    @property
    def kelvin_per_count(self) -> float:
        return self._config.camera.kelvin_per_count

    @property
    def ambient_c(self) -> float:
        """The ambient the physics uses now (the configured one until :meth:`set_ambient_c`)."""
        return float(self._sim.ambient_c)

    def set_ambient_c(self, ambient_c: float) -> None:
        """Change the ambient (deg C) from now on: convection, radiative losses and the camera
        background follow; :meth:`reset` restores the configured ambient. Allowed: [-50, 100]
        and at most 20 C above the configured ambient (the explicit step's stability margin)."""
        self._sim.set_ambient_c(float(ambient_c))

    @property
    def time_s(self) -> float:
        return float(self._sim.time_s)

    @property
    def dt_s(self) -> float:
        """Internal explicit step."""
        return float(self._sim.dt_s)

    @property
    def stability_limit_s(self) -> float:
        """Largest internal step the explicit scheme accepts for this configuration."""
        return float(self._sim.stability_limit_s)

    @property
    def rois(self) -> npt.NDArray[np.int64]:
        """Zone ROIs int64[Z, 4] (row0, row1, col0, col1), as used by :func:`zone_means`."""
        return self._rois.copy()

    def reset(self) -> None:
        self._sim.reset()
        self._closed = False

    def apply(self, powers_w: npt.ArrayLike) -> None:
        self._sim.apply(_powers_1d(powers_w, self.n_heaters))

    def powers(self) -> npt.NDArray[np.float64]:
        """Currently applied heater powers, W."""
        return np.asarray(self._sim.powers())

    def advance(self, seconds: float) -> None:
        self._sim.advance(float(seconds))

    def read_frame(self) -> npt.NDArray[np.uint16]:
        return np.asarray(self._sim.read_frame())

    def zone_temperatures(self) -> npt.NDArray[np.float64]:
        """Zone means of a fresh frame (deg C); bit-identical to ``zone_means(read_frame(), rois)``
        but draws only the ROI pixels."""
        return np.asarray(self._sim.zone_temperatures())

    def zone_temperatures_from_frame(self, frame: npt.ArrayLike) -> npt.NDArray[np.float64]:
        return zone_means(frame, self._rois, self._config.camera.kelvin_per_count)

    def close(self) -> None:
        """Heaters off. Idempotent; the plant can still be reset and used again."""
        self._sim.apply(np.zeros(self.n_heaters))
        self._closed = True

    # --- simulator extras ------------------------------------------------------------------
    def sheet_temperatures(self) -> npt.NDArray[np.float64]:
        """True (noise-free) sheet temperatures, deg C, shape (ny, nx)."""
        return np.asarray(self._sim.sheet_temperatures())

    def heater_temperatures(self) -> npt.NDArray[np.float64]:
        """Heater surface temperatures, deg C, shape (n_heaters,)."""
        return np.asarray(self._sim.heater_temperatures())

    def set_state(self, sheet_c: npt.ArrayLike, heater_c: npt.ArrayLike) -> None:
        """Overwrite the state (deg C): sheet (ny, nx), heaters (n_heaters,)."""
        s = np.ascontiguousarray(sheet_c, dtype=np.float64)
        h = np.ascontiguousarray(heater_c, dtype=np.float64)
        shape = (self._config.sheet.ny, self._config.sheet.nx)
        if s.shape != shape:
            raise ValueError(f"invalid sheet_c: shape {s.shape}, expected {shape}")
        self._sim.set_state(s, _powers_1d(h, self.n_heaters))

    def load_sheet(self) -> None:
        """Production: unload the sheet and clamp a new one at ambient; heaters, clamp frame and
        clock carry on (``energy_ledger()['sheet_exchange']`` books the difference)."""
        self._sim.load_sheet()

    @property
    def frame_temperature_c(self) -> float:
        """Clamp frame temperature (deg C); ambient without a clamp."""
        return float(self._sim.frame_temperature_c)

    def zone_quads(self) -> npt.NDArray[np.float64]:
        """Per-zone image quadrilaterals float64[Z, 4, 2] of (column, row) corners, in the order
        (x0, y0), (x1, y0), (x1, y1), (x0, y1) of the zone ROI on the sheet: perspective images
        with ``optics.enabled``, the ROI rectangles' outlines otherwise. Pixel (r, c) belongs to a
        zone when its centre (c + 0.5, r + 0.5) lies inside the quadrilateral."""
        return np.asarray(self._sim.zone_quads())

    def view_factors(self) -> npt.NDArray[np.float64]:
        """F_{element -> heater}, shape (ny*nx, n_heaters), at the current sag (with the sparse
        coupling, ``solver.coupling_radius_m`` > 0, the effective ones: far pairs from the tile field)."""
        return np.asarray(self._sim.view_factors())

    def coupling_summary(self) -> dict[str, float]:
        """The radiative coupling's layout: ``exact_pairs`` (heater-element pairs held exactly; all of
        them when dense), ``far_share_max`` / ``far_share_mean`` (share of an element's heater
        coupling the sparse coupling's far field carries; 0 when dense)."""
        pairs, mx, mean = self._sim.coupling_summary()
        return {"exact_pairs": float(pairs), "far_share_max": mx, "far_share_mean": mean}

    @property
    def sag_amplitude_m(self) -> float:
        return float(self._sim.sag_amplitude_m)

    def energy_ledger(self) -> dict[str, float]:
        """Cumulative energies (J) since reset: sheet_radiation, sheet_convection, sheet_loss,
        sheet_conduction (into the sheet), heater_power, heater_loss (into the heaters)."""
        return dict(self._sim.energy_ledger())

    @property
    def element_capacity_j_k(self) -> float:
        return float(self._sim.element_capacity_j_k)

    def run_sequence(self, powers_w: npt.ArrayLike, sample_time_s: float = 6.0) -> npt.NDArray[np.float64]:
        """Run a whole input sequence in Rust (GIL released).

        Row k of the result is the camera zone temperature (deg C) measured at k*Ts, *before*
        ``powers_w[k]`` is applied for [k Ts, (k+1) Ts). The state continues from where the
        plant is, and the plant keeps the last row's powers applied afterwards.
        """
        p = np.ascontiguousarray(powers_w, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != self.n_heaters:
            raise ValueError(f"invalid powers_w: shape {p.shape}, expected (n_samples, {self.n_heaters})")
        return np.asarray(self._sim.run_sequence(p, float(sample_time_s)))


def simulated_plant(scenario: Scenario, base: PlantConfig | None = None) -> SimulatedPlant:
    """A fresh simulated plant for the scenario: ``base`` (default: the nominal plant) with the
    scenario's [plant] overrides and ambient temperature, seeded by the scenario's seed."""
    return SimulatedPlant(plant_config(scenario, base), seed=scenario.seed)


def steady_state(config: PlantConfig | None, zone_refs_c: npt.ArrayLike) -> dict[str, Any]:
    """Steady state holding a zone map: ``{"powers_w", "sheet_c", "heater_c"}`` (no bound check)."""
    cfg = config if config is not None else PlantConfig.default()
    r = np.ascontiguousarray(zone_refs_c, dtype=np.float64)
    p, s, h = _core.steady_state(cfg.to_json(), r)
    return {"powers_w": np.asarray(p), "sheet_c": np.asarray(s), "heater_c": np.asarray(h)}


def steady_state_powers(config: PlantConfig | None, zone_refs_c: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Heater powers (W) that hold ``zone_refs_c`` (deg C, noise-free camera zone means) in steady
    state, by Newton on the Rust model. Raises ``ValueError`` if any would leave [0, p_max]."""
    cfg = config if config is not None else PlantConfig.default()
    r = np.ascontiguousarray(zone_refs_c, dtype=np.float64)
    return np.asarray(_core.steady_state_powers(cfg.to_json(), r))
