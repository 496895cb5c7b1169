"""Is a reference map reachable on a plant, and if not, which zones miss it, which way, by how much.

Definition (one for the run, the report and the sweeps): a map r is *reachable* when a
steady-state heater power vector p with 0 <= p_j <= upper_j holds it (upper_j = p_max, or less
for a degraded heater, 0 for a dead one). It fails both ways: a heater would need more than its
upper bound (its zone cannot get hot enough), or less than zero (its neighbours' radiation alone
already overheats its zone; the paper's map on a 0.17 m gap is such a case).

Check: the steady-state inverse (:func:`thermorust.plant.simulated.steady_state`, Newton on the
Rust model) gives p for r; inside the bounds, r is reachable with margin min(upper - p, p). When
p leaves the bounds, or Newton finds no solution (a heater would need a surface below ambient),
the *nearest reachable map* is the constrained least-squares solution

    p* = argmin_{0 <= p <= upper} |T_ss(p) - r|^2,     nearest map = T_ss(p*),

with T_ss(p) the steady zone temperatures under constant powers p (forward simulation to steady
state, noise-free camera), solved by Gauss-Newton with box-constrained linear least squares
(``scipy.optimize.lsq_linear``) on a finite-difference Jacobian. Each zone's gap is
T_ss(p*) - r: negative = too cold (heaters at their upper bound), positive = too hot (heaters at
zero).

With ``max_over_c`` the nearest map is also kept from overheating: T_ss(p*) <= r + max_over_c in
every zone (each Gauss-Newton step a least-squares problem with those linear inequalities,
``scipy.optimize.minimize(method="SLSQP")``). This is the map a controller can be retargeted to
when a heater fails (control/mpc/narx_mpc.py, a reference governor): the plain nearest map may put
a zone several degrees above its reference to bring a dead heater's zone closer, and an overheated
zone ruins the part.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.optimize import lsq_linear, minimize

from thermorust.config.plant import PlantConfig
from thermorust.plant.simulated import SimulatedPlant, steady_state

FloatArray = npt.NDArray[np.float64]
TOL_W = 1e-6  # a power this far outside its bound still counts as inside (Newton's tolerance)
GAP_C = 0.05  # zones nearer than this to their reference are not listed as missing it


@dataclass
class Reachability:
    reachable: bool
    reference_c: FloatArray
    nearest_c: FloatArray  # the reference itself when reachable
    powers_w: FloatArray  # steady-state powers of nearest_c
    upper_w: FloatArray
    # (zone number from 1, gap C = nearest - reference): negative too cold, positive too hot
    zone_gaps: list[tuple[int, float]] = field(default_factory=list)
    # (heater number from 1, "upper" | "zero") for heaters at a bound in the nearest map
    heaters_at_bound: list[tuple[int, str]] = field(default_factory=list)
    method: str = "steady-state inverse"

    @property
    def margin_w(self) -> float:
        """Smallest distance of a steady-state power to its bounds (negative: outside)."""
        return float(np.min(np.minimum(self.upper_w - self.powers_w, self.powers_w)))

    def summary(self) -> str:
        if self.reachable:
            busiest = int(np.argmax(self.powers_w / np.maximum(self.upper_w, 1e-12)))
            return (
                f"reachable: steady-state powers {self.powers_w.min():.0f}..{self.powers_w.max():.0f} W, "
                f"margin {self.margin_w:.0f} W (busiest heater {busiest + 1} at {self.powers_w[busiest]:.0f} W)"
            )
        parts = []
        for z, gap in self.zone_gaps:
            way = "too cold" if gap < 0 else "too hot (neighbours overheat it)"
            parts.append(f"zone {z} {way} by {abs(gap):.2f} C")
        bounds = ", ".join(
            f"heater {h} at {'its upper bound' if b == 'upper' else 'zero'}" for h, b in self.heaters_at_bound
        )
        return "unreachable: " + "; ".join(parts) + (f" ({bounds})" if bounds else "")

    def to_dict(self) -> dict[str, Any]:
        return {
            "reachable": self.reachable,
            "reference_c": self.reference_c.tolist(),
            "nearest_c": self.nearest_c.tolist(),
            "powers_w": self.powers_w.tolist(),
            "upper_w": self.upper_w.tolist(),
            "margin_w": self.margin_w,
            "zone_gaps": [{"zone": z, "gap_c": g} for z, g in self.zone_gaps],
            "heaters_at_bound": [{"heater": h, "bound": b} for h, b in self.heaters_at_bound],
            "method": self.method,
            "summary": self.summary(),
        }


class _Forward:
    """T_ss(p): zone temperatures after a long run at constant powers (noise-free camera)."""

    def __init__(self, config: PlantConfig, settle_s: float) -> None:
        self.plant = SimulatedPlant(config.replace(camera={"netd_k": 0.0}), seed=0)
        self.settle_s = settle_s
        self.evaluations = 0

    def __call__(
        self, p: FloatArray, start: tuple[FloatArray, FloatArray] | None = None, settle_s: float | None = None
    ) -> FloatArray:
        self.plant.reset()
        if start is not None:
            self.plant.set_state(*start)
        self.plant.apply(p)
        self.plant.advance(self.settle_s if settle_s is None else settle_s)
        self.evaluations += 1
        return np.asarray(self.plant.zone_temperatures(), dtype=np.float64)

    def state(self) -> tuple[FloatArray, FloatArray]:
        return self.plant.sheet_temperatures(), self.plant.heater_temperatures()


def check_reachability(
    config: PlantConfig | None,
    reference_c: npt.ArrayLike,
    upper_w: npt.ArrayLike | None = None,
    *,
    settle_s: float = 4000.0,
    iterations: int = 4,
    max_over_c: float | None = None,
    weights: npt.ArrayLike | None = None,
) -> Reachability:
    """Reachability of ``reference_c`` (deg C, one per zone) on ``config`` (default: nominal) with
    per-heater upper bounds ``upper_w`` (default p_max; a dead heater 0, a degraded one its
    fraction of p_max); ``max_over_c``: the nearest map stays below reference + max_over_c;
    ``weights``: per-zone weights of the least-squares objective (default 1)."""
    cfg = config if config is not None else PlantConfig.default()
    r = np.asarray(reference_c, dtype=np.float64)
    if r.shape != (cfg.n_zones,) or not np.all(np.isfinite(r)):
        raise ValueError(f"reference_c must be {cfg.n_zones} finite temperatures, got shape {r.shape}")
    p_max = float(cfg.heaters.p_max_w)
    upper = np.full(cfg.n_heaters, p_max) if upper_w is None else np.asarray(upper_w, dtype=np.float64)
    if upper.shape != (cfg.n_heaters,) or np.any(upper < 0) or np.any(upper > p_max) or not np.all(np.isfinite(upper)):
        raise ValueError(f"upper_w must be {cfg.n_heaters} values in [0, {p_max:g}] W, got {upper_w!r}")
    w = np.ones(cfg.n_zones) if weights is None else np.asarray(weights, dtype=np.float64)
    if w.shape != (cfg.n_zones,) or not np.all(np.isfinite(w)) or np.any(w <= 0):
        raise ValueError(f"weights must be {cfg.n_zones} finite values > 0, got {weights!r}")
    sw = np.sqrt(w)
    if max_over_c is not None and not (np.isfinite(max_over_c) and max_over_c >= 0.0):
        raise ValueError(f"max_over_c = {max_over_c!r} must be a finite number >= 0 (or None)")
    p0: FloatArray | None
    try:
        p0 = np.asarray(steady_state(cfg, r)["powers_w"], dtype=np.float64)
    except ValueError:
        p0 = None  # no steady state at all (a heater would need a surface below ambient)
    if p0 is not None and np.all(p0 >= -TOL_W) and np.all(p0 <= upper + TOL_W):
        return Reachability(True, r, r.copy(), np.clip(p0, 0.0, upper), upper)
    fwd = _Forward(cfg, settle_s)
    p = np.clip(p0 if p0 is not None else 0.5 * upper, 0.0, upper)
    y = fwd(p)
    start = fwd.state()
    for _ in range(iterations):
        step = max(10.0, 0.05 * p_max)
        jac = np.empty((cfg.n_zones, cfg.n_heaters))
        for j in range(cfg.n_heaters):
            q = p.copy()
            q[j] = q[j] + step if q[j] + step <= p_max else q[j] - step
            jac[:, j] = (fwd(q, start, settle_s / 2) - y) / (q[j] - p[j])
        target = r - y + jac @ p  # linearized: T_ss(q) ~ y + J (q - p)
        sol = lsq_linear(sw[:, None] * jac, sw * target, bounds=(np.zeros_like(upper), np.maximum(upper, 1e-12)))
        p_new = np.clip(sol.x, 0.0, upper)
        if max_over_c is not None:
            p_new = _no_overheat(jac, target, upper, target + max_over_c, p_new, w)
        y = fwd(p_new, start)
        start = fwd.state()
        converged = float(np.max(np.abs(p_new - p))) < 0.5
        p = p_new
        if converged:
            break
    gaps = y - r
    zone_gaps = [(i + 1, float(g)) for i, g in enumerate(gaps) if abs(g) > GAP_C]
    at_bound = [(int(j) + 1, "upper") for j in np.flatnonzero(p >= upper - 0.5)] + [
        (int(j) + 1, "zero") for j in np.flatnonzero(p <= 0.5) if upper[j] > 0.5
    ]
    at_bound.sort()
    reachable = not zone_gaps
    return Reachability(reachable, r, y, p, upper, zone_gaps, at_bound, method="constrained least squares")


def _no_overheat(
    jac: FloatArray, target: FloatArray, upper: FloatArray, limit: FloatArray, p0: FloatArray, w: FloatArray
) -> FloatArray:
    """argmin sum w (J q - target)^2 over 0 <= q <= upper with J q <= limit (SLSQP from p0,
    rescaled to unit powers for conditioning)."""
    s = np.maximum(upper, 1e-9)
    js = jac * s[None, :]

    def fun(x: FloatArray) -> tuple[float, FloatArray]:
        res = js @ x - target
        return float(res @ (w * res)), 2.0 * js.T @ (w * res)

    cons = {"type": "ineq", "fun": lambda x: limit - js @ x, "jac": lambda x: -js}
    start = np.clip(np.minimum(p0 / s, 1.0), 0.0, 1.0)
    sol = minimize(
        fun,
        start,
        jac=True,
        bounds=[(0.0, 1.0)] * len(s),
        constraints=[cons],
        method="SLSQP",
        options={"maxiter": 500, "ftol": 1e-12},
    )
    return np.clip(sol.x, 0.0, 1.0) * s


def governor_map(
    config: PlantConfig | None,
    reference_c: npt.ArrayLike,
    upper_w: npt.ArrayLike,
    *,
    max_over_c: float = 0.0,
    tolerance_c: float = 1.0,
    weight_unreachable: float = 0.01,
) -> Reachability:
    """The map a reference governor retargets to when heaters are bounded by ``upper_w`` (a
    flagged heater at zero): first the plain nearest map; the zones it leaves more than
    ``tolerance_c`` off are the unreachable ones and weigh ``weight_unreachable`` in a second
    fit that also keeps every zone at most ``max_over_c`` above its reference. So the reachable
    zones are held as close as the plant allows and none is overheated to bring an unreachable one
    (a dead heater's own zone) a little closer."""
    plain = check_reachability(config, reference_c, upper_w)
    if plain.reachable:
        return plain
    r = plain.reference_c
    far = np.abs(plain.nearest_c - r) > tolerance_c
    w = np.where(far, weight_unreachable, 1.0)
    out = check_reachability(config, r, upper_w, max_over_c=max_over_c, weights=w)
    out.method = (
        f"reference governor (zones {', '.join(str(int(i) + 1) for i in np.flatnonzero(far)) or 'none'} unreachable)"
    )
    return out
