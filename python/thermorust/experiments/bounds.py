"""Physical bounds a controller cannot beat, measured on the plant itself.

:func:`full_power_settling` is the lower bound of the settling time: every heater at its
maximum from the start until the last zone reaches r - band. More power never makes a zone
colder (the heat balance is monotone in every heater's power), so no admissible input reaches
the band sooner; a controller also has to stop there without overshooting, so its settling
time is at least this. Shared by ``thermorust compare`` and the near-limit studies.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from thermorust.plant.protocol import Plant


def full_power_settling(
    plant: Plant,
    reference_c: npt.ArrayLike,
    *,
    sample_time_s: float = 6.0,
    band_c: float = 10.0,
    max_time_s: float = 7200.0,
) -> float | None:
    """First sample time (s, on the sample grid) at which every zone is >= r - band with all
    heaters at p_max from a reset plant; None if that is not reached within ``max_time_s``.
    The heaters end off (``plant.close()``)."""
    r = np.asarray(reference_c, dtype=np.float64)
    if r.shape != (plant.n_zones,) or not np.all(np.isfinite(r)):
        raise ValueError(f"reference_c must be {plant.n_zones} finite temperatures, got {r.tolist()}")
    for name, v in (("sample_time_s", sample_time_s), ("band_c", band_c), ("max_time_s", max_time_s)):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"{name} = {v!r}: allowed a finite number > 0")
    try:
        plant.reset()
        plant.apply(np.full(plant.n_heaters, plant.p_max_w))
        n = int(np.ceil(max_time_s / sample_time_s))
        for k in range(n + 1):
            y = np.asarray(plant.zone_temperatures(), dtype=np.float64)
            if np.all(y >= r - band_c):
                return float(k * sample_time_s)
            plant.advance(sample_time_s)
        return None
    finally:
        plant.close()
