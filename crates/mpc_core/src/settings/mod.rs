//! Controller settings: the shipped defaults, named configurations, a builder, JSON (serde) and
//! validation.
//!
//! Everything a step needs that does not change from step to step lives here; the model,
//! state, previous input, reference and disturbance are per-step arguments.
//! `MpcSettings::default()` is the one home of the shipped controller settings: Python reads it
//! through `_core.mpc_default_settings()` instead of copying it.
use serde::{Deserialize, Serialize};

use crate::error::MpcError;

mod constraint_steps;
mod per_channel;
mod solver;

pub use constraint_steps::{ConstraintSteps, CONSTRAINT_STEPS_ALL, CONSTRAINT_STEPS_FIRST_QUARTER_LAST};
pub use per_channel::PerChannel;
pub use solver::{Fallback, QpMethod, SolverSettings};

/// A group of heaters on one supply circuit: the sum of their inputs is limited (W), e.g. the
/// rig's two AC circuits of 8 and 7 heaters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Circuit {
    /// 0-based heater (input) indices.
    pub heaters: Vec<usize>,
    /// Limit on the sum of their inputs over every planned move (W).
    pub limit_w: f64,
}

/// Settings of the linear MPC (paper eq. 7 plus the usual engineering options).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MpcSettings {
    /// Prediction horizon Np (steps).
    pub np: usize,
    /// Control horizon Nc (moves); inputs are held after Nc. 1 <= Nc <= Np.
    pub nc: usize,
    /// Move blocking: the 0-based prediction steps at which the Nc moves are made (first 0,
    /// strictly increasing, < Np; each input is held until the next move). Empty: the moves
    /// are at steps 0..Nc-1 (no blocking).
    pub move_steps: Vec<usize>,
    /// Tracking weight alpha (scalar or per zone).
    pub alpha: PerChannel,
    /// Move weight beta (scalar or per heater).
    pub beta: PerChannel,
    /// Hard input bounds (W), scalar or per heater.
    pub u_min: PerChannel,
    pub u_max: PerChannel,
    /// Optional move limit |du_k| <= du_max (W per step), scalar or per heater.
    pub du_max: Option<PerChannel>,
    /// Soft output upper bound y_k <= r + t_over (+ slack). Off: no upper bound at all.
    pub output_upper: bool,
    /// Allowed overshoot above the reference (C), scalar or per zone.
    pub t_over: PerChannel,
    /// Optional soft output lower bound y_k >= r - t_under (+ slack), scalar or per zone.
    pub t_under: Option<PerChannel>,
    /// Prediction steps (1-based, within 1..=Np) that carry the output constraints: all, the
    /// rule 1, round(Np/4), Np (the default), or a list.
    pub constraint_steps: ConstraintSteps,
    /// Slack penalty rho_lin * s + rho_quad * s^2, one slack per zone (and bound side) shared by
    /// all constrained steps: the slack is the worst violation over the horizon.
    pub slack_linear: f64,
    pub slack_quadratic: f64,
    /// The paper's terminal constraint (section V-B): |y_Np - r| <= tolerance (C, scalar or per
    /// zone) at the end of the horizon, soft with one slack per zone. None: off.
    pub terminal_tolerance: Option<PerChannel>,
    /// Penalty of the terminal slacks, rho_lin * s + rho_quad * s^2, apart from the output
    /// bound's: the bound guards against overshoot, the terminal constraint asks for speed, so
    /// it may be milder.
    pub terminal_slack_linear: f64,
    pub terminal_slack_quadratic: f64,
    /// Supply circuits: sum of the circuit's inputs <= limit_w at every planned move (inputs are
    /// held after Nc, so the whole horizon). Hard, like the input bounds. Empty: none.
    pub circuits: Vec<Circuit>,
    /// clarabel only (the active-set method prices rows itself).
    /// Constraint generation over the prediction steps: solve with a small working set of
    /// constrained steps, add the steps whose bounds the plan violates, re-solve. The result is
    /// the optimum of the full problem (a relaxation's optimum that is feasible for the full
    /// problem is optimal for it) with far fewer dense rows in clarabel's KKT system. The
    /// working set persists between steps (so does the sparsity pattern) and only grows.
    pub screening: bool,
    pub fallback: Fallback,
    pub solver: SolverSettings,
}

/// The shipped controller settings (tuned on the paper-sim scenario; the closed-loop figures
/// that justify them are in `benchmarks/RESULTS.md`): Np 20, Nc 1, alpha 1, beta 1e-4,
/// inputs in [0, 500] W, the soft output bound at steps 1, round(Np/4), Np (1, 5, 20), slack
/// penalties 1e3 + 1e3 s^2, hold the previous input on failure, the dense active-set method with
/// clarabel (tolerances 1e-6, 100 iterations) on failure.
impl Default for MpcSettings {
    fn default() -> Self {
        Self {
            np: 20,
            nc: 1,
            move_steps: Vec::new(),
            alpha: PerChannel::Scalar(1.0),
            beta: PerChannel::Scalar(1e-4),
            u_min: PerChannel::Scalar(0.0),
            u_max: PerChannel::Scalar(500.0),
            du_max: None,
            output_upper: true,
            t_over: PerChannel::Scalar(0.0),
            t_under: None,
            constraint_steps: ConstraintSteps::FirstQuarterLast,
            slack_linear: 1e3,
            slack_quadratic: 1e3,
            terminal_tolerance: None,
            terminal_slack_linear: 1e3,
            terminal_slack_quadratic: 1e3,
            circuits: Vec::new(),
            screening: true,
            fallback: Fallback::HoldPrevious,
            solver: SolverSettings::default(),
        }
    }
}

impl MpcSettings {
    /// A builder over `MpcSettings::default()` (the shipped settings).
    pub fn builder() -> MpcSettingsBuilder {
        MpcSettingsBuilder { s: MpcSettings::default() }
    }

    /// A builder over these settings (e.g. `MpcSettings::criterion_bench().into_builder()`).
    pub fn into_builder(self) -> MpcSettingsBuilder {
        MpcSettingsBuilder { s: self }
    }

    /// The criterion case of `benches/mpc_step.rs`, the examples and the Rust tests: Np 30,
    /// Nc 3, the output bound on every step, clarabel tolerances 1e-8
    /// (`SolverSettings::criterion_bench()`); everything else as the default.
    pub fn criterion_bench() -> Self {
        Self {
            np: 30,
            nc: 3,
            constraint_steps: ConstraintSteps::All,
            solver: SolverSettings::criterion_bench(),
            ..Self::default()
        }
    }

    /// The reduced formulation for large banks (hundreds of heaters): one move (Nc = 1, inputs
    /// held over the horizon) and the output bound on the steps 1, 5, 10, 20 and Np only (those
    /// <= Np); everything else as `criterion_bench()`. The condensed QP then has nu move
    /// variables instead of 3 nu, so its dense Hessian is 9x smaller (the active-set method's
    /// factorisation 27x cheaper) and every dense output row costs a third. Its effect on
    /// closed-loop quality is measured by `examples/formulation_quality.rs` (figures in
    /// `benchmarks/RESULTS.md`).
    pub fn large_bank(np: usize) -> Result<Self, MpcError> {
        let mut steps: Vec<usize> = [1, 5, 10, 20, np].into_iter().filter(|&k| k >= 1 && k <= np).collect();
        steps.sort_unstable();
        steps.dedup();
        Self::criterion_bench().into_builder().np(np).nc(1).constraint_steps(steps).build()
    }

    pub fn from_json(text: &str) -> Result<Self, MpcError> {
        let s: MpcSettings = serde_json::from_str(text).map_err(|e| MpcError::SettingsJson(e.to_string()))?;
        s.validate()?;
        Ok(s)
    }

    pub fn to_json(&self) -> String {
        serde_json::to_string(self).unwrap_or_default()
    }

    /// Checks everything that does not depend on the model dimensions.
    pub fn validate(&self) -> Result<(), MpcError> {
        if self.np == 0 {
            return Err(MpcError::setting("np", 0, "the prediction horizon must be >= 1"));
        }
        if self.nc == 0 || self.nc > self.np {
            return Err(MpcError::setting(
                "nc",
                self.nc,
                format!("the control horizon must satisfy 1 <= nc <= np = {}", self.np),
            ));
        }
        if !self.move_steps.is_empty() {
            let ms = &self.move_steps;
            let bad = ms.len() != self.nc
                || ms[0] != 0
                || ms.windows(2).any(|w| w[1] <= w[0])
                || ms.last().is_some_and(|&l| l >= self.np);
            if bad {
                return Err(MpcError::setting(
                    "move_steps",
                    format!("{ms:?}"),
                    format!(
                        "nc = {} strictly increasing 0-based steps starting at 0, each < np = {} (or [] for 0..nc-1)",
                        self.nc, self.np
                    ),
                ));
            }
        }
        self.alpha.check_values("alpha", true, false)?;
        self.beta.check_values("beta", true, false)?;
        self.u_min.check_values("u_min", true, true)?;
        self.u_max.check_values("u_max", true, true)?;
        if let Some(d) = &self.du_max {
            d.check_values("du_max", false, false)?;
        }
        self.t_over.check_values("t_over", true, true)?;
        if let Some(t) = &self.t_under {
            t.check_values("t_under", true, true)?;
        }
        // Bounds are compared channel by channel when both are vectors; a scalar against a vector
        // is checked against every entry.
        let (n_lo, n_hi) = (self.u_min.values().len(), self.u_max.values().len());
        if n_lo > 1 && n_hi > 1 && n_lo != n_hi {
            return Err(MpcError::dimension(
                "settings.u_min",
                format!("{n_lo} entries"),
                format!("as many as settings.u_max ({n_hi}), or a scalar"),
            ));
        }
        for i in 0..n_lo.max(n_hi) {
            let (lo, hi) = (self.u_min.get(i.min(n_lo - 1)), self.u_max.get(i.min(n_hi - 1)));
            if lo > hi {
                return Err(MpcError::setting(format!("u_min[{i}]"), lo, format!("<= settings.u_max[{i}] = {hi}")));
            }
        }
        self.constraint_steps.validate(self.np)?;
        for (name, v) in [
            ("slack_linear", self.slack_linear),
            ("slack_quadratic", self.slack_quadratic),
            ("terminal_slack_linear", self.terminal_slack_linear),
            ("terminal_slack_quadratic", self.terminal_slack_quadratic),
        ] {
            if !v.is_finite() || v < 0.0 {
                return Err(MpcError::setting(name, v, "a finite number >= 0"));
            }
        }
        if let Some(t) = &self.terminal_tolerance {
            t.check_values("terminal_tolerance", true, false)?;
        }
        for (c, circ) in self.circuits.iter().enumerate() {
            if circ.heaters.is_empty() {
                return Err(MpcError::setting(format!("circuits[{c}].heaters"), "[]", "at least one heater index"));
            }
            let mut seen = circ.heaters.clone();
            seen.sort_unstable();
            if seen.windows(2).any(|w| w[0] == w[1]) {
                return Err(MpcError::setting(
                    format!("circuits[{c}].heaters"),
                    format!("{:?}", circ.heaters),
                    "distinct heater indices",
                ));
            }
            // any finite number: whether the lower input bounds fit under it is checked with the
            // model's dimensions (check_dims)
            if !circ.limit_w.is_finite() {
                return Err(MpcError::setting(format!("circuits[{c}].limit_w"), circ.limit_w, "a finite number"));
            }
        }
        if self.terminal_tolerance.is_some()
            && self.terminal_slack_linear == 0.0
            && self.terminal_slack_quadratic == 0.0
        {
            return Err(MpcError::setting(
                "terminal_slack_linear",
                "0 (and settings.terminal_slack_quadratic = 0)",
                "at least one of terminal_slack_linear and terminal_slack_quadratic > 0 when terminal_tolerance is set",
            ));
        }
        let soft = self.output_upper || self.t_under.is_some();
        if soft && self.slack_linear == 0.0 && self.slack_quadratic == 0.0 {
            return Err(MpcError::setting(
                "slack_linear",
                "0 (and settings.slack_quadratic = 0)",
                "at least one of slack_linear and slack_quadratic > 0, so the soft output bounds mean something",
            ));
        }
        let sv = &self.solver;
        if sv.max_iter == 0 {
            return Err(MpcError::setting("solver.max_iter", 0, ">= 1"));
        }
        if sv.condense_threads == 0 || sv.condense_threads > 64 {
            return Err(MpcError::setting("solver.condense_threads", sv.condense_threads, "1..=64"));
        }
        if sv.active_set_max_iter == 0 {
            return Err(MpcError::setting("solver.active_set_max_iter", 0, ">= 1"));
        }
        let at = sv.active_set_tol_feas;
        if !at.is_finite() || at <= 0.0 || at >= 1e-3 {
            return Err(MpcError::setting("solver.active_set_tol_feas", at, "a number in (0, 1e-3)"));
        }
        if let Some(t) = sv.time_limit_s {
            if t.is_nan() || t <= 0.0 {
                return Err(MpcError::setting("solver.time_limit_s", t, "> 0 (None = no limit)"));
            }
        }
        let methods: &[&str] = if cfg!(feature = "faer") { &["qdldl", "auto", "faer"] } else { &["qdldl", "auto"] };
        if !methods.contains(&sv.direct_solve_method.as_str()) {
            return Err(MpcError::setting(
                "solver.direct_solve_method",
                format!("{:?}", sv.direct_solve_method),
                format!("one of {methods:?} in this build"),
            ));
        }
        let reg = sv.static_regularization_constant;
        if !reg.is_finite() || !(0.0..1.0).contains(&reg) {
            return Err(MpcError::setting("solver.static_regularization_constant", reg, "a number in [0, 1)"));
        }
        for (name, v) in [("tol_gap_abs", sv.tol_gap_abs), ("tol_gap_rel", sv.tol_gap_rel), ("tol_feas", sv.tol_feas)] {
            if !v.is_finite() || v <= 0.0 || v >= 1.0 {
                return Err(MpcError::setting(format!("solver.{name}"), v, "a number in (0, 1)"));
            }
        }
        Ok(())
    }

    /// Checks the per-channel settings against the model dimensions.
    pub fn check_dims(&self, nu: usize, ny: usize) -> Result<(), MpcError> {
        self.alpha.check_len("alpha", ny, "zone (output)")?;
        self.beta.check_len("beta", nu, "heater (input)")?;
        self.u_min.check_len("u_min", nu, "heater (input)")?;
        self.u_max.check_len("u_max", nu, "heater (input)")?;
        if let Some(d) = &self.du_max {
            d.check_len("du_max", nu, "heater (input)")?;
        }
        self.t_over.check_len("t_over", ny, "zone (output)")?;
        if let Some(t) = &self.t_under {
            t.check_len("t_under", ny, "zone (output)")?;
        }
        if let Some(t) = &self.terminal_tolerance {
            t.check_len("terminal_tolerance", ny, "zone (output)")?;
        }
        for (c, circ) in self.circuits.iter().enumerate() {
            if let Some(&h) = circ.heaters.iter().find(|&&h| h >= nu) {
                return Err(MpcError::setting(
                    format!("circuits[{c}].heaters"),
                    h,
                    format!("heater indices in 0..{nu} (the model has {nu} inputs)"),
                ));
            }
            // the lower input bounds alone must fit in the circuit, or no input is feasible
            let floor: f64 = circ.heaters.iter().map(|&h| self.u_min.get(h)).sum();
            if floor > circ.limit_w {
                return Err(MpcError::setting(
                    format!("circuits[{c}].limit_w"),
                    circ.limit_w,
                    format!(">= the sum of the circuit's u_min ({floor})"),
                ));
            }
        }
        Ok(())
    }

    /// The 0-based prediction step of each move: `move_steps`, or 0..Nc-1 when it is empty.
    pub fn resolved_move_steps(&self) -> Vec<usize> {
        if self.move_steps.is_empty() {
            (0..self.nc).collect()
        } else {
            self.move_steps.clone()
        }
    }

    /// Soft upper output bound of zone i given its reference r_i at that step: r_i + t_over_i.
    #[inline]
    pub fn output_upper_limit(&self, r_i: f64, i: usize) -> f64 {
        r_i + self.t_over.get(i)
    }

    /// Soft lower output bound of zone i: r_i - t_under_i (r_i when there is no lower bound).
    #[inline]
    pub fn output_lower_limit(&self, r_i: f64, i: usize) -> f64 {
        r_i - self.t_under.as_ref().map_or(0.0, |t| t.get(i))
    }

    /// The 1-based prediction steps carrying output constraints (`constraint_steps` resolved
    /// for this `np`).
    pub fn constrained_steps(&self) -> Vec<usize> {
        self.constraint_steps.resolve(self.np)
    }
}

/// Builder over `MpcSettings::default()` (or any settings: `into_builder`); `build` validates.
#[derive(Debug, Clone)]
pub struct MpcSettingsBuilder {
    s: MpcSettings,
}

impl MpcSettingsBuilder {
    pub fn np(mut self, v: usize) -> Self {
        self.s.np = v;
        self
    }
    pub fn nc(mut self, v: usize) -> Self {
        self.s.nc = v;
        self
    }
    /// Move blocking: the 0-based steps of the Nc moves (see `MpcSettings::move_steps`).
    pub fn move_steps(mut self, v: Vec<usize>) -> Self {
        self.s.move_steps = v;
        self
    }
    pub fn alpha(mut self, v: impl Into<PerChannel>) -> Self {
        self.s.alpha = v.into();
        self
    }
    pub fn beta(mut self, v: impl Into<PerChannel>) -> Self {
        self.s.beta = v.into();
        self
    }
    pub fn u_bounds(mut self, lo: impl Into<PerChannel>, hi: impl Into<PerChannel>) -> Self {
        self.s.u_min = lo.into();
        self.s.u_max = hi.into();
        self
    }
    pub fn du_max(mut self, v: Option<PerChannel>) -> Self {
        self.s.du_max = v;
        self
    }
    pub fn output_upper(mut self, on: bool) -> Self {
        self.s.output_upper = on;
        self
    }
    pub fn t_over(mut self, v: impl Into<PerChannel>) -> Self {
        self.s.t_over = v.into();
        self
    }
    pub fn t_under(mut self, v: Option<PerChannel>) -> Self {
        self.s.t_under = v;
        self
    }
    pub fn constraint_steps(mut self, v: impl Into<ConstraintSteps>) -> Self {
        self.s.constraint_steps = v.into();
        self
    }
    pub fn terminal_tolerance(mut self, v: Option<PerChannel>) -> Self {
        self.s.terminal_tolerance = v;
        self
    }
    pub fn terminal_slack_penalty(mut self, linear: f64, quadratic: f64) -> Self {
        self.s.terminal_slack_linear = linear;
        self.s.terminal_slack_quadratic = quadratic;
        self
    }
    pub fn circuits(mut self, v: Vec<Circuit>) -> Self {
        self.s.circuits = v;
        self
    }
    pub fn slack_penalty(mut self, linear: f64, quadratic: f64) -> Self {
        self.s.slack_linear = linear;
        self.s.slack_quadratic = quadratic;
        self
    }
    pub fn screening(mut self, on: bool) -> Self {
        self.s.screening = on;
        self
    }
    pub fn fallback(mut self, v: Fallback) -> Self {
        self.s.fallback = v;
        self
    }
    pub fn solver(mut self, v: SolverSettings) -> Self {
        self.s.solver = v;
        self
    }
    pub fn build(self) -> Result<MpcSettings, MpcError> {
        self.s.validate()?;
        Ok(self.s)
    }
}

/// Reference of zone i at 1-based prediction step k: `reference` is one map (ny entries, held
/// over the horizon) or a trajectory of np maps, step-major (np * ny entries, step 1 first).
#[inline]
pub fn reference_at(reference: &[f64], ny: usize, k: usize, i: usize) -> f64 {
    if reference.len() == ny {
        reference[i]
    } else {
        reference[(k - 1) * ny + i]
    }
}
