"""A known nonlinear MIMO NARX system (3 zones, 3 heaters) for the NARX tests.

T(t) = T(t-1) + 0.5 (T(t-1) - T(t-2)) + b W g(u(t-1)) - kappa ((T(t-1) + 273.15)^4 - T_amb_K^4)
with g(u) = 500 (u / 500)^0.7 (saturating heater), W a coupling matrix (neighbouring zones see
each other's heaters): radiative loss and heater curve make it nonlinear, second order in T.
"""

from __future__ import annotations

import numpy as np

from thermorust.identification.dataset import Dataset
from thermorust.identification.excitation import prbs_staircase

W = np.array([[1.0, 0.35, 0.05], [0.3, 1.0, 0.3], [0.05, 0.35, 1.0]])
B_DRIVE = 0.0018
KAPPA = 3.4e-11
T_AMB = 21.0


def true_step(y1: np.ndarray, y2: np.ndarray, u1: np.ndarray) -> np.ndarray:
    g = 500.0 * (np.clip(u1, 0.0, None) / 500.0) ** 0.7
    loss = KAPPA * ((y1 + 273.15) ** 4 - (T_AMB + 273.15) ** 4)
    return y1 + 0.5 * (y1 - y2) + B_DRIVE * g @ W.T - loss


def simulate(u: np.ndarray, noise: float = 0.0, seed: int = 1) -> np.ndarray:
    n = u.shape[0]
    y = np.empty((n, 3))
    y[0] = y[1] = T_AMB
    for k in range(2, n):
        y[k] = true_step(y[k - 1], y[k - 2], u[k - 1])
    if noise:
        y = y + np.random.default_rng(seed).normal(0.0, noise, y.shape)
    return y


def make_dataset(n_stage: int = 300, seed: int = 3, noise: float = 0.02, hold_samples: int = 8) -> Dataset:
    ex = prbs_staircase(3, stage_minutes=n_stage * 6.0 / 60.0, min_hold_s=6.0 * hold_samples, seed=seed)
    y = simulate(ex.powers_w, noise=noise, seed=seed + 100)
    return Dataset(ex.powers_w, y, 6.0, "{}", seed, -1, ex.to_json())


# A known linear ARX system (2 zones, 2 heaters, lags 2/2) for exact-recovery tests.
A1 = np.array([[1.2, 0.05], [0.04, 1.15]])
A2 = np.array([[-0.3, 0.0], [0.0, -0.25]])
B1 = np.array([[0.004, 0.001], [0.0015, 0.005]])
B2 = np.array([[0.002, 0.0], [0.0, 0.001]])
C0 = np.array([2.1, 2.0])


def linear_step(y1: np.ndarray, y2: np.ndarray, u1: np.ndarray, u2: np.ndarray) -> np.ndarray:
    return A1 @ y1 + A2 @ y2 + B1 @ u1 + B2 @ u2 + C0


def linear_dataset(n: int = 1500, seed: int = 0, y0: float = 21.0) -> Dataset:
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.uniform(0, 500, size=(-(-n // 5), 2)), 5, axis=0)[:n]
    y = np.empty((n, 2))
    y[0] = y[1] = y0
    for k in range(2, n):
        y[k] = linear_step(y[k - 1], y[k - 2], u[k - 1], u[k - 2])
    return Dataset(u, y, 6.0)
