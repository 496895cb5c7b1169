//! Dense dual active-set QP solver (Goldfarb & Idnani 1983, the method of quadprog and, in a
//! variant, of MATLAB's KWIK MPC solver) for small dense strictly convex QPs:
//!
//!   minimise 1/2 z'Hz + g'z   s.t.   A z <= b (general rows),   lb <= z <= ub (simple bounds).
//!
//! Why a second solver next to clarabel: the condensed MPC QP is dense (every output row touches
//! every move), so an interior-point method pays a dense factorisation per iteration, ~15 times.
//! The dual method starts at the unconstrained optimum and adds one violated constraint at a time
//! with O(n^2) rank-one updates, and only the constraints that end up active are ever touched.
//!
//! Algebra: H = L L', J = L^-T Q and R upper triangular with J' N = [R; 0] for the active
//! normals N (constraints written n_i'z >= c_i, i.e. n_i = -a_i, c_i = -b_i). Adding or dropping
//! a constraint updates J and R with Givens rotations; the step directions are
//! primal J2 d2 and dual R^-1 d1 with d = J' n_p.
//!
//! Pricing: bounds are checked every iteration (O(n)); general rows are checked only in a
//! candidate subset, and all rows once the subset is satisfied (violated rows join the subset).
//! The subset persists between solves of the same size, so a controller that solves similar
//! QPs each step rarely scans all rows more than once or twice.
use nalgebra::{DMatrix, DVector};

/// How a solve ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ActiveSetStatus {
    /// Every constraint holds to `tol_feas` and the multipliers are nonnegative.
    Solved,
    /// `max_iter` add/drop steps were not enough (cycling on degenerate data, or a huge problem).
    MaxIterations,
    /// H is not positive definite (Cholesky failed): the method needs a strictly convex QP.
    NotStrictlyConvex,
    /// A violated constraint cannot be satisfied together with the active ones.
    Infeasible,
    /// Non-finite data or an intermediate NaN.
    NumericalError,
    /// Not solved yet.
    #[default]
    Unsolved,
}

/// Limits and tolerances.
#[derive(Debug, Clone, PartialEq)]
pub struct ActiveSetSettings {
    /// Add and drop steps per solve.
    pub max_iter: usize,
    /// A constraint counts as violated when it misses by more than tol_feas * (1 + |rhs|).
    pub tol_feas: f64,
    /// Start from the previous solve's active set (same sizes): consecutive MPC QPs are close,
    /// so most of the active set carries over and few add/drop steps remain.
    pub warm_start: bool,
}

impl Default for ActiveSetSettings {
    fn default() -> Self {
        Self { max_iter: 2000, tol_feas: 1e-9, warm_start: true }
    }
}

/// Problem data, updated in place between solves. `at` holds A transposed (column i is row i
/// of A) so every constraint normal is contiguous. Infinite bounds are allowed.
#[derive(Debug, Clone, Default)]
pub struct DenseQp {
    pub h: DMatrix<f64>,
    pub g: DVector<f64>,
    pub at: DMatrix<f64>,
    pub b: DVector<f64>,
    pub lb: DVector<f64>,
    pub ub: DVector<f64>,
}

impl DenseQp {
    /// Sizes the buffers for n variables and m general rows (data zeroed only on a size change;
    /// bounds then default to free).
    pub fn resize(&mut self, n: usize, m: usize) {
        if self.h.shape() != (n, n) {
            self.h = DMatrix::zeros(n, n);
            self.g = DVector::zeros(n);
            self.lb = DVector::from_element(n, f64::NEG_INFINITY);
            self.ub = DVector::from_element(n, f64::INFINITY);
        }
        if self.at.shape() != (n, m) {
            self.at = DMatrix::zeros(n, m);
            self.b = DVector::zeros(m);
        }
    }
    pub fn n(&self) -> usize {
        self.h.nrows()
    }
    pub fn m(&self) -> usize {
        self.at.ncols()
    }
    /// NumericalError for non-finite data (NaN bounds), Infeasible for lb > ub or a bound no
    /// finite value meets (lb = +inf, ub = -inf).
    pub fn check(&self) -> Result<(), ActiveSetStatus> {
        let finite = self.h.iter().chain(self.g.iter()).chain(self.at.iter()).chain(self.b.iter()).all(|v| v.is_finite())
            && self.lb.iter().chain(self.ub.iter()).all(|v| !v.is_nan());
        if !finite {
            return Err(ActiveSetStatus::NumericalError);
        }
        let inconsistent = (0..self.n())
            .any(|i| self.lb[i] > self.ub[i] || self.lb[i] == f64::INFINITY || self.ub[i] == f64::NEG_INFINITY);
        if inconsistent {
            return Err(ActiveSetStatus::Infeasible);
        }
        Ok(())
    }

    /// Objective 1/2 z'Hz + g'z.
    pub fn objective(&self, z: &DVector<f64>) -> f64 {
        0.5 * z.dot(&(&self.h * z)) + self.g.dot(z)
    }
}

/// A constraint: general row i, or a bound of variable i.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Constraint {
    Row(usize),
    Lower(usize),
    Upper(usize),
}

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
    active: Vec<Constraint>,
    /// Multipliers of `active` (>= 0 at the optimum).
    mult: Vec<f64>,
    j: DMatrix<f64>,
    r: DMatrix<f64>,
    d: DVector<f64>,
    step: DVector<f64>,
    rdir: Vec<f64>,
    row_norm: Vec<f64>,
    is_active: Vec<bool>,
    candidate: Vec<bool>,
    candidates: Vec<usize>,
    active_scratch: Vec<Constraint>,
    w: DVector<f64>,
    row_slack: DVector<f64>,
    /// Skip the data checks (finite, consistent bounds): the caller checked the problem it
    /// derived this one from.
    pub(crate) trusted_data: bool,
}

/// Adds between recomputations of z from the factors (see `refresh_primal`).
const REFRESH_EVERY: usize = 8;

/// Givens rotation (c, s, h) with [c s; -s c] [a; b] = [h; 0].
#[inline]
fn givens(a: f64, b: f64) -> (f64, f64, f64) {
    if b == 0.0 {
        return (1.0, 0.0, a);
    }
    let h = a.hypot(b);
    (a / h, b / h, h)
}

/// Columns (x, y) <- (c x + s y, -s x + c y).
#[inline]
fn rotate(x: &mut [f64], y: &mut [f64], c: f64, s: f64) {
    for (a, b) in x.iter_mut().zip(y.iter_mut()) {
        let (p, q) = (*a, *b);
        *a = c * p + s * q;
        *b = c * q - s * p;
    }
}

/// Two distinct columns of a column-major matrix, mutably.
fn two_columns(m: &mut DMatrix<f64>, i: usize, k: usize) -> (&mut [f64], &mut [f64]) {
    debug_assert!(i < k);
    let n = m.nrows();
    let (lo, hi) = m.as_mut_slice().split_at_mut(k * n);
    (&mut lo[i * n..(i + 1) * n], &mut hi[..n])
}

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
    fn flag(&self, c: Constraint) -> usize {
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

    /// Cholesky H = L L' and J = L^-T (upper triangular). False if H is not positive definite.
    fn factor(&mut self, h: &DMatrix<f64>) -> bool {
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
    fn add(&mut self, c: Constraint) {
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
    fn drop_active(&mut self, l: usize) {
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

/// Which bound a fixed variable sits on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Fixed {
    Free,
    AtLower,
    AtUpper,
}

/// Bound fixing around the dual active-set method. Variables whose bound was active in the
/// previous solve are fixed at it; the dual method solves the QP in the remaining (free)
/// variables; a fixed variable whose bound multiplier comes out negative is released and the
/// smaller QP solved again. The answer is accepted only when the full problem's KKT conditions
/// hold, so it is the optimum; otherwise (or after `MAX_ROUNDS`) the full QP is solved from
/// scratch. Why: in a heat-up most heaters sit at 0 or 500 W, and the dual method's cost per
/// step is O(n^2) in the variables it carries, so the free variables are all it should carry.
#[derive(Debug, Clone, Default)]
pub struct BoundFixingSolver {
    pub inner: ActiveSetSolver,
    /// Solution of the last solve (full variables).
    pub z: DVector<f64>,
    pub status: ActiveSetStatus,
    /// Add and drop steps over all reduced solves of the last call.
    pub iterations: usize,
    /// Reduced solves in the last call (1 when the fixed set was right).
    pub rounds: usize,
    /// Variables fixed at a bound in the final round.
    pub fixed_count: usize,
    /// Rounds of the last call whose reduced problem was infeasible (fixed variables freed).
    pub infeasible_rounds: usize,
    reduced: DenseQp,
    fixed: Vec<Fixed>,
    free: Vec<usize>,
    /// Position of each variable in the reduced problem (usize::MAX when fixed).
    pos: Vec<usize>,
    /// Active constraints of the last solve, full indices.
    active_full: Vec<(Constraint, f64)>,
    warm: Vec<Constraint>,
    zb: DVector<f64>,
    hzb: DVector<f64>,
    grad: DVector<f64>,
}

const MAX_ROUNDS: usize = 8;

impl BoundFixingSolver {
    pub fn new(settings: ActiveSetSettings) -> Self {
        Self { inner: ActiveSetSolver::new(settings), ..Default::default() }
    }

    /// Active constraints (full indices) and multipliers of the last solve, fixed bounds included.
    pub fn active_set(&self) -> impl Iterator<Item = (Constraint, f64)> + '_ {
        self.active_full.iter().copied()
    }

    pub fn solve(&mut self, qp: &DenseQp) -> ActiveSetStatus {
        let n = qp.n();
        self.iterations = 0;
        self.rounds = 0;
        self.infeasible_rounds = 0;
        // Checked on the full problem: a fixed variable never reaches the inner solver, and the
        // reduced problems are derived from checked data.
        if let Err(st) = qp.check() {
            self.status = st;
            return st;
        }
        self.inner.trusted_data = true;
        let warm_ok = self.inner.settings.warm_start && self.status == ActiveSetStatus::Solved && self.fixed.len() == n;
        if !warm_ok {
            self.fixed.clear();
            self.fixed.resize(n, Fixed::Free);
            self.active_full.clear();
            self.guess_from_unconstrained(qp);
        } else {
            // Fix the bounds that were active (and are still finite).
            self.fixed.iter_mut().for_each(|f| *f = Fixed::Free);
            for &(c, _) in &self.active_full {
                match c {
                    Constraint::Lower(i) if qp.lb[i].is_finite() => self.fixed[i] = Fixed::AtLower,
                    Constraint::Upper(i) if qp.ub[i].is_finite() => self.fixed[i] = Fixed::AtUpper,
                    _ => {}
                }
            }
        }
        self.status = self.solve_rounds(qp);
        if self.status != ActiveSetStatus::Solved && self.fixed.iter().any(|f| *f != Fixed::Free) {
            // The fixed set led nowhere: the full problem, cold.
            self.fixed.iter_mut().for_each(|f| *f = Fixed::Free);
            self.active_full.clear();
            self.status = self.solve_rounds(qp);
        }
        self.status
    }

    /// Cold start: fix the bounds that the unconstrained optimum violates. Only a guess (the
    /// rounds release what is wrong), but in a heat-up it fixes every saturated heater at once
    /// instead of the dual method adding their bounds one O(n^2) step at a time.
    fn guess_from_unconstrained(&mut self, qp: &DenseQp) {
        let Some(chol) = qp.h.clone().cholesky() else { return };
        let z = chol.solve(&(-&qp.g));
        for i in 0..qp.n() {
            if z[i] < qp.lb[i] && qp.lb[i].is_finite() {
                self.fixed[i] = Fixed::AtLower;
            } else if z[i] > qp.ub[i] && qp.ub[i].is_finite() {
                self.fixed[i] = Fixed::AtUpper;
            }
        }
    }

    fn solve_rounds(&mut self, qp: &DenseQp) -> ActiveSetStatus {
        let n = qp.n();
        if self.z.len() != n {
            self.z = DVector::zeros(n);
            self.grad = DVector::zeros(n);
        }
        loop {
            self.rounds += 1;
            self.build_reduced(qp);
            // Warm start: the previous active rows and the bounds of variables still free.
            self.warm.clear();
            for &(c, _) in &self.active_full {
                match c {
                    Constraint::Row(i) => self.warm.push(Constraint::Row(i)),
                    Constraint::Lower(i) if self.pos[i] != usize::MAX => self.warm.push(Constraint::Lower(self.pos[i])),
                    Constraint::Upper(i) if self.pos[i] != usize::MAX => self.warm.push(Constraint::Upper(self.pos[i])),
                    _ => {}
                }
            }
            let st = if self.inner.settings.warm_start {
                self.inner.solve_from(&self.reduced, &self.warm)
            } else {
                self.inner.solve_from(&self.reduced, &[])
            };
            self.iterations += self.inner.iterations;
            if st == ActiveSetStatus::Infeasible && self.release_blocking(qp) && self.rounds < MAX_ROUNDS {
                self.infeasible_rounds += 1;
                continue;
            }
            if st != ActiveSetStatus::Solved {
                return st;
            }
            // Full solution and active set.
            for i in 0..n {
                self.z[i] = match self.fixed[i] {
                    Fixed::Free => self.inner.z[self.pos[i]],
                    Fixed::AtLower => qp.lb[i],
                    Fixed::AtUpper => qp.ub[i],
                };
            }
            self.active_full.clear();
            for (c, u) in self.inner.active_set() {
                let c = match c {
                    Constraint::Row(i) => Constraint::Row(i),
                    Constraint::Lower(k) => Constraint::Lower(self.free[k]),
                    Constraint::Upper(k) => Constraint::Upper(self.free[k]),
                };
                self.active_full.push((c, u));
            }
            // Multipliers of the fixed bounds from stationarity: grad = Hz + g + A'mu;
            // at a lower bound grad_i = lambda_i, at an upper bound grad_i = -lambda_i.
            let fixed_any = self.fixed.iter().any(|f| *f != Fixed::Free);
            self.fixed_count = self.fixed.iter().filter(|f| **f != Fixed::Free).count();
            if !fixed_any {
                return ActiveSetStatus::Solved;
            }
            self.grad.copy_from(&qp.g);
            self.grad.gemv(1.0, &qp.h, &self.z, 1.0);
            for &(c, u) in &self.active_full {
                if let Constraint::Row(i) = c {
                    self.grad.axpy(u, &qp.at.column(i), 1.0);
                }
            }
            let tol = self.inner.settings.tol_feas * (1.0 + qp.g.amax());
            let mut released = false;
            for i in 0..n {
                let lambda = match self.fixed[i] {
                    Fixed::Free => continue,
                    Fixed::AtLower => self.grad[i],
                    Fixed::AtUpper => -self.grad[i],
                };
                if lambda < -tol {
                    self.fixed[i] = Fixed::Free;
                    released = true;
                } else {
                    let c = if self.fixed[i] == Fixed::AtLower { Constraint::Lower(i) } else { Constraint::Upper(i) };
                    self.active_full.push((c, lambda.max(0.0)));
                }
            }
            if !released {
                return ActiveSetStatus::Solved;
            }
            if self.rounds >= MAX_ROUNDS {
                return ActiveSetStatus::MaxIterations;
            }
            // Drop the fixed bounds just pushed; keep the reduced active set for the warm start.
            let fixed = &self.fixed;
            self.active_full.retain(|(c, _)| match c {
                Constraint::Row(_) => true,
                Constraint::Lower(i) | Constraint::Upper(i) => fixed[*i] == Fixed::Free,
            });
        }
    }

    /// A reduced problem can be infeasible only through its fixed variables (e.g. soft output
    /// rows with their slacks fixed at 0): frees the fixed variables of the row that blocked and
    /// of the rows active when it did. Returns false when there is none to free.
    fn release_blocking(&mut self, qp: &DenseQp) -> bool {
        let Some(blocking) = self.inner.blocking else { return false };
        let rows = std::iter::once(blocking)
            .chain(self.inner.active_set().map(|(c, _)| c))
            .filter_map(|c| if let Constraint::Row(r) = c { Some(r) } else { None });
        let mut released = false;
        for row in rows {
            let a = qp.at.column(row);
            for i in 0..qp.n() {
                if self.fixed[i] != Fixed::Free && a[i] != 0.0 {
                    self.fixed[i] = Fixed::Free;
                    released = true;
                }
            }
        }
        released
    }

    /// The QP in the free variables: H_FF, g_F + H_FB z_B, rows A_F with b - A_B z_B.
    fn build_reduced(&mut self, qp: &DenseQp) {
        let (n, m) = (qp.n(), qp.m());
        self.free.clear();
        self.pos.clear();
        self.pos.resize(n, usize::MAX);
        if self.zb.len() != n {
            self.zb = DVector::zeros(n);
        }
        for i in 0..n {
            self.zb[i] = match self.fixed[i] {
                Fixed::Free => {
                    self.pos[i] = self.free.len();
                    self.free.push(i);
                    0.0
                }
                Fixed::AtLower => qp.lb[i],
                Fixed::AtUpper => qp.ub[i],
            };
        }
        let nf = self.free.len();
        let r = &mut self.reduced;
        r.resize(nf, m);
        // Fixed part folded into g and b: g_F += (H z_B)_F, b -= A z_B.
        if self.hzb.len() != n {
            self.hzb = DVector::zeros(n);
        }
        self.hzb.gemv(1.0, &qp.h, &self.zb, 0.0);
        r.b.copy_from(&qp.b);
        r.b.gemv_tr(-1.0, &qp.at, &self.zb, 1.0);
        let (hs, n_src) = (qp.h.as_slice(), qp.h.nrows());
        for (a, &i) in self.free.iter().enumerate() {
            let src = &hs[i * n_src..(i + 1) * n_src];
            let mut dst = r.h.column_mut(a);
            for (b, &k) in self.free.iter().enumerate() {
                dst[b] = src[k];
            }
            r.g[a] = qp.g[i] + self.hzb[i];
            r.lb[a] = qp.lb[i];
            r.ub[a] = qp.ub[i];
        }
        let (ats, nf) = (qp.at.as_slice(), self.free.len());
        let rs = r.at.as_mut_slice();
        for row in 0..m {
            let src = &ats[row * n..(row + 1) * n];
            let dst = &mut rs[row * nf..(row + 1) * nf];
            for (d, &i) in dst.iter_mut().zip(&self.free) {
                *d = src[i];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A random strictly convex QP with a known feasible point (so it is feasible).
    fn random_qp(rng: &mut ChaCha8Rng, n: usize, m: usize, bounded: bool) -> DenseQp {
        let mut qp = DenseQp::default();
        qp.resize(n, m);
        let f = DMatrix::from_fn(n + 2, n, |_, _| rng.random_range(-1.0..1.0));
        qp.h = f.transpose() * &f + DMatrix::identity(n, n) * 1e-3;
        qp.g = DVector::from_fn(n, |_, _| rng.random_range(-10.0..10.0));
        let z_feas = DVector::from_fn(n, |_, _| rng.random_range(-1.0..1.0));
        qp.at = DMatrix::from_fn(n, m, |_, _| rng.random_range(-1.0..1.0));
        let az = qp.at.transpose() * &z_feas;
        qp.b = DVector::from_fn(m, |i, _| az[i] + rng.random_range(0.0..0.5));
        if bounded {
            for i in 0..n {
                if rng.random_bool(0.7) {
                    qp.lb[i] = z_feas[i] - rng.random_range(0.0..0.5);
                }
                if rng.random_bool(0.7) {
                    qp.ub[i] = z_feas[i] + rng.random_range(0.0..0.5);
                }
            }
        }
        qp
    }

    /// KKT conditions of the convex QP: primal and dual feasibility, stationarity, complementarity.
    /// Together they certify optimality independently of how the point was found.
    fn assert_kkt(qp: &DenseQp, s: &ActiveSetSolver) {
        assert_kkt_of(qp, &s.z, s.active_set());
    }

    fn assert_kkt_of(qp: &DenseQp, z: &DVector<f64>, active: impl Iterator<Item = (Constraint, f64)>) {
        let az = qp.at.transpose() * z;
        for i in 0..qp.m() {
            assert!(az[i] <= qp.b[i] + 1e-8 * (1.0 + qp.b[i].abs()), "row {i} violated by {}", az[i] - qp.b[i]);
        }
        for i in 0..qp.n() {
            assert!(z[i] >= qp.lb[i] - 1e-8 && z[i] <= qp.ub[i] + 1e-8, "bound {i}");
        }
        // grad + sum mult * a = 0 with a = -n.
        let mut grad = &qp.h * z + &qp.g;
        for (c, u) in active {
            assert!(u >= -1e-9, "negative multiplier {u} on {c:?}");
            match c {
                Constraint::Row(i) => {
                    grad.axpy(u, &qp.at.column(i), 1.0);
                    assert!((az[i] - qp.b[i]).abs() < 1e-7 * (1.0 + qp.b[i].abs()), "active row {i} not tight");
                }
                Constraint::Lower(i) => {
                    grad[i] -= u;
                    assert!((z[i] - qp.lb[i]).abs() < 1e-8);
                }
                Constraint::Upper(i) => {
                    grad[i] += u;
                    assert!((z[i] - qp.ub[i]).abs() < 1e-8);
                }
            }
        }
        let scale = 1.0 + qp.g.amax() + (&qp.h * z).amax();
        assert!(grad.amax() < 1e-8 * scale, "stationarity residual {}", grad.amax());
    }

    #[test]
    fn unconstrained_is_the_newton_point() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let qp = random_qp(&mut rng, 7, 0, false);
        let mut s = ActiveSetSolver::default();
        assert_eq!(s.solve(&qp), ActiveSetStatus::Solved);
        let z_ref = qp.h.clone().cholesky().unwrap().solve(&(-&qp.g));
        assert!((&s.z - z_ref).amax() < 1e-10);
        assert_eq!(s.iterations, 0);
    }

    #[test]
    fn random_qps_satisfy_kkt() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut s = ActiveSetSolver::default();
        let (mut drops, mut actives) = (0, 0);
        for trial in 0..400 {
            let n = rng.random_range(1..25);
            let m = rng.random_range(0..60);
            let qp = random_qp(&mut rng, n, m, trial % 3 != 0);
            assert_eq!(s.solve(&qp), ActiveSetStatus::Solved, "trial {trial} n {n} m {m}");
            assert_kkt(&qp, &s);
            let q = s.active_set().count();
            actives += q;
            drops += s.iterations - q;
        }
        // The draws exercise the method: many active constraints and many drops.
        assert!(actives > 1000 && drops > 100, "actives {actives} drops {drops}");
    }

    #[test]
    fn degenerate_rows_and_fixed_variables() {
        // Duplicated rows, a row equal to a bound, and lb == ub: dependent active normals.
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut s = ActiveSetSolver::default();
        let mut solved = 0;
        for _ in 0..100 {
            let mut qp = random_qp(&mut rng, 6, 8, true);
            let c0 = qp.at.column(0).clone_owned();
            qp.at.set_column(1, &c0);
            qp.b[1] = qp.b[0];
            qp.at.column_mut(2).fill(0.0);
            qp.at[(3, 2)] = 1.0;
            qp.b[2] = qp.ub[3].min(qp.b[2]);
            qp.lb[4] = 0.1;
            qp.ub[4] = 0.1;
            let st = s.solve(&qp);
            // The fixed variable and modified rows may make some draws infeasible; feasible ones
            // must satisfy KKT.
            if st == ActiveSetStatus::Solved {
                assert_kkt(&qp, &s);
                assert!((s.z[4] - 0.1).abs() < 1e-9);
                solved += 1;
            } else {
                assert_eq!(st, ActiveSetStatus::Infeasible);
            }
        }
        assert!(solved > 50, "only {solved} of 100 degenerate draws were feasible");
    }

    #[test]
    fn warm_start_from_a_nearby_problem_gives_the_same_optimum_in_fewer_steps() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let (mut cold_iters, mut warm_iters) = (0, 0);
        for _ in 0..50 {
            let mut qp = random_qp(&mut rng, 20, 40, true);
            let mut warm = ActiveSetSolver::default();
            assert_eq!(warm.solve(&qp), ActiveSetStatus::Solved);
            // Perturb g and b a little, as the next MPC step does.
            for v in qp.g.iter_mut() {
                *v += rng.random_range(-0.05..0.05);
            }
            for v in qp.b.iter_mut() {
                *v += rng.random_range(0.0..0.01);
            }
            let mut cold = ActiveSetSolver::new(ActiveSetSettings { warm_start: false, ..Default::default() });
            assert_eq!(cold.solve(&qp), ActiveSetStatus::Solved);
            assert_eq!(warm.solve(&qp), ActiveSetStatus::Solved);
            assert_kkt(&qp, &warm);
            assert!((&warm.z - &cold.z).amax() < 1e-8);
            assert!(warm.warm_started > 0);
            cold_iters += cold.iterations;
            warm_iters += warm.iterations;
        }
        assert!(warm_iters * 3 < cold_iters, "warm {warm_iters} vs cold {cold_iters} steps");
    }

    #[test]
    fn bound_fixing_follows_a_sequence_of_problems_to_the_same_optima() {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let (mut rounds, mut fixed, mut released) = (0, 0, 0);
        for _ in 0..30 {
            let mut qp = random_qp(&mut rng, 24, 30, true);
            // Strong linear terms push many variables onto their bounds, as a heat-up does.
            qp.g *= 10.0;
            let mut bf = BoundFixingSolver::default();
            let mut plain = ActiveSetSolver::new(ActiveSetSettings { warm_start: false, ..Default::default() });
            for _step in 0..8 {
                assert_eq!(bf.solve(&qp), ActiveSetStatus::Solved);
                assert_eq!(plain.solve(&qp), ActiveSetStatus::Solved);
                assert!((&bf.z - &plain.z).amax() < 1e-8, "bound fixing and plain solve differ");
                assert_kkt_of(&qp, &bf.z, bf.active_set());
                rounds += bf.rounds;
                fixed += bf.fixed_count;
                released += (bf.rounds > 1) as usize;
                for v in qp.g.iter_mut() {
                    *v += rng.random_range(-3.0..3.0);
                }
            }
        }
        // Fixing happened, and so did releasing (the fixed set was sometimes wrong).
        assert!(fixed > 500 && released > 10, "fixed {fixed} released-in {released} of {rounds} rounds");
    }

    #[test]
    fn bound_fixing_frees_fixed_slacks_when_their_rows_tighten() {
        // Soft rows a_i'x - s_i <= b_i with s >= 0, as the MPC output bounds. First solve: rows
        // slack, every s_i = 0 (fixed in the next solve). Then b drops below what the box on x
        // allows, so the reduced problem with s fixed is infeasible and the slacks must be freed.
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let (nx, ns) = (10, 5);
        let n = nx + ns;
        let mut qp = DenseQp::default();
        qp.resize(n, ns);
        let f = DMatrix::from_fn(nx + 2, nx, |_, _| rng.random_range(-1.0..1.0));
        qp.h.view_mut((0, 0), (nx, nx)).copy_from(&(f.transpose() * &f + DMatrix::identity(nx, nx)));
        for i in nx..n {
            qp.h[(i, i)] = 10.0;
            qp.g[i] = 5.0;
            qp.lb[i] = 0.0;
        }
        for i in 0..nx {
            qp.g[i] = rng.random_range(-3.0..3.0);
            qp.lb[i] = -1.0;
            qp.ub[i] = 1.0;
        }
        for r in 0..ns {
            for i in 0..nx {
                qp.at[(i, r)] = rng.random_range(0.5..1.0);
            }
            qp.at[(nx + r, r)] = -1.0;
            qp.b[r] = 100.0;
        }
        let mut bf = BoundFixingSolver::default();
        assert_eq!(bf.solve(&qp), ActiveSetStatus::Solved);
        qp.b.fill(-20.0);
        assert_eq!(bf.solve(&qp), ActiveSetStatus::Solved);
        assert!(bf.infeasible_rounds >= 1, "the fixed slacks made the reduced problem infeasible");
        assert_kkt_of(&qp, &bf.z, bf.active_set());
        let mut plain = ActiveSetSolver::new(ActiveSetSettings { warm_start: false, ..Default::default() });
        assert_eq!(plain.solve(&qp), ActiveSetStatus::Solved);
        assert!((&bf.z - &plain.z).amax() < 1e-8);
        assert!(bf.z.rows(nx, ns).min() > 1.0, "every slack is in use");
    }

    #[test]
    fn fixed_variables_with_ill_conditioned_h_are_not_infeasible() {
        // lb == ub with H of condition ~1e8: rounding drift in z used to make the opposite
        // bound look violated (reported Infeasible). Found in review.
        let mut bad = 0;
        for seed in 0..200u64 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let n = 40;
            let f = DMatrix::from_fn(8, n, |_, _| rng.random_range(-1.0..1.0));
            let mut qp = DenseQp::default();
            qp.resize(n, 0);
            qp.h = f.transpose() * &f + DMatrix::identity(n, n) * 1e-6;
            qp.g = DVector::from_fn(n, |_, _| rng.random_range(-100.0..100.0));
            for i in 0..n {
                (qp.lb[i], qp.ub[i]) = if i % 5 == 0 { (0.3, 0.3) } else { (-1.0, 1.0) };
            }
            let mut s = ActiveSetSolver::default();
            if s.solve(&qp) != ActiveSetStatus::Solved {
                bad += 1;
            } else {
                assert!((0..n).all(|i| s.z[i] >= qp.lb[i] - 1e-9 && s.z[i] <= qp.ub[i] + 1e-9));
            }
        }
        assert_eq!(bad, 0, "z = 0.3 is feasible for every draw");
    }

    #[test]
    fn bound_fixing_sees_inconsistent_bounds_of_fixed_variables() {
        let mut qp = DenseQp::default();
        qp.resize(2, 0);
        qp.h = DMatrix::identity(2, 2);
        qp.g = DVector::from_row_slice(&[10.0, 0.0]);
        qp.lb[0] = 0.0;
        qp.ub[0] = 1.0;
        let mut bf = BoundFixingSolver::default();
        assert_eq!(bf.solve(&qp), ActiveSetStatus::Solved); // z0 fixed at lb = 0 next time
        qp.ub[0] = -1.0;
        assert_eq!(bf.solve(&qp), ActiveSetStatus::Infeasible);
        qp.ub[0] = 1.0;
        qp.lb[1] = f64::INFINITY;
        assert_eq!(ActiveSetSolver::default().solve(&qp), ActiveSetStatus::Infeasible);
    }

    #[test]
    fn one_solver_across_changing_sizes_and_empty_problems() {
        // State carried between calls (factors, candidates, fixed set, warm start) must never
        // leak into a problem of another size.
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        let mut bf = BoundFixingSolver::default();
        let mut plain = ActiveSetSolver::default();
        for trial in 0..150 {
            let n = rng.random_range(1..30);
            let m = if trial % 7 == 0 { 0 } else { rng.random_range(0..60) };
            let qp = random_qp(&mut rng, n, m, true);
            for _repeat in 0..2 {
                assert_eq!(bf.solve(&qp), ActiveSetStatus::Solved, "trial {trial}");
                assert_kkt_of(&qp, &bf.z, bf.active_set());
                assert_eq!(plain.solve(&qp), ActiveSetStatus::Solved, "trial {trial}");
                assert_kkt(&qp, &plain);
            }
        }
        let empty = DenseQp::default();
        assert_eq!(bf.solve(&empty), ActiveSetStatus::Solved);
        assert_eq!(bf.z.len(), 0);
        assert_eq!(plain.solve(&empty), ActiveSetStatus::Solved);
    }

    #[test]
    fn infeasible_and_nonconvex_are_reported() {
        let mut qp = DenseQp::default();
        qp.resize(2, 2);
        qp.h = DMatrix::identity(2, 2);
        qp.at = DMatrix::from_row_slice(2, 2, &[1.0, -1.0, 0.0, 0.0]); // z0 <= -1, -z0 <= -1
        qp.b = DVector::from_row_slice(&[-1.0, -1.0]);
        let mut s = ActiveSetSolver::default();
        assert_eq!(s.solve(&qp), ActiveSetStatus::Infeasible);
        qp.b = DVector::from_row_slice(&[1.0, 1.0]);
        qp.lb[1] = 2.0;
        qp.ub[1] = 1.0;
        assert_eq!(s.solve(&qp), ActiveSetStatus::Infeasible);
        qp.lb[1] = f64::NEG_INFINITY;
        qp.h[(1, 1)] = -1.0;
        assert_eq!(s.solve(&qp), ActiveSetStatus::NotStrictlyConvex);
        qp.h[(1, 1)] = 1.0;
        qp.g[0] = f64::NAN;
        assert_eq!(s.solve(&qp), ActiveSetStatus::NumericalError);
    }

    #[test]
    fn candidates_persist_and_results_do_not_depend_on_them() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let qp = random_qp(&mut rng, 12, 80, true);
        let mut s = ActiveSetSolver::default();
        assert_eq!(s.solve(&qp), ActiveSetStatus::Solved);
        let (z1, scans1) = (s.z.clone(), s.full_scans);
        assert!(s.candidate_rows() > 0);
        assert_eq!(s.solve(&qp), ActiveSetStatus::Solved);
        assert!(s.full_scans <= scans1);
        assert_eq!(s.full_scans, 1, "a repeated solve needs only the final confirming scan");
        assert!((&s.z - &z1).amax() < 1e-10);
        s.reset_candidates();
        assert_eq!(s.solve(&qp), ActiveSetStatus::Solved);
        assert!((&s.z - &z1).amax() < 1e-10);
    }
}
