//! The factorization of the dual method: Cholesky H = L L' with J = L^-T formed in place, and
//! the Givens-rotation updates of J and R when a constraint joins or leaves the active set.
//!
//! Why hand-written and not nalgebra's `Cholesky` / `GivensRotation` (measured on a shared
//! 2-core machine under load, two runs, by the ignored test `tests::timing_vs_nalgebra`:
//! `cargo test -p mpc_core --release --lib timing_vs_nalgebra -- --ignored --nocapture`):
//! - Cholesky + J = L^-T: the hand-written factor works in the solver's buffers and inverts L
//!   column by column from the diagonal down (skipping the known zeros); nalgebra's
//!   `Cholesky::new` + `solve_lower_triangular_mut` on the identity took 1.15-1.3x as long at
//!   n = 30 (the shipped QP), 1.2-1.4x at n = 60 (the criterion QP) and 1.3-2.0x at n = 480
//!   (large bank): kept. From 128 variables both halves work in panels of 32 columns with
//!   the trailing updates as matrix products (matrixmultiply): 3.0-3.9x nalgebra's time at
//!   n = 240 (1.5-1.6x unblocked), 4.8-5.8x at n = 480, same test, load 1-2.
//! - Givens: nalgebra's `GivensRotation::cancel_y` + `rotate_rows` was as fast or faster
//!   (0.6-0.8x the time at n = 30 and 60, 0.94-1.0x at n = 480), because `f64::hypot` (overflow
//!   safe) costs more than its plain sqrt(a^2 + b^2). It is still hand-written because the
//!   switch changes the rounding (and the sign convention of R's diagonal) of every solve on
//!   the default path, whose closed-loop results must stay bit-identical; the rotations are a
//!   small share of a step (one add is n - q rotations of O(n) each, against the O(n^3) factor).
use nalgebra::DMatrix;

use super::dual::ActiveSetSolver;
use super::types::Constraint;

/// Size from which `factor` works in panels, and the panel width.
const BLOCKED_FROM: usize = 128;
const PANEL: usize = 32;

/// X = L^-1 (X zero on entry) in panels of PANEL columns: per panel, the forward substitution
/// of `factor` within blocks of PANEL rows, and the rows below each block updated by one
/// matrix product.
fn invert_lower_blocked(lmat: &DMatrix<f64>, inv: &mut DMatrix<f64>) {
    let n = lmat.nrows();
    let ls = lmat.as_slice();
    let mut jc0 = 0;
    while jc0 < n {
        let jc1 = (jc0 + PANEL).min(n);
        let mut r0 = jc0;
        while r0 < n {
            let r1 = (r0 + PANEL).min(n);
            {
                let xs = inv.as_mut_slice();
                for c in jc0..jc1 {
                    let col = &mut xs[c * n..(c + 1) * n];
                    for k in r0.max(c)..r1 {
                        let xk = if k == c { 1.0 / ls[k * n + k] } else { col[k] / ls[k * n + k] };
                        col[k] = xk;
                        if xk != 0.0 {
                            let lcol = &ls[k * n..(k + 1) * n];
                            for i in k + 1..r1 {
                                col[i] -= lcol[i] * xk;
                            }
                        }
                    }
                }
            }
            if r1 < n {
                let xs = inv.as_mut_slice();
                // SAFETY: A = L[r1..n, r0..r1] is another matrix; B = X[r0..r1, jc0..jc1] and
                // C = X[r1..n, jc0..jc1] are disjoint rows of the same columns of X.
                unsafe {
                    let base = xs.as_mut_ptr();
                    matrixmultiply::dgemm(
                        n - r1,
                        r1 - r0,
                        jc1 - jc0,
                        -1.0,
                        ls.as_ptr().add(r0 * n + r1),
                        1,
                        n as isize,
                        base.add(jc0 * n + r0),
                        1,
                        n as isize,
                        1.0,
                        base.add(jc0 * n + r1),
                        1,
                        n as isize,
                    );
                }
            }
            r0 = r1;
        }
        jc0 = jc1;
    }
}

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
        // From BLOCKED_FROM variables in panels of PANEL columns: the updates inside a panel as
        // below, the trailing matrix's lower part by matrix products (3x faster at 240 free
        // heaters); smaller problems (the 15-heater bank) keep the unblocked order and its bits.
        let panel = if n >= BLOCKED_FROM { PANEL } else { n };
        let mut kb = 0;
        while kb < n {
            let ke = (kb + panel).min(n);
            for k in kb..ke {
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
                for jc in k + 1..ke {
                    let f = l[(jc, k)];
                    if f != 0.0 {
                        let (ck, cj) = two_columns(l, k, jc);
                        for i in jc..n {
                            cj[i] -= f * ck[i];
                        }
                    }
                }
            }
            // L[t0.., t0..t1] -= L[t0.., kb..ke] L[t0..t1, kb..ke]' for column tiles t0..t1 >= ke:
            // the lower part (and a little above the diagonal, which is zeroed below).
            let mut t0 = ke;
            while t0 < n {
                let t1 = (t0 + PANEL).min(n);
                let ls = l.as_mut_slice();
                // SAFETY: A = L[t0..n, kb..ke] and B' = L[t0..t1, kb..ke] are read from columns
                // kb..ke, C = L[t0..n, t0..t1] is written in columns t0..t1 >= ke: disjoint
                // ranges of one n x n column-major buffer, strides within it.
                unsafe {
                    let base = ls.as_mut_ptr();
                    matrixmultiply::dgemm(
                        n - t0,
                        ke - kb,
                        t1 - t0,
                        -1.0,
                        base.add(kb * n + t0),
                        1,
                        n as isize,
                        base.add(kb * n + t0),
                        n as isize,
                        1,
                        1.0,
                        base.add(t0 * n + t0),
                        1,
                        n as isize,
                    );
                }
                t0 = t1;
            }
            kb = ke;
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
        if n >= BLOCKED_FROM {
            invert_lower_blocked(lmat, inv);
            self.j.transpose_mut();
            return true;
        }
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
        // Rotation k (rows k, k+1) zeroes R[k+1, k]. Applied column by column of R, so that R
        // is read contiguously (by rows it is a stride-n walk): column col takes rotations
        // l..col-1 in turn, then yields rotation col. The same arithmetic as row by row.
        self.rots.clear();
        let n = self.r.nrows();
        let rs = self.r.as_mut_slice();
        for col in l..q - 1 {
            let c = &mut rs[col * n..(col + 1) * n];
            for (k, &(cs, sn)) in (l..).zip(self.rots.iter()) {
                if sn != 0.0 {
                    let (a, b) = (c[k], c[k + 1]);
                    c[k] = cs * a + sn * b;
                    c[k + 1] = cs * b - sn * a;
                }
            }
            let (cs, sn, h) = givens(c[col], c[col + 1]);
            c[col] = h;
            c[col + 1] = 0.0;
            self.rots.push((cs, sn));
        }
        for (k, &(cs, sn)) in (l..).zip(self.rots.iter()) {
            if sn != 0.0 {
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

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::linalg::givens::GivensRotation;
    use nalgebra::{Cholesky, DVector, Vector2};
    use std::time::Instant;

    /// An SPD matrix like the MPC Hessians (dense, diagonally weighted).
    fn spd(n: usize) -> DMatrix<f64> {
        let f = DMatrix::from_fn(n + 3, n, |i, j| ((i * 7 + j * 13) % 17) as f64 / 17.0 - 0.4);
        f.transpose() * f + DMatrix::identity(n, n) * 1e-2
    }

    /// nalgebra's equivalent of `factor`: Cholesky, then J = L^-T by a triangular solve.
    fn factor_nalgebra(h: &DMatrix<f64>, buf: &mut DMatrix<f64>, j: &mut DMatrix<f64>) -> bool {
        buf.copy_from(h);
        let Some(chol) = Cholesky::new(std::mem::take(buf)) else { return false };
        let l = chol.unpack();
        j.fill_with_identity();
        let ok = l.solve_lower_triangular_mut(j);
        j.transpose_mut();
        *buf = l;
        ok
    }

    /// Both factorizations give the same J up to rounding.
    #[test]
    fn factor_matches_nalgebra() {
        for n in [1, 5, 30, 61, 127, 128, 129, 200, 300] {
            let h = spd(n);
            let mut s = ActiveSetSolver { j: DMatrix::zeros(n, n), r: DMatrix::zeros(n, n), ..Default::default() };
            assert!(s.factor(&h));
            let (mut buf, mut j) = (DMatrix::zeros(n, n), DMatrix::zeros(n, n));
            assert!(factor_nalgebra(&h, &mut buf, &mut j));
            assert!((&s.j - &j).amax() < 1e-9 * j.amax(), "n = {n}");
            // J' H J = I.
            let e = s.j.transpose() * &h * &s.j - DMatrix::identity(n, n);
            assert!(e.amax() < 1e-9, "n = {n}");
        }
    }

    /// Timing of the hand-written factorization and Givens updates against nalgebra's, at the
    /// sizes of the shipped (n = 30), criterion (n = 60) and large-bank (n = 480) QPs:
    /// `cargo test -p mpc_core --release --lib timing_vs_nalgebra -- --ignored --nocapture`.
    #[test]
    #[ignore = "timing, run by hand"]
    fn timing_vs_nalgebra() {
        for n in [30usize, 60, 240, 480] {
            let reps = (2_000_000 / (n * n * n / 10 + 1)).clamp(3, 20_000);
            let h = spd(n);
            let mut s = ActiveSetSolver { j: DMatrix::zeros(n, n), r: DMatrix::zeros(n, n), ..Default::default() };
            let t = Instant::now();
            for _ in 0..reps {
                assert!(s.factor(std::hint::black_box(&h)));
            }
            let ours = t.elapsed().as_secs_f64() / reps as f64;
            let (mut buf, mut j) = (DMatrix::zeros(n, n), DMatrix::zeros(n, n));
            let t = Instant::now();
            for _ in 0..reps {
                assert!(factor_nalgebra(std::hint::black_box(&h), &mut buf, &mut j));
            }
            let theirs = t.elapsed().as_secs_f64() / reps as f64;
            // Givens: zero d[1..] into J by n - 1 column rotations (one `add` with q = 0).
            let d0 = DVector::from_fn(n, |i, _| 1.0 + (i % 5) as f64);
            let greps = (20_000_000 / (n * n + 1)).clamp(10, 100_000);
            let mut jm = s.j.clone();
            let mut d = d0.clone();
            let t = Instant::now();
            for _ in 0..greps {
                d.copy_from(&d0);
                for k in (1..n).rev() {
                    let (cs, sn, hh) = givens(d[k - 1], d[k]);
                    if sn != 0.0 {
                        let (x, y) = two_columns(&mut jm, k - 1, k);
                        rotate(x, y, cs, sn);
                    }
                    d[k - 1] = hh;
                    d[k] = 0.0;
                }
            }
            let g_ours = t.elapsed().as_secs_f64() / greps as f64;
            std::hint::black_box(&jm);
            let mut jm = s.j.clone();
            let t = Instant::now();
            for _ in 0..greps {
                d.copy_from(&d0);
                for k in (1..n).rev() {
                    if let Some((rot, r)) = GivensRotation::cancel_y(&Vector2::new(d[k - 1], d[k])) {
                        // J <- J G' on columns (k-1, k): the same update as `rotate`.
                        rot.inverse().rotate_rows(&mut jm.fixed_columns_mut::<2>(k - 1));
                        d[k - 1] = r;
                        d[k] = 0.0;
                    }
                }
            }
            let g_theirs = t.elapsed().as_secs_f64() / greps as f64;
            std::hint::black_box(&jm);
            println!(
                "n = {n}: factor hand-written {:.1} us, nalgebra {:.1} us ({:.2}x); givens add hand-written {:.2} us, nalgebra {:.2} us ({:.2}x)",
                ours * 1e6,
                theirs * 1e6,
                theirs / ours,
                g_ours * 1e6,
                g_theirs * 1e6,
                g_theirs / g_ours
            );
        }
    }
}
