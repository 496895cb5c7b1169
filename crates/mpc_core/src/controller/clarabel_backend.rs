//! The clarabel backend: the condensed QP in the moves du as CSC matrices, solved by clarabel's
//! interior-point method with constraint generation over the output rows (screening), and the
//! solver kept between steps for in-place data updates.
use std::time::Instant;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SupportedConeT};
use nalgebra::{DMatrix, DVector};

use super::{SolveStats, StepData};
use crate::qp::{csc_to_dense, QpLayout};
use crate::settings::{reference_at, MpcSettings, SolverSettings};
use crate::status::MpcStatus;

const MAX_SCREENING_ROUNDS: usize = 12;
/// Below this many candidate output rows the full problem is solved directly.
const SCREENING_MIN_ROWS: usize = 30;

/// clarabel's solver, its CSC data and the screening working set, kept between steps.
#[derive(Default)]
pub(super) struct ClarabelBackend {
    layout: Option<QpLayout>,
    solver: Option<DefaultSolver<f64>>,
    a_colptr: Vec<usize>,
    a_rowval: Vec<usize>,
    a_nzval: Vec<f64>,
    p_colptr: Vec<usize>,
    p_rowval: Vec<usize>,
    p_nzval: Vec<f64>,
    b: Vec<f64>,
    g_buf: Vec<f64>,
    working_up: Vec<(usize, usize)>,
    working_lo: Vec<(usize, usize)>,
    setups: usize,
}

impl ClarabelBackend {
    /// Number of times a clarabel solver was built.
    pub(super) fn setups(&self) -> usize {
        self.setups
    }

    /// clarabel's linear-solver summary of the current solver (KKT size, nonzeros of L).
    pub(super) fn linear_solver_info(&self) -> Option<String> {
        self.solver.as_ref().map(|s| format!("{:?}", s.info.linsolver))
    }

    /// Output rows (step, zone) currently in the screening working set (upper, lower).
    pub(super) fn working_rows(&self) -> (usize, usize) {
        (self.working_up.len(), self.working_lo.len())
    }

    pub(super) fn reset_working_set(&mut self) {
        self.working_up.clear();
        self.working_lo.clear();
    }

    /// Forgets the solver (a solver left in a bad state is rebuilt on the next step).
    pub(super) fn discard_solver(&mut self) {
        self.solver = None;
        self.layout = None;
    }

    /// clarabel's P, A (CSC) and b for layout `lay`.
    pub(super) fn fill_constraints(&mut self, d: &StepData<'_>, lay: &QpLayout) {
        lay.fill_p(&d.obj.h, &mut self.p_colptr, &mut self.p_rowval, &mut self.p_nzval);
        lay.fill_a(&d.pred.phi, &mut self.a_colptr, &mut self.a_rowval, &mut self.a_nzval);
        lay.fill_b(d.settings, d.pred, d.u_base, d.reference, &mut self.b);
    }

    /// A and b of the last `fill_constraints`, dense.
    pub(super) fn dense_constraints(&self, lay: &QpLayout) -> (DMatrix<f64>, DVector<f64>) {
        (
            csc_to_dense(lay.m(), lay.n(), &self.a_colptr, &self.a_rowval, &self.a_nzval),
            DVector::from_column_slice(&self.b),
        )
    }

    /// The working set of constrained (step, zone) rows, restricted to the candidates.
    fn working_layout(&mut self, settings: &MpcSettings, full: &QpLayout) -> QpLayout {
        let mut lay = full.clone();
        // A few candidate rows are cheaper to keep than to screen (screening may re-solve); for
        // large banks even two constrained steps are hundreds of dense rows.
        if !settings.screening || full.rows_up.len() + full.rows_lo.len() <= SCREENING_MIN_ROWS {
            return lay;
        }
        // The working set may be empty: the first solve then has input constraints only.
        for (w, all) in [(&mut self.working_up, &full.rows_up), (&mut self.working_lo, &full.rows_lo)] {
            w.retain(|r| all.binary_search(r).is_ok());
        }
        lay.rows_up.clone_from(&self.working_up);
        lay.rows_lo.clone_from(&self.working_lo);
        lay
    }

    /// Adds to the working set, per zone and bound side, the candidate row the plan `z`
    /// violates most (beyond tolerance). Returns false when the plan is feasible for the full
    /// problem (nothing added).
    fn grow_working_set(&mut self, d: &StepData<'_>, full: &QpLayout, z: &[f64]) -> bool {
        let (ny, ndu, nsu) = (full.ny, full.n_du(), full.n_su());
        let du = DVector::from_column_slice(&z[..ndu]);
        let y = &d.pred.y0 + &d.pred.phi * &du;
        let (s, reference) = (d.settings, d.reference);
        let mut grew = false;
        for side in 0..2 {
            let (all, work, slack_off) = if side == 0 {
                (&full.rows_up, &mut self.working_up, 0)
            } else {
                (&full.rows_lo, &mut self.working_lo, nsu)
            };
            let mut worst = vec![(0.0f64, usize::MAX); ny];
            for (q, &(k, i)) in all.iter().enumerate() {
                let yk = y[(k - 1) * ny + i];
                let v = if side == 0 {
                    yk - s.output_upper_limit(reference_at(reference, ny, k, i), i)
                } else {
                    s.output_lower_limit(reference_at(reference, ny, k, i), i) - yk
                } - z[ndu + slack_off + i];
                let tol = 1e-7 * (1.0 + reference_at(reference, ny, k, i).abs());
                if v > tol && v > worst[i].0 && work.binary_search(&(k, i)).is_err() {
                    worst[i] = (v, q);
                }
            }
            for w in worst {
                if w.1 != usize::MAX {
                    let r = all[w.1];
                    let pos = work.binary_search(&r).unwrap_err();
                    work.insert(pos, r);
                    grew = true;
                }
            }
        }
        grew
    }

    /// Loads the QP of layout `lay`, solves it; on success the solution is in `z`.
    fn solve_layout(&mut self, d: &StepData<'_>, lay: &QpLayout, stats: &mut SolveStats, z: &mut Vec<f64>) -> bool {
        self.fill_constraints(d, lay);
        let (loaded, rebuilt) = self.load_qp(d, lay);
        stats.rebuilt |= rebuilt;
        stats.status = MpcStatus::SolverSetupFailed;
        if !loaded {
            return false;
        }
        // Finite model data can still overflow (e.g. 1e200 entries): never hand inf/NaN to the
        // solver, and never let a solver panic escape (the heaters get the fallback instead).
        let finite = self.p_nzval.iter().chain(&self.a_nzval).chain(&self.b).all(|v| v.is_finite())
            && d.obj.g.iter().all(|v| v.is_finite());
        if !finite {
            stats.status = MpcStatus::NumericalError;
            return false;
        }
        let solver = self.solver.as_mut().expect("loaded");
        let ts = Instant::now();
        let ran = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| solver.solve())).is_ok();
        stats.solve_time_s += ts.elapsed().as_secs_f64();
        if !ran {
            stats.status = MpcStatus::NumericalError;
            self.solver = None;
            self.layout = None;
            return false;
        }
        let solver = self.solver.as_mut().expect("loaded");
        let sol = &solver.solution;
        stats.status = MpcStatus::from_clarabel(sol.status);
        stats.iterations += sol.iterations;
        stats.solves += 1;
        let usable = stats.status == MpcStatus::Solved
            || (stats.status == MpcStatus::AlmostSolved && d.settings.solver.accept_almost_solved);
        if !usable {
            return false;
        }
        if !sol.x.iter().all(|v| v.is_finite()) {
            stats.status = MpcStatus::NonFiniteSolution;
            return false;
        }
        z.clear();
        z.extend_from_slice(&sol.x);
        true
    }

    /// clarabel on the QP in du, with constraint generation over the output rows (screening).
    pub(super) fn solve(&mut self, d: &StepData<'_>, lay: &QpLayout, stats: &mut SolveStats, z: &mut Vec<f64>) -> bool {
        let mut work = self.working_layout(d.settings, lay);
        let mut have_z = self.solve_layout(d, &work, stats, z);
        if have_z && work != *lay {
            // Constraint generation, bounded; then the full problem as a last resort.
            let mut feasible = false;
            for _round in 0..MAX_SCREENING_ROUNDS {
                if !self.grow_working_set(d, lay, z) {
                    feasible = true;
                    break;
                }
                work = self.working_layout(d.settings, lay);
                have_z = self.solve_layout(d, &work, stats, z);
                if !have_z {
                    break;
                }
            }
            if have_z && !feasible && self.grow_working_set(d, lay, z) {
                self.working_up.clone_from(&lay.rows_up);
                self.working_lo.clone_from(&lay.rows_lo);
                have_z = self.solve_layout(d, lay, stats, z);
            }
        }
        have_z
    }

    fn clarabel_settings(sv: &SolverSettings) -> DefaultSettings<f64> {
        DefaultSettings::<f64> {
            max_iter: sv.max_iter,
            time_limit: sv.time_limit_s.unwrap_or(f64::INFINITY),
            tol_gap_abs: sv.tol_gap_abs,
            tol_gap_rel: sv.tol_gap_rel,
            tol_feas: sv.tol_feas,
            verbose: sv.verbose,
            equilibrate_enable: sv.equilibrate,
            iterative_refinement_enable: sv.iterative_refinement,
            direct_solve_method: sv.direct_solve_method.clone(),
            static_regularization_constant: sv.static_regularization_constant,
            max_threads: sv.max_threads,
            // In-place data updates need the problem structure untouched.
            presolve_enable: false,
            input_sparse_dropzeros: false,
            ..DefaultSettings::default()
        }
    }

    /// Builds a new solver or updates the existing one. Returns (ok, rebuilt).
    fn load_qp(&mut self, d: &StepData<'_>, lay: &QpLayout) -> (bool, bool) {
        let same = self.solver.is_some() && self.layout.as_ref() == Some(lay);
        if same {
            self.g_buf.clear();
            self.g_buf.extend_from_slice(d.obj.g.as_slice());
            let solver = self.solver.as_mut().expect("checked above");
            let ok = solver.update_P(&self.p_nzval).is_ok()
                && solver.update_q(&self.g_buf).is_ok()
                && solver.update_A(&self.a_nzval).is_ok()
                && solver.update_b(&self.b).is_ok();
            if ok {
                return (true, false);
            }
        }
        self.solver = None;
        self.layout = None;
        let (n, m) = (lay.n(), lay.m());
        let p = CscMatrix::new(n, n, self.p_colptr.clone(), self.p_rowval.clone(), self.p_nzval.clone());
        let a = CscMatrix::new(m, n, self.a_colptr.clone(), self.a_rowval.clone(), self.a_nzval.clone());
        let cones = [SupportedConeT::NonnegativeConeT(m)];
        self.setups += 1;
        match DefaultSolver::new(
            &p,
            d.obj.g.as_slice(),
            &a,
            &self.b,
            &cones,
            Self::clarabel_settings(&d.settings.solver),
        ) {
            Ok(s) => {
                self.solver = Some(s);
                self.layout = Some(lay.clone());
                (true, true)
            }
            Err(_) => (false, true),
        }
    }
}
