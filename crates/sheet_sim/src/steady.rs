//! Steady-state inverse problem: the heater powers that hold a zone temperature map.
//! Unknowns are the sheet temperatures T_i and the fourth powers v_h = T_h^4 of the heater
//! surface temperatures; equations are the sheet energy balances (= 0) and the noise-free
//! camera zone means (= reference). The balances are linear in v, so a map that would need a
//! heater below absolute zero (v < 0) or above p_max still has a solution: the solver always
//! returns, and unreachable maps are reported by the powers they would need.
//!
//! Newton with the analytic Jacobian [[A, G], [C, 0]]: A (sheet-sheet: radiation diagonal plus
//! the 5-point conduction stencil) is banded, G (sheet-heater view factors) is constant and C
//! (camera zone weights) is sparse. Each step eliminates the sheet by a banded Cholesky of -A
//! (bandwidth min(nx, ny)) and solves the H x H Schur complement C A^-1 G densely: cost
//! O(n b^2 + H n b + H^3) per step instead of O((n + H)^3) for the dense system.
use crate::config::{PlantConfig, KELVIN};
use crate::error::{check_len, invalid, Result, SimError};
use crate::model::{sag_amplitude, Coupling, Simulator};
use nalgebra::{DMatrix, DVector};

#[derive(Debug, Clone)]
pub struct SteadyState {
    /// Heater powers (W); below 0 or above p_max when the map is unreachable.
    pub powers_w: Vec<f64>,
    pub sheet_k: Vec<f64>,
    /// Heater surface temperatures (K); NaN where the map would need v = T^4 < 0.
    pub heater_k: Vec<f64>,
    pub newton_iterations: usize,
}

/// Symmetric positive definite banded matrix (lower half, half-bandwidth b) in a permuted
/// element order that makes b = min(nx, ny); factorised in place by Cholesky.
struct BandedSpd {
    n: usize,
    b: usize,
    /// row p holds L(p, p - b .. p) at offsets 0..=b (diagonal at b)
    l: Vec<f64>,
    /// new index -> element index and back
    perm: Vec<usize>,
    inv: Vec<usize>,
}

impl BandedSpd {
    fn new(nx: usize, ny: usize) -> Self {
        let n = nx * ny;
        // element i = iy * nx + ix; order along the shorter side first
        let (b, perm): (usize, Vec<usize>) =
            if ny < nx { (ny, (0..n).map(|p| (p % ny) * nx + p / ny).collect()) } else { (nx, (0..n).collect()) };
        let mut inv = vec![0; n];
        for (p, &i) in perm.iter().enumerate() {
            inv[i] = p;
        }
        Self { n, b, l: vec![0.0; n * (b + 1)], perm, inv }
    }

    fn clear(&mut self) {
        self.l.fill(0.0);
    }

    /// Add `v` at (i, j) (element indices, lower or upper half: stored once).
    fn add(&mut self, i: usize, j: usize, v: f64) {
        let (pi, pj) = (self.inv[i], self.inv[j]);
        let (r, c) = if pi >= pj { (pi, pj) } else { (pj, pi) };
        debug_assert!(r - c <= self.b);
        self.l[r * (self.b + 1) + c + self.b - r] += v;
    }

    fn factor(&mut self) -> Result<()> {
        let (n, b, w) = (self.n, self.b, self.b + 1);
        for j in 0..n {
            let j0 = j.saturating_sub(b);
            // diagonal
            let rowj = &self.l[j * w..(j + 1) * w];
            let mut d = rowj[b];
            for k in j0..j {
                let v = rowj[k + b - j];
                d -= v * v;
            }
            if !(d > 0.0 && d.is_finite()) {
                return Err(SimError::Steady(format!(
                    "sheet Jacobian not positive definite at element {}",
                    self.perm[j]
                )));
            }
            let d = d.sqrt();
            self.l[j * w + b] = d;
            for i in j + 1..(j + b + 1).min(n) {
                let k0 = i.saturating_sub(b);
                let mut s = self.l[i * w + j + b - i];
                for k in k0..j {
                    s -= self.l[i * w + k + b - i] * self.l[j * w + k + b - j];
                }
                self.l[i * w + j + b - i] = s / d;
            }
        }
        Ok(())
    }

    /// Solve (L L^T) x = rhs in place; rhs and x in element order.
    fn solve(&self, rhs: &mut [f64], work: &mut [f64]) {
        let (n, b, w) = (self.n, self.b, self.b + 1);
        for p in 0..n {
            work[p] = rhs[self.perm[p]];
        }
        for p in 0..n {
            let row = &self.l[p * w..(p + 1) * w];
            let mut s = work[p];
            for k in p.saturating_sub(b)..p {
                s -= row[k + b - p] * work[k];
            }
            work[p] = s / row[b];
        }
        for p in (0..n).rev() {
            let row = &self.l[p * w..(p + 1) * w];
            let x = work[p] / row[b];
            work[p] = x;
            for k in p.saturating_sub(b)..p {
                work[k] -= row[k + b - p] * x;
            }
        }
        for p in 0..n {
            rhs[self.perm[p]] = work[p];
        }
    }
}

fn solve_fixed_coupling(sim: &Simulator, cp: &Coupling, refs_k: &[f64], x0: &mut DVector<f64>) -> Result<usize> {
    let n = sim.n_elements();
    let nh = sim.n_heaters();
    let (nx, ny) = (sim.geometry().nx, sim.geometry().ny);
    let cfg = sim.config();
    let s = &cfg.sheet;
    let cx = s.conductivity_w_mk * s.thickness_m * sim.geometry().dy / sim.geometry().dx;
    let cy = s.conductivity_w_mk * s.thickness_m * sim.geometry().dx / sim.geometry().dy;
    let h_conv = sim.convective_conductances();
    // Clamp frame at its steady temperature T_f = (sum g_j T_j + G_l Ta) / (sum g_j + G_l): its
    // Jacobian term g_i g_k / G is rank one, u u^T with u = g / sqrt(G), handled by
    // Sherman-Morrison around the banded factor.
    let g_cl = sim.clamp_conductances();
    let clamp: Vec<usize> = (0..n).filter(|&i| g_cl[i] > 0.0).collect();
    let g_tot = g_cl.iter().sum::<f64>() + cfg.clamp.frame_loss_w_k;
    let u_cl: Vec<f64> = g_cl.iter().map(|g| g / g_tot.sqrt()).collect();
    let ta = cfg.ambient_k();
    let ta4 = ta.powi(4);
    let zw = sim.camera().zone_weights();
    let m = n + nh;
    let nbrs = |i: usize| {
        let (ix, iy) = (i % nx, i / nx);
        [
            (ix > 0, i.wrapping_sub(1), cx),
            (ix + 1 < nx, i + 1, cx),
            (iy > 0, i.wrapping_sub(nx), cy),
            (iy + 1 < ny, i + nx, cy),
        ]
    };
    // residual; with `band`, also -A (the negated sheet block of the Jacobian) into it
    let residual = |x: &DVector<f64>, r: &mut DVector<f64>, band: Option<&mut BandedSpd>| {
        let mut band = band;
        if let Some(bm) = band.as_deref_mut() {
            bm.clear();
        }
        // sum_h g_hi v_h, through the simulator's own coupling (dense or sparse)
        let mut tiles = Vec::new();
        cp.absorb(&x.as_slice()[n..], &mut r.as_mut_slice()[..n], &mut tiles);
        let t_frame = if clamp.is_empty() {
            ta
        } else {
            (clamp.iter().map(|&j| g_cl[j] * x[j]).sum::<f64>() + cfg.clamp.frame_loss_w_k * ta) / g_tot
        };
        for i in 0..n {
            let ti = x[i];
            let t3 = ti * ti * ti;
            let h_a = h_conv[i];
            let mut q = r[i] - (cp.g_sum[i] + cp.loss[i]) * t3 * ti + cp.loss[i] * ta4 - h_a * (ti - ta);
            let mut d = -4.0 * (cp.g_sum[i] + cp.loss[i]) * t3 - h_a;
            if g_cl[i] > 0.0 {
                q += g_cl[i] * (t_frame - ti);
                d -= g_cl[i];
            }
            for (ok, j_idx, c) in nbrs(i) {
                if ok {
                    q += c * (x[j_idx] - ti);
                    d -= c;
                    if j_idx < i {
                        if let Some(bm) = band.as_deref_mut() {
                            bm.add(i, j_idx, -c);
                        }
                    }
                }
            }
            if let Some(bm) = band.as_deref_mut() {
                bm.add(i, i, -d);
            }
            r[i] = q;
        }
        for z in 0..nh {
            let (weights, bg) = &zw[z];
            let mut v = bg * ta - refs_k[z];
            for &(i, w) in weights {
                v += w * x[i];
            }
            r[n + z] = v;
        }
    };
    let mut band = BandedSpd::new(nx, ny);
    let mut work = vec![0.0; n];
    // (M - u u^T)^-1 b = M^-1 b + w (u . M^-1 b) / (1 - u . w),  w = M^-1 u  (M = banded -A)
    let mut w_cl = vec![0.0; n];
    let mut sm_den = 1.0;
    let solve = |band: &BandedSpd, w_cl: &[f64], sm_den: f64, b: &mut [f64], work: &mut [f64]| {
        band.solve(b, work);
        if !clamp.is_empty() {
            let s = clamp.iter().map(|&i| u_cl[i] * b[i]).sum::<f64>() / sm_den;
            for (bi, wi) in b.iter_mut().zip(w_cl) {
                *bi += wi * s;
            }
        }
    };
    let mut r = DVector::zeros(m);
    let mut r_try = DVector::zeros(m);
    // Y = (-A)^-1 G, column per heater (constant G, refactored A each step)
    let mut y = vec![0.0; n * nh];
    let mut schur = DMatrix::zeros(nh, nh);
    for it in 0..100 {
        residual(x0, &mut r, Some(&mut band));
        band.factor()?;
        if !clamp.is_empty() {
            w_cl.copy_from_slice(&u_cl);
            band.solve(&mut w_cl, &mut work);
            sm_den = 1.0 - clamp.iter().map(|&i| u_cl[i] * w_cl[i]).sum::<f64>();
            if sm_den.is_nan() || sm_den <= 0.0 {
                return Err(SimError::Steady("sheet Jacobian with the clamp frame not definite".into()));
            }
        }
        for h in 0..nh {
            cp.heater_column(h, &mut y[h * n..(h + 1) * n]);
        }
        for h in 0..nh {
            solve(&band, &w_cl, sm_den, &mut y[h * n..(h + 1) * n], &mut work);
        }
        // A dt + G dv = -r1, C dt = -r2  with  A = -M:  dt = M^-1 (r1 + G dv),
        // so (C M^-1 G) dv = -r2 - C M^-1 r1.
        let mut m_r1: Vec<f64> = r.rows(0, n).iter().copied().collect();
        solve(&band, &w_cl, sm_den, &mut m_r1, &mut work);
        let mut rhs = DVector::zeros(nh);
        for z in 0..nh {
            let weights = &zw[z].0;
            let mut acc = -r[n + z];
            for &(i, w) in weights {
                acc -= w * m_r1[i];
            }
            rhs[z] = acc;
            for h in 0..nh {
                let col = &y[h * n..(h + 1) * n];
                schur[(z, h)] = weights.iter().map(|&(i, w)| w * col[i]).sum::<f64>();
            }
        }
        let dv = schur.clone().lu().solve(&rhs).ok_or_else(|| SimError::Steady("singular Schur complement".into()))?;
        let mut dx = DVector::zeros(m);
        for i in 0..n {
            dx[i] = m_r1[i] + (0..nh).map(|h| y[h * n + i] * dv[h]).sum::<f64>();
        }
        for h in 0..nh {
            dx[n + h] = dv[h];
        }
        let v_scale = x0.rows(n, nh).amax().max(ta4);
        let dt_max = dx.rows(0, n).amax();
        if dt_max < 1e-9 && dv.amax() < 1e-12 * v_scale {
            *x0 += dx;
            return Ok(it + 1);
        }
        // Backtracking keeps every sheet temperature positive and the residual decreasing;
        // residual rows are scaled (W vs K) so neither block dominates the merit.
        let merit = |r: &DVector<f64>| {
            let h_max = h_conv.iter().cloned().fold(0.0, f64::max);
            let ws = 1.0 / (cp.g_sum.iter().cloned().fold(0.0, f64::max) * 4.0 * 700f64.powi(3) + h_max);
            (r.rows(0, n).norm_squared() * ws * ws + r.rows(n, nh).norm_squared()).sqrt()
        };
        let r0 = merit(&r);
        let mut lam = 1.0;
        loop {
            let x_try = &*x0 + lam * &dx;
            if x_try.rows(0, n).iter().all(|&v| v > 1.0) {
                residual(&x_try, &mut r_try, None);
                if merit(&r_try) < r0 || lam < 1e-4 {
                    *x0 = x_try;
                    break;
                }
            }
            lam *= 0.5;
            if lam < 1e-6 {
                return Err(SimError::Steady("line search failed".into()));
            }
        }
    }
    Err(SimError::Steady("Newton did not converge in 100 iterations".into()))
}

/// Steady state holding `zone_refs_c` (deg C). Requires n_zones == n_heaters. With sag the
/// sag amplitude is iterated to a fixed point with the sheet mean temperature. Returns for
/// unreachable maps too (see [`SteadyState::powers_w`]).
pub fn steady_state(cfg: &PlantConfig, zone_refs_c: &[f64]) -> Result<SteadyState> {
    let sim = Simulator::new(cfg.clone(), 0)?;
    let n = sim.n_elements();
    let nh = sim.n_heaters();
    if sim.n_zones() != nh {
        return Err(invalid(
            "zones.rows*zones.cols",
            sim.n_zones(),
            format!("= n_heaters = {nh} for the steady-state inverse"),
        ));
    }
    check_len("zone_refs_c", zone_refs_c.len(), nh)?;
    for (z, &v) in zone_refs_c.iter().enumerate() {
        if !(v.is_finite() && v > cfg.environment.ambient_c && v < 2000.0) {
            return Err(invalid(
                &format!("zone_refs_c[{z}]"),
                v,
                format!("finite value in ({}, 2000) C", cfg.environment.ambient_c),
            ));
        }
    }
    let refs_k: Vec<f64> = zone_refs_c.iter().map(|v| v + KELVIN).collect();
    // Start: each element at its zone's reference, heaters hot.
    let mut x = DVector::zeros(n + nh);
    let (zr, zc) = (cfg.zones.rows, cfg.zones.cols);
    for i in 0..n {
        let (ix, iy) = (i % sim.geometry().nx, i / sim.geometry().nx);
        let z = (iy * zr / sim.geometry().ny) * zc + ix * zc / sim.geometry().nx;
        x[i] = refs_k[z];
    }
    for h in 0..nh {
        x[n + h] = 700f64.powi(4);
    }
    let mut iters = 0;
    let mut s_prev = f64::NAN;
    let mut cp = sim.coupling().clone();
    for _ in 0..60 {
        iters += solve_fixed_coupling(&sim, &cp, &refs_k, &mut x)?;
        if !cfg.sag.enabled {
            break;
        }
        let t_mean = x.rows(0, n).mean() - KELVIN;
        let s = sag_amplitude(cfg, t_mean);
        if (s - s_prev).abs() < 1e-12 {
            break;
        }
        s_prev = s;
        cp = Coupling::new(cfg, sim.geometry(), s);
    }
    let h = &cfg.heaters;
    let ta = cfg.ambient_k();
    let ta4 = ta.powi(4);
    let v: Vec<f64> = (0..nh).map(|i| x[n + i]).collect();
    let heater_k: Vec<f64> = v.iter().map(|&v| if v >= 0.0 { v.powf(0.25) } else { f64::NAN }).collect();
    // Heat balance gives the heat received; the command is that over the heater's factor. For
    // v < 0 the linear loss term uses -|v|^(1/4) so the power stays monotone in v (it is below 0
    // there anyway: unreachable).
    let factors = cfg.heater_power_factors();
    let loss_f = cfg.heater_loss_factors();
    let powers_w = v
        .iter()
        .zip(factors.iter().zip(&loss_f))
        .map(|(&v, (&f, &l))| {
            let th = v.signum() * v.abs().powf(0.25);
            l * (h.loss_rad_w_k4 * (v - ta4) + h.loss_lin_w_k * (th - ta)) / f
        })
        .collect();
    Ok(SteadyState { powers_w, sheet_k: x.rows(0, n).iter().copied().collect(), heater_k, newton_iterations: iters })
}

/// Which heaters a map needs outside [0, p_max]: (heater, power) pairs, empty when reachable.
pub fn out_of_bounds(cfg: &PlantConfig, powers_w: &[f64]) -> Vec<(usize, f64)> {
    let pmax = cfg.heaters.p_max_w;
    powers_w.iter().copied().enumerate().filter(|(_, p)| !(0.0..=pmax).contains(p)).collect()
}

/// Powers holding the map, or an error naming every heater outside [0, p_max] and which way:
/// "above p_max" (its zone, or its neighbours, are asked to be hotter than full power makes
/// them) or "below 0 W" (the zone is asked to be colder than its neighbours' heat leaves it).
pub fn steady_state_powers(cfg: &PlantConfig, zone_refs_c: &[f64]) -> Result<Vec<f64>> {
    let ss = steady_state(cfg, zone_refs_c)?;
    let pmax = cfg.heaters.p_max_w;
    let bad = out_of_bounds(cfg, &ss.powers_w);
    if !bad.is_empty() {
        let list: Vec<String> = bad
            .iter()
            .map(|&(h, p)| {
                let way = if p > pmax { "above p_max" } else { "below 0 W" };
                format!("heater {h}: {p:.1} W ({way})")
            })
            .collect();
        return Err(invalid(
            "zone_refs_c",
            format!("{zone_refs_c:?}"),
            format!("a map reachable with powers in [0, {pmax}] W; unreachable: needs {}", list.join(", ")),
        ));
    }
    Ok(ss.powers_w)
}
