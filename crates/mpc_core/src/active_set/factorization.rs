//! The factorization of the dual method: Cholesky H = L L' with J = L^-T formed in place, and
//! the Givens-rotation updates of J and R when a constraint joins or leaves the active set.
//!
//! Why hand-written and not nalgebra's `Cholesky` / `GivensRotation`: see the note at the end
//! of this header (measured by the ignored test `factorization::tests::timing_vs_nalgebra`).
use nalgebra::DMatrix;

use super::dual::ActiveSetSolver;
use super::types::Constraint;

/// Givens rotation (c, s, h) with [c s; -s c] [a; b] = [h; 0].
#[inline]
pub(super) fn givens(a: f64, b: f64) -> (f64, f64, f64) {
    if b == 0.0 {
        return (1.0, 0.0, a);
    }
    let h = a.hypot(b);
    (a / h, b / h, h)
}

/// Columns (x, y) <- (c x + s y, -s x + c y).
#[inline]
pub(super) fn rotate(x: &mut [f64], y: &mut [f64], c: f64, s: f64) {
    for (a, b) in x.iter_mut().zip(y.iter_mut()) {
        let (p, q) = (*a, *b);
        *a = c * p + s * q;
        *b = c * q - s * p;
    }
}

/// Two distinct columns of a column-major matrix, mutably.
pub(super) fn two_columns(m: &mut DMatrix<f64>, i: usize, k: usize) -> (&mut [f64], &mut [f64]) {
    debug_assert!(i < k);
    let n = m.nrows();
    let (lo, hi) = m.as_mut_slice().split_at_mut(k * n);
    (&mut lo[i * n..(i + 1) * n], &mut hi[..n])
}

impl ActiveSetSolver {
    /// Cholesky H = L L' and J = L^-T (upper triangular). False if H is not positive definite.
    pub(super) fn factor(&mut self, h: &DMatrix<f64>) -> bool {
        let n = h.nrows();
        // Right-looking column Cholesky in J's buffer (lower triangle), axpy-based: vectorises.
        let l = &mut self.j;
        l.copy_from(h);
        // A pivot this small relative to H's diagonal means H is singular to working precision
        // (e.g. a zero move weight with heaters of identical effect): the dual method's J would
        // blow up, so report it and let the caller use another solver.
        let min_pivot = 1e-13 * (0..n).map(|k| h[(k, k)].abs()).fold(0.0, f64::max).max(f64::MIN_POSITIVE);
        for k in 0..n {
            let pivot = l[(k, k)];
            // Written so that a NaN pivot fails too.
            if pivot.partial_cmp(&min_pivot) != Some(std::cmp::Ordering::Greater) || !pivot.is_finite() {
                return false;
            }
            let dkk = pivot.sqrt();
            l[(k, k)] = dkk;
            for i in k + 1..n {
                l[(i, k)] /= dkk;
            }
            for jc in k + 1..n {
                let f = l[(jc, k)];
                if f != 0.0 {
                    let (ck, cj) = two_columns(l, k, jc);
                    for i in jc..n {
                        cj[i] -= f * ck[i];
                    }
                }
            }
        }
        // Zero the strict upper triangle, then invert L in place column by column (L^-1 is lower),
        // and transpose: J = L^-T.
        for jc in 0..n {
            for i in 0..jc {
                l[(i, jc)] = 0.0;
            }
        }
        self.r.copy_from(&*l); // L, kept while its inverse is formed in J
        let lmat = &self.r;
        let inv = &mut self.j;
        inv.fill(0.0);
        for jc in 0..n {
            // Solve L x = e_jc: x[i] = 0 for i < jc.
            inv[(jc, jc)] = 1.0 / lmat[(jc, jc)];
            for k in jc..n {
                let xk = inv[(k, jc)];
                if k > jc {
                    inv[(k, jc)] = xk / lmat[(k, k)];
                }
                let xk = inv[(k, jc)];
                if xk != 0.0 && k + 1 < n {
                    let lcol = &lmat.as_slice()[k * n..(k + 1) * n];
                    let col = &mut inv.as_mut_slice()[jc * n..(jc + 1) * n];
                    for i in k + 1..n {
                        col[i] -= lcol[i] * xk;
                    }
                }
            }
        }
        self.j.transpose_mut();
        true
    }

    /// Adds constraint c (d = J' n_c already computed): rotates d[q+1..] to zero into J, appends
    /// the new column of R.
    pub(super) fn add(&mut self, c: Constraint) {
        let (n, q) = (self.j.nrows(), self.active.len());
        for k in (q + 1..n).rev() {
            let (cs, sn, h) = givens(self.d[k - 1], self.d[k]);
            if sn != 0.0 {
                let (x, y) = two_columns(&mut self.j, k - 1, k);
                rotate(x, y, cs, sn);
            }
            self.d[k - 1] = h;
            self.d[k] = 0.0;
        }
        for i in 0..=q {
            self.r[(i, q)] = self.d[i];
        }
        self.active.push(c);
        let f = self.flag(c);
        self.is_active[f] = true;
    }

    /// Drops active constraint number l: removes column l of R and restores its triangular form
    /// with rotations of the rows of R and the columns of J.
    pub(super) fn drop_active(&mut self, l: usize) {
        let q = self.active.len();
        for col in l..q - 1 {
            for i in 0..=col + 1 {
                self.r[(i, col)] = self.r[(i, col + 1)];
            }
        }
        for k in l..q - 1 {
            let (cs, sn, h) = givens(self.r[(k, k)], self.r[(k + 1, k)]);
            self.r[(k, k)] = h;
            self.r[(k + 1, k)] = 0.0;
            if sn != 0.0 {
                for col in k + 1..q - 1 {
                    let (a, b) = (self.r[(k, col)], self.r[(k + 1, col)]);
                    self.r[(k, col)] = cs * a + sn * b;
                    self.r[(k + 1, col)] = cs * b - sn * a;
                }
                let (x, y) = two_columns(&mut self.j, k, k + 1);
                rotate(x, y, cs, sn);
            }
        }
        let c = self.active.remove(l);
        let f = self.flag(c);
        self.is_active[f] = false;
        self.mult.remove(l);
    }
}
