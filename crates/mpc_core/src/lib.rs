//! mpc_core: condensed linear MPC (dense active-set solver, clarabel as the interior-point
//! reference and fallback), and the NARX model the controller re-linearizes. The formulation is
//! described in `docs/design.md` (MPC formulation).
pub mod active_set;
pub mod condense;
pub mod controller;
pub mod error;
pub mod fault_chains;
pub mod model;
pub mod narx;
pub mod qp;
pub mod settings;
pub mod status;
/// Synthetic NARX-shaped models for tests, benches and examples: not production API. Enabled in
/// this crate's own tests, and by the non-default `testmodel` feature (the benches, examples and
/// integration tests get it through this crate's dev-dependency on itself).
#[cfg(any(test, feature = "testmodel"))]
pub mod testmodel;

pub use clarabel;
pub use controller::{output_disturbance, LinearMpc, MpcSolution};
pub use error::MpcError;
pub use model::StateSpace;
pub use nalgebra;
pub use qp::CondensedQp;
pub use settings::{
    reference_at, Circuit, ConstraintSteps, Fallback, MpcSettings, MpcSettingsBuilder, PerChannel, QpMethod,
    SolverSettings,
};
pub use status::MpcStatus;
