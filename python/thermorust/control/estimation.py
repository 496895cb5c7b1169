"""Measurements the controller can trust, and what it does without one.

- :class:`FrameGuard` (used by the runner) refuses a frame that is missing, non-finite,
  implausible, or *frozen*: bit-identical zone means to the previous frame. Camera noise (NETD
  ~0.05 K, quantisation 0.04 K) makes two real frames with 15 identical zone means practically
  impossible, while a camera or driver that repeats its buffer delivers exactly that.
- :class:`MeasurementHold` (used by a model-based controller) bridges a refused frame with the
  model's prediction of this sample, for at most ``max_missing`` consecutive samples; one more
  raises :class:`SafeStop`, after which the runner turns every heater off and ends the run.

A refused frame is passed to the controller as an all-NaN measurement (the Controller protocol's
"no valid measurement this sample").
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


class SafeStop(RuntimeError):
    """The controller cannot go on safely (no valid measurement for too long): heaters off, end."""


class FrameGuard:
    """Decides whether this sample's zone temperatures may be used; remembers the last frame."""

    def __init__(self, low_c: float = -40.0, high_c: float = 600.0) -> None:
        if not low_c < high_c:
            raise ValueError(f"low_c = {low_c} must be below high_c = {high_c}")
        self.low_c, self.high_c = float(low_c), float(high_c)
        self._last: FloatArray | None = None
        self.refused = 0

    def reset(self) -> None:
        self._last = None
        self.refused = 0

    def check(self, y: npt.ArrayLike | None) -> str | None:
        """None when ``y`` is usable, else the reason it is refused (``None`` input: no frame)."""
        if y is None:
            reason: str | None = "frame dropped"
        else:
            a = np.asarray(y, dtype=np.float64)
            if not np.all(np.isfinite(a)):
                reason = "non-finite zone temperatures"
            elif np.any(a < self.low_c) or np.any(a > self.high_c):
                reason = f"zone temperatures outside the plausible [{self.low_c:g}, {self.high_c:g}] C"
            elif self._last is not None and a.shape == self._last.shape and np.array_equal(a, self._last):
                reason = "frozen frame (identical to the previous one)"
            else:
                reason = None
            if reason is None or reason.startswith("frozen"):
                self._last = a.copy()
        if reason is not None:
            self.refused += 1
        return reason


def missing(y: npt.ArrayLike) -> bool:
    """True for the all-NaN "no valid measurement" of the Controller protocol."""
    return bool(np.all(np.isnan(np.asarray(y, dtype=np.float64))))


class MeasurementHold:
    """Counts consecutive samples without a measurement and allows up to ``max_missing``."""

    def __init__(self, max_missing: int) -> None:
        if isinstance(max_missing, bool) or not isinstance(max_missing, int) or max_missing < 0:
            raise ValueError(f"max_missing = {max_missing!r} must be an integer >= 0")
        self.max_missing = max_missing
        self.consecutive = 0
        self.total = 0

    def reset(self) -> None:
        self.consecutive = 0
        self.total = 0

    def measured(self) -> None:
        self.consecutive = 0

    def bridge(self, prediction: FloatArray) -> FloatArray:
        """The estimate to use for a missing sample, or :class:`SafeStop` past the limit."""
        self.consecutive += 1
        self.total += 1
        if self.consecutive > self.max_missing:
            raise SafeStop(
                f"no valid camera frame for {self.consecutive} consecutive samples "
                f"(max_missing_frames = {self.max_missing}): heaters off"
            )
        if not np.all(np.isfinite(prediction)):
            raise SafeStop("no valid camera frame and a non-finite model prediction: heaters off")
        return np.asarray(prediction, dtype=np.float64).copy()


# A35 datasheet NETD and the simulator's ROI size (64 x 25 pixels): the zone-mean noise used when
# neither the settings nor the plant say otherwise.
DEFAULT_NETD_K = 0.05
DEFAULT_ROI_PIXELS = 1600


def zone_mean_noise_c(netd_k: float, kelvin_per_count: float, n_pixels: npt.ArrayLike) -> FloatArray:
    """Standard deviation of a zone mean over ``n_pixels`` independent pixels: each pixel carries
    the camera's temporal noise (NETD) and a uniform quantisation error of one count
    (variance q^2 / 12), so sigma_zone = sqrt(NETD^2 + q^2 / 12) / sqrt(n)."""
    n = np.asarray(n_pixels, dtype=np.float64)
    if not (math.isfinite(netd_k) and netd_k >= 0):
        raise ValueError(f"netd_k = {netd_k!r} must be a finite number >= 0")
    if not (math.isfinite(kelvin_per_count) and kelvin_per_count > 0):
        raise ValueError(f"kelvin_per_count = {kelvin_per_count!r} must be a finite number > 0")
    if n.ndim != 1 or n.size == 0 or not np.all(n >= 1):
        raise ValueError(f"n_pixels = {n.tolist()} must be a non-empty list of pixel counts >= 1")
    return np.asarray(np.sqrt(netd_k**2 + kelvin_per_count**2 / 12.0) / np.sqrt(n), dtype=np.float64)


def plant_zone_noise_c(plant: Any) -> FloatArray | None:
    """Zone-mean noise of a plant whose camera model is known (the simulator: its camera's NETD,
    count size and rectangular ROIs, also under the fault wrappers, whose ``inner`` it is); None
    when the plant does not declare them (the rig)."""
    for _ in range(10):  # a fault wrapper's camera is its inner plant's
        if getattr(getattr(plant, "config", None), "camera", None) is not None or not hasattr(plant, "inner"):
            break
        plant = plant.inner
    config = getattr(plant, "config", None)
    camera = getattr(config, "camera", None)
    rois = getattr(plant, "rois", None)
    if camera is None or rois is None:
        return None
    r = np.asarray(rois)
    if r.ndim != 2 or r.shape[1] != 4:
        return None
    n = (r[:, 1] - r[:, 0]) * (r[:, 3] - r[:, 2])
    return zone_mean_noise_c(float(camera.netd_k), float(camera.kelvin_per_count), n)


class OutputKalman:
    """Extended Kalman filter of the zone temperatures and the offset-free disturbance.

    State at sample t: s = [T(t), ..., T(t-na+1), d] (Z (na + 1) values), on the NARX model
    T(t+1) = F(X_{t+1}) + d + w_T,  d(t+1) = d(t) + w_d,  y(t) = T(t) + v, with
    w_T ~ N(0, q_T^2), w_d ~ N(0, q_d^2) per zone and v ~ N(0, sigma_z^2) the zone-mean noise of
    the camera. The past inputs (and heater-filter states) are known exactly, so they are not
    estimated. The covariance is propagated with the model's Jacobian in the output lags
    (the controller's latest linearization), which is what makes it an EKF: a model whose
    autoregression amplifies differences of successive outputs (A_1 ~ 1.9, A_2 ~ -0.9 on the
    demo model) is fed the filtered outputs instead of the raw zone means.

    ``update(prediction, jac_lags, y)`` with ``prediction`` = F(X_t) (without d), ``jac_lags`` =
    [dF/dT(t-1), ..., dF/dT(t-na)] (each Z x Z) and ``y`` the measured T(t) or ``None`` (no valid
    frame: the prior is kept, the covariance grows).

    ``decoupled=True``: one small filter per zone (its own lags and d, (na + 1) x (na + 1)
    covariances), propagated with the diagonal of each A_k; the prior mean still uses the whole
    model. The cross-zone error covariances are dropped: O(Z) per sample instead of the full
    filter's O(Z^3) (about 100 ms CPU at 240 zones, na = 2), for large banks where the
    off-diagonal A_k entries are small next to the diagonal.
    """

    def __init__(
        self,
        n_zones: int,
        output_lags: int,
        measurement_c: npt.ArrayLike,
        process_c: float,
        disturbance_c: float,
        *,
        with_disturbance: bool = True,
        decoupled: bool = False,
    ) -> None:
        z, na = int(n_zones), int(output_lags)
        if z < 1 or na < 1:
            raise ValueError(f"n_zones = {n_zones}, output_lags = {output_lags} must be >= 1")
        r = np.broadcast_to(np.asarray(measurement_c, dtype=np.float64), (z,)).copy()
        if not np.all(np.isfinite(r)) or np.any(r <= 0):
            raise ValueError(f"measurement_c = {r.tolist()} must be finite and > 0")
        for name, v in (("process_c", process_c), ("disturbance_c", disturbance_c)):
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} = {v!r} must be a finite number >= 0")
        self.n_zones, self.na = z, na
        self.with_disturbance = bool(with_disturbance)
        self.n = z * (na + 1)
        self._r = np.diag(r**2)
        q = np.zeros(self.n)
        q[:z] = process_c**2
        if self.with_disturbance:
            q[z * na :] = disturbance_c**2
        self._q = np.diag(q)
        # transition of s: T(t+1) = sum_k A_k T(t-k+1) + d, the lags shift, d(t+1) = d(t)
        phi = np.zeros((self.n, self.n))
        if self.with_disturbance:
            phi[:z, z * na :] = np.eye(z)
            phi[z * na :, z * na :] = np.eye(z)
        for k in range(1, na):
            phi[k * z : (k + 1) * z, (k - 1) * z : k * z] = np.eye(z)
        self._phi = phi
        self.decoupled = bool(decoupled)
        m = na + 1  # per zone: T(t), ..., T(t-na+1), d
        phi_z = np.zeros((m, m))
        for k in range(1, na):
            phi_z[k, k - 1] = 1.0
        if self.with_disturbance:
            phi_z[0, na] = phi_z[na, na] = 1.0
        self._phi_zone = phi_z
        self._r_diag = r**2
        q_z = np.zeros((z, m, m))
        q_z[:, 0, 0] = process_c**2
        if self.with_disturbance:
            q_z[:, na, na] = disturbance_c**2
        self._q_zone = q_z
        self.reset(np.zeros(z))

    def reset(self, y0: npt.ArrayLike, d0: npt.ArrayLike | None = None) -> None:
        """Start from measured lags: ``y0`` is T(t) for every lag (shape (Z,)) or the rows T(t), ...,
        T(t-na+1) (shape (na, Z)); their noise is the uncertainty; d = d0 (default 0)."""
        z, na = self.n_zones, self.na
        y0 = np.asarray(y0, dtype=np.float64)
        if y0.shape == (z,):
            y0 = np.tile(y0, (na, 1))
        if y0.shape != (na, z) or not np.all(np.isfinite(y0)):
            raise ValueError(f"y0 must be {z} or {na} x {z} finite temperatures, got shape {y0.shape}")
        self.lags = y0.copy()  # rows T(t), ..., T(t-na+1): newest first
        self.d = np.zeros(z) if d0 is None else np.asarray(d0, dtype=np.float64).copy()
        p0 = np.zeros(self.n)
        p0[: z * na] = np.tile(np.diag(self._r), na)
        if self.with_disturbance:
            p0[z * na :] = np.diag(self._q)[z * na :] * 100.0  # d starts unknown at its own scale
        self.p = np.diag(p0)
        self.gain = np.zeros((self.n, z))
        if self.decoupled:  # p[i] = zone i's covariance of (T(t), ..., T(t-na+1), d); gain[i] its gain
            self.p = np.stack([np.diag(p0[i::z]) for i in range(z)])
            self.gain = np.zeros((z, na + 1))

    def update(self, prediction: npt.ArrayLike, jac_lags: list[FloatArray], y: FloatArray | None) -> FloatArray:
        """One sample: prior from the model, then the measurement (if any). Returns T(t) estimated."""
        z, na = self.n_zones, self.na
        if len(jac_lags) != na:
            raise ValueError(f"jac_lags has {len(jac_lags)} blocks; the filter has {na} output lags")
        prior_t = np.asarray(prediction, dtype=np.float64) + self.d
        if self.decoupled:
            return self._update_decoupled(prior_t, jac_lags, y)
        phi = self._phi  # the constant blocks are set once; the Jacobian's each sample
        for k, a_k in enumerate(jac_lags):
            phi[:z, k * z : (k + 1) * z] = a_k
        p: FloatArray = phi @ self.p @ phi.T + self._q
        s = np.concatenate([prior_t, self.lags[:-1].ravel(), self.d])
        if y is not None:
            innov = np.asarray(y, dtype=np.float64) - prior_t
            pht = p[:, :z]
            gain = np.linalg.solve(p[:z, :z] + self._r, pht.T).T  # K = P H' (H P H' + R)^-1
            s = s + gain @ innov
            p = p - gain @ pht.T
            p = 0.5 * (p + p.T)
            self.gain = np.asarray(gain, dtype=np.float64)
        if not (np.all(np.isfinite(s)) and np.all(np.isfinite(p))):
            raise FloatingPointError("non-finite Kalman estimate")
        self.p = p
        self.lags = s[: z * na].reshape(na, z)
        self.d = s[z * na :] if self.with_disturbance else np.zeros(z)
        return np.asarray(self.lags[0].copy(), dtype=np.float64)

    def _update_decoupled(self, prior_t: FloatArray, jac_lags: list[FloatArray], y: FloatArray | None) -> FloatArray:
        z, na = self.n_zones, self.na
        phi = np.broadcast_to(self._phi_zone, (z, na + 1, na + 1)).copy()
        for k, a_k in enumerate(jac_lags):
            phi[:, 0, k] = np.diagonal(a_k)
        p: FloatArray = phi @ self.p @ phi.transpose(0, 2, 1) + self._q_zone
        s = np.concatenate([prior_t[:, None], self.lags[:-1].T, self.d[:, None]], axis=1)  # (z, na + 1)
        if y is not None:
            innov = np.asarray(y, dtype=np.float64) - prior_t
            gain = p[:, :, 0] / (p[:, 0, 0] + self._r_diag)[:, None]
            s = s + gain * innov[:, None]
            p = p - gain[:, :, None] * p[:, None, 0, :]
            p = 0.5 * (p + p.transpose(0, 2, 1))
            self.gain = gain
        if not (np.all(np.isfinite(s)) and np.all(np.isfinite(p))):
            raise FloatingPointError("non-finite Kalman estimate")
        self.p = p
        self.lags = np.ascontiguousarray(s[:, :na].T)
        self.d = s[:, na].copy() if self.with_disturbance else np.zeros(z)
        return np.asarray(self.lags[0].copy(), dtype=np.float64)

    def state(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        return self.lags.copy(), self.d.copy(), self.p.copy()

    def restore(self, state: tuple[FloatArray, FloatArray, FloatArray]) -> None:
        self.lags, self.d, self.p = (a.copy() for a in state)
