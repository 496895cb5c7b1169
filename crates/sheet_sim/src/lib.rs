//! sheet_sim: radiation/conduction/convection model of a thermoplastic sheet heated by an IR
//! heater bank (`docs/design.md`, physics), with an A35-like radiometric camera.
pub mod camera;
pub mod config;
pub mod error;
pub mod model;
pub mod optics;
pub mod steady;
pub mod viewfactor;

pub use camera::{rois_from_config, zone_means, Camera, Roi};
pub use config::PlantConfig;
pub use error::{Result, SimError};
pub use model::{EnergyLedger, Simulator};
