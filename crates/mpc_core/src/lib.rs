//! mpc_core: condensed linear MPC on clarabel, and the NARX model the controller re-linearizes.
pub mod error;
pub mod model;
pub mod narx;

pub use error::MpcError;
pub use model::StateSpace;
pub use clarabel;
pub use nalgebra;
