"""Decentralized PI: one loop per zone and its own heater, as most thermoforming machines run.

Per zone z, with e = r - y and the steady-state feed-forward u_ff (the powers that hold the
reference map, from the steady-state solver; clipped to [0, p_max])::

    v = u_ff + Kp e + I,    u = clip(v, 0, p_max)
    I <- I + Ts (Kp / Ti) e     unless the loop is saturated and e pushes it further (clamping),
                                or |e| is outside the integral band (default 10 C)

(``anti_windup="back-calculation"``: I <- I + Ts (Kp / Ti) e + Ts (u - v) / Tt, Tt = Ti.) The
integrator does not wind up during the heat-up, when loops sit at a bound or far from the
reference for minutes; with the feed-forward carrying the operating point it only corrects
what the steady-state model misses.

Tuning (:func:`tune_pi`, docs/baselines.md): a step test on the plant around the reference's
operating point, a first-order-plus-dead-time fit per zone, and Skogestad's SIMC rule
(Kc = tau / (K (tau_c + theta)), Ti = min(tau, 4 (tau_c + theta)), tau_c = theta for "tight"
control), with the dead time increased by Ts/2 for the sample-and-hold.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.optimize import least_squares

from thermorust.config.plant import PlantConfig
from thermorust.control.estimation import MeasurementHold, missing
from thermorust.control.protocol import ControlStep, SignalSpec
from thermorust.plant.protocol import Capability, Plant
from thermorust.plant.simulated import steady_state

FloatArray = npt.NDArray[np.float64]
ANTI_WINDUP = ("clamping", "back-calculation")
# Integrate only within this band around the reference (docs/baselines.md): the feed-forward
# carries the heat-up; an integrator charged by its error overshoots far more (benchmarks/RESULTS.md).
DEFAULT_INTEGRAL_BAND_C = 10.0

PI_SIGNALS: Mapping[str, SignalSpec] = {
    "integrator_w": SignalSpec("heaters", "W", "integral term of each loop after anti-windup", "I{i}_w"),
    "feedforward_w": SignalSpec("heaters", "W", "steady-state feed-forward power of each loop", "ff{i}_w"),
    "saturated": SignalSpec("scalar", "1", "loops whose command is at a bound this step", "saturated", dtype="int"),
}


@dataclass(frozen=True)
class Fopdt:
    """y(t) = y0 + K du (1 - exp(-(t - theta) / tau)) for t >= theta (K in C/W, tau and theta in s)."""

    gain_c_per_w: float
    tau_s: float
    dead_time_s: float
    rmse_c: float


@dataclass(frozen=True)
class PiGains:
    """Per-loop gains: u = u_ff + kp (e + integral(e) / ti) (kp in W/C, ti in s)."""

    kp_w_per_c: tuple[float, ...]
    ti_s: tuple[float, ...]

    def __post_init__(self) -> None:
        kp, ti = np.asarray(self.kp_w_per_c, dtype=float), np.asarray(self.ti_s, dtype=float)
        if kp.shape != ti.shape or kp.ndim != 1 or kp.size == 0:
            raise ValueError(f"kp_w_per_c and ti_s must be equal-length lists, got {kp.shape} and {ti.shape}")
        if not (np.all(np.isfinite(kp)) and np.all(kp >= 0)):
            raise ValueError(f"kp_w_per_c = {kp.tolist()}: allowed finite values >= 0")
        if not (np.all(np.isfinite(ti)) and np.all(ti > 0)):
            raise ValueError(f"ti_s = {ti.tolist()}: allowed finite values > 0")

    def to_dict(self) -> dict[str, Any]:
        return {"kp_w_per_c": list(self.kp_w_per_c), "ti_s": list(self.ti_s)}


@dataclass(frozen=True)
class PiTuning:
    """What :func:`tune_pi` measured and concluded: one FOPDT fit and one gain pair per zone."""

    gains: PiGains
    fits: tuple[Fopdt, ...]
    base_w: tuple[float, ...]
    step_w: tuple[float, ...]
    rule: str

    def to_dict(self) -> dict[str, Any]:
        return {
            "rule": self.rule,
            **self.gains.to_dict(),
            "fits": [asdict(f) for f in self.fits],
            "base_w": list(self.base_w),
            "step_w": list(self.step_w),
        }


# ----------------------------------------------------------------------------- tuning
def fit_fopdt(time_s: npt.ArrayLike, y: npt.ArrayLike, du: float) -> Fopdt:
    """Least-squares FOPDT fit of a step response ``y`` (starting at rest at y[0]) to a step of
    ``du`` applied at t = 0."""
    t = np.asarray(time_s, dtype=np.float64)
    yy = np.asarray(y, dtype=np.float64) - float(np.asarray(y)[0])
    if t.shape != yy.shape or t.ndim != 1 or t.size < 5:
        raise ValueError(f"time_s and y must be 1-D of equal length >= 5, got {t.shape} and {yy.shape}")
    if not np.isfinite(du) or du == 0:
        raise ValueError(f"du = {du!r}: allowed a finite non-zero step")
    final = float(np.mean(yy[-max(3, t.size // 20) :]))
    k0 = final / du
    i63 = int(np.argmax(np.abs(yy) >= 0.63 * abs(final))) if final != 0 else t.size // 3
    tau0 = max(float(t[i63]), float(t[1] - t[0]))

    def model(p: FloatArray) -> FloatArray:
        k, tau, th = p
        return k * du * (1.0 - np.exp(-np.maximum(t - th, 0.0) / tau))

    span = float(t[-1] - t[0])
    res = least_squares(
        lambda p: model(p) - yy,
        x0=[k0, 0.8 * tau0, 0.2 * tau0],
        bounds=([-np.inf, 1e-3, 0.0], [np.inf, 10 * span, span]),
    )
    k, tau, th = (float(v) for v in res.x)
    return Fopdt(k, tau, th, float(np.sqrt(np.mean(res.fun**2))))


def simc_pi(fit: Fopdt, sample_time_s: float, tau_c_s: float | None = None) -> tuple[float, float]:
    """SIMC PI gains (kp, ti) for a FOPDT fit; dead time + Ts/2 for the sample-and-hold; tau_c
    defaults to that dead time ("tight" control)."""
    if fit.gain_c_per_w <= 0:
        raise ValueError(f"the step test gave a non-positive gain {fit.gain_c_per_w:g} C/W: the loop cannot be tuned")
    theta = fit.dead_time_s + 0.5 * sample_time_s
    tc = theta if tau_c_s is None else float(tau_c_s)
    kp = fit.tau_s / (fit.gain_c_per_w * (tc + theta))
    ti = min(fit.tau_s, 4.0 * (tc + theta))
    return kp, ti


def step_test(
    plant: Plant,
    base_w: npt.ArrayLike,
    step_w: npt.ArrayLike,
    *,
    settle_s: float,
    record_s: float,
    sample_time_s: float = 6.0,
) -> tuple[FloatArray, FloatArray]:
    """Hold ``base_w`` for ``settle_s``, then ``base_w + step_w`` for ``record_s``; returns the
    sample times after the step and the zone temperatures [N, Z] (row 0 = just before the step).
    Heaters end off (``plant.close()``) whatever happens."""
    base = np.asarray(base_w, dtype=np.float64)
    stepped = base + np.asarray(step_w, dtype=np.float64)
    n = int(round(record_s / sample_time_s))
    ys = []
    try:
        plant.reset()
        plant.apply(base)
        plant.advance(settle_s)
        plant.apply(stepped)
        for _ in range(n + 1):
            ys.append(np.asarray(plant.zone_temperatures(), dtype=np.float64))
            plant.advance(sample_time_s)
    finally:
        plant.close()
    return np.arange(n + 1, dtype=np.float64) * sample_time_s, np.asarray(ys, dtype=np.float64)


def tune_pi(
    plant: Plant,
    reference_c: npt.ArrayLike,
    feedforward_w: npt.ArrayLike,
    *,
    step_w: float = 50.0,
    settle_s: float = 3000.0,
    record_s: float = 1500.0,
    sample_time_s: float = 6.0,
    tau_c_s: float | None = None,
) -> PiTuning:
    """The documented tuning rule (docs/baselines.md): every heater at its feed-forward power
    (the reference's operating point) until settled, then all stepped together by ``step_w``
    (down where up would leave [0, p_max]); a FOPDT fit of each zone's response to its own
    heater's step (neighbours moving with it, as they do when every loop acts); SIMC gains."""
    z = plant.n_zones
    if plant.n_heaters != z:
        raise ValueError(
            f"decentralized PI pairs zone z with heater z; the plant has {z} zones and {plant.n_heaters} heaters"
        )
    base = np.clip(np.asarray(feedforward_w, dtype=np.float64), 0.0, plant.p_max_w)
    up = base + step_w <= plant.p_max_w
    du = np.where(up, step_w, -np.minimum(step_w, base))
    du = np.where(np.abs(du) < 1e-9, step_w, du)  # a heater at 0 steps up whatever
    t, y = step_test(plant, base, du, settle_s=settle_s, record_s=record_s, sample_time_s=sample_time_s)
    fits = tuple(fit_fopdt(t, y[:, i], float(du[i])) for i in range(z))
    kp, ti = zip(*(simc_pi(f, sample_time_s, tau_c_s) for f in fits), strict=True)
    rule = "SIMC on FOPDT per zone, tau_c = theta" if tau_c_s is None else f"SIMC on FOPDT, tau_c = {tau_c_s:g} s"
    return PiTuning(PiGains(tuple(kp), tuple(ti)), fits, tuple(base.tolist()), tuple(du.tolist()), rule)


def steady_state_feedforward(config: PlantConfig) -> Callable[[FloatArray], FloatArray]:
    """u_ff(r): the steady-state solver's powers holding map r, clipped to [0, p_max]."""
    p_max = config.heaters.p_max_w

    def ff(reference_c: FloatArray) -> FloatArray:
        return np.clip(np.asarray(steady_state(config, reference_c)["powers_w"], dtype=np.float64), 0.0, p_max)

    return ff


# ----------------------------------------------------------------------------- controller
class PiController:
    """Decentralized PI with back-calculation anti-windup and steady-state feed-forward."""

    def __init__(
        self,
        gains: PiGains,
        *,
        p_max_w: float,
        feedforward: Callable[[FloatArray], FloatArray] | None = None,
        sample_time_s: float = 6.0,
        tracking_time_s: tuple[float, ...] | None = None,
        tuning: PiTuning | None = None,
        anti_windup: str = "clamping",
        integral_band_c: float | None = DEFAULT_INTEGRAL_BAND_C,
        reference_c: npt.ArrayLike | None = None,
        max_missing_frames: int = 3,
    ) -> None:
        self._hold = MeasurementHold(max_missing_frames)
        if integral_band_c is not None and not (np.isfinite(integral_band_c) and integral_band_c > 0):
            raise ValueError(f"integral_band_c = {integral_band_c!r}: allowed None or a finite number > 0")
        self._band = integral_band_c
        if anti_windup not in ANTI_WINDUP:
            raise ValueError(f"anti_windup = {anti_windup!r}; allowed: {ANTI_WINDUP}")
        self._anti_windup = anti_windup
        if not (np.isfinite(p_max_w) and p_max_w > 0):
            raise ValueError(f"p_max_w = {p_max_w!r}: allowed a finite number > 0")
        if not (np.isfinite(sample_time_s) and sample_time_s > 0):
            raise ValueError(f"sample_time_s = {sample_time_s!r}: allowed a finite number > 0")
        self.gains = gains
        self._kp = np.asarray(gains.kp_w_per_c, dtype=np.float64)
        self._ti = np.asarray(gains.ti_s, dtype=np.float64)
        tt = self._ti if tracking_time_s is None else np.asarray(tracking_time_s, dtype=np.float64)
        if tt.shape != self._ti.shape or not np.all(tt > 0):
            raise ValueError(f"tracking_time_s = {tracking_time_s!r}: allowed one value > 0 per loop")
        self._tt = tt
        self.n_zones = self.n_heaters = self._kp.size
        self._p_max = float(p_max_w)
        self._ts = float(sample_time_s)
        self._ff = feedforward
        self.tuning = tuning
        self.reset(np.zeros(self.n_zones))
        self._ff_ref: FloatArray | None = None
        self._ff_val = np.zeros(self.n_zones)
        if reference_c is not None and feedforward is not None:
            self._feedforward(np.asarray(reference_c, dtype=np.float64))  # solve now, not in the first step

    @classmethod
    def for_plant(
        cls,
        plant: Plant,
        gains: PiGains,
        *,
        sample_time_s: float = 6.0,
        tuning: PiTuning | None = None,
        anti_windup: str = "clamping",
        integral_band_c: float | None = DEFAULT_INTEGRAL_BAND_C,
        reference_c: npt.ArrayLike | None = None,
        model_config: PlantConfig | None = None,
    ) -> PiController:
        """Feed-forward from ``model_config`` (what the engineer believes the plant is) or, by
        default, the plant's configuration (none for a plant that gives none)."""
        conf = plant.configuration()
        ff: Callable[[FloatArray], FloatArray] | None
        if model_config is not None:
            ff = steady_state_feedforward(model_config)
        else:
            ff = steady_state_feedforward(PlantConfig.from_dict(conf)) if conf else None
        return cls(
            gains,
            p_max_w=plant.p_max_w,
            feedforward=ff,
            sample_time_s=sample_time_s,
            tuning=tuning,
            anti_windup=anti_windup,
            integral_band_c=integral_band_c,
            reference_c=reference_c,
        )

    @property
    def p_max_w(self) -> float:
        return self._p_max

    @property
    def sample_time_s(self) -> float:
        return self._ts  # the discrete integrator and anti-windup assume this period

    @property
    def requires(self) -> frozenset[Capability]:
        return frozenset()

    @property
    def signals(self) -> Mapping[str, SignalSpec]:
        return PI_SIGNALS

    def describe(self) -> dict[str, Any]:
        return {
            "controller": "pi",
            "anti_windup": self._anti_windup,
            "integral_band_c": self._band,
            "tracking_time_s": self._tt.tolist(),
            "feedforward": "steady-state solver" if self._ff is not None else "none",
            **self.gains.to_dict(),
            "tuning": None if self.tuning is None else self.tuning.to_dict(),
            "p_max_w": self._p_max,
        }

    def reset(self, y0: npt.ArrayLike) -> None:
        a = np.asarray(y0, dtype=np.float64)
        if a.shape != (self.n_zones,):
            raise ValueError(f"zone temperatures must have shape ({self.n_zones},), got {a.shape}")
        self._i = np.zeros(self.n_zones)
        self._u = np.zeros(self.n_zones)
        self._hold.reset()

    def _feedforward(self, r: FloatArray) -> FloatArray:
        if self._ff is None:
            return self._ff_val
        if self._ff_ref is None or not np.array_equal(r, self._ff_ref):
            self._ff_val = np.asarray(self._ff(r), dtype=np.float64)  # solved once per reference map
            self._ff_ref = r.copy()
        return self._ff_val

    def step(self, y: npt.ArrayLike, reference: npt.ArrayLike) -> ControlStep:
        t0 = time.perf_counter()
        yy = np.asarray(y, dtype=np.float64)
        r = np.asarray(reference, dtype=np.float64)
        if missing(yy):  # a refused frame: hold the input, no integration (SafeStop past the limit)
            self._hold.bridge(self._u)
            ff = self._feedforward(r)
            signals: dict[str, float | int | FloatArray] = {
                "integrator_w": self._i.copy(),
                "feedforward_w": ff.copy(),
                "saturated": 0,
            }
            return ControlStep(u=self._u.copy(), status="held: no valid frame", signals=signals)
        self._hold.measured()
        if yy.shape != (self.n_zones,) or not np.all(np.isfinite(yy)):
            raise ValueError(f"zone temperatures must be {self.n_zones} finite values, got {yy.tolist()}")
        if r.shape != (self.n_zones,) or not np.all(np.isfinite(r)):
            raise ValueError(f"reference must be {self.n_zones} finite values, got {r.tolist()}")
        ff = self._feedforward(r)
        e = r - yy
        v = ff + self._kp * e + self._i
        u = np.clip(v, 0.0, self._p_max)
        if self._anti_windup == "clamping":
            # integrate only where that does not push a saturated loop further past its bound
            pushing = ((v > self._p_max) & (e > 0)) | ((v < 0.0) & (e < 0))
            if self._band is not None:
                pushing |= np.abs(e) > self._band
            self._i = self._i + np.where(pushing, 0.0, self._ts * self._kp / self._ti * e)
        else:
            self._i = self._i + self._ts * (self._kp / self._ti * e + (u - v) / self._tt)
        sat = int(np.count_nonzero((u <= 0.0) | (u >= self._p_max)))
        self._u = u
        return ControlStep(
            u=u,
            step_time_s=time.perf_counter() - t0,
            signals={"integrator_w": self._i.copy(), "feedforward_w": ff.copy(), "saturated": sat},
        )
