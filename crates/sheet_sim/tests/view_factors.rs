//! Exact parallel-rectangle view factors against catalogue values, reciprocity and an
//! independent quadrature.
use proptest::prelude::*;
use sheet_sim::viewfactor::{parallel_rect, Rect};
use std::f64::consts::PI;

#[test]
fn catalogue_values() {
    let unit = Rect::new(0.0, 1.0, 0.0, 1.0);
    assert!((parallel_rect(&unit, &unit, 1.0) - 0.199824).abs() < 1e-6);
    let sq = Rect::new(0.0, 0.1, 0.0, 0.1);
    let f = parallel_rect(&sq, &sq, 0.05);
    assert!((f - 0.4153).abs() < 5e-5, "{f}");
}

/// Howell C-11: directly opposed identical rectangles a x b at distance c, closed form.
fn c11(a: f64, b: f64, c: f64) -> f64 {
    let (x, y) = (a / c, b / c);
    let (x2, y2) = (x * x, y * y);
    2.0 / (PI * x * y)
        * ((((1.0 + x2) * (1.0 + y2)) / (1.0 + x2 + y2)).sqrt().ln()
            + x * (1.0 + y2).sqrt() * (x / (1.0 + y2).sqrt()).atan()
            + y * (1.0 + x2).sqrt() * (y / (1.0 + x2).sqrt()).atan()
            - x * x.atan()
            - y * y.atan())
}

#[test]
fn directly_opposed_rectangles_match_c11() {
    for &(a, b, c) in &[(1.0, 1.0, 1.0), (0.245, 0.06, 0.15), (0.025, 0.025, 0.15), (2.0, 0.3, 0.05), (0.1, 0.1, 0.05)]
    {
        let r = Rect::new(0.3, 0.3 + a, -0.2, -0.2 + b);
        let f = parallel_rect(&r, &r, c);
        assert!((f - c11(a, b, c)).abs() < 1e-12, "{a} {b} {c}: {f} vs {}", c11(a, b, c));
    }
}

#[test]
fn heater_facing_a_very_large_plane_sees_almost_everything() {
    let heater = Rect::new(-0.1225, 0.1225, -0.03, 0.03);
    let plane = Rect::new(-200.0, 200.0, -200.0, 200.0);
    let f = parallel_rect(&heater, &plane, 0.15);
    // Missing fraction ~ z/(pi L) for a half-width L plane: 2.4e-4 here.
    assert!(f > 0.9995 && f <= 1.0 + 1e-9, "{f}");
}

/// Differential element at (x, y) to a parallel rectangle at distance z (the point-to-corner
/// formula, combined over the 4 corners): a different closed form from C-13.
fn point_to_rect(x: f64, y: f64, r: &Rect, z: f64) -> f64 {
    let corner = |a: f64, b: f64| {
        let sa = (a * a + z * z).sqrt();
        let sb = (b * b + z * z).sqrt();
        (a / sa * (b / sa).atan() + b / sb * (a / sb).atan()) / (2.0 * PI)
    };
    corner(r.x1 - x, r.y1 - y) - corner(r.x0 - x, r.y1 - y) - corner(r.x1 - x, r.y0 - y) + corner(r.x0 - x, r.y0 - y)
}

#[allow(clippy::excessive_precision)]
const GL8: [(f64, f64); 8] = [
    (-0.9602898564975363, 0.1012285362903763),
    (-0.7966664774136267, 0.2223810344533745),
    (-0.5255324099163290, 0.3137066458778873),
    (-0.1834346424956498, 0.3626837833783620),
    (0.1834346424956498, 0.3626837833783620),
    (0.5255324099163290, 0.3137066458778873),
    (0.7966664774136267, 0.2223810344533745),
    (0.9602898564975363, 0.1012285362903763),
];

/// Composite 8-point Gauss-Legendre over rectangle 1 of the point-to-rectangle factor.
fn quadrature(r1: &Rect, r2: &Rect, z: f64, panels: usize) -> f64 {
    let (hx, hy) = ((r1.x1 - r1.x0) / panels as f64, (r1.y1 - r1.y0) / panels as f64);
    let mut s = 0.0;
    for px in 0..panels {
        for py in 0..panels {
            let (cx, cy) = (r1.x0 + (px as f64 + 0.5) * hx, r1.y0 + (py as f64 + 0.5) * hy);
            for &(u, wu) in &GL8 {
                for &(v, wv) in &GL8 {
                    s += wu * wv * point_to_rect(cx + 0.5 * hx * u, cy + 0.5 * hy * v, r2, z);
                }
            }
        }
    }
    s * 0.25 / (panels * panels) as f64
}

/// Plain 4-D Gauss-Legendre of the kernel z^2 / (pi r^4): independent of both closed forms,
/// accurate for small elements far apart (the cancellation-prone case of C-13).
fn kernel_quadrature(r1: &Rect, r2: &Rect, z: f64) -> f64 {
    let map = |a: f64, b: f64, t: f64| 0.5 * (a + b) + 0.5 * (b - a) * t;
    let mut s = 0.0;
    for &(a, wa) in &GL8 {
        for &(b, wb) in &GL8 {
            let (x, y) = (map(r1.x0, r1.x1, a), map(r1.y0, r1.y1, b));
            for &(c, wc) in &GL8 {
                for &(d, wd) in &GL8 {
                    let (xi, eta) = (map(r2.x0, r2.x1, c), map(r2.y0, r2.y1, d));
                    let r2_ = (x - xi).powi(2) + (y - eta).powi(2) + z * z;
                    s += wa * wb * wc * wd * z * z / (PI * r2_ * r2_);
                }
            }
        }
    }
    s * r2.area() / 16.0
}

fn rect() -> impl Strategy<Value = Rect> {
    (-0.4..0.4f64, 0.02..0.3f64, -0.4..0.4f64, 0.02..0.3f64).prop_map(|(x, w, y, h)| Rect::new(x, x + w, y, y + h))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn reciprocity(r1 in rect(), r2 in rect(), z in 0.01..1.0f64) {
        let a = r1.area() * parallel_rect(&r1, &r2, z);
        let b = r2.area() * parallel_rect(&r2, &r1, z);
        prop_assert!((a - b).abs() <= 1e-12 * a.abs().max(1e-300) + 1e-15, "{a} vs {b}");
    }

    #[test]
    fn agrees_with_quadrature(r1 in rect(), r2 in rect(), z in 0.05..0.6f64) {
        let exact = parallel_rect(&r1, &r2, z);
        let quad = quadrature(&r1, &r2, z, 6);
        prop_assert!((exact - quad).abs() <= 1e-6 * exact, "exact {exact} quad {quad}");
    }

    #[test]
    fn small_far_elements_agree_with_kernel_quadrature(
        x in -0.5..0.5f64, y in -0.5..0.5f64, s1 in 0.005..0.03f64, s2 in 0.01..0.06f64, z in 0.1..0.6f64
    ) {
        let r1 = Rect::new(0.0, s1, 0.0, s1);
        let r2 = Rect::new(x, x + s2, y, y + 0.5 * s2);
        let exact = parallel_rect(&r1, &r2, z);
        let quad = kernel_quadrature(&r1, &r2, z);
        prop_assert!((exact - quad).abs() <= 1e-6 * exact, "exact {exact} quad {quad}");
    }
}
