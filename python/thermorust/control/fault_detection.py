"""Residual-based detection of heaters that do not act as commanded.

A heater that delivers only (1 - L_j) of its command makes the plant fall behind what the model
predicts from the *commanded* inputs. One-step residuals hide this (the measured history absorbs
each sample's small deficit), so the test uses the ``horizon``-step open-loop prediction: from
the temperatures measured ``horizon`` samples ago and the commands since, the model predicts
today's zone temperatures, y_nom(t), and the same prediction with heater j's commands over those
samples set to zero, y_j(t). Then s_j = y_nom - y_j is heater j's modelled share of today's
temperatures and, for a single fault, y(t) - y_nom(t) ~ -L_j s_j. Over a sliding ``window`` of
such samples the losses of all heaters are fitted jointly by least squares,

    min_L  sum_t |e(t) + sum_j L_j s_j(t)|^2,     e(t) = y(t) - y_nom(t)

(jointly: neighbouring heaters' shares overlap, and fitted one at a time an error of the whole
bank would be counted once per heater).

No test runs while most of the bank was at full power within the horizon: that is the heat-up
from cold, where the model's open-loop error is largest (up to half the response on the demo
model, spread unevenly over the heaters) and would be read as faults.

Model error that every heater shares (the start-up transient, a changed ambient) fits every
heater alike, so a heater is flagged when both its loss and its loss relative to the median
heater exceed ``threshold`` for ``confirm`` consecutive windows, and only while its share is worth
testing (rms of s_j over the window, in the zone it heats most, at least ``min_share_c``).
A flag is latched for the run, as
a protection relay's. Only samples whose whole horizon was measured (no bridged frame) count.
This isolates one or a few faulty heaters among many; a loss common to all heaters (a supply
voltage drop) is by construction indistinguishable from model error here.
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
        threshold: float = 0.5,
        p_max_w: float = 500.0,
        horizon: int = 8,
        window: int = 4,
        confirm: int = 2,
        min_share_c: float = 0.3,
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
        if not min_share_c > 0.0:
            raise ValueError(f"min_share_c = {min_share_c!r} must be > 0")
        self.narx = narx
        self.n_zones, self.n_heaters, self.na, self.nb = n_zones, n_heaters, output_lags, input_lags
        self.threshold, self.horizon, self.window = threshold, horizon, window
        self.p_max_w = float(p_max_w)
        self.confirm, self.min_share_c = confirm, min_share_c
        # a model with heater filters (narx/model.py) also needs their states: a_f per filter
        self._poles = np.repeat(np.asarray(filter_poles, dtype=np.float64).ravel(), n_heaters)
        self._nf = int(np.asarray(filter_poles, dtype=np.float64).size)
        self._w: deque[FloatArray] = deque()
        self.loss = np.zeros(n_heaters)
        self.flagged: frozenset[int] = frozenset()
        self.tests = 0
        self._y: deque[FloatArray] = deque()
        self._u: deque[FloatArray] = deque()
        self._win: deque[tuple[FloatArray, FloatArray]] = deque(maxlen=window)
        self._above = np.zeros(n_heaters, dtype=int)

    def reset(self, y0: npt.ArrayLike, u0: npt.ArrayLike | None = None) -> None:
        """The plant at rest: past outputs y0, past inputs u0 (default 0), as the controller's."""
        y0 = np.asarray(y0, dtype=np.float64)
        u0 = np.zeros(self.n_heaters) if u0 is None else np.asarray(u0, dtype=np.float64)
        self._y = deque([y0.copy()] * (self.horizon + self.na), maxlen=self.horizon + self.na)
        self._u = deque([u0.copy()] * (self.horizon + self.nb), maxlen=self.horizon + self.nb)
        self._w = deque([np.tile(u0, self._nf)] * (self.horizon + 1), maxlen=self.horizon + 1)  # u0 held
        self._win.clear()
        self._above[:] = 0
        self.loss = np.zeros(self.n_heaters)
        self.flagged = frozenset()
        self.tests = 0

    def _evaluate_rows(self, x: FloatArray) -> FloatArray:
        # one Rust call for all rows when the model offers it (the Rust twin does); a model
        # wrapped in a test double may only evaluate one regressor at a time
        batch = getattr(self.narx, "evaluate_rows", None)
        if batch is not None:
            return np.asarray(batch(x), dtype=np.float64)
        return np.stack([np.asarray(self.narx.evaluate(row), dtype=np.float64) for row in x])

    def _predict_all(self) -> FloatArray:
        """Open-loop predictions of y(t) over the horizon: row 0 with the commands as applied,
        row j + 1 with heater j's last ``horizon`` commands multiplied by 0. Shape [H + 1, Z]."""
        na, nb, n, nh = self.na, self.nb, self.horizon, self.n_heaters
        rows = nh + 1
        u_used = np.repeat(np.stack(list(self._u))[None, :, :], rows, axis=0)  # [rows, lags, H]: u(t-1), ...
        for j in range(nh):
            u_used[j + 1, :n, j] = 0.0
        y_known = list(self._y)  # [y(t), y(t-1), ..., y(t-n-na+1)]
        # simulated outputs y(t-n+1) .. y(t), seeded by the measured y(t-n), y(t-n-1), ...
        hist = [np.repeat(y_known[n + i][None, :], rows, axis=0) for i in range(na)]  # newest first
        w = np.repeat(self._w[n][None, :], rows, axis=0) if self._nf else None  # w(t-n-1)
        for s in range(n - 1, -1, -1):  # predict y(t-s)
            parts = [
                np.concatenate(hist[:na], axis=1),
                np.concatenate([u_used[:, s + i, :] for i in range(nb)], axis=1),
            ]
            if w is not None:
                w = self._poles * w + (1.0 - self._poles) * np.tile(u_used[:, s, :], (1, self._nf))  # w(t-s-1)
                parts.append(w)
            y_new = self._evaluate_rows(np.concatenate(parts, axis=1))
            hist = [y_new, *hist[: na - 1]]
        return hist[0]

    def update(self, y: npt.ArrayLike, u_applied_last: npt.ArrayLike) -> frozenset[int]:
        """One sample: this sample's measured zone temperatures (all NaN if none) and the input
        applied over the previous sample. Returns the heaters newly flagged."""
        y = np.asarray(y, dtype=np.float64)
        u = np.asarray(u_applied_last, dtype=np.float64)
        if y.shape != (self.n_zones,) or u.shape != (self.n_heaters,):
            raise ValueError(f"y {y.shape} / u {u.shape}: expected ({self.n_zones},) / ({self.n_heaters},)")
        if not self._y:
            raise RuntimeError("HeaterFaultDetector.update before reset")
        self._u.appendleft(u.copy())
        self._y.appendleft(y.copy())
        if self._nf:
            self._w.appendleft(self._poles * self._w[0] + (1.0 - self._poles) * np.tile(u, self._nf))
        if not all(np.all(np.isfinite(v)) for v in self._y):
            return frozenset()  # a bridged sample inside the horizon: no test
        at_max = np.any(np.stack(list(self._u)[: self.horizon]) >= 0.99 * self.p_max_w, axis=0)
        if np.count_nonzero(at_max) > self.n_heaters // 2:
            self._win.clear()  # the heat-up from cold: the model's weakest region, no test
            self._above[:] = 0
            return frozenset()
        predicted = self._predict_all()
        nominal = predicted[0]
        e = y - nominal
        shares = (nominal[None, :] - predicted[1:]).T  # [Z, H]
        self._win.append((e, shares))
        self.tests += 1
        if len(self._win) < self.window:
            return frozenset()
        ee = np.stack([w[0] for w in self._win])  # [W, Z]
        ss = np.stack([w[1] for w in self._win])  # [W, Z, H]
        rms = np.sqrt(np.max(np.mean(ss**2, axis=0), axis=0))  # in the zone it heats most
        testable = rms >= self.min_share_c
        loss = np.zeros(self.n_heaters)
        cols = np.flatnonzero(testable)
        if cols.size:
            # joint fit of all testable heaters: overlapping shares are not counted twice
            a = ss[:, :, cols].reshape(-1, cols.size)
            ridge = 0.05 * float(np.trace(a.T @ a)) / cols.size  # overlapping shares: keep it conditioned
            loss[cols] = np.linalg.solve(a.T @ a + ridge * np.eye(cols.size), -a.T @ ee.reshape(-1))
        self.loss = loss
        if not np.any(testable):
            self._above[:] = 0
            return frozenset()
        common = float(np.median(loss[testable]))
        above = testable & (loss > self.threshold) & (loss - common > self.threshold)
        self._above = np.where(above, self._above + 1, 0)
        new = frozenset(int(j) for j in np.flatnonzero(self._above >= self.confirm)) - self.flagged
        self.flagged = self.flagged | new
        return new
