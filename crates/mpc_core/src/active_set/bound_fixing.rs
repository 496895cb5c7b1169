//! Bound fixing around the dual method: variables at a bound are fixed, the dual method solves
//! the QP in the free variables, and the full problem's KKT conditions decide whether the fixed
//! set was right.
use nalgebra::DVector;

use super::dual::ActiveSetSolver;
use super::types::{ActiveSetSettings, ActiveSetStatus, Constraint, DenseQp};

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
        let rows = std::iter::once(blocking).chain(self.inner.active_set().map(|(c, _)| c)).filter_map(|c| {
            if let Constraint::Row(r) = c {
                Some(r)
            } else {
                None
            }
        });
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
