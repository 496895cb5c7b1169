//! Radiative coupling of the sheet to the heater bank for one gap field (exact C-13 view
//! factors, or values from the sag table).
use super::geometry::Geometry;
use crate::config::{PlantConfig, SIGMA};
use crate::viewfactor::parallel_rect;

/// Radiative coupling of the sheet to the bank for one gap field. Heater-major layouts
/// [heater][element] so per-step loops run over contiguous elements and vectorise.
#[derive(Debug, Clone)]
pub struct Coupling {
    /// F_{i->h}, heater-major.
    pub f: Vec<f64>,
    /// alpha eps sigma A_h F_{h->i} = alpha eps sigma area_factor A_i F_{i->h}, heater-major.
    pub g: Vec<f64>,
    pub g_sum: Vec<f64>,
    /// alpha sigma A_i (2 - sum_h F_{i->h}).
    pub loss: Vec<f64>,
}

impl Coupling {
    /// Exact C-13 view factors for gaps d + sag_s * shape_i.
    pub fn new(cfg: &PlantConfig, geo: &Geometry, sag_s: f64) -> Self {
        let n = cfg.n_elements();
        let mut f = vec![0.0; n * cfg.n_heaters()];
        for (h, hr) in geo.heaters.iter().enumerate() {
            for i in 0..n {
                let z = cfg.heaters.gap_m + sag_s * geo.sag_shape[i];
                f[h * n + i] = parallel_rect(&geo.element(i), hr, z);
            }
        }
        Self::from_view_factors(cfg, geo, f)
    }

    /// From heater-major view factors.
    pub fn from_view_factors(cfg: &PlantConfig, geo: &Geometry, f: Vec<f64>) -> Self {
        let n = cfg.n_elements();
        let nh = cfg.n_heaters();
        let mut c = Coupling { f: Vec::new(), g: vec![0.0; n * nh], g_sum: vec![0.0; n], loss: vec![0.0; n] };
        c.refresh(cfg, geo, f);
        c
    }

    #[inline(always)]
    pub(crate) fn refresh(&mut self, cfg: &PlantConfig, geo: &Geometry, f: Vec<f64>) {
        let n = cfg.n_elements();
        let a_i = geo.dx * geo.dy;
        let alpha = cfg.sheet.absorptivity;
        let kg = alpha * cfg.heaters.emissivity * SIGMA * cfg.heaters.area_factor * a_i;
        // sum_h F_ih accumulates into loss first, then becomes the loss coefficient.
        self.loss.fill(0.0);
        let kl = alpha * SIGMA * a_i;
        if cfg.heaters.emissivity_factor.is_empty() {
            for (fh, gh) in f.chunks_exact(n).zip(self.g.chunks_exact_mut(n)) {
                for ((g, &fv), fs) in gh.iter_mut().zip(fh).zip(self.loss.iter_mut()) {
                    *g = kg * fv;
                    *fs += fv;
                }
            }
            for (l, gs) in self.loss.iter_mut().zip(self.g_sum.iter_mut()) {
                *gs = kg * *l;
                *l = kl * (2.0 - *l);
            }
        } else {
            // Per-heater emissivity: each heater's coefficient scaled by its factor.
            self.g_sum.fill(0.0);
            for ((fh, gh), &e) in f.chunks_exact(n).zip(self.g.chunks_exact_mut(n)).zip(&cfg.heaters.emissivity_factor)
            {
                for (((g, &fv), fs), gs) in gh.iter_mut().zip(fh).zip(self.loss.iter_mut()).zip(self.g_sum.iter_mut()) {
                    *g = kg * e * fv;
                    *fs += fv;
                    *gs += *g;
                }
            }
            for l in self.loss.iter_mut() {
                *l = kl * (2.0 - *l);
            }
        }
        self.f = f;
    }

    /// F_{i->h} element-major [element][heater] (for callers and tests).
    pub fn view_factors_element_major(&self) -> Vec<f64> {
        let n = self.g_sum.len();
        let nh = self.f.len() / n.max(1);
        let mut out = vec![0.0; n * nh];
        for h in 0..nh {
            for i in 0..n {
                out[i * nh + h] = self.f[h * n + i];
            }
        }
        out
    }
}
