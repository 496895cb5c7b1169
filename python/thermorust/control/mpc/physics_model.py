"""Control-oriented physics model of the heater bank and sheet: one lumped temperature per zone,
one per heater, built from the plant configuration (the adaptive MPC's model).

Per zone z (per unit sheet area, temperatures in kelvin) and per heater h::

    c dT_z/dt  = sum_h g_zh theta_h^4 - (gs_z + l_z) T_z^4 + l_z Ta^4 - h_c (T_z - Ta) + sum_w k_zw (T_w - T_z)
    C_h dtheta_h/dt = P_h - a (theta_h^4 - Ta^4) - b (theta_h - Ta)

with c = rho cp dz, h_c = h_top + h_bot, g_zh = alpha eps sigma area_factor F_{i->h} and
l_z = alpha sigma (2 - sum_h F_{i->h}) averaged over the sheet elements i under zone z's camera
region of interest (overlap-area weights), gs_z = sum_h g_zh, and k_zw the in-plane conduction
between neighbouring zones. These are the simulator's element equations (docs/design.md
section 2) lumped over the region the camera averages; the heater equation is the simulator's
own. Sag is not modelled (the nominal gap is used); the controller's disturbance estimate absorbs
what lumping and sag leave.

:meth:`ZoneLumpedModel.discretize` linearizes at an operating point and discretizes it exactly
(zero-order hold, matrix exponential of the affine system), keeping the affine term so the
prediction from a point away from equilibrium is right.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.linalg import expm

from thermorust import _core
from thermorust.config.plant import PlantConfig

FloatArray = npt.NDArray[np.float64]
SIGMA = 5.670374419e-8  # Stefan-Boltzmann, W/m2K4
KELVIN = 273.15


def _overlap(a0: float, a1: float, b0: float, b1: float) -> float:
    return max(0.0, min(a1, b1) - max(a0, b0))


def roi_weights(config: PlantConfig) -> FloatArray:
    """[Z, ny*nx] weights (rows sum to 1): the share of each sheet element in zone z's camera
    region of interest (the central roi_fraction of the zone), by overlap area."""
    s, zc = config.sheet, config.zones
    dx, dy = s.length_x_m / s.nx, s.width_y_m / s.ny
    w = np.zeros((zc.rows * zc.cols, s.nx * s.ny))
    for zr in range(zc.rows):
        for zcol in range(zc.cols):
            cx, cy = (zcol + 0.5) / zc.cols * s.length_x_m, (zr + 0.5) / zc.rows * s.width_y_m
            hx, hy = 0.5 * zc.roi_fraction_x / zc.cols * s.length_x_m, 0.5 * zc.roi_fraction_y / zc.rows * s.width_y_m
            for iy in range(s.ny):
                oy = _overlap(iy * dy, (iy + 1) * dy, cy - hy, cy + hy)
                if oy <= 0:
                    continue
                for ix in range(s.nx):
                    ox = _overlap(ix * dx, (ix + 1) * dx, cx - hx, cx + hx)
                    w[zr * zc.cols + zcol, iy * s.nx + ix] = ox * oy
    return w / w.sum(axis=1, keepdims=True)


def heater_rects(config: PlantConfig) -> list[tuple[float, float, float, float]]:
    """Heater faces (x0, x1, y0, y1) in sheet coordinates, heater index = row * cols + col."""
    s, h = config.sheet, config.heaters
    out = []
    for r in range(h.rows):
        for c in range(h.cols):
            cx = 0.5 * s.length_x_m + h.offset_x_m + (c - 0.5 * (h.cols - 1)) * h.pitch_x_m
            cy = 0.5 * s.width_y_m + h.offset_y_m + (r - 0.5 * (h.rows - 1)) * h.pitch_y_m
            out.append((cx - 0.5 * h.face_x_m, cx + 0.5 * h.face_x_m, cy - 0.5 * h.face_y_m, cy + 0.5 * h.face_y_m))
    return out


def element_view_factors(config: PlantConfig) -> FloatArray:
    """F_{element -> heater}, [ny*nx, H], exact closed form at the nominal gap (the Rust C-13 routine)."""
    s = config.sheet
    dx, dy = s.length_x_m / s.nx, s.width_y_m / s.ny
    rects = heater_rects(config)
    f = np.empty((s.nx * s.ny, len(rects)))
    for i in range(s.nx * s.ny):
        ix, iy = i % s.nx, i // s.nx
        e = (ix * dx, (ix + 1) * dx, iy * dy, (iy + 1) * dy)
        for h, r in enumerate(rects):
            f[i, h] = _core.view_factor_parallel(e, r, config.heaters.gap_m)
    return f


def _expm_augmented(m: FloatArray, n: int) -> FloatArray:
    """exp(m) for m = [[A, B, c], [0, 0, 0]] (A is n x n). With |A| small (the sample time is
    far below the plant's time constants) a Taylor series converges in a few products, and
    matrix products avoid LAPACK, whose threads cost 10-50x on a loaded 2-core machine; larger
    |A| goes to scipy's scaling-and-squaring Pade."""
    norm = float(np.abs(m[:n, :n]).sum(axis=0).max())
    if norm > 0.5:
        return np.asarray(expm(m))
    out = np.eye(m.shape[0]) + m
    term = m
    for k in range(2, 30):
        term = term @ m / k
        out += term
        if float(np.abs(term).max()) <= 1e-17 * float(np.abs(out).max()):
            break
    return out


@dataclass(frozen=True)
class DiscreteModel:
    """x+ = A x + B u + e (x = [T_z (K)..., theta_h (K)...]), y = C x (zone temperatures, K)."""

    A: FloatArray
    B: FloatArray
    e: FloatArray
    C: FloatArray


class ZoneLumpedModel:
    """The lumped model above for one plant configuration. States in kelvin, inputs in W."""

    def __init__(self, config: PlantConfig) -> None:
        if not isinstance(config, PlantConfig):
            raise ValueError(f"config must be a PlantConfig, got {type(config).__name__}")
        self.config = config
        s, hc, env = config.sheet, config.heaters, config.environment
        self.n_zones = config.zones.rows * config.zones.cols
        self.n_heaters = hc.rows * hc.cols
        f_elem = element_view_factors(config)
        w = roi_weights(config)
        alpha = s.absorptivity
        self.g = w @ (alpha * hc.emissivity * SIGMA * hc.area_factor * f_elem)  # [Z, H], W/m2K4
        self.gs = self.g.sum(axis=1)
        self.l_rad = w @ (alpha * SIGMA * (2.0 - f_elem.sum(axis=1)))  # [Z], W/m2K4
        self.c = s.density_kg_m3 * s.specific_heat_j_kgk * s.thickness_m  # J/m2K
        self.h_c = env.h_top_w_m2k + env.h_bot_w_m2k
        self.ta = env.ambient_c + KELVIN
        self.cap_h = hc.heat_capacity_j_k
        self.a_h, self.b_h = hc.loss_rad_w_k4, hc.loss_lin_w_k
        self.p_max_w = hc.p_max_w
        # Conduction between neighbouring zones, per unit area of the zone (W/m2K).
        zr, zcn = config.zones.rows, config.zones.cols
        wx, wy = s.length_x_m / zcn, s.width_y_m / zr
        kx = s.conductivity_w_mk * s.thickness_m * wy / wx / (wx * wy)
        ky = s.conductivity_w_mk * s.thickness_m * wx / wy / (wx * wy)
        k = np.zeros((self.n_zones, self.n_zones))
        for r in range(zr):
            for c in range(zcn):
                z = r * zcn + c
                if c + 1 < zcn:
                    k[z, z + 1] = k[z + 1, z] = kx
                if r + 1 < zr:
                    k[z, z + zcn] = k[z + zcn, z] = ky
        self.k_cond = k - np.diag(k.sum(axis=1))
        self.n_states = self.n_zones + self.n_heaters

    # ------------------------------------------------------------------ dynamics
    def derivative(self, x: npt.ArrayLike, u: npt.ArrayLike) -> FloatArray:
        """dx/dt (K/s) at state x (K) and heater powers u (W)."""
        x = np.asarray(x, dtype=np.float64)
        u = np.asarray(u, dtype=np.float64)
        t, th = x[: self.n_zones], x[self.n_zones :]
        ta, ta4 = self.ta, self.ta**4
        dt = (
            self.g @ th**4 - (self.gs + self.l_rad) * t**4 + self.l_rad * ta4 - self.h_c * (t - ta) + self.k_cond @ t
        ) / self.c
        dth = (u - self.a_h * (th**4 - ta4) - self.b_h * (th - ta)) / self.cap_h
        return np.concatenate([dt, dth])

    def jacobian(self, x: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """(df/dx, df/du) at x (analytic; f is affine in u)."""
        x = np.asarray(x, dtype=np.float64)
        z, h = self.n_zones, self.n_heaters
        t, th = x[:z], x[z:]
        a = np.zeros((z + h, z + h))
        a[:z, :z] = (np.diag(-4.0 * (self.gs + self.l_rad) * t**3 - self.h_c) + self.k_cond) / self.c
        a[:z, z:] = 4.0 * self.g * th[None, :] ** 3 / self.c
        a[z:, z:] = np.diag(-(4.0 * self.a_h * th**3 + self.b_h) / self.cap_h)
        b = np.zeros((z + h, h))
        b[z:, :] = np.eye(h) / self.cap_h
        return a, b

    def discretize(self, x_op: npt.ArrayLike, u_op: npt.ArrayLike, ts: float) -> DiscreteModel:
        """Linearize at (x_op, u_op) and discretize over ts with a zero-order hold, affine term kept."""
        x_op = np.asarray(x_op, dtype=np.float64)
        u_op = np.asarray(u_op, dtype=np.float64)
        a, b = self.jacobian(x_op)
        f0 = self.derivative(x_op, u_op)
        n, m = a.shape[0], b.shape[1]
        # In deviations from the operating point, so the exponential sees only small entries
        # (an affine column of absolute temperatures would cost extra squarings).
        big = np.zeros((n + m + 1, n + m + 1))
        big[:n, :n], big[:n, n : n + m], big[:n, -1] = a, b, f0
        phi = _expm_augmented(big * ts, n)
        ad, bd, gf = phi[:n, :n], phi[:n, n : n + m], phi[:n, -1]
        e = x_op - ad @ x_op - bd @ u_op + gf
        cmat = np.zeros((self.n_zones, n))
        cmat[:, : self.n_zones] = np.eye(self.n_zones)
        return DiscreteModel(A=ad, B=bd, e=e, C=cmat)

    def simulate(self, x0: npt.ArrayLike, powers_w: npt.ArrayLike, ts: float, substeps: int = 12) -> FloatArray:
        """Nonlinear open-loop response (RK4), states at the start of each row of ``powers_w``."""
        x = np.asarray(x0, dtype=np.float64).copy()
        p = np.asarray(powers_w, dtype=np.float64)
        out = np.empty((p.shape[0], x.shape[0]))
        h = ts / substeps
        for k in range(p.shape[0]):
            out[k] = x
            for _ in range(substeps):
                k1 = self.derivative(x, p[k])
                k2 = self.derivative(x + 0.5 * h * k1, p[k])
                k3 = self.derivative(x + 0.5 * h * k2, p[k])
                k4 = self.derivative(x + h * k3, p[k])
                x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        return out

    def steady_state(self, zone_refs_c: npt.ArrayLike) -> dict[str, FloatArray]:
        """Heater temperatures and powers holding ``zone_refs_c`` (deg C) in the lumped model:
        the zone equations are linear in theta^4, the heater equations give P from theta."""
        t = np.asarray(zone_refs_c, dtype=np.float64) + KELVIN
        if t.shape != (self.n_zones,):
            raise ValueError(f"zone_refs_c must have shape ({self.n_zones},), got {t.shape}")
        rhs = (self.gs + self.l_rad) * t**4 - self.l_rad * self.ta**4 + self.h_c * (t - self.ta) - self.k_cond @ t
        th4, *_ = np.linalg.lstsq(self.g, rhs, rcond=None)
        th = np.maximum(th4, self.ta**4) ** 0.25
        p = self.a_h * (th**4 - self.ta**4) + self.b_h * (th - self.ta)
        return {"heater_c": th - KELVIN, "powers_w": p}
