"""MPC-guided learned policy: a small MLP that imitates the NARX-MPC, evaluated with numpy only.

The policy maps what the camera and the controller's own history give at sample t to the heater
commands u(t), scaled by p_max::

    e = r - y(t)
    x = [e / 50, tanh(e / 1), (y(t) - y(t-1)) / 5, (r - T_ref) / 150, u(t-1) / p_max, u(t-2) / p_max]
    N(x) = W3 tanh(W2 tanh(W1 (x - mean) / std + b1) + b2) + b3
    u(t) = clip(u(t-1) + p_max * (N(x') - N(x_a) + I), 0, p_max)

(temperatures in deg C, T_ref = 21 C). The network gives the move, not the level (velocity
form). x' is x with the error seen through an optional dead zone (``dead_zone_c``, default 0:
x' = x). The anchor x_a and the integral term I (K_I from the steady-state solver, fixed at
training; :func:`thermorust.experiments.imitation.integral_gain`) depend on the format version:

- version 2 (the default): x_a is x at rest on the reference (e = 0, y(t) = y(t-1),
  u(t-2) = u(t-1), same r and u(t-1)), so the move is exactly zero at rest on the reference
  whatever the fit's error; I = g K_I e with one bank-wide g = clip((4 - max|e|) / 2, 0, 1).
- version 3 (``gated``): x_a is x at rest with the error g * e, g_z = clip((4 - |e_z|) / 2, 0, 1)
  per zone (through the dead zone too), and I = K_I (g * e). With every zone within 2 C and the
  loop at rest x' = x_a, so only I acts and the only rest point inside the bounds is e = 0; the
  network keeps its moves from dy and u(t-1) - u(t-2) there, not from a standing error.

- version 4 (``position``, the training default): the network gives the level, not the move:
  u(t) = clip(u_ff(r) + p_max (N(x) - a N(x_rest) + z), 0, p_max) on the features
  [e/50, tanh(e/fine_error_c), dy/5, dy1/5, (r - 21)/150] (no past inputs), with u_ff(r) = u0 +
  J (r - r0) the steady-state powers linearized at the training map, a = 1 with the anchor (x_rest:
  errors, dy and dy1 zero), and z the integral state, the only accumulating term (clamped at
  the bounds; per-zone weights gated on |e| and |dy| with ``integral_rest_dy_c``).

- version 5 (version 4 with ``damping_samples`` k_d > 0, the training default): the command less
  k_d J (g_e * dy), dy = y(t) - y(t-1), g_e = clip((outer - |e_z|)/(outer - inner), 0, 1) per
  zone: damping near the reference, where the network's own loop is lightly damped.

Measured effects, and why versions 2 and 3 are no longer the default: benchmarks/RESULTS.md section 19.
It needs no heater temperatures and no model at run time: one matrix product per layer on two rows. Training
(:mod:`thermorust.experiments.imitation`) fits the weights with scipy's L-BFGS on the analytic
gradient (:func:`fit_mlp`); no deep-learning framework is needed at training or inference.

File format: JSON, ``{"format": "thermorust-mlp-policy", "version": 2, 3, 4 or 5, ...}`` with the weights
as nested lists, ``integral_gain`` (or null), ``dead_zone_c`` and ``sha256``, the checksum of the
canonical JSON of everything else, so a file edited by hand or truncated is refused instead of
driving the heaters. Version 1 files (no anchor, no integral term) load and run as before.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from thermorust.control.estimation import MeasurementHold, missing
from thermorust.control.protocol import ControlStep, SignalSpec
from thermorust.plant.protocol import Capability

FloatArray = npt.NDArray[np.float64]
FORMAT = "thermorust-mlp-policy"
VERSION = 5
# 1: no rest anchor (the raw network output is the move); 2: anchor at e = 0; 3: gated anchor;
# 4: position form (level = feed-forward + network + integral state)
READABLE_VERSIONS = (1, 2, 3, 4, 5)
FEATURES = "e/50, tanh(e/1), dy/5, (r-21)/150, u1/pmax, u2/pmax"
FEATURES_POSITION = "e/50, tanh(e/fine_error_c), dy/5, dy1/5, (r-21)/150"
OUTPUT = "move/pmax"
OUTPUT_ANCHORED = "move/pmax = N(x) - N(x at rest on the reference)"
OUTPUT_GATED = "move/pmax = N(x) - N(x at rest with error g*e) + K_I (g*e), g_z = clip((4 - |e_z|)/2, 0, 1)"
OUTPUT_POSITION = (
    "u/pmax = (u0 + J (r - r0))/pmax + N(x) - anchor N(x at rest on the reference) + z, "
    "z <- z + g K_I e unless the heater is clipped that way, g = clip((outer - max|e|)/(outer - inner), 0, 1)"
)
OUTPUT_DAMPED = OUTPUT_POSITION + (
    "; minus damping_samples J (g_e * dy)/pmax, g_e = clip((outer - |e_z|)/(outer - inner), 0, 1) per zone"
)
OUTPUTS = {1: OUTPUT, 2: OUTPUT_ANCHORED, 3: OUTPUT_GATED, 4: OUTPUT_POSITION, 5: OUTPUT_DAMPED}
FEATURE_NAMES = {1: FEATURES, 2: FEATURES, 3: FEATURES, 4: FEATURES_POSITION, 5: FEATURES_POSITION}
E_SCALE, DY_SCALE, R_SCALE, R_OFFSET = 50.0, 5.0, 150.0, 21.0
E_FINE = 1.0  # tanh(e / 1 C): resolution near the reference, where the steady error is decided
INTEGRAL_INNER_C, INTEGRAL_OUTER_C = 2.0, 4.0  # the integral term: full weight inside, none beyond

LEARNED_SIGNALS: Mapping[str, SignalSpec] = {
    "move_w": SignalSpec("heaters", "W", "network output: the move from the last input, before clipping", "du{i}_w"),
}


def policy_features(
    y: FloatArray, y_prev: FloatArray, r: FloatArray, u1: FloatArray, u2: FloatArray, p_max_w: float
) -> FloatArray:
    """The feature vector above (one sample) or matrix (rows of samples)."""
    e = r - y
    parts = [e / E_SCALE, np.tanh(e / E_FINE), (y - y_prev) / DY_SCALE, (r - R_OFFSET) / R_SCALE]
    return np.concatenate([*parts, u1 / p_max_w, u2 / p_max_w], axis=-1)


def position_features(
    y: FloatArray, y1: FloatArray, y2: FloatArray, r: FloatArray, fine_error_c: float = E_FINE
) -> FloatArray:
    """The version-4 features: no past inputs (a network fed u(t-1) learns u(t) ~ u(t-1) + f(e), an
    integrator of its own), the last two temperature changes instead (dy1 = y(t-1) - y(t-2) stands
    in for the heaters' stored heat). ``fine_error_c`` sets the fine error feature's scale: the
    smaller, the steeper the level the network can learn near the reference."""
    e = r - y
    dy, dy1 = (y - y1) / DY_SCALE, (y1 - y2) / DY_SCALE
    parts = [e / E_SCALE, np.tanh(e / fine_error_c), dy, dy1, (r - R_OFFSET) / R_SCALE]
    return np.concatenate(parts, axis=-1)


def rest_features(features: npt.ArrayLike, n_zones: int, n_heaters: int) -> FloatArray:
    """The features at rest on the reference (e = 0, dy = 0, u(t-2) = u(t-1)), same r and u(t-1)."""
    x = np.array(features, dtype=np.float64, copy=True)
    z, h = n_zones, n_heaters
    x[..., : 3 * z] = 0.0
    x[..., 4 * z + h : 4 * z + 2 * h] = x[..., 4 * z : 4 * z + h]
    return x


def zone_weights(features: npt.ArrayLike, n_zones: int) -> FloatArray:
    """g_z = clip((4 C - |e_z|) / 2 C, 0, 1) per zone: 1 within 2 C of the reference, 0 beyond 4 C."""
    e = np.asarray(features, dtype=np.float64)[..., :n_zones] * E_SCALE
    return np.asarray(np.clip((INTEGRAL_OUTER_C - np.abs(e)) / (INTEGRAL_OUTER_C - INTEGRAL_INNER_C), 0.0, 1.0))


def gated_rest_features(features: npt.ArrayLike, n_zones: int, n_heaters: int) -> FloatArray:
    """The version-3 anchor: the features at rest (dy = 0, u(t-2) = u(t-1)), same r and u(t-1),
    with the error g * e (both error blocks)."""
    x = rest_features(features, n_zones, n_heaters)
    e = np.asarray(features, dtype=np.float64)[..., :n_zones] * E_SCALE * zone_weights(features, n_zones)
    x[..., :n_zones] = e / E_SCALE
    x[..., n_zones : 2 * n_zones] = np.tanh(e / E_FINE)
    return x


def anchor_inputs(
    features: npt.ArrayLike, n_zones: int, n_heaters: int, dead_zone_c: float, gated: bool = True
) -> FloatArray:
    """The anchor as the network sees it: version 3 (``gated``) the gated rest features through the
    dead zone, version 2 the rest on the reference (error 0, which the dead zone leaves at 0)."""
    if not gated:
        return rest_features(features, n_zones, n_heaters)
    return network_inputs(gated_rest_features(features, n_zones, n_heaters), n_zones, dead_zone_c)


def network_inputs(features: npt.ArrayLike, n_zones: int, dead_zone_c: float) -> FloatArray:
    """The features as the network sees them: the error through a dead zone, sign(e) max(|e| - dz, 0),
    in both error blocks (the integral term alone acts on errors within dz: the network cannot
    hold the loop at rest with a small error). dz = 0: the features unchanged."""
    x = np.asarray(features, dtype=np.float64)
    if dead_zone_c <= 0.0:
        return x
    x = x.copy()
    e = x[..., :n_zones] * E_SCALE
    e_dz = np.sign(e) * np.maximum(np.abs(e) - dead_zone_c, 0.0)
    x[..., :n_zones] = e_dz / E_SCALE
    x[..., n_zones : 2 * n_zones] = np.tanh(e_dz / E_FINE)
    return x


def integral_weight(
    features: npt.ArrayLike, n_zones: int, band_c: tuple[float, float] = (INTEGRAL_INNER_C, INTEGRAL_OUTER_C)
) -> FloatArray:
    """Weight of the integral term: g = clip((4 C - max|e|) / 2 C, 0, 1), 1 with every zone within
    2 C of its reference, 0 beyond 4 C (no integration during the heat-up); ``band_c`` = (inner,
    outer) other than (2, 4) C in version 4."""
    inner, outer = band_c
    e = np.asarray(features, dtype=np.float64)[..., :n_zones] * E_SCALE
    return np.asarray(np.clip((outer - np.max(np.abs(e), axis=-1)) / (outer - inner), 0.0, 1.0))


def rest_weights(
    features: npt.ArrayLike, n_zones: int, band_c: tuple[float, float], dy_band_c: tuple[float, float]
) -> FloatArray:
    """Version 4 with a rest gate, per zone: g_z = clip((outer - |e_z|) / (outer - inner), 0, 1) x
    clip((dy_outer - |dy_z|) / (dy_outer - dy_inner), 0, 1). The zone integrates only once its
    temperature has stopped moving: not during the approach, which would wind the state up, but
    wherever a plant the feed-forward does not know leaves the zone at rest off its reference."""
    x = np.asarray(features, dtype=np.float64)
    e = x[..., :n_zones] * E_SCALE
    dy = x[..., 2 * n_zones : 3 * n_zones] * DY_SCALE
    (inner, outer), (d_in, d_out) = band_c, dy_band_c
    g_e = np.clip((outer - np.abs(e)) / (outer - inner), 0.0, 1.0)
    return np.asarray(g_e * np.clip((d_out - np.abs(dy)) / (d_out - d_in), 0.0, 1.0))


def position_rest_features(features: npt.ArrayLike, n_zones: int) -> FloatArray:
    """The version-4 anchor: the features at rest on the reference (both error blocks, dy and dy1
    zero), same r."""
    x = np.array(features, dtype=np.float64, copy=True)
    x[..., : 4 * n_zones] = 0.0
    return x


def integral_term(
    features: npt.ArrayLike,
    gain: FloatArray,
    n_zones: int,
    per_zone: bool = True,
    band_c: tuple[float, float] = (INTEGRAL_INNER_C, INTEGRAL_OUTER_C),
) -> FloatArray:
    """K_I (g * e) with per-zone weights (version 3), or g K_I e with the bank-wide weight
    (``per_zone=False``, version 2); fraction of p_max per sample, one feature vector or rows."""
    x = np.asarray(features, dtype=np.float64)
    e = x[..., :n_zones] * E_SCALE
    if per_zone:
        return np.asarray((zone_weights(x, n_zones) * e) @ gain.T)
    return np.asarray(integral_weight(x, n_zones, band_c)[..., None] * (e @ gain.T))


def n_features(n_zones: int, n_heaters: int, position: bool = False) -> int:
    return 5 * n_zones if position else 4 * n_zones + 2 * n_heaters


def _canonical(doc: Mapping[str, Any]) -> bytes:
    return json.dumps({k: v for k, v in doc.items() if k != "sha256"}, sort_keys=True, separators=(",", ":")).encode()


@dataclass
class MlpPolicy:
    """tanh MLP with standardized inputs and a linear output: the move per heater, fraction of p_max."""

    weights: list[FloatArray]
    biases: list[FloatArray]
    x_mean: FloatArray
    x_std: FloatArray
    n_zones: int
    n_heaters: int
    p_max_w: float
    sample_time_s: float
    info: dict[str, Any] = field(default_factory=dict)
    rest_anchor: bool = True  # move = N(x) - N(x_rest); False: move = N(x) (format version 1)
    integral_gain: FloatArray | None = None  # K_I [H, Z], fraction of p_max per sample per deg C (version 2)
    dead_zone_c: float = 0.0  # the network sees the error less this (0 within it); version 2
    gated: bool = False  # True: version 3, anchor at the gated error, per-zone integral weights; False: version 2
    # Version 4, position form: u = u_ff(r) + p_max (N(x) + z), u_ff(r) = u0 + J (r - r0) the
    # steady-state powers linearized at the training map, z the integral state (LearnedPolicyController)
    position: bool = False
    feedforward_u0_w: FloatArray | None = None  # u0 [H], W
    feedforward_r0_c: FloatArray | None = None  # r0 [Z], C
    feedforward_jacobian: FloatArray | None = None  # J [H, Z], W/C
    fine_error_c: float = E_FINE  # version 4: the fine error feature is tanh(e / fine_error_c)
    position_anchor: bool = False  # version 4: N(x) - N(x at rest on the reference) instead of N(x)
    integral_band_c: tuple[float, float] = (INTEGRAL_INNER_C, INTEGRAL_OUTER_C)  # version 4: g's (inner, outer)
    # version 4: per-zone weights gated on |dy| as well (rest_weights), (inner, outer) C per sample;
    # None: one bank-wide g on max|e|
    integral_rest_dy_c: tuple[float, float] | None = None
    # version 5 (version 4 with damping): the command less damping_samples J (g_e * dy), dy = y(t) - y(t-1)
    # per zone and g_e the integral band's weight on |e_z|: a derivative term near the reference,
    # through the feed-forward's Jacobian (W per C/sample = samples x W/C); 0: none (version 4)
    damping_samples: float = 0.0

    def __post_init__(self) -> None:
        if len(self.weights) != len(self.biases) or not self.weights:
            raise ValueError(f"policy has {len(self.weights)} weight and {len(self.biases)} bias arrays")
        if self.position and (self.gated or not self.rest_anchor):
            raise ValueError("a position-form policy (version 4) has neither the gated nor the missing anchor")
        n_in = n_features(self.n_zones, self.n_heaters, self.position)
        dims = [n_in] + [int(np.asarray(b).size) for b in self.biases]
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            if np.asarray(w).shape != (dims[i + 1], dims[i]) or np.asarray(b).shape != (dims[i + 1],):
                raise ValueError(
                    f"layer {i}: weights {np.asarray(w).shape}, biases {np.asarray(b).shape}; expected "
                    f"({dims[i + 1]}, {dims[i]}) and ({dims[i + 1]},)"
                )
        if dims[-1] != self.n_heaters:
            raise ValueError(f"policy output has {dims[-1]} values; the bank has {self.n_heaters} heaters")
        if np.asarray(self.x_mean).shape != (n_in,) or np.asarray(self.x_std).shape != (n_in,):
            raise ValueError(f"x_mean and x_std must have {n_in} values (the features {FEATURE_NAMES[self.version]})")
        if not np.all(np.asarray(self.x_std) > 0):
            raise ValueError("x_std must be > 0")
        self.weights = [np.ascontiguousarray(w, dtype=np.float64) for w in self.weights]
        self.biases = [np.ascontiguousarray(b, dtype=np.float64) for b in self.biases]
        self.x_mean = np.asarray(self.x_mean, dtype=np.float64)
        self.x_std = np.asarray(self.x_std, dtype=np.float64)
        if self.integral_gain is not None:
            self.integral_gain = np.ascontiguousarray(self.integral_gain, dtype=np.float64)
            want = (self.n_heaters, self.n_zones)
            if self.integral_gain.shape != want or not self.rest_anchor:
                raise ValueError(
                    f"integral_gain: shape {self.integral_gain.shape}; expected {want}, with the rest anchor"
                )
        if not (np.isfinite(self.dead_zone_c) and self.dead_zone_c >= 0.0) or (
            self.dead_zone_c and not self.rest_anchor
        ):
            raise ValueError(f"dead_zone_c = {self.dead_zone_c!r}: allowed a number >= 0 (C), with the rest anchor")
        ff = (self.feedforward_u0_w, self.feedforward_r0_c, self.feedforward_jacobian)
        if self.position:
            if self.integral_gain is None or any(a is None for a in ff) or self.dead_zone_c:
                raise ValueError("a position-form policy needs integral_gain and the feed-forward, and no dead zone")
            self.feedforward_u0_w = np.ascontiguousarray(self.feedforward_u0_w, dtype=np.float64)
            self.feedforward_r0_c = np.ascontiguousarray(self.feedforward_r0_c, dtype=np.float64)
            self.feedforward_jacobian = np.ascontiguousarray(self.feedforward_jacobian, dtype=np.float64)
            shapes = (self.feedforward_u0_w.shape, self.feedforward_r0_c.shape, self.feedforward_jacobian.shape)
            want_ff = ((self.n_heaters,), (self.n_zones,), (self.n_heaters, self.n_zones))
            if shapes != want_ff:
                raise ValueError(f"feed-forward u0, r0, J: shapes {shapes}; expected {want_ff}")
        elif (
            any(a is not None for a in ff)
            or self.fine_error_c != E_FINE
            or self.position_anchor
            or tuple(self.integral_band_c) != (INTEGRAL_INNER_C, INTEGRAL_OUTER_C)
            or self.integral_rest_dy_c is not None
        ):
            raise ValueError(
                "the feed-forward, fine_error_c, position_anchor and integral_band_c belong to a position-form "
                "policy (version 4) only"
            )
        band = tuple(float(v) for v in self.integral_band_c)
        if len(band) != 2 or not (np.all(np.isfinite(band)) and 0.0 <= band[0] < band[1]):
            raise ValueError(f"integral_band_c = {self.integral_band_c!r}: allowed (inner, outer), 0 <= inner < outer")
        self.integral_band_c = (band[0], band[1])
        if self.integral_rest_dy_c is not None:
            dyb = tuple(float(v) for v in self.integral_rest_dy_c)
            if len(dyb) != 2 or not (np.all(np.isfinite(dyb)) and 0.0 <= dyb[0] < dyb[1]):
                raise ValueError(
                    f"integral_rest_dy_c = {self.integral_rest_dy_c!r}: allowed None or (inner, outer), "
                    "0 <= inner < outer (C per sample)"
                )
            self.integral_rest_dy_c = (dyb[0], dyb[1])
        kd = self.damping_samples
        if isinstance(kd, bool) or not (np.isfinite(kd) and kd >= 0.0) or (kd and not self.position):
            raise ValueError(
                f"damping_samples = {kd!r}: allowed a number >= 0 (samples), and > 0 only in the position form"
            )
        self.damping_samples = float(kd)
        if not (np.isfinite(self.fine_error_c) and self.fine_error_c > 0):
            raise ValueError(f"fine_error_c = {self.fine_error_c!r}: allowed a number > 0 (C)")
        fine = [] if self.integral_gain is None else [self.integral_gain]
        fine += [a for a in ff if a is not None and self.position]
        for a in [*self.weights, *self.biases, self.x_mean, self.x_std, *fine]:
            if not np.all(np.isfinite(a)):
                raise ValueError("policy weights must be finite")

    def forward(self, features: npt.ArrayLike) -> FloatArray:
        """The move (fraction of p_max) for one feature vector or a matrix of rows: N(x) - N(x_rest)
        with the rest anchor, N(x) without."""
        x = np.asarray(features, dtype=np.float64)
        if self.position:  # version 4: the network's part of the level
            if not self.position_anchor:
                return self.network(x)
            both = self.network(np.stack([x, position_rest_features(x, self.n_zones)]))
            return np.asarray(both[0] - both[1])
        if not self.rest_anchor:
            return self.network(x)
        xn = network_inputs(x, self.n_zones, self.dead_zone_c)
        xa = anchor_inputs(x, self.n_zones, self.n_heaters, self.dead_zone_c, self.gated)
        both = self.network(np.stack([xn, xa]))
        move = both[0] - both[1]
        if self.integral_gain is not None:
            move = move + integral_term(x, self.integral_gain, self.n_zones, self.gated)
        return np.asarray(move)

    def damping(self, features: npt.ArrayLike) -> FloatArray:
        """damping_samples J (g_e * dy) [W] for one feature vector (version 5; zero without damping)."""
        x = np.asarray(features, dtype=np.float64)
        if not self.damping_samples:
            return np.zeros(self.n_heaters)
        assert self.feedforward_jacobian is not None  # position form (__post_init__)
        z = self.n_zones
        e, dy = x[:z] * E_SCALE, x[2 * z : 3 * z] * DY_SCALE
        inner, outer = self.integral_band_c
        g = np.clip((outer - np.abs(e)) / (outer - inner), 0.0, 1.0)
        return np.asarray(self.damping_samples * (self.feedforward_jacobian @ (g * dy)))

    def feedforward(self, reference_c: npt.ArrayLike) -> FloatArray:
        """u_ff(r) = u0 + J (r - r0), W (version 4): the steady-state powers at the training map,
        to first order in the map."""
        if self.feedforward_u0_w is None or self.feedforward_r0_c is None or self.feedforward_jacobian is None:
            raise ValueError("this policy has no feed-forward (it is not a position-form, version-4 policy)")
        dr = np.asarray(reference_c, dtype=np.float64) - self.feedforward_r0_c
        return np.asarray(self.feedforward_u0_w + dr @ self.feedforward_jacobian.T)

    def network(self, features: npt.ArrayLike) -> FloatArray:
        """N(x): the raw network output for one feature vector or rows (any leading axes)."""
        h = (np.asarray(features, dtype=np.float64) - self.x_mean) / self.x_std
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = h @ w.T + b
            if i < last:
                h = np.tanh(h)
        return np.asarray(h)

    # ------------------------------------------------------------------ files
    @property
    def version(self) -> int:
        """The file format version this policy's arithmetic is."""
        if self.position:
            return 5 if self.damping_samples else 4
        return 1 if not self.rest_anchor else (3 if self.gated else 2)

    def to_dict(self) -> dict[str, Any]:
        doc: dict[str, Any] = {
            "format": FORMAT,
            "version": self.version,
            "features": FEATURE_NAMES[self.version],
            "activation": "tanh",
            "output": OUTPUTS[self.version],
            "n_zones": self.n_zones,
            "n_heaters": self.n_heaters,
            "p_max_w": self.p_max_w,
            "sample_time_s": self.sample_time_s,
            "x_mean": self.x_mean.tolist(),
            "x_std": self.x_std.tolist(),
            "layers": [
                {"weights": w.tolist(), "biases": b.tolist()} for w, b in zip(self.weights, self.biases, strict=True)
            ],
            "integral_gain": None if self.integral_gain is None else self.integral_gain.tolist(),
            "dead_zone_c": self.dead_zone_c,
            "info": self.info,
        }
        if self.position:
            assert self.feedforward_u0_w is not None and self.feedforward_r0_c is not None
            assert self.feedforward_jacobian is not None
            doc["feedforward"] = {
                "u0_w": self.feedforward_u0_w.tolist(),
                "r0_c": self.feedforward_r0_c.tolist(),
                "jacobian_w_per_c": self.feedforward_jacobian.tolist(),
            }
            doc["fine_error_c"] = self.fine_error_c
            doc["anchor"] = self.position_anchor
            doc["integral_band_c"] = list(self.integral_band_c)
            doc["integral_rest_dy_c"] = None if self.integral_rest_dy_c is None else list(self.integral_rest_dy_c)
            if self.damping_samples:
                doc["damping_samples"] = self.damping_samples
        doc["sha256"] = hashlib.sha256(_canonical(doc)).hexdigest()
        return doc

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_dict()) + "\n", encoding="utf-8")
        return path

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any]) -> MlpPolicy:
        if doc.get("format") != FORMAT:
            raise ValueError(f"policy format = {doc.get('format')!r}; expected {FORMAT!r}")
        version = doc.get("version")
        if version not in READABLE_VERSIONS:
            raise ValueError(f"policy version = {version!r}; this thermorust reads versions {list(READABLE_VERSIONS)}")
        got = (doc.get("features"), doc.get("activation"), doc.get("output"))
        want_kind = (FEATURE_NAMES[version], "tanh", OUTPUTS[version])
        if got != want_kind:
            raise ValueError(f"policy features/activation/output {got!r} unknown; expected {want_kind!r}")
        want = hashlib.sha256(_canonical(doc)).hexdigest()
        if doc.get("sha256") != want:
            raise ValueError(f"policy checksum sha256 = {doc.get('sha256')!r} does not match its content ({want})")
        layers = doc["layers"]
        ff = doc.get("feedforward") if version >= 4 else None
        if version >= 4 and not isinstance(ff, Mapping):
            raise ValueError("a version-4 policy file needs its feedforward table (u0_w, r0_c, jacobian_w_per_c)")
        absent = [k for k in ("fine_error_c", "anchor", "integral_band_c") if version >= 4 and k not in doc]
        absent += ["damping_samples"] if version == 5 and "damping_samples" not in doc else []
        absent += [k for k in ("u0_w", "r0_c", "jacobian_w_per_c") if ff is not None and k not in ff]
        if absent:
            raise ValueError(f"version-4 policy file: missing {absent}")

        def ff_array(key: str) -> FloatArray | None:
            return None if ff is None else np.asarray(ff[key], dtype=np.float64)

        return cls(
            weights=[np.asarray(layer["weights"], dtype=np.float64) for layer in layers],
            biases=[np.asarray(layer["biases"], dtype=np.float64) for layer in layers],
            x_mean=np.asarray(doc["x_mean"], dtype=np.float64),
            x_std=np.asarray(doc["x_std"], dtype=np.float64),
            n_zones=int(doc["n_zones"]),
            n_heaters=int(doc["n_heaters"]),
            p_max_w=float(doc["p_max_w"]),
            sample_time_s=float(doc["sample_time_s"]),
            info=dict(doc.get("info", {})),
            rest_anchor=version >= 2,
            gated=version == 3,
            integral_gain=None
            if doc.get("integral_gain") is None
            else np.asarray(doc["integral_gain"], dtype=np.float64),
            dead_zone_c=float(doc.get("dead_zone_c", 0.0)),
            position=version >= 4,
            feedforward_u0_w=ff_array("u0_w"),
            feedforward_r0_c=ff_array("r0_c"),
            feedforward_jacobian=ff_array("jacobian_w_per_c"),
            fine_error_c=float(doc["fine_error_c"]) if version >= 4 else E_FINE,
            position_anchor=bool(doc["anchor"]) if version >= 4 else False,
            integral_band_c=tuple(doc["integral_band_c"]) if version >= 4 else (INTEGRAL_INNER_C, INTEGRAL_OUTER_C),
            integral_rest_dy_c=None
            if version < 4 or doc.get("integral_rest_dy_c") is None
            else tuple(doc["integral_rest_dy_c"]),
            damping_samples=float(doc["damping_samples"]) if version == 5 else 0.0,
        )

    @classmethod
    def load(cls, path: str | Path) -> MlpPolicy:
        try:
            doc = json.loads(Path(path).read_text(encoding="utf-8"))
        except json.JSONDecodeError as err:
            raise ValueError(f"policy file {str(path)!r} is not JSON: {err}") from None
        return cls.from_dict(doc)


def ensemble_policy(members: Sequence[MlpPolicy], info: Mapping[str, Any] | None = None) -> MlpPolicy:
    """The mean of K policies' networks as one wider network of the same file format: the first
    layers stacked (each member's input standardization folded into its weights), the hidden
    layers block-diagonal, the output layer the members' side by side divided by K. Its N(x) is
    (1/K) sum_k N_k(x), so with the anchor N(x) - N(x_rest) is the members' mean as well. The
    members must share everything but the network: feed-forward, integral gain and gate, form.
    One step stays two rows through one network (the step time grows with the width only)."""
    if not members:
        raise ValueError("ensemble_policy: members = []; allowed one or more policies")
    first = members[0]
    n_layers = len(first.weights)

    def same(a: Any, b: Any) -> bool:
        if a is None or b is None:
            return a is None and b is None
        if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
            return bool(np.array_equal(np.asarray(a), np.asarray(b)))
        return bool(a == b)

    keys = (
        "n_zones", "n_heaters", "p_max_w", "sample_time_s", "rest_anchor", "integral_gain", "dead_zone_c", "gated",
        "position", "feedforward_u0_w", "feedforward_r0_c", "feedforward_jacobian", "fine_error_c",
        "position_anchor", "integral_band_c", "integral_rest_dy_c", "damping_samples",
    )  # fmt: skip
    for k, m in enumerate(members[1:], start=1):
        differ = [key for key in keys if not same(getattr(m, key), getattr(first, key))]
        if len(m.weights) != n_layers:
            differ.append("number of layers")
        if differ:
            raise ValueError(f"ensemble_policy: member {k} differs from member 0 in {differ}; allowed only the network")
    if n_layers < 2:
        raise ValueError("ensemble_policy: the members have no hidden layer; allowed networks with one or more")
    kk = len(members)
    w0 = [m.weights[0] / m.x_std for m in members]  # tanh(W (x - mean)/std + b) = tanh(W' x + b')
    weights = [np.vstack(w0)]
    biases = [np.concatenate([m.biases[0] - w @ m.x_mean for m, w in zip(members, w0, strict=True)])]
    for li in range(1, n_layers - 1):
        blocks = [m.weights[li] for m in members]
        full = np.zeros((sum(b.shape[0] for b in blocks), sum(b.shape[1] for b in blocks)))
        r0 = c0 = 0
        for b in blocks:
            full[r0 : r0 + b.shape[0], c0 : c0 + b.shape[1]] = b
            r0, c0 = r0 + b.shape[0], c0 + b.shape[1]
        weights.append(full)
        biases.append(np.concatenate([m.biases[li] for m in members]))
    weights.append(np.hstack([m.weights[-1] for m in members]) / kk)
    biases.append(np.mean([m.biases[-1] for m in members], axis=0))
    n_in = weights[0].shape[1]
    return MlpPolicy(
        weights=weights,
        biases=biases,
        x_mean=np.zeros(n_in),
        x_std=np.ones(n_in),
        n_zones=first.n_zones,
        n_heaters=first.n_heaters,
        p_max_w=first.p_max_w,
        sample_time_s=first.sample_time_s,
        info=dict(info or {"ensemble_members": kk}),
        rest_anchor=first.rest_anchor,
        integral_gain=first.integral_gain,
        dead_zone_c=first.dead_zone_c,
        gated=first.gated,
        position=first.position,
        feedforward_u0_w=first.feedforward_u0_w,
        feedforward_r0_c=first.feedforward_r0_c,
        feedforward_jacobian=first.feedforward_jacobian,
        fine_error_c=first.fine_error_c,
        position_anchor=first.position_anchor,
        integral_band_c=first.integral_band_c,
        integral_rest_dy_c=first.integral_rest_dy_c,
        damping_samples=first.damping_samples,
    )


# ----------------------------------------------------------------------------- training
def fit_mlp(
    x: npt.ArrayLike,
    y: npt.ArrayLike,
    *,
    hidden: Sequence[int] = (64, 64),
    l2: float = 1e-5,
    max_iter: int = 400,
    seed: int = 0,
    init: MlpPolicy | None = None,
    sample_weight: npt.ArrayLike | None = None,
    x_rest: npt.ArrayLike | None = None,
    at_upper: npt.ArrayLike | None = None,
    at_lower: npt.ArrayLike | None = None,
) -> tuple[list[FloatArray], list[FloatArray], FloatArray, FloatArray, dict[str, Any]]:
    """Least-squares fit of a tanh MLP (L-BFGS on the analytic gradient, scipy). Returns
    (weights, biases, x_mean, x_std, info); ``init`` warm-starts from a policy of the same shape.
    With ``x_rest`` (one row per row of ``x``) the fitted map is N(x) - N(x_rest), the policy's
    rest anchor; without it N(x). ``at_upper`` / ``at_lower`` ([N, outputs] booleans): targets
    that are bounds, not values (the teacher's command at p_max or 0, where any level past the
    bound gives the same clipped input): only a prediction short of them is penalized."""
    from scipy.optimize import minimize  # training only: inference needs numpy alone

    xa = np.asarray(x, dtype=np.float64)
    ya = np.asarray(y, dtype=np.float64)
    if xa.ndim != 2 or ya.ndim != 2 or xa.shape[0] != ya.shape[0] or xa.shape[0] < 2:
        raise ValueError(f"x [N, inputs] and y [N, outputs] with N >= 2; got {xa.shape} and {ya.shape}")
    xr = None if x_rest is None else np.asarray(x_rest, dtype=np.float64)
    if xr is not None and xr.shape != xa.shape:
        raise ValueError(f"x_rest must have the shape of x {xa.shape}; got {xr.shape}")
    if init is not None:
        mean, std = init.x_mean, init.x_std
    else:
        mean = xa.mean(axis=0)
        std = np.maximum(xa.std(axis=0), 1e-3)  # a constant feature (one reference map) stays finite
    xs = (xa - mean) / std
    xrs = None if xr is None else (xr - mean) / std
    hinge = None
    if at_upper is not None or at_lower is not None:
        hu = np.zeros(ya.shape, bool) if at_upper is None else np.asarray(at_upper, dtype=bool)
        hl = np.zeros(ya.shape, bool) if at_lower is None else np.asarray(at_lower, dtype=bool)
        if hu.shape != ya.shape or hl.shape != ya.shape:
            raise ValueError(f"at_upper and at_lower must have the shape of y {ya.shape}")
        hinge = (hu, hl)
    dims = [xa.shape[1], *[int(h) for h in hidden], ya.shape[1]]
    rng = np.random.default_rng(seed)
    shapes = [(dims[i + 1], dims[i]) for i in range(len(dims) - 1)]
    if init is not None:
        pairs = zip(init.weights, init.biases, strict=True)
        theta0 = np.concatenate([np.concatenate([w.ravel(), b]) for w, b in pairs])
    else:
        parts = []
        for o, i in shapes:
            parts.append(rng.normal(0.0, np.sqrt(1.0 / i), size=o * i))  # LeCun init for tanh
            parts.append(np.zeros(o))
        theta0 = np.concatenate(parts)
    n = xa.shape[0]
    if sample_weight is None:
        sw = np.ones((n, 1))
    else:
        sw = np.asarray(sample_weight, dtype=np.float64).reshape(-1, 1)
        if sw.shape[0] != n or not np.all(np.isfinite(sw)) or np.any(sw < 0) or sw.sum() <= 0:
            raise ValueError(f"sample_weight must be {n} finite values >= 0, not all zero")
        sw = sw * (n / sw.sum())  # mean 1: l2 keeps its meaning

    def unpack(theta: FloatArray) -> tuple[list[FloatArray], list[FloatArray]]:
        ws, bs, k = [], [], 0
        for o, i in shapes:
            ws.append(theta[k : k + o * i].reshape(o, i))
            k += o * i
            bs.append(theta[k : k + o])
            k += o
        return ws, bs

    def forward(ws: list[FloatArray], bs: list[FloatArray], inp: FloatArray) -> list[FloatArray]:
        acts = [inp]
        h = inp
        for li, (w, b) in enumerate(zip(ws, bs, strict=True)):
            h = h @ w.T + b
            if li < len(ws) - 1:
                h = np.tanh(h)
            acts.append(h)
        return acts

    def backward(ws: list[FloatArray], acts: list[FloatArray], delta: FloatArray) -> list[FloatArray]:
        grads: list[FloatArray] = []
        for li in range(len(ws) - 1, -1, -1):
            grads = [(delta.T @ acts[li]).ravel(), delta.sum(axis=0), *grads]
            if li > 0:
                delta = (delta @ ws[li]) * (1.0 - acts[li] ** 2)
        return grads

    def predict(ws: list[FloatArray], bs: list[FloatArray]) -> tuple[FloatArray, list[FloatArray], list[FloatArray]]:
        acts = forward(ws, bs, xs)
        acts_r = [] if xrs is None else forward(ws, bs, xrs)
        return (acts[-1] if xrs is None else acts[-1] - acts_r[-1]), acts, acts_r

    def loss_grad(theta: FloatArray) -> tuple[float, FloatArray]:
        ws, bs = unpack(theta)
        pred, acts, acts_r = predict(ws, bs)
        err = pred - ya
        if hinge is not None:  # a bound target: no error on the far side of the bound
            err = np.where((hinge[0] & (err > 0)) | (hinge[1] & (err < 0)), 0.0, err)
        loss = 0.5 * float(np.sum(sw * err**2)) / n + 0.5 * l2 * sum(float(np.sum(w**2)) for w in ws)
        delta = sw * err / n
        grads = backward(ws, acts, delta)
        if acts_r:  # d/dtheta of -N(x_rest)
            grads = [g - gr for g, gr in zip(grads, backward(ws, acts_r, delta), strict=True)]
        for li, w in enumerate(ws):  # weight decay on the weights, not the biases
            grads[2 * li] = grads[2 * li] + l2 * w.ravel()
        return loss, np.concatenate(grads)

    t0 = time.perf_counter()
    res = minimize(loss_grad, theta0, jac=True, method="L-BFGS-B", options={"maxiter": int(max_iter)})
    ws, bs = unpack(np.asarray(res.x))
    pred = predict(ws, bs)[0]
    res_err = pred - ya
    if hinge is not None:
        res_err = np.where((hinge[0] & (res_err > 0)) | (hinge[1] & (res_err < 0)), 0.0, res_err)
    rmse = float(np.sqrt(np.mean(res_err**2)))
    info = {
        "optimizer": "scipy L-BFGS-B",
        "iterations": int(res.nit),
        "train_rmse_fraction": rmse,
        "samples": int(n),
        "hidden": list(dims[1:-1]),
        "l2": l2,
        "rest_anchor": xr is not None,
        "fit_seconds": time.perf_counter() - t0,
    }
    return [w.copy() for w in ws], [b.copy() for b in bs], mean, std, info


# ----------------------------------------------------------------------------- controller
class LearnedPolicyController:
    """The Controller protocol around an :class:`MlpPolicy` (zone temperatures only)."""

    def __init__(
        self,
        policy: MlpPolicy,
        *,
        p_max_w: float | None = None,
        policy_path: str | None = None,
        max_missing_frames: int = 3,
    ) -> None:
        self.policy = policy
        self._hold = MeasurementHold(max_missing_frames)
        self.policy_path = policy_path
        self.n_zones = policy.n_zones
        self.n_heaters = policy.n_heaters
        self._p_max = float(policy.p_max_w if p_max_w is None else p_max_w)
        if not (np.isfinite(self._p_max) and 0 < self._p_max):
            raise ValueError(f"p_max_w = {p_max_w!r}: allowed a finite number > 0")
        self.reset(np.zeros(self.n_zones))

    @property
    def p_max_w(self) -> float:
        return self._p_max

    @property
    def sample_time_s(self) -> float:
        return self.policy.sample_time_s  # it learned the dynamics of this period

    @property
    def requires(self) -> frozenset[Capability]:
        return frozenset()

    @property
    def signals(self) -> Mapping[str, SignalSpec]:
        return LEARNED_SIGNALS

    def describe(self) -> dict[str, Any]:
        return {
            "controller": "learned-policy",
            "policy_path": self.policy_path,
            "hidden": [int(b.size) for b in self.policy.biases[:-1]],
            "features": FEATURE_NAMES[self.policy.version],
            "p_max_w": self._p_max,
            "training": self.policy.info,
        }

    def reset(self, y0: npt.ArrayLike) -> None:
        y = np.asarray(y0, dtype=np.float64)
        if y.shape != (self.n_zones,):
            raise ValueError(f"zone temperatures must have shape ({self.n_zones},), got {y.shape}")
        self._y_prev = y.copy()
        self._y_prev2 = y.copy()
        self._u1 = np.zeros(self.n_heaters)
        self._u2 = np.zeros(self.n_heaters)
        self._z = np.zeros(self.n_heaters)  # version 4: the integral state, fraction of p_max
        self._x: FloatArray | None = None  # the features of the present sample (the integral's error)
        self._r: FloatArray | None = None
        self._hold.reset()

    def features(self, y: FloatArray, reference: FloatArray) -> FloatArray:
        """The network's features at this sample; they also fix the error the integral state
        (version 4) takes up when the applied input is observed."""
        r = np.asarray(reference, dtype=np.float64)
        if self.policy.position:
            x = position_features(y, self._y_prev, self._y_prev2, r, self.policy.fine_error_c)
        else:
            x = policy_features(y, self._y_prev, r, self._u1, self._u2, self.policy.p_max_w)
        self._x, self._r = x, r
        return x

    def command(self, features: FloatArray) -> FloatArray:
        """The unclipped command [W] for the features of this sample: u(t-1) + the move (versions
        1-3), or u_ff(r) + p_max (N(x) + z) (version 4)."""
        p = self.policy.p_max_w
        if self.policy.position:
            assert self._r is not None  # features() was called for this sample
            level = self.policy.feedforward(self._r) + p * (self.policy.forward(features) + self._z)
            return np.asarray(level - self.policy.damping(features))
        return np.asarray(self._u1 + self.policy.forward(features) * p)

    def network_target(self, u: FloatArray) -> FloatArray:
        """What the network should have output for the command u [W] at this sample (training
        labels): the move (u - u(t-1)) / p_max, or (u - u_ff(r)) / p_max - z in version 4."""
        p = self.policy.p_max_w
        if self.policy.position:
            assert self._r is not None
            return np.asarray((u - self.policy.feedforward(self._r)) / p - self._z)
        return np.asarray((u - self._u1) / p)

    @property
    def integral_state(self) -> FloatArray:
        """z (version 4), fraction of p_max; zero in the velocity-form versions."""
        return self._z

    @property
    def last_input(self) -> FloatArray:
        """u(t-1), the input the next move starts from."""
        return self._u1

    def observe_applied(self, y: FloatArray, u: FloatArray) -> None:
        """Advance the history with the input actually applied (imitation training mixes inputs).
        Version 4: z <- z + g K_I e with the error of this sample's features, except for a heater
        that u holds at a bound and the step would push further (clamping anti-windup)."""
        uu = np.asarray(u, dtype=np.float64)
        if self.policy.position and self._x is not None:
            pol = self.policy
            k_i = pol.integral_gain
            assert k_i is not None  # a position-form policy always has one (__post_init__)
            if pol.integral_rest_dy_c is None:
                dz = integral_term(self._x, k_i, self.n_zones, per_zone=False, band_c=pol.integral_band_c)
            else:
                g = rest_weights(self._x, self.n_zones, pol.integral_band_c, pol.integral_rest_dy_c)
                dz = (g * (self._x[: self.n_zones] * E_SCALE)) @ k_i.T
            p = self._p_max
            dz[((uu >= p) & (dz > 0)) | ((uu <= 0.0) & (dz < 0))] = 0.0
            self._z = self._z + dz
        self._x = None
        self._y_prev2 = self._y_prev
        self._y_prev = np.asarray(y, dtype=np.float64).copy()
        self._u2 = self._u1
        self._u1 = uu.copy()

    def step(self, y: npt.ArrayLike, reference: npt.ArrayLike) -> ControlStep:
        t0 = time.perf_counter()
        yy = np.asarray(y, dtype=np.float64)
        r = np.asarray(reference, dtype=np.float64)
        if missing(yy):  # a refused frame: hold the input (SafeStop past the limit), history unchanged
            self._hold.bridge(self._u1)
            return ControlStep(
                u=self._u1.copy(), status="held: no valid frame", signals={"move_w": np.zeros(self.n_heaters)}
            )
        self._hold.measured()
        if yy.shape != (self.n_zones,) or not np.all(np.isfinite(yy)):
            raise ValueError(f"zone temperatures must be {self.n_zones} finite values, got {yy.tolist()}")
        if r.shape != (self.n_zones,) or not np.all(np.isfinite(r)):
            raise ValueError(f"reference must be {self.n_zones} finite values, got {r.tolist()}")
        raw = self.command(self.features(yy, r))
        move = raw - self._u1
        if not np.all(np.isfinite(raw)):  # cannot happen with finite weights and inputs; never undefined
            u = np.zeros(self.n_heaters)
            self.observe_applied(yy, u)
            return ControlStep(u=u, status="error: non-finite policy output", fallback=True)
        u = np.clip(raw, 0.0, self._p_max)
        self.observe_applied(yy, u)
        return ControlStep(u=u, step_time_s=time.perf_counter() - t0, signals={"move_w": move})
