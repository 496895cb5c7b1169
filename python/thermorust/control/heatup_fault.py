"""Heater faults in the heat-up from cold, from a physics model of the configured plant.

The NARX model's per-heater error in the saturated heat-up is as large as a 15 % loss (it does
not represent the elements' warm-up; benchmarks/RESULTS.md section 15), so its residuals cannot
flag a weak heater there. The zone-lumped physics model of the adaptive MPC
(:class:`~thermorust.control.mpc.physics_model.ZoneLumpedModel`: one temperature per zone and per
heater, view factors and heater dynamics from the :class:`PlantConfig`) does represent it, and
from a known start it predicts the heat-up in open loop from the commands alone.

Heater j delivering a fraction f_j of its command: with x = [T_z, theta_h] (K) and
dx/dt = F(x, f * u), the open-loop prediction with f = 1 from the start, x_bar(t), and its
sensitivities S(t) = dx/df (forward sensitivity equations; each sample the model's zero-order-hold
discretization at the sample's midpoint, A, B, e)

    x_bar+ = A x_bar + B u + e,        S+ = A S + B diag(u),

give the zone residual e(t) = y(t) - C x_bar(t) ~ -C S(t) L + model error, L_j = 1 - f_j. Over
every measured sample since the start, with G = sum S_y^T S_y and b = -sum S_y^T e, a
generalized likelihood ratio test of one heater's loss theta_j beside nuisance directions N (a
loss common to the whole bank, which absorbs the configuration's gain errors: absorptivity,
emissivity, supply voltage; and any heater already flagged):

    theta_j = b'_j / g'_j,   drop_j = b'_j^2 / g'_j,
    g'_j = G_jj - G_jN (N^T G N)^-1 G_Nj,   b'_j = b_j - G_jN (N^T G N)^-1 N^T b.

The heater with the largest drop is flagged when its theta_j exceeds ``threshold`` and its drop
is at least ``min_explained`` of the residual sum of squares the nuisance fit leaves (a single
heater's loss explains the residual: 0.92-0.99 for the shipped faults), in ``confirm`` consecutive
samples. Each heater is judged only once a full loss of it would move the zone it heats most
by ``min_share_c`` (about 50 s from cold at p_max), and the test ends
after ``end_s``: the open-loop prediction is not corrected by the measurements, so its error
grows with time (and the bank leaves saturation).

When it applies: a run that starts from rest (zero power before the start, heaters at the
configured ambient), on a plant whose configuration (``Plant.configuration()``) is known. The
configuration's error sets the smallest loss it flags: a gain error common to the bank goes into
the common loss, and a run whose common loss exceeds ``max_common`` is not judged (the
configuration does not describe this plant); a gap 2 cm off the configured one gives a healthy
heater theta up to 0.07 by 150 s (RESULTS.md section 15, session (e)), below the default 0.1. A
plant the lumped model does not describe at all (the lab-like plant's oblique camera sees the
bank's reflection; residuals of several C: a common loss of -0.25 to -1.35, a single heater
explaining 12-17 %) fails both checks and is not judged.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt

from thermorust.config.plant import PlantConfig
from thermorust.control.fault_detection import single_heater_glr
from thermorust.control.mpc.physics_model import KELVIN, ZoneLumpedModel

FloatArray = npt.NDArray[np.float64]


def _positive(name: str, v: Any, *, below_one: bool = False) -> float:
    ok = not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v) and v > 0
    if ok and below_one:
        ok = v < 1.0
    if not ok:
        allowed = "a number in (0, 1)" if below_one else "a finite number > 0"
        raise ValueError(f"{name} = {v!r}: allowed {allowed}")
    return float(v)


class HeatupFaultTest:
    """Per-heater delivered fractions in the heat-up from cold, on the physics model of ``config``."""

    def __init__(
        self,
        config: PlantConfig,
        *,
        sample_time_s: float = 6.0,
        threshold: float = 0.1,
        confirm: int = 3,
        end_s: float = 150.0,
        min_share_c: float = 2.0,
        max_common: float = 0.2,
        min_explained: float = 0.5,
    ) -> None:
        if not isinstance(config, PlantConfig):
            raise ValueError(f"config must be a PlantConfig, got {type(config).__name__}")
        self.ts = _positive("sample_time_s", sample_time_s)
        self.threshold = _positive("threshold", threshold, below_one=True)
        if isinstance(confirm, bool) or not isinstance(confirm, int) or confirm < 1:
            raise ValueError(f"confirm = {confirm!r}: allowed an integer >= 1")
        self.confirm = confirm
        self.end_s = _positive("end_s", end_s)
        self.min_share_c = _positive("min_share_c", min_share_c)
        self.max_common = _positive("max_common", max_common, below_one=True)
        self.min_explained = _positive("min_explained", min_explained, below_one=True)
        m = ZoneLumpedModel(config)
        z, h = m.n_zones, m.n_heaters
        hc = config.heaters
        # the configured per-heater spread, as the simulator applies it (crates/sheet_sim model)
        ef = np.asarray(hc.emissivity_factor or [1.0] * h, dtype=np.float64)
        lf = np.asarray(hc.loss_factor or [1.0] * h, dtype=np.float64)
        m.g = m.g * ef[None, :]
        m.gs = m.g.sum(axis=1)
        # per-heater loss coefficients: the model's equations broadcast over arrays
        m.a_h, m.b_h = m.a_h * lf, m.b_h * lf  # type: ignore[assignment]  # float in ZoneLumpedModel
        self._pf = np.asarray(hc.power_factor or [1.0] * h, dtype=np.float64)
        self.model = m
        self.n_zones, self.n_heaters = z, h
        self.ambient_c = float(config.environment.ambient_c)
        self.active = False
        self.reason = "not reset"
        self.flagged: frozenset[int] = frozenset()
        self.loss = np.zeros(h)
        self.common = 0.0
        self.time_s = 0.0

    def reset(self, y0: npt.ArrayLike, u0: npt.ArrayLike | None = None, heater_c0: npt.ArrayLike | None = None) -> None:
        """Start of a run: zone temperatures y0 (C), the power held before it (default 0) and, if
        known, the heater temperatures (C; default: the configured ambient, which needs u0 = 0)."""
        z, h = self.n_zones, self.n_heaters
        y0 = np.asarray(y0, dtype=np.float64)
        if y0.shape != (z,):
            raise ValueError(f"y0 has shape {y0.shape}; expected ({z},)")
        u0a = np.zeros(h) if u0 is None else np.asarray(u0, dtype=np.float64)
        if u0a.shape != (h,):
            raise ValueError(f"u0 has shape {u0a.shape}; expected ({h},)")
        self.flagged = frozenset()
        self.loss = np.zeros(h)
        self.common = 0.0
        self.time_s = 0.0
        self._g = np.zeros((h, h))
        self._b = np.zeros(h)
        self._ee = 0.0  # sum |e|^2
        self.explained = 0.0  # the best heater's share of the residual the nuisance fit leaves
        self._seen = np.zeros(h)  # largest zone sensitivity so far per heater [C per unit loss]
        self._above = 0
        self._best = -1
        self._latched: dict[int, float] = {}
        if heater_c0 is None and np.any(u0a != 0.0):
            self.active, self.reason = False, "the run does not start from rest (heater temperatures unknown)"
            return
        th0 = np.full(h, self.ambient_c) if heater_c0 is None else np.asarray(heater_c0, dtype=np.float64)
        if th0.shape != (h,):
            raise ValueError(f"heater_c0 has shape {th0.shape}; expected ({h},)")
        if not (np.all(np.isfinite(y0)) and np.all(np.isfinite(th0))):
            self.active, self.reason = False, "no valid start measurement"
            return
        self._x = np.concatenate([y0, th0]) + KELVIN
        self._s = np.zeros((z + h, h))
        self.active, self.reason = True, "heat-up"

    def update(
        self, y: npt.ArrayLike, u_applied_last: npt.ArrayLike, known: frozenset[int] = frozenset()
    ) -> frozenset[int]:
        """One sample: the measured zone temperatures (all NaN: no frame) and the command applied
        over the previous sample; ``known`` are heaters flagged elsewhere (nuisance directions
        here). Returns the heaters newly flagged by this test."""
        if not self.active:
            return frozenset()
        z, h = self.n_zones, self.n_heaters
        y = np.asarray(y, dtype=np.float64)
        u = np.asarray(u_applied_last, dtype=np.float64)
        if y.shape != (z,) or u.shape != (h,):
            raise ValueError(f"y {y.shape} / u {u.shape}: expected ({z},) / ({h},)")
        self.time_s += self.ts
        if self.time_s > self.end_s + 1e-9:
            self.active, self.reason = False, f"ended at {self.end_s:g} s"
            return frozenset()
        p = self._pf * u  # heat received by the elements, per the configuration
        # linearized at the sample's midpoint (an Euler half step): from cold the elements warm by
        # ~18 K in a sample, and the start point's Jacobian would under-predict S by ~2 % in 20 samples
        mid = self._x + 0.5 * self.ts * self.model.derivative(self._x, p)
        d = self.model.discretize(mid, p, self.ts)
        self._x = d.A @ self._x + d.B @ p + d.e
        self._s = d.A @ self._s + d.B * p[None, :]
        if not np.all(np.isfinite(y)):  # a missing frame: predict on, judge nothing
            return frozenset()
        e = y - (self._x[:z] - KELVIN)
        sy = self._s[:z]
        self._g += sy.T @ sy
        self._b -= sy.T @ e
        self._ee += float(e @ e)
        np.maximum(self._seen, np.abs(sy).max(axis=0), out=self._seen)
        self.flagged = self.flagged | (known & set(range(h)))
        return self._test()

    def _test(self) -> frozenset[int]:
        h = self.n_heaters
        g, b = self._g, self._b
        g11 = float(g.sum())
        if g11 <= 0.0:
            return frozenset()
        self.common = float(b.sum()) / g11
        if abs(self.common) > self.max_common:  # the configuration does not describe this plant
            self._above = 0
            return frozenset()
        flagged = sorted(self.flagged)
        mask = np.zeros(h, dtype=bool)
        mask[flagged] = True
        gj, bj, fit, tiny = single_heater_glr(g, b, mask)
        rss = self._ee - fit  # left after the nuisance fit
        cand = self._seen >= self.min_share_c
        cand[flagged] = False
        cand &= gj > tiny
        theta = np.zeros(h)
        theta[cand] = bj[cand] / gj[cand]
        for j, v in self._latched.items():  # a flag keeps the estimate that raised it
            theta[j] = v
        self.loss = theta
        if not cand.any():
            self._above = 0
            return frozenset()
        drop = np.where(cand, bj * theta, -np.inf)
        best = int(np.argmax(drop))
        self.explained = float(drop[best]) / rss if rss > 0.0 else 0.0
        # one heater's loss must explain most of the residual: a model that does not describe
        # the plant leaves a residual no single heater explains (the lab-like plant: 12-17 %)
        if theta[best] > self.threshold and self.explained >= self.min_explained:
            self._above = self._above + 1 if best == self._best else 1
        else:
            self._above = 0
        self._best = best
        if self._above >= self.confirm:
            self._above = 0
            self.flagged = self.flagged | {best}
            self._latched[best] = float(theta[best])
            return frozenset({best})
        return frozenset()
