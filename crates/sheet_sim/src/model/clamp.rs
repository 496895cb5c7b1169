//! The clamp frame: the sheet's edge strip touches a frame through a contact conductance; the
//! frame is one lumped mass that loses heat to ambient and warms slowly.
use super::geometry::Geometry;
use crate::config::PlantConfig;

/// Per-element conductance to the frame (W/K): h_c times the element's area inside the contact
/// strip of width w along the four edges. Zero everywhere when the clamp is disabled.
pub fn conductances(cfg: &PlantConfig, geo: &Geometry) -> Vec<f64> {
    let k = &cfg.clamp;
    let n = geo.nx * geo.ny;
    if !k.enabled {
        return vec![0.0; n];
    }
    let (lx, ly) = (cfg.sheet.length_x_m, cfg.sheet.width_y_m);
    let w = k.contact_width_m;
    // Length of [a, b] outside the interior (w, L - w): the part lying in the strip.
    let strip = |a: f64, b: f64, l: f64| (b.min(w) - a).max(0.0) + (b - a.max(l - w)).max(0.0);
    let mut out = Vec::with_capacity(n);
    for iy in 0..geo.ny {
        for ix in 0..geo.nx {
            let (x0, x1) = (ix as f64 * geo.dx, (ix + 1) as f64 * geo.dx);
            let (y0, y1) = (iy as f64 * geo.dy, (iy + 1) as f64 * geo.dy);
            let in_x = strip(x0, x1, lx).min(x1 - x0);
            let in_y = strip(y0, y1, ly).min(y1 - y0);
            // Area of the element inside the frame's strip (union of the x and y strips).
            let area = in_x * (y1 - y0) + in_y * (x1 - x0) - in_x * in_y;
            out.push(k.contact_conductance_w_m2k * area);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The strip's total area is L_x L_y - (L_x - 2w)(L_y - 2w), whatever the grid.
    #[test]
    fn contact_area_is_the_strip_area() {
        for (nx, ny, w) in [(30, 20, 0.02), (7, 5, 0.03), (30, 20, 0.0125)] {
            let mut cfg = PlantConfig::default();
            cfg.sheet.nx = nx;
            cfg.sheet.ny = ny;
            cfg.zones.cols = 1;
            cfg.zones.rows = 1;
            cfg.clamp.enabled = true;
            cfg.clamp.contact_width_m = w;
            cfg.clamp.contact_conductance_w_m2k = 1.0;
            let g: f64 = conductances(&cfg, &Geometry::new(&cfg)).iter().sum();
            let (lx, ly) = (cfg.sheet.length_x_m, cfg.sheet.width_y_m);
            let want = lx * ly - (lx - 2.0 * w) * (ly - 2.0 * w);
            assert!((g - want).abs() < 1e-12, "{nx}x{ny} w={w}: {g} vs {want}");
        }
    }
}
