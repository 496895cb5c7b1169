"""Model predictive control: the linear MPC on the Rust core and the NARX-MPC controller built on it."""
