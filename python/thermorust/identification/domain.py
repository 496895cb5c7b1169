"""Validity domain of an identified model: the region of regressor space its training data covered.

The domain lives in the whitened principal-component space of the training regressors, the same
construction the wavelet network uses for its units (scaled regressors, centred, projected on the
leading ``dims`` principal directions and divided by their standard deviations):

    z(X) = (X - centre) M          (M = diag(1 / x_scale) V_d / sigma_d, X in deg C and W)

The covered set is the convex hull of the training z, kept as its facets a_f . z + b_f <= 0 (unit
normals, from qhull). The distance of a regressor to the domain,

    distance(X) = max(0, max_f a_f . z(X) + b_f)

is in whitened units (standard deviations of the training data along the principal directions):
0 inside, the Euclidean distance to the hull where the nearest hull point lies on a facet, and a
lower bound of it near a vertex. Two directions by default: on random-level data the first two
carry the mean sheet temperature and the mean power, and a hull in more directions flags about
10 % of a fresh experiment of the same kind (the hulls of 9000 points in 3-4 dimensions are thin
in their minor directions; measured in benchmarks/RESULTS.md, "Validity domain"). The domain also keeps the
physical ranges (per zone deg C, per heater W) of the training data, for warnings a user reads.

The domain is a separate top-level section ``validity_domain`` of the model file; the Rust reader
skips it (the controller evaluates it in Python), so adding it needed no format version change.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.spatial import ConvexHull, QhullError

FloatArray = npt.NDArray[np.float64]

SECTION = "validity_domain"
DEFAULT_DIMS = 2
INSIDE_TOL = 1e-9  # whitened units
DOMAIN_VERSION = 1


class DomainError(ValueError):
    """A validity-domain section that cannot be used (bad shapes, values or version)."""


@dataclass
class ValidityDomain:
    """See the module docstring."""

    centre: FloatArray  # (n,) physical regressor mean
    projection: FloatArray  # (n, d) physical regressor -> whitened coordinates
    facets: FloatArray  # (F, d + 1): [a_f, b_f], |a_f| = 1, inside where a_f . z + b_f <= 0
    zone_range_c: FloatArray  # (Z, 2) min, max of the training zone temperatures
    heater_range_w: FloatArray  # (H, 2) min, max of the training heater powers

    def __post_init__(self) -> None:
        self.centre = np.asarray(self.centre, dtype=np.float64)
        self.projection = np.asarray(self.projection, dtype=np.float64)
        self.facets = np.asarray(self.facets, dtype=np.float64)
        self.zone_range_c = np.asarray(self.zone_range_c, dtype=np.float64)
        self.heater_range_w = np.asarray(self.heater_range_w, dtype=np.float64)
        n = self.centre.shape[0] if self.centre.ndim == 1 else -1
        for name, arr, shape in (
            ("centre", self.centre, (n,)),
            ("projection", self.projection, (n, None)),
            ("facets", self.facets, (None, self.projection.shape[-1] + 1 if self.projection.ndim == 2 else -1)),
            ("zone_range_c", self.zone_range_c, (None, 2)),
            ("heater_range_w", self.heater_range_w, (None, 2)),
        ):
            ok = arr.ndim == len(shape) and all(s is None or s == a for s, a in zip(shape, arr.shape, strict=True))
            if not ok or not np.all(np.isfinite(arr)):
                raise DomainError(
                    f"invalid {SECTION}.{name}: shape {arr.shape}; allowed finite values of shape {shape}"
                )
        if self.facets.shape[0] < self.dims + 1:
            raise DomainError(
                f"invalid {SECTION}.facets: {self.facets.shape[0]} facets; allowed at least dims + 1 = {self.dims + 1}"
            )

    @property
    def n_regressors(self) -> int:
        return int(self.centre.shape[0])

    @property
    def dims(self) -> int:
        return int(self.projection.shape[1])

    def whiten(self, x: npt.ArrayLike) -> FloatArray:
        """z(X) for one regressor (n,) -> (d,) or many (N, n) -> (N, d)."""
        xa = np.asarray(x, dtype=np.float64)
        if xa.shape[-1] != self.n_regressors or xa.ndim not in (1, 2):
            n = self.n_regressors
            raise ValueError(f"regressor has shape {xa.shape}; expected ({n},) or (N, {n})")
        return np.asarray((xa - self.centre) @ self.projection, dtype=np.float64)

    def distance(self, x: npt.ArrayLike) -> FloatArray | float:
        """Whitened distance outside the domain (0 inside): (n,) -> float, (N, n) -> (N,)."""
        xa = np.asarray(x, dtype=np.float64)
        z = np.atleast_2d(self.whiten(xa))
        raw = (z @ self.facets[:, :-1].T + self.facets[:, -1]).max(axis=1)
        out = np.where(raw > INSIDE_TOL, raw, 0.0)  # the hull's own vertices sit at rounding level
        return float(out[0]) if xa.ndim == 1 else out

    def zones_above(self, reference_c: npt.ArrayLike) -> list[tuple[int, float, float]]:
        """(zone index from 0, reference, training maximum) of every zone referenced above its data."""
        r = np.asarray(reference_c, dtype=np.float64).reshape(-1)
        if r.shape[0] != self.zone_range_c.shape[0]:
            raise ValueError(f"reference has {r.shape[0]} zones; the domain {self.zone_range_c.shape[0]}")
        hi = self.zone_range_c[:, 1]
        return [(int(j), float(r[j]), float(hi[j])) for j in np.flatnonzero(r > hi)]

    def zones_below(self, reference_c: npt.ArrayLike) -> list[tuple[int, float, float]]:
        """(zone index from 0, reference, training minimum) of every zone referenced below its data."""
        r = np.asarray(reference_c, dtype=np.float64).reshape(-1)
        if r.shape[0] != self.zone_range_c.shape[0]:
            raise ValueError(f"reference has {r.shape[0]} zones; the domain {self.zone_range_c.shape[0]}")
        lo = self.zone_range_c[:, 0]
        return [(int(j), float(r[j]), float(lo[j])) for j in np.flatnonzero(r < lo)]

    # ---------------------------------------------------------------- files
    def to_dict(self) -> dict[str, Any]:
        return {
            "version": DOMAIN_VERSION,
            "space": "whitened leading principal directions of the training regressors",
            "centre": self.centre.tolist(),
            "projection": self.projection.tolist(),
            "facets": self.facets.tolist(),
            "zone_range_c": self.zone_range_c.tolist(),
            "heater_range_w": self.heater_range_w.tolist(),
        }

    @classmethod
    def from_dict(cls, d: Any) -> ValidityDomain:
        if not isinstance(d, dict):
            raise DomainError(f"invalid {SECTION}: {type(d).__name__}; allowed a JSON object")
        if d.get("version") != DOMAIN_VERSION:
            raise DomainError(f"invalid {SECTION}.version = {d.get('version')!r}: allowed {DOMAIN_VERSION}")
        missing = [k for k in ("centre", "projection", "facets", "zone_range_c", "heater_range_w") if k not in d]
        if missing:
            raise DomainError(f"invalid {SECTION}: missing {', '.join(missing)}")
        try:
            return cls(
                np.array(d["centre"], dtype=np.float64),
                np.array(d["projection"], dtype=np.float64),
                np.array(d["facets"], dtype=np.float64),
                np.array(d["zone_range_c"], dtype=np.float64),
                np.array(d["heater_range_w"], dtype=np.float64),
            )
        except (TypeError, ValueError) as exc:
            if isinstance(exc, DomainError):
                raise
            raise DomainError(f"invalid {SECTION}: {exc}") from None


def build_domain(
    x: npt.ArrayLike,
    y: npt.ArrayLike,
    u: npt.ArrayLike,
    *,
    dims: int = DEFAULT_DIMS,
) -> ValidityDomain:
    """The domain of training regressors x (N, n) physical, with the training outputs y (., Z) and
    inputs u (., H) for the physical ranges."""
    xa = np.asarray(x, dtype=np.float64)
    ya = np.asarray(y, dtype=np.float64)
    ua = np.asarray(u, dtype=np.float64)
    if xa.ndim != 2 or xa.shape[0] < 2:
        raise ValueError(f"x has shape {xa.shape}; allowed (N >= 2, n regressors)")
    if not isinstance(dims, int) or dims < 1:
        raise ValueError(f"invalid dims = {dims!r}: allowed integer >= 1")
    mu = xa.mean(axis=0)
    sc = xa.std(axis=0)
    sc = np.where(sc > 1e-12, sc, 1.0)
    xs = (xa - mu) / sc
    _, s, vt = np.linalg.svd(xs, full_matrices=False)
    keep = int(np.sum(s > 1e-9 * s[0])) if s[0] > 0 else 0
    d = max(min(dims, keep), 1)
    sig = np.where(s[:d] > 0, s[:d] / np.sqrt(xa.shape[0]), 1.0)
    projection = (vt[:d].T / sig[None, :]) / sc[:, None]
    z = (xa - mu) @ projection
    try:
        facets = ConvexHull(z).equations if d > 1 else np.array([[1.0, -z.max()], [-1.0, z.min()]])
    except QhullError as exc:  # e.g. every training regressor on one line
        raise ValueError(f"training regressors span no {d}-dimensional region: {exc}") from None
    return ValidityDomain(
        mu,
        projection,
        facets,
        np.column_stack([ya.min(axis=0), ya.max(axis=0)]),
        np.column_stack([ua.min(axis=0), ua.max(axis=0)]),
    )


def domain_of(model: Any) -> ValidityDomain | None:
    """The model's domain, or None for a model file written before domains existed."""
    dom = getattr(model, "validity_domain", None)
    return dom if isinstance(dom, ValidityDomain) else None
