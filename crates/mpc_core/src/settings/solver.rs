//! `SolverSettings` (which QP solver, its limits and tolerances), `QpMethod` and `Fallback`.
use serde::{Deserialize, Serialize};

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
    /// Dense dual active-set (Goldfarb-Idnani, `active_set/`) on the QP written in the inputs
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
    /// Threads of the condensing (step responses, Phi'Q Phi) of a bank with at least
    /// `condense::PARALLEL_FROM_INPUTS` heaters (1, the default: the calling thread only). The
    /// split is by heaters (step responses) and column tiles (Phi'Q Phi), so every thread count
    /// gives the same bits. 2 pays only on a machine with a core to spare: on a shared, loaded
    /// one it costs wall and CPU time (benchmarks/RESULTS.md section 20 (e)).
    pub condense_threads: u32,
}

impl SolverSettings {
    /// The solver settings of `MpcSettings::criterion_bench()`: the defaults with clarabel's
    /// tolerances at 1e-8 (the defaults before the shipped 1e-6 became the default).
    pub fn criterion_bench() -> Self {
        Self { tol_gap_abs: 1e-8, tol_gap_rel: 1e-8, tol_feas: 1e-8, ..Self::default() }
    }
}

/// The shipped solver settings: the dense active-set method (clarabel on failure), clarabel at
/// tolerances 1e-6 and at most 100 iterations.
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
            tol_gap_abs: 1e-6,
            tol_gap_rel: 1e-6,
            tol_feas: 1e-6,
            accept_almost_solved: false,
            equilibrate: true,
            iterative_refinement: false,
            verbose: false,
            direct_solve_method: "qdldl".into(),
            static_regularization_constant: 1e-8,
            max_threads: 1,
            condense_threads: 1,
        }
    }
}
