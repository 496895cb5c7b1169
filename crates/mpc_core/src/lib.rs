//! mpc_core: condensed linear MPC (dense active-set solver, clarabel as the interior-point
//! reference and fallback), and the NARX model the controller re-linearizes.
pub mod active_set;
pub mod condense;
pub mod controller;
pub mod error;
pub mod model;
pub mod narx;
pub mod qp;
pub mod settings;
pub mod status;
pub mod testmodel;

pub use error::MpcError;
pub use controller::{output_disturbance, LinearMpc, MpcSolution};
pub use model::StateSpace;
pub use qp::CondensedQp;
pub use settings::{Fallback, MpcSettings, PerChannel, QpMethod, SolverSettings};
pub use status::MpcStatus;
pub use clarabel;
pub use nalgebra;
