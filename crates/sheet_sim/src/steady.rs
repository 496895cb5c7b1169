//! Steady-state inverse problem: the heater powers that hold a zone temperature map.
//! Unknowns are the sheet temperatures and heater surface temperatures; equations are the
//! sheet energy balances (= 0) and the noise-free camera zone means (= reference). Newton with
//! the analytic Jacobian; heater powers then follow from the heater balance in closed form.
use crate::config::{PlantConfig, KELVIN};
use crate::error::{check_len, invalid, Result, SimError};
use crate::model::{sag_amplitude, Coupling, Simulator};
use nalgebra::{DMatrix, DVector};

#[derive(Debug, Clone)]
pub struct SteadyState {
    pub powers_w: Vec<f64>,
    pub sheet_k: Vec<f64>,
    pub heater_k: Vec<f64>,
    pub newton_iterations: usize,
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
    // Clamp frame at its steady temperature T_f = (sum g_j T_j + G_l Ta) / (sum g_j + G_l).
    let g_cl = sim.clamp_conductances();
    let clamp: Vec<usize> = (0..n).filter(|&i| g_cl[i] > 0.0).collect();
    let g_tot = g_cl.iter().sum::<f64>() + cfg.clamp.frame_loss_w_k;
    let ta = cfg.ambient_k();
    let ta4 = ta.powi(4);
    let zw = sim.camera().zone_weights();
    let m = n + nh;
    let residual = |x: &DVector<f64>, r: &mut DVector<f64>, jac: Option<&mut DMatrix<f64>>| {
        let mut jac = jac;
        if let Some(j) = jac.as_deref_mut() {
            j.fill(0.0);
        }
        let t_frame = if clamp.is_empty() {
            ta
        } else {
            (clamp.iter().map(|&j| g_cl[j] * x[j]).sum::<f64>() + cfg.clamp.frame_loss_w_k * ta) / g_tot
        };
        for i in 0..n {
            let ti = x[i];
            let t3 = ti * ti * ti;
            let h_a = h_conv[i];
            let mut q = -(cp.g_sum[i] + cp.loss[i]) * t3 * ti + cp.loss[i] * ta4 - h_a * (ti - ta);
            let mut d = -4.0 * (cp.g_sum[i] + cp.loss[i]) * t3 - h_a;
            if g_cl[i] > 0.0 {
                q += g_cl[i] * (t_frame - ti);
                d -= g_cl[i];
                if let Some(j) = jac.as_deref_mut() {
                    for &k in &clamp {
                        j[(i, k)] += g_cl[i] * g_cl[k] / g_tot;
                    }
                }
            }
            for h in 0..nh {
                let th = x[n + h];
                let g = cp.g[h * n + i];
                q += g * th.powi(4);
                if let Some(j) = jac.as_deref_mut() {
                    j[(i, n + h)] = 4.0 * g * th.powi(3);
                }
            }
            let (ix, iy) = (i % nx, i / nx);
            let nbrs = [
                (ix > 0, i.wrapping_sub(1), cx),
                (ix + 1 < nx, i + 1, cx),
                (iy > 0, i.wrapping_sub(nx), cy),
                (iy + 1 < ny, i + nx, cy),
            ];
            for (ok, j_idx, c) in nbrs {
                if ok {
                    q += c * (x[j_idx] - ti);
                    d -= c;
                    if let Some(j) = jac.as_deref_mut() {
                        j[(i, j_idx)] += c;
                    }
                }
            }
            if let Some(j) = jac.as_deref_mut() {
                j[(i, i)] += d;
            }
            r[i] = q;
        }
        for z in 0..nh {
            let (weights, bg) = &zw[z];
            let mut v = bg * ta - refs_k[z];
            for &(i, w) in weights {
                v += w * x[i];
                if let Some(j) = jac.as_deref_mut() {
                    j[(n + z, i)] = w;
                }
            }
            r[n + z] = v;
        }
    };
    let mut r = DVector::zeros(m);
    let mut jac = DMatrix::zeros(m, m);
    let mut r_try = DVector::zeros(m);
    for it in 0..100 {
        residual(x0, &mut r, Some(&mut jac));
        let lu = jac.clone().lu();
        let dx = lu.solve(&(-&r)).ok_or_else(|| SimError::Steady("singular Jacobian".into()))?;
        if dx.amax() < 1e-9 {
            *x0 += dx;
            return Ok(it + 1);
        }
        // Backtracking keeps every temperature positive and the residual decreasing.
        let mut lam = 1.0;
        let r0 = r.norm();
        loop {
            let x_try = &*x0 + lam * &dx;
            if x_try.iter().all(|&v| v > 1.0) {
                residual(&x_try, &mut r_try, None);
                if r_try.norm() < r0 || lam < 1e-4 {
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
/// sag amplitude is iterated to a fixed point with the sheet mean temperature.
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
        x[n + h] = 700.0;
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
    let heater_k: Vec<f64> = (0..nh).map(|i| x[n + i]).collect();
    // Heat balance gives the heat received; the command is that over the heater's factor.
    let factors = cfg.heater_power_factors();
    let loss_f = cfg.heater_loss_factors();
    let powers_w = heater_k
        .iter()
        .zip(factors.iter().zip(&loss_f))
        .map(|(&th, (&f, &l))| l * (h.loss_rad_w_k4 * (th.powi(4) - ta.powi(4)) + h.loss_lin_w_k * (th - ta)) / f)
        .collect();
    Ok(SteadyState { powers_w, sheet_k: x.rows(0, n).iter().copied().collect(), heater_k, newton_iterations: iters })
}

/// Powers holding the map, or an error naming every heater outside [0, p_max].
pub fn steady_state_powers(cfg: &PlantConfig, zone_refs_c: &[f64]) -> Result<Vec<f64>> {
    let ss = steady_state(cfg, zone_refs_c)?;
    let pmax = cfg.heaters.p_max_w;
    let bad: Vec<String> = ss
        .powers_w
        .iter()
        .enumerate()
        .filter(|(_, &p)| !(0.0..=pmax).contains(&p))
        .map(|(h, p)| format!("heater {h}: {p:.1} W"))
        .collect();
    if !bad.is_empty() {
        return Err(invalid(
            "zone_refs_c",
            format!("{zone_refs_c:?}"),
            format!("a map reachable with powers in [0, {pmax}] W; needs {}", bad.join(", ")),
        ));
    }
    Ok(ss.powers_w)
}
