//! Convection that varies over the sheet: stronger near the edges (the boundary layers start
//! there) and in a draught blowing across the sheet from one side.
use super::geometry::Geometry;
use crate::config::PlantConfig;

/// Per-element convective conductance h_i A_i (W/K), both faces, row-major like the sheet.
///
/// Edge enhancement: (h_top + h_bot) (1 + edge_gain exp(-d_i / edge_length)), d_i the distance
/// of the element centre to the nearest sheet edge. Draught: the local laminar flat-plate
/// coefficient h(x) = 0.332 k Pr^(1/3) sqrt(u / (nu x)) (Incropera, eq. 7.23 with Nu_x =
/// 0.332 Re_x^(1/2) Pr^(1/3)), x measured from the windward edge x = 0, averaged over the element
/// exactly (mean of x^(-1/2) over [x0, x1] is 2 (sqrt x1 - sqrt x0) / (x1 - x0)), on both faces.
/// With the defaults (gain 0, u = 0) every entry is exactly (h_top + h_bot) A_i.
pub fn conductances(cfg: &PlantConfig, geo: &Geometry) -> Vec<f64> {
    let a_i = geo.dx * geo.dy;
    let e = &cfg.environment;
    let v = &cfg.convection;
    let h_a = (e.h_top_w_m2k + e.h_bot_w_m2k) * a_i;
    let (lx, ly) = (cfg.sheet.length_x_m, cfg.sheet.width_y_m);
    let k_draught =
        0.332 * v.air_conductivity_w_mk * v.air_prandtl.cbrt() * (v.draught_speed_m_s / v.air_viscosity_m2_s).sqrt();
    let mut out = Vec::with_capacity(geo.nx * geo.ny);
    for iy in 0..geo.ny {
        for ix in 0..geo.nx {
            let mut h = h_a;
            if v.edge_gain > 0.0 {
                let (x, y) = ((ix as f64 + 0.5) * geo.dx, (iy as f64 + 0.5) * geo.dy);
                let d = x.min(lx - x).min(y).min(ly - y);
                h *= 1.0 + v.edge_gain * (-d / v.edge_length_m).exp();
            }
            if v.draught_speed_m_s > 0.0 {
                let (x0, x1) = (ix as f64 * geo.dx, (ix + 1) as f64 * geo.dx);
                let mean_inv_sqrt = 2.0 * (x1.sqrt() - x0.sqrt()) / (x1 - x0);
                h += 2.0 * k_draught * mean_inv_sqrt * a_i;
            }
            out.push(h);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_uniform_coefficient_exactly() {
        let cfg = PlantConfig::default();
        let geo = Geometry::new(&cfg);
        let h = conductances(&cfg, &geo);
        let want = (cfg.environment.h_top_w_m2k + cfg.environment.h_bot_w_m2k) * geo.dx * geo.dy;
        assert!(h.iter().all(|&v| v.to_bits() == want.to_bits()));
    }

    /// The draught's total over a row equals the plate-average coefficient
    /// h_L = 0.664 k Pr^(1/3) Re_L^(1/2) / L (Incropera eq. 7.30) times the row area, both faces.
    #[test]
    fn draught_row_total_is_the_average_plate_coefficient() {
        let mut cfg = PlantConfig::default();
        cfg.environment.h_top_w_m2k = 0.0;
        cfg.environment.h_bot_w_m2k = 0.0;
        cfg.convection.draught_speed_m_s = 0.5;
        let geo = Geometry::new(&cfg);
        let h = conductances(&cfg, &geo);
        let v = &cfg.convection;
        let l = cfg.sheet.length_x_m;
        let re = v.draught_speed_m_s * l / v.air_viscosity_m2_s;
        let h_l = 0.664 * v.air_conductivity_w_mk * v.air_prandtl.cbrt() * re.sqrt() / l;
        let row: f64 = h[..geo.nx].iter().sum();
        let want = 2.0 * h_l * l * geo.dy;
        assert!((row - want).abs() < 1e-12 * want, "{row} vs {want}");
        // Windward elements lose more than leeward ones.
        assert!(h[0] > 3.0 * h[geo.nx - 1]);
    }
}
