//! mpc_core: condensed linear MPC on clarabel, and the NARX model the controller re-linearizes.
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
pub use settings::{Fallback, MpcSettings, PerChannel, SolverSettings};
pub use status::MpcStatus;
pub use clarabel;
pub use nalgebra;
