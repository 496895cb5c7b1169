//! Geometry derived from the configuration: the element grid, the heater faces and the sag
//! shape.
use std::f64::consts::PI;

use crate::config::PlantConfig;
use crate::viewfactor::Rect;

/// Fixed geometry derived from the config.
#[derive(Debug, Clone)]
pub struct Geometry {
    pub nx: usize,
    pub ny: usize,
    pub dx: f64,
    pub dy: f64,
    pub heaters: Vec<Rect>,
    /// sin(pi x/Lx) sin(pi y/Ly) at element centres: the sag shape.
    pub sag_shape: Vec<f64>,
}

impl Geometry {
    pub fn new(cfg: &PlantConfig) -> Self {
        let s = &cfg.sheet;
        let h = &cfg.heaters;
        let (dx, dy) = (s.length_x_m / s.nx as f64, s.width_y_m / s.ny as f64);
        let mut heaters = Vec::with_capacity(cfg.n_heaters());
        for r in 0..h.rows {
            for c in 0..h.cols {
                let cx = 0.5 * s.length_x_m + h.offset_x_m + (c as f64 - 0.5 * (h.cols as f64 - 1.0)) * h.pitch_x_m;
                let cy = 0.5 * s.width_y_m + h.offset_y_m + (r as f64 - 0.5 * (h.rows as f64 - 1.0)) * h.pitch_y_m;
                heaters.push(Rect::new(
                    cx - 0.5 * h.face_x_m,
                    cx + 0.5 * h.face_x_m,
                    cy - 0.5 * h.face_y_m,
                    cy + 0.5 * h.face_y_m,
                ));
            }
        }
        let mut sag_shape = Vec::with_capacity(s.nx * s.ny);
        for iy in 0..s.ny {
            for ix in 0..s.nx {
                let x = (ix as f64 + 0.5) * dx;
                let y = (iy as f64 + 0.5) * dy;
                sag_shape.push((PI * x / s.length_x_m).sin() * (PI * y / s.width_y_m).sin());
            }
        }
        Geometry { nx: s.nx, ny: s.ny, dx, dy, heaters, sag_shape }
    }

    pub fn element(&self, i: usize) -> Rect {
        let (ix, iy) = (i % self.nx, i / self.nx);
        Rect::new(ix as f64 * self.dx, (ix + 1) as f64 * self.dx, iy as f64 * self.dy, (iy + 1) as f64 * self.dy)
    }
}
