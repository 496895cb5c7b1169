//! Time stepping: the heater steady state, the explicit stability limit, and the Euler step
//! with its runtime SIMD dispatch (AVX-512 / AVX2 / baseline builds of one kernel, bit-identical).
use super::coupling::Coupling;
use super::geometry::Geometry;
use super::sag::sag_amplitude;
use super::Simulator;
use crate::config::{PlantConfig, KELVIN, SIGMA};

/// Sum with 8 independent accumulators (vectorises; order fixed, so results are reproducible).
#[inline]
fn sum8(x: &[f64]) -> f64 {
    let mut acc = [0.0; 8];
    let ch = x.chunks_exact(8);
    let rem = ch.remainder();
    for c in ch {
        for k in 0..8 {
            acc[k] += c[k];
        }
    }
    let mut s = ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]));
    for v in rem {
        s += v;
    }
    s
}

/// Heater steady surface temperature (K) at power p: root of p = a(th^4 - Ta^4) + b(th - Ta).
pub fn heater_steady_k(cfg: &PlantConfig, p: f64) -> f64 {
    let h = &cfg.heaters;
    let ta = cfg.ambient_k();
    let (mut lo, mut hi) = (ta, ta + 1.0);
    let f = |th: f64| h.loss_rad_w_k4 * (th.powi(4) - ta.powi(4)) + h.loss_lin_w_k * (th - ta) - p;
    while f(hi) < 0.0 {
        hi = ta + 2.0 * (hi - ta);
    }
    for _ in 0..200 {
        let m = 0.5 * (lo + hi);
        if f(m) < 0.0 {
            lo = m
        } else {
            hi = m
        }
    }
    0.5 * (lo + hi)
}

/// Largest stable explicit step: dt <= 2 / max_i(|J_ii| + sum_j |J_ij|) for the Jacobian of the
/// dynamics linearised at the hottest reachable temperature (heater steady state at p_max), any
/// sag. Gershgorin then puts every eigenvalue of I + dt J inside the unit circle.
pub fn stability_limit(cfg: &PlantConfig, geo: &Geometry, cp: &Coupling) -> f64 {
    // The hottest element: largest heat factor at full command, smallest loss factor.
    let f_max = cfg.heater_power_factors().into_iter().fold(1.0, f64::max);
    let lf_min = cfg.heater_loss_factors().into_iter().fold(1.0, f64::min);
    let lf_max = cfg.heater_loss_factors().into_iter().fold(1.0, f64::max);
    let tmax = heater_steady_k(cfg, cfg.heaters.p_max_w * f_max / lf_min);
    let t3 = tmax.powi(3);
    let s = &cfg.sheet;
    let a_i = geo.dx * geo.dy;
    let cap = s.density_kg_m3 * s.specific_heat_j_kgk * s.thickness_m * a_i;
    let cx = s.conductivity_w_mk * s.thickness_m * geo.dy / geo.dx;
    let cy = s.conductivity_w_mk * s.thickness_m * geo.dx / geo.dy;
    let h_conv = super::convection::conductances(cfg, geo);
    let g_clamp = super::clamp::conductances(cfg, geo);
    // Worst case loss factor 2 (sag can only reduce sum F).
    let loss_max = s.absorptivity * SIGMA * a_i * 2.0;
    let mut lam: f64 = 0.0;
    for i in 0..cfg.n_elements() {
        let (ix, iy) = (i % geo.nx, i / geo.nx);
        let nb = cx * ((ix > 0) as u8 as f64 + (ix + 1 < geo.nx) as u8 as f64)
            + cy * ((iy > 0) as u8 as f64 + (iy + 1 < geo.ny) as u8 as f64);
        let diag = 4.0 * t3 * (cp.g_sum[i] + loss_max) + h_conv[i] + g_clamp[i] + nb;
        let off = nb + 4.0 * t3 * cp.g_sum[i];
        lam = lam.max((diag + off) / cap);
    }
    let h = &cfg.heaters;
    lam = lam.max(lf_max * (4.0 * h.loss_rad_w_k4 * t3 + h.loss_lin_w_k) / h.heat_capacity_j_k);
    if cfg.clamp.enabled {
        let g: f64 = g_clamp.iter().sum();
        lam = lam.max(2.0 * (g + cfg.clamp.frame_loss_w_k) / cfg.clamp.frame_heat_capacity_j_k);
    }
    2.0 / lam
}

impl Simulator {
    pub(super) fn advance_unchecked(&mut self, seconds: f64) {
        let n = (seconds / self.dt * (1.0 + 1e-12)).floor() as u64;
        for _ in 0..n {
            self.step(self.dt);
        }
        let rem = seconds - n as f64 * self.dt;
        if rem > 1e-9 * self.dt {
            self.step(rem);
        }
    }

    #[inline(always)]
    pub(super) fn update_sag(&mut self) {
        if !self.cfg.sag.enabled {
            return;
        }
        let t_mean_c = self.t.iter().sum::<f64>() / self.t.len() as f64 - KELVIN;
        let s = sag_amplitude(&self.cfg, t_mean_c);
        if s != self.sag_s {
            self.sag_s = s;
            match (&self.sag_table, &self.sparse_sag) {
                (Some(tab), _) => {
                    let mut f = std::mem::take(&mut self.f_scratch);
                    tab.eval(&self.geo, s, self.theta.len(), &mut f);
                    self.f_scratch = std::mem::take(&mut self.coupling.f);
                    self.coupling.refresh(&self.cfg, &self.geo, f);
                }
                (None, Some(tab)) => {
                    tab.eval(s, &mut self.raw_scratch);
                    self.coupling.refresh_sparse(&self.cfg, &self.geo, &self.raw_scratch);
                }
                (None, None) => self.coupling = Coupling::new(&self.cfg, &self.geo, s),
            }
        }
    }

    /// One explicit Euler step of length h <= dt.
    pub fn step(&mut self, h: f64) {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                // SAFETY: the CPU supports AVX-512F (checked above).
                unsafe { self.step_avx512(h) };
                return;
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU supports AVX2 (checked above).
                unsafe { self.step_avx2(h) };
                return;
            }
        }
        self.step_kernel(h);
    }

    /// The same kernel compiled with AVX2. Rust never contracts a*b+c into FMA, so results are
    /// bit-identical to the baseline build.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn step_avx2(&mut self, h: f64) {
        self.step_kernel(h)
    }

    /// The same kernel with 512-bit vectors (same argument: no contraction, so same bits).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx2")]
    unsafe fn step_avx512(&mut self, h: f64) {
        self.step_kernel(h)
    }

    #[inline(always)]
    pub(super) fn step_kernel(&mut self, h: f64) {
        self.update_sag();
        let n = self.t.len();
        let nh = self.theta.len();
        let (nx, ny) = (self.geo.nx, self.geo.ny);
        for (t4, &th) in self.theta4.iter_mut().zip(&self.theta) {
            let t2 = th * th;
            *t4 = t2 * t2;
        }
        let cp = &self.coupling;
        // Absorbed heater radiation: blocks of 32 elements accumulate over all heaters in
        // registers (heater order fixed, so the sum is the same as a plain loop). The sparse
        // coupling runs each heater's window instead (same order per element).
        const B: usize = 32;
        let mut start = 0;
        if !cp.is_dense() {
            cp.absorb(&self.theta4, &mut self.q_rad, &mut self.far_scratch);
            start = n;
        }
        while start < n {
            let len = B.min(n - start);
            let mut acc = [0.0f64; B];
            for (hh, &w) in self.theta4.iter().enumerate() {
                let g = &cp.g[hh * n + start..hh * n + start + len];
                for (a, &gv) in acc[..len].iter_mut().zip(g) {
                    *a += gv * w;
                }
            }
            self.q_rad[start..start + len].copy_from_slice(&acc[..len]);
            start += len;
        }
        if !self.t_prev.is_empty() {
            self.t_prev.copy_from_slice(&self.t);
            self.last_h = h;
        }
        let (ta, ta4) = (self.ta, self.ta4);
        // Split borrows so LLVM knows the arrays do not alias and vectorises the loops.
        let (t, q_rad, q_conv, q_loss, q_cond) =
            (&mut self.t, &mut self.q_rad, &mut self.q_conv, &mut self.q_loss, &mut self.q_cond);
        for (((((qr, qc), ql), &ti), (&gs, &ls)), &h_a) in q_rad
            .iter_mut()
            .zip(q_conv.iter_mut())
            .zip(q_loss.iter_mut())
            .zip(t.iter())
            .zip(cp.g_sum.iter().zip(&cp.loss))
            .zip(&self.h_conv)
        {
            let t2 = ti * ti;
            let t4 = t2 * t2;
            *qr -= gs * t4;
            *qc = -h_a * (ti - ta);
            *ql = -ls * (t4 - ta4);
        }
        // 4-neighbour conduction, adiabatic edges (missing neighbours contribute nothing).
        let (cx, cy) = (self.cx, self.cy);
        q_cond.fill(0.0);
        for (row, q) in t.chunks_exact(nx).zip(q_cond.chunks_exact_mut(nx)) {
            for ((qk, &a), &b) in q[..nx - 1].iter_mut().zip(&row[..nx - 1]).zip(&row[1..]) {
                *qk += cx * (b - a);
            }
            for ((qk, &a), &b) in q[1..].iter_mut().zip(&row[1..]).zip(&row[..nx - 1]) {
                *qk += cx * (b - a);
            }
        }
        for iy in 0..ny.saturating_sub(1) {
            let (lo, hi) = q_cond.split_at_mut((iy + 1) * nx);
            let (qa, qb) = (&mut lo[iy * nx..], &mut hi[..nx]);
            let (ta_row, tb_row) = (&t[iy * nx..(iy + 1) * nx], &t[(iy + 1) * nx..(iy + 2) * nx]);
            for (((a, b), &x), &y) in qa.iter_mut().zip(qb.iter_mut()).zip(ta_row).zip(tb_row) {
                let d = cy * (y - x);
                *a += d;
                *b -= d;
            }
        }
        let k = h / self.cap;
        // Clamp frame: contact heat at the step-start temperatures of sheet and frame.
        let clamp = self.cfg.clamp.enabled;
        let mut e_clamp = 0.0;
        if clamp {
            let tf = self.frame_k;
            for ((qk, &g), &ti) in self.q_clamp.iter_mut().zip(&self.g_clamp).zip(t.iter()) {
                *qk = g * (tf - ti);
                e_clamp += *qk;
            }
        }
        for ((((ti, &a), &b), &c), &d) in
            t.iter_mut().zip(q_rad.iter()).zip(q_conv.iter()).zip(q_loss.iter()).zip(q_cond.iter())
        {
            *ti += k * (a + b + c + d);
        }
        if clamp {
            for (ti, &qk) in t.iter_mut().zip(&self.q_clamp) {
                *ti += k * qk;
            }
            let kc = &self.cfg.clamp;
            let net = -e_clamp - kc.frame_loss_w_k * (self.frame_k - ta);
            self.frame_k += h / kc.frame_heat_capacity_j_k * net;
            self.ledger.sheet_clamp += h * e_clamp;
            self.ledger.frame_net += h * net;
        }
        let hc = &self.cfg.heaters;
        let (mut e_p, mut e_hl) = (0.0, 0.0);
        let burst = self.cfg.burst.enabled;
        for hh in 0..nh {
            let th = self.theta[hh];
            let loss = self.loss_factor[hh]
                * (hc.loss_rad_w_k4 * (self.theta4[hh] - self.ta4) + hc.loss_lin_w_k * (th - self.ta));
            // With burst firing the element gets p_max during its on half-cycles.
            let p = if burst {
                let level = super::burst::level_of(self.powers[hh], hc.p_max_w);
                hc.p_max_w * super::burst::on_fraction(&self.cfg, level, hh, self.time, self.time + h)
            } else {
                self.powers[hh]
            };
            // Heat actually received (x 1.0 is exact, so the nominal plant keeps its bits).
            let q_in = p * self.power_factor[hh];
            e_p += q_in;
            e_hl -= loss;
            self.theta[hh] = th + h / hc.heat_capacity_j_k * (q_in - loss);
        }
        let l = &mut self.ledger;
        l.sheet_radiation += h * sum8(&self.q_rad);
        l.sheet_convection += h * sum8(&self.q_conv);
        l.sheet_loss += h * sum8(&self.q_loss);
        l.sheet_conduction += h * sum8(&self.q_cond);
        l.heater_power += h * e_p;
        l.heater_loss += h * e_hl;
        self.time += h;
    }
}

#[cfg(test)]
mod simd_tiers {
    use super::*;
    use crate::config::PlantConfig;

    /// Every compiled SIMD tier of the step and of the camera fast path gives the baseline bits.
    #[test]
    fn simd_tiers_match_baseline_bit_for_bit() {
        let mut cfg = PlantConfig::default();
        cfg.sag.enabled = true;
        let mut base = Simulator::new(cfg, 9).unwrap();
        base.set_state(&vec![393.15; base.n_elements()], &[700.0; 15]).unwrap();
        let p: Vec<f64> = (0..15).map(|h| 100.0 + 25.0 * h as f64).collect();
        base.apply(&p).unwrap();
        let mut tiers: Vec<(&str, Simulator)> = Vec::new();
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2") {
                tiers.push(("avx2", base.clone()));
            }
            if std::arch::is_x86_feature_detected!("avx512f") {
                tiers.push(("avx512", base.clone()));
            }
        }
        for _ in 0..300 {
            base.step_kernel(1.0);
            for (name, s) in tiers.iter_mut() {
                // SAFETY: each tier was pushed only if the CPU supports it.
                #[cfg(target_arch = "x86_64")]
                unsafe {
                    match *name {
                        "avx2" => s.step_avx2(1.0),
                        _ => s.step_avx512(1.0),
                    }
                }
            }
        }
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let mut z0 = vec![0.0; 15];
        base.camera.zone_means_kernel(base.sheet_k(), 9, 3, &mut z0);
        for (name, s) in &tiers {
            assert_eq!(bits(s.sheet_k()), bits(base.sheet_k()), "{name} sheet");
            assert_eq!(bits(s.heater_k()), bits(base.heater_k()), "{name} heaters");
        }
        for (name, _) in &tiers {
            let mut z = vec![0.0; 15];
            // SAFETY: as above.
            #[cfg(target_arch = "x86_64")]
            unsafe {
                match *name {
                    "avx2" => base.camera.zone_means_avx2(base.sheet_k(), 9, 3, &mut z),
                    _ => base.camera.zone_means_avx512(base.sheet_k(), 9, 3, &mut z),
                }
            }
            assert_eq!(bits(&z), bits(&z0), "{name} camera");
        }
    }
}
