//! The dual active-set method of Goldfarb & Idnani: start at the unconstrained optimum, add the
//! most violated constraint, step primal and dual, drop constraints whose multiplier would turn
//! negative; warm starts from a given active set; pricing of bounds, candidate rows and full scans.
use nalgebra::{DMatrix, DVector};

use super::factorization::{givens, rotate, two_columns};
use super::types::{ActiveSetSettings, ActiveSetStatus, Constraint, DenseQp};

/// The solver and its workspace (reused between solves; no allocation when sizes repeat).
#[derive(Debug, Clone, Default)]
pub struct ActiveSetSolver {
    pub settings: ActiveSetSettings,
    /// Solution of the last solve.
    pub z: DVector<f64>,
    pub status: ActiveSetStatus,
    /// Add and drop steps of the last solve.
    pub iterations: usize,
    /// Full scans of all general rows in the last solve.
    pub full_scans: usize,
    /// Constraints taken over from the previous solve (after dropping those with negative
    /// multipliers).
    pub warm_started: usize,
    /// With status Infeasible: the violated constraint that the active ones made unsatisfiable.
    pub blocking: Option<Constraint>,
    pub(super) active: Vec<Constraint>,
    /// Multipliers of `active` (>= 0 at the optimum).
    pub(super) mult: Vec<f64>,
    pub(super) j: DMatrix<f64>,
    pub(super) r: DMatrix<f64>,
    pub(super) d: DVector<f64>,
    pub(super) step: DVector<f64>,
    pub(super) rdir: Vec<f64>,
    /// Givens rotations of one drop or extension, (cos, sin).
    pub(super) rots: Vec<(f64, f64)>,
    pub(super) row_norm: Vec<f64>,
    pub(super) is_active: Vec<bool>,
    pub(super) candidate: Vec<bool>,
    pub(super) candidates: Vec<usize>,
    pub(super) active_scratch: Vec<Constraint>,
    pub(super) w: DVector<f64>,
    pub(super) row_slack: DVector<f64>,
    /// Variables added by `solve_extended` in the last solve (0: a fresh factor).
    pub extended: usize,
    /// Skip the data checks (finite, consistent bounds): the caller checked the problem it
    /// derived this one from.
    pub(crate) trusted_data: bool,
}

/// Which vector `solve_r` works on.
#[derive(Clone, Copy)]
enum Which {
    Mult,
    Rdir,
}

/// Adds between recomputations of z from the factors (see `refresh_primal`).
const REFRESH_EVERY: usize = 8;

impl ActiveSetSolver {
    pub fn new(settings: ActiveSetSettings) -> Self {
        Self { settings, ..Default::default() }
    }

    /// Active constraints of the last solve and their multipliers.
    pub fn active_set(&self) -> impl Iterator<Item = (Constraint, f64)> + '_ {
        self.active.iter().copied().zip(self.mult.iter().copied())
    }

    /// Forgets the candidate rows (the next solve starts from the bounds only).
    pub fn reset_candidates(&mut self) {
        self.candidate.iter_mut().for_each(|c| *c = false);
        self.candidates.clear();
    }

    /// Number of general rows currently priced every iteration.
    pub fn candidate_rows(&self) -> usize {
        self.candidates.len()
    }

    /// Slack n_c'z - c_c (>= 0 when the constraint holds) and its violation tolerance.
    #[inline]
    fn slack(&self, qp: &DenseQp, c: Constraint) -> (f64, f64) {
        let tol = self.settings.tol_feas;
        match c {
            Constraint::Row(i) => (qp.b[i] - qp.at.column(i).dot(&self.z), tol * (1.0 + qp.b[i].abs())),
            Constraint::Lower(i) => (self.z[i] - qp.lb[i], tol * (1.0 + qp.lb[i].abs())),
            Constraint::Upper(i) => (qp.ub[i] - self.z[i], tol * (1.0 + qp.ub[i].abs())),
        }
    }

    /// Index of c in `is_active`: rows first, then (lower, upper) per variable.
    pub(super) fn flag(&self, c: Constraint) -> usize {
        let m = self.row_norm.len();
        match c {
            Constraint::Row(i) => i,
            Constraint::Lower(i) => m + 2 * i,
            Constraint::Upper(i) => m + 2 * i + 1,
        }
    }

    /// The most violated constraint (distance to its hyperplane), bounds and candidate rows first;
    /// all rows once those hold. None: every constraint holds.
    fn most_violated(&mut self, qp: &DenseQp) -> Option<Constraint> {
        let n = qp.n();
        let mut best: Option<(f64, Constraint)> = None;
        let consider = |c: Constraint, s: f64, tol: f64, scale: f64, best: &mut Option<(f64, Constraint)>| {
            if s < -tol {
                let v = -s / scale;
                if best.is_none_or(|(bv, _)| v > bv) {
                    *best = Some((v, c));
                }
            }
        };
        for i in 0..n {
            for c in [Constraint::Lower(i), Constraint::Upper(i)] {
                if !self.is_active[self.flag(c)] {
                    let (s, tol) = self.slack(qp, c);
                    consider(c, s, tol, 1.0, &mut best);
                }
            }
        }
        for &i in &self.candidates {
            let c = Constraint::Row(i);
            if !self.is_active[i] {
                let (s, tol) = self.slack(qp, c);
                consider(c, s, tol, self.row_norm[i], &mut best);
            }
        }
        if best.is_some() {
            return best.map(|b| b.1);
        }
        // Full scan (one gemv): every violated row becomes a candidate.
        self.full_scans += 1;
        self.row_slack.copy_from(&qp.b);
        self.row_slack.gemv_tr(-1.0, &qp.at, &self.z, 1.0);
        for i in 0..qp.m() {
            if self.is_active[i] || self.candidate[i] {
                continue;
            }
            let c = Constraint::Row(i);
            let (s, tol) = (self.row_slack[i], self.settings.tol_feas * (1.0 + qp.b[i].abs()));
            if s < -tol {
                self.candidate[i] = true;
                self.candidates.push(i);
                consider(c, s, tol, self.row_norm[i], &mut best);
            }
        }
        best.map(|b| b.1)
    }

    /// Keeps as candidates only the rows active at the optimum: they are the ones the next,
    /// similar problem most likely needs; pricing more rows every iteration costs more than the
    /// occasional extra full scan.
    fn keep_active_candidates(&mut self) {
        let flags = &self.is_active;
        let cand = &mut self.candidate;
        self.candidates.retain(|&i| {
            let keep = flags[i];
            cand[i] = keep;
            keep
        });
    }

    /// d = J' n_c.
    fn compute_d(&mut self, qp: &DenseQp, c: Constraint) {
        match c {
            Constraint::Row(i) => self.d.gemv_tr(-1.0, &self.j, &qp.at.column(i), 0.0),
            Constraint::Lower(i) => self.d.iter_mut().zip(self.j.row(i).iter()).for_each(|(d, v)| *d = *v),
            Constraint::Upper(i) => self.d.iter_mut().zip(self.j.row(i).iter()).for_each(|(d, v)| *d = -*v),
        }
    }

    /// Makes the constraints of `warm` active (those independent of the ones before them), then
    /// moves to the optimum with them as equalities and drops negative multipliers until all are
    /// nonnegative. The result is the optimum of the QP with only those constraints, the dual
    /// feasible start the method needs.
    fn warm_start(&mut self, qp: &DenseQp, warm: &[Constraint]) {
        let n = qp.n();
        for &c in warm {
            let q = self.active.len();
            if q == n {
                break;
            }
            let in_range = match c {
                Constraint::Row(i) => i < qp.m(),
                Constraint::Lower(k) | Constraint::Upper(k) => k < n,
            };
            if !in_range {
                continue;
            }
            let rhs_finite = match c {
                Constraint::Row(_) => true,
                Constraint::Lower(k) => qp.lb[k].is_finite(),
                Constraint::Upper(k) => qp.ub[k].is_finite(),
            };
            if !rhs_finite {
                continue;
            }
            self.compute_d(qp, c);
            let dd = self.d.rows(q, n - q).norm_squared();
            if dd > 1e-20 * self.d.norm_squared().max(f64::MIN_POSITIVE) {
                self.add(c);
                self.mult.push(0.0);
            }
        }
        self.restore_active_optimum(qp);
        self.warm_started = self.active.len();
    }

    /// Moves z to the optimum with the active constraints as equalities and recomputes their
    /// multipliers from the factors (R u = w1 + J1'g), dropping the most negative until all are
    /// >= 0: the result is a dual feasible start for the method.
    fn restore_active_optimum(&mut self, qp: &DenseQp) {
        loop {
            let q = self.active.len();
            self.refresh_w(qp);
            // Multipliers: R u = w1 + J1'g.
            for i in 0..q {
                self.mult[i] = self.w[i] + self.d[i];
            }
            self.solve_r(q, Which::Mult);
            let worst = (0..q).min_by(|&a, &b| self.mult[a].total_cmp(&self.mult[b]));
            match worst {
                Some(l) if self.mult[l] < 0.0 => self.drop_active(l),
                _ => break,
            }
        }
        self.z.gemv(1.0, &self.j, &self.w, 0.0);
    }

    /// x <- R^-1 x for the first q entries of `mult` or `rdir`, by columns of R (contiguous;
    /// by rows it is a stride-n walk through R, the larger cost at 240 heaters).
    fn solve_r(&mut self, q: usize, which: Which) {
        let n = self.r.nrows();
        let rs = self.r.as_slice();
        let x = match which {
            Which::Mult => &mut self.mult[..q],
            Which::Rdir => &mut self.rdir[..q],
        };
        for k in (0..q).rev() {
            let col = &rs[k * n..k * n + k + 1];
            let xk = x[k] / col[k];
            x[k] = xk;
            for (xi, &rik) in x[..k].iter_mut().zip(&col[..k]) {
                *xi -= rik * xk;
            }
        }
    }

    /// z = the optimum with the active constraints as equalities, from the factors: in the basis
    /// z = J w the objective is 1/2|w|^2 + (J'g)'w and the active constraints read R'w1 = c_W,
    /// so w1 = R^-T c_W, w2 = -J2'g. Leaves w in `w` and J'g in `d`. The accumulated steps
    /// z += t*step drift off the active constraints by rounding (with lb == ub the drift makes the
    /// opposite bound look violated and the problem "infeasible"), so z is recomputed every
    /// `REFRESH_EVERY` adds, before declaring the optimum, and before declaring infeasibility.
    fn refresh_primal(&mut self, qp: &DenseQp) {
        self.refresh_w(qp);
        self.z.gemv(1.0, &self.j, &self.w, 0.0);
    }

    /// The w and d = J'g of `refresh_primal`, without z.
    fn refresh_w(&mut self, qp: &DenseQp) {
        let (n, q) = (qp.n(), self.active.len());
        if self.w.len() != n {
            self.w = DVector::zeros(n);
        }
        self.d.gemv_tr(1.0, &self.j, &qp.g, 0.0);
        for i in 0..q {
            let mut v = match self.active[i] {
                Constraint::Row(r) => -qp.b[r],
                Constraint::Lower(k) => qp.lb[k],
                Constraint::Upper(k) => -qp.ub[k],
            };
            for k in 0..i {
                v -= self.r[(k, i)] * self.w[k];
            }
            self.w[i] = v / self.r[(i, i)];
        }
        for i in q..n {
            self.w[i] = -self.d[i];
        }
    }

    /// Solves `qp`, which is the last solved problem with `qp.n() - n_old` variables appended
    /// (the same rows, the old variables first and in the same order, their data unchanged but
    /// for g and b, which may change), from the last solve's active set: its factors are
    /// extended by one row and column of L per new variable and the active constraints' new
    /// coefficients rotated into R (O(n^2) per variable), instead of a new factor of H and the
    /// warm start's O(n^2) per active constraint. Without a solved last problem of that shape,
    /// or when a new variable's pivot is too small to extend accurately, it factors `qp` anew and
    /// warm starts from the same active set (`solve_from`).
    pub fn solve_extended(&mut self, qp: &DenseQp, n_old: usize) -> ActiveSetStatus {
        let (n, m) = (qp.n(), qp.m());
        let fits = self.status == ActiveSetStatus::Solved
            && self.j.shape() == (n_old, n_old)
            && self.row_norm.len() == m
            && n >= n_old
            && self.active.len() <= n_old;
        if !fits || !self.try_extend(qp, n_old) {
            let warm = std::mem::take(&mut self.active);
            self.status = self.solve_inner(qp, Some(&warm));
            self.active_scratch = warm;
            return self.status;
        }
        self.extended = n - n_old;
        self.iterations = 0;
        self.full_scans = 0;
        self.blocking = None;
        if !self.trusted_data {
            if let Err(st) = qp.check() {
                self.status = st;
                return st;
            }
        }
        self.restore_active_optimum(qp);
        self.warm_started = self.active.len();
        self.status = self.iterate(qp);
        self.status
    }

    /// The factors of the last solve grown to the variables of `qp` (see `solve_extended`).
    /// False (the factors then are invalid) when a pivot is not safely positive.
    fn try_extend(&mut self, qp: &DenseQp, n_old: usize) -> bool {
        let (n, m, q) = (qp.n(), qp.m(), self.active.len());
        let grow = |a: &DMatrix<f64>| {
            let mut b = DMatrix::zeros(n, n);
            b.view_mut((0, 0), (n_old, n_old)).copy_from(a);
            b
        };
        self.j = grow(&self.j);
        self.r = grow(&self.r);
        self.d = DVector::zeros(n);
        self.step = DVector::zeros(n);
        self.z = DVector::zeros(n);
        self.w = DVector::zeros(n);
        // Flags: rows first, then the bounds per variable, so the new variables' come last.
        self.is_active.resize(m + 2 * n, false);
        self.row_norm.clear();
        self.row_norm.extend(qp.at.column_iter().map(|c| c.norm().max(f64::MIN_POSITIVE)));
        let max_diag = (0..n).map(|k| qp.h[(k, k)].abs()).fold(0.0, f64::max).max(f64::MIN_POSITIVE);
        let mut t = DVector::zeros(n);
        let mut wv = vec![0.0; q];
        for p in n_old..n {
            // H grows by [h; h_pp]: L by the row [l', lambda] with L l = h, lambda^2 = h_pp - |l|^2,
            // so J = L^-T Q grows by the column [v; 1/lambda], v = -J t / lambda with t = J'h
            // (|t| = |l|: Q is orthogonal).
            let h = qp.h.column(p);
            let h = h.rows(0, p);
            let jp = self.j.view((0, 0), (p, p));
            let mut tp = t.rows_mut(0, p);
            tp.gemv_tr(1.0, &jp, &h, 0.0);
            let hpp = qp.h[(p, p)];
            let lam2 = hpp - tp.norm_squared();
            // Far above the fresh factor's 1e-13 limit: the subtraction cancels digits, so a
            // small Schur complement goes to a fresh factor instead.
            if !(lam2 > 1e-8 * hpp.abs() && lam2 > 1e-13 * max_diag && lam2.is_finite()) {
                return false;
            }
            let lam = lam2.sqrt();
            let (jcols, jp_col) = {
                let (lo, hi) = self.j.as_mut_slice().split_at_mut(p * n);
                (&*lo, &mut hi[..n])
            };
            jp_col.iter_mut().for_each(|v| *v = 0.0);
            for k in 0..p {
                let tk = t[k];
                if tk != 0.0 {
                    let col = &jcols[k * n..k * n + p];
                    for (v, &jk) in jp_col[..p].iter_mut().zip(col) {
                        *v -= jk * tk;
                    }
                }
            }
            jp_col[..p].iter_mut().for_each(|v| *v /= lam);
            jp_col[p] = 1.0 / lam;
            // The new row of J'N: w_i = (n_pi - t_1' R e_i) / lambda, n_pi the new variable's
            // coefficient in active normal i (0 for the old variables' bounds).
            for (i, wi) in wv.iter_mut().enumerate() {
                let npi = match self.active[i] {
                    Constraint::Row(r) => -qp.at[(p, r)],
                    Constraint::Lower(_) | Constraint::Upper(_) => 0.0,
                };
                let mut acc = npi;
                for k in 0..=i {
                    acc -= t[k] * self.r[(k, i)];
                }
                *wi = acc / lam;
            }
            // Rotate it into R (rotation k between row k of R and the new row zeroes w_k), column
            // by column of R so that R is read contiguously: column i takes rotations 0..i-1,
            // then yields rotation i. Then the same rotations on columns (k, p) of J.
            self.rots.clear();
            let rs = self.r.as_mut_slice();
            for i in 0..q {
                let col = &mut rs[i * n..i * n + i + 1];
                let mut wi = wv[i];
                for (k, &(cs, sn)) in self.rots.iter().enumerate() {
                    let a = col[k];
                    col[k] = cs * a + sn * wi;
                    wi = cs * wi - sn * a;
                }
                let (cs, sn, hh) = givens(col[i], wi);
                col[i] = hh;
                self.rots.push((cs, sn));
            }
            for (k, &(cs, sn)) in self.rots.iter().enumerate() {
                if sn != 0.0 {
                    let (x, y) = two_columns(&mut self.j, k, p);
                    rotate(&mut x[..=p], &mut y[..=p], cs, sn);
                }
            }
        }
        true
    }

    /// Solves the QP; the solution is in `self.z`, the outcome in `self.status`.
    pub fn solve(&mut self, qp: &DenseQp) -> ActiveSetStatus {
        self.status = self.solve_inner(qp, None);
        self.status
    }

    /// Solves starting from the given active set (constraints of this `qp`) instead of the
    /// previous one.
    pub fn solve_from(&mut self, qp: &DenseQp, warm: &[Constraint]) -> ActiveSetStatus {
        self.status = self.solve_inner(qp, Some(warm));
        self.status
    }

    fn solve_inner(&mut self, qp: &DenseQp, given: Option<&[Constraint]>) -> ActiveSetStatus {
        let (n, m) = (qp.n(), qp.m());
        self.extended = 0;
        self.iterations = 0;
        self.full_scans = 0;
        self.warm_started = 0;
        self.blocking = None;
        let same_size = self.j.shape() == (n, n) && self.row_norm.len() == m;
        // The previous active set moves to `warm` (both buffers keep their allocation).
        std::mem::swap(&mut self.active, &mut self.active_scratch);
        self.active.clear();
        let mut warm = std::mem::take(&mut self.active_scratch);
        if let Some(g) = given {
            warm.clear();
            warm.extend_from_slice(g);
        } else if !(same_size && self.settings.warm_start && self.status == ActiveSetStatus::Solved) {
            warm.clear();
        }
        self.mult.clear();
        if self.j.shape() != (n, n) {
            self.j = DMatrix::zeros(n, n);
            self.r = DMatrix::zeros(n, n);
            self.d = DVector::zeros(n);
            self.step = DVector::zeros(n);
            self.z = DVector::zeros(n);
        }
        if self.candidate.len() != m || self.row_norm.len() != m {
            self.candidate = vec![false; m];
            self.candidates.clear();
        }
        if self.row_slack.len() != m {
            self.row_slack = DVector::zeros(m);
        }
        self.row_norm.clear();
        self.row_norm.extend(qp.at.column_iter().map(|c| c.norm().max(f64::MIN_POSITIVE)));
        self.is_active.clear();
        self.is_active.resize(m + 2 * n, false);
        if !self.trusted_data {
            if let Err(st) = qp.check() {
                return st;
            }
        }
        if !self.factor(&qp.h) {
            return ActiveSetStatus::NotStrictlyConvex;
        }
        // Warm bounds on the last variables, the last first: with J's columns reversed (J = L^-T
        // P is as valid a factor, P a permutation), row n-1-i of J is zero beyond column i, so
        // the i-th of them joins the active set without a rotation (n - q rotations each
        // otherwise: 150 such bounds at 240 heaters cost 5-8 ms).
        let run = warm
            .iter()
            .enumerate()
            .take_while(|&(i, c)| matches!(c, Constraint::Lower(k) | Constraint::Upper(k) if k + 1 + i == n))
            .count();
        if run >= 2 {
            for c in 0..n / 2 {
                self.j.swap_columns(c, n - 1 - c);
            }
        }
        // Unconstrained optimum z = -H^-1 g = -J J' g.
        self.d.gemv_tr(1.0, &self.j, &qp.g, 0.0);
        self.z.gemv(-1.0, &self.j, &self.d, 0.0);
        if !warm.is_empty() {
            self.warm_start(qp, &warm);
        }
        self.active_scratch = warm;
        self.iterate(qp)
    }

    /// The iteration from a dual feasible start (z the optimum with the active constraints as
    /// equalities, multipliers >= 0): add the most violated constraint, drop what blocks it.
    fn iterate(&mut self, qp: &DenseQp) -> ActiveSetStatus {
        let n = qp.n();
        // z came from the factors with no accumulated step since (refresh_primal) when fresh.
        let (mut fresh, mut adds_since_refresh) = (true, 0usize);
        'outer: loop {
            let Some(p) = self.most_violated(qp) else {
                if !fresh {
                    self.refresh_primal(qp);
                    fresh = true;
                    continue;
                }
                self.keep_active_candidates();
                // NaN compares false with every tolerance: never call a non-finite point solved.
                if !self.z.iter().all(|v| v.is_finite()) {
                    return ActiveSetStatus::NumericalError;
                }
                return ActiveSetStatus::Solved;
            };
            // Multiplier of p grows from 0; existing ones change along -r.
            let mut mult_p = 0.0;
            loop {
                self.iterations += 1;
                if self.iterations > self.settings.max_iter {
                    return ActiveSetStatus::MaxIterations;
                }
                let q = self.active.len();
                self.compute_d(qp, p);
                // Primal direction J2 d2 and its effect n_p' step = |d2|^2.
                let d2 = self.d.rows(q, n - q);
                let dd = d2.norm_squared();
                let dnorm2 = self.d.norm_squared();
                self.step.gemv(1.0, &self.j.columns(q, n - q), &d2, 0.0);
                // Dual direction r = R^-1 d1 (back substitution).
                self.rdir.clear();
                self.rdir.extend_from_slice(&self.d.as_slice()[..q]);
                self.solve_r(q, Which::Rdir);
                // Partial step: largest t keeping the active multipliers >= 0.
                let mut t1 = f64::INFINITY;
                let mut l_drop = usize::MAX;
                for (k, (&rk, &uk)) in self.rdir.iter().zip(&self.mult).enumerate() {
                    if rk > 1e-12 * (1.0 + uk.abs()) {
                        let t = uk / rk;
                        if t < t1 {
                            t1 = t;
                            l_drop = k;
                        }
                    }
                }
                // Full step: makes p active. Undefined when n_p depends on the active normals.
                let (s_p, _) = self.slack(qp, p);
                let t2 = if dd > 1e-20 * dnorm2.max(f64::MIN_POSITIVE) { -s_p / dd } else { f64::INFINITY };
                if !t1.is_finite() && !t2.is_finite() {
                    if !fresh {
                        // Possibly rounding: restart from the exact optimum on the active set.
                        self.restore_active_optimum(qp);
                        fresh = true;
                        continue 'outer;
                    }
                    self.blocking = Some(p);
                    return ActiveSetStatus::Infeasible;
                }
                let t = t1.min(t2);
                if !t.is_finite() || t.is_nan() {
                    return ActiveSetStatus::NumericalError;
                }
                if t2.is_finite() {
                    self.z.axpy(t, &self.step, 1.0);
                    fresh = false;
                }
                for (u, rk) in self.mult.iter_mut().zip(&self.rdir) {
                    *u -= t * rk;
                }
                mult_p += t;
                if t2 <= t1 {
                    self.add(p);
                    self.mult.push(mult_p);
                    adds_since_refresh += 1;
                    if adds_since_refresh >= REFRESH_EVERY {
                        self.refresh_primal(qp);
                        (fresh, adds_since_refresh) = (true, 0);
                    }
                    break;
                }
                self.drop_active(l_drop);
            }
            if !self.z.iter().all(|v| v.is_finite()) {
                return ActiveSetStatus::NumericalError;
            }
        }
    }
}
