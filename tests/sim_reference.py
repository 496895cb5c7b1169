"""Independent, vectorised numpy implementation of the sheet_sim equations (docs/design.md section 2).

Written from the equations, not from the Rust code paths: view factors (C-13) for all
element x heater pairs at once, explicit Euler with the same fixed step, exact view factors
recomputed every step under sag, and the counter-based camera. Used by the agreement tests
and by benchmarks/sim_speed.py as the numpy baseline.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

SIGMA = 5.670374419e-8
KELVIN = 273.15
F64 = npt.NDArray[np.float64]


def view_factors(elem: F64, heat: F64, z: F64) -> F64:
    """F_{i->h} for element rects elem (N, 4) = (x0, x1, y0, y1), heater rects (H, 4), gaps z (N,)."""
    x = elem[:, None, [0, 1], None, None, None]  # i
    y = elem[:, None, None, [2, 3], None, None]  # j
    eta = heat[None, :, None, None, [2, 3], None]  # k
    xi = heat[None, :, None, None, None, [0, 1]]  # l
    u = x - xi
    v = y - eta
    z2 = (z**2)[:, None, None, None, None, None]
    su = np.sqrt(u * u + z2)
    sv = np.sqrt(v * v + z2)
    g = v * su * np.arctan(v / su) + u * sv * np.arctan(u / sv) - 0.5 * z2 * np.log(u * u + v * v + z2)
    sign = np.array([1.0, -1.0])
    s = sign[:, None, None, None] * sign[None, :, None, None] * sign[None, None, :, None] * sign[None, None, None, :]
    area = (elem[:, 1] - elem[:, 0]) * (elem[:, 3] - elem[:, 2])
    return (g * s).sum(axis=(2, 3, 4, 5)) / (2 * np.pi * area[:, None])


class ReferencePlant:
    """Same state layout as the Rust simulator: sheet (ny*nx,) row-major, heaters (H,), kelvin."""

    def __init__(self, cfg: dict[str, Any]) -> None:
        s, h, e = cfg["sheet"], cfg["heaters"], cfg["environment"]
        self.cfg = cfg
        self.nx, self.ny = s["nx"], s["ny"]
        lx, ly = s["length_x_m"], s["width_y_m"]
        self.dx, self.dy = lx / self.nx, ly / self.ny
        ix, iy = np.meshgrid(np.arange(self.nx), np.arange(self.ny))
        ix, iy = ix.ravel(), iy.ravel()
        self.elem = np.stack([ix * self.dx, (ix + 1) * self.dx, iy * self.dy, (iy + 1) * self.dy], 1)
        xc, yc = (ix + 0.5) * self.dx, (iy + 0.5) * self.dy
        self.shape = np.sin(np.pi * xc / lx) * np.sin(np.pi * yc / ly)
        r, c = np.meshgrid(np.arange(h["rows"]), np.arange(h["cols"]), indexing="ij")
        cx = 0.5 * lx + h["offset_x_m"] + (c.ravel() - 0.5 * (h["cols"] - 1)) * h["pitch_x_m"]
        cy = 0.5 * ly + h["offset_y_m"] + (r.ravel() - 0.5 * (h["rows"] - 1)) * h["pitch_y_m"]
        fx, fy = 0.5 * h["face_x_m"], 0.5 * h["face_y_m"]
        self.heat = np.stack([cx - fx, cx + fx, cy - fy, cy + fy], 1)
        self.area = self.dx * self.dy
        self.cap = s["density_kg_m3"] * s["specific_heat_j_kgk"] * s["thickness_m"] * self.area
        self.cx = s["conductivity_w_mk"] * s["thickness_m"] * self.dy / self.dx
        self.cy = s["conductivity_w_mk"] * s["thickness_m"] * self.dx / self.dy
        self.h_a = (e["h_top_w_m2k"] + e["h_bot_w_m2k"]) * self.area
        self.ta = e["ambient_c"] + KELVIN
        self.alpha = s["absorptivity"]
        self.dt = cfg["solver"]["dt_s"]
        self.t = np.full(self.nx * self.ny, self.ta)
        self.theta = np.full(len(self.heat), self.ta)
        self.p = np.zeros(len(self.heat))
        self._f_flat = view_factors(self.elem, self.heat, np.full(len(self.elem), h["gap_m"]))
        self.sag_s = 0.0  # amplitude used by the last step
        self.last_f = self._f_flat  # view factors used by the last step

    def sag_amplitude(self) -> float:
        g = self.cfg["sag"]
        tm = self.t.mean() - KELVIN
        if not g["enabled"] or tm <= g["glass_transition_c"]:
            return 0.0
        return g["max_m"] * (1.0 - np.exp(-(tm - g["glass_transition_c"]) / g["softening_scale_k"]))

    def view_factors_now(self) -> F64:
        s = self.sag_amplitude()
        self.sag_s = s
        if s == 0.0:
            self.last_f = self._f_flat
        else:
            self.last_f = view_factors(self.elem, self.heat, self.cfg["heaters"]["gap_m"] + s * self.shape)
        return self.last_f

    def derivatives(self) -> tuple[F64, F64]:
        h = self.cfg["heaters"]
        f = self.view_factors_now()
        t = self.t
        q_rad = (
            self.alpha * h["emissivity"] * SIGMA * h["area_factor"] * self.area * (f @ self.theta**4 - f.sum(1) * t**4)
        )
        q_conv = -self.h_a * (t - self.ta)
        q_loss = -self.alpha * SIGMA * self.area * (2.0 - f.sum(1)) * (t**4 - self.ta**4)
        tg = t.reshape(self.ny, self.nx)
        q = np.zeros_like(tg)
        dxf = self.cx * np.diff(tg, axis=1)  # flux from right neighbour into left
        q[:, :-1] += dxf
        q[:, 1:] -= dxf
        dyf = self.cy * np.diff(tg, axis=0)
        q[:-1, :] += dyf
        q[1:, :] -= dyf
        dt_sheet = (q_rad + q_conv + q_loss + q.ravel()) / self.cap
        loss_h = h["loss_rad_w_k4"] * (self.theta**4 - self.ta**4) + h["loss_lin_w_k"] * (self.theta - self.ta)
        return dt_sheet, (self.p - loss_h) / h["heat_capacity_j_k"]

    def step(self, dt: float | None = None) -> None:
        d_t, d_th = self.derivatives()
        h = self.dt if dt is None else dt
        self.t = self.t + h * d_t
        self.theta = self.theta + h * d_th

    def advance(self, seconds: float) -> None:
        n = int(np.floor(seconds / self.dt * (1 + 1e-12)))
        for _ in range(n):
            self.step()
        rem = seconds - n * self.dt
        if rem > 1e-9 * self.dt:
            self.step(rem)


# --- camera: the same counter-based generator, in numpy uint64 arithmetic -------------------
_M1, _M2, _GOLDEN = np.uint64(0xBF58476D1CE4E5B9), np.uint64(0x94D049BB133111EB), np.uint64(0x9E3779B97F4A7C15)


def _mix64(z: npt.NDArray[np.uint64]) -> npt.NDArray[np.uint64]:
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


def _norm_quantile(p: F64) -> F64:
    a = [
        -3.969683028665376e01,
        2.209460984245205e02,
        -2.759285104469687e02,
        1.383577518672690e02,
        -3.066479806614716e01,
        2.506628277459239e00,
    ]
    b = [
        -5.447609879822406e01,
        1.615858368580409e02,
        -1.556989798598866e02,
        6.680131188771972e01,
        -1.328068155288572e01,
    ]
    c = [
        -7.784894002430293e-03,
        -3.223964580411365e-01,
        -2.400758277161838e00,
        -2.549732539343734e00,
        4.374664141464968e00,
        2.938163982698783e00,
    ]
    d = [7.784695709041462e-03, 3.224671290700398e-01, 2.445134137142996e00, 3.754408661907416e00]

    def tail(q: F64) -> F64:
        return (((((c[0] * q + c[1]) * q + c[2]) * q + c[3]) * q + c[4]) * q + c[5]) / (
            (((d[0] * q + d[1]) * q + d[2]) * q + d[3]) * q + 1.0
        )

    out = np.empty_like(p)
    lo, hi = p < 0.02425, p > 1 - 0.02425
    mid = ~(lo | hi)
    out[lo] = tail(np.sqrt(-2 * np.log(p[lo])))
    out[hi] = -tail(np.sqrt(-2 * np.log(1 - p[hi])))
    q = p[mid] - 0.5
    r = q * q
    out[mid] = (
        (((((a[0] * r + a[1]) * r + a[2]) * r + a[3]) * r + a[4]) * r + a[5])
        * q
        / (((((b[0] * r + b[1]) * r + b[2]) * r + b[3]) * r + b[4]) * r + 1.0)
    )
    return out


class ReferenceCamera:
    """Frames as the Rust camera renders them: nearest-element pixels, 12-bit-quantile noise
    from a 64-bit hash per aligned 4-pixel block, counts = floor(T/0.04 + 0.5 + noise)."""

    def __init__(self, cfg: dict[str, Any]) -> None:
        c, s = cfg["camera"], cfg["sheet"]
        self.w, self.h = c["width_px"], c["height_px"]
        self.kpc = c["kelvin_per_count"]
        fy = (np.arange(self.h) + 0.5 - c["sheet_top_px"]) / (c["sheet_bottom_px"] - c["sheet_top_px"])
        fx = (np.arange(self.w) + 0.5 - c["sheet_left_px"]) / (c["sheet_right_px"] - c["sheet_left_px"])
        iy = np.minimum((fy * s["ny"]).astype(np.int64), s["ny"] - 1)
        ix = np.minimum((fx * s["nx"]).astype(np.int64), s["nx"] - 1)
        inside = ((fy >= 0) & (fy < 1))[:, None] & ((fx >= 0) & (fx < 1))[None, :]
        n = s["nx"] * s["ny"]
        self.elem = np.where(inside, iy[:, None] * s["nx"] + ix[None, :], n)  # n = background
        k = np.arange(4096)
        table = _norm_quantile((k + 0.5) / 4096)
        table /= np.sqrt(np.mean(table**2))
        self.noise = np.round(table * c["netd_k"] / self.kpc * 65536.0).astype(np.int64)
        self.bg_k = cfg["environment"]["ambient_c"] + KELVIN
        p = np.arange(self.w * self.h, dtype=np.uint64)
        self._block = (p >> np.uint64(2)) * _GOLDEN
        self._lane = np.uint64(16) * (p & np.uint64(3))

    def frame(self, sheet_k: F64, seed: int, index: int) -> npt.NDArray[np.uint16]:
        with np.errstate(over="ignore"):
            inner = _mix64(np.array([index], dtype=np.uint64) + np.uint64(0x632BE59BD9B4E019))
            key = _mix64(np.uint64(seed) ^ inner)
            h = _mix64(key + self._block)
        k = ((h >> self._lane) & np.uint64(4095)).astype(np.int64)
        ts = np.round((np.append(sheet_k, self.bg_k) / self.kpc + 0.5) * 65536.0).astype(np.int64)
        v = (ts[self.elem.ravel()] + self.noise[k]) >> 16
        return np.clip(v, 0, 0x3FFF).astype(np.uint16).reshape(self.h, self.w)


def zone_means_np(frame: npt.NDArray[np.uint16], rois: npt.NDArray[np.int64], kpc: float = 0.04) -> F64:
    return np.array([frame[r0:r1, c0:c1].astype(np.float64).mean() * kpc - KELVIN for r0, r1, c0, c1 in rois])
