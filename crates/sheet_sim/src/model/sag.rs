//! Sag: the amplitude s(T_mean) and the Chebyshev table of view factors in the local gap.
use std::f64::consts::PI;

use super::coupling::{SparseLayout, SparseRaw};
use super::geometry::Geometry;
use crate::config::PlantConfig;
use crate::viewfactor::parallel_rect;

/// Sag amplitude s(T_mean) in m.
pub fn sag_amplitude(cfg: &PlantConfig, t_mean_c: f64) -> f64 {
    let g = &cfg.sag;
    if !g.enabled || t_mean_c <= g.glass_transition_c {
        0.0
    } else {
        g.max_m * (1.0 - (-(t_mean_c - g.glass_transition_c) / g.softening_scale_k).exp())
    }
}

/// Chebyshev interpolant in the local gap of every F_{i->h} over [d, d + sag.max_m]. F is
/// analytic in z with its nearest singularities at z = +-i u (u an edge offset), so the
/// Bernstein-ellipse ratio is >= (d + s/2)/(s/2) and degree SAG_CHEB_DEGREE is exact to
/// ~1e-14 (tested against C-13) at a fraction of the cost.
pub const SAG_CHEB_DEGREE: usize = 10;

#[derive(Debug, Clone)]
pub struct SagTable {
    z0: f64,
    z1: f64,
    /// [k][heater][element]
    coef: Vec<f64>,
}

impl SagTable {
    pub fn new(cfg: &PlantConfig, geo: &Geometry) -> Self {
        let n = cfg.n_elements();
        let nh = cfg.n_heaters();
        let m = SAG_CHEB_DEGREE + 1;
        let (z0, z1) = (cfg.heaters.gap_m, cfg.heaters.gap_m + cfg.sag.max_m);
        let nodes: Vec<f64> = (0..m).map(|j| (PI * (j as f64 + 0.5) / m as f64).cos()).collect();
        let mut coef = vec![0.0; m * nh * n];
        let mut vals = vec![0.0; m];
        for i in 0..n {
            let e = geo.element(i);
            for (h, hr) in geo.heaters.iter().enumerate() {
                for (v, &x) in vals.iter_mut().zip(&nodes) {
                    *v = parallel_rect(&e, hr, 0.5 * (z0 + z1) + 0.5 * (z1 - z0) * x);
                }
                for k in 0..m {
                    let mut c = 0.0;
                    for (j, v) in vals.iter().enumerate() {
                        c += v * (PI * k as f64 * (j as f64 + 0.5) / m as f64).cos();
                    }
                    coef[(k * nh + h) * n + i] = c * if k == 0 { 1.0 } else { 2.0 } / m as f64;
                }
            }
        }
        SagTable { z0, z1, coef }
    }

    /// Heater-major view factors at gaps d + s * shape_i.
    #[inline(always)]
    pub fn eval(&self, geo: &Geometry, s: f64, nh: usize, f: &mut Vec<f64>) {
        let n = geo.sag_shape.len();
        let m = SAG_CHEB_DEGREE + 1;
        // T_k(x_i) for every element, k-major.
        let mut tk = vec![0.0; m * n];
        for (i, &sh) in geo.sag_shape.iter().enumerate() {
            let z = self.z0 + s * sh;
            let x = ((2.0 * z - self.z0 - self.z1) / (self.z1 - self.z0)).clamp(-1.0, 1.0);
            tk[i] = 1.0;
            tk[n + i] = x;
        }
        // T_k = 2 x T_{k-1} - T_{k-2}, with x = T_1.
        for k in 2..m {
            let (lo, hi) = tk.split_at_mut(k * n);
            let (a, b, x) = (&lo[(k - 2) * n..(k - 1) * n], &lo[(k - 1) * n..], &lo[n..2 * n]);
            for (((t, &pp), &p), &xv) in hi[..n].iter_mut().zip(a).zip(b).zip(x) {
                *t = 2.0 * xv * p - pp;
            }
        }
        f.clear();
        f.resize(n * nh, 0.0);
        for k in 0..m {
            let t = &tk[k * n..(k + 1) * n];
            for h in 0..nh {
                let c = &self.coef[(k * nh + h) * n..(k * nh + h + 1) * n];
                for ((fv, &cv), &tv) in f[h * n..(h + 1) * n].iter_mut().zip(c).zip(t) {
                    *fv += cv * tv;
                }
            }
        }
    }
}

/// The sparse coupling's sag table: every array of [`SparseRaw`] (near view factors, per-element
/// sums, far tails, tile totals) as a Chebyshev interpolant in the sag amplitude s over
/// [0, sag.max_m]. Each is analytic in s (a gap d + s shape_i with shape_i in [0, 1]), so the
/// same degree as the dense table's is exact to rounding (tested against the exact sums).
#[derive(Debug, Clone)]
pub(crate) struct SparseSagTable {
    s1: f64,
    /// per field: [k][index]
    coef: Vec<Vec<f64>>,
}

impl SparseSagTable {
    pub fn new(cfg: &PlantConfig, geo: &Geometry, layout: &SparseLayout) -> Self {
        let m = SAG_CHEB_DEGREE + 1;
        let s1 = cfg.sag.max_m;
        let e = cfg.heater_emissivity_factors();
        let mut coef: Vec<Vec<f64>> = Vec::new();
        for j in 0..m {
            let x = (PI * (j as f64 + 0.5) / m as f64).cos();
            let s = 0.5 * s1 * (1.0 + x);
            let mut raw = layout.raw(geo, &e, |h, i| {
                parallel_rect(&geo.element(i), &geo.heaters[h], cfg.heaters.gap_m + s * geo.sag_shape[i])
            });
            let fields = raw.fields_mut();
            if coef.is_empty() {
                coef = fields.iter().map(|v| vec![0.0; m * v.len()]).collect();
            }
            for (c, v) in coef.iter_mut().zip(fields) {
                let len = v.len();
                for k in 0..m {
                    let w =
                        (PI * k as f64 * (j as f64 + 0.5) / m as f64).cos() * if k == 0 { 1.0 } else { 2.0 } / m as f64;
                    for (cv, &fv) in c[k * len..(k + 1) * len].iter_mut().zip(v.iter()) {
                        *cv += w * fv;
                    }
                }
            }
        }
        SparseSagTable { s1, coef }
    }

    /// The sums at sag amplitude s, into `raw` (resized as needed).
    #[inline(always)]
    pub fn eval(&self, s: f64, raw: &mut SparseRaw) {
        let m = SAG_CHEB_DEGREE + 1;
        let x = (2.0 * s / self.s1 - 1.0).clamp(-1.0, 1.0);
        let mut tk = [0.0; SAG_CHEB_DEGREE + 1];
        tk[0] = 1.0;
        tk[1] = x;
        for k in 2..m {
            tk[k] = 2.0 * x * tk[k - 1] - tk[k - 2];
        }
        for (c, v) in self.coef.iter().zip(raw.fields_mut()) {
            let len = c.len() / m;
            v.clear();
            v.resize(len, 0.0);
            for (k, &t) in tk.iter().enumerate() {
                for (fv, &cv) in v.iter_mut().zip(&c[k * len..(k + 1) * len]) {
                    *fv += cv * t;
                }
            }
        }
    }
}
