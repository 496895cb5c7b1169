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
        let m = Self { a, b, c, d, e, f };
        m.validate()?;
        Ok(m)
    }

    /// Re-checks dimensions and finiteness (the fields are public, so a model may be edited).
    pub fn validate(&self) -> Result<(), MpcError> {
        let nx = self.a.nrows();
        let nu = self.b.ncols();
        let ny = self.c.nrows();
        type Shape = (usize, usize);
        let checks: [(&str, Shape, Shape); 6] = [
            ("A", self.a.shape(), (nx, nx)),
            ("B", self.b.shape(), (nx, nu)),
            ("C", self.c.shape(), (ny, nx)),
            ("D", self.d.shape(), (ny, nu)),
            ("e", self.e.shape(), (nx, 1)),
            ("f", self.f.shape(), (ny, 1)),
        ];
        for (name, got, want) in checks {
            if got != want {
                return Err(MpcError::dimension(
                    format!("model matrix {name}"),
                    format!("shape {got:?}"),
                    format!("{want:?} (nx={nx}, nu={nu}, ny={ny})"),
                ));
            }
        }
        for (name, m) in [("A", &self.a), ("B", &self.b), ("C", &self.c), ("D", &self.d)] {
            // on the slice: nalgebra's element iterator is several times slower (large banks)
            if let Some(p) = m.as_slice().iter().position(|v| !v.is_finite()) {
                let (i, j) = (p % m.nrows(), p / m.nrows());
                return Err(MpcError::NotFinite { what: format!("model matrix {name}[{i}, {j}]"), value: m[(i, j)] });
            }
        }
        crate::error::check_finite("e", self.e.as_slice())?;
        crate::error::check_finite("f", self.f.as_slice())?;
        Ok(())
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
