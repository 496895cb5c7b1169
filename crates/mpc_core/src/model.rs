//! Discrete linear state-space models with affine terms (models linearized away from equilibrium).
use nalgebra::{DMatrix, DVector};

use crate::error::MpcError;

/// x+ = A x + B u + e,  y = C x + D u + f.
#[derive(Debug, Clone, PartialEq)]
pub struct StateSpace {
    pub a: DMatrix<f64>,
    pub b: DMatrix<f64>,
    pub c: DMatrix<f64>,
    pub d: DMatrix<f64>,
    pub e: DVector<f64>,
    pub f: DVector<f64>,
}

impl StateSpace {
    /// Checks every dimension and that no entry is NaN or infinite.
    pub fn new(
        a: DMatrix<f64>,
        b: DMatrix<f64>,
        c: DMatrix<f64>,
        d: DMatrix<f64>,
        e: DVector<f64>,
        f: DVector<f64>,
    ) -> Result<Self, MpcError> {
        let nx = a.nrows();
        let nu = b.ncols();
        let ny = c.nrows();
        let checks: [(&str, (usize, usize), (usize, usize)); 6] = [
            ("A", a.shape(), (nx, nx)),
            ("B", b.shape(), (nx, nu)),
            ("C", c.shape(), (ny, nx)),
            ("D", d.shape(), (ny, nu)),
            ("e", e.shape(), (nx, 1)),
            ("f", f.shape(), (ny, 1)),
        ];
        for (name, got, want) in checks {
            if got != want {
                return Err(MpcError::Dimension(format!(
                    "model matrix {name} has shape {got:?}, expected {want:?} (nx={nx}, nu={nu}, ny={ny})"
                )));
            }
        }
        for (name, m) in [("A", &a), ("B", &b), ("C", &c), ("D", &d)] {
            crate::error::check_finite(name, m.as_slice())?;
        }
        crate::error::check_finite("e", e.as_slice())?;
        crate::error::check_finite("f", f.as_slice())?;
        Ok(Self { a, b, c, d, e, f })
    }

    pub fn nx(&self) -> usize {
        self.a.nrows()
    }
    pub fn nu(&self) -> usize {
        self.b.ncols()
    }
    pub fn ny(&self) -> usize {
        self.c.nrows()
    }
}
