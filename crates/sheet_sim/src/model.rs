//! The sheet + heater bank model of DESIGN.md section 2, integrated by explicit Euler with a
//! fixed internal step checked against a Gershgorin bound of the linearised dynamics.
use crate::camera::Camera;
use crate::config::{PlantConfig, KELVIN, SIGMA};
use crate::error::{check_len, invalid, Result};
use crate::viewfactor::{parallel_rect, Rect};
use std::f64::consts::PI;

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
                heaters.push(Rect::new(cx - 0.5 * h.face_x_m, cx + 0.5 * h.face_x_m, cy - 0.5 * h.face_y_m, cy + 0.5 * h.face_y_m));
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

/// Sag amplitude s(T_mean) in m.
pub fn sag_amplitude(cfg: &PlantConfig, t_mean_c: f64) -> f64 {
    let g = &cfg.sag;
    if !g.enabled || t_mean_c <= g.glass_transition_c {
        0.0
    } else {
        g.max_m * (1.0 - (-(t_mean_c - g.glass_transition_c) / g.softening_scale_k).exp())
    }
}

/// Cumulative energies (J) since reset; sign: into the sheet / heaters is positive.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct EnergyLedger {
    pub sheet_radiation: f64,
    pub sheet_convection: f64,
    pub sheet_loss: f64,
    pub sheet_conduction: f64,
    pub heater_power: f64,
    pub heater_loss: f64,
}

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
    fn refresh(&mut self, cfg: &PlantConfig, geo: &Geometry, f: Vec<f64>) {
        let n = cfg.n_elements();
        let a_i = geo.dx * geo.dy;
        let alpha = cfg.sheet.absorptivity;
        let kg = alpha * cfg.heaters.emissivity * SIGMA * cfg.heaters.area_factor * a_i;
        // sum_h F_ih accumulates into loss first, then becomes the loss coefficient.
        self.loss.fill(0.0);
        for (fh, gh) in f.chunks_exact(n).zip(self.g.chunks_exact_mut(n)) {
            for ((g, &fv), fs) in gh.iter_mut().zip(fh).zip(self.loss.iter_mut()) {
                *g = kg * fv;
                *fs += fv;
            }
        }
        let kl = alpha * SIGMA * a_i;
        for (l, gs) in self.loss.iter_mut().zip(self.g_sum.iter_mut()) {
            *gs = kg * *l;
            *l = kl * (2.0 - *l);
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
    let tmax = heater_steady_k(cfg, cfg.heaters.p_max_w);
    let t3 = tmax.powi(3);
    let s = &cfg.sheet;
    let a_i = geo.dx * geo.dy;
    let cap = s.density_kg_m3 * s.specific_heat_j_kgk * s.thickness_m * a_i;
    let cx = s.conductivity_w_mk * s.thickness_m * geo.dy / geo.dx;
    let cy = s.conductivity_w_mk * s.thickness_m * geo.dx / geo.dy;
    let h_a = (cfg.environment.h_top_w_m2k + cfg.environment.h_bot_w_m2k) * a_i;
    // Worst case loss factor 2 (sag can only reduce sum F).
    let loss_max = s.absorptivity * SIGMA * a_i * 2.0;
    let mut lam: f64 = 0.0;
    for i in 0..cfg.n_elements() {
        let (ix, iy) = (i % geo.nx, i / geo.nx);
        let nb = cx * ((ix > 0) as u8 as f64 + (ix + 1 < geo.nx) as u8 as f64)
            + cy * ((iy > 0) as u8 as f64 + (iy + 1 < geo.ny) as u8 as f64);
        let diag = 4.0 * t3 * (cp.g_sum[i] + loss_max) + h_a + nb;
        let off = nb + 4.0 * t3 * cp.g_sum[i];
        lam = lam.max((diag + off) / cap);
    }
    let h = &cfg.heaters;
    lam = lam.max((4.0 * h.loss_rad_w_k4 * t3 + h.loss_lin_w_k) / h.heat_capacity_j_k);
    2.0 / lam
}

#[derive(Debug, Clone)]
pub struct Simulator {
    pub cfg: PlantConfig,
    pub geo: Geometry,
    pub coupling: Coupling,
    pub camera: Camera,
    pub dt: f64,
    pub dt_limit: f64,
    cap: f64,
    cx: f64,
    cy: f64,
    h_a: f64,
    ta: f64,
    ta4: f64,
    /// Sheet temperatures (K), row-major [iy][ix].
    t: Vec<f64>,
    /// Heater surface temperatures (K).
    theta: Vec<f64>,
    powers: Vec<f64>,
    time: f64,
    sag_s: f64,
    seed: u64,
    frame: u64,
    ledger: EnergyLedger,
    theta4: Vec<f64>,
    q_rad: Vec<f64>,
    q_conv: Vec<f64>,
    q_loss: Vec<f64>,
    q_cond: Vec<f64>,
    sag_table: Option<SagTable>,
    f_scratch: Vec<f64>,
}

impl Simulator {
    pub fn new(cfg: PlantConfig, seed: u64) -> Result<Self> {
        cfg.validate()?;
        let geo = Geometry::new(&cfg);
        let coupling = Coupling::new(&cfg, &geo, 0.0);
        let dt_limit = stability_limit(&cfg, &geo, &coupling);
        let dt = cfg.solver.dt_s;
        if dt > dt_limit {
            return Err(invalid("solver.dt_s", dt, format!("(0, {dt_limit:.6}] s (explicit stability limit of this configuration)")));
        }
        let camera = Camera::new(&cfg)?;
        let s = &cfg.sheet;
        let a_i = geo.dx * geo.dy;
        let n = cfg.n_elements();
        let nh = cfg.n_heaters();
        let ta = cfg.ambient_k();
        Ok(Simulator {
            cap: s.density_kg_m3 * s.specific_heat_j_kgk * s.thickness_m * a_i,
            cx: s.conductivity_w_mk * s.thickness_m * geo.dy / geo.dx,
            cy: s.conductivity_w_mk * s.thickness_m * geo.dx / geo.dy,
            h_a: (cfg.environment.h_top_w_m2k + cfg.environment.h_bot_w_m2k) * a_i,
            ta,
            ta4: ta.powi(4),
            t: vec![ta; n],
            theta: vec![ta; nh],
            powers: vec![0.0; nh],
            time: 0.0,
            sag_s: 0.0,
            seed,
            frame: 0,
            ledger: EnergyLedger::default(),
            theta4: vec![0.0; nh],
            q_rad: vec![0.0; n],
            q_conv: vec![0.0; n],
            q_loss: vec![0.0; n],
            q_cond: vec![0.0; n],
            sag_table: if cfg.sag.enabled && !cfg.sag.exact_view_factors && cfg.sag.max_m > 0.0 { Some(SagTable::new(&cfg, &geo)) } else { None },
            f_scratch: Vec::new(),
            cfg,
            geo,
            coupling,
            camera,
            dt,
            dt_limit,
        })
    }

    pub fn n_heaters(&self) -> usize {
        self.theta.len()
    }
    pub fn n_zones(&self) -> usize {
        self.camera.rois.len()
    }
    pub fn n_elements(&self) -> usize {
        self.t.len()
    }
    pub fn time_s(&self) -> f64 {
        self.time
    }
    pub fn sheet_k(&self) -> &[f64] {
        &self.t
    }
    pub fn heater_k(&self) -> &[f64] {
        &self.theta
    }
    pub fn powers(&self) -> &[f64] {
        &self.powers
    }
    pub fn ledger(&self) -> EnergyLedger {
        self.ledger
    }
    pub fn sag_amplitude_m(&self) -> f64 {
        self.sag_s
    }
    pub fn frame_index(&self) -> u64 {
        self.frame
    }
    /// Per-element heat capacity rho A dz cp (J/K).
    pub fn element_capacity(&self) -> f64 {
        self.cap
    }

    /// Initial state: everything at ambient, heaters off, clock and frame counter at zero.
    pub fn reset(&mut self) {
        self.t.fill(self.ta);
        self.theta.fill(self.ta);
        self.powers.fill(0.0);
        self.time = 0.0;
        self.frame = 0;
        self.ledger = EnergyLedger::default();
        if self.sag_s != 0.0 {
            self.sag_s = 0.0;
            self.coupling = Coupling::new(&self.cfg, &self.geo, 0.0);
        }
    }

    /// Set arbitrary state (tests, warm starts). Temperatures in K.
    pub fn set_state(&mut self, sheet_k: &[f64], heater_k: &[f64]) -> Result<()> {
        check_len("sheet_k", sheet_k.len(), self.t.len())?;
        check_len("heater_k", heater_k.len(), self.theta.len())?;
        for (name, v) in sheet_k.iter().map(|v| ("sheet_k", v)).chain(heater_k.iter().map(|v| ("heater_k", v))) {
            if !(v.is_finite() && *v > 0.0 && *v < 5000.0) {
                return Err(invalid(name, v, "finite temperature in (0, 5000) K"));
            }
        }
        self.t.copy_from_slice(sheet_k);
        self.theta.copy_from_slice(heater_k);
        self.update_sag();
        Ok(())
    }

    pub fn validate_powers(&self, p: &[f64]) -> Result<()> {
        check_len("powers_w", p.len(), self.theta.len())?;
        let pmax = self.cfg.heaters.p_max_w;
        for (h, &v) in p.iter().enumerate() {
            if !(v.is_finite() && (0.0..=pmax).contains(&v)) {
                return Err(invalid(&format!("powers_w[{h}]"), v, format!("finite value in [0, {pmax}] W")));
            }
        }
        Ok(())
    }

    pub fn apply(&mut self, p: &[f64]) -> Result<()> {
        self.validate_powers(p)?;
        self.powers.copy_from_slice(p);
        Ok(())
    }

    fn check_seconds(seconds: f64) -> Result<()> {
        if seconds.is_finite() && (0.0..=1e9).contains(&seconds) {
            Ok(())
        } else {
            Err(invalid("seconds", seconds, "finite value in [0, 1e9] s"))
        }
    }

    /// Integrate `seconds` with the current powers: whole internal steps, then one shorter step
    /// for any remainder (never longer than dt, so stability holds).
    pub fn advance(&mut self, seconds: f64) -> Result<()> {
        Self::check_seconds(seconds)?;
        self.advance_unchecked(seconds);
        Ok(())
    }

    fn advance_unchecked(&mut self, seconds: f64) {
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
    fn update_sag(&mut self) {
        if !self.cfg.sag.enabled {
            return;
        }
        let t_mean_c = self.t.iter().sum::<f64>() / self.t.len() as f64 - KELVIN;
        let s = sag_amplitude(&self.cfg, t_mean_c);
        if s != self.sag_s {
            self.sag_s = s;
            match &self.sag_table {
                Some(tab) => {
                    let mut f = std::mem::take(&mut self.f_scratch);
                    tab.eval(&self.geo, s, self.theta.len(), &mut f);
                    self.f_scratch = std::mem::take(&mut self.coupling.f);
                    self.coupling.refresh(&self.cfg, &self.geo, f);
                }
                None => self.coupling = Coupling::new(&self.cfg, &self.geo, s),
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
    fn step_kernel(&mut self, h: f64) {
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
        // registers (heater order fixed, so the sum is the same as a plain loop).
        const B: usize = 32;
        let mut start = 0;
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
        let (ta, ta4, h_a) = (self.ta, self.ta4, self.h_a);
        // Split borrows so LLVM knows the arrays do not alias and vectorises the loops.
        let (t, q_rad, q_conv, q_loss, q_cond) = (&mut self.t, &mut self.q_rad, &mut self.q_conv, &mut self.q_loss, &mut self.q_cond);
        for ((((qr, qc), ql), &ti), (&gs, &ls)) in
            q_rad.iter_mut().zip(q_conv.iter_mut()).zip(q_loss.iter_mut()).zip(t.iter()).zip(cp.g_sum.iter().zip(&cp.loss))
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
        for ((((ti, &a), &b), &c), &d) in t.iter_mut().zip(q_rad.iter()).zip(q_conv.iter()).zip(q_loss.iter()).zip(q_cond.iter()) {
            *ti += k * (a + b + c + d);
        }
        let hc = &self.cfg.heaters;
        let (mut e_p, mut e_hl) = (0.0, 0.0);
        for hh in 0..nh {
            let th = self.theta[hh];
            let loss = hc.loss_rad_w_k4 * (self.theta4[hh] - self.ta4) + hc.loss_lin_w_k * (th - self.ta);
            e_p += self.powers[hh];
            e_hl -= loss;
            self.theta[hh] = th + h / hc.heat_capacity_j_k * (self.powers[hh] - loss);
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

    /// Capture one camera frame (advances the frame counter).
    pub fn read_frame(&mut self) -> Vec<u16> {
        let f = self.camera.render(&self.t, self.seed, self.frame);
        self.frame += 1;
        f
    }

    /// Zone temperatures (deg C) of a fresh frame, bit-identical to zone_means(read_frame()).
    pub fn zone_temperatures(&mut self, out: &mut [f64]) {
        self.camera.zone_means_fast(&self.t, self.seed, self.frame, out);
        self.frame += 1;
    }

    /// Checks for `run_sequence`: every row is validated before anything runs.
    fn validate_sequence(&self, powers: &[f64], sample_time_s: f64) -> Result<()> {
        let nh = self.n_heaters();
        if !(sample_time_s.is_finite() && sample_time_s > 0.0 && sample_time_s <= 1e6) {
            return Err(invalid("sample_time_s", sample_time_s, "finite value in (0, 1e6] s"));
        }
        if powers.len() % nh != 0 {
            return Err(invalid("powers_w", format!("{} values", powers.len()), format!("a multiple of n_heaters = {nh}")));
        }
        let pmax = self.cfg.heaters.p_max_w;
        for (k, &v) in powers.iter().enumerate() {
            if !(v.is_finite() && (0.0..=pmax).contains(&v)) {
                return Err(invalid(&format!("powers_w[{}, {}]", k / nh, k % nh), v, format!("finite value in [0, {pmax}] W")));
            }
        }
        Ok(())
    }

    /// Row k of the result: zone temperatures measured at k*Ts, before powers[k] is applied for
    /// [k Ts, (k+1) Ts). `powers` is row-major [n][n_heaters]. All rows are validated first.
    pub fn run_sequence(&mut self, powers: &[f64], sample_time_s: f64) -> Result<Vec<f64>> {
        self.validate_sequence(powers, sample_time_s)?;
        let nh = self.n_heaters();
        let n = powers.len() / nh;
        let two_cores = std::thread::available_parallelism().is_ok_and(|c| c.get() >= 2);
        if two_cores && n >= PIPELINE_MIN_SAMPLES {
            Ok(self.run_pipelined(powers, sample_time_s))
        } else {
            Ok(self.run_sequential(powers, sample_time_s))
        }
    }

    /// `run_sequence` on one thread, whatever the job size (tests compare it with the pipeline).
    pub fn run_sequence_sequential(&mut self, powers: &[f64], sample_time_s: f64) -> Result<Vec<f64>> {
        self.validate_sequence(powers, sample_time_s)?;
        Ok(self.run_sequential(powers, sample_time_s))
    }

    /// `run_sequence` through the two-thread pipeline, whatever the job size.
    pub fn run_sequence_pipelined(&mut self, powers: &[f64], sample_time_s: f64) -> Result<Vec<f64>> {
        self.validate_sequence(powers, sample_time_s)?;
        Ok(self.run_pipelined(powers, sample_time_s))
    }

    fn run_sequential(&mut self, powers: &[f64], sample_time_s: f64) -> Vec<f64> {
        let (nh, nz) = (self.n_heaters(), self.n_zones());
        let n = powers.len() / nh;
        let mut out = vec![0.0; n * nz];
        for k in 0..n {
            self.zone_temperatures(&mut out[k * nz..(k + 1) * nz]);
            self.powers.copy_from_slice(&powers[k * nh..(k + 1) * nh]);
            self.advance_unchecked(sample_time_s);
        }
        out
    }

    /// Two threads: this one integrates and snapshots the sheet at each sample (in chunks), a
    /// worker computes the camera zone means of finished chunks. Each sample's means depend only
    /// on its snapshot and frame index (counter-based noise), so the output is bit-identical to
    /// `run_sequential`. When the worker lags (camera work is the larger share), this thread
    /// also takes queued chunks, which balances the load and keeps going if the worker is
    /// starved of CPU.
    fn run_pipelined(&mut self, powers: &[f64], sample_time_s: f64) -> Vec<f64> {
        use std::collections::VecDeque;
        use std::sync::{Condvar, Mutex};
        struct Chunk<'a> {
            frame0: u64,
            snaps: Vec<f64>,
            out: &'a mut [f64],
        }
        struct Shared<'a> {
            queue: VecDeque<Chunk<'a>>,
            pool: Vec<Vec<f64>>,
            done: bool,
        }
        let (nh, nz, ne) = (self.n_heaters(), self.n_zones(), self.n_elements());
        let n = powers.len() / nh;
        let mut out = vec![0.0; n * nz];
        let camera = self.camera.clone();
        let seed = self.seed;
        let state = Mutex::new(Shared { queue: VecDeque::new(), pool: Vec::new(), done: false });
        let ready = Condvar::new();
        let process = |c: Chunk| -> Vec<f64> {
            for (j, (snap, o)) in c.snaps.chunks_exact(ne).zip(c.out.chunks_exact_mut(nz)).enumerate() {
                camera.zone_means_fast(snap, seed, c.frame0 + j as u64, o);
            }
            c.snaps
        };
        // Poisoning needs a panic, which these loops cannot raise; recover the guard anyway.
        let lock = || state.lock().unwrap_or_else(|e| e.into_inner());
        std::thread::scope(|sc| {
            sc.spawn(|| loop {
                let mut g = lock();
                while g.queue.is_empty() && !g.done {
                    g = ready.wait(g).unwrap_or_else(|e| e.into_inner());
                }
                let Some(c) = g.queue.pop_front() else { break };
                drop(g);
                let buf = process(c);
                lock().pool.push(buf);
            });
            for (ci, (p_chunk, o_chunk)) in powers.chunks(PIPELINE_CHUNK * nh).zip(out.chunks_mut(PIPELINE_CHUNK * nz)).enumerate() {
                let mut snaps = lock().pool.pop().unwrap_or_default();
                snaps.clear();
                let frame0 = self.frame;
                for p in p_chunk.chunks_exact(nh) {
                    snaps.extend_from_slice(&self.t);
                    self.frame += 1;
                    self.powers.copy_from_slice(p);
                    self.advance_unchecked(sample_time_s);
                }
                let mut g = lock();
                g.queue.push_back(Chunk { frame0, snaps, out: o_chunk });
                ready.notify_one();
                let last = (ci + 1) * PIPELINE_CHUNK >= n;
                // Help when the worker is behind by more than the chunk it is on.
                let help = if g.queue.len() >= 2 && !last { g.queue.pop_front() } else { None };
                drop(g);
                if let Some(c) = help {
                    let buf = process(c);
                    lock().pool.push(buf);
                }
            }
            lock().done = true;
            ready.notify_all();
            // Drain what is left alongside the worker.
            loop {
                let c = lock().queue.pop_front();
                match c {
                    Some(c) => {
                        process(c);
                    }
                    None => break,
                }
            }
        });
        out
    }
}

/// Samples per pipeline chunk: 64 x 600 elements is 300 KB of snapshots, a few chunks in flight.
const PIPELINE_CHUNK: usize = 64;
/// Below this, thread start-up and hand-over cost more than the overlap saves.
const PIPELINE_MIN_SAMPLES: usize = 4 * PIPELINE_CHUNK;

#[cfg(test)]
mod simd_tiers {
    use super::*;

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
