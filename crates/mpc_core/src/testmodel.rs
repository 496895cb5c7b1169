//! A stable, coupled thermal model in the NARX shape, for tests and benchmarks.
//!
//! Zones on a rows x cols grid (heater z above zone z). Each zone is second order
//! (poles 0.97 and 0.5 at 6 s); all zones couple through the outputs and the inputs with a
//! weight exp(-(d^2 - 1)) of their grid distance d (1 for neighbours), as the heater bank's
//! overlapping view factors do. The Jacobian J is dense, like a linearized wavelet network. Regressor state
//! X_t = [y_{t-1}, y_{t-2}, u_{t-1}, u_{t-2}] (2 output lags, 2 input lags):
//!   X_{t+1} = A X_t + B u_t + e,  y_t = C X_t + f,  C = J = [A1 A2 B1 B2].
use nalgebra::{DMatrix, DVector};

use crate::model::StateSpace;

/// Coupling weights exp(-(d^2 - 1)) between distinct zones of a rows x cols layout (zone index
/// = cols*row + col), zero on the diagonal.
fn adjacency(rows: usize, cols: usize) -> DMatrix<f64> {
    let n = rows * cols;
    DMatrix::from_fn(n, n, |i, j| {
        if i == j {
            return 0.0;
        }
        let (ri, ci) = ((i / cols) as f64, (i % cols) as f64);
        let (rj, cj) = ((j / cols) as f64, (j % cols) as f64);
        let d2 = (ri - rj).powi(2) + (ci - cj).powi(2);
        (-(d2 - 1.0)).exp()
    })
}

/// The NARX-shaped model for a rows x cols bank (15 heaters: rows = 5, cols = 3); `t_amb` in C.
/// `skew` in [0, 1) perturbs the gains deterministically (a re-linearization at another point).
pub fn narx_thermal(rows: usize, cols: usize, t_amb: f64, skew: f64) -> StateSpace {
    let n = rows * cols;
    let adj = adjacency(rows, cols);
    let deg = DVector::from_fn(n, |i, _| adj.row(i).sum());
    let (p1, p2) = (0.97, 0.5);
    let kappa = 0.01;
    // Output coupling: a1 I - kappa * Laplacian keeps each row's sum at a1, so stability holds.
    let mut a1 = DMatrix::<f64>::identity(n, n) * (p1 + p2);
    for i in 0..n {
        a1[(i, i)] -= kappa * deg[i];
        for j in 0..n {
            a1[(i, j)] += kappa * adj[(i, j)];
        }
    }
    let a2 = DMatrix::<f64>::identity(n, n) * (-p1 * p2);
    // Steady gain about 0.5 C/W own heater, 0.15 C/W per direct neighbour.
    let g = 0.5 * (1.0 - (p1 + p2) + p1 * p2) / 1.5;
    let mut b1 = DMatrix::<f64>::zeros(n, n);
    for i in 0..n {
        let w = 1.0 + skew * (((i * 7919) % 13) as f64 / 13.0 - 0.5);
        b1[(i, i)] = g * w;
        for j in 0..n {
            if j != i {
                b1[(i, j)] = 0.3 * g * w * adj[(i, j)];
            }
        }
    }
    let b2 = &b1 * 0.5;
    let leak = 1.0 - (p1 + p2) + p1 * p2;
    let c0 = DVector::from_element(n, leak * t_amb);

    let nx = 4 * n;
    let mut j = DMatrix::<f64>::zeros(n, nx);
    j.view_mut((0, 0), (n, n)).copy_from(&a1);
    j.view_mut((0, n), (n, n)).copy_from(&a2);
    j.view_mut((0, 2 * n), (n, n)).copy_from(&b1);
    j.view_mut((0, 3 * n), (n, n)).copy_from(&b2);
    let mut a = DMatrix::<f64>::zeros(nx, nx);
    a.view_mut((0, 0), (n, nx)).copy_from(&j);
    a.view_mut((n, 0), (n, n)).fill_with_identity();
    a.view_mut((3 * n, 2 * n), (n, n)).fill_with_identity();
    let mut b = DMatrix::<f64>::zeros(nx, n);
    b.view_mut((2 * n, 0), (n, n)).fill_with_identity();
    let mut e = DVector::<f64>::zeros(nx);
    e.rows_mut(0, n).copy_from(&c0);
    StateSpace::new(a, b, j, DMatrix::zeros(n, n), e, c0).expect("well-formed by construction")
}

/// Regressor state of a plant sitting at output temperature `y` (C) with inputs `u` (W).
pub fn narx_state(y: &[f64], u: &[f64]) -> Vec<f64> {
    let mut x = Vec::with_capacity(2 * y.len() + 2 * u.len());
    x.extend_from_slice(y);
    x.extend_from_slice(y);
    x.extend_from_slice(u);
    x.extend_from_slice(u);
    x
}
