"""Residual-based detection of heaters that do not act as commanded.

A heater that delivers only (1 - L_j) of its command makes the plant fall behind what the model
predicts from the *commanded* inputs. One-step residuals hide this (the measured history absorbs
each sample's small deficit), so the test uses ``horizon``-step open-loop residuals: from the
temperatures measured ``horizon`` samples ago and the commands since, the model predicts today's
zone temperatures y_hat(t), and e(t) = y(t) - y_hat(t). The sensitivity of that prediction to
heater j's effectiveness (every command of heater j the regressors hold, its input lags and
heater-filter states, scaled together) is s_j(t), so that

    e(t) ~ -sum_j L_j s_j(t) + model error.

Incremental and cheap: ``horizon`` open-loop chains are open at any time, one started at each
measured sample. A sample costs one model evaluation and one Jacobian, both at the measured
regressor X_t: a chain's deviation from the measurement and its sensitivities propagate through
that linearization,

    eps(t) = J_y(X_t) [eps(t-1), ..., eps(t-na)] + r(t),        r(t) = y(t) - F(X_t),
    s(t)   = J_y(X_t) [s(t-1), ..., s(t-na)] + D(t),            D_j = dF/dX . (heater j's inputs in X_t),

from zero at the chain's start (it starts on measured outputs), so no chain is re-simulated and
the cost does not grow with the number of heaters' counterfactuals.

Over a sliding ``window`` of completed chains the losses of all heaters are fitted jointly by
least squares, min_L sum_t |e(t) + S(t) L|^2 with a small ridge (neighbouring heaters' shares
overlap; fitted one at a time, an error of the whole bank would be counted once per heater).

Common mode against deviation: plant-model mismatch (convection, gap, absorptivity, and above
all the heat-up from cold, where the elements are still warming and every heater delivers far
less than the model expects) affects all heaters alike; a fault affects one heater against the
rest. With c = median of the testable heaters' losses (the bank's common loss), heater j's
deviation is taken relative to what the bank delivers,

    rho_j = (L_j - c) / (1 - c),

and no test runs while the bank delivers less than ``min_delivered`` of the model's expectation
(1 - c < min_delivered: the first minute or two from cold, when even a healthy element radiates
little and a dead one cannot be told from it). A heater is flagged when both L_j and rho_j exceed
``threshold`` for ``confirm`` consecutive windows, and only while its share is worth testing (rms
of s_j over the window, in the zone it heats most, at least ``min_share_c``). A flag is latched
for the run, as a protection relay's. A sample without a valid frame closes every open chain (no
residual crosses a bridge). A loss common to all heaters (a supply voltage drop) is by
construction indistinguishable from model error here, and so is a model whose own gain for one
heater is wrong: that sets the smallest loss the test can flag (benchmarks/RESULTS.md section 15).
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


class HeaterFaultDetector:
    def __init__(
        self,
        narx: Any,
        n_zones: int,
        n_heaters: int,
        output_lags: int,
        input_lags: int,
        *,
        threshold: float = 0.8,
        horizon: int = 8,
        window: int = 4,
        confirm: int = 3,
        min_share_c: float = 0.3,
        min_delivered: float = 0.45,
        ridge: float = 0.05,
        filter_poles: npt.ArrayLike = (),
    ) -> None:
        for name, v in (
            ("n_zones", n_zones),
            ("n_heaters", n_heaters),
            ("output_lags", output_lags),
            ("input_lags", input_lags),
            ("horizon", horizon),
            ("window", window),
            ("confirm", confirm),
        ):
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} = {v!r} must be an integer >= 1")
        if not 0.0 < threshold < 1.0:
            raise ValueError(f"threshold = {threshold!r} must be in (0, 1)")
        if not 0.0 < min_delivered <= 1.0:
            raise ValueError(f"min_delivered = {min_delivered!r} must be in (0, 1]")
        if not min_share_c > 0.0:
            raise ValueError(f"min_share_c = {min_share_c!r} must be > 0")
        if not ridge >= 0.0:
            raise ValueError(f"ridge = {ridge!r} must be >= 0")
        self.narx = narx
        self.n_zones, self.n_heaters, self.na, self.nb = n_zones, n_heaters, output_lags, input_lags
        self.threshold, self.horizon, self.window, self.confirm = threshold, horizon, window, confirm
        self.min_share_c, self.min_delivered, self.ridge = min_share_c, min_delivered, ridge
        self._poles = np.asarray(filter_poles, dtype=np.float64).ravel()
        self._nf = int(self._poles.size)
        z, h = n_zones, n_heaters
        self.loss = np.zeros(h)  # estimated lost fraction of each heater's command
        self.deviation = np.zeros(h)  # rho: loss above the bank's, relative to what the bank delivers
        self.flagged: frozenset[int] = frozenset()
        self.tests = 0
        self._ready = False
        self._ym = np.zeros((self.na, z))  # measured y(t-1), ..., y(t-na) (newest first)
        self._um = np.zeros((self.nb, h))  # u(t-1), ..., u(t-nb)
        self._wm = np.zeros((self._nf, h))  # heater-filter states w(t-1), filter-major
        self._valid = 0  # consecutive measured samples (a chain starts on na of them)
        self._eps = np.zeros((horizon, self.na, z))  # open chains: deviation lags
        self._sens = np.zeros((horizon, self.na, z, h))  # and sensitivity lags
        self._age = np.full(horizon, -1)  # steps taken; -1: slot closed
        self._slot = 0
        self._win: deque[tuple[FloatArray, FloatArray, FloatArray]] = deque(maxlen=window)
        self._sums: list[FloatArray] = []  # the window's sums of the entries above
        self._above = np.zeros(h, dtype=int)

    def reset(self, y0: npt.ArrayLike, u0: npt.ArrayLike | None = None) -> None:
        """The plant at rest: past outputs y0, past inputs u0 (default 0), as the controller's."""
        y0 = np.asarray(y0, dtype=np.float64)
        u0 = np.zeros(self.n_heaters) if u0 is None else np.asarray(u0, dtype=np.float64)
        if y0.shape != (self.n_zones,) or u0.shape != (self.n_heaters,):
            raise ValueError(f"y0 {y0.shape} / u0 {u0.shape}: expected ({self.n_zones},) / ({self.n_heaters},)")
        self._ym[:] = y0
        self._um[:] = u0
        self._wm[:] = u0  # u0 held for ever
        self._valid = self.na if np.all(np.isfinite(y0)) else 0
        self._age[:] = -1
        self._slot = 0
        self._win.clear()
        self._sums = []
        self._above[:] = 0
        self.loss = np.zeros(self.n_heaters)
        self.deviation = np.zeros(self.n_heaters)
        self.flagged = frozenset()
        self.tests = 0
        self._ready = True

    def update(self, y: npt.ArrayLike, u_applied_last: npt.ArrayLike) -> frozenset[int]:
        """One sample: this sample's measured zone temperatures (all NaN if none) and the input
        applied over the previous sample. Returns the heaters newly flagged."""
        y = np.asarray(y, dtype=np.float64)
        u = np.asarray(u_applied_last, dtype=np.float64)
        if y.shape != (self.n_zones,) or u.shape != (self.n_heaters,):
            raise ValueError(f"y {y.shape} / u {u.shape}: expected ({self.n_zones},) / ({self.n_heaters},)")
        if not self._ready:
            raise RuntimeError("HeaterFaultDetector.update before reset")
        # X_t, the regressor that predicts y(t): measured outputs, inputs up to u(t-1)
        self._um[1:] = self._um[:-1].copy()
        self._um[0] = u
        if self._nf:
            self._wm = self._poles[:, None] * self._wm + (1.0 - self._poles[:, None]) * u[None, :]
        x_t = np.concatenate([self._ym.ravel(), self._um.ravel(), self._wm.ravel()])
        f = np.asarray(self.narx.evaluate(x_t), dtype=np.float64)
        new: frozenset[int] = frozenset()
        if np.all(np.isfinite(y)):
            self._valid += 1
            new = self._advance(x_t, y - f)
            y_hist = y
        else:
            self._age[:] = -1  # no residual crosses a bridged sample
            self._valid = 0
            y_hist = f  # keeps the regressor defined; no chain starts on it
        self._ym[1:] = self._ym[:-1].copy()
        self._ym[0] = y_hist
        if self._valid >= self.na:  # open a chain at t: it predicts y(t+1) from measured outputs
            self._eps[self._slot] = 0.0
            self._sens[self._slot] = 0.0
            self._age[self._slot] = 0
        self._slot = (self._slot + 1) % self.horizon
        return new

    def _advance(self, x_t: FloatArray, r: FloatArray) -> frozenset[int]:
        """Step every open chain to y(t) with the residual r = y(t) - F(X_t); test the one that
        completes its horizon. Closed slots are stepped too (cheaper than selecting the open
        ones); they are zeroed when they open."""
        z, h, na, nb = self.n_zones, self.n_heaters, self.na, self.nb
        if not np.any(self._age >= 0):
            return frozenset()
        jac = np.asarray(self.narx.jacobian(x_t), dtype=np.float64)
        jy = jac[:, : z * na]
        # dF/d(effectiveness of heater j): the Jacobian times heater j's inputs held in X_t
        d = (jac[:, z * na : z * na + h * nb].reshape(z, nb, h) * self._um[None]).sum(axis=1)
        if self._nf:
            d += (jac[:, z * na + h * nb :].reshape(z, self._nf, h) * self._wm[None]).sum(axis=1)
        eps_new = self._eps.reshape(self.horizon, na * z) @ jy.T + r[None, :]
        sens_new = np.matmul(jy, self._sens.reshape(self.horizon, na * z, h)) + d[None]
        if na > 1:
            self._eps[:, 1:] = self._eps[:, :-1].copy()
            self._sens[:, 1:] = self._sens[:, :-1].copy()
        self._eps[:, 0] = eps_new
        self._sens[:, 0] = sens_new
        self._age[self._age >= 0] += 1
        done = np.flatnonzero(self._age >= self.horizon)
        if done.size == 0:
            return frozenset()
        c = int(done[0])  # only one: the chain opened ``horizon`` samples ago
        self._age[c] = -1
        return self._test(self._eps[c, 0].copy(), self._sens[c, 0].copy())

    def _test(self, e: FloatArray, s: FloatArray) -> frozenset[int]:
        """A completed chain's residual e [Z] and sensitivities s [Z, H]: refit and test."""
        h = self.n_heaters
        self.tests += 1
        # per chain only its normal-equation terms and squared shares, summed over the window
        entry = (s.T @ s, s.T @ e, s * s)
        if len(self._win) == self.window:
            old = self._win[0]
            self._sums = [a + b - c for a, b, c in zip(self._sums, entry, old, strict=True)]
        else:
            self._sums = [a + b for a, b in zip(self._sums, entry, strict=True)] if self._win else list(entry)
        self._win.append(entry)
        if len(self._win) < self.window:
            return frozenset()
        ata_all, atb_all, ss2 = self._sums
        # rms share over the window, in the zone the heater heats most
        testable = ss2.max(axis=0) >= self.window * self.min_share_c**2
        cols = np.flatnonzero(testable)
        loss = np.zeros(h)
        if cols.size:
            ata = ata_all.copy() if cols.size == h else ata_all[np.ix_(cols, cols)]
            ata.flat[:: cols.size + 1] += self.ridge * float(np.trace(ata)) / cols.size  # overlapping shares
            loss[cols] = np.linalg.solve(ata, -atb_all[cols])
        held = sorted(self.flagged)  # latched with the estimate that raised it (it may be held at zero now)
        loss[held] = self.loss[held]
        self.loss = loss
        self.deviation = np.zeros(h)
        common = _median(loss[cols]) if cols.size else 1.0
        if 1.0 - common < self.min_delivered:  # nothing to compare with (the elements still cold)
            self._above[:] = 0
            return frozenset()
        self.deviation[cols] = (loss[cols] - common) / (1.0 - common)
        above = testable & (loss > self.threshold) & (self.deviation > self.threshold)
        self._above = np.where(above, self._above + 1, 0)
        hit = self._above >= self.confirm
        if not hit.any():
            return frozenset()
        new = frozenset(int(j) for j in np.flatnonzero(hit)) - self.flagged
        self.flagged = self.flagged | new
        return new


def _median(v: FloatArray) -> float:
    """np.median without its NaN bookkeeping (a few heaters: that dominates its cost)."""
    w = np.sort(v)
    n = w.size
    return float(w[n // 2]) if n % 2 else float(0.5 * (w[n // 2 - 1] + w[n // 2]))
