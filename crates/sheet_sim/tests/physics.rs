//! Conservation laws, analytic conduction decay, heater calibration, stability limit, camera.
use sheet_sim::config::KELVIN;
use sheet_sim::model::heater_steady_k;
use sheet_sim::{PlantConfig, SimError, Simulator};
use std::f64::consts::PI;

fn sheet_energy(sim: &Simulator) -> f64 {
    sim.element_capacity() * sim.sheet_k().iter().sum::<f64>()
}

fn lcg(seed: &mut u64) -> f64 {
    *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    (*seed >> 11) as f64 / (1u64 << 53) as f64
}

#[test]
fn conduction_alone_conserves_energy() {
    let mut cfg = PlantConfig::default();
    cfg.sheet.absorptivity = 0.0; // no radiation exchange or loss
    cfg.environment.h_top_w_m2k = 0.0;
    cfg.environment.h_bot_w_m2k = 0.0;
    cfg.sheet.conductivity_w_mk = 50.0; // fast mixing so the test means something
    let mut sim = Simulator::new(cfg, 0).unwrap();
    let mut s = 42u64;
    let t0: Vec<f64> = (0..sim.n_elements()).map(|_| 300.0 + 200.0 * lcg(&mut s)).collect();
    let th = vec![300.0; sim.n_heaters()];
    sim.set_state(&t0, &th).unwrap();
    let e0 = sheet_energy(&sim);
    let spread0 = t0.iter().cloned().fold(0.0, f64::max) - t0.iter().cloned().fold(1e9, f64::min);
    sim.advance(2000.0).unwrap();
    let e1 = sheet_energy(&sim);
    let t = sim.sheet_k();
    let spread1 = t.iter().cloned().fold(0.0, f64::max) - t.iter().cloned().fold(1e9, f64::min);
    assert!(spread1 < 0.5 * spread0, "conduction did not act: {spread0} -> {spread1}");
    assert!(((e1 - e0) / e0).abs() < 1e-10, "energy drift {}", (e1 - e0) / e0);
    assert!(sim.ledger().sheet_conduction.abs() < 1e-9 * e0);
}

#[test]
fn full_energy_balance_closes() {
    for sag in [false, true] {
        let mut cfg = PlantConfig::default();
        cfg.sag.enabled = sag;
        let mut sim = Simulator::new(cfg, 0).unwrap();
        let e0 = sheet_energy(&sim);
        let h0: f64 = sim.heater_k().iter().sum::<f64>() * sim.config().heaters.heat_capacity_j_k;
        let mut s = 7u64;
        for _ in 0..40 {
            let p: Vec<f64> = (0..15).map(|_| 500.0 * lcg(&mut s)).collect();
            sim.apply(&p).unwrap();
            sim.advance(30.0).unwrap();
        }
        let l = sim.ledger();
        let stored = sheet_energy(&sim) - e0;
        let net = l.sheet_radiation + l.sheet_convection + l.sheet_loss + l.sheet_conduction;
        assert!(stored > 1e5, "sheet barely heated: {stored} J");
        assert!(((stored - net) / stored).abs() < 1e-6, "sag {sag}: stored {stored} vs in-out {net}");
        let h_stored = sim.heater_k().iter().sum::<f64>() * sim.config().heaters.heat_capacity_j_k - h0;
        let h_net = l.heater_power + l.heater_loss;
        assert!(((h_stored - h_net) / h_stored).abs() < 1e-6, "heaters: {h_stored} vs {h_net}");
        if sag {
            assert!(sim.sag_amplitude_m() > 0.0, "sag never engaged");
        }
    }
}

/// cos(pi m (ix+1/2)/nx) cos(pi n (iy+1/2)/ny) is an exact eigenvector of the discrete
/// Laplacian with adiabatic (mirror) edges, eigenvalue (2-2cos(pi m/nx))/dx^2 + (..)/dy^2; the
/// amplitude decays at kappa times it. Checked against that discrete-Laplacian rate.
#[test]
fn sinusoidal_perturbation_decays_at_discrete_laplacian_rate() {
    let mut cfg = PlantConfig::default();
    cfg.sheet.absorptivity = 0.0;
    cfg.environment.h_top_w_m2k = 0.0;
    cfg.environment.h_bot_w_m2k = 0.0;
    let mut sim = Simulator::new(cfg.clone(), 0).unwrap();
    let (nx, ny) = (cfg.sheet.nx, cfg.sheet.ny);
    let (dx, dy) = (cfg.sheet.length_x_m / nx as f64, cfg.sheet.width_y_m / ny as f64);
    let (m, n) = (5.0, 3.0);
    let shape: Vec<f64> = (0..nx * ny)
        .map(|i| {
            (PI * m * ((i % nx) as f64 + 0.5) / nx as f64).cos() * (PI * n * ((i / nx) as f64 + 0.5) / ny as f64).cos()
        })
        .collect();
    let t0: Vec<f64> = shape.iter().map(|s| 400.0 + 10.0 * s).collect();
    sim.set_state(&t0, &[300.0; 15]).unwrap();
    let kappa = cfg.sheet.conductivity_w_mk / (cfg.sheet.density_kg_m3 * cfg.sheet.specific_heat_j_kgk);
    let lam =
        (2.0 - 2.0 * (PI * m / nx as f64).cos()) / (dx * dx) + (2.0 - 2.0 * (PI * n / ny as f64).cos()) / (dy * dy);
    let t_end = 1.0 / (kappa * lam); // one e-folding
    sim.advance(t_end).unwrap();
    let norm: f64 = shape.iter().map(|s| s * s).sum();
    let amp = sim.sheet_k().iter().zip(&shape).map(|(t, s)| (t - 400.0) * s).sum::<f64>() / norm;
    let expected = 10.0 * (-1.0f64).exp();
    assert!(((amp - expected) / expected).abs() < 0.01, "amplitude {amp}, expected {expected}");
    // and it stays a pure mode (no leakage into the mean)
    let mean = sim.sheet_k().iter().sum::<f64>() / (nx * ny) as f64;
    assert!((mean - 400.0).abs() < 1e-9);
}

fn heater_only(p: f64, theta0_c: f64, times: &[f64]) -> Vec<f64> {
    let mut sim = Simulator::new(PlantConfig::default(), 0).unwrap();
    let t = sim.sheet_k().to_vec();
    sim.set_state(&t, &[theta0_c + KELVIN; 15]).unwrap();
    sim.apply(&[p; 15]).unwrap();
    let mut out = Vec::new();
    let mut now = 0.0;
    for &t in times {
        sim.advance(t - now).unwrap();
        now = t;
        out.push(sim.heater_k()[0] - KELVIN);
    }
    out
}

#[test]
fn heater_steady_temperatures_match_ceramicx_curve() {
    let cfg = PlantConfig::default();
    for (p, curve) in [(150.0, 272.0), (250.0, 350.0), (400.0, 478.0), (500.0, 515.0)] {
        let th = heater_steady_k(&cfg, p) - KELVIN;
        assert!(((th - curve) / curve).abs() < 0.05, "{p} W: {th} C vs {curve} C");
        let sim = heater_only(p, 21.0, &[5000.0])[0];
        assert!((sim - th).abs() < 1e-3, "simulated {sim} vs steady {th}");
    }
}

#[test]
fn heater_transients_match_ceramicx_curve() {
    let heat = [(93.0, 303.0), (214.0, 448.0), (274.0, 482.0), (530.0, 515.0)];
    let got = heater_only(500.0, 21.7, &heat.map(|x| x.0));
    for ((t, curve), g) in heat.iter().zip(got) {
        assert!(((g - curve) / curve).abs() < 0.15, "heat-up t={t}: {g} vs {curve}");
    }
    let cool = [(116.0, 325.0), (211.0, 233.0), (376.0, 143.0), (874.0, 50.0)];
    let got = heater_only(0.0, 507.0, &cool.map(|x| x.0));
    for ((t, curve), g) in cool.iter().zip(got) {
        assert!(((g - curve) / curve).abs() < 0.15, "cool-down t={t}: {g} vs {curve}");
    }
}

#[test]
fn dt_above_stability_limit_is_an_error() {
    let sim = Simulator::new(PlantConfig::default(), 0).unwrap();
    let limit = sim.stability_limit_s();
    assert!(limit > 1.0 && limit < 1e3);
    let mut cfg = PlantConfig::default();
    cfg.solver.dt_s = limit * 1.01;
    match Simulator::new(cfg, 0) {
        Err(SimError::Invalid { name, .. }) => assert_eq!(name, "solver.dt_s"),
        other => panic!("expected an error, got {other:?}"),
    }
    // At the limit, a hot start at full power stays bounded and smooth.
    let mut cfg = PlantConfig::default();
    cfg.solver.dt_s = limit;
    let mut sim = Simulator::new(cfg, 0).unwrap();
    sim.apply(&[500.0; 15]).unwrap();
    sim.advance(3000.0).unwrap();
    let tmax = heater_steady_k(sim.config(), 500.0);
    assert!(sim.heater_k().iter().all(|&t| (t - tmax).abs() < 0.5));
    assert!(sim.sheet_k().iter().all(|&t| t > 290.0 && t < tmax));
}

#[test]
fn camera_uniform_field_and_noise() {
    let mut cfg = PlantConfig::default();
    cfg.camera.netd_k = 0.0;
    let mut sim = Simulator::new(cfg.clone(), 3).unwrap();
    let t = 273.15 + 123.456;
    sim.set_state(&vec![t; sim.n_elements()], &[300.0; 15]).unwrap();
    let mut z = vec![0.0; 15];
    sim.zone_temperatures(&mut z);
    for v in &z {
        assert!((v + KELVIN - t).abs() <= 0.02 + 1e-9, "{v}");
    }
    cfg.camera.netd_k = 0.05;
    let mut sim = Simulator::new(cfg, 3).unwrap();
    sim.set_state(&vec![t; sim.n_elements()], &[300.0; 15]).unwrap();
    let f = sim.read_frame();
    let roi = sim.camera().rois[7];
    let vals: Vec<f64> = (roi.row0..roi.row1)
        .flat_map(|r| (roi.col0..roi.col1).map(move |c| (r, c)))
        .map(|(r, c)| f[r * 320 + c] as f64 * 0.04)
        .collect();
    let n = vals.len() as f64;
    let mean = vals.iter().sum::<f64>() / n;
    let std = (vals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
    // NETD plus quantisation noise (step^2/12)
    let expected = (0.05f64.powi(2) + 0.04f64.powi(2) / 12.0).sqrt();
    assert!((std - expected).abs() < 0.05 * expected, "std {std} vs {expected}");
    assert!((mean - t).abs() < 4.0 * expected / n.sqrt() + 1e-3);
}
