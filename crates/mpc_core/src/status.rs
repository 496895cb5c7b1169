//! Outcome of one controller step: an explicit status for every way a solve can end.
use clarabel::solver::SolverStatus;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum MpcStatus {
    /// Optimal to the requested tolerances.
    Solved,
    /// clarabel's reduced-accuracy solution (used only if `accept_almost_solved`, else fallback).
    AlmostSolved,
    MaxIterations,
    MaxTime,
    NumericalError,
    InsufficientProgress,
    /// Cannot happen with soft output bounds and consistent input bounds; reported, not hidden.
    PrimalInfeasible,
    DualInfeasible,
    /// clarabel refused the problem data (setup or data update error).
    #[default]
    SolverSetupFailed,
    /// The solver reported success but returned NaN/inf.
    NonFiniteSolution,
}

impl MpcStatus {
    pub fn from_clarabel(s: SolverStatus) -> Self {
        match s {
            SolverStatus::Solved => MpcStatus::Solved,
            SolverStatus::AlmostSolved => MpcStatus::AlmostSolved,
            SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => MpcStatus::PrimalInfeasible,
            SolverStatus::DualInfeasible | SolverStatus::AlmostDualInfeasible => MpcStatus::DualInfeasible,
            SolverStatus::MaxIterations => MpcStatus::MaxIterations,
            SolverStatus::MaxTime => MpcStatus::MaxTime,
            SolverStatus::InsufficientProgress => MpcStatus::InsufficientProgress,
            SolverStatus::NumericalError | SolverStatus::Unsolved | SolverStatus::CallbackTerminated => {
                MpcStatus::NumericalError
            }
        }
    }

    /// Stable snake_case name (used by the Python bindings).
    pub fn as_str(&self) -> &'static str {
        match self {
            MpcStatus::Solved => "solved",
            MpcStatus::AlmostSolved => "almost_solved",
            MpcStatus::MaxIterations => "max_iterations",
            MpcStatus::MaxTime => "max_time",
            MpcStatus::NumericalError => "numerical_error",
            MpcStatus::InsufficientProgress => "insufficient_progress",
            MpcStatus::PrimalInfeasible => "primal_infeasible",
            MpcStatus::DualInfeasible => "dual_infeasible",
            MpcStatus::SolverSetupFailed => "solver_setup_failed",
            MpcStatus::NonFiniteSolution => "non_finite_solution",
        }
    }
}

impl std::fmt::Display for MpcStatus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}
