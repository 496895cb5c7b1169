//! Condensed predictions y = Y0 + Phi du over the horizon.
//!
//! Inputs: u_k = u_prev + sum_{j <= min(k, Nc-1)} du_j (held after Nc). With the cumulative step
//! response Ystep_m = C (sum_{t<m} A^t B) + D (Ystep_0 = D), the effect of du_j on y_k is
//! Ystep_{k-j} for k >= j. So Phi is block lower-Toeplitz and only Np+1 blocks are computed from
//! the Markov parameters h_t = C V_t, V_t = A^t B, by the recursion V_{t+1} = A V_t (no matrix
//! powers). The free response Y0 (all du = 0) carries the affine terms e, f and the output
//! disturbance d held over the horizon.
//!
//! Speed (the NARX regressor shape, see `testmodel`): A has a few dense rows (the Jacobian) and
//! shift rows with a single entry; B selects one state per input; C equals the dense rows of A.
//! So A is split once per call into its dense rows (one gemm per step) and the remaining entries
//! (a few row axpys); zero rows of V_t are tracked and skipped (V_t is zero outside the lag blocks
//! the inputs have reached); and when C's rows equal the dense rows of A, h_t is read off the
//! dense part of V_{t+1} = A V_t instead of a second product. Every path is exact for any model,
//! only the operation count depends on the structure.
//!
//! A neighbourhood NARX model (each zone's function on its neighbours' lags only) has no dense
//! row at all: every row of A and C has a few dozen nonzeros. Then the step responses run on
//! V_t^T (nu x nx, each state's row of V_t contiguous), V_{t+1}^T[:, i] = sum_j A_ij V_t^T[:, j]
//! and h_t^T[:, q] = sum_j C_qj V_t^T[:, j]: one contiguous axpy of length nu per nonzero, so a
//! step costs nnz(A) nu instead of nx^2 nu (`compute_sparse_steps`). The inputs' step responses
//! are independent of each other, so from `PARALLEL_FROM_INPUTS` inputs they are split by input
//! ranges over `threads` threads (each writes its own columns of Phi; the same bits for any
//! split, as every entry is summed in the same order).
use nalgebra::{DMatrix, DMatrixView, DMatrixViewMut, DVector};

use crate::model::StateSpace;

/// A row is gathered into the dense block when more than 1/8 of it is nonzero: below that, one
/// row axpy per entry costs less than the row's share of the gemm.
const DENSE_ROW_FRACTION: usize = 8;

/// A = (dense rows, gathered) + (remaining entries); rebuilt each call, as the model changes.
#[derive(Debug, Clone, Default)]
struct SplitA {
    /// Row indices of the dense rows, ascending.
    dense_rows: Vec<usize>,
    is_dense: Vec<bool>,
    /// A[dense_rows, :] (nr x nx), contiguous for gemm/gemv.
    a_dense: DMatrix<f64>,
    /// Nonzeros (row, col, value) of the other rows.
    sparse: Vec<(usize, usize, f64)>,
    row_nnz: Vec<usize>,
}

impl SplitA {
    fn collect(&mut self, a: &DMatrix<f64>) {
        // Try the previous call's dense rows first (a re-linearized model keeps its structure):
        // then A is read once, which matters for large banks (A does not fit in cache).
        if self.is_dense.len() == a.nrows() && self.fill(a) {
            return;
        }
        let nx = a.nrows();
        self.count(a);
        self.is_dense.clear();
        self.is_dense.extend(self.row_nnz.iter().map(|&cnt| cnt * DENSE_ROW_FRACTION > nx));
        let ok = self.fill(a);
        debug_assert!(ok);
    }

    /// Nonzeros per row (column-major pass, contiguous; plain slices throughout this type, as
    /// nalgebra's element iterators are several times slower).
    fn count(&mut self, a: &DMatrix<f64>) {
        self.row_nnz.clear();
        self.row_nnz.resize(a.nrows(), 0);
        for col in a.as_slice().chunks_exact(a.nrows().max(1)) {
            for (cnt, &v) in self.row_nnz.iter_mut().zip(col) {
                *cnt += (v != 0.0) as usize;
            }
        }
    }

    /// Gathers the rows marked in `is_dense`, collects the other rows' entries and counts every
    /// row's nonzeros in one pass; false when the marks do not match the counts.
    fn fill(&mut self, a: &DMatrix<f64>) -> bool {
        let nx = a.nrows();
        self.dense_rows.clear();
        self.dense_rows.extend((0..nx).filter(|&i| self.is_dense[i]));
        let nr = self.dense_rows.len();
        if self.a_dense.shape() != (nr, nx) {
            self.a_dense = DMatrix::zeros(nr, nx);
        }
        self.sparse.clear();
        self.row_nnz.clear();
        self.row_nnz.resize(nx, 0);
        for (j, col) in a.as_slice().chunks_exact(nx.max(1)).enumerate() {
            // Branch-free count (vectorizes), then a scan for the few other-row entries, if any.
            let mut n_sparse = 0;
            for ((cnt, &dense), &v) in self.row_nnz.iter_mut().zip(&self.is_dense).zip(col) {
                let nz = (v != 0.0) as usize;
                *cnt += nz;
                n_sparse += nz & !(dense as usize);
            }
            let mut rows = (0..nx).filter(|&i| col[i] != 0.0 && !self.is_dense[i]);
            for _ in 0..n_sparse {
                let i = rows.next().expect("counted above");
                self.sparse.push((i, j, col[i]));
            }
            let dst = &mut self.a_dense.as_mut_slice()[j * nr..(j + 1) * nr];
            for (d, &i) in dst.iter_mut().zip(&self.dense_rows) {
                *d = col[i];
            }
        }
        self.row_nnz.iter().zip(&self.is_dense).all(|(&cnt, &dense)| (cnt * DENSE_ROW_FRACTION > nx) == dense)
    }

    /// True when row q of C is row dense_rows[q] of A (NARX: y_t is the next state's first block),
    /// so C A^t B is the first ny rows of the dense part of A^{t+1} B.
    fn c_is_dense_rows(&self, c: &DMatrix<f64>) -> bool {
        let (ny, nr) = (c.nrows(), self.dense_rows.len());
        ny <= nr
            && (ny == 0
                || c.as_slice()
                    .chunks_exact(ny)
                    .zip(self.a_dense.as_slice().chunks_exact(nr.max(1)))
                    .all(|(cc, ac)| cc == &ac[..ny]))
    }
}

/// Gathers the columns `cols` of a matrix into a contiguous buffer, skipping the copy when the
/// column set is the one gathered last (the nonzero rows of V_t stop changing after a few steps).
#[derive(Debug, Clone, Default)]
struct ColGather {
    cols: Vec<usize>,
    valid: bool,
    buf: Vec<f64>,
}

impl ColGather {
    fn gather(&mut self, m: &DMatrix<f64>, cols: &[usize]) -> DMatrixView<'_, f64> {
        let p = m.nrows();
        if !self.valid || self.cols != cols {
            self.buf.clear();
            for &j in cols {
                self.buf.extend_from_slice(m.column(j).as_slice());
            }
            self.cols.clear();
            self.cols.extend_from_slice(cols);
            self.valid = true;
        }
        DMatrixView::from_slice(&self.buf, p, cols.len())
    }
}

/// out = lhs * rhs into a reusable buffer (out is p x q; an empty inner dimension gives zeros).
fn gemm_into(out: &mut Vec<f64>, lhs: &DMatrixView<f64>, rhs: &DMatrixView<f64>) {
    let (p, q) = (lhs.nrows(), rhs.ncols());
    out.clear();
    out.resize(p * q, 0.0);
    let mut o = DMatrixViewMut::from_slice(out, p, q);
    if lhs.ncols() > 0 {
        o.gemm(1.0, lhs, rhs, 0.0);
    }
}

/// From this many inputs the all-sparse step responses (and `Objective`'s Phi'Q Phi) may use
/// several threads (`Prediction::threads`): below, a thread costs more than it saves.
pub const PARALLEL_FROM_INPUTS: usize = 64;

/// Reusable prediction workspace (buffers are reallocated only when dimensions change).
#[derive(Debug, Clone, Default)]
pub struct Prediction {
    pub np: usize,
    pub nc: usize,
    pub nu: usize,
    pub ny: usize,
    /// Threads of the all-sparse step responses from `PARALLEL_FROM_INPUTS` inputs (0 or 1:
    /// the calling thread only).
    pub threads: usize,
    /// Ystep_0 = D (ny x nu); Ystep_m for m >= 1 is Phi's block (m, 0), see `ystep`.
    ystep0: DMatrix<f64>,
    /// Phi, (Np*ny) x (Nc*nu); row (k-1)*ny + i is output i at step k, column j*nu + c is du_j of
    /// input c.
    pub phi: DMatrix<f64>,
    /// Free response Y0, length Np*ny, same row order as Phi.
    pub y0: DVector<f64>,
    /// 0-based step of each move (0..Nc-1 without move blocking).
    pub move_steps: Vec<usize>,
    // scratch
    split: SplitA,
    /// V_t = A^t B and V_{t+1} (nx x nu); rows outside `nz` are zero.
    v: DMatrix<f64>,
    v_next: DMatrix<f64>,
    /// Rows of V_t that may be nonzero (list and mask).
    nz: Vec<usize>,
    nz_mask: Vec<bool>,
    nz_next: Vec<bool>,
    /// V_t[nz, :] (k x nu), A_dense[:, nz] and C[:, nz].
    v_rows: Vec<f64>,
    a_cols: ColGather,
    c_cols: ColGather,
    /// A_dense V_t (nr x nu) and the Markov parameter h_t (ny x nu).
    av: Vec<f64>,
    h: Vec<f64>,
    x: DVector<f64>,
    x_next: DVector<f64>,
    ax: DVector<f64>,
    bu_e: DVector<f64>,
    y_const: DVector<f64>,
    // all-sparse path: C's nonzeros, A and C by rows, one scratch per thread
    c_sparse: Vec<(usize, usize, f64)>,
    a_csr: Csr,
    c_csr: Csr,
    stages: Stages,
    scratch: Vec<SparseScratch>,
    /// True when the last call took the all-sparse path.
    all_sparse: bool,
}

/// One thread's buffers of the all-sparse step responses over a range of w inputs: V_t^T and
/// V_{t+1}^T (w x nx, state i's row contiguous) and the running Ystep_t^T (w x ny).
#[derive(Debug, Clone, Default)]
struct SparseScratch {
    vt: Vec<f64>,
    vt_next: Vec<f64>,
    yst: Vec<f64>,
}

impl Prediction {
    fn resize(&mut self, nx: usize, nu: usize, ny: usize, np: usize, nc: usize) {
        if self.np == np && self.nc == nc && self.nu == nu && self.ny == ny && self.v.nrows() == nx {
            return;
        }
        self.np = np;
        self.nc = nc;
        self.nu = nu;
        self.ny = ny;
        self.ystep0 = DMatrix::zeros(ny, nu);
        self.phi = DMatrix::zeros(np * ny, nc * nu);
        self.y0 = DVector::zeros(np * ny);
        self.v = DMatrix::zeros(nx, nu);
        self.v_next = DMatrix::zeros(nx, nu);
        self.x = DVector::zeros(nx);
        self.x_next = DVector::zeros(nx);
        self.bu_e = DVector::zeros(nx);
        self.y_const = DVector::zeros(ny);
    }

    /// Fills Ystep, Phi and Y0 for moves at the steps 0..nc-1. Dimensions of x0, u_prev, d must
    /// already be checked.
    pub fn compute(&mut self, m: &StateSpace, x0: &[f64], u_prev: &[f64], d: &[f64], np: usize, nc: usize) {
        self.move_steps.clear();
        self.move_steps.extend(0..nc);
        self.fill(m, x0, u_prev, d, np);
    }

    /// As `compute`, with the moves at the 0-based steps `move_steps` (move blocking: first 0,
    /// strictly increasing, < np; checked by `MpcSettings::validate`).
    pub fn compute_blocked(
        &mut self,
        m: &StateSpace,
        x0: &[f64],
        u_prev: &[f64],
        d: &[f64],
        np: usize,
        move_steps: &[usize],
    ) {
        self.move_steps.clear();
        self.move_steps.extend_from_slice(move_steps);
        self.fill(m, x0, u_prev, d, np);
    }

    /// The cumulative step response Ystep_m (ny x nu), m = 0..=Np: D for m = 0, else Phi's
    /// block (m, 0) (the first move is at step 0).
    pub fn ystep(&self, m: usize) -> DMatrixView<'_, f64> {
        if m == 0 {
            self.ystep0.as_view()
        } else {
            self.phi.view(((m - 1) * self.ny, 0), (self.ny, self.nu))
        }
    }

    /// True when the last call took the all-sparse path (A without a dense row).
    pub fn all_sparse(&self) -> bool {
        self.all_sparse
    }

    /// True when the moves are at the steps 0..nc-1 (Phi block lower-Toeplitz).
    pub fn consecutive_moves(&self) -> bool {
        self.move_steps.iter().enumerate().all(|(j, &s)| s == j)
    }

    fn fill(&mut self, m: &StateSpace, x0: &[f64], u_prev: &[f64], d: &[f64], np: usize) {
        let nc = self.move_steps.len();
        let (nx, nu, ny) = (m.nx(), m.nu(), m.ny());
        self.resize(nx, nu, ny, np, nc);
        self.split.collect(&m.a);
        let nr = self.split.dense_rows.len();
        let c_from_a = self.split.c_is_dense_rows(&m.c);
        // The gathered columns belong to the previous model.
        self.a_cols.valid = false;
        self.c_cols.valid = false;

        // V_0 = B and its nonzero rows (the all-sparse path keeps its own transposed copy).
        if nr > 0 {
            self.v.copy_from(&m.b);
        }
        self.nz_mask.clear();
        self.nz_mask.resize(nx, false);
        for col in m.b.as_slice().chunks_exact(nx.max(1)) {
            for (z, &x) in self.nz_mask.iter_mut().zip(col) {
                *z |= x != 0.0;
            }
        }
        self.ystep0.copy_from(&m.d);
        self.all_sparse = nr == 0;
        if nr == 0 {
            self.compute_sparse_steps(m, np);
        }
        let rows = np * ny;
        for t in (0..np).filter(|_| nr > 0) {
            // nz = nonzero rows of V_t. The products take the rows lo..hi of V_t (and columns of
            // A_dense, C) as views when that span holds few zero rows, else gathered copies.
            self.nz.clear();
            self.nz.extend((0..nx).filter(|&i| self.nz_mask[i]));
            let k = self.nz.len();
            let (lo, hi) = match (self.nz.first(), self.nz.last()) {
                (Some(&lo), Some(&hi)) => (lo, hi + 1),
                _ => (0, 0),
            };
            let span = (hi - lo) * 4 <= k * 5;
            if !span {
                self.v_rows.clear();
                self.v_rows.resize(k * nu, 0.0);
                for (dst, col) in self.v_rows.chunks_exact_mut(k).zip(self.v.as_slice().chunks_exact(nx)) {
                    for (d, &i) in dst.iter_mut().zip(&self.nz) {
                        *d = col[i];
                    }
                }
            }
            let v_op = if span { self.v.rows(lo, hi - lo) } else { DMatrixView::from_slice(&self.v_rows, k, nu) };

            // h_t = C V_t, unless it comes out of the dense part of V_{t+1} below.
            if !c_from_a {
                let c_op = if span { m.c.columns(lo, hi - lo) } else { self.c_cols.gather(&m.c, &self.nz) };
                gemm_into(&mut self.h, &c_op, &v_op);
            }
            if c_from_a || t + 1 < np {
                // V_{t+1} = A V_t: dense rows by one gemm over the nonzero rows of V_t ...
                let a_op = if span {
                    self.split.a_dense.columns(lo, hi - lo)
                } else {
                    self.a_cols.gather(&self.split.a_dense, &self.nz)
                };
                gemm_into(&mut self.av, &a_op, &v_op);
                let av = &self.av;
                if c_from_a && nr > 0 {
                    self.h.clear();
                    for col in av.chunks_exact(nr) {
                        self.h.extend_from_slice(&col[..ny]);
                    }
                }
                let vn = self.v_next.as_mut_slice();
                vn.fill(0.0);
                self.nz_next.clear();
                self.nz_next.resize(nx, false);
                if nr > 0 {
                    for (dst, src) in vn.chunks_exact_mut(nx).zip(av.chunks_exact(nr)) {
                        for (&i, &x) in self.split.dense_rows.iter().zip(src) {
                            dst[i] = x;
                        }
                    }
                }
                if k > 0 {
                    for &i in &self.split.dense_rows {
                        self.nz_next[i] = true;
                    }
                }
                // ... the other rows by one row axpy per entry (a shift row is a row copy).
                let vs = self.v.as_slice();
                for &(i, j, a_ij) in &self.split.sparse {
                    if self.nz_mask[j] {
                        self.nz_next[i] = true;
                        for c in 0..nu {
                            vn[c * nx + i] += a_ij * vs[c * nx + j];
                        }
                    }
                }
                std::mem::swap(&mut self.v, &mut self.v_next);
                std::mem::swap(&mut self.nz_mask, &mut self.nz_next);
            }
            // Ystep_{t+1} = Ystep_t + h_t, straight into Phi's first block column
            let (phi, d0) = (self.phi.as_mut_slice(), self.ystep0.as_slice());
            for (c, (col, h)) in phi.chunks_exact_mut(rows.max(1)).zip(self.h.chunks_exact(ny.max(1))).enumerate() {
                let (done, cur) = col.split_at_mut(t * ny);
                let prev = if t == 0 { &d0[c * ny..(c + 1) * ny] } else { &done[(t - 1) * ny..] };
                for ((y, &p), &hv) in cur[..ny].iter_mut().zip(prev).zip(h) {
                    *y = p + hv;
                }
            }
        }

        // Phi blocks: (k, j) = Ystep_{k-s_j} for k >= s_j, else 0 (s_j = move_steps[j], s_0 = 0).
        // Column block 0 is Ystep_1..Np stacked; column block j is [0; D; column block 0 shifted
        // down by s_j blocks].
        if rows > 0 {
            let (first, later) = self.phi.as_mut_slice().split_at_mut((nu * rows).min(nc * nu * rows));
            for (q, col) in later.chunks_exact_mut(rows).enumerate() {
                let (j, c) = (self.move_steps[q / nu + 1], q % nu);
                let (zero, rest) = col.split_at_mut((j - 1).min(np) * ny);
                zero.fill(0.0);
                if j <= np {
                    rest[..ny].copy_from_slice(&m.d.as_slice()[c * ny..(c + 1) * ny]);
                    rest[ny..].copy_from_slice(&first[c * rows..c * rows + (np - j) * ny]);
                }
            }
        }

        // Free response: x_{k+1} = A x_k + (B u_prev + e), y_k = C x_k + (D u_prev + f + d), with
        // the same split of A; when C is the dense rows of A, C x_k is part of A x_k.
        let u = DVector::from_column_slice(u_prev);
        self.bu_e.copy_from(&m.e);
        self.bu_e.gemv(1.0, &m.b, &u, 1.0);
        self.y_const.copy_from(&m.f);
        self.y_const.gemv(1.0, &m.d, &u, 1.0);
        for (y, &di) in self.y_const.iter_mut().zip(d) {
            *y += di;
        }
        if self.ax.len() != nr {
            self.ax = DVector::zeros(nr);
        }
        self.x.copy_from_slice(x0);
        for k in 0..=np {
            if k < np || c_from_a {
                mat_vec(self.ax.as_mut_slice(), self.split.a_dense.as_slice(), self.x.as_slice(), false);
            }
            if k >= 1 {
                let yk = &mut self.y0.as_mut_slice()[(k - 1) * ny..k * ny];
                yk.copy_from_slice(self.y_const.as_slice());
                if c_from_a {
                    for (y, &v) in yk.iter_mut().zip(self.ax.iter()) {
                        *y += v;
                    }
                } else if nr == 0 {
                    // C's nonzeros by rows, in column order: the sums of the dense mat_vec
                    for (q, y) in yk.iter_mut().enumerate() {
                        let c = &self.c_csr;
                        for p in c.ptr[q]..c.ptr[q + 1] {
                            *y += c.val[p] * self.x[c.col[p]];
                        }
                    }
                } else {
                    mat_vec(yk, m.c.as_slice(), self.x.as_slice(), true);
                }
            }
            if k < np {
                let xn = self.x_next.as_mut_slice();
                xn.copy_from_slice(self.bu_e.as_slice());
                for (&i, &v) in self.split.dense_rows.iter().zip(self.ax.iter()) {
                    xn[i] += v;
                }
                for &(i, j, a_ij) in &self.split.sparse {
                    xn[i] += a_ij * self.x[j];
                }
                std::mem::swap(&mut self.x, &mut self.x_next);
            }
        }
    }
}

impl Prediction {
    /// Ystep_1..Np when A has no dense row (see the module docs), on V_t^T (each state's row of
    /// V_t contiguous): V_{t+1}^T[:, i] = sum_j A_ij V_t^T[:, j] and Ystep_{t+1}^T[:, q] =
    /// Ystep_t^T[:, q] + sum_j C_qj V_t^T[:, j], row by row of A and C, written straight into
    /// Phi's first block column. Which rows of V_t are nonzero depends only on the structure, so
    /// the entries that meet a nonzero row are listed once per step for all inputs (`Stages`);
    /// the inputs are then taken in ranges of `CACHE_RANGE` (one range's buffers stay in cache),
    /// split over `threads` threads from `PARALLEL_FROM_INPUTS` inputs.
    fn compute_sparse_steps(&mut self, m: &StateSpace, np: usize) {
        let (nx, nu, ny) = (m.nx(), m.nu(), m.ny());
        // A's entries by destination row (CSR), then C's (both collected column by column).
        self.a_csr.fill_by_rows(nx, &self.split.sparse);
        self.c_sparse.clear();
        for (j, col) in m.c.as_slice().chunks_exact(ny.max(1)).enumerate() {
            for (q, &v) in col.iter().enumerate() {
                if v != 0.0 {
                    self.c_sparse.push((q, j, v));
                }
            }
        }
        self.c_csr.fill_by_rows(ny, &self.c_sparse);
        let rows = np * ny;
        if rows == 0 || nu == 0 {
            return;
        }
        self.stages.plan(&self.a_csr, &self.c_csr, &self.nz_mask, np);
        let threads = if nu >= PARALLEL_FROM_INPUTS { self.threads.clamp(1, nu) } else { 1 };
        if self.scratch.len() < threads {
            self.scratch.resize_with(threads, SparseScratch::default);
        }
        let stages = &self.stages;
        let first = &mut self.phi.as_mut_slice()[..nu * rows];
        if threads == 1 {
            sparse_steps_cols(stages, m, np, 0, first, &mut self.scratch[0]);
            return;
        }
        std::thread::scope(|s| {
            let mut rest = first;
            for (k, sc) in self.scratch[..threads].iter_mut().enumerate() {
                let (c0, c1) = (nu * k / threads, nu * (k + 1) / threads);
                let (mine, tail) = std::mem::take(&mut rest).split_at_mut((c1 - c0) * rows);
                rest = tail;
                if k + 1 == threads {
                    sparse_steps_cols(stages, m, np, c0, mine, sc); // the calling thread's share
                } else {
                    s.spawn(move || sparse_steps_cols(stages, m, np, c0, mine, sc));
                }
            }
        });
    }
}

/// Inputs per pass of the all-sparse step responses: V_t^T, V_{t+1}^T and Ystep_t^T of this many
/// inputs stay in a core's cache at 240 heaters (nx = 720: 0.7 MB; the whole bank's 2.8 MB do
/// not); a multiple of the register tile.
const CACHE_RANGE: usize = 2 * TILE;

/// The entries of A and C that meet a nonzero row of V_t, for each distinct pattern of nonzero
/// rows over the horizon (the NARX lag structure gives two or three: V_0 = B, then the output
/// lag rows), and the pattern of each step.
#[derive(Debug, Clone, Default)]
struct Stages {
    /// Per stage: A's live entries by destination row, C's likewise, and the nonzero rows.
    a: Vec<Csr>,
    c: Vec<Csr>,
    nz: Vec<Vec<bool>>,
    used: usize,
    /// Stage of each step 0..np.
    of_step: Vec<usize>,
}

impl Stages {
    /// From V_0's nonzero rows `nz0`: stage t lists A's and C's entries on the nonzero rows of
    /// V_t; V_{t+1}'s nonzero rows are the rows of A with a live entry.
    fn plan(&mut self, a: &Csr, c: &Csr, nz0: &[bool], np: usize) {
        self.used = 0;
        self.of_step.clear();
        let mut mask = nz0.to_vec();
        for _ in 0..np {
            let same = self.used > 0 && self.nz[self.used - 1] == mask;
            if !same {
                let k = self.used;
                if self.a.len() == k {
                    self.a.push(Csr::default());
                    self.c.push(Csr::default());
                    self.nz.push(Vec::new());
                }
                self.a[k].live_of(a, &mask);
                self.c[k].live_of(c, &mask);
                self.nz[k].clear();
                self.nz[k].extend_from_slice(&mask);
                self.used += 1;
            }
            let k = self.used - 1;
            self.of_step.push(k);
            let live = &self.a[k];
            for (i, z) in mask.iter_mut().enumerate() {
                *z = live.ptr[i + 1] > live.ptr[i];
            }
        }
    }
}

/// Ystep_1..Np of the inputs c0..c0+w into `cols` (Phi's columns c0..c0+w, each np*ny long:
/// rows (t-1)*ny..t*ny of column c are column c of Ystep_t), from V_0 = B: Ystep_{t+1} =
/// Ystep_t + C V_t, V_{t+1} = A V_t, by ranges of `CACHE_RANGE` inputs.
fn sparse_steps_cols(stages: &Stages, m: &StateSpace, np: usize, c0: usize, cols: &mut [f64], sc: &mut SparseScratch) {
    let rows = np * m.ny();
    for (k, part) in cols.chunks_mut(CACHE_RANGE * rows).enumerate() {
        sparse_steps_range(stages, m, np, c0 + k * CACHE_RANGE, part, sc);
    }
}

/// `sparse_steps_cols` for one range of w inputs, on that range's V_t^T.
fn sparse_steps_range(stages: &Stages, m: &StateSpace, np: usize, c0: usize, cols: &mut [f64], sc: &mut SparseScratch) {
    let (nx, ny) = (m.nx(), m.ny());
    let rows = np * ny;
    let w = cols.len() / rows;
    // (resized, not cleared: every row read is written first; rows outside a stage's nonzero
    // pattern are never read)
    sc.vt.resize(w * nx, 0.0);
    for (l, col) in m.b.as_slice().chunks_exact(nx.max(1)).skip(c0).take(w).enumerate() {
        for (i, &v) in col.iter().enumerate() {
            sc.vt[i * w + l] = v;
        }
    }
    sc.vt_next.resize(w * nx, 0.0);
    // Ystep_0^T = D^T, then Ystep_{t+1}^T = Ystep_t^T + h_t^T, copied into Phi's block t.
    sc.yst.clear();
    sc.yst.resize(w * ny, 0.0);
    for (l, col) in m.d.as_slice().chunks_exact(ny.max(1)).skip(c0).take(w).enumerate() {
        for (q, &v) in col.iter().enumerate() {
            sc.yst[q * w + l] = v;
        }
    }
    for t in 0..np {
        let k = stages.of_step[t];
        rows_times(&stages.c[k], &sc.vt, &mut sc.yst, w, true);
        scatter_transposed(&sc.yst, ny, w, cols, rows, t * ny);
        if t + 1 < np {
            rows_times(&stages.a[k], &sc.vt, &mut sc.vt_next, w, false);
            std::mem::swap(&mut sc.vt, &mut sc.vt_next);
        }
    }
}

/// dst[l * ld + off + q] = src[q * w + l] (the ny x w row-major src into w columns of dst, each
/// `ld` long, at row `off`); by 16 x 16 tiles, so both sides stay in cache.
fn scatter_transposed(src: &[f64], ny: usize, w: usize, dst: &mut [f64], ld: usize, off: usize) {
    const B: usize = 16;
    for q0 in (0..ny).step_by(B) {
        let q1 = (q0 + B).min(ny);
        for l0 in (0..w).step_by(B) {
            for l in l0..(l0 + B).min(w) {
                let d = &mut dst[l * ld + off + q0..l * ld + off + q1];
                for (q, v) in (q0..q1).zip(d.iter_mut()) {
                    *v = src[q * w + l];
                }
            }
        }
    }
}

/// Compressed sparse rows (row pointers, column indices, values).
#[derive(Debug, Clone, Default)]
struct Csr {
    ptr: Vec<usize>,
    col: Vec<usize>,
    val: Vec<f64>,
}

impl Csr {
    /// From (row, col, value) entries in column order, for `rows` rows: a counting sort by row,
    /// stable, so each row's entries stay in column order (the order of a sort by (row, col)).
    fn fill_by_rows(&mut self, rows: usize, entries: &[(usize, usize, f64)]) {
        self.ptr.clear();
        self.ptr.resize(rows + 1, 0);
        for &(i, _, _) in entries {
            self.ptr[i + 1] += 1;
        }
        for i in 0..rows {
            self.ptr[i + 1] += self.ptr[i];
        }
        self.col.clear();
        self.col.resize(entries.len(), 0);
        self.val.clear();
        self.val.resize(entries.len(), 0.0);
        // next free slot of each row, then the ptr shift back
        for &(i, j, v) in entries {
            let p = self.ptr[i];
            self.col[p] = j;
            self.val[p] = v;
            self.ptr[i] += 1;
        }
        for i in (1..=rows).rev() {
            self.ptr[i] = self.ptr[i - 1];
        }
        self.ptr[0] = 0;
    }

    /// The entries of `m` whose column is marked in `cols`, in m's order.
    fn live_of(&mut self, m: &Csr, cols: &[bool]) {
        self.ptr.clear();
        self.col.clear();
        self.val.clear();
        self.ptr.push(0);
        for i in 0..m.ptr.len().saturating_sub(1) {
            for p in m.ptr[i]..m.ptr[i + 1] {
                if cols[m.col[p]] {
                    self.col.push(m.col[p]);
                    self.val.push(m.val[p]);
                }
            }
            self.ptr.push(self.col.len());
        }
    }
}

/// dst row i (width w) = sum over row i's entries (j, a) of a * src row j (or dst row i += that
/// sum, with `add`), for the rows of `m` with entries; rows without are left unwritten (their
/// readers know them as zero). Summed in the entries' order from 0, as a row of axpys would, so
/// every path and range gives the same bits; AVX2 / AVX-512 builds of the same kernel are chosen
/// at run time (no FMA contraction in Rust, so again the same bits).
fn rows_times(m: &Csr, src: &[f64], dst: &mut [f64], w: usize, add: bool) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU supports AVX-512F (checked above).
            unsafe { rows_times_avx512(m, src, dst, w, add) };
            return;
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2 (checked above).
            unsafe { rows_times_avx2(m, src, dst, w, add) };
            return;
        }
    }
    rows_times_kernel(m, src, dst, w, add);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn rows_times_avx2(m: &Csr, src: &[f64], dst: &mut [f64], w: usize, add: bool) {
    rows_times_kernel(m, src, dst, w, add)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2")]
unsafe fn rows_times_avx512(m: &Csr, src: &[f64], dst: &mut [f64], w: usize, add: bool) {
    rows_times_kernel(m, src, dst, w, add)
}

/// Width of the register tile of `rows_times_kernel` (doubles).
const TILE: usize = 32;

#[inline(always)]
fn rows_times_kernel(m: &Csr, src: &[f64], dst: &mut [f64], w: usize, add: bool) {
    if w == 0 {
        return;
    }
    let rows = m.ptr.len().saturating_sub(1);
    for (i, out) in dst.chunks_exact_mut(w).enumerate().take(rows) {
        let (lo, hi) = (m.ptr[i], m.ptr[i + 1]);
        if lo == hi {
            continue;
        }
        let (col, val) = (&m.col[lo..hi], &m.val[lo..hi]);
        if !add && hi - lo == 1 && val[0] == 1.0 {
            // a shift row (NARX lag): a copy, the same bits as 0 + 1 * v
            let j = col[0];
            out.copy_from_slice(&src[j * w..(j + 1) * w]);
            continue;
        }
        // Tiles of TILE columns accumulated in registers over all of the row's entries.
        let mut c0 = 0;
        while c0 + TILE <= w {
            let mut acc = [0.0f64; TILE];
            for (&j, &a) in col.iter().zip(val) {
                let s: &[f64; TILE] = src[j * w + c0..j * w + c0 + TILE].try_into().expect("tile");
                for l in 0..TILE {
                    acc[l] += a * s[l];
                }
            }
            let o = &mut out[c0..c0 + TILE];
            if add {
                for (o, &v) in o.iter_mut().zip(&acc) {
                    *o += v;
                }
            } else {
                o.copy_from_slice(&acc);
            }
            c0 += TILE;
        }
        if c0 < w {
            let mut acc = [0.0f64; TILE];
            let acc = &mut acc[..w - c0];
            for (&j, &a) in col.iter().zip(val) {
                for (d, &v) in acc.iter_mut().zip(&src[j * w + c0..(j + 1) * w]) {
                    *d += a * v;
                }
            }
            let o = &mut out[c0..];
            if add {
                for (o, &v) in o.iter_mut().zip(acc.iter()) {
                    *o += v;
                }
            } else {
                o.copy_from_slice(acc);
            }
        }
    }
}

/// out = M x, or out += M x with `acc`, for column-major M with out.len() rows (column axpys on
/// plain slices: nalgebra's gemv is slow for the small shapes here).
fn mat_vec(out: &mut [f64], m: &[f64], x: &[f64], acc: bool) {
    if !acc {
        out.fill(0.0);
    }
    if out.is_empty() {
        return;
    }
    for (col, &xj) in m.chunks_exact(out.len()).zip(x) {
        for (o, &a) in out.iter_mut().zip(col) {
            *o += a * xj;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testmodel::{narx_state, narx_thermal};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Straightforward dense reference: Ystep_m = C (sum_{t<m} A^t B) + D with explicit powers,
    /// Phi from its definition, Y0 by simulating x_{k+1} = A x_k + B u_prev + e.
    fn reference(
        m: &StateSpace,
        x0: &[f64],
        u: &[f64],
        d: &[f64],
        np: usize,
        nc: usize,
    ) -> (Vec<DMatrix<f64>>, DMatrix<f64>, DVector<f64>) {
        let (nx, nu, ny) = (m.nx(), m.nu(), m.ny());
        let mut ystep = vec![m.d.clone()];
        let mut sum = DMatrix::<f64>::zeros(nx, nu);
        let mut a_pow = DMatrix::<f64>::identity(nx, nx);
        for _ in 1..=np {
            sum += &a_pow * &m.b;
            a_pow = &a_pow * &m.a;
            ystep.push(&m.c * &sum + &m.d);
        }
        let mut phi = DMatrix::zeros(np * ny, nc * nu);
        for k in 1..=np {
            for j in 0..nc.min(k + 1) {
                phi.view_mut(((k - 1) * ny, j * nu), (ny, nu)).copy_from(&ystep[k - j]);
            }
        }
        let u = DVector::from_column_slice(u);
        let mut x = DVector::from_column_slice(x0);
        let mut y0 = DVector::zeros(np * ny);
        for k in 1..=np {
            x = &m.a * &x + &m.b * &u + &m.e;
            let y = &m.c * &x + &m.d * &u + &m.f + DVector::from_column_slice(d);
            y0.rows_mut((k - 1) * ny, ny).copy_from(&y);
        }
        (ystep, phi, y0)
    }

    fn assert_close(what: &str, got: &DMatrix<f64>, want: &DMatrix<f64>) {
        assert_eq!(got.shape(), want.shape(), "{what}: shape");
        let scale = want.amax().max(1e-300);
        let err = (got - want).amax();
        assert!(err <= 1e-12 * scale, "{what}: max error {err:e} vs scale {scale:e}");
    }

    // A test helper: every call spells out its case (model, state, inputs, horizons).
    #[allow(clippy::too_many_arguments)]
    fn check(
        pred: &mut Prediction,
        m: &StateSpace,
        x0: &[f64],
        u: &[f64],
        d: &[f64],
        np: usize,
        nc: usize,
        name: &str,
    ) {
        pred.compute(m, x0, u, d, np, nc);
        let (ystep, phi, y0) = reference(m, x0, u, d, np, nc);
        assert_eq!(ystep.len(), np + 1);
        for (t, w) in ystep.iter().enumerate() {
            assert_close(&format!("{name} Ystep_{t}"), &pred.ystep(t).clone_owned(), w);
        }
        assert_close(&format!("{name} Phi"), &pred.phi, &phi);
        assert_close(
            &format!("{name} Y0"),
            &DMatrix::from_column_slice(np * m.ny(), 1, pred.y0.as_slice()),
            &DMatrix::from_column_slice(np * m.ny(), 1, y0.as_slice()),
        );
    }

    /// Random stable model: entries nonzero with probability `density`, some rows replaced by
    /// shift rows (a single 1.0, as in a NARX regressor), D optionally nonzero.
    fn random_model(rng: &mut ChaCha8Rng, nx: usize, nu: usize, ny: usize, density: f64, with_d: bool) -> StateSpace {
        let mut g = |r: usize, c: usize, p: f64| {
            DMatrix::from_fn(r, c, |_, _| if rng.random_bool(p) { rng.random_range(-1.0..1.0) } else { 0.0 })
        };
        let mut a = g(nx, nx, density);
        let b = g(nx, nu, density);
        let c = g(ny, nx, 1.0);
        let d = if with_d { g(ny, nu, 1.0) } else { DMatrix::zeros(ny, nu) };
        let e = g(nx, 1, 1.0).column(0).into_owned();
        let f = g(ny, 1, 1.0).column(0).into_owned();
        for i in 0..nx {
            if rng.random_bool(0.3) {
                let src = rng.random_range(0..nx);
                a.row_mut(i).fill(0.0);
                a[(i, src)] = 1.0;
            }
        }
        let norm = a.clone().svd(false, false).singular_values.max();
        if norm > 0.95 {
            a *= 0.95 / norm;
        }
        StateSpace::new(a, b, c, d, e, f).unwrap()
    }

    #[test]
    fn matches_dense_reference_on_narx_model() {
        let mut pred = Prediction::default();
        for (rows, cols, np, nc) in [(5, 3, 30, 3), (2, 2, 7, 2), (1, 1, 4, 4), (3, 2, 5, 1)] {
            let n = rows * cols;
            let m = narx_thermal(rows, cols, 21.0, 0.2);
            let y: Vec<f64> = (0..n).map(|i| 120.0 + 3.0 * i as f64).collect();
            let u: Vec<f64> = (0..n).map(|i| 200.0 - 5.0 * i as f64).collect();
            let d: Vec<f64> = (0..n).map(|i| 0.1 * i as f64 - 0.3).collect();
            check(&mut pred, &m, &narx_state(&y, &u), &u, &d, np, nc, &format!("narx {rows}x{cols}"));
            // The same model with C no longer equal to A's dense rows (the general C V_t path).
            let mut m2 = m.clone();
            m2.c[(0, 0)] += 0.01;
            check(&mut pred, &m2, &narx_state(&y, &u), &u, &d, np, nc, &format!("narx {rows}x{cols}, C perturbed"));
        }
    }

    #[test]
    fn matches_dense_reference_on_random_models() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut pred = Prediction::default();
        // Dense, with D != 0, with zeros in A and B, a single state, tiny B/C.
        let cases: [(usize, usize, usize, f64, bool); 8] = [
            (7, 3, 2, 1.0, false),
            (6, 2, 4, 1.0, true),
            (12, 3, 3, 0.3, true),
            (40, 5, 4, 0.05, false),
            (1, 1, 1, 1.0, false),
            (1, 2, 3, 1.0, true),
            (3, 1, 1, 0.5, true),
            (70, 4, 6, 0.6, false),
        ];
        for trial in 0..5 {
            for &(nx, nu, ny, density, with_d) in &cases {
                let m = random_model(&mut rng, nx, nu, ny, density, with_d);
                let x0: Vec<f64> = (0..nx).map(|_| rng.random_range(-2.0..2.0)).collect();
                let u: Vec<f64> = (0..nu).map(|_| rng.random_range(-2.0..2.0)).collect();
                let d: Vec<f64> = (0..ny).map(|_| rng.random_range(-1.0..1.0)).collect();
                let np = rng.random_range(1..15);
                let nc = rng.random_range(1..=np.min(4));
                check(
                    &mut pred,
                    &m,
                    &x0,
                    &u,
                    &d,
                    np,
                    nc,
                    &format!("trial {trial} nx={nx} nu={nu} ny={ny} density={density} D={with_d}"),
                );
            }
        }
    }

    /// Move blocking: column block j of Phi is the response of y_1..y_Np to a unit move of each
    /// input at step s_j, simulated (x_{k+1} = A x_k + B u_k, y_k = C x_k + D u_k from x = 0 with
    /// u_k = 1 for k >= s_j), independent of the step-response recursion.
    #[test]
    fn move_blocking_phi_is_the_simulated_move_response() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut pred = Prediction::default();
        for (nx, nu, ny, with_d, np, steps) in [
            (6, 2, 3, true, 12, vec![0, 5]),
            (9, 3, 2, false, 20, vec![0, 2, 8, 19]),
            (4, 1, 1, true, 3, vec![0, 1, 2]),
        ] {
            let m = random_model(&mut rng, nx, nu, ny, 0.6, with_d);
            let x0: Vec<f64> = (0..nx).map(|_| rng.random_range(-2.0..2.0)).collect();
            let u: Vec<f64> = (0..nu).map(|_| rng.random_range(-2.0..2.0)).collect();
            let d: Vec<f64> = (0..ny).map(|_| rng.random_range(-1.0..1.0)).collect();
            pred.compute_blocked(&m, &x0, &u, &d, np, &steps);
            assert_eq!(pred.consecutive_moves(), steps.iter().enumerate().all(|(j, &s)| s == j));
            let mut phi = DMatrix::zeros(np * ny, steps.len() * nu);
            for (j, &s) in steps.iter().enumerate() {
                for c in 0..nu {
                    let mut x = DVector::<f64>::zeros(nx);
                    for k in 0..np {
                        let uk = if k >= s { 1.0 } else { 0.0 };
                        x = &m.a * &x + m.b.column(c) * uk;
                        // y_{k+1} sees the input of step k+1 through D
                        let uk1 = if k + 1 >= s { 1.0 } else { 0.0 };
                        let y = &m.c * &x + m.d.column(c) * uk1;
                        for i in 0..ny {
                            phi[(k * ny + i, j * nu + c)] = y[i];
                        }
                    }
                }
            }
            assert_close(&format!("blocked {steps:?} Phi"), &pred.phi, &phi);
            // Y0 does not depend on the blocking
            let (_, _, y0) = reference(&m, &x0, &u, &d, np, steps.len());
            assert_close(
                "blocked Y0",
                &DMatrix::from_column_slice(np * ny, 1, pred.y0.as_slice()),
                &DMatrix::from_column_slice(np * ny, 1, y0.as_slice()),
            );
        }
    }

    #[test]
    fn all_sparse_rows_take_the_transposed_path_and_match_the_reference() {
        // Neighbourhood-model shape: no row of A dense enough for the gemm (nnz * 8 <= nx).
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut pred = Prediction::default();
        // nu = 70: two register tiles and a tail; nx = 200: C's dense rows take the long-row path
        for (nx, nu, ny, with_d, density) in
            [(80, 6, 5, false, 0.03), (120, 10, 10, true, 0.03), (64, 1, 3, false, 0.03), (200, 70, 8, true, 0.02)]
        {
            let m = random_model(&mut rng, nx, nu, ny, density, with_d);
            let x0: Vec<f64> = (0..nx).map(|_| rng.random_range(-2.0..2.0)).collect();
            let u: Vec<f64> = (0..nu).map(|_| rng.random_range(-2.0..2.0)).collect();
            let d: Vec<f64> = (0..ny).map(|_| rng.random_range(-1.0..1.0)).collect();
            for (np, nc) in [(12, 3), (5, 1), (1, 1)] {
                check(&mut pred, &m, &x0, &u, &d, np, nc, &format!("sparse nx={nx} nu={nu} ny={ny} np={np}"));
                assert!(pred.split.dense_rows.is_empty(), "nx={nx}: the model has dense rows");
                assert!(pred.all_sparse());
            }
        }
        // a model with dense rows afterwards: the dense path
        let m = narx_thermal(2, 2, 21.0, 0.2);
        let y = [120.0, 121.0, 122.0, 123.0];
        let u = [100.0; 4];
        pred.compute(&m, &narx_state(&y, &u), &u, &[0.0; 4], 6, 1);
        assert!(!pred.all_sparse());
    }

    /// The threaded all-sparse path (inputs split into ranges) gives the very bits of the
    /// single-thread path, and both match the dense reference, for splits with tails of every
    /// register-tile width.
    #[test]
    fn threaded_sparse_steps_are_bit_identical_to_one_thread() {
        let mut rng = ChaCha8Rng::seed_from_u64(23);
        for (nx, nu, ny, with_d) in [(300, PARALLEL_FROM_INPUTS, 9, false), (260, 131, 12, true), (400, 97, 40, false)]
        {
            let m = random_model(&mut rng, nx, nu, ny, 0.015, with_d);
            let x0: Vec<f64> = (0..nx).map(|_| rng.random_range(-2.0..2.0)).collect();
            let u: Vec<f64> = (0..nu).map(|_| rng.random_range(-2.0..2.0)).collect();
            let d: Vec<f64> = (0..ny).map(|_| rng.random_range(-1.0..1.0)).collect();
            let mut one = Prediction { threads: 1, ..Default::default() };
            check(&mut one, &m, &x0, &u, &d, 9, 2, &format!("one thread nu={nu}"));
            assert!(one.all_sparse());
            for threads in [2, 3, 7] {
                let mut many = Prediction { threads, ..Default::default() };
                check(&mut many, &m, &x0, &u, &d, 9, 2, &format!("{threads} threads nu={nu}"));
                let same = one.phi.as_slice().iter().zip(many.phi.as_slice()).all(|(a, b)| a.to_bits() == b.to_bits());
                assert!(same, "{threads} threads, nu={nu}: Phi differs from one thread's");
                assert_eq!(one.y0.as_slice(), many.y0.as_slice());
            }
        }
    }

    /// Rows of V_t outside a step's nonzero pattern are left unwritten and must never be read:
    /// with every scratch buffer poisoned by NaN before the call (stale rows keep it), Phi still
    /// matches the dense reference (one NaN read would spread into it). A NARX-shaped model
    /// (input-lag rows zero after the first step), several heater ranges, and a random one.
    #[test]
    fn rows_outside_the_nonzero_pattern_are_never_read() {
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        let (ny, nu) = (12, 2 * CACHE_RANGE + 5);
        let nx = 2 * ny + nu;
        let mut a = DMatrix::zeros(nx, nx);
        let mut b = DMatrix::zeros(nx, nu);
        for i in 0..ny {
            for _ in 0..3 {
                a[(i, rng.random_range(0..nx))] = rng.random_range(-0.2..0.2);
            }
            a[(ny + i, i)] = 1.0; // T(t-1) <- T(t)
            b[(i, rng.random_range(0..nu))] = rng.random_range(0.0..0.1);
        }
        for c in 0..nu {
            b[(2 * ny + c, c)] = 1.0; // u(t-1) <- u(t): zero rows of V_t from t = 1
        }
        let mut cm = DMatrix::zeros(ny, nx);
        for i in 0..ny {
            cm[(i, i)] = 1.0;
        }
        let narx = StateSpace::new(a, b, cm, DMatrix::zeros(ny, nu), DVector::zeros(nx), DVector::zeros(ny)).unwrap();
        let random = random_model(&mut rng, 300, 70, 9, 0.015, true);
        for (name, m) in [("narx-shaped", &narx), ("random sparse", &random)] {
            for threads in [1, 2] {
                let mut pred = Prediction { threads, ..Default::default() };
                let (x0, u, d) = (vec![0.5; m.nx()], vec![1.0; m.nu()], vec![0.0; m.ny()]);
                pred.compute(m, &x0, &u, &d, 7, 1);
                assert!(pred.all_sparse(), "{name}: the all-sparse path");
                for sc in &mut pred.scratch {
                    sc.vt.fill(f64::NAN);
                    sc.vt_next.fill(f64::NAN);
                    sc.yst.fill(f64::NAN);
                }
                check(&mut pred, m, &x0, &u, &d, 7, 1, &format!("{name}, poisoned scratch, {threads} threads"));
            }
        }
    }

    #[test]
    fn zero_b_and_nilpotent_a() {
        let mut pred = Prediction::default();
        // B = 0: no row of V_t is ever nonzero, Ystep_m = D.
        let m = StateSpace::new(
            DMatrix::from_row_slice(2, 2, &[0.5, 0.1, 0.0, 0.3]),
            DMatrix::zeros(2, 1),
            DMatrix::from_row_slice(1, 2, &[1.0, 2.0]),
            DMatrix::from_row_slice(1, 1, &[0.7]),
            DVector::from_column_slice(&[0.1, 0.2]),
            DVector::from_column_slice(&[0.3]),
        )
        .unwrap();
        check(&mut pred, &m, &[1.0, -1.0], &[2.0], &[0.5], 6, 3, "B = 0");
        // A a pure shift (nilpotent): V_t becomes zero after nx steps.
        let mut a = DMatrix::zeros(4, 4);
        for i in 1..4 {
            a[(i, i - 1)] = 1.0;
        }
        let m = StateSpace::new(
            a,
            DMatrix::from_row_slice(4, 1, &[1.0, 0.0, 0.0, 0.0]),
            DMatrix::from_row_slice(1, 4, &[0.1, 0.2, 0.3, 0.4]),
            DMatrix::zeros(1, 1),
            DVector::zeros(4),
            DVector::zeros(1),
        )
        .unwrap();
        check(&mut pred, &m, &[1.0, 2.0, 3.0, 4.0], &[1.0], &[0.0], 8, 2, "shift A");
    }
}
