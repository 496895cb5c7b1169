//! Condensed predictions y = Y0 + Phi du over the horizon.
//!
//! Inputs: u_k = u_prev + sum_{j <= min(k, Nc-1)} du_j (held after Nc). With the cumulative step
//! response Ystep_m = C (sum_{t<m} A^t B) + D (Ystep_0 = D), the effect of du_j on y_k is
//! Ystep_{k-j} for k >= j. So Phi is block lower-Toeplitz and only Np+1 blocks are computed, by the
//! recursion Sx_{m+1} = A Sx_m + B (no matrix powers). The free response Y0 (all du = 0) carries
//! the affine terms e, f and the output disturbance d held over the horizon.
use nalgebra::{DMatrix, DVector};

use crate::model::StateSpace;

/// Nonzeros of a dense matrix, row-major order (rebuilt each step: the model changes).
#[derive(Debug, Clone, Default)]
struct Nonzeros {
    rows: Vec<usize>,
    cols: Vec<usize>,
    vals: Vec<f64>,
}

impl Nonzeros {
    /// Collects the nonzeros; returns false (and collects nothing) when the matrix is dense
    /// enough that a dense product is faster.
    fn collect(&mut self, m: &DMatrix<f64>) -> bool {
        self.rows.clear();
        self.cols.clear();
        self.vals.clear();
        let nnz = m.iter().filter(|v| **v != 0.0).count();
        if nnz * 2 > m.len() {
            return false;
        }
        for j in 0..m.ncols() {
            for (i, &v) in m.column(j).iter().enumerate() {
                if v != 0.0 {
                    self.rows.push(i);
                    self.cols.push(j);
                    self.vals.push(v);
                }
            }
        }
        true
    }
}

/// A split into its dense rows (gathered into a contiguous block, multiplied with gemm) and the
/// remaining sparse entries. A NARX regressor model has nx/4 dense rows (the Jacobian) and shift
/// rows with one entry each: W A = W[:, R] A[R, :] + W A_rest. For large banks the gemm runs
/// several times faster than one axpy per nonzero.
#[derive(Debug, Clone, Default)]
struct RowSplit {
    dense_rows: Vec<usize>,
    a_dense: DMatrix<f64>,
    rest: Nonzeros,
    w_dense: DMatrix<f64>,
}

impl RowSplit {
    /// Returns false when no row is dense (the plain sparse product is then as good).
    fn collect(&mut self, a: &DMatrix<f64>) -> bool {
        let (n, nx) = (a.nrows(), a.ncols());
        self.dense_rows.clear();
        // Column-major pass (contiguous) counting each row's nonzeros.
        let mut row_nnz = vec![0usize; n];
        for j in 0..nx {
            for (i, &v) in a.column(j).iter().enumerate() {
                row_nnz[i] += (v != 0.0) as usize;
            }
        }
        self.dense_rows.extend((0..n).filter(|&i| row_nnz[i] * 2 > nx));
        if self.dense_rows.is_empty() || nx < 64 {
            return false;
        }
        let nr = self.dense_rows.len();
        if self.a_dense.shape() != (nr, nx) {
            self.a_dense = DMatrix::zeros(nr, nx);
        }
        for j in 0..nx {
            let col = a.column(j);
            for (q, &i) in self.dense_rows.iter().enumerate() {
                self.a_dense[(q, j)] = col[i];
            }
        }
        let r = &mut self.rest;
        r.rows.clear();
        r.cols.clear();
        r.vals.clear();
        let mut is_dense = vec![false; n];
        for &i in &self.dense_rows {
            is_dense[i] = true;
        }
        for j in 0..nx {
            for (i, &v) in a.column(j).iter().enumerate() {
                if v != 0.0 && !is_dense[i] {
                    r.rows.push(i);
                    r.cols.push(j);
                    r.vals.push(v);
                }
            }
        }
        true
    }

    /// out = w * A.
    fn mul_right(&mut self, w: &DMatrix<f64>, out: &mut DMatrix<f64>) {
        let p = w.nrows();
        let nr = self.dense_rows.len();
        if self.w_dense.shape() != (p, nr) {
            self.w_dense = DMatrix::zeros(p, nr);
        }
        for (q, &i) in self.dense_rows.iter().enumerate() {
            self.w_dense.column_mut(q).copy_from(&w.column(i));
        }
        mul_right_sparse(w, &self.rest, out);
        out.gemm(1.0, &self.w_dense, &self.a_dense, 1.0);
    }
}

/// out = w * M for w (p x n, column-major) and M (n x q) given by its nonzeros: each nonzero
/// M[k, j] adds v * w[:, k] to out[:, j] (contiguous axpys of length p).
fn mul_right_sparse(w: &DMatrix<f64>, nz: &Nonzeros, out: &mut DMatrix<f64>) {
    out.fill(0.0);
    let p = w.nrows();
    let ws = w.as_slice();
    let os = out.as_mut_slice();
    for ((&k, &j), &v) in nz.rows.iter().zip(&nz.cols).zip(&nz.vals) {
        let src = &ws[k * p..(k + 1) * p];
        let dst = &mut os[j * p..(j + 1) * p];
        for (d, s) in dst.iter_mut().zip(src) {
            *d += v * s;
        }
    }
}

/// Reusable prediction workspace (buffers are reallocated only when dimensions change).
#[derive(Debug, Clone, Default)]
pub struct Prediction {
    pub np: usize,
    pub nc: usize,
    pub nu: usize,
    pub ny: usize,
    /// Ystep_m, m = 0..=Np, each ny x nu.
    pub ystep: Vec<DMatrix<f64>>,
    /// Phi, (Np*ny) x (Nc*nu); row (k-1)*ny + i is output i at step k, column j*nu + c is du_j of
    /// input c.
    pub phi: DMatrix<f64>,
    /// Free response Y0, length Np*ny, same row order as Phi.
    pub y0: DVector<f64>,
    // scratch: W_t = C A^t (ny x nx), Markov parameter h_t = W_t B (ny x nu)
    w: DMatrix<f64>,
    w_next: DMatrix<f64>,
    h: DMatrix<f64>,
    a_nz: Nonzeros,
    b_nz: Nonzeros,
    a_split: RowSplit,
    x: DVector<f64>,
    x_next: DVector<f64>,
    bu_e: DVector<f64>,
    y_const: DVector<f64>,
}

impl Prediction {
    fn resize(&mut self, nx: usize, nu: usize, ny: usize, np: usize, nc: usize) {
        if self.np == np && self.nc == nc && self.nu == nu && self.ny == ny && self.w.ncols() == nx {
            return;
        }
        self.np = np;
        self.nc = nc;
        self.nu = nu;
        self.ny = ny;
        self.ystep = (0..=np).map(|_| DMatrix::zeros(ny, nu)).collect();
        self.phi = DMatrix::zeros(np * ny, nc * nu);
        self.y0 = DVector::zeros(np * ny);
        self.w = DMatrix::zeros(ny, nx);
        self.w_next = DMatrix::zeros(ny, nx);
        self.h = DMatrix::zeros(ny, nu);
        self.x = DVector::zeros(nx);
        self.x_next = DVector::zeros(nx);
        self.bu_e = DVector::zeros(nx);
        self.y_const = DVector::zeros(ny);
    }

    /// Fills Ystep, Phi and Y0. Dimensions of x0, u_prev, d must already be checked.
    pub fn compute(&mut self, m: &StateSpace, x0: &[f64], u_prev: &[f64], d: &[f64], np: usize, nc: usize) {
        let (nx, nu, ny) = (m.nx(), m.nu(), m.ny());
        self.resize(nx, nu, ny, np, nc);
        let u = DVector::from_column_slice(u_prev);

        // Step-response blocks from Markov parameters h_t = C A^t B, with W_{t+1} = W_t A:
        // ny rows instead of nx, and the sparse shift structure of a NARX regressor model is used
        // when A or B is mostly zero.
        let a_sparse = self.a_nz.collect(&m.a);
        let a_split = a_sparse && self.a_split.collect(&m.a);
        let b_sparse = self.b_nz.collect(&m.b);
        self.w.copy_from(&m.c);
        self.ystep[0].copy_from(&m.d);
        for k in 1..=np {
            if b_sparse {
                mul_right_sparse(&self.w, &self.b_nz, &mut self.h);
            } else {
                self.h.gemm(1.0, &self.w, &m.b, 0.0);
            }
            let (prev, rest) = self.ystep.split_at_mut(k);
            rest[0].copy_from(&prev[k - 1]);
            rest[0] += &self.h;
            if k < np {
                if a_split {
                    self.a_split.mul_right(&self.w, &mut self.w_next);
                } else if a_sparse {
                    mul_right_sparse(&self.w, &self.a_nz, &mut self.w_next);
                } else {
                    self.w_next.gemm(1.0, &self.w, &m.a, 0.0);
                }
                std::mem::swap(&mut self.w, &mut self.w_next);
            }
        }

        // Phi blocks: (k, j) = Ystep_{k-j} for k >= j, else 0.
        for k in 1..=np {
            for j in 0..nc {
                let mut blk = self.phi.view_mut(((k - 1) * ny, j * nu), (ny, nu));
                if k >= j {
                    blk.copy_from(&self.ystep[k - j]);
                } else {
                    blk.fill(0.0);
                }
            }
        }

        // Free response: x_{k+1} = A x_k + (B u_prev + e), y_k = C x_k + (D u_prev + f + d).
        self.bu_e.copy_from(&m.e);
        self.bu_e.gemv(1.0, &m.b, &u, 1.0);
        self.y_const.copy_from(&m.f);
        self.y_const.gemv(1.0, &m.d, &u, 1.0);
        for i in 0..ny {
            self.y_const[i] += d[i];
        }
        self.x.copy_from_slice(x0);
        for k in 1..=np {
            self.x_next.copy_from(&self.bu_e);
            if a_sparse {
                for ((&r, &c), &v) in self.a_nz.rows.iter().zip(&self.a_nz.cols).zip(&self.a_nz.vals) {
                    self.x_next[r] += v * self.x[c];
                }
            } else {
                self.x_next.gemv(1.0, &m.a, &self.x, 1.0);
            }
            std::mem::swap(&mut self.x, &mut self.x_next);
            let mut yk = self.y0.rows_mut((k - 1) * ny, ny);
            yk.copy_from(&self.y_const);
            yk.gemv(1.0, &m.c, &self.x, 1.0);
        }
    }
}
