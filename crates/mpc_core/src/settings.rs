//! Controller settings: defaults, a builder, JSON (serde) and validation.
//!
//! Everything a step needs that does not change from step to step lives here; the model,
//! state, previous input, reference and disturbance are per-step arguments.
use serde::{Deserialize, Serialize};

use crate::error::MpcError;

/// A value given once for every channel, or once per channel.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum PerChannel {
    Scalar(f64),
    Vector(Vec<f64>),
}

impl PerChannel {
    /// Value for channel `i` (a scalar applies to all channels). Call `check_len` first.
    #[inline]
    pub fn get(&self, i: usize) -> f64 {
        match self {
            PerChannel::Scalar(v) => *v,
            PerChannel::Vector(v) => v[i],
        }
    }

    pub fn values(&self) -> &[f64] {
        match self {
            PerChannel::Scalar(v) => std::slice::from_ref(v),
            PerChannel::Vector(v) => v,
        }
    }

    /// A vector must have exactly `n` entries (`what` names the channel kind, e.g. "zones").
    pub fn check_len(&self, name: &str, n: usize, what: &str) -> Result<(), MpcError> {
        match self {
            PerChannel::Scalar(_) => Ok(()),
            PerChannel::Vector(v) if v.len() == n => Ok(()),
            PerChannel::Vector(v) => Err(MpcError::Dimension(format!(
                "settings.{name} has {} entries; expected a scalar or one entry per {what} ({n})",
                v.len()
            ))),
        }
    }

    fn check_values(&self, name: &str, allow_zero: bool, allow_negative: bool) -> Result<(), MpcError> {
        if let PerChannel::Vector(v) = self {
            if v.is_empty() {
                return Err(MpcError::InvalidValue(format!(
                    "settings.{name} is an empty list; give a scalar or one entry per channel"
                )));
            }
        }
        for (i, &v) in self.values().iter().enumerate() {
            let bad = !v.is_finite() || (!allow_negative && v < 0.0) || (!allow_zero && v == 0.0);
            if bad {
                let allowed = match (allow_negative, allow_zero) {
                    (true, _) => "a finite number",
                    (false, true) => "a finite number >= 0",
                    (false, false) => "a finite number > 0",
                };
                return Err(MpcError::InvalidValue(format!(
                    "settings.{name}[{i}] = {v}; must be {allowed}"
                )));
            }
        }
        Ok(())
    }
}

impl From<f64> for PerChannel {
    fn from(v: f64) -> Self {
        PerChannel::Scalar(v)
    }
}
impl From<Vec<f64>> for PerChannel {
    fn from(v: Vec<f64>) -> Self {
        PerChannel::Vector(v)
    }
}

/// What the heaters get when the QP solve fails or is inaccurate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Fallback {
    /// The previous input, clipped to the input bounds.
    #[default]
    HoldPrevious,
    /// Every heater at zero power (clipped to the input bounds if the lower bound is above zero).
    AllOff,
}

/// Which QP solver a step uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum QpMethod {
    /// Dense dual active-set (Goldfarb-Idnani, `active_set.rs`) on the QP written in the inputs
    /// u (input bounds become simple bounds). The fast path for the small dense condensed QP,
    /// as MATLAB's MPC Toolbox defaults to its active-set KWIK solver; clarabel takes over when it
    /// fails (`clarabel_on_failure`).
    #[default]
    ActiveSet,
    /// clarabel's interior-point method on the QP in the moves du, with output-row screening.
    Clarabel,
}

impl QpMethod {
    pub fn as_str(&self) -> &'static str {
        match self {
            QpMethod::ActiveSet => "active_set",
            QpMethod::Clarabel => "clarabel",
        }
    }
}

/// QP solver choice, limits and tolerances (clarabel's unless named active_set).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SolverSettings {
    pub method: QpMethod,
    /// With `method = active_set`: re-solve with clarabel when the active-set solve fails
    /// (iteration limit, numerical trouble) before falling back to a safe input.
    pub clarabel_on_failure: bool,
    /// Add and drop steps of one active-set solve.
    pub active_set_max_iter: u32,
    /// Active-set feasibility tolerance: a constraint may miss by tol * (1 + |rhs|).
    pub active_set_tol_feas: f64,
    /// Start each active-set solve from the previous step's active set.
    pub active_set_warm_start: bool,
    /// clarabel interior-point iterations.
    pub max_iter: u32,
    /// Wall-clock limit of one clarabel solve in seconds (None = no limit). The active-set
    /// method is bounded by `active_set_max_iter` instead.
    pub time_limit_s: Option<f64>,
    pub tol_gap_abs: f64,
    pub tol_gap_rel: f64,
    pub tol_feas: f64,
    /// Accept clarabel's reduced-accuracy "AlmostSolved" instead of falling back.
    pub accept_almost_solved: bool,
    pub equilibrate: bool,
    /// clarabel's iterative refinement of each KKT solve (more accurate, slower).
    pub iterative_refinement: bool,
    pub verbose: bool,
    /// clarabel's KKT factorisation: "qdldl" (default), "auto", or "faer" (supernodal; needs
    /// mpc_core's `faer` cargo feature, which enables clarabel's `faer-sparse`).
    pub direct_solve_method: String,
    /// clarabel's static regularisation constant of the KKT diagonal (clarabel default 1e-8).
    pub static_regularization_constant: f64,
    /// Threads of the "faer" factorisation (0 = all cores). Default 1: the controller shares
    /// the machine and the KKT systems are small.
    pub max_threads: u32,
}

impl Default for SolverSettings {
    fn default() -> Self {
        Self {
            method: QpMethod::ActiveSet,
            clarabel_on_failure: true,
            active_set_max_iter: 2000,
            active_set_tol_feas: 1e-9,
            active_set_warm_start: true,
            max_iter: 100,
            time_limit_s: None,
            tol_gap_abs: 1e-8,
            tol_gap_rel: 1e-8,
            tol_feas: 1e-8,
            accept_almost_solved: false,
            equilibrate: true,
            iterative_refinement: false,
            verbose: false,
            direct_solve_method: "qdldl".into(),
            static_regularization_constant: 1e-8,
            max_threads: 1,
        }
    }
}

/// Settings of the linear MPC (paper eq. 7 plus the usual engineering options).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MpcSettings {
    /// Prediction horizon Np (steps).
    pub np: usize,
    /// Control horizon Nc (moves); inputs are held after Nc. 1 <= Nc <= Np.
    pub nc: usize,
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
    /// Prediction steps (1-based, within 1..=Np) that carry the output constraints; None = all.
    pub constraint_steps: Option<Vec<usize>>,
    /// Slack penalty rho_lin * s + rho_quad * s^2, one slack per zone (and bound side) shared by
    /// all constrained steps: the slack is the worst violation over the horizon.
    pub slack_linear: f64,
    pub slack_quadratic: f64,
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

impl Default for MpcSettings {
    fn default() -> Self {
        Self {
            np: 30,
            nc: 3,
            alpha: PerChannel::Scalar(1.0),
            beta: PerChannel::Scalar(1e-4),
            u_min: PerChannel::Scalar(0.0),
            u_max: PerChannel::Scalar(500.0),
            du_max: None,
            output_upper: true,
            t_over: PerChannel::Scalar(0.0),
            t_under: None,
            constraint_steps: None,
            slack_linear: 1e3,
            slack_quadratic: 1e3,
            screening: true,
            fallback: Fallback::HoldPrevious,
            solver: SolverSettings::default(),
        }
    }
}

impl MpcSettings {
    pub fn builder() -> MpcSettingsBuilder {
        MpcSettingsBuilder { s: MpcSettings::default() }
    }

    /// The reduced formulation for large banks (hundreds of heaters): one move (Nc = 1, inputs
    /// held over the horizon) and the output bound on the steps 1, 5, 10, 20 and Np only (those
    /// <= Np). The condensed QP then has nu move variables instead of 3 nu, so its dense Hessian
    /// is 9x smaller (the active-set method's factorisation 27x cheaper) and every dense output
    /// row costs a third. Its effect on closed-loop
    /// quality is measured by `examples/formulation_quality.rs` (figures in controller.rs).
    pub fn large_bank(np: usize) -> Result<Self, MpcError> {
        let mut steps: Vec<usize> = [1, 5, 10, 20, np].into_iter().filter(|&k| k >= 1 && k <= np).collect();
        steps.sort_unstable();
        steps.dedup();
        Self::builder().np(np).nc(1).constraint_steps(Some(steps)).build()
    }

    pub fn from_json(text: &str) -> Result<Self, MpcError> {
        let s: MpcSettings = serde_json::from_str(text)
            .map_err(|e| MpcError::InvalidValue(format!("MPC settings JSON: {e}")))?;
        s.validate()?;
        Ok(s)
    }

    pub fn to_json(&self) -> String {
        serde_json::to_string(self).unwrap_or_default()
    }

    /// Checks everything that does not depend on the model dimensions.
    pub fn validate(&self) -> Result<(), MpcError> {
        if self.np == 0 {
            return Err(MpcError::InvalidValue("settings.np = 0; the prediction horizon must be >= 1".into()));
        }
        if self.nc == 0 || self.nc > self.np {
            return Err(MpcError::InvalidValue(format!(
                "settings.nc = {}; the control horizon must satisfy 1 <= nc <= np = {}",
                self.nc, self.np
            )));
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
        let n = self.u_min.values().len().max(self.u_max.values().len());
        if self.u_min.values().len() > 1 && self.u_max.values().len() > 1 && self.u_min.values().len() != self.u_max.values().len() {
            return Err(MpcError::Dimension(format!(
                "settings.u_min has {} entries and settings.u_max has {}; they must agree",
                self.u_min.values().len(),
                self.u_max.values().len()
            )));
        }
        for i in 0..n {
            let (lo, hi) = (self.u_min.get(i.min(self.u_min.values().len() - 1)), self.u_max.get(i.min(self.u_max.values().len() - 1)));
            if lo > hi {
                return Err(MpcError::InvalidValue(format!(
                    "settings.u_min[{i}] = {lo} > settings.u_max[{i}] = {hi}; need u_min <= u_max"
                )));
            }
        }
        if let Some(steps) = &self.constraint_steps {
            if steps.is_empty() {
                return Err(MpcError::InvalidValue(
                    "settings.constraint_steps is empty; give None (all steps) or steps in 1..=np, or set output_upper = false".into(),
                ));
            }
            for (i, &k) in steps.iter().enumerate() {
                if k == 0 || k > self.np {
                    return Err(MpcError::InvalidValue(format!(
                        "settings.constraint_steps[{i}] = {k}; steps are 1-based and must lie in 1..={}",
                        self.np
                    )));
                }
                if i > 0 && k <= steps[i - 1] {
                    return Err(MpcError::InvalidValue(format!(
                        "settings.constraint_steps must be strictly increasing; entry {i} = {k} follows {}",
                        steps[i - 1]
                    )));
                }
            }
        }
        for (name, v) in [("slack_linear", self.slack_linear), ("slack_quadratic", self.slack_quadratic)] {
            if !v.is_finite() || v < 0.0 {
                return Err(MpcError::InvalidValue(format!("settings.{name} = {v}; must be a finite number >= 0")));
            }
        }
        let soft = self.output_upper || self.t_under.is_some();
        if soft && self.slack_linear == 0.0 && self.slack_quadratic == 0.0 {
            return Err(MpcError::InvalidValue(
                "settings.slack_linear and settings.slack_quadratic are both 0; at least one must be > 0 so the soft output bounds mean something".into(),
            ));
        }
        let sv = &self.solver;
        if sv.max_iter == 0 {
            return Err(MpcError::InvalidValue("settings.solver.max_iter = 0; must be >= 1".into()));
        }
        if sv.active_set_max_iter == 0 {
            return Err(MpcError::InvalidValue("settings.solver.active_set_max_iter = 0; must be >= 1".into()));
        }
        let at = sv.active_set_tol_feas;
        if !at.is_finite() || at <= 0.0 || at >= 1e-3 {
            return Err(MpcError::InvalidValue(format!(
                "settings.solver.active_set_tol_feas = {at}; must lie in (0, 1e-3)"
            )));
        }
        if let Some(t) = sv.time_limit_s {
            if t.is_nan() || t <= 0.0 {
                return Err(MpcError::InvalidValue(format!(
                    "settings.solver.time_limit_s = {t}; must be > 0 (None = no limit)"
                )));
            }
        }
        let methods: &[&str] = if cfg!(feature = "faer") { &["qdldl", "auto", "faer"] } else { &["qdldl", "auto"] };
        if !methods.contains(&sv.direct_solve_method.as_str()) {
            return Err(MpcError::InvalidValue(format!(
                "settings.solver.direct_solve_method = {:?}; allowed in this build: {methods:?}",
                sv.direct_solve_method
            )));
        }
        let reg = sv.static_regularization_constant;
        if !reg.is_finite() || reg < 0.0 || reg >= 1.0 {
            return Err(MpcError::InvalidValue(format!(
                "settings.solver.static_regularization_constant = {reg}; must lie in [0, 1)"
            )));
        }
        for (name, v) in [("tol_gap_abs", sv.tol_gap_abs), ("tol_gap_rel", sv.tol_gap_rel), ("tol_feas", sv.tol_feas)] {
            if !v.is_finite() || v <= 0.0 || v >= 1.0 {
                return Err(MpcError::InvalidValue(format!("settings.solver.{name} = {v}; must lie in (0, 1)")));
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
        Ok(())
    }

    /// Soft upper output bound of zone i: r_i + t_over_i.
    #[inline]
    pub fn output_upper_limit(&self, reference: &[f64], i: usize) -> f64 {
        reference[i] + self.t_over.get(i)
    }

    /// Soft lower output bound of zone i: r_i - t_under_i (r_i when there is no lower bound).
    #[inline]
    pub fn output_lower_limit(&self, reference: &[f64], i: usize) -> f64 {
        reference[i] - self.t_under.as_ref().map_or(0.0, |t| t.get(i))
    }

    /// The 1-based prediction steps carrying output constraints.
    pub fn constrained_steps(&self) -> Vec<usize> {
        match &self.constraint_steps {
            None => (1..=self.np).collect(),
            Some(s) => s.clone(),
        }
    }
}

/// Builder over `MpcSettings::default()`; `build` validates.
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
    pub fn constraint_steps(mut self, v: Option<Vec<usize>>) -> Self {
        self.s.constraint_steps = v;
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
