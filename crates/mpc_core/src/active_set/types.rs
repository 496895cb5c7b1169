//! The active-set solver's data: the problem (`DenseQp`), a constraint reference, the settings
//! and how a solve ended.
use nalgebra::{DMatrix, DVector};

/// How a solve ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ActiveSetStatus {
    /// Every constraint holds to `tol_feas` and the multipliers are nonnegative.
    Solved,
    /// `max_iter` add/drop steps were not enough (cycling on degenerate data, or a huge problem).
    MaxIterations,
    /// H is not positive definite (Cholesky failed): the method needs a strictly convex QP.
    NotStrictlyConvex,
    /// A violated constraint cannot be satisfied together with the active ones.
    Infeasible,
    /// Non-finite data or an intermediate NaN.
    NumericalError,
    /// Not solved yet.
    #[default]
    Unsolved,
}

/// Limits and tolerances.
#[derive(Debug, Clone, PartialEq)]
pub struct ActiveSetSettings {
    /// Add and drop steps per solve.
    pub max_iter: usize,
    /// A constraint counts as violated when it misses by more than tol_feas * (1 + |rhs|).
    pub tol_feas: f64,
    /// Start from the previous solve's active set (same sizes): consecutive MPC QPs are close,
    /// so most of the active set carries over and few add/drop steps remain.
    pub warm_start: bool,
}

impl Default for ActiveSetSettings {
    fn default() -> Self {
        Self { max_iter: 2000, tol_feas: 1e-9, warm_start: true }
    }
}

/// Problem data, updated in place between solves. `at` holds A transposed (column i is row i
/// of A) so every constraint normal is contiguous. Infinite bounds are allowed.
#[derive(Debug, Clone, Default)]
pub struct DenseQp {
    pub h: DMatrix<f64>,
    pub g: DVector<f64>,
    pub at: DMatrix<f64>,
    pub b: DVector<f64>,
    pub lb: DVector<f64>,
    pub ub: DVector<f64>,
}

impl DenseQp {
    /// Sizes the buffers for n variables and m general rows (data zeroed only on a size change;
    /// bounds then default to free).
    pub fn resize(&mut self, n: usize, m: usize) {
        if self.h.shape() != (n, n) {
            self.h = DMatrix::zeros(n, n);
            self.g = DVector::zeros(n);
            self.lb = DVector::from_element(n, f64::NEG_INFINITY);
            self.ub = DVector::from_element(n, f64::INFINITY);
        }
        if self.at.shape() != (n, m) {
            self.at = DMatrix::zeros(n, m);
            self.b = DVector::zeros(m);
        }
    }
    pub fn n(&self) -> usize {
        self.h.nrows()
    }
    pub fn m(&self) -> usize {
        self.at.ncols()
    }
    /// NumericalError for non-finite data (NaN bounds), Infeasible for lb > ub or a bound no
    /// finite value meets (lb = +inf, ub = -inf).
    pub fn check(&self) -> Result<(), ActiveSetStatus> {
        // on slices: nalgebra's element iterators are several times slower (large banks)
        let finite =
            [self.h.as_slice(), self.g.as_slice(), self.at.as_slice(), self.b.as_slice()].iter().all(|s| all_finite(s))
                && self.lb.as_slice().iter().chain(self.ub.as_slice()).all(|v| !v.is_nan());
        if !finite {
            return Err(ActiveSetStatus::NumericalError);
        }
        let inconsistent = (0..self.n())
            .any(|i| self.lb[i] > self.ub[i] || self.lb[i] == f64::INFINITY || self.ub[i] == f64::NEG_INFINITY);
        if inconsistent {
            return Err(ActiveSetStatus::Infeasible);
        }
        Ok(())
    }

    /// Objective 1/2 z'Hz + g'z.
    pub fn objective(&self, z: &DVector<f64>) -> f64 {
        0.5 * z.dot(&(&self.h * z)) + self.g.dot(z)
    }
}

/// True when every value is finite: v * 0 is 0 for a finite v and NaN for an infinite or NaN
/// one, so the sum of v * 0 is 0 exactly when all are finite. Branch-free, so it vectorises
/// (`all(is_finite)` took 0.7-0.9 ms a solve on the 240-heater QP).
pub(crate) fn all_finite(v: &[f64]) -> bool {
    let mut acc = [0.0f64; 8];
    let mut chunks = v.chunks_exact(8);
    for c in &mut chunks {
        for (a, x) in acc.iter_mut().zip(c) {
            *a += x * 0.0;
        }
    }
    let tail: f64 = chunks.remainder().iter().map(|x| x * 0.0).sum();
    acc.iter().sum::<f64>() + tail == 0.0
}

/// A constraint: general row i, or a bound of variable i.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Constraint {
    Row(usize),
    Lower(usize),
    Upper(usize),
}
