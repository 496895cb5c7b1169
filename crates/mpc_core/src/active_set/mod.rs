//! Dense dual active-set QP solver (Goldfarb & Idnani 1983, the method of quadprog and, in a
//! variant, of MATLAB's KWIK MPC solver) for small dense strictly convex QPs:
//!
//!   minimise 1/2 z'Hz + g'z   s.t.   A z <= b (general rows),   lb <= z <= ub (simple bounds).
//!
//! Why a second solver next to clarabel: the condensed MPC QP is dense (every output row touches
//! every move), so an interior-point method pays a dense factorisation per iteration, ~15 times.
//! The dual method starts at the unconstrained optimum and adds one violated constraint at a time
//! with O(n^2) rank-one updates, and only the constraints that end up active are ever touched.
//!
//! Algebra: H = L L', J = L^-T Q and R upper triangular with J' N = [R; 0] for the active
//! normals N (constraints written n_i'z >= c_i, i.e. n_i = -a_i, c_i = -b_i). Adding or dropping
//! a constraint updates J and R with Givens rotations; the step directions are
//! primal J2 d2 and dual R^-1 d1 with d = J' n_p.
//!
//! Pricing: bounds are checked every iteration (O(n)); general rows are checked only in a
//! candidate subset, and all rows once the subset is satisfied (violated rows join the subset).
//! The subset persists between solves of the same size, so a controller that solves similar
//! QPs each step rarely scans all rows more than once or twice.
//!
//! Files by role: `types.rs` (problem data, constraints, settings, status), `factorization.rs`
//! (Cholesky and Givens updates of the factors), `dual.rs` (the Goldfarb-Idnani iteration,
//! warm start, pricing) and `bound_fixing.rs` (the outer solver that fixes variables at their
//! bounds).
mod bound_fixing;
mod dual;
mod factorization;
mod types;

pub use bound_fixing::BoundFixingSolver;
pub use dual::ActiveSetSolver;
pub use types::{ActiveSetSettings, ActiveSetStatus, Constraint, DenseQp};

#[cfg(test)]
mod tests;
