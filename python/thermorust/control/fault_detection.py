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
the cost does not grow with the number of heaters' counterfactuals. For the Rust model the chains
run in Rust (``_core.FaultChains``, crates/mpc_core/src/fault_chains.rs: one call per sample); the
numpy path here is the same method, for other models and for an extension built without it.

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

A second test runs while a heater and at least half the bank have been at p_max over every input
the window's chains hold (the heat-up from cold; ``p_max_w`` given): a generalized likelihood
ratio test of a single heater's loss against the bank's common loss. Over the window, with
A = sum S^T S and b = -sum S^T e, the common-only fit is c = 1^T b / 1^T A 1; hypothesis j adds
one loss theta_j along s_j beside the nuisance directions N (the common loss and any heater
already flagged):

    theta_j = b'_j / a'_j,   drop_j = b'_j^2 / a'_j   (the fall in the residual sum of squares),
    a'_j = A_jj - A_jN (N^T A N)^-1 A_Nj,   b'_j = b_j - A_jN (N^T A N)^-1 N^T b.

The heater with the largest drop is the single-fault estimate; it is flagged when its theta_j
exceeds ``saturated_threshold`` in ``confirm`` consecutive windows (the same heater each time),
once the bank delivers at least ``saturated_min_delivered`` (1 - c). With every command equal,
the element warm-up the model lacks is one common loss, so a localized loss stands out from it
earlier than from the joint fit's independent L_j; after the heat-up the commands differ and
this test stays silent.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from thermorust import _core

FloatArray = npt.NDArray[np.float64]

#: a command at least this fraction of p_max counts as saturated (the QP's own tolerance)
SATURATED = 0.998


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
        p_max_w: float | None = None,
        saturated_threshold: float = 0.5,
        saturated_min_delivered: float = 0.4,
        native: bool | None = None,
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
        if p_max_w is not None and not (np.isfinite(p_max_w) and p_max_w > 0.0):
            raise ValueError(f"p_max_w = {p_max_w!r} must be a finite number > 0 (or None: no saturated test)")
        if not 0.0 < saturated_threshold < 1.0:
            raise ValueError(f"saturated_threshold = {saturated_threshold!r} must be in (0, 1)")
        if not 0.0 < saturated_min_delivered <= 1.0:
            raise ValueError(f"saturated_min_delivered = {saturated_min_delivered!r} must be in (0, 1]")
        self.narx = narx
        self.n_zones, self.n_heaters, self.na, self.nb = n_zones, n_heaters, output_lags, input_lags
        self.threshold, self.horizon, self.window, self.confirm = threshold, horizon, window, confirm
        self.min_share_c, self.min_delivered, self.ridge = min_share_c, min_delivered, ridge
        self.p_max_w = None if p_max_w is None else float(p_max_w)
        self.saturated_threshold, self.saturated_min_delivered = saturated_threshold, saturated_min_delivered
        # inputs a window's chains hold: window - 1 + horizon samples of chains, nb lags each
        self._span = window - 1 + horizon + input_lags
        self._poles = np.asarray(filter_poles, dtype=np.float64).ravel()
        self._nf = int(self._poles.size)
        z, h = n_zones, n_heaters
        self._oy, self._ou = z * self.na, z * self.na + h * self.nb  # offsets of the inputs, filter states in X
        self.loss = np.zeros(h)  # estimated lost fraction of each heater's command
        self.deviation = np.zeros(h)  # rho: loss above the bank's, relative to what the bank delivers
        self.saturated_loss = np.zeros(h)  # theta_j / (1 - c) of the saturated test (0 while it waits)
        self.flagged: frozenset[int] = frozenset()
        self.tests = 0
        self._ready = False
        self._x = np.zeros(self._ou + self._nf * h)  # X_t: y lags (newest first), u lags, filter states
        self._valid = 0  # consecutive measured samples (a chain starts on na of them)
        # open chains, lag-major so one matrix product steps all of them: [lag, zone, chain, (eps, s_1..s_H)]
        self._ch = np.zeros((self.na, z, horizon, 1 + h))
        self._rhs = np.zeros((z, 1 + h))
        self._age = [-1] * horizon  # steps taken; -1: slot closed (a list: 8 ints, cheaper than numpy here)
        self._slot = 0
        # the window's per-chain normal-equation terms and squared shares, in a ring
        self._w_ata = np.zeros((window, h, h))
        self._w_atb = np.zeros((window, h))
        self._w_ss = np.zeros((window, z, h))
        self._w_n = 0
        self._above = np.zeros(h, dtype=int)
        self._sat_run = np.zeros(h, dtype=int)  # consecutive samples each heater was commanded p_max
        self._sat_above = np.zeros(h, dtype=int)
        self._sat_now = np.zeros(h, dtype=bool)
        self._sat_dirty = False
        # the chains in Rust (mpc_core::fault_chains, one call per sample) for the Rust model; the
        # numpy path below is the same method, kept for other models and an extension without it
        usable = hasattr(_core, "FaultChains") and isinstance(narx, _core.WaveletNarx)
        if native and not usable:
            raise ValueError("native = True needs thermorust._core.FaultChains and a _core.WaveletNarx model")
        self._native: _core.FaultChains | None = None
        if usable and native is not False:
            self._native = _core.FaultChains(z, h, self.na, self.nb, self._poles.tolist(), horizon)

    def reset(self, y0: npt.ArrayLike, u0: npt.ArrayLike | None = None) -> None:
        """The plant at rest: past outputs y0, past inputs u0 (default 0), as the controller's."""
        y0 = np.asarray(y0, dtype=np.float64)
        u0 = np.zeros(self.n_heaters) if u0 is None else np.asarray(u0, dtype=np.float64)
        if y0.shape != (self.n_zones,) or u0.shape != (self.n_heaters,):
            raise ValueError(f"y0 {y0.shape} / u0 {u0.shape}: expected ({self.n_zones},) / ({self.n_heaters},)")
        self._x[: self._oy] = np.tile(y0, self.na)
        self._x[self._oy : self._ou] = np.tile(u0, self.nb)
        self._x[self._ou :] = np.tile(u0, self._nf)  # u0 held for ever
        self._valid = self.na if np.all(np.isfinite(y0)) else 0
        if self._native is not None:
            self._native.reset(y0, u0)
        self._age = [-1] * self.horizon
        self._slot = 0
        self._w_n = 0
        self._above[:] = 0
        self._sat_above[:] = 0
        self._sat_dirty = False
        held = u0 >= SATURATED * self.p_max_w if self.p_max_w is not None else np.zeros(self.n_heaters, dtype=bool)
        self._sat_run[:] = np.where(held, self._span, 0)  # u0 held for ever
        self.loss = np.zeros(self.n_heaters)
        self.deviation = np.zeros(self.n_heaters)
        self.saturated_loss = np.zeros(self.n_heaters)
        self.flagged = frozenset()
        self.tests = 0
        self._ready = True

    def update(self, y: npt.ArrayLike, u_applied_last: npt.ArrayLike) -> frozenset[int]:
        """One sample: this sample's measured zone temperatures (all NaN if none) and the input
        applied over the previous sample. Returns the heaters newly flagged."""
        y = np.asarray(y, dtype=np.float64)
        u = np.asarray(u_applied_last, dtype=np.float64)
        z, h = self.n_zones, self.n_heaters
        if y.shape != (z,) or u.shape != (h,):
            raise ValueError(f"y {y.shape} / u {u.shape}: expected ({z},) / ({h},)")
        if not self._ready:
            raise RuntimeError("HeaterFaultDetector.update before reset")
        if self.p_max_w is not None:
            np.greater_equal(u, SATURATED * self.p_max_w, out=self._sat_now)
            self._sat_run += 1
            self._sat_run *= self._sat_now
        if self._native is not None:
            done = self._native.update(self.narx, y, u)
            return frozenset() if done is None else self._test(done[0], done[1])
        # X_t, the regressor that predicts y(t): measured outputs, inputs up to u(t-1)
        x, oy, ou = self._x, self._oy, self._ou
        x[oy + h : ou] = x[oy : ou - h]
        x[oy : oy + h] = u
        if self._nf:
            w = x[ou:].reshape(self._nf, h)
            w[:] = self._poles[:, None] * w + (1.0 - self._poles[:, None]) * u[None, :]
        f = np.asarray(self.narx.evaluate(x), dtype=np.float64)
        new: frozenset[int] = frozenset()
        if np.all(np.isfinite(y)):
            self._valid += 1
            new = self._advance(y - f)
            y_hist = y
        else:
            self._age = [-1] * self.horizon  # no residual crosses a bridged sample
            self._valid = 0
            y_hist = f  # keeps the regressor defined; no chain starts on it
        x[z:oy] = x[: oy - z]
        x[:z] = y_hist
        if self._valid >= self.na:  # open a chain at t: it predicts y(t+1) from measured outputs
            self._ch[:, :, self._slot] = 0.0
            self._age[self._slot] = 0
        self._slot = (self._slot + 1) % self.horizon
        return new

    def mark(self, found: dict[int, float]) -> None:
        """Heaters flagged by another test (heater -> its estimated loss): latched here as this
        detector's own flags are (reported, nuisance directions from now on)."""
        for j, v in found.items():
            if not 0 <= j < self.n_heaters or not np.isfinite(v):
                raise ValueError(
                    f"mark: heater {j} with loss {v!r}; allowed heaters 0..{self.n_heaters - 1} with a finite loss"
                )
            self.loss[j] = v
        self.flagged = self.flagged | frozenset(found)

    def _advance(self, r: FloatArray) -> frozenset[int]:
        """Step every open chain to y(t) with the residual r = y(t) - F(X_t); test the one that
        completes its horizon. Closed slots are stepped too (cheaper than selecting the open
        ones); they are zeroed when they open."""
        z, h, na, nb = self.n_zones, self.n_heaters, self.na, self.nb
        if max(self._age) < 0:
            return frozenset()
        x, oy, ou = self._x, self._oy, self._ou
        jac = np.asarray(self.narx.jacobian(x), dtype=np.float64)
        # dF/d(effectiveness of heater j): the Jacobian times heater j's inputs held in X_t
        rhs = self._rhs
        rhs[:, 0] = r
        rhs[:, 1:] = (jac[:, oy:ou].reshape(z, nb, h) * x[oy:ou].reshape(nb, h)).sum(axis=1)
        if self._nf:
            rhs[:, 1:] += (jac[:, ou:].reshape(z, self._nf, h) * x[ou:].reshape(self._nf, h)).sum(axis=1)
        ch = self._ch
        new = (jac[:, :oy] @ ch.reshape(na * z, -1)).reshape(z, self.horizon, 1 + h)
        if na > 1:
            ch[1:] = ch[:-1]  # numpy buffers the overlapping copy
        np.add(new, rhs[:, None, :], out=ch[0])
        age = self._age = [a + 1 if a >= 0 else a for a in self._age]
        c = self._slot  # the chain opened ``horizon`` samples ago is the slot that opens next
        if age[c] < self.horizon:
            return frozenset()
        age[c] = -1
        m = ch[0, :, c]  # [Z, 1 + H]: the residual e, then the sensitivities s
        return self._test(m[:, 0].copy(), m[:, 1:].copy())

    def _test(self, e: FloatArray, s: FloatArray) -> frozenset[int]:
        """A completed chain's residual e [Z] and sensitivities s [Z, H]: refit and test. Few, whole-array
        numpy calls: in the loop, between the simulator and the QP, each costs microseconds."""
        h = self.n_heaters
        self.tests += 1
        # per chain only its normal-equation terms and squared shares, summed over the window
        i = self._w_n % self.window
        np.matmul(s.T, s, out=self._w_ata[i])
        np.matmul(e, s, out=self._w_atb[i])
        np.multiply(s, s, out=self._w_ss[i])
        self._w_n += 1
        if self._w_n < self.window:
            return frozenset()
        ata, atb = self._w_ata.sum(axis=0), self._w_atb.sum(axis=0)
        # rms share over the window, in the zone the heater heats most
        testable = self._w_ss.sum(axis=0).max(axis=0) >= self.window * self.min_share_c**2
        cols = np.flatnonzero(testable)
        sat_hit, sat_loss = self._saturated_test(ata, -atb, testable)  # before the ridge goes on A
        n = cols.size
        if n == h:
            ata.flat[:: h + 1] += self.ridge * float(ata.trace()) / h  # overlapping shares
            loss = np.linalg.solve(ata, -atb)
        else:
            loss = np.zeros(h)
            if n:
                sub = ata[cols][:, cols]
                sub.flat[:: n + 1] += self.ridge * float(sub.trace()) / n
                loss[cols] = np.linalg.solve(sub, -atb[cols])
        if self.flagged:
            held = sorted(self.flagged)  # latched with the estimate that raised it (it may be held at zero now)
            loss[held] = self.loss[held]
        fitted = loss if n == h else loss[cols]  # the testable heaters' losses, latched ones included
        self.loss = loss
        self.deviation = np.zeros(h)
        common = _median(fitted) if n else 1.0
        hit: list[int] = []
        if 1.0 - common < self.min_delivered:  # nothing to compare with (the elements still cold)
            self._above[:] = 0
        else:
            self.deviation[cols] = (fitted - common) / (1.0 - common)
            # L_j > threshold and rho_j > threshold, rho_j = (L_j - c) / (1 - c) with 1 - c > 0
            above = loss > max(self.threshold, common + self.threshold * (1.0 - common))
            above &= testable
            self._above += 1
            self._above *= above
            if self._above.max() >= self.confirm:
                hit = [int(j) for j in np.flatnonzero(self._above >= self.confirm)]
        if sat_hit is not None:
            self.loss[sat_hit] = max(float(self.loss[sat_hit]), sat_loss)  # latched with its flag
            hit.append(sat_hit)
        new = frozenset(hit) - self.flagged
        if new:
            self.flagged = self.flagged | new
        return new

    def _saturated_test(
        self, a: FloatArray, b: FloatArray, testable: npt.NDArray[np.bool_]
    ) -> tuple[int | None, float]:
        """The single-heater GLR test of the saturated heat-up over the window's normal equations
        A = sum S^T S, b = -sum S^T e. Returns the heater it confirms (None: none) and that
        heater's loss against what the bank delivers."""
        h = self.n_heaters
        if self.p_max_w is None:
            return None, 0.0
        prev = self._sat_above
        if self._sat_dirty:  # a window that does not run the test, or names another heater, restarts the count
            self._sat_above = np.zeros(h, dtype=int)
            self.saturated_loss = np.zeros(h)
            self._sat_dirty = False
        sat = self._sat_run >= self._span
        if 2 * int(np.count_nonzero(sat)) < h:  # the common case after the heat-up: one count
            return None, 0.0
        g2 = float(a.sum())  # 1^T A 1: the common direction's energy
        if g2 <= 0.0:
            return None, 0.0
        c = float(b.sum()) / g2  # the bank's common loss, one scale for every heater
        if 1.0 - c < self.saturated_min_delivered:
            return None, 0.0
        flagged = np.zeros(h, dtype=bool)
        flagged[sorted(self.flagged)] = True
        a_j, b_j, _, tiny = single_heater_glr(a, b, flagged)
        cand = testable & sat & ~flagged & (a_j > tiny)
        if not cand.any():
            return None, 0.0
        self._sat_dirty = True
        theta = np.zeros(h)
        theta[cand] = b_j[cand] / a_j[cand]
        self.saturated_loss[cand] = theta[cand] / (1.0 - c)
        drop = np.where(cand, b_j * theta, -np.inf)  # b_j^2 / a_j
        best = int(np.argmax(drop))
        self._sat_above[best] = prev[best] + 1 if theta[best] > self.saturated_threshold else 0
        if self._sat_above[best] >= self.confirm:
            return best, float(self.saturated_loss[best])
        return None, 0.0


def single_heater_glr(
    g: FloatArray, b: FloatArray, flagged: npt.NDArray[np.bool_]
) -> tuple[FloatArray, FloatArray, float, float]:
    """One heater's loss beside nuisance directions N, from the normal equations G = sum S^T S,
    b = -sum S^T e of a loss vector theta (e ~ -S theta). N: the loss common to the bank, and
    every ``flagged`` heater that still acts (one out of service has no direction left: N^T G N
    would be singular). Returns g'_j and b'_j of every heater (theta_j = b'_j / g'_j, its GLR
    statistic b'_j^2 / g'_j),

        g'_j = G_jj - G_jN (N^T G N)^-1 G_Nj,   b'_j = b_j - G_jN (N^T G N)^-1 N^T b,

    the energy the nuisance fit explains, b^T N (N^T G N)^-1 N^T b, and the scale below which a
    direction counts as absent (1e-12 max G_jj)."""
    h = b.size
    tiny = 1e-12 * float(np.max(np.diag(g)))
    nuis = np.flatnonzero(flagged & (np.diag(g) > tiny))
    nn = np.zeros((h, 1 + nuis.size))
    nn[:, 0] = 1.0
    for col, j in enumerate(nuis, start=1):
        nn[j, col] = 1.0
    gn = g @ nn
    k = np.linalg.solve(nn.T @ gn, gn.T).T  # G N (N^T G N)^-1, [H, q]
    g_j = np.diag(g) - (k * gn).sum(axis=1)
    nb = nn.T @ b
    b_j = b - k @ nb
    fit = float(nb @ np.linalg.solve(nn.T @ gn, nb))
    return g_j, b_j, fit, tiny


def _median(v: FloatArray) -> float:
    """np.median without its NaN bookkeeping (a few heaters: that dominates its cost)."""
    w = np.sort(v)
    n = w.size
    return float(w[n // 2]) if n % 2 else float(0.5 * (w[n // 2 - 1] + w[n // 2]))
