//! The controller: validate, condense, fill the QP, solve (dense active set, or clarabel), fall
//! back safely.
//!
//! Formulation choices (and why):
//! - Condensed in the moves du (Nc*nu variables); Phi is block lower-Toeplitz, built from the
//!   step responses (V_{t+1} = A V_t, A split into its dense rows and shift entries, see
//!   `condense.rs`), and Phi'Q Phi from its first block row plus rank corrections (`qp.rs`).
//! - One slack per zone and bound side for the whole horizon (the worst violation), not one per
//!   step: ny instead of Np*ny extra variables. Cost: once a violation is unavoidable at some step
//!   (e.g. the zone already starts above r + T_over), later steps may use the same slack for free.
//! - Solver (`SolverSettings::method`). The condensed QP is small and dense: every output row
//!   touches every move. An interior-point method refactors a dense KKT system ~15 times per
//!   solve; with clarabel's sparse LDL each dense row costs ~n_du^2 per iteration, so the default
//!   is a dense dual active-set method (`active_set.rs`, Goldfarb-Idnani, as MATLAB's MPC Toolbox
//!   defaults to its active-set KWIK solver), with the QP rewritten in the inputs u so the input
//!   bounds are simple bounds, warm-started from the previous step's active set, and with the
//!   variables at a bound fixed (bound fixing, KKT-checked). clarabel remains as
//!   `method = clarabel` and re-solves any step the active-set method fails on
//!   (`clarabel_on_failure`); both reach the same optimum (tests: against each other and DAQP).
//! - Cost of a step, criterion (`cargo bench -p mpc_core --bench mpc_step`), 15 heaters,
//!   nx = 60, Np = 30, Nc = 3, all steps constrained, two linearizations alternating:
//!   active set 0.27 ms (prediction 0.05, objective 0.05, QP fill 0.03, solve 0.13 ms with two
//!   bound-fixing rounds, because the warm start comes from the other linearization); clarabel
//!   1.69 ms (14 iterations, ~55% in QDLDL on a dense 45 x 45 block plus ~40 screened output rows).
//!   Over Np {20, 30, 50} x Nc {2, 3, 5}: active set 0.13-0.79 ms, clarabel 0.54-5.7 ms.
//! - clarabel's output rows are screened (`screening`, default on): solve with a working set of
//!   (step, zone) rows, add the worst violated row of each zone, re-solve; an optimum of the
//!   relaxation that satisfies every row is the optimum of the full problem, so the result is
//!   exact. The working set persists between steps, so the sparsity pattern (and clarabel's
//!   in-place data update) usually survives. The active-set method prices rows itself (bounds
//!   every iteration, candidate rows, and all rows once those hold), so it gets all rows.
//! - clarabel's settings: tolerances 1e-6/1e-7 save one iteration; faer instead of QDLDL is no
//!   faster at 15 heaters. Equilibration off needs 12 instead of 15 iterations (~20% faster) but
//!   then misses DAQP's optimum by 8e-4 relative on one of the Python agreement tests (limit
//!   1e-5), so it stays on. Iterative refinement is off (about 1.5x faster; the optimum still
//!   matches DAQP to 1e-5). Data updates use `update_P/q/A/b` with presolve off.
//! - 240 heaters, `large_bank(5)`: criterion 28.1 ms per step with the active set (prediction
//!   ~10 ms, objective ~3.5 ms), 167 ms with clarabel/QDLDL (~110 ms with the `faer` feature).
//!   In a closed loop (`examples/formulation_quality.rs -- 16 15 200 reduced 5`) the median
//!   step is 31 ms and the slowest 58 ms (the steps where heaters leave saturation and the
//!   output bounds take over, ~500 add/drop steps).
//! - Large banks: the dense block is (Nc nu)^2, so `MpcSettings::large_bank(np)` (Nc = 1, bound
//!   on steps 1, 5, 10, 20, Np) is the formulation for hundreds of heaters; the scaling bench
//!   uses `large_bank(5)`. Closed loop on the linear test plant (`examples/formulation_quality.rs`,
//!   15 heaters, plant gains skewed vs the model, reference 150 +- 5 C, 200 steps):
//!     full Np30/Nc3:       mean|e| 4.52 C, within 2 C after 18 steps, overshoot 0.25 C
//!     large_bank(5):       mean|e| 4.97 C, within 2 C after 27 steps, overshoot 0.24 C
//!     large_bank(10):      mean|e| 6.93 C, never within 2 C in 200 steps, overshoot 0.25 C
//!     large_bank(20):      mean|e| 11.5 C, never within 2 C
//!     large_bank(30):      mean|e| 14.9 C, never within 2 C (a held input over a long
//!                          horizon must keep y_30 <= r, so it heats far too gently)
//!     large_bank(10), Nc 2: within 2 C after 18 steps but overshoot 1.97 C; Np 20, Nc 2: 1.51 C;
//!                          Np 20, Nc 3: 0.87 C (the bound holds only on steps 1, 5, 10, 20, so
//!                          a plan with several moves peaks between them; arguments `reduced NP NC`)
//!   i.e. with one move the horizon must be short; Np = 5 costs ~50% longer settling. At 240
//!   heaters large_bank(5) gives mean|e| 4.32 C, within 2 C after 28 steps, overshoot 0.27 C.
use std::time::Instant;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SupportedConeT};
use nalgebra::{DMatrix, DVector};

use crate::active_set::{ActiveSetSettings, ActiveSetStatus, BoundFixingSolver, DenseQp};
use crate::condense::Prediction;
use crate::error::{check_finite, MpcError};
use crate::model::StateSpace;
use crate::qp::{csc_to_dense, CondensedQp, Objective, QpLayout};
use crate::settings::{Fallback, MpcSettings, QpMethod};
use crate::status::MpcStatus;

/// Result of one controller step.
#[derive(Debug, Clone)]
pub struct MpcSolution {
    /// First input u_0 (W): the command to apply now.
    pub u: DVector<f64>,
    /// Inputs u_0..u_{Nc-1}, Nc x nu (held after Nc). Clipped to the bounds (removes the
    /// solver's ~1e-9 tolerance excursions).
    pub u_sequence: DMatrix<f64>,
    /// Moves du_0..du_{Nc-1}, Nc x nu, as returned by the solver (or of the fallback input).
    pub du_sequence: DMatrix<f64>,
    /// Predicted outputs y_1..y_Np, Np x ny, for the returned input sequence.
    pub y_pred: DMatrix<f64>,
    pub status: MpcStatus,
    /// The solver whose result this is (clarabel when the active-set solve failed and clarabel
    /// took over).
    pub qp_method: QpMethod,
    /// Solver iterations summed over this step's solves: active-set add/drop steps, or
    /// clarabel's interior-point iterations.
    pub iterations: u32,
    /// Wall time of the QP solves (s): the active-set solve including its Cholesky factor, or
    /// clarabel's solve calls.
    pub solve_time_s: f64,
    /// Whole step: validation, condensing, QP update and solve (s).
    pub step_time_s: f64,
    /// True when `u` is the fallback input, not the QP solution.
    pub fallback: bool,
    /// Largest output-bound violation over the constrained steps (C): the slack actually used.
    pub max_slack: f64,
    /// Objective value 1/2 z'Hz + g'z + c at the returned z.
    pub objective: f64,
    /// True when this step had to (re)build the clarabel solver instead of updating its data.
    pub solver_rebuilt: bool,
    /// QP solves this step (clarabel: more than 1 while screening grows its working set; an
    /// active-set solve that clarabel had to repeat counts both).
    pub solves: u32,
}

/// Linear MPC over a model that may change every step (same sparsity: in-place updates).
pub struct LinearMpc {
    settings: MpcSettings,
    pred: Prediction,
    obj: Objective,
    layout: Option<QpLayout>,
    solver: Option<DefaultSolver<f64>>,
    a_colptr: Vec<usize>,
    a_rowval: Vec<usize>,
    a_nzval: Vec<f64>,
    p_colptr: Vec<usize>,
    p_rowval: Vec<usize>,
    p_nzval: Vec<f64>,
    b: Vec<f64>,
    u_base: Vec<f64>,
    zero_d: Vec<f64>,
    g_buf: Vec<f64>,
    z_buf: Vec<f64>,
    working_up: Vec<(usize, usize)>,
    working_lo: Vec<(usize, usize)>,
    setups: usize,
    dense: DenseQp,
    active_set: BoundFixingSolver,
    phi_c: DVector<f64>,
    out_rows: Vec<(usize, f64)>,
}

const MAX_SCREENING_ROUNDS: usize = 12;
/// Below this many candidate output rows the full problem is solved directly.
const SCREENING_MIN_ROWS: usize = 30;

#[derive(Debug, Default)]
struct SolveStats {
    status: MpcStatus,
    iterations: u32,
    solve_time_s: f64,
    solves: u32,
    rebuilt: bool,
}

impl std::fmt::Debug for LinearMpc {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LinearMpc").field("settings", &self.settings).field("setups", &self.setups).finish()
    }
}

impl LinearMpc {
    pub fn new(settings: MpcSettings) -> Result<Self, MpcError> {
        settings.validate()?;
        Ok(Self {
            settings,
            pred: Prediction::default(),
            obj: Objective::default(),
            layout: None,
            solver: None,
            a_colptr: Vec::new(),
            a_rowval: Vec::new(),
            a_nzval: Vec::new(),
            p_colptr: Vec::new(),
            p_rowval: Vec::new(),
            p_nzval: Vec::new(),
            b: Vec::new(),
            u_base: Vec::new(),
            zero_d: Vec::new(),
            g_buf: Vec::new(),
            z_buf: Vec::new(),
            working_up: Vec::new(),
            working_lo: Vec::new(),
            setups: 0,
            dense: DenseQp::default(),
            active_set: BoundFixingSolver::default(),
            phi_c: DVector::zeros(0),
            out_rows: Vec::new(),
        })
    }

    pub fn settings(&self) -> &MpcSettings {
        &self.settings
    }

    /// clarabel's linear-solver summary of the current solver (KKT size, nonzeros of L).
    pub fn linear_solver_info(&self) -> Option<String> {
        self.solver.as_ref().map(|s| format!("{:?}", s.info.linsolver))
    }

    /// Output rows (step, zone) currently in the screening working set (upper, lower).
    pub fn working_rows(&self) -> (usize, usize) {
        (self.working_up.len(), self.working_lo.len())
    }

    /// Empties the screening working set (the next step starts from the first and last steps).
    pub fn reset_working_set(&mut self) {
        self.working_up.clear();
        self.working_lo.clear();
    }

    /// Number of times a clarabel solver was built (1 when every step reused it).
    pub fn solver_setups(&self) -> usize {
        self.setups
    }

    /// Validates the step inputs, then fills the predictions and the objective (each solver path
    /// then writes its own constraint data: `fill_constraints` or `fill_dense`).
    fn prepare(
        &mut self,
        model: &StateSpace,
        x0: &[f64],
        u_prev: &[f64],
        reference: &[f64],
        disturbance: Option<&[f64]>,
    ) -> Result<QpLayout, MpcError> {
        model.validate()?;
        let (nx, nu, ny) = (model.nx(), model.nu(), model.ny());
        if nu == 0 || ny == 0 || nx == 0 {
            return Err(MpcError::Dimension(format!(
                "model has nx={nx}, nu={nu}, ny={ny}; all must be >= 1"
            )));
        }
        let s = &self.settings;
        s.check_dims(nu, ny)?;
        for (name, v, n) in [("x0", x0, nx), ("u_prev", u_prev, nu), ("reference", reference, ny)] {
            if v.len() != n {
                return Err(MpcError::Dimension(format!(
                    "{name} has length {}, expected {n} (model nx={nx}, nu={nu}, ny={ny})",
                    v.len()
                )));
            }
            check_finite(name, v)?;
        }
        if let Some(d) = disturbance {
            if d.len() != ny {
                return Err(MpcError::Dimension(format!(
                    "disturbance has length {}, expected ny = {ny}",
                    d.len()
                )));
            }
            check_finite("disturbance", d)?;
        }
        // The previous input is the base of the move parametrisation; clipping it keeps the hard
        // input bounds and move limits jointly feasible even if the plant saw an out-of-range value.
        self.u_base.clear();
        self.u_base.extend((0..nu).map(|c| u_prev[c].clamp(s.u_min.get(c), s.u_max.get(c))));
        if self.zero_d.len() != ny {
            self.zero_d = vec![0.0; ny];
        }
        let d = disturbance.unwrap_or(&self.zero_d);
        self.pred.compute(model, x0, &self.u_base, d, s.np, s.nc);
        let d_nonzero = model.d.iter().any(|v| *v != 0.0);
        let lay = QpLayout::new(s, nu, ny, d_nonzero);
        self.obj.compute(&lay, s, &self.pred, reference);
        Ok(lay)
    }

    /// clarabel's P, A (CSC) and b for layout `lay`.
    fn fill_constraints(&mut self, lay: &QpLayout, reference: &[f64]) {
        lay.fill_p(&self.obj.h, &mut self.p_colptr, &mut self.p_rowval, &mut self.p_nzval);
        lay.fill_a(&self.pred.phi, &mut self.a_colptr, &mut self.a_rowval, &mut self.a_nzval);
        lay.fill_b(&self.settings, &self.pred, &self.u_base, reference, &mut self.b);
    }

    /// The working set of constrained (step, zone) rows, restricted to the candidates.
    fn working_layout(&mut self, full: &QpLayout) -> QpLayout {
        let mut lay = full.clone();
        // A few candidate rows are cheaper to keep than to screen (screening may re-solve); for
        // large banks even two constrained steps are hundreds of dense rows.
        if !self.settings.screening || full.rows_up.len() + full.rows_lo.len() <= SCREENING_MIN_ROWS {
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

    /// Adds to the working set, per zone and bound side, the candidate row the plan in `z_buf`
    /// violates most (beyond tolerance). Returns false when the plan is feasible for the full
    /// problem (nothing added).
    fn grow_working_set(&mut self, full: &QpLayout, reference: &[f64]) -> bool {
        let (ny, ndu, nsu) = (full.ny, full.n_du(), full.n_su());
        let du = DVector::from_column_slice(&self.z_buf[..ndu]);
        let y = &self.pred.y0 + &self.pred.phi * &du;
        let s = &self.settings;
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
                    yk - s.output_upper_limit(reference, i)
                } else {
                    s.output_lower_limit(reference, i) - yk
                } - self.z_buf[ndu + slack_off + i];
                let tol = 1e-7 * (1.0 + reference[i].abs());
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

    /// Loads the QP of layout `lay`, solves it; on success the solution is in `z_buf`.
    fn solve_layout(&mut self, lay: &QpLayout, reference: &[f64], stats: &mut SolveStats) -> bool {
        self.fill_constraints(lay, reference);
        let (loaded, rebuilt) = self.load_qp(lay);
        stats.rebuilt |= rebuilt;
        stats.status = MpcStatus::SolverSetupFailed;
        if !loaded {
            return false;
        }
        // Finite model data can still overflow (e.g. 1e200 entries): never hand inf/NaN to the
        // solver, and never let a solver panic escape (the heaters get the fallback instead).
        let finite = self.p_nzval.iter().chain(&self.a_nzval).chain(&self.b).all(|v| v.is_finite())
            && self.obj.g.iter().all(|v| v.is_finite());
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
            || (stats.status == MpcStatus::AlmostSolved && self.settings.solver.accept_almost_solved);
        if !usable {
            return false;
        }
        if !sol.x.iter().all(|v| v.is_finite()) {
            stats.status = MpcStatus::NonFiniteSolution;
            return false;
        }
        self.z_buf.clear();
        self.z_buf.extend_from_slice(&sol.x);
        true
    }

    /// clarabel on the QP in du, with constraint generation over the output rows (screening).
    fn solve_clarabel(&mut self, lay: &QpLayout, reference: &[f64], stats: &mut SolveStats) -> bool {
        let mut work = self.working_layout(lay);
        let mut have_z = self.solve_layout(&work, reference, stats);
        if have_z && work != *lay {
            // Constraint generation, bounded; then the full problem as a last resort.
            let mut feasible = false;
            for _round in 0..MAX_SCREENING_ROUNDS {
                if !self.grow_working_set(lay, reference) {
                    feasible = true;
                    break;
                }
                work = self.working_layout(lay);
                have_z = self.solve_layout(&work, reference, stats);
                if !have_z {
                    break;
                }
            }
            if have_z && !feasible && self.grow_working_set(lay, reference) {
                self.working_up.clone_from(&lay.rows_up);
                self.working_lo.clone_from(&lay.rows_lo);
                have_z = self.solve_layout(lay, reference, stats);
            }
        }
        have_z
    }

    /// The active-set solver on the QP written in the inputs u (see `fill_dense`); on success
    /// the solution, converted back to moves du, is in `z_buf`.
    fn solve_active_set(&mut self, lay: &QpLayout, reference: &[f64], stats: &mut SolveStats) -> bool {
        self.fill_dense(lay, reference);
        let sv = &self.settings.solver;
        self.active_set.inner.settings = ActiveSetSettings {
            max_iter: sv.active_set_max_iter as usize,
            tol_feas: sv.active_set_tol_feas,
            warm_start: sv.active_set_warm_start,
        };
        let ts = Instant::now();
        let st = self.active_set.solve(&self.dense);
        stats.solve_time_s += ts.elapsed().as_secs_f64();
        stats.iterations += self.active_set.iterations as u32;
        stats.solves += 1;
        stats.status = match st {
            ActiveSetStatus::Solved => MpcStatus::Solved,
            ActiveSetStatus::MaxIterations => MpcStatus::MaxIterations,
            ActiveSetStatus::Infeasible => MpcStatus::PrimalInfeasible,
            ActiveSetStatus::NotStrictlyConvex | ActiveSetStatus::NumericalError => MpcStatus::NumericalError,
            ActiveSetStatus::Unsolved => MpcStatus::SolverSetupFailed,
        };
        if st != ActiveSetStatus::Solved {
            return false;
        }
        let (nu, nc) = (lay.nu, lay.nc);
        let z = &self.active_set.z;
        self.z_buf.clear();
        for j in 0..nc {
            for c in 0..nu {
                let prev = if j == 0 { self.u_base[c] } else { z[(j - 1) * nu + c] };
                self.z_buf.push(z[j * nu + c] - prev);
            }
        }
        self.z_buf.extend(z.iter().skip(lay.n_du()));
        true
    }

    /// The condensed QP in the inputs z = [u_0..u_{Nc-1} | slacks] instead of the moves:
    /// du = T z - c with du_0 = u_0 - u_base, du_j = u_j - u_{j-1}. Then the input bounds are
    /// simple bounds (cheap for the active-set method), H_u = T'HT, g_u = T'(g - Hc),
    /// A_u = A T and b_u = b + A c. All candidate output rows of `lay` are included (the solver
    /// prices rows itself, so no screening here).
    fn fill_dense(&mut self, lay: &QpLayout, reference: &[f64]) {
        let s = &self.settings;
        let (nu, ny, nc, ndu, n) = (lay.nu, lay.ny, lay.nc, lay.n_du(), lay.n());
        let n_mv = if lay.move_limits { 2 * (nc - 1) * nu } else { 0 };
        let (n_up, n_lo) = (lay.rows_up.len(), lay.rows_lo.len());
        let m = n_mv + n_up + n_lo;
        let q = &mut self.dense;
        q.resize(n, m);

        // g - H c (c = u_base on block 0; H has no du-slack cross terms), before H is overwritten.
        q.g.copy_from(&self.obj.g);
        let ub = DVector::from_column_slice(&self.u_base);
        q.g.rows_mut(0, ndu).gemv(-1.0, &self.obj.h.view((0, 0), (ndu, nu)), &ub, 1.0);
        // Difference blocks in ascending order: block j+1 is still the original when j reads it.
        q.h.copy_from(&self.obj.h);
        for j in 0..nc.saturating_sub(1) {
            for c in 0..nu {
                let (a, b) = (j * nu + c, (j + 1) * nu + c);
                for r in 0..ndu {
                    q.h[(r, a)] -= q.h[(r, b)];
                }
            }
        }
        for j in 0..nc.saturating_sub(1) {
            for c in 0..nu {
                let (a, b) = (j * nu + c, (j + 1) * nu + c);
                for col in 0..ndu {
                    q.h[(a, col)] -= q.h[(b, col)];
                }
                q.g[a] -= q.g[b];
            }
        }

        // Simple bounds: inputs (the first move also within du_max of u_base), slacks >= 0.
        for j in 0..nc {
            for c in 0..nu {
                let (mut lo, mut hi) = (s.u_min.get(c), s.u_max.get(c));
                if let (0, Some(dm)) = (j, &s.du_max) {
                    lo = lo.max(self.u_base[c] - dm.get(c));
                    hi = hi.min(self.u_base[c] + dm.get(c));
                }
                q.lb[j * nu + c] = lo;
                q.ub[j * nu + c] = hi;
            }
        }
        for i in ndu..n {
            q.lb[i] = 0.0;
            q.ub[i] = f64::INFINITY;
        }

        // General rows, one column of A' each: move limits of later moves, then output rows.
        let mut col = 0;
        if let (true, Some(dm)) = (lay.move_limits, &s.du_max) {
            for sign in [1.0, -1.0] {
                for j in 1..nc {
                    for c in 0..nu {
                        let mut a = q.at.column_mut(col);
                        a.fill(0.0);
                        a[j * nu + c] = sign;
                        a[(j - 1) * nu + c] = -sign;
                        q.b[col] = dm.get(c);
                        col += 1;
                    }
                }
            }
        }
        // Phi c: the part of each output row that moves to the right-hand side.
        let phi = &self.pred.phi;
        if self.phi_c.len() != phi.nrows() {
            self.phi_c = DVector::zeros(phi.nrows());
        }
        self.phi_c.gemv(1.0, &phi.columns(0, nu), &ub, 0.0);
        let (n_su, nslack) = (lay.n_su(), n - ndu);
        let first_out = col;
        for (rows, sign) in [(&lay.rows_up, 1.0), (&lay.rows_lo, -1.0)] {
            for &(k, i) in rows.iter() {
                let row = (k - 1) * ny + i;
                let y0 = self.pred.y0[row];
                let mut a = q.at.column_mut(col);
                a.rows_mut(ndu, nslack).fill(0.0);
                q.b[col] = if sign > 0.0 {
                    a[ndu + i] = -1.0;
                    s.output_upper_limit(reference, i) - y0 + self.phi_c[row]
                } else {
                    a[ndu + n_su + i] = -1.0;
                    -s.output_lower_limit(reference, i) + y0 - self.phi_c[row]
                };
                col += 1;
            }
        }
        // The du part of the output columns: rows of Phi T (column j minus column j + nu, the
        // next move of the same heater), transposed in blocks of 16 rows so that both the reads
        // (columns of Phi) and the writes (16 columns of A') stay in cache.
        self.out_rows.clear();
        self.out_rows.extend(lay.rows_up.iter().map(|&(k, i)| ((k - 1) * ny + i, 1.0)));
        self.out_rows.extend(lay.rows_lo.iter().map(|&(k, i)| ((k - 1) * ny + i, -1.0)));
        let (ps, ld) = (phi.as_slice(), phi.nrows());
        let ats = q.at.as_mut_slice();
        for (blk, chunk) in self.out_rows.chunks(16).enumerate() {
            let c0 = first_out + blk * 16;
            for j in 0..ndu {
                let src = &ps[j * ld..(j + 1) * ld];
                if j + nu < ndu {
                    let next = &ps[(j + nu) * ld..(j + nu + 1) * ld];
                    for (t, &(row, sign)) in chunk.iter().enumerate() {
                        ats[(c0 + t) * n + j] = sign * (src[row] - next[row]);
                    }
                } else {
                    for (t, &(row, sign)) in chunk.iter().enumerate() {
                        ats[(c0 + t) * n + j] = sign * src[row];
                    }
                }
            }
        }
        debug_assert_eq!(col, m);
    }

    /// The condensed QP this step would solve, in dense form (for tests and other solvers).
    pub fn condensed_qp(
        &mut self,
        model: &StateSpace,
        x0: &[f64],
        u_prev: &[f64],
        reference: &[f64],
        disturbance: Option<&[f64]>,
    ) -> Result<CondensedQp, MpcError> {
        let lay = self.prepare(model, x0, u_prev, reference, disturbance)?;
        self.fill_constraints(&lay, reference);
        Ok(CondensedQp {
            h: self.obj.h.clone(),
            g: self.obj.g.clone(),
            constant: self.obj.constant,
            a: csc_to_dense(lay.m(), lay.n(), &self.a_colptr, &self.a_rowval, &self.a_nzval),
            b: DVector::from_column_slice(&self.b),
            y0: self.pred.y0.clone(),
            phi: self.pred.phi.clone(),
            n_du: lay.n_du(),
            n_slack_upper: lay.n_su(),
            n_slack_lower: lay.n_sl(),
        })
    }

    fn clarabel_settings(&self) -> DefaultSettings<f64> {
        let sv = &self.settings.solver;
        let mut cs = DefaultSettings::<f64>::default();
        cs.max_iter = sv.max_iter;
        cs.time_limit = sv.time_limit_s.unwrap_or(f64::INFINITY);
        cs.tol_gap_abs = sv.tol_gap_abs;
        cs.tol_gap_rel = sv.tol_gap_rel;
        cs.tol_feas = sv.tol_feas;
        cs.verbose = sv.verbose;
        cs.equilibrate_enable = sv.equilibrate;
        cs.iterative_refinement_enable = sv.iterative_refinement;
        cs.direct_solve_method = sv.direct_solve_method.clone();
        cs.static_regularization_constant = sv.static_regularization_constant;
        cs.max_threads = sv.max_threads;
        // In-place data updates need the problem structure untouched.
        cs.presolve_enable = false;
        cs.input_sparse_dropzeros = false;
        cs
    }

    /// Builds a new solver or updates the existing one. Returns (ok, rebuilt).
    fn load_qp(&mut self, lay: &QpLayout) -> (bool, bool) {
        let same = self.solver.is_some() && self.layout.as_ref() == Some(lay);
        if same {
            self.g_buf.clear();
            self.g_buf.extend_from_slice(self.obj.g.as_slice());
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
        match DefaultSolver::new(&p, self.obj.g.as_slice(), &a, &self.b, &cones, self.clarabel_settings()) {
            Ok(s) => {
                self.solver = Some(s);
                self.layout = Some(lay.clone());
                (true, true)
            }
            Err(_) => (false, true),
        }
    }

    /// One controller step: returns the input to apply now and the whole plan.
    ///
    /// `disturbance` is the output-disturbance estimate d (measured minus model output), held
    /// over the horizon; None means zero. Errors only for invalid input; a failed solve gives
    /// `Ok` with `fallback = true` and the reason in `status`.
    pub fn step(
        &mut self,
        model: &StateSpace,
        x0: &[f64],
        u_prev: &[f64],
        reference: &[f64],
        disturbance: Option<&[f64]>,
    ) -> Result<MpcSolution, MpcError> {
        let t0 = Instant::now();
        let lay = self.prepare(model, x0, u_prev, reference, disturbance)?;
        let (nu, ny, np, nc) = (lay.nu, lay.ny, lay.np, lay.nc);
        let ndu = lay.n_du();

        let mut stats = SolveStats::default();
        let mut qp_method = self.settings.solver.method;
        let mut have_z = false;
        if qp_method == QpMethod::ActiveSet {
            have_z = self.solve_active_set(&lay, reference, &mut stats);
            if !have_z && self.settings.solver.clarabel_on_failure {
                qp_method = QpMethod::Clarabel;
            }
        }
        if qp_method == QpMethod::Clarabel {
            have_z = self.solve_clarabel(&lay, reference, &mut stats);
        }
        let (status, iterations, solve_time_s, rebuilt, solves) =
            (stats.status, stats.iterations, stats.solve_time_s, stats.rebuilt, stats.solves);

        let s = &self.settings;
        let mut du = DVector::<f64>::zeros(ndu);
        let fallback = !have_z;
        let mut slack_max = 0.0f64;
        match have_z {
            true => {
                du.copy_from_slice(&self.z_buf[..ndu]);
                for &v in &self.z_buf[ndu..] {
                    slack_max = slack_max.max(v);
                }
            }
            false => {
                for c in 0..nu {
                    let target = match s.fallback {
                        Fallback::HoldPrevious => self.u_base[c],
                        Fallback::AllOff => 0.0f64.clamp(s.u_min.get(c), s.u_max.get(c)),
                    };
                    du[c] = target - self.u_base[c];
                }
                // A solver left in a bad state is rebuilt on the next step.
                self.solver = None;
                self.layout = None;
            }
        }

        let mut u_seq = DMatrix::<f64>::zeros(nc, nu);
        let mut du_seq = DMatrix::<f64>::zeros(nc, nu);
        for c in 0..nu {
            let mut acc = self.u_base[c];
            for j in 0..nc {
                let v = du[j * nu + c];
                du_seq[(j, c)] = v;
                acc += v;
                u_seq[(j, c)] = acc.clamp(s.u_min.get(c), s.u_max.get(c));
            }
        }
        let y = &self.pred.y0 + &self.pred.phi * &du;
        let mut y_pred = DMatrix::<f64>::zeros(np, ny);
        for k in 0..np {
            for i in 0..ny {
                y_pred[(k, i)] = y[k * ny + i];
            }
        }
        // Slack actually needed by the returned plan (for a fallback: its bound violation).
        let mut viol = 0.0f64;
        for k in lay.steps() {
            for i in 0..ny {
                let yk = y_pred[(k - 1, i)];
                if lay.upper {
                    viol = viol.max(yk - s.output_upper_limit(reference, i));
                }
                if lay.lower {
                    viol = viol.max(s.output_lower_limit(reference, i) - yk);
                }
            }
        }
        let max_slack = if fallback { viol.max(0.0) } else { slack_max.max(0.0) };

        // Objective at the returned z (slacks of a fallback set to the violation they need).
        let n = lay.n();
        let mut zf = DVector::<f64>::zeros(n);
        zf.rows_mut(0, ndu).copy_from(&du);
        if !fallback {
            zf.copy_from_slice(&self.z_buf);
        } else {
            for j in ndu..n {
                zf[j] = max_slack;
            }
        }
        let objective = 0.5 * zf.dot(&(&self.obj.h * &zf)) + self.obj.g.dot(&zf) + self.obj.constant;

        Ok(MpcSolution {
            u: u_seq.row(0).transpose(),
            u_sequence: u_seq,
            du_sequence: du_seq,
            y_pred,
            status,
            qp_method,
            iterations,
            solve_time_s,
            step_time_s: t0.elapsed().as_secs_f64(),
            fallback,
            max_slack,
            objective,
            solver_rebuilt: rebuilt,
            solves,
        })
    }
}

/// Output-disturbance estimate d = y_measured - (C x + D u + f): the offset the model misses now,
/// held over the horizon for offset-free tracking.
pub fn output_disturbance(model: &StateSpace, x: &[f64], u: &[f64], y_measured: &[f64]) -> Result<DVector<f64>, MpcError> {
    model.validate()?;
    for (name, v, n) in [("x", x, model.nx()), ("u", u, model.nu()), ("y_measured", y_measured, model.ny())] {
        if v.len() != n {
            return Err(MpcError::Dimension(format!("{name} has length {}, expected {n}", v.len())));
        }
        check_finite(name, v)?;
    }
    let y_model = &model.c * DVector::from_column_slice(x) + &model.d * DVector::from_column_slice(u) + &model.f;
    Ok(DVector::from_column_slice(y_measured) - y_model)
}
