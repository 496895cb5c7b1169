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
    /// Rounds of the last call that extended the previous round's factors by the variables it
    /// released (`ActiveSetSolver::solve_extended`) instead of factoring anew.
    pub extended_rounds: usize,
    reduced: DenseQp,
    fixed: Vec<Fixed>,
    free: Vec<usize>,
    /// Position of each variable in the reduced problem (usize::MAX when fixed).
    pos: Vec<usize>,
    /// Active constraints of the last solve, full indices.
    active_full: Vec<(Constraint, f64)>,
    warm: Vec<Constraint>,
    /// Variables with a bound in the warm start (placed last in a fresh reduced problem).
    warm_bound: Vec<bool>,
    /// (previous multiplier, index) of the warm constraints, for their order.
    order: Vec<(f64, usize)>,
    zb: DVector<f64>,
    /// Fixed variables whose value is not 0 (the only ones that move g and b).
    nonzero_fixed: Vec<usize>,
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
        self.extended_rounds = 0;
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
        // After a solved round that only released variables: the size of its reduced problem,
        // which the next one extends (the released variables appended to the free ones).
        let mut extend_from: Option<usize> = None;
        loop {
            self.rounds += 1;
            self.build_reduced(qp, extend_from.is_some());
            // Warm start: the previous active rows and the bounds of variables still free.
            // The bounds first, from the last variable down (`build_reduced` put the variables
            // with a warm bound last, so after the reversed factor they join without a rotation),
            // then the rows.
            self.warm.clear();
            for &(c, _) in &self.active_full {
                match c {
                    Constraint::Lower(i) if self.pos[i] != usize::MAX => self.warm.push(Constraint::Lower(self.pos[i])),
                    Constraint::Upper(i) if self.pos[i] != usize::MAX => self.warm.push(Constraint::Upper(self.pos[i])),
                    _ => {}
                }
            }
            self.warm.sort_by_key(|c| match c {
                Constraint::Lower(k) | Constraint::Upper(k) => std::cmp::Reverse(*k),
                Constraint::Row(_) => std::cmp::Reverse(0),
            });
            self.order.clear();
            self.order.extend(self.active_full.iter().filter_map(|&(c, u)| match c {
                Constraint::Row(i) => Some((u, i)),
                _ => None,
            }));
            // Largest multiplier first (see `build_reduced`).
            self.order.sort_by(|a, b| b.0.total_cmp(&a.0));
            self.warm.extend(self.order.iter().map(|&(_, i)| Constraint::Row(i)));
            let st = match (self.inner.settings.warm_start, extend_from.take()) {
                // The inner solver's active set is `warm` already, in the same reduced indices.
                (true, Some(n_old)) => self.inner.solve_extended(&self.reduced, n_old),
                (true, None) => self.inner.solve_from(&self.reduced, &self.warm),
                (false, _) => self.inner.solve_from(&self.reduced, &[]),
            };
            self.iterations += self.inner.iterations;
            self.extended_rounds += usize::from(self.inner.extended > 0);
            if st == ActiveSetStatus::Infeasible && self.release_blocking(qp) && self.rounds < MAX_ROUNDS {
                // A fresh factor and the last solved active set as the warm start: extending from
                // where the infeasible round stopped (few constraints) took 2-4 times the
                // iterations at 240 heaters.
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
            extend_from = Some(self.free.len());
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

    /// The QP in the free variables: H_FF, g_F + H_FB z_B, rows A_F with b - A_B z_B. The free
    /// variables in index order, or with `append` those of the last reduced problem first, in
    /// its order, and the ones freed since after them (what `solve_extended` needs).
    fn build_reduced(&mut self, qp: &DenseQp, append: bool) {
        let (n, m) = (qp.n(), qp.m());
        if !append {
            self.free.clear();
        }
        let mut pos = std::mem::take(&mut self.pos);
        if !append {
            pos.clear();
        }
        pos.resize(n, usize::MAX);
        if self.zb.len() != n {
            self.zb = DVector::zeros(n);
        }
        // A fresh order: the free variables without a bound in the warm start ascending, then
        // those with one descending (see `solve_rounds`).
        self.warm_bound.clear();
        self.warm_bound.resize(n, false);
        if !append {
            for &(c, _) in &self.active_full {
                if let Constraint::Lower(i) | Constraint::Upper(i) = c {
                    self.warm_bound[i] = true;
                }
            }
        }
        for (i, p) in pos.iter_mut().enumerate() {
            self.zb[i] = match self.fixed[i] {
                Fixed::Free => {
                    if *p == usize::MAX && !self.warm_bound[i] {
                        *p = self.free.len();
                        self.free.push(i);
                    }
                    0.0
                }
                Fixed::AtLower => qp.lb[i],
                Fixed::AtUpper => qp.ub[i],
            };
        }
        // Those with the smallest previous multiplier last in the warm start, i.e. first here:
        // a constraint that the warm start drops again (its multiplier turned negative) costs
        // one rotation per constraint added after it.
        self.order.clear();
        if !append {
            self.order.extend(self.active_full.iter().filter_map(|&(c, u)| match c {
                Constraint::Lower(i) | Constraint::Upper(i) if self.fixed[i] == Fixed::Free => Some((u, i)),
                _ => None,
            }));
            self.order.sort_by(|a, b| a.0.total_cmp(&b.0).then(b.1.cmp(&a.1)));
        }
        for &(_, i) in &self.order {
            if pos[i] == usize::MAX {
                pos[i] = self.free.len();
                self.free.push(i);
            }
        }
        self.pos = pos;
        let nf = self.free.len();
        let r = &mut self.reduced;
        r.resize(nf, m);
        // Fixed part folded into g and b: g_F += (H z_B)_F, b -= A z_B.
        if self.hzb.len() != n {
            self.hzb = DVector::zeros(n);
        }
        // Only the nonzero z_B count (variables fixed at 0 are the common case: slacks, heaters
        // off), in the order of a dense product.
        self.hzb.fill(0.0);
        r.b.copy_from(&qp.b);
        self.nonzero_fixed.clear();
        self.nonzero_fixed.extend((0..n).filter(|&i| self.zb[i] != 0.0));
        for &i in &self.nonzero_fixed {
            self.hzb.axpy(self.zb[i], &qp.h.column(i), 1.0);
        }
        if !self.nonzero_fixed.is_empty() {
            let ats = qp.at.as_slice();
            for (row, bv) in r.b.iter_mut().enumerate() {
                let col = &ats[row * n..(row + 1) * n];
                *bv -= self.nonzero_fixed.iter().map(|&i| col[i] * self.zb[i]).sum::<f64>();
            }
        }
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
