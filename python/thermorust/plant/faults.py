"""Disturbances and faults as Plant wrappers: the same Plant protocol, so a run, its log and its
report see a faulty plant exactly as they see the ideal one.

- :class:`HeaterFaultPlant`: heaters that do not act as commanded (dead, degraded to a fraction
  of the command, stuck at a level) during their time windows. The controller is not told.
- :class:`CameraFaultPlant`: dropped frames (``zone_temperatures``/``read_frame`` raise
  :class:`~thermorust.plant.protocol.FrameUnavailable`), frozen frames (the last frame delivered
  again, bit for bit), occluded regions (zones read a constant level, by default the ambient) and
  hot regions (zones read an offset hotter). Works on any plant: the simulator or the virtual rig.
- :class:`AmbientPlant`: the shop's air changing over time (needs the simulator).

:func:`scenario_plant` builds the simulator of a scenario with the wrappers its timeline needs.
The wrappers drop ``Capability.RUN_SEQUENCE`` (a whole sequence in Rust would bypass the faults).
``close()`` turns every heater off, a stuck one too: the fault models the run, and the real rig's
last line of defence against a stuck SSR is its hardwired contactor (docs/rig.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from thermorust.config.plant import PlantConfig
from thermorust.config.scenario import Scenario
from thermorust.config.timeline import CameraFault, HeaterFault, Timeline
from thermorust.plant.camera import counts_to_celsius
from thermorust.plant.protocol import Capability, FrameUnavailable, Plant, PlantBase
from thermorust.plant.simulated import SimulatedPlant, simulated_plant

__all__ = ["AmbientPlant", "CameraFaultPlant", "FrameUnavailable", "HeaterFaultPlant", "PlantWrapper", "scenario_plant"]


def check_powers(powers_w: npt.ArrayLike, n: int, p_max: float) -> npt.NDArray[np.float64]:
    p = np.array(powers_w, dtype=np.float64)
    if p.ndim != 1 or p.shape[0] != n:
        raise ValueError(f"invalid powers_w: shape {p.shape}, expected ({n},)")
    bad = [i for i, v in enumerate(p.tolist()) if not (math.isfinite(v) and 0.0 <= v <= p_max)]
    if bad:
        raise ValueError(f"invalid powers_w[{bad[0]}] = {p[bad[0]]!r}: allowed a finite value in [0, {p_max:g}] W")
    return p


class PlantWrapper(PlantBase):
    """Delegates the whole Plant protocol to ``inner``; subclasses change what they model."""

    def __init__(self, inner: Plant) -> None:
        if not isinstance(inner, Plant):
            raise ValueError(f"inner = {type(inner).__name__} is not a Plant")
        self.inner = inner

    @property
    def n_heaters(self) -> int:
        return self.inner.n_heaters

    @property
    def n_zones(self) -> int:
        return self.inner.n_zones

    @property
    def p_max_w(self) -> float:
        return self.inner.p_max_w

    @property
    def kelvin_per_count(self) -> float:
        return self.inner.kelvin_per_count

    @property
    def time_s(self) -> float:
        return self.inner.time_s

    @property
    def capabilities(self) -> frozenset[Capability]:
        return self.inner.capabilities - {Capability.RUN_SEQUENCE}

    @property
    def seed(self) -> int | None:
        return self.inner.seed

    def configuration(self) -> dict[str, Any]:
        return {**self.inner.configuration(), "faults": self.describe_faults()}

    def describe_faults(self) -> list[dict[str, Any]]:
        """What this wrapper (and any wrapper inside it) models, for provenance."""
        inner = self.inner
        return inner.describe_faults() if isinstance(inner, PlantWrapper) else []

    def reset(self) -> None:
        self.inner.reset()

    def apply(self, powers_w: npt.ArrayLike) -> None:
        self.inner.apply(powers_w)

    def advance(self, seconds: float) -> None:
        self.inner.advance(seconds)

    def read_frame(self) -> npt.NDArray[np.uint16]:
        return self.inner.read_frame()

    def zone_temperatures(self) -> npt.NDArray[np.float64]:
        return self.inner.zone_temperatures()

    def heater_temperatures(self) -> npt.NDArray[np.float64]:
        if Capability.HEATER_TEMPERATURES not in self.capabilities:
            return super().heater_temperatures()
        return self.inner.heater_temperatures()

    def sheet_temperatures(self) -> npt.NDArray[np.float64]:
        if Capability.SHEET_TEMPERATURES not in self.capabilities:
            return super().sheet_temperatures()
        return self.inner.sheet_temperatures()

    def close(self) -> None:
        self.inner.close()


def _boundaries(times: Sequence[float], t0: float, t1: float) -> list[float]:
    return sorted({t for t in times if t0 + 1e-9 < t < t1 - 1e-9 and math.isfinite(t)})


class HeaterFaultPlant(PlantWrapper):
    """Heaters that deliver something other than their command during their fault windows."""

    def __init__(self, inner: Plant, faults: Sequence[HeaterFault]) -> None:
        super().__init__(inner)
        for f in faults:
            if not isinstance(f, HeaterFault):
                raise ValueError(f"faults: {f!r} is not a HeaterFault")
            if not 0 <= f.heater < inner.n_heaters:
                raise ValueError(
                    f"heater fault: heater {f.heater + 1} does not exist (the plant has {inner.n_heaters})"
                )
            if f.mode == "stuck" and f.level_w > inner.p_max_w:
                raise ValueError(f"heater fault: level_w = {f.level_w:g} exceeds p_max_w = {inner.p_max_w:g}")
        self.faults = tuple(faults)
        self._commanded = np.zeros(inner.n_heaters)

    def describe_faults(self) -> list[dict[str, Any]]:
        from thermorust.config.timeline import event_to_dict

        return [*super().describe_faults(), *(event_to_dict(f) for f in self.faults)]

    def delivered(self, commanded_w: npt.ArrayLike, t: float) -> npt.NDArray[np.float64]:
        """What the heaters deliver at run time t for a command (W)."""
        out = np.array(commanded_w, dtype=np.float64)
        for f in self.faults:  # a later fault of the same heater wins
            if f.active(t):
                out[f.heater] = f.delivered(float(out[f.heater]))
        return np.clip(out, 0.0, self.inner.p_max_w)

    def commanded(self) -> npt.NDArray[np.float64]:
        """The command the plant holds (what the controller asked for)."""
        return self._commanded.copy()

    def _push(self) -> None:
        self.inner.apply(self.delivered(self._commanded, self.inner.time_s))

    def reset(self) -> None:
        self.inner.reset()
        self._commanded = np.zeros(self.n_heaters)
        self._push()

    def apply(self, powers_w: npt.ArrayLike) -> None:
        p = check_powers(powers_w, self.n_heaters, self.p_max_w)
        self._commanded = p
        self._push()

    def advance(self, seconds: float) -> None:
        t0 = self.inner.time_s
        times = [f.t_s for f in self.faults] + [f.until_s for f in self.faults]
        for b in [*_boundaries(times, t0, t0 + seconds), t0 + seconds]:
            self.inner.advance(max(0.0, b - self.inner.time_s))
            self._push()

    def close(self) -> None:
        self._commanded = np.zeros(self.n_heaters)
        self.inner.close()


class CameraFaultPlant(PlantWrapper):
    """Camera faults on any plant. ``rois`` (int[Z, 4]: row0, row1, col0, col1) lets occluded and
    hot regions show in :meth:`read_frame` too; ``ambient_c`` (a value or a function of run time)
    is what an occluded region reads by default. ``log`` lists every faulty delivery as
    (run time, mode, channel): channel "zones" (:meth:`zone_temperatures`, what a controller
    reads) or "frame" (:meth:`read_frame`, images); each channel draws its own faults. The log is
    the ground truth a test checks the controller against."""

    def __init__(
        self,
        inner: Plant,
        faults: Sequence[CameraFault],
        *,
        seed: int = 0,
        rois: npt.ArrayLike | None = None,
        ambient_c: float | Callable[[float], float] = 21.0,
    ) -> None:
        super().__init__(inner)
        for f in faults:
            if not isinstance(f, CameraFault):
                raise ValueError(f"faults: {f!r} is not a CameraFault")
            if any(not 0 <= z < inner.n_zones for z in f.zones):
                raise ValueError(f"camera fault: zones {[z + 1 for z in f.zones]} outside 1..{inner.n_zones}")
        self.faults = tuple(faults)
        self.seed_faults = int(seed)
        self._rois = None if rois is None else np.asarray(rois, dtype=np.int64)
        if self._rois is not None and self._rois.shape != (inner.n_zones, 4):
            raise ValueError(f"rois: shape {self._rois.shape}, expected ({inner.n_zones}, 4)")
        self._ambient = ambient_c
        self.log: list[tuple[float, str, str]] = []
        self._reset_state()

    def _reset_state(self) -> None:
        self._reads = {"zones": 0, "frame": 0}
        self._frozen_used = {"zones": [0] * len(self.faults), "frame": [0] * len(self.faults)}
        self._last_zones: npt.NDArray[np.float64] | None = None
        self._last_frame: npt.NDArray[np.uint16] | None = None
        self.log = []

    def describe_faults(self) -> list[dict[str, Any]]:
        from thermorust.config.timeline import event_to_dict

        return [*super().describe_faults(), *(event_to_dict(f) for f in self.faults)]

    def reset(self) -> None:
        self.inner.reset()
        self._reset_state()

    def _ambient_at(self, t: float) -> float:
        return float(self._ambient(t) if callable(self._ambient) else self._ambient)

    def _verdict(self, t: float, channel: str) -> str | None:
        """'drop', 'freeze' or None for this read (each read draws once, so runs are repeatable)."""
        k = self._reads[channel]
        self._reads[channel] += 1
        salt = 0xD40F if channel == "zones" else 0xF4A3
        for i, f in enumerate(self.faults):
            if not f.active(t):
                continue
            if f.mode == "drop" and np.random.default_rng([self.seed_faults, salt, k]).random() < f.probability:
                return "drop"
            if f.mode == "freeze" and self._frozen_used[channel][i] < f.frames:
                self._frozen_used[channel][i] += 1
                return "freeze"
        return None

    def _region_faults(self, t: float) -> list[CameraFault]:
        return [f for f in self.faults if f.mode in ("occlude", "hot") and f.active(t)]

    def zone_temperatures(self) -> npt.NDArray[np.float64]:
        t = self.inner.time_s
        fresh = np.asarray(self.inner.zone_temperatures(), dtype=np.float64)  # the camera still runs
        verdict = self._verdict(t, "zones")
        if verdict == "freeze" and self._last_zones is not None:
            self.log.append((t, "frozen", "zones"))
            return self._last_zones.copy()
        if verdict == "drop":
            self.log.append((t, "dropped", "zones"))
            raise FrameUnavailable(f"camera frame dropped at t = {t:.1f} s")
        out = fresh.copy()
        for f in self._region_faults(t):
            zones = list(f.zones)
            if f.mode == "occlude":
                out[zones] = self._ambient_at(t) if f.level_c is None else f.level_c
            else:
                out[zones] += f.offset_c
            self.log.append((t, "occluded" if f.mode == "occlude" else "hot", "zones"))
        self._last_zones = out.copy()
        return out

    def read_frame(self) -> npt.NDArray[np.uint16]:
        t = self.inner.time_s
        fresh = np.asarray(self.inner.read_frame())
        verdict = self._verdict(t, "frame")
        if verdict == "freeze" and self._last_frame is not None:
            self.log.append((t, "frozen", "frame"))
            return self._last_frame.copy()
        if verdict == "drop":
            self.log.append((t, "dropped", "frame"))
            raise FrameUnavailable(f"camera frame dropped at t = {t:.1f} s")
        out = fresh.copy()
        regions = self._region_faults(t)
        if regions and self._rois is None:
            raise ValueError("occluded or hot camera regions in read_frame need the zone rois")
        kpc = self.kelvin_per_count
        for f in regions:
            assert self._rois is not None
            for z in f.zones:
                r0, r1, c0, c1 = (int(v) for v in self._rois[z])
                if f.mode == "occlude":
                    level = self._ambient_at(t) if f.level_c is None else f.level_c
                    out[r0:r1, c0:c1] = np.uint16(round((level + 273.15) / kpc))
                else:
                    hot = counts_to_celsius(out[r0:r1, c0:c1], kpc) + f.offset_c
                    out[r0:r1, c0:c1] = np.round((hot + 273.15) / kpc).astype(np.uint16)
        self._last_frame = out.copy()
        return out


class AmbientPlant(PlantWrapper):
    """The simulator under a changing ambient (piecewise constant over steps of at most
    ``max_step_s``, each at the timeline's value in its middle)."""

    def __init__(self, inner: SimulatedPlant, timeline: Timeline, max_step_s: float = 6.0) -> None:
        if not isinstance(inner, SimulatedPlant):
            raise ValueError(
                f"ambient changes need the simulator (SimulatedPlant), not {type(inner).__name__}: "
                "a real shop's air is measured, not commanded"
            )
        super().__init__(inner)
        if not (math.isfinite(max_step_s) and max_step_s > 0):
            raise ValueError(f"max_step_s = {max_step_s!r} must be > 0")
        self.sim = inner
        self.timeline = timeline
        self.max_step_s = float(max_step_s)

    def describe_faults(self) -> list[dict[str, Any]]:
        from thermorust.config.timeline import event_to_dict

        return [*super().describe_faults(), *(event_to_dict(e) for e in self.timeline.ambient_changes)]

    def reset(self) -> None:
        self.sim.reset()
        self.sim.set_ambient_c(self.timeline.ambient_at(0.0))

    def advance(self, seconds: float) -> None:
        end = self.sim.time_s + float(seconds)
        while self.sim.time_s < end - 1e-9:
            h = min(self.max_step_s, end - self.sim.time_s)
            self.sim.set_ambient_c(self.timeline.ambient_at(self.sim.time_s + 0.5 * h))
            self.sim.advance(h)


def scenario_plant(scenario: Scenario, base: PlantConfig | None = None) -> Plant:
    """The simulated plant of a scenario with the wrappers its timeline needs (none: the plain
    :class:`SimulatedPlant`)."""
    sim = simulated_plant(scenario, base)
    tl = scenario.timeline
    plant: Plant = sim
    if tl.ambient_changes:
        plant = AmbientPlant(sim, tl, max_step_s=scenario.sample_time_s)
    if tl.heater_faults:
        plant = HeaterFaultPlant(plant, tl.heater_faults)
    if tl.camera_faults:
        plant = CameraFaultPlant(plant, tl.camera_faults, seed=scenario.seed, rois=sim.rois, ambient_c=tl.ambient_at)
    return plant
