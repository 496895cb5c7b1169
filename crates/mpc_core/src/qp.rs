//! The condensed QP in clarabel form: minimise 1/2 z'Hz + g'z + c  s.t.  A z <= b.
//!
//! z = [du_0 .. du_{Nc-1} (Nc*nu) | s_up (ny, if output_upper) | s_lo (ny, if t_under)
//!      | s_t (ny, if terminal_tolerance)].
//! One slack per zone and bound side, shared by all constrained steps (the worst violation over
//! the horizon): ny slack columns instead of Np*ny keeps the KKT system small.
//!
//! Row blocks of A (all in clarabel's nonnegative cone, b - A z >= 0):
//!   input upper   sum_{j<=k} du_j <= u_max - u_prev           (k < Nc, per heater)
//!   input lower  -sum_{j<=k} du_j <= u_prev - u_min
//!   move limits   du_j <= du_max, -du_j <= du_max             (optional)
//!   output upper  Phi_k du - s_up <= r + t_over - Y0_k         (constrained steps k)
//!   output lower -Phi_k du - s_lo <= -(r - t_under) + Y0_k     (optional)
//!   terminal      Phi_Np du - s_t <= r + tol - Y0_Np,  -Phi_Np du - s_t <= -(r - tol) + Y0_Np
//!                 (the paper's |y_Np - r| <= tol, soft; optional)
//!   circuits      sum_{c in circuit} sum_{j<=k} du_{j,c} <= limit - sum_c u_prev_c   (k < Nc)
//!   slack sign   -s <= 0
//! The sparsity pattern depends only on the layout (dimensions, settings, whether D is zero),
//! so successive steps update values in place.
use nalgebra::{DMatrix, DMatrixView, DVector};

use crate::condense::{Prediction, PARALLEL_FROM_INPUTS};
use crate::settings::{reference_at, MpcSettings};

/// Everything that fixes the sparsity pattern.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct QpLayout {
    pub nu: usize,
    pub ny: usize,
    pub np: usize,
    pub nc: usize,
    /// Constrained (step, zone) pairs, 1-based steps, sorted: one dense row each.
    pub rows_up: Vec<(usize, usize)>,
    pub rows_lo: Vec<(usize, usize)>,
    pub upper: bool,
    pub lower: bool,
    /// The terminal constraint |y_Np - r| <= tol (one slack per zone).
    pub terminal: bool,
    /// Heaters of each supply circuit (one row per circuit and move).
    pub circuits: Vec<Vec<usize>>,
    pub move_limits: bool,
    /// D != 0: the blocks Phi_{k,k} = D are structurally nonzero.
    pub d_nonzero: bool,
    /// 0-based step of each move (0..Nc-1 without move blocking).
    pub move_steps: Vec<usize>,
}

impl QpLayout {
    pub fn new(s: &MpcSettings, nu: usize, ny: usize, d_nonzero: bool) -> Self {
        let upper = s.output_upper;
        let lower = s.t_under.is_some();
        Self {
            nu,
            ny,
            np: s.np,
            nc: s.nc,
            rows_up: if upper { all_rows(&s.constrained_steps(), ny) } else { Vec::new() },
            rows_lo: if lower { all_rows(&s.constrained_steps(), ny) } else { Vec::new() },
            upper,
            lower,
            terminal: s.terminal_tolerance.is_some(),
            circuits: s.circuits.iter().map(|c| c.heaters.clone()).collect(),
            move_limits: s.du_max.is_some(),
            d_nonzero,
            move_steps: s.resolved_move_steps(),
        }
    }
    pub fn n_du(&self) -> usize {
        self.nc * self.nu
    }
    pub fn n_su(&self) -> usize {
        if self.upper {
            self.ny
        } else {
            0
        }
    }
    pub fn n_sl(&self) -> usize {
        if self.lower {
            self.ny
        } else {
            0
        }
    }
    pub fn n_st(&self) -> usize {
        if self.terminal {
            self.ny
        } else {
            0
        }
    }
    pub fn n(&self) -> usize {
        self.n_du() + self.n_su() + self.n_sl() + self.n_st()
    }
    /// Circuit rows: one per circuit and move.
    pub fn n_circ(&self) -> usize {
        self.nc * self.circuits.len()
    }
    fn n_in(&self) -> usize {
        self.nc * self.nu
    }
    fn n_mv(&self) -> usize {
        if self.move_limits {
            self.nc * self.nu
        } else {
            0
        }
    }
    /// Candidate steps (1-based) that carry any output row.
    pub fn steps(&self) -> Vec<usize> {
        let mut v: Vec<usize> = self.rows_up.iter().chain(&self.rows_lo).map(|r| r.0).collect();
        v.sort_unstable();
        v.dedup();
        v
    }
    // Row offsets of the blocks.
    fn off_in_lo(&self) -> usize {
        self.n_in()
    }
    fn off_mv(&self) -> usize {
        2 * self.n_in()
    }
    fn off_up(&self) -> usize {
        self.off_mv() + 2 * self.n_mv()
    }
    fn off_lo(&self) -> usize {
        self.off_up() + self.rows_up.len()
    }
    fn off_tu(&self) -> usize {
        self.off_lo() + self.rows_lo.len()
    }
    fn off_tl(&self) -> usize {
        self.off_tu() + self.n_st()
    }
    fn off_circ(&self) -> usize {
        self.off_tl() + self.n_st()
    }
    fn off_sl(&self) -> usize {
        self.off_circ() + self.n_circ()
    }
    pub fn m(&self) -> usize {
        self.off_sl() + self.n_su() + self.n_sl() + self.n_st()
    }

    /// Phi block (step k, 1-based; move j) is Ystep_{k - s_j}: zero before the move's step,
    /// D at it.
    fn phi_block_present(&self, k: usize, j: usize) -> bool {
        let s = self.move_steps[j];
        k > s || (k == s && self.d_nonzero)
    }

    /// Writes A in CSC form (column pointers, row indices, values). Buffers are cleared first and
    /// keep their capacity, so repeated calls do not allocate.
    pub fn fill_a(&self, phi: &DMatrix<f64>, colptr: &mut Vec<usize>, rowval: &mut Vec<usize>, nzval: &mut Vec<f64>) {
        colptr.clear();
        rowval.clear();
        nzval.clear();
        let (nu, ny, nc) = (self.nu, self.ny, self.nc);
        colptr.push(0);
        for j in 0..nc {
            for c in 0..nu {
                let col = j * nu + c;
                for k in j..nc {
                    rowval.push(k * nu + c);
                    nzval.push(1.0);
                }
                for k in j..nc {
                    rowval.push(self.off_in_lo() + k * nu + c);
                    nzval.push(-1.0);
                }
                if self.move_limits {
                    rowval.push(self.off_mv() + j * nu + c);
                    nzval.push(1.0);
                    rowval.push(self.off_mv() + self.n_mv() + j * nu + c);
                    nzval.push(-1.0);
                }
                for (rows, sign, off) in [(&self.rows_up, 1.0, self.off_up()), (&self.rows_lo, -1.0, self.off_lo())] {
                    for (q, &(k, i)) in rows.iter().enumerate() {
                        if self.phi_block_present(k, j) {
                            rowval.push(off + q);
                            nzval.push(sign * phi[((k - 1) * ny + i, col)]);
                        }
                    }
                }
                if self.terminal && self.phi_block_present(self.np, j) {
                    for (sign, off) in [(1.0, self.off_tu()), (-1.0, self.off_tl())] {
                        for i in 0..ny {
                            rowval.push(off + i);
                            nzval.push(sign * phi[((self.np - 1) * ny + i, col)]);
                        }
                    }
                }
                let nci = self.circuits.len();
                for k in j..nc {
                    for (ci, heaters) in self.circuits.iter().enumerate() {
                        if heaters.contains(&c) {
                            rowval.push(self.off_circ() + k * nci + ci);
                            nzval.push(1.0);
                        }
                    }
                }
                colptr.push(rowval.len());
            }
        }
        for (side, rows, off, soff) in
            [(self.upper, &self.rows_up, self.off_up(), 0), (self.lower, &self.rows_lo, self.off_lo(), self.n_su())]
        {
            if !side {
                continue;
            }
            for i in 0..ny {
                for (q, _) in rows.iter().enumerate().filter(|(_, r)| r.1 == i) {
                    rowval.push(off + q);
                    nzval.push(-1.0);
                }
                rowval.push(self.off_sl() + soff + i);
                nzval.push(-1.0);
                colptr.push(rowval.len());
            }
        }
        if self.terminal {
            for i in 0..ny {
                for off in [self.off_tu(), self.off_tl(), self.off_sl() + self.n_su() + self.n_sl()] {
                    rowval.push(off + i);
                    nzval.push(-1.0);
                }
                colptr.push(rowval.len());
            }
        }
    }

    /// Writes the upper triangle of H in CSC form (dense du block, diagonal slack block).
    pub fn fill_p(&self, h: &DMatrix<f64>, colptr: &mut Vec<usize>, rowval: &mut Vec<usize>, nzval: &mut Vec<f64>) {
        colptr.clear();
        rowval.clear();
        nzval.clear();
        colptr.push(0);
        let ndu = self.n_du();
        for j in 0..ndu {
            for r in 0..=j {
                rowval.push(r);
                nzval.push(h[(r, j)]);
            }
            colptr.push(rowval.len());
        }
        for j in ndu..self.n() {
            rowval.push(j);
            nzval.push(h[(j, j)]);
            colptr.push(rowval.len());
        }
    }

    /// Right-hand side b.
    pub fn fill_b(&self, s: &MpcSettings, pred: &Prediction, u_prev: &[f64], r: &[f64], b: &mut Vec<f64>) {
        b.clear();
        b.resize(self.m(), 0.0);
        let (nu, ny) = (self.nu, self.ny);
        for k in 0..self.nc {
            for c in 0..nu {
                b[k * nu + c] = s.u_max.get(c) - u_prev[c];
                b[self.off_in_lo() + k * nu + c] = u_prev[c] - s.u_min.get(c);
            }
        }
        if let Some(dm) = &s.du_max {
            for j in 0..self.nc {
                for c in 0..nu {
                    b[self.off_mv() + j * nu + c] = dm.get(c);
                    b[self.off_mv() + self.n_mv() + j * nu + c] = dm.get(c);
                }
            }
        }
        for (q, &(k, i)) in self.rows_up.iter().enumerate() {
            b[self.off_up() + q] = s.output_upper_limit(reference_at(r, ny, k, i), i) - pred.y0[(k - 1) * ny + i];
        }
        for (q, &(k, i)) in self.rows_lo.iter().enumerate() {
            b[self.off_lo() + q] = -s.output_lower_limit(reference_at(r, ny, k, i), i) + pred.y0[(k - 1) * ny + i];
        }
        if let Some(tol) = &s.terminal_tolerance {
            for i in 0..ny {
                let y0 = pred.y0[(self.np - 1) * ny + i];
                let r_np = reference_at(r, ny, self.np, i); // the reference at step Np
                b[self.off_tu() + i] = r_np + tol.get(i) - y0;
                b[self.off_tl() + i] = -(r_np - tol.get(i)) + y0;
            }
        }
        let nci = self.circuits.len();
        for (ci, circ) in s.circuits.iter().enumerate() {
            let used: f64 = circ.heaters.iter().map(|&c| u_prev[c]).sum();
            for k in 0..self.nc {
                b[self.off_circ() + k * nci + ci] = circ.limit_w - used;
            }
        }
    }
}

/// Every (step, zone) pair of the given steps, sorted.
pub fn all_rows(steps: &[usize], ny: usize) -> Vec<(usize, usize)> {
    steps.iter().flat_map(|&k| (0..ny).map(move |i| (k, i))).collect()
}

/// From this many inputs the symmetric block Phi_0'Qa Phi_0 is computed by its lower column tiles
/// and mirrored (about half the flops of the full product); below, one product (the shipped
/// 15-heater step keeps its bits).
const SYMMETRIC_TILES_FROM: usize = 64;
/// Column tile of that product.
const SYMMETRIC_TILE: usize = 48;

/// Dense objective data: H (n x n, symmetric), g (n), constant c, plus scratch.
#[derive(Debug, Clone, Default)]
pub struct Objective {
    pub h: DMatrix<f64>,
    pub g: DVector<f64>,
    pub constant: f64,
    qphi: DMatrix<f64>,
    resid: DVector<f64>,
    h_du: DMatrix<f64>,
    qy: DMatrix<f64>,
    corr: DMatrix<f64>,
    phi0_t: DMatrix<f64>,
    alpha_w: Vec<f64>,
    /// Threads of Phi_0'Qa Phi_0 from `PARALLEL_FROM_INPUTS` inputs (0 or 1: the calling thread).
    pub threads: usize,
}

impl Objective {
    /// J = sum_k (Y0+Phi du-R)' Qa (.) + du' Rb du + rho_lin*1's + rho_quad*s's = 1/2 z'Hz + g'z + c
    /// (the terminal slacks with the terminal penalties).
    pub fn compute(&mut self, lay: &QpLayout, s: &MpcSettings, pred: &Prediction, r: &[f64]) {
        let (n, ndu, ny) = (lay.n(), lay.n_du(), lay.ny);
        let rows = lay.np * ny;
        if self.h.shape() != (n, n) {
            self.h = DMatrix::zeros(n, n);
            self.g = DVector::zeros(n);
            self.h_du = DMatrix::zeros(ndu, ndu);
        }
        if self.qphi.shape() != (rows, ndu) {
            self.qphi = DMatrix::zeros(rows, ndu);
            self.resid = DVector::zeros(rows);
        }
        // Qa Phi (row scaling) and the weighted free-response residual Qa (Y0 - R). Plain slices,
        // one ny-long weight vector: nalgebra's element iterators and a per-entry `get` were the
        // bulk of this function's time at small sizes.
        self.alpha_w.clear();
        self.alpha_w.extend((0..ny).map(|i| s.alpha.get(i)));
        let (nu, nc, np) = (lay.nu, lay.nc, lay.np);
        // One move of a large bank: Phi_0'Qa Phi_0 by column tiles over threads, each tile scaling
        // its own columns of Qa Phi (`symmetric_tiles`); otherwise Qa Phi here, whole.
        let tiled = nc == 1 && pred.consecutive_moves() && nu >= SYMMETRIC_TILES_FROM;
        let threads = if tiled && nu >= PARALLEL_FROM_INPUTS { self.threads.max(1) } else { 1 };
        if ny > 0 && !tiled {
            scale_rows(self.qphi.as_mut_slice(), pred.phi.as_slice(), &self.alpha_w);
        }
        let mut constant = 0.0;
        for k in 0..lay.np {
            for i in 0..ny {
                let row = k * ny + i;
                let w = s.alpha.get(i);
                let e = pred.y0[row] - reference_at(r, ny, k + 1, i);
                self.resid[row] = w * e;
                constant += w * e * e;
            }
        }
        // Phi'Qa Phi by blocks G_ij (nu x nu, block columns i <= j). Phi is block Toeplitz, so
        // only the first block row is summed over the horizon; then
        //   G_{i+1,j+1} = G_ij - Y_{Np-i}' Qa Y_{Np-j}          (j >= 1)
        //   G_11        = G_00 + Y_0' Qa Y_0 - Y_Np' Qa Y_Np     (Y_m = Ystep_m, Y_0 = D).
        if tiled {
            // G_00 = H_du is symmetric: its lower column tiles only (about half the flops), then
            // mirrored
            symmetric_tiles(
                self.h_du.as_mut_slice(),
                self.qphi.as_mut_slice(),
                pred.phi.as_slice(),
                &self.alpha_w,
                nu,
                rows,
                threads,
            );
            let blk = self.h_du.as_mut_slice();
            for c in 0..nu {
                for r in 0..c {
                    blk[c * nu + r] = blk[r * nu + c];
                }
            }
        } else if !pred.consecutive_moves() {
            // move blocking: Phi is not block Toeplitz; Phi'Qa Phi directly (small: Nc nu columns)
            self.h_du.gemm_tr(2.0, &pred.phi, &self.qphi, 0.0);
        } else {
            // Phi_0' materialised: nalgebra's gemm_tr is a loop of dot products, gemm is blocked
            // (matrixmultiply), several times faster. (Transposed on slices: writes contiguous,
            // reads strided by `rows`.)
            if self.phi0_t.shape() != (nu, rows) {
                self.phi0_t = DMatrix::zeros(nu, rows);
            }
            for (r, dst) in self.phi0_t.as_mut_slice().chunks_exact_mut(nu.max(1)).enumerate() {
                for (c, d) in dst.iter_mut().enumerate() {
                    *d = pred.phi.as_slice()[c * rows + r];
                }
            }
            let phi0_t = DMatrixView::from_slice(self.phi0_t.as_slice(), nu, rows);
            for j in 0..nc {
                if j == 0 && nu >= SYMMETRIC_TILES_FROM {
                    // G_00 is symmetric: its lower tiles only (about half the flops), then mirrored
                    let mut blk = self.h_du.view_mut((0, 0), (nu, nu));
                    for c0 in (0..nu).step_by(SYMMETRIC_TILE) {
                        let w = SYMMETRIC_TILE.min(nu - c0);
                        let mut t = blk.view_mut((c0, c0), (nu - c0, w));
                        t.gemm(2.0, &phi0_t.rows(c0, nu - c0), &self.qphi.columns(c0, w), 0.0);
                    }
                    for c in 0..nu {
                        for r in 0..c {
                            blk[(r, c)] = blk[(c, r)];
                        }
                    }
                    continue;
                }
                let mut blk = self.h_du.view_mut((0, j * nu), (nu, nu));
                blk.gemm(2.0, &phi0_t, &self.qphi.columns(j * nu, nu), 0.0);
            }
        }
        if nc > 1 && pred.consecutive_moves() {
            if self.qy.shape() != (ny, nu) {
                self.qy = DMatrix::zeros(ny, nu);
                self.corr = DMatrix::zeros(nu, nu);
            }
            for i in 0..nc - 1 {
                for j in i..nc - 1 {
                    // corr = Y_{Np-i}' Qa Y_{Np-j}  (minus, for j == 0, Y_0' Qa Y_0)
                    self.qy.copy_from(&pred.ystep(np - j));
                    for z in 0..ny {
                        self.qy.row_mut(z).scale_mut(s.alpha.get(z));
                    }
                    self.corr.gemm_tr(2.0, &pred.ystep(np - i), &self.qy, 0.0);
                    if j == 0 {
                        self.qy.copy_from(&pred.ystep(0));
                        for z in 0..ny {
                            self.qy.row_mut(z).scale_mut(s.alpha.get(z));
                        }
                        self.corr.gemm_tr(-2.0, &pred.ystep(0), &self.qy, 1.0);
                    }
                    let src = self.h_du.view((i * nu, j * nu), (nu, nu)).clone_owned();
                    let mut dst = self.h_du.view_mut(((i + 1) * nu, (j + 1) * nu), (nu, nu));
                    dst.copy_from(&src);
                    dst -= &self.corr;
                }
            }
        }
        // Lower blocks by symmetry, then the move weights.
        for i in 0..nc {
            for j in 0..i {
                let t = self.h_du.view((j * nu, i * nu), (nu, nu)).transpose();
                self.h_du.view_mut((i * nu, j * nu), (nu, nu)).copy_from(&t);
            }
        }
        for j in 0..lay.nc {
            for c in 0..lay.nu {
                let idx = j * lay.nu + c;
                self.h_du[(idx, idx)] += 2.0 * s.beta.get(c);
            }
        }
        // Slice fill/copy (nalgebra's fill and view copy walk element iterators, slowly).
        self.h.as_mut_slice().fill(0.0);
        if ndu > 0 {
            for (dst, src) in self.h.as_mut_slice().chunks_exact_mut(n).zip(self.h_du.as_slice().chunks_exact(ndu)) {
                dst[..ndu].copy_from_slice(src);
            }
        }
        self.g.as_mut_slice().fill(0.0);
        self.g.rows_mut(0, ndu).gemv_tr(2.0, &pred.phi, &self.resid, 0.0);
        let n_out = ndu + lay.n_su() + lay.n_sl();
        for j in ndu..n {
            // the terminal slacks (last) have their own, usually milder, penalty
            let (lin, quad) = if j < n_out {
                (s.slack_linear, s.slack_quadratic)
            } else {
                (s.terminal_slack_linear, s.terminal_slack_quadratic)
            };
            self.h[(j, j)] = 2.0 * quad;
            self.g[j] = lin;
        }
        self.constant = constant;
    }
}

/// dst = Qa src for the column-major Phi-shaped src (each column's rows cycle through the ny
/// zones, weights `w`).
fn scale_rows(dst: &mut [f64], src: &[f64], w: &[f64]) {
    for (d, s) in dst.chunks_exact_mut(w.len()).zip(src.chunks_exact(w.len())) {
        for ((d, &p), &wq) in d.iter_mut().zip(s).zip(w) {
            *d = wq * p;
        }
    }
}

/// The lower column tiles of H = 2 Phi_0' Qa Phi_0 (nu x nu, column-major in `h`; the upper
/// triangle is left to the caller): tile c0..c0+w gets rows c0..nu, one gemm each, after the
/// tile's columns of `qphi` = Qa Phi_0 are filled (with one weight for every output, the
/// weight scales the product instead and `qphi` is not used). The tiles go to `threads` threads, largest
/// first, each taken by the next free thread; every tile is the same computation whichever
/// thread runs it, so the bits do not depend on the thread count.
fn symmetric_tiles(h: &mut [f64], qphi: &mut [f64], phi: &[f64], w: &[f64], nu: usize, rows: usize, threads: usize) {
    if nu == 0 {
        return;
    }
    let tile = SYMMETRIC_TILE;
    // one weight for every output (the shipped alpha): Qa Phi = alpha Phi, no scaled copy
    let uniform = w.first().filter(|&&a| w.iter().all(|&b| b.to_bits() == a.to_bits())).copied();
    let mut tiles: Vec<(usize, &mut [f64], &mut [f64])> = h[..nu * nu]
        .chunks_mut(tile * nu)
        .zip(qphi[..nu * rows].chunks_mut(tile * rows))
        .enumerate()
        .map(|(k, (hc, qc))| (k * tile, hc, qc))
        .collect();
    tiles.reverse(); // popped from the end: the tall first tiles go first
    let queue = std::sync::Mutex::new(tiles);
    let run = || loop {
        let next = queue.lock().map(|mut q| q.pop()).unwrap_or(None);
        let Some((c0, hc, qc)) = next else { break };
        let width = hc.len() / nu;
        let c_src = &phi[c0 * rows..(c0 + width) * rows];
        let (rhs, scale) = match uniform {
            Some(a) => (c_src, 2.0 * a),
            None => {
                if rows > 0 {
                    scale_rows(qc, c_src, w);
                }
                (&*qc, 2.0)
            }
        };
        // rows c0..nu of the tile = 2 Phi_0'[c0.., :] (Qa Phi_0)[:, tile]; Phi_0' read in place
        // from Phi (row stride `rows`), the same blocked kernel nalgebra's gemm calls
        let m = nu - c0;
        if m > 0 && rows > 0 {
            // SAFETY: lhs is m x rows at phi[c0 * rows..] with strides (rows, 1): its last entry is
            // phi[nu * rows - 1]; rhs is the rows x width tile (column-major, `width * rows`
            // long); the output is the m x width block at hc[c0..] with strides (1, nu) inside hc
            // (width * nu long).
            unsafe {
                matrixmultiply::dgemm(
                    m,
                    rows,
                    width,
                    scale,
                    phi[c0 * rows..nu * rows].as_ptr(),
                    rows as isize,
                    1,
                    rhs.as_ptr(),
                    1,
                    rows as isize,
                    0.0,
                    hc[c0..].as_mut_ptr(),
                    1,
                    nu as isize,
                );
            }
        }
    };
    if threads <= 1 {
        run();
    } else {
        std::thread::scope(|s| {
            for _ in 1..threads {
                s.spawn(run);
            }
            run();
        });
    }
}

/// The condensed QP in plain dense form, for inspection and for handing to another solver.
#[derive(Debug, Clone)]
pub struct CondensedQp {
    /// Full symmetric Hessian, n x n.
    pub h: DMatrix<f64>,
    pub g: DVector<f64>,
    /// Constant term: objective = 1/2 z'Hz + g'z + constant.
    pub constant: f64,
    /// Inequalities A z <= b (m x n, dense).
    pub a: DMatrix<f64>,
    pub b: DVector<f64>,
    /// Free response Y0 (Np*ny) and Phi ((Np*ny) x (Nc*nu)): y = Y0 + Phi du.
    pub y0: DVector<f64>,
    pub phi: DMatrix<f64>,
    pub n_du: usize,
    pub n_slack_upper: usize,
    pub n_slack_lower: usize,
    /// Terminal-constraint slacks (last in z).
    pub n_slack_terminal: usize,
}

impl CondensedQp {
    pub fn objective(&self, z: &[f64]) -> f64 {
        let z = DVector::from_column_slice(z);
        0.5 * (z.transpose() * &self.h * &z)[0] + self.g.dot(&z) + self.constant
    }
}

pub(crate) fn csc_to_dense(m: usize, n: usize, colptr: &[usize], rowval: &[usize], nzval: &[f64]) -> DMatrix<f64> {
    let mut a = DMatrix::zeros(m, n);
    for j in 0..n {
        for p in colptr[j]..colptr[j + 1] {
            a[(rowval[p], j)] = nzval[p];
        }
    }
    a
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::condense::Prediction;
    use crate::model::StateSpace;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The objective at a large-bank size (nu >= SYMMETRIC_TILES_FROM, so the tiled symmetric
    /// product, and the all-sparse prediction's phi_t) against its definition summed by plain
    /// loops: H_du = 2 Phi' Qa Phi + 2 beta, g_du = 2 Phi' Qa (Y0 - R).
    #[test]
    fn large_bank_objective_matches_its_definition() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let (nu, ny, np) = (SYMMETRIC_TILES_FROM + 13, SYMMETRIC_TILES_FROM + 13, 6);
        let nx = 2 * ny + nu;
        // NARX-like sparse model: y rows with a few neighbours, a shift block, input lag rows from B
        let mut a = DMatrix::zeros(nx, nx);
        let mut b = DMatrix::zeros(nx, nu);
        for i in 0..ny {
            for _ in 0..4 {
                a[(i, rng.random_range(0..nx))] = rng.random_range(-0.2..0.2);
            }
            a[(i, i)] = 0.6;
            a[(ny + i, i)] = 1.0;
            b[(i, rng.random_range(0..nu))] = rng.random_range(0.0..0.1);
        }
        for c in 0..nu {
            b[(2 * ny + c, c)] = 1.0;
        }
        let mut cm = DMatrix::zeros(ny, nx);
        for i in 0..ny {
            cm[(i, i)] = 1.0;
        }
        let m = StateSpace::new(
            a,
            b,
            cm,
            DMatrix::zeros(ny, nu),
            DVector::from_fn(nx, |_, _| rng.random_range(-1.0..1.0)),
            DVector::zeros(ny),
        )
        .unwrap();
        let x0: Vec<f64> = (0..nx).map(|_| rng.random_range(100.0..140.0)).collect();
        let u: Vec<f64> = (0..nu).map(|_| rng.random_range(0.0..500.0)).collect();
        let r: Vec<f64> = (0..ny).map(|_| 150.0).collect();
        let mut pred = Prediction::default();
        pred.compute(&m, &x0, &u, &vec![0.0; ny], np, 1);
        assert!(pred.all_sparse(), "the model should take the all-sparse path");
        // one weight for all zones (the product scaled, no weighted copy) and one per zone
        let per_zone: Vec<f64> = (0..ny).map(|i| 0.5 + (i % 7) as f64 * 0.25).collect();
        for alpha in [vec![1.5; ny], per_zone] {
            let s = MpcSettings::default().into_builder().np(np).nc(1).alpha(alpha).build().unwrap();
            objective_matches_definition(&s, &pred, &r, nu, ny, np);
        }
    }

    fn objective_matches_definition(s: &MpcSettings, pred: &Prediction, r: &[f64], nu: usize, ny: usize, np: usize) {
        let s = s.clone();
        let lay = QpLayout::new(&s, nu, ny, false);
        let mut obj = Objective::default();
        obj.compute(&lay, &s, pred, r);
        // the tiles over 2 and 3 threads: the same bits as on one
        for threads in [2, 3] {
            let mut par = Objective { threads, ..Default::default() };
            par.compute(&lay, &s, pred, r);
            let same = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits());
            assert!(same(obj.h.as_slice(), par.h.as_slice()), "{threads} threads: H differs");
            assert!(same(obj.g.as_slice(), par.g.as_slice()), "{threads} threads: g differs");
        }
        let (phi, rows) = (&pred.phi, np * ny);
        let w = |row: usize| s.alpha.get(row % ny);
        let mut worst: f64 = 0.0;
        let scale = obj.h.view((0, 0), (nu, nu)).amax();
        for i in 0..nu {
            for j in 0..nu {
                let mut want = 0.0;
                for k in 0..rows {
                    want += 2.0 * phi[(k, i)] * w(k) * phi[(k, j)];
                }
                if i == j {
                    want += 2.0 * s.beta.get(i);
                }
                worst = worst.max((obj.h[(i, j)] - want).abs());
                assert_eq!(obj.h[(i, j)], obj.h[(j, i)], "H symmetric at ({i}, {j})");
            }
            let mut g = 0.0;
            for k in 0..rows {
                g += 2.0 * phi[(k, i)] * w(k) * (pred.y0[k] - r[k % ny]);
            }
            assert!((obj.g[i] - g).abs() <= 1e-10 * (1.0 + g.abs()), "g[{i}] = {} vs {g}", obj.g[i]);
        }
        assert!(worst <= 1e-12 * scale, "H: max error {worst:e} at scale {scale:e}");
    }
}
