"""Closed-loop test harness: a known linear ARX system, its exact fit, and a Plant on top of it.

The fitted model comes from a noise-free linear ARX system, so the linear fit is exact to
rounding; :class:`ModelPlant` advances that model itself (plant == model), optionally with an
output bias. Shared by the loop tests (a plain module, imported, not a test module).
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np

from thermorust.identification.dataset import Dataset
from thermorust.identification.excitation import prbs_staircase
from thermorust.identification.narx import FitOptions, fit_narx
from thermorust.plant.protocol import PlantBase

Z = 3
A1, A2 = 1.3, -0.32  # poles 0.97 and 0.33: a 200 s time constant at 6 s
G = 0.012 * np.array([[1.0, 0.3, 0.05], [0.3, 1.0, 0.3], [0.05, 0.3, 1.0]])
C0 = (1 - A1 - A2) * 21.0  # rest at 21 C with heaters off
REF = np.array([150.0, 120.0, 100.0])


def arx_step(y1: np.ndarray, y2: np.ndarray, u1: np.ndarray) -> np.ndarray:
    return A1 * y1 + A2 * y2 + G @ u1 + C0


@functools.lru_cache(maxsize=1)
def fit_linear_model() -> Any:
    ex = prbs_staircase(Z, stage_minutes=30.0, min_hold_s=36.0, seed=1)
    u = ex.powers_w
    y = np.empty((u.shape[0], Z))
    y[0] = y[1] = 21.0
    for k in range(2, u.shape[0]):
        y[k] = arx_step(y[k - 1], y[k - 2], u[k - 1])
    return fit_narx(Dataset(u, y, 6.0), FitOptions(nonlinear=False, train_fraction=1.0))


class ModelPlant(PlantBase):
    """Plant protocol on top of a NARX model: T(t+1) = F(X_{t+1}) + bias (whole samples only)."""

    def __init__(self, model: Any, bias: np.ndarray | None = None, ts: float = 6.0) -> None:
        self.model, self.ts = model, ts
        self.bias = np.zeros(model.n_zones) if bias is None else bias
        self.applied: list[np.ndarray] = []
        self.closed = 0
        self.reset()

    n_heaters = property(lambda self: self.model.n_heaters)
    n_zones = property(lambda self: self.model.n_zones)
    p_max_w = property(lambda self: 500.0)
    kelvin_per_count = 0.04
    time_s = property(lambda self: self._t)

    def reset(self) -> None:
        m = self.model
        self._y = [np.full(m.n_zones, 21.0)] * m.output_lags
        self._u = [np.zeros(m.n_heaters)] * m.input_lags
        self._cmd = np.zeros(m.n_heaters)
        self._t = 0.0
        self._pending = 0.0

    def apply(self, powers_w: Any) -> None:
        """Validated as the Plant protocol asks (shape, finite, 0..p_max_w), with ValueError."""
        p = np.asarray(powers_w, dtype=float)
        if p.shape != (self.n_heaters,):
            raise ValueError(f"invalid powers_w: shape {p.shape}, expected ({self.n_heaters},)")
        bad = np.flatnonzero(~(np.isfinite(p) & (p >= 0.0) & (p <= self.p_max_w)))
        if bad.size:
            i = int(bad[0])
            raise ValueError(f"invalid powers_w[{i}] = {p[i]}: allowed finite value in [0, {self.p_max_w:g}] W")
        self._cmd = p.copy()
        self.applied.append(self._cmd)

    def advance(self, seconds: float) -> None:
        self._pending += seconds
        self._t += seconds
        while self._pending >= self.ts - 1e-9:
            self._pending -= self.ts
            self._u = [self._cmd] + self._u[:-1]
            x = self.model.regressor(np.array(self._y[::-1]), np.array(self._u[::-1]))
            self._y = [self.model.predict(x) + self.bias] + self._y[:-1]

    def zone_temperatures(self) -> np.ndarray:
        return self._y[0].copy()

    def read_frame(self) -> np.ndarray:
        return np.round((np.tile(self._y[0], (4, 1)) + 273.15) / 0.04).astype(np.uint16)

    def close(self) -> None:
        self._cmd = np.zeros(self.n_heaters)
        self.applied.append(self._cmd)
        self.closed += 1
