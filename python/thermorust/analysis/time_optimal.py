"""Time-optimal heat-up without overshoot, on the simulator itself: how fast can ANY input settle?

The full-power bound (:mod:`thermorust.analysis.settling_bound`) lets every zone overshoot. This
module asks the question with the overshoot limit in it: is there an input trajectory, every
heater in [0, p_max] at every sample, that brings every zone to r - band by t* and keeps it in
[r - band, r + t_over] from then on, with no zone above r + t_over at any time? It is answered by
sequential linear programming (SLP) on the simulator:

* decision variables: the heater powers of every sample up to t* plus a free window
  (``hold_s``); after that the steady-state powers of the map (:func:`steady_state`) are held
  for ``tail_s``, so a solution ends on the input that holds r and stored heat after the window
  is part of the check;
* zone temperatures through the camera path: the camera's exact pixel-to-element weights
  (:func:`camera_weights`, measured from the camera itself) applied to the noise-free sheet
  state, so they are differentiable; the result is re-checked on the quantised camera;
* linearisation: finite-difference pulse sensitivities dy_k / du_{b,c} on the nonlinear
  simulator around the current trajectory (one pulse per sample and heater, simulated from the
  stored state of that sample);
* each LP (HiGHS) maximises the smallest margin min_{j, k >= k*} (y_jk - (r_j - band)) minus a
  penalty on the largest excess over r + t_over, in a trust region; the nonlinear simulator is
  re-run after every LP, the step is accepted on the true merit, and the trust region adapts.

The answer is the true margin at convergence: >= 0 with no excess means t* is reachable (a
witness trajectory), < 0 says by how much the local optimum misses. The LP's prediction error
against the re-simulation (``lin_error_c``) says whether the linearisation can be trusted at
that scale; a full-box LP at the converged point (``box_margin_c``: no trust region, every
input anywhere in [0, p_max]) tells how far the linear model itself says any input could go.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import sparse
from scipy.optimize import linprog

from thermorust.config.plant import PlantConfig
from thermorust.plant.simulated import SimulatedPlant, steady_state

FloatArray = npt.NDArray[np.float64]
KELVIN = 273.15


def noise_free(config: PlantConfig) -> PlantConfig:
    """``config`` with the camera's NETD set to 0 (deterministic, exactly repeatable frames)."""
    data = config.to_dict()
    data["camera"]["netd_k"] = 0.0
    return PlantConfig.from_dict(data)


def camera_weights(plant: SimulatedPlant, probe_k: float = 40.0) -> tuple[FloatArray, FloatArray]:
    """The camera path as an affine map of the sheet state: zone means = W @ sheet.ravel() + c.

    Measured on the camera itself (noise-free ``plant``): every sheet element in turn is raised
    by ``probe_k`` from a uniform temperature on a whole number of counts, so each pixel's count
    moves by an exact integer and W is the camera's own pixel share of each element (whatever its
    ROIs, optics or background). Only the rounding to counts is left out (at most half a count).
    """
    ny, nx = plant.config.sheet.ny, plant.config.sheet.nx
    kpc = plant.kelvin_per_count
    t0_c = round(300.0 / kpc) * kpc - KELVIN  # exactly on a count
    step_c = round(probe_k / kpc) * kpc
    heaters = plant.heater_temperatures()
    base = np.full((ny, nx), t0_c)
    plant.set_state(base, heaters)
    y0 = plant.zone_temperatures()
    w = np.empty((plant.n_zones, ny * nx))
    for e in range(ny * nx):
        s = base.copy()
        s.flat[e] += step_c
        plant.set_state(s, heaters)
        w[:, e] = (plant.zone_temperatures() - y0) / step_c
    w[np.abs(w) < 1e-12] = 0.0
    return w, y0 - w.sum(axis=1) * t0_c


@dataclass
class Iterate:
    """One SLP iteration, as printed and stored."""

    iteration: int
    margin_c: float
    """True smallest margin min (y - (r - band)) from t* on, after this iteration's step."""
    excess_c: float
    """True largest y - (r + t_over) over the whole run (<= 0: no overshoot beyond the limit)."""
    predicted_margin_c: float
    predicted_excess_c: float
    lin_error_c: float
    """Largest |LP prediction - re-simulation| over every zone and sample of the step taken."""
    trust_w: float
    accepted: bool


@dataclass
class StudyResult:
    tstar_s: float
    feasible: bool
    margin_c: float
    excess_c: float
    iterations: list[Iterate] = field(default_factory=list)
    box_margin_c: float | None = None
    box_resim_margin_c: float | None = None
    box_resim_excess_c: float | None = None
    box_lin_error_c: float | None = None
    powers_w: FloatArray | None = None
    """The best trajectory found, one row per sample (free part then the held tail)."""
    zones_c: FloatArray | None = None
    """Its zone temperatures on the quantised camera, row k at k * Ts."""
    settling_s: float | None = None
    overshoot_c: float | None = None
    elapsed_s: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return {
            "tstar_s": self.tstar_s,
            "feasible": self.feasible,
            "margin_c": self.margin_c,
            "excess_c": self.excess_c,
            "box_margin_c": self.box_margin_c,
            "box_resim_margin_c": self.box_resim_margin_c,
            "box_resim_excess_c": self.box_resim_excess_c,
            "box_lin_error_c": self.box_lin_error_c,
            "settling_s": self.settling_s,
            "overshoot_c": self.overshoot_c,
            "elapsed_s": self.elapsed_s,
            "iterations": [it.__dict__ for it in self.iterations],
            "powers_w": None if self.powers_w is None else self.powers_w.tolist(),
        }


class TimeOptimalStudy:
    """SLP on one plant and map; ``solve(tstar_s)`` for one target, warm-started on request."""

    def __init__(
        self,
        config: PlantConfig,
        reference_c: npt.ArrayLike,
        *,
        sample_time_s: float = 6.0,
        band_c: float = 10.0,
        t_over_c: float = 0.3,
        hold_s: float = 240.0,
        tail_s: float = 240.0,
        delta_w: float = 10.0,
        penalty: float = 10.0,
        check_s: float = 1500.0,
        margin_cap_c: float = 1.0,
    ) -> None:
        for name, v in (("sample_time_s", sample_time_s), ("band_c", band_c), ("delta_w", delta_w)):
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"invalid {name} = {v!r}: allowed a finite number > 0")
        for name, v in (("t_over_c", t_over_c), ("hold_s", hold_s), ("tail_s", tail_s)):
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"invalid {name} = {v!r}: allowed a finite number >= 0")
        self.config = noise_free(config)
        self.plant = SimulatedPlant(self.config, seed=1)
        self.r = np.asarray(reference_c, dtype=np.float64)
        if self.r.shape != (self.plant.n_zones,) or not np.all(np.isfinite(self.r)):
            raise ValueError(f"invalid reference_c = {self.r.tolist()}: allowed {self.plant.n_zones} temperatures")
        self.ts, self.band, self.t_over = float(sample_time_s), float(band_c), float(t_over_c)
        self.hold_s, self.tail_s, self.delta, self.penalty = float(hold_s), float(tail_s), float(delta_w), penalty
        self.p_max = self.plant.p_max_w
        self.check_s = float(check_s)
        # half a camera count: the quantised zone means differ from the weighted sheet by less
        self.guard = 0.5 * self.plant.kelvin_per_count
        self.margin_cap = float(margin_cap_c)
        self.plant.reset()
        self.x0 = (self.plant.sheet_temperatures(), self.plant.heater_temperatures())
        self.w, self.c = camera_weights(self.plant)
        self.plant.reset()
        self.u_ss = np.clip(steady_state(self.config, self.r)["powers_w"], 0.0, self.p_max)

    # --- simulation ---------------------------------------------------------------------------
    def _zones(self) -> FloatArray:
        return np.asarray(self.w @ self.plant.sheet_temperatures().ravel() + self.c)

    def simulate(
        self, u: FloatArray, keep_states: bool = False
    ) -> tuple[FloatArray, list[tuple[FloatArray, FloatArray]]]:
        """Zone temperatures y[k] at k*Ts, k = 0..len(u), from the initial state under u."""
        p = self.plant
        p.set_state(*self.x0)
        y = np.empty((u.shape[0] + 1, p.n_zones))
        states = []
        y[0] = self._zones()
        for k in range(u.shape[0]):
            if keep_states:
                states.append((p.sheet_temperatures(), p.heater_temperatures()))
            p.apply(u[k])
            p.advance(self.ts)
            y[k + 1] = self._zones()
        return y, states

    def camera_run(self, u: FloatArray) -> FloatArray:
        """The same run through the quantised camera (what the settling metric sees)."""
        p = self.plant
        p.set_state(*self.x0)
        y = np.empty((u.shape[0] + 1, p.n_zones))
        y[0] = p.zone_temperatures()
        for k in range(u.shape[0]):
            p.apply(u[k])
            p.advance(self.ts)
            y[k + 1] = p.zone_temperatures()
        return y

    def sensitivities(self, u: FloatArray, n_free: int) -> tuple[FloatArray, FloatArray]:
        """y along u, and J[(k-1)*Z + z, b*H + c] = dy_k,z / du_b,c for the first n_free samples."""
        y, states = self.simulate(u, keep_states=True)
        n, nz, nh = u.shape[0], self.plant.n_zones, self.plant.n_heaters
        jac = np.zeros((n * nz, n_free * nh))
        p = self.plant
        for b in range(n_free):
            for c in range(nh):
                d = self.delta if u[b, c] + self.delta <= self.p_max else -self.delta
                p.set_state(*states[b])
                row = u[b].copy()
                row[c] += d
                p.apply(row)
                p.advance(self.ts)
                out = np.empty((n - b, nz))
                out[0] = self._zones()
                for k in range(b + 1, n):
                    p.apply(u[k])
                    p.advance(self.ts)
                    out[k - b] = self._zones()
                jac[b * nz :, b * nh + c] = ((out - y[b + 1 :]) / d).ravel()
        return y, jac

    # --- the study ----------------------------------------------------------------------------
    def layout(self, tstar_s: float) -> tuple[int, int, int]:
        """(k*, samples with free inputs, all samples) for a target t*."""
        k_star = int(round(tstar_s / self.ts))
        n_free = k_star + int(round(self.hold_s / self.ts))
        return k_star, n_free, n_free + int(round(self.tail_s / self.ts))

    def margins(self, y: FloatArray, k_star: int) -> tuple[float, float]:
        """(smallest margin above r - band from k* on, largest excess over r + t_over), both
        with half a camera count of guard, so that >= 0 and <= 0 hold on the quantised camera."""
        lo, hi = self.r - self.band + self.guard, self.r + self.t_over - self.guard
        return float(np.min(y[k_star:] - lo)), float(np.max(y[1:] - hi))

    def _lp(
        self,
        y: FloatArray,
        jac: FloatArray,
        u_free: FloatArray,
        k_star: int,
        trust: float | None,
        backoff: float = 0.0,
    ) -> tuple[FloatArray, float, float] | None:
        """One LP: the move (n_free, H), its predicted margin and excess; None if HiGHS fails.
        ``backoff`` tightens the upper limit by the linearisation error just seen, so the true
        trajectory lands inside it."""
        nz = self.plant.n_zones
        nv = jac.shape[1]
        lo = -u_free.ravel()
        hi = self.p_max - u_free.ravel()
        if trust is not None:
            lo, hi = np.maximum(lo, -trust), np.minimum(hi, trust)
        yk = y[1:].ravel()  # rows of jac: samples 1..n
        jp, jn = np.maximum(jac, 0.0), np.minimum(jac, 0.0)
        y_max = yk + jp @ hi + jn @ lo  # the most / least each row can reach within the box
        y_min = yk + jp @ lo + jn @ hi
        limit = np.tile(self.r + self.t_over - self.guard, y.shape[0] - 1)
        upper = limit - backoff
        floor = np.tile(self.r - self.band + self.guard, y.shape[0] - 1)
        late = np.arange(yk.size) >= (k_star - 1) * nz
        m_up = min(float(np.min((y_max - floor)[late])), self.margin_cap)  # m >= cap is enough
        up_rows = np.flatnonzero(y_max > upper)  # only rows that can exceed the limit in the box
        m_rows = np.flatnonzero(late & (y_min - floor < m_up))  # only rows that can be the minimum
        # x = [du (nv), m, s]; maximise m - penalty s
        cost = np.zeros(nv + 2)
        cost[nv], cost[nv + 1] = -1.0, self.penalty
        a_up = sparse.hstack(
            [
                sparse.csr_matrix(jac[up_rows]),
                sparse.csr_matrix((up_rows.size, 1)),
                -sparse.csr_matrix(np.ones((up_rows.size, 1))),
            ]
        )
        a_m = sparse.hstack(
            [
                -sparse.csr_matrix(jac[m_rows]),
                sparse.csr_matrix(np.ones((m_rows.size, 1))),
                sparse.csr_matrix((m_rows.size, 1)),
            ]
        )
        a_ub = sparse.vstack([a_up, a_m]).tocsr()
        b_ub = np.concatenate([upper[up_rows] - yk[up_rows], yk[m_rows] - floor[m_rows]])
        bounds = np.column_stack([np.r_[lo, -np.inf, 0.0], np.r_[hi, m_up, np.inf]])
        res = linprog(cost, A_ub=a_ub, b_ub=b_ub, bounds=bounds, method="highs")
        if res.status != 0:
            return None
        du = res.x[:nv]
        pred = yk + jac @ du
        return du.reshape(u_free.shape), float(np.min((pred - floor)[late])), float(np.max(pred - limit))

    def _merit(self, margin: float, excess: float) -> float:
        return min(margin, self.margin_cap) - self.penalty * max(0.0, excess)

    def full_trajectory(self, u_free: FloatArray, n_all: int) -> FloatArray:
        return np.vstack([u_free, np.tile(self.u_ss, (n_all - u_free.shape[0], 1))])

    def solve(
        self,
        tstar_s: float,
        *,
        start: FloatArray | None = None,
        iterations: int = 30,
        trust_w: float = 100.0,
        min_trust_w: float = 2.0,
        tol_c: float = 1e-3,
        stall_c: float = 0.02,
        checkpoint: str | None = None,
        box_check: bool = True,
        verbose: bool = False,
    ) -> StudyResult:
        """SLP for one t*. ``start``: initial free inputs (any number of rows; missing rows take
        the steady-state powers, extra rows are cut); default the steady-state powers. Stops when
        the LP predicts less than ``tol_c`` of gain, or when the last five LPs together gained
        less than ``stall_c`` on the true merit (converged to that precision)."""
        t0 = time.perf_counter()
        k_star, n_free, n_all = self.layout(tstar_s)
        if k_star < 1:
            raise ValueError(f"invalid tstar_s = {tstar_s!r}: allowed >= one sample time ({self.ts} s)")
        u_free = np.tile(self.u_ss, (n_free, 1))
        if start is not None:
            s = np.clip(np.asarray(start, dtype=np.float64), 0.0, self.p_max)
            u_free[: min(n_free, s.shape[0])] = s[:n_free]
        y, jac = self.sensitivities(self.full_trajectory(u_free, n_all), n_free)
        margin, excess = self.margins(y, k_star)
        merit = self._merit(margin, excess)
        result = StudyResult(tstar_s, False, margin, excess)
        trust, backoff, cap = trust_w, 0.0, np.inf
        history = [merit]
        for it in range(iterations):
            if margin >= min(0.1, self.margin_cap) and excess <= 0.0:
                break  # t* is reached: a witness (checked on the camera below)
            lp = self._lp(y, jac, u_free, k_star, trust, backoff)
            if lp is None:
                break
            du, p_margin, p_excess = lp
            p_merit = self._merit(p_margin, p_excess)
            if p_merit - merit < tol_c:
                if verbose:
                    print(
                        f"    iteration {it:2d}: LP predicts no gain ({p_merit - merit:+.4f} C); converged", flush=True
                    )
                break
            cand = np.clip(u_free + du, 0.0, self.p_max)
            y_new, _ = self.simulate(self.full_trajectory(cand, n_all))
            lin_pred = y[1:].ravel() + jac @ (cand - u_free).ravel()
            lin_err = float(np.max(np.abs(lin_pred - y_new[1:].ravel())))
            m_new, e_new = self.margins(y_new, k_star)
            merit_new = self._merit(m_new, e_new)
            ratio = (merit_new - merit) / (p_merit - merit)
            accepted = ratio > 0.1
            # how far the true peak came above the LP's: the next LP keeps that much away (a
            # rejected step is retried at half the trust region: about a quarter of the error)
            backoff = min(max(0.0, e_new - p_excess) * (1.0 if accepted else 0.25), 0.5)
            result.iterations.append(Iterate(it, m_new, e_new, p_margin, p_excess, lin_err, trust, accepted))
            if verbose:
                print(
                    f"    iteration {it:2d}: trust {trust:6.1f} W, LP margin {p_margin:+7.3f} excess {p_excess:+6.3f}, "
                    f"true margin {m_new:+7.3f} excess {e_new:+6.3f} C, lin. error {lin_err:.3f} C"
                    + ("" if accepted else "  (rejected)"),
                    flush=True,
                )
            step_at_edge = float(np.max(np.abs(cand - u_free))) >= 0.99 * trust
            history.append(merit_new if accepted else merit)
            if len(history) > 5 and history[-1] - history[-6] < stall_c:
                if accepted:
                    u_free, merit, margin, excess = cand, merit_new, m_new, e_new
                    y, jac = self.sensitivities(self.full_trajectory(u_free, n_all), n_free)
                if verbose:
                    print(
                        f"    stalled: {history[-1] - history[-6]:+.4f} C over the last five LPs; converged", flush=True
                    )
                break
            if accepted:
                u_free, merit, margin, excess = cand, merit_new, m_new, e_new
                if checkpoint is not None:  # the free inputs so far, as JSON (a long study can be resumed)
                    Path(checkpoint).write_text(json.dumps(u_free.tolist()), encoding="utf-8")
                if ratio > 0.75 and step_at_edge:  # grow, but not straight back to a size that failed
                    trust = min(1.5 * trust, 0.9 * cap, self.p_max)
                elif ratio < 0.25:
                    trust *= 0.5
                cap *= 1.25
                y, jac = self.sensitivities(self.full_trajectory(u_free, n_all), n_free)
            else:
                cap = trust
                trust *= 0.5
                if trust < min_trust_w:
                    break
        result.margin_c, result.excess_c = margin, excess
        reached = margin >= 0.0 and excess <= 0.0
        if box_check and not reached:  # the linear model's answer with every input free in [0, p_max]
            lp = self._lp(y, jac, u_free, k_star, None)
            if lp is not None:
                du, result.box_margin_c, _ = lp
                cand = np.clip(u_free + du, 0.0, self.p_max)
                y_box, _ = self.simulate(self.full_trajectory(cand, n_all))
                result.box_resim_margin_c, result.box_resim_excess_c = self.margins(y_box, k_star)
                lin_pred = y[1:].ravel() + jac @ (cand - u_free).ravel()
                result.box_lin_error_c = float(np.max(np.abs(lin_pred - y_box[1:].ravel())))
        u_all = self.full_trajectory(u_free, n_all)
        n_check = max(n_all, int(round(self.check_s / self.ts)))
        y_cam = self.camera_run(self.full_trajectory(u_free, n_check))  # the tail held on, camera path
        result.powers_w, result.zones_c = u_all, y_cam
        t = np.arange(y_cam.shape[0]) * self.ts
        outside = np.flatnonzero(np.any(np.abs(y_cam - self.r) > self.band, axis=1))
        result.settling_s = float(t[outside[-1] + 1]) if outside.size and outside[-1] + 1 < t.size else None
        if not outside.size:
            result.settling_s = 0.0
        result.overshoot_c = float(np.max(y_cam - self.r))
        result.feasible = (
            margin >= 0.0
            and excess <= 0.0
            and result.settling_s is not None
            and result.settling_s <= tstar_s
            and result.overshoot_c <= self.t_over
        )
        result.elapsed_s = time.perf_counter() - t0
        return result
