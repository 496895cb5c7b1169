"""The full-power settling bound: how fast any controller could bring every zone into the band.

With every heater at its maximum power from t = 0, each zone heats as fast as the plant allows
(no input can add more heat to any zone: every view factor and every coupling is nonnegative).
The time at which the LAST zone first reaches r_i - band is then a lower bound on the settling
time (paper section VI-B: every zone within +-band of its reference) of any controller on that
plant from the same initial state. Zone temperatures come through the camera path
(:func:`thermorust.plant.camera.zone_means`, via ``run_sequence``) at the scenario's sample
time, so the bound is on the same samples as the closed-loop settling metric.

One implementation, shared by the settling benchmark and the controller comparison.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from thermorust.config.plant import PlantConfig
from thermorust.config.scenario import Scenario, plant_config
from thermorust.plant.simulated import SimulatedPlant

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class SettlingBound:
    """Result of :func:`full_power_settling_bound`."""

    bound_s: float | None
    """First sample time at which every zone has reached r_i - band (None: not within the horizon)."""
    zone_times_s: list[float | None]
    """Per zone: first sample time with T_i >= r_i - band."""
    last_zone: int | None
    """0-based index of the zone that gets there last."""
    band_c: float
    sample_time_s: float

    def ratio(self, settling_time_s: float | None) -> float | None:
        """A controller's settling time over this bound (None if either is missing)."""
        if settling_time_s is None or self.bound_s is None or self.bound_s <= 0:
            return None
        return float(settling_time_s) / self.bound_s

    def to_dict(self) -> dict[str, Any]:
        return {
            "bound_s": self.bound_s,
            "zone_times_s": self.zone_times_s,
            "last_zone": self.last_zone,
            "band_c": self.band_c,
            "sample_time_s": self.sample_time_s,
        }


def full_power_settling_bound(
    config: PlantConfig,
    reference_c: npt.ArrayLike,
    *,
    sample_time_s: float = 6.0,
    horizon_s: float = 1500.0,
    band_c: float = 10.0,
    seed: int = 0,
) -> SettlingBound:
    """Full-power bound on ``config`` (from ambient, heaters cold) for the zone map ``reference_c``.

    Every heater runs at ``heaters.p_max_w`` from t = 0 for ``horizon_s``; the zone temperature
    measured at k * ``sample_time_s`` is compared with r - ``band_c``.
    """
    for name, v in (("sample_time_s", sample_time_s), ("horizon_s", horizon_s), ("band_c", band_c)):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"invalid {name} = {v!r}: allowed a finite number > 0")
    if horizon_s < sample_time_s:
        raise ValueError(f"invalid horizon_s = {horizon_s!r}: allowed >= sample_time_s = {sample_time_s}")
    plant = SimulatedPlant(config, seed=seed)
    r = np.asarray(reference_c, dtype=np.float64)
    if r.shape != (plant.n_zones,) or not np.all(np.isfinite(r)):
        raise ValueError(f"invalid reference_c = {r.tolist()}: allowed {plant.n_zones} finite temperatures")
    n = int(np.floor(horizon_s / sample_time_s + 1e-9)) + 1
    with plant:
        powers = np.full((n, plant.n_heaters), plant.p_max_w)
        y = plant.run_sequence(powers, sample_time_s)  # row k measured at k Ts, before powers[k]
    t = np.arange(n) * sample_time_s
    reached = y >= r[None, :] - band_c
    zone_times: list[float | None] = []
    for i in range(r.shape[0]):
        hit = np.flatnonzero(reached[:, i])
        zone_times.append(float(t[hit[0]]) if hit.size else None)
    if any(v is None for v in zone_times):
        return SettlingBound(None, zone_times, None, band_c, sample_time_s)
    times = np.asarray(zone_times, dtype=np.float64)
    last = int(np.argmax(times))
    return SettlingBound(float(times[last]), zone_times, last, band_c, sample_time_s)


def scenario_settling_bound(
    scenario: Scenario, base: PlantConfig | None = None, *, band_c: float = 10.0
) -> SettlingBound:
    """The bound for a scenario: its plant (``base`` with its overrides and ambient), its reference
    map, sample time and duration."""
    return full_power_settling_bound(
        plant_config(scenario, base),
        scenario.reference(),
        sample_time_s=scenario.sample_time_s,
        horizon_s=scenario.duration_s,
        band_c=band_c,
        seed=scenario.seed,
    )
