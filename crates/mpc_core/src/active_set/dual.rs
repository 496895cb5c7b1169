//! The dual active-set method of Goldfarb & Idnani: start at the unconstrained optimum, add the
//! most violated constraint, step primal and dual, drop constraints whose multiplier would turn
//! negative; warm starts from a given active set; pricing of bounds, candidate rows and full scans.
use nalgebra::{DMatrix, DVector};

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
    pub(super) row_norm: Vec<f64>,
    pub(super) is_active: Vec<bool>,
    pub(super) candidate: Vec<bool>,
    pub(super) candidates: Vec<usize>,
    pub(super) active_scratch: Vec<Constraint>,
    pub(super) w: DVector<f64>,
    pub(super) row_slack: DVector<f64>,
    /// Skip the data checks (finite, consistent bounds): the caller checked the problem it
    /// derived this one from.
    pub(crate) trusted_data: bool,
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
            self.refresh_primal(qp);
            // Multipliers: R u = w1 + J1'g.
            for i in (0..q).rev() {
                let mut v = self.w[i] + self.d[i];
                for k in i + 1..q {
                    v -= self.r[(i, k)] * self.mult[k];
                }
                self.mult[i] = v / self.r[(i, i)];
            }
            let worst = (0..q).min_by(|&a, &b| self.mult[a].total_cmp(&self.mult[b]));
            match worst {
                Some(l) if self.mult[l] < 0.0 => self.drop_active(l),
                _ => break,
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
        self.z.gemv(1.0, &self.j, &self.w, 0.0);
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
        // Unconstrained optimum z = -H^-1 g = -J J' g.
        self.d.gemv_tr(1.0, &self.j, &qp.g, 0.0);
        self.z.gemv(-1.0, &self.j, &self.d, 0.0);
        if !warm.is_empty() {
            self.warm_start(qp, &warm);
        }
        self.active_scratch = warm;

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
                self.rdir.resize(q, 0.0);
                for i in (0..q).rev() {
                    let mut v = self.d[i];
                    for k in i + 1..q {
                        v -= self.r[(i, k)] * self.rdir[k];
                    }
                    self.rdir[i] = v / self.r[(i, i)];
                }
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
