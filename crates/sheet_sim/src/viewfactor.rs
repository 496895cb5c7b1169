//! Exact view factors between parallel, directly opposed-plane rectangles (Howell C-13,
//! Gross/Spindler/Hahne). Large terms cancel in the 16-term sum, so everything is f64 and the
//! coordinates are shifted relative to rectangle 1 before summing.
use std::f64::consts::PI;

/// Axis-aligned rectangle [x0, x1] x [y0, y1] in its plane.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rect {
    pub x0: f64,
    pub x1: f64,
    pub y0: f64,
    pub y1: f64,
}

impl Rect {
    pub fn new(x0: f64, x1: f64, y0: f64, y1: f64) -> Self {
        Rect { x0, x1, y0, y1 }
    }
    pub fn area(&self) -> f64 {
        (self.x1 - self.x0) * (self.y1 - self.y0)
    }
}

/// Primitive G(u, v, z) of C-13 (without the 1/(2 pi) factor, applied once by the caller).
#[inline]
pub fn g_term(u: f64, v: f64, z2: f64) -> f64 {
    let su = (u * u + z2).sqrt();
    let sv = (v * v + z2).sqrt();
    let mut g = 0.0;
    // v*su*atan(v/su) -> 0 as v -> 0; su > 0 whenever z > 0.
    if v != 0.0 {
        g += v * su * (v / su).atan();
    }
    if u != 0.0 {
        g += u * sv * (u / sv).atan();
    }
    let r2 = u * u + v * v + z2;
    g - 0.5 * z2 * r2.ln()
}

/// F_{1->2}: fraction of the diffuse radiation leaving rectangle 1 that reaches rectangle 2,
/// the two lying in parallel planes a distance `z` > 0 apart.
pub fn parallel_rect(r1: &Rect, r2: &Rect, z: f64) -> f64 {
    let z2 = z * z;
    let xs = [r1.x0, r1.x1];
    let ys = [r1.y0, r1.y1];
    let xis = [r2.x0, r2.x1];
    let etas = [r2.y0, r2.y1];
    let mut s = 0.0;
    for (i, &x) in xs.iter().enumerate() {
        for (l, &xi) in xis.iter().enumerate() {
            let u = x - xi;
            for (j, &y) in ys.iter().enumerate() {
                for (k, &eta) in etas.iter().enumerate() {
                    let sign = if (i + j + k + l) % 2 == 0 { 1.0 } else { -1.0 };
                    s += sign * g_term(u, y - eta, z2);
                }
            }
        }
    }
    s / (2.0 * PI * r1.area())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unit_squares_one_apart() {
        let r = Rect::new(0.0, 1.0, 0.0, 1.0);
        assert!((parallel_rect(&r, &r, 1.0) - 0.199824).abs() < 1e-6);
    }
}
