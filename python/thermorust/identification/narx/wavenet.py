"""Wavelet-network output function (MATLAB ``idWaveletNetwork``, Zhang 1997) for one output.

    F(x) = (x - r) P L + d
           + sum_s a_s exp(-rho_s / 2)                 (Gaussian scaling functions)
           + sum_w a_w (q - rho_w) exp(-rho_w / 2)     (radial Mexican-hat wavelets)
    rho = |b ((x - r) Q - c)|^2,  b a scalar dilation per unit, q = number of columns of Q.

``x`` here is the already *scaled* regressor; the physical scaling lives in :class:`NarxModel`.
Fitting: PCA of the centred regressors gives P (all non-null directions) and the whitening Q;
candidate units sit on dyadic grids in the whitened space (only cells that hold data, most
populated first); forward orthogonal least squares selects units after the linear part, and a
GCV-type criterion picks the count. The OLS runs in the Gram domain so that the candidate matrix
is built once and shared by every output (all zones have the same regressor vector).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


@dataclass
class UnitSet:
    """A family of radial units: coefficients a (K,), dilations b (K,), centres c (K, q)."""

    coefficient: FloatArray
    dilation: FloatArray
    centre: FloatArray

    @staticmethod
    def empty(q: int) -> UnitSet:
        return UnitSet(np.zeros(0), np.zeros(0), np.zeros((0, q)))

    def __len__(self) -> int:
        return int(self.coefficient.shape[0])


@dataclass
class OutputFunction:
    """One output's wavelet network on the scaled regressor (see the module docstring)."""

    offset: float
    r: FloatArray  # (n,)
    p: FloatArray  # (n, p)
    l_coef: FloatArray  # (p,) the linear coefficients L of the paper
    q_mat: FloatArray  # (n, q)
    scaling: UnitSet
    wavelets: UnitSet
    #: neighbourhood model: the positions in the full regressor of the entries this function
    #: sees (r, P, Q are over those only); None: the whole regressor
    index: npt.NDArray[np.int64] | None = None
    _theta: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.index is not None:
            self.index = np.asarray(self.index, dtype=np.int64).reshape(-1)
        self.r = np.asarray(self.r, dtype=np.float64)
        self.p = np.asarray(self.p, dtype=np.float64).reshape(self.r.shape[0], -1)
        self.l_coef = np.asarray(self.l_coef, dtype=np.float64).reshape(-1)
        self.q_mat = np.asarray(self.q_mat, dtype=np.float64).reshape(self.r.shape[0], -1)
        self._theta = self.p @ self.l_coef

    @property
    def n_inputs(self) -> int:
        """Entries this function sees (its local regressor)."""
        return int(self.r.shape[0])

    def local(self, x: FloatArray) -> FloatArray:
        """The entries of the full regressor rows x (N, n) this function sees."""
        return x if self.index is None else x[:, self.index]

    def theta_full(self, n: int) -> FloatArray:
        """The linear weights P L on the full regressor of length n (zero outside the neighbourhood)."""
        if self.index is None:
            return self._theta.copy()
        out = np.zeros(n)
        out[self.index] = self._theta
        return out

    def set_theta_full(self, theta: FloatArray) -> None:
        """L = P^T theta from full-regressor weights (P spans the data's non-null directions)."""
        t = theta if self.index is None else theta[self.index]
        self.l_coef = self.p.T @ t
        self._theta = self.p @ self.l_coef

    @property
    def q(self) -> int:
        return int(self.q_mat.shape[1])

    @property
    def n_units(self) -> int:
        return len(self.scaling) + len(self.wavelets)

    def _rho(self, z: FloatArray, units: UnitSet) -> tuple[FloatArray, FloatArray]:
        """rho (N, K) via |z|^2 - 2 z.c + |c|^2 (no (N, K, q) temporary), and b^2 (K,)."""
        b2 = units.dilation**2
        zz = np.einsum("ij,ij->i", z, z)[:, None]
        cc = np.einsum("ij,ij->i", units.centre, units.centre)[None, :]
        d2 = np.maximum(zz - 2.0 * z @ units.centre.T + cc, 0.0)
        return d2 * b2[None, :], b2

    def evaluate(self, x: FloatArray, z: FloatArray | None = None) -> FloatArray:
        """F at each row of the full regressor x (N, n) -> (N,). ``z`` = (x - r) Q (local x) when
        the caller already has it."""
        xc = self.local(x) - self.r
        out = xc @ self._theta + self.offset
        if self.n_units == 0:
            return out
        if z is None:
            z = xc @ self.q_mat
        if len(self.scaling):
            rho, _ = self._rho(z, self.scaling)
            out = out + np.exp(-0.5 * rho) @ self.scaling.coefficient
        if len(self.wavelets):
            rho, _ = self._rho(z, self.wavelets)
            out = out + ((self.q - rho) * np.exp(-0.5 * rho)) @ self.wavelets.coefficient
        return out

    def gradient(self, x: FloatArray) -> FloatArray:
        """dF/dx at each row of the full regressor x (N, n) -> (N, n), analytic."""
        g = self.local_gradient(x)
        if self.index is None:
            return g
        out = np.zeros(x.shape)
        out[:, self.index] = g
        return out

    def local_gradient(self, x: FloatArray) -> FloatArray:
        """dF/dx_local at each row of the full regressor x (N, n) -> (N, n_inputs)."""
        xc = self.local(x) - self.r
        grad = np.broadcast_to(self._theta, xc.shape).copy()
        if self.n_units == 0:
            return grad
        z = xc @ self.q_mat
        gz = np.zeros_like(z)
        for units, wavelet in ((self.scaling, False), (self.wavelets, True)):
            if not len(units):
                continue
            rho, b2 = self._rho(z, units)
            ex = np.exp(-0.5 * rho)
            # d/dz of exp(-rho/2) = -b^2 (z - c) e;  of (q - rho) e = -b^2 (z - c) e (2 + q - rho)
            w = -(b2[None, :] * ex) * units.coefficient[None, :]
            if wavelet:
                w = w * (2.0 + self.q - rho)
            gz += w.sum(axis=1)[:, None] * z - w @ units.centre
        return grad + gz @ self.q_mat.T


@dataclass
class WaveletOptions:
    """Structure and selection settings of the wavelet network."""

    levels: int = 4  # dyadic resolution levels of wavelet candidates
    scaling_levels: int = 2  # coarse levels that also get Gaussian scaling functions
    max_candidates_per_level: int = 120
    min_points_per_cell: int = 5
    max_units: int = 30
    gcv_penalty: float = 2.0  # parameter-count multiplier in GCV; 1 is classical GCV
    # leading principal directions the radial units see; None = all non-null ones. Radial units in
    # the full 60-D whitened space approximate the (mostly low-dimensional) nonlinearity poorly.
    nonlinear_dims: int | None = 4
    null_tol: float = 1e-9  # singular values below null_tol * largest are dropped


@dataclass
class SharedBasis:
    """Everything the outputs share: centring, PCA, whitening and the candidate library."""

    r: FloatArray
    p: FloatArray
    q_mat: FloatArray
    z: FloatArray  # whitened training regressors (N, q)
    cand_centre: FloatArray  # (M, q)
    cand_dilation: FloatArray  # (M,)
    cand_is_wavelet: npt.NDArray[np.bool_]  # (M,)
    # [1, (x - r) P] = lin_basis diag(lin_norms): orthogonal by construction (PCA scores)
    lin_basis: FloatArray  # (N, 1 + p), orthonormal columns
    lin_norms: FloatArray  # (1 + p,)


def build_basis(x: FloatArray, opts: WaveletOptions, nonlinear: bool) -> SharedBasis:
    """PCA, whitening and the dyadic candidate library on the scaled training regressors x."""
    n_samples, n = x.shape
    r = x.mean(axis=0)
    xc = x - r
    u_svd, s, vt = np.linalg.svd(xc, full_matrices=False)
    keep = s > opts.null_tol * s[0] if s.size and s[0] > 0 else np.zeros(s.shape, dtype=bool)
    p = vt[keep].T.copy()
    lin_basis = np.column_stack([np.full(n_samples, 1.0 / np.sqrt(n_samples)), u_svd[:, keep]])
    lin_norms = np.concatenate([[np.sqrt(n_samples)], s[keep]])
    qdim = int(keep.sum())
    if opts.nonlinear_dims is not None:
        qdim = min(qdim, int(opts.nonlinear_dims))
    if not nonlinear or qdim == 0:
        q0 = np.zeros((n, 0))
        return SharedBasis(
            r,
            p,
            q0,
            np.zeros((n_samples, 0)),
            np.zeros((0, 0)),
            np.zeros(0),
            np.zeros(0, dtype=bool),
            lin_basis,
            lin_norms,
        )
    # whitening: unit variance along every retained principal direction
    q_mat = vt[:qdim].T / (s[:qdim] / np.sqrt(n_samples))
    z = xc @ q_mat
    spread = float(np.median(np.sqrt(np.einsum("ij,ij->i", z, z))))
    centres: list[FloatArray] = []
    dil: list[float] = []
    is_w: list[bool] = []
    for level in range(opts.levels):
        h = spread / 2.0**level  # grid spacing = unit width at this level
        cells = np.round(z / h)
        uniq, counts = np.unique(cells, axis=0, return_counts=True)
        order = np.argsort(-counts, kind="stable")
        order = order[counts[order] >= opts.min_points_per_cell][: opts.max_candidates_per_level]
        c = uniq[order] * h
        b = 1.0 / h
        for wavelet in (False, True):
            if not wavelet and level >= opts.scaling_levels:
                continue
            centres.append(c)
            dil.extend([b] * c.shape[0])
            is_w.extend([wavelet] * c.shape[0])
    cc = np.concatenate(centres, axis=0) if centres else np.zeros((0, qdim))
    return SharedBasis(r, p, q_mat, z, cc, np.asarray(dil), np.asarray(is_w, dtype=bool), lin_basis, lin_norms)


def candidate_matrix(basis: SharedBasis) -> FloatArray:
    """Values of every candidate unit on the training data (N, M)."""
    z, c = basis.z, basis.cand_centre
    if c.shape[0] == 0:
        return np.zeros((z.shape[0], 0))
    zz = np.einsum("ij,ij->i", z, z)[:, None]
    cc = np.einsum("ij,ij->i", c, c)[None, :]
    rho = np.maximum(zz - 2.0 * z @ c.T + cc, 0.0) * (basis.cand_dilation**2)[None, :]
    phi = np.exp(-0.5 * rho)
    qdim = z.shape[1]
    w = basis.cand_is_wavelet
    phi[:, w] *= qdim - rho[:, w]
    return phi


@dataclass
class SelectionResult:
    selected: list[int]
    gcv: list[float]  # GCV after 0, 1, ... units
    n_chosen: int


def forward_ols(
    gram: FloatArray,
    h: FloatArray,
    e2: float,
    n_samples: int,
    n_fixed: int,
    opts: WaveletOptions,
) -> SelectionResult:
    """Forward orthogonal least squares in the Gram domain.

    gram = W^T W, h = W^T e for candidates W already orthogonalised against the linear part,
    e the residual of the linear fit (|e|^2 = e2). Each step adds the candidate with the largest
    error reduction (h_m - a_m.beta)^2 / (G_mm - |a_m|^2); a_m are the projections of candidate
    m onto the selected orthonormal directions. The unit count minimises
    GCV(k) = RSS_k / N / (1 - penalty (n_fixed + k) / N)^2.
    """
    m = gram.shape[0]
    kmax = min(opts.max_units, m)
    diag = np.diag(gram).copy()
    proj = np.zeros((kmax, m))
    beta = np.zeros(kmax)
    alive = diag > 1e-12 * max(float(diag.max(initial=0.0)), 1e-300)
    selected: list[int] = []
    rss = e2

    def gcv_of(k: int, rss_k: float) -> float:
        dof = 1.0 - opts.gcv_penalty * (n_fixed + k) / n_samples
        return float("inf") if dof <= 0 else rss_k / n_samples / dof**2

    gcv = [gcv_of(0, rss)]
    for k in range(kmax):
        a = proj[:k]
        resid_norm = diag - np.einsum("ij,ij->j", a, a)
        num = h - beta[:k] @ a
        ok = alive & (resid_norm > 1e-8 * diag)  # keeps the final Gram solve well conditioned
        if not ok.any():
            break
        score = np.where(ok, num**2 / np.where(ok, resid_norm, 1.0), -1.0)
        s = int(np.argmax(score))
        nu = np.sqrt(resid_norm[s])
        proj[k] = (gram[s] - a[:, s] @ a) / nu
        beta[k] = num[s] / nu
        alive[s] = False
        selected.append(s)
        rss = max(rss - beta[k] ** 2, 0.0)
        gcv.append(gcv_of(k + 1, rss))
    n_chosen = int(np.argmin(gcv))
    return SelectionResult(selected, gcv, n_chosen)


def units_from_selection(basis: SharedBasis, idx: list[int], coef: FloatArray) -> tuple[UnitSet, UnitSet]:
    idx_a = np.asarray(idx, dtype=int)
    coef = np.asarray(coef, dtype=np.float64)
    w = basis.cand_is_wavelet[idx_a] if idx_a.size else np.zeros(0, dtype=bool)
    q = basis.q_mat.shape[1]

    def pick(mask: npt.NDArray[np.bool_]) -> UnitSet:
        if not mask.any():
            return UnitSet.empty(q)
        return UnitSet(
            coef[mask].copy(), basis.cand_dilation[idx_a[mask]].copy(), basis.cand_centre[idx_a[mask]].copy()
        )

    return pick(~w), pick(w)
