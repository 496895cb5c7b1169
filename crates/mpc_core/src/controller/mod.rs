//! The controller: validate, condense, fill the QP, solve (dense active set, or clarabel), fall
//! back safely. The two QP backends live apart: `active_set_backend.rs` (the QP rewritten in the
//! inputs u for the dense dual active-set method) and `clarabel_backend.rs` (the QP in the moves
//! du as CSC matrices, with output-row screening).
//!
//! Formulation choices (and why; the measured step times and closed-loop figures behind them
//! are in `benchmarks/RESULTS.md`, the formulation in `docs/design.md`):
//! - Condensed in the moves du (Nc*nu variables); Phi is block lower-Toeplitz, built from the
//!   step responses (V_{t+1} = A V_t, A split into its dense rows and shift entries, see
//!   `condense.rs`), and Phi'Q Phi from its first block row plus rank corrections (`qp.rs`).
//! - One slack per zone and bound side for the whole horizon (the worst violation), not one per
//!   step: ny instead of Np*ny extra variables. Cost: once a violation is unavoidable at some step
//!   (e.g. the zone already starts above r + T_over), later steps may use the same slack for free.
//! - Solver (`SolverSettings::method`). The condensed QP is small and dense: every output row
//!   touches every move. An interior-point method refactors a dense KKT system ~15 times per
//!   solve; with clarabel's sparse LDL each dense row costs ~n_du^2 per iteration, so the default
//!   is a dense dual active-set method (`active_set/`, Goldfarb-Idnani, as MATLAB's MPC Toolbox
//!   defaults to its active-set KWIK solver), with the QP rewritten in the inputs u so the input
//!   bounds are simple bounds, warm-started from the previous step's active set, and with the
//!   variables at a bound fixed (bound fixing, KKT-checked). clarabel remains as
//!   `method = clarabel` and re-solves any step the active-set method fails on
//!   (`clarabel_on_failure`); both reach the same optimum (tests: against each other and DAQP).
//!   The active set is several times faster per step than clarabel over the horizons measured.
//! - clarabel's output rows are screened (`screening`, default on): solve with a working set of
//!   (step, zone) rows, add the worst violated row of each zone, re-solve; an optimum of the
//!   relaxation that satisfies every row is the optimum of the full problem, so the result is
//!   exact. The working set persists between steps, so the sparsity pattern (and clarabel's
//!   in-place data update) usually survives. The active-set method prices rows itself (bounds
//!   every iteration, candidate rows, and all rows once those hold), so it gets all rows.
//! - clarabel's settings: looser tolerances save about one iteration; faer instead of QDLDL is
//!   no faster at 15 heaters. Equilibration off needs fewer iterations but then misses DAQP's
//!   optimum beyond the Python agreement tests' limit (1e-5 relative), so it stays on. Iterative
//!   refinement is off (faster; the optimum still matches DAQP to 1e-5). Data updates use
//!   `update_P/q/A/b` with presolve off.
//! - Large banks: the dense block is (Nc nu)^2, so `MpcSettings::large_bank(np)` (Nc = 1, bound
//!   on steps 1, 5, 10, 20, Np) is the formulation for hundreds of heaters; the scaling bench
//!   uses `large_bank(5)`. `examples/formulation_quality.rs` measures what the reduced
//!   formulation costs in closed-loop quality against the full Np30/Nc3 one: with one move the
//!   horizon must be short (a held input over a long horizon must keep y_Np <= r, so it heats far
//!   too gently), and several moves with only a few constrained steps overshoot between them.
use std::time::Instant;

use nalgebra::{DMatrix, DVector};

use crate::condense::Prediction;
use crate::error::{check_finite, MpcError};
use crate::model::StateSpace;
use crate::qp::{CondensedQp, Objective, QpLayout};
use crate::settings::{reference_at, Fallback, MpcSettings, QpMethod};
use crate::status::MpcStatus;

mod active_set_backend;
mod clarabel_backend;

use active_set_backend::ActiveSetBackend;
use clarabel_backend::ClarabelBackend;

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
    /// Wall time of the whole QP stage (s): the backend's assembly of its QP and the solve
    /// (for the active set: the dense QP in u, bound fixing, factors, warm start, iterations).
    pub qp_time_s: f64,
    /// Whole step: validation, condensing, QP update and solve (s).
    pub step_time_s: f64,
    /// True when `u` is the fallback input, not the QP solution.
    pub fallback: bool,
    /// Largest output-bound violation over the constrained steps (C): the slack actually used.
    pub max_slack: f64,
    /// Largest terminal-constraint violation |y_Np - r| - tol over the zones (C); 0 when the
    /// terminal constraint is off or holds.
    pub terminal_slack: f64,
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
    /// The previous input clipped to the input bounds: the base of the move parametrisation.
    u_base: Vec<f64>,
    zero_d: Vec<f64>,
    /// The solution of this step's QP in the moves du (and slacks), from either backend.
    z_buf: Vec<f64>,
    clarabel: ClarabelBackend,
    active_set: ActiveSetBackend,
}

/// What both backends read of a step: settings, predictions, objective, input base, reference.
pub(crate) struct StepData<'a> {
    pub settings: &'a MpcSettings,
    pub pred: &'a Prediction,
    pub obj: &'a Objective,
    pub u_base: &'a [f64],
    pub reference: &'a [f64],
}

#[derive(Debug, Default)]
pub(crate) struct SolveStats {
    pub status: MpcStatus,
    pub iterations: u32,
    pub solve_time_s: f64,
    pub solves: u32,
    pub rebuilt: bool,
}

impl std::fmt::Debug for LinearMpc {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LinearMpc").field("settings", &self.settings).field("setups", &self.clarabel.setups()).finish()
    }
}

impl LinearMpc {
    pub fn new(settings: MpcSettings) -> Result<Self, MpcError> {
        settings.validate()?;
        Ok(Self {
            settings,
            pred: Prediction::default(),
            obj: Objective::default(),
            u_base: Vec::new(),
            zero_d: Vec::new(),
            z_buf: Vec::new(),
            clarabel: ClarabelBackend::default(),
            active_set: ActiveSetBackend::default(),
        })
    }

    pub fn settings(&self) -> &MpcSettings {
        &self.settings
    }

    /// clarabel's linear-solver summary of the current solver (KKT size, nonzeros of L).
    pub fn linear_solver_info(&self) -> Option<String> {
        self.clarabel.linear_solver_info()
    }

    /// Output rows (step, zone) currently in the screening working set (upper, lower).
    pub fn working_rows(&self) -> (usize, usize) {
        self.clarabel.working_rows()
    }

    /// Empties the screening working set (the next step starts from the first and last steps).
    pub fn reset_working_set(&mut self) {
        self.clarabel.reset_working_set();
    }

    /// Number of times a clarabel solver was built (1 when every step reused it).
    pub fn solver_setups(&self) -> usize {
        self.clarabel.setups()
    }

    /// Validates the step inputs, then fills the predictions and the objective (each solver path
    /// then writes its own constraint data: the clarabel backend its CSC matrices, the active-set
    /// backend its dense QP in u).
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
            return Err(MpcError::dimension("model", format!("nx={nx}, nu={nu}, ny={ny}"), "all of nx, nu, ny >= 1"));
        }
        let s = &self.settings;
        s.check_dims(nu, ny)?;
        // the reference is one map (ny) or a trajectory over the horizon (np * ny, step-major)
        let n_ref = if reference.len() == s.np * ny { s.np * ny } else { ny };
        for (name, v, n) in [("x0", x0, nx), ("u_prev", u_prev, nu), ("reference", reference, n_ref)] {
            if v.len() != n {
                return Err(MpcError::dimension(
                    name,
                    format!("length {}", v.len()),
                    format!("{n} (model nx={nx}, nu={nu}, ny={ny})"),
                ));
            }
            check_finite(name, v)?;
        }
        if let Some(d) = disturbance {
            if d.len() != ny {
                return Err(MpcError::dimension("disturbance", format!("length {}", d.len()), format!("ny = {ny}")));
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
        self.pred.threads = s.solver.condense_threads as usize;
        self.obj.threads = s.solver.condense_threads as usize;
        if s.move_steps.is_empty() {
            self.pred.compute(model, x0, &self.u_base, d, s.np, s.nc);
        } else {
            self.pred.compute_blocked(model, x0, &self.u_base, d, s.np, &s.move_steps);
        }
        let d_nonzero = model.d.as_slice().iter().any(|v| *v != 0.0);
        let lay = QpLayout::new(s, nu, ny, d_nonzero);
        self.obj.compute(&lay, s, &self.pred, reference);
        Ok(lay)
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
        let data =
            StepData { settings: &self.settings, pred: &self.pred, obj: &self.obj, u_base: &self.u_base, reference };
        self.clarabel.fill_constraints(&data, &lay);
        let (a, b) = self.clarabel.dense_constraints(&lay);
        Ok(CondensedQp {
            h: self.obj.h.clone(),
            g: self.obj.g.clone(),
            constant: self.obj.constant,
            a,
            b,
            y0: self.pred.y0.clone(),
            phi: self.pred.phi.clone(),
            n_du: lay.n_du(),
            n_slack_upper: lay.n_su(),
            n_slack_lower: lay.n_sl(),
            n_slack_terminal: lay.n_st(),
        })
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
        let t_qp = Instant::now();
        let data =
            StepData { settings: &self.settings, pred: &self.pred, obj: &self.obj, u_base: &self.u_base, reference };
        if qp_method == QpMethod::ActiveSet {
            have_z = self.active_set.solve(&data, &lay, &mut stats, &mut self.z_buf);
            if !have_z && self.settings.solver.clarabel_on_failure {
                qp_method = QpMethod::Clarabel;
            }
        }
        if qp_method == QpMethod::Clarabel {
            have_z = self.clarabel.solve(&data, &lay, &mut stats, &mut self.z_buf);
        }
        let qp_time_s = t_qp.elapsed().as_secs_f64();
        let (status, iterations, solve_time_s, rebuilt, solves) =
            (stats.status, stats.iterations, stats.solve_time_s, stats.rebuilt, stats.solves);

        let s = &self.settings;
        let mut du = DVector::<f64>::zeros(ndu);
        let fallback = !have_z;
        let mut slack_max = 0.0f64;
        let n_out_slack = lay.n_su() + lay.n_sl();
        match have_z {
            true => {
                du.copy_from_slice(&self.z_buf[..ndu]);
                for &v in &self.z_buf[ndu..ndu + n_out_slack] {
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
                self.clarabel.discard_solver();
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
                    viol = viol.max(yk - s.output_upper_limit(reference_at(reference, ny, k, i), i));
                }
                if lay.lower {
                    viol = viol.max(s.output_lower_limit(reference_at(reference, ny, k, i), i) - yk);
                }
            }
        }
        let max_slack = if fallback { viol.max(0.0) } else { slack_max.max(0.0) };
        // Terminal violation of the returned plan (the solver's slack, up to its tolerance).
        let mut terminal_slack = 0.0f64;
        if let Some(tol) = &s.terminal_tolerance {
            for i in 0..ny {
                let r_np = reference_at(reference, ny, np, i);
                terminal_slack = terminal_slack.max((y_pred[(np - 1, i)] - r_np).abs() - tol.get(i));
            }
        }
        let terminal_slack = terminal_slack.max(0.0);

        // Objective at the returned z (slacks of a fallback set to the violation they need).
        let n = lay.n();
        let mut zf = DVector::<f64>::zeros(n);
        zf.rows_mut(0, ndu).copy_from(&du);
        if !fallback {
            zf.copy_from_slice(&self.z_buf);
        } else {
            for j in ndu..ndu + n_out_slack {
                zf[j] = max_slack;
            }
            for j in ndu + n_out_slack..n {
                zf[j] = terminal_slack;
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
            qp_time_s,
            step_time_s: t0.elapsed().as_secs_f64(),
            fallback,
            max_slack,
            terminal_slack,
            objective,
            solver_rebuilt: rebuilt,
            solves,
        })
    }
}

/// Output-disturbance estimate d = y_measured - (C x + D u + f): the offset the model misses now,
/// held over the horizon for offset-free tracking.
pub fn output_disturbance(
    model: &StateSpace,
    x: &[f64],
    u: &[f64],
    y_measured: &[f64],
) -> Result<DVector<f64>, MpcError> {
    model.validate()?;
    for (name, v, n) in [("x", x, model.nx()), ("u", u, model.nu()), ("y_measured", y_measured, model.ny())] {
        if v.len() != n {
            return Err(MpcError::dimension(name, format!("length {}", v.len()), n));
        }
        check_finite(name, v)?;
    }
    let y_model = &model.c * DVector::from_column_slice(x) + &model.d * DVector::from_column_slice(u) + &model.f;
    Ok(DVector::from_column_slice(y_measured) - y_model)
}
