//! The sparse radiative coupling (`solver.coupling_radius_m` > 0) against the dense one: the
//! same bits when the windows cover the sheet, the far field inside its closed-form bound, the
//! sheet's radiative power exactly the dense model's in every step, the steady state of the
//! sparse plant, and the key's validation.
use sheet_sim::steady::steady_state_powers;
use sheet_sim::viewfactor::parallel_rect;
use sheet_sim::{PlantConfig, SimError, Simulator};
mod common;
use common::bank4x3;

fn lcg(seed: &mut u64) -> f64 {
    *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    (*seed >> 11) as f64 / (1u64 << 53) as f64
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// A hot random state and random powers, stepped `steps` times of 1 s.
fn run(cfg: &PlantConfig, steps: usize) -> Simulator {
    let mut sim = Simulator::new(cfg.clone(), 3).unwrap();
    let mut s = 11u64;
    let t: Vec<f64> = (0..sim.n_elements()).map(|_| 380.0 + 40.0 * lcg(&mut s)).collect();
    let th: Vec<f64> = (0..sim.n_heaters()).map(|_| 450.0 + 400.0 * lcg(&mut s)).collect();
    sim.set_state(&t, &th).unwrap();
    for k in 0..steps {
        if k % 20 == 0 {
            let p: Vec<f64> = (0..sim.n_heaters()).map(|_| 500.0 * lcg(&mut s)).collect();
            sim.apply(&p).unwrap();
        }
        sim.step(1.0);
    }
    sim
}

/// The paper's bank shifted off the element grid (no shared kernel: the windows hold their own
/// view factors, as with sag).
fn off_grid() -> PlantConfig {
    let mut cfg = PlantConfig::default();
    cfg.heaters.pitch_x_m = 0.2475; // 9.9 elements
    cfg
}

#[test]
fn windows_covering_the_sheet_give_the_dense_bits() {
    // packed windows, flat: the same bits as the dense coupling
    let base = off_grid();
    let mut cover = base.clone();
    cover.solver.coupling_radius_m = 100.0;
    let (d, s) = (run(&base, 200), run(&cover, 200));
    assert!(s.coupling().kernel.is_none() && s.coupling().far.as_ref().unwrap().heater.is_empty());
    assert_eq!(s.coupling().n_exact_pairs(), d.coupling().n_exact_pairs());
    assert_eq!(bits(s.sheet_k()), bits(d.sheet_k()));
    assert_eq!(bits(s.heater_k()), bits(d.heater_k()));
    assert_eq!(s.ledger(), d.ledger());
    // the shared kernel (paper's plant and the reduced bank, both on the grid): its view
    // factors are the same function at shifted coordinates, equal to rounding
    for base in [PlantConfig::default(), bank4x3()] {
        let mut cover = base.clone();
        cover.solver.coupling_radius_m = 100.0;
        let (d, s) = (run(&base, 200), run(&cover, 200));
        assert!(s.coupling().kernel.is_some());
        assert_eq!(s.coupling().n_exact_pairs(), d.coupling().n_exact_pairs());
        for (a, b) in s.sheet_k().iter().zip(d.sheet_k()) {
            assert!((a - b).abs() <= 1e-12 * b, "{a} vs {b}");
        }
        let (vs, vd) = (s.coupling().view_factors_element_major(), d.coupling().view_factors_element_major());
        for (a, b) in vs.iter().zip(&vd) {
            assert!((a - b).abs() <= 1e-13 + 1e-12 * b, "{a} vs {b}");
        }
    }
    // with sag (the sparse table interpolates in the amplitude, the dense one in the gap) and
    // per-heater emissivities (summed in another order): equal to rounding
    let mut base = PlantConfig::default();
    base.sag.enabled = true;
    base.heaters.emissivity_factor = (0..15).map(|h| 0.9 + 0.01 * h as f64).collect();
    let mut cover = base.clone();
    cover.solver.coupling_radius_m = 100.0;
    let (d, s) = (run(&base, 200), run(&cover, 200));
    assert!(d.sag_amplitude_m() > 0.0 && s.coupling().kernel.is_none());
    for (a, b) in s.sheet_k().iter().zip(d.sheet_k()) {
        assert!((a - b).abs() < 1e-9, "{a} vs {b}");
    }
}

/// With the far heaters all equally hot the far field is exact element by element (and with
/// sag on, through the sparse sag table, too).
#[test]
fn equal_far_heaters_give_the_dense_step_per_element() {
    for sag in [false, true] {
        let mut base = bank4x3();
        base.sag.enabled = sag;
        base.sag.glass_transition_c = 20.0; // sagging from the start
        let mut cfg = base.clone();
        cfg.solver.coupling_radius_m = 0.15;
        let mut d = Simulator::new(base, 0).unwrap();
        let mut sp = Simulator::new(cfg, 0).unwrap();
        let mut s = 9u64;
        let t: Vec<f64> = (0..d.n_elements()).map(|_| 350.0 + 80.0 * lcg(&mut s)).collect();
        d.set_state(&t, &[700.0; 12]).unwrap();
        sp.set_state(&t, &[700.0; 12]).unwrap();
        assert_eq!(sag, sp.sag_amplitude_m() > 0.0);
        d.step(1.0);
        sp.step(1.0);
        for (i, (a, b)) in sp.sheet_k().iter().zip(d.sheet_k()).enumerate() {
            assert!((a - b).abs() <= 1e-9 * (b - t[i]).abs().max(1e-6), "sag {sag}, element {i}: {a} vs {b}");
        }
    }
}

/// Every far pair is at least R from the heater face in the plane, so an element's far view
/// factors sum to at most the view factor of a point to the plane outside a disk of radius R
/// at distance d: d^2 / (d^2 + R^2).
#[test]
fn far_field_share_is_inside_its_closed_form_bound() {
    let mut cfg = bank4x3();
    for r in [0.15, 0.25] {
        cfg.solver.coupling_radius_m = r;
        let sim = Simulator::new(cfg.clone(), 0).unwrap();
        let cp = sim.coupling();
        let far = cp.far.as_ref().unwrap();
        assert!(!far.heater.is_empty(), "radius {r}: no far field on this bank");
        let d = cfg.heaters.gap_m;
        let bound = d * d / (d * d + r * r);
        let g_per_f = cp.g_sum[0] / (0..12).map(|h| exact_f(&sim, h, 0)).sum::<f64>();
        for (i, &gt) in far.g_tail.iter().enumerate() {
            // independent: the exact view factors of the heaters outside the element's window
            let (ix, iy) = (i % sim.geometry().nx, i / sim.geometry().nx);
            let tail: f64 = (0..12).filter(|&h| !cp.windows[h].contains(ix, iy)).map(|h| exact_f(&sim, h, i)).sum();
            assert!((gt / g_per_f - tail).abs() <= 1e-12 + 1e-9 * tail, "element {i}: {} vs {tail}", gt / g_per_f);
            assert!(tail <= bound, "radius {r}, element {i}: far share {tail} above {bound}");
        }
        let (mx, mean) = cp.far_fraction();
        assert!(mx > 0.0 && mean <= mx && mx < 1.0, "{mx} {mean}");
    }
}

fn exact_f(sim: &Simulator, h: usize, i: usize) -> f64 {
    let g = sim.geometry();
    parallel_rect(&g.element(i), &g.heaters[h], sim.config().heaters.gap_m)
}

/// The far field moves radiation only within a tile: a step of the sparse plant gives the sheet
/// exactly the dense plant's energy (the other terms are identical), its tiles exactly the dense
/// tiles' energies, and each element less than its far coefficient times the heaters' spread of
/// theta^4 away from the dense value. The energy ledger closes.
#[test]
fn a_sparse_step_conserves_the_dense_energy_per_tile() {
    let base = bank4x3();
    let mut cfg = base.clone();
    cfg.solver.coupling_radius_m = 0.15;
    let mut s = 5u64;
    let mut d = Simulator::new(base, 0).unwrap();
    let mut sp = Simulator::new(cfg, 0).unwrap();
    let t: Vec<f64> = (0..d.n_elements()).map(|_| 350.0 + 80.0 * lcg(&mut s)).collect();
    let th: Vec<f64> = (0..12).map(|_| 400.0 + 500.0 * lcg(&mut s)).collect();
    d.set_state(&t, &th).unwrap();
    sp.set_state(&t, &th).unwrap();
    d.step(1.0);
    sp.step(1.0);
    let cap = d.element_capacity();
    let e_d: f64 = d.sheet_k().iter().zip(&t).map(|(a, b)| cap * (a - b)).sum();
    let e_s: f64 = sp.sheet_k().iter().zip(&t).map(|(a, b)| cap * (a - b)).sum();
    assert!(e_d.abs() > 1.0, "the step moved {e_d} J");
    assert!((e_s - e_d).abs() <= 1e-10 * e_d.abs().max(1.0), "sheet energy {e_s} vs dense {e_d}");
    let cp = sp.coupling();
    let far = cp.far.as_ref().unwrap();
    let mut tile_d = vec![0.0; far.ntx * far.nty];
    let mut tile_s = tile_d.clone();
    let th4: Vec<f64> = th.iter().map(|v| v.powi(4)).collect();
    let spread = th4.iter().cloned().fold(0.0, f64::max) - th4.iter().cloned().fold(f64::MAX, f64::min);
    for i in 0..d.n_elements() {
        let (a, b) = (cap * (d.sheet_k()[i] - t[i]), cap * (sp.sheet_k()[i] - t[i]));
        tile_d[far.tile_of[i] as usize] += a;
        tile_s[far.tile_of[i] as usize] += b;
        // the far field's share of the element's radiation, times the heaters' spread
        assert!((a - b).abs() <= far.g_tail[i] * spread, "element {i}: {b} vs {a}");
    }
    for (k, (a, b)) in tile_d.iter().zip(&tile_s).enumerate() {
        assert!((a - b).abs() <= 1e-9 * a.abs().max(1.0), "tile {k}: {b} vs dense {a}");
    }
    // and over many steps the ledger closes for the sparse plant (run() starts from the
    // sheet state its seed draws first, redrawn here)
    let sim = run(sp.config(), 300);
    let l = sim.ledger();
    let net = l.sheet_radiation + l.sheet_convection + l.sheet_loss + l.sheet_conduction;
    let mut s2 = 11u64;
    let t0: f64 = (0..sim.n_elements()).map(|_| 380.0 + 40.0 * lcg(&mut s2)).sum();
    let stored = cap * (sim.sheet_k().iter().sum::<f64>() - t0);
    assert!(((stored - net) / stored).abs() < 1e-9, "stored {stored} vs flows {net}");
}

#[test]
fn sparse_steady_state_holds_the_sparse_plant_and_stays_near_the_dense_one() {
    let base = bank4x3();
    let mut cfg = base.clone();
    cfg.solver.coupling_radius_m = 0.15;
    let refs = vec![140.0; 12];
    let p = steady_state_powers(&cfg, &refs).unwrap();
    let p_dense = steady_state_powers(&base, &refs).unwrap();
    let mut sim = Simulator::new(cfg, 0).unwrap();
    sim.apply(&p).unwrap();
    sim.advance(6000.0).unwrap();
    let mut z = vec![0.0; 12];
    sim.zone_temperatures(&mut z);
    for (k, v) in z.iter().enumerate() {
        assert!((v - 140.0).abs() < 0.1, "zone {k}: {v:.3} C after 6000 s");
    }
    for (h, (a, b)) in p.iter().zip(&p_dense).enumerate() {
        assert!((a - b).abs() < 0.02 * b, "heater {h}: {a:.2} W sparse vs {b:.2} W dense");
    }
}

#[test]
fn bad_radius_is_rejected_naming_the_key() {
    for bad in [-1.0, 0.1, 0.149, 101.0] {
        let mut cfg = PlantConfig::default();
        cfg.solver.coupling_radius_m = bad;
        let e = Simulator::new(cfg, 0).unwrap_err();
        assert!(matches!(&e, SimError::Invalid { name, .. } if name == "solver.coupling_radius_m"), "{e}");
        let msg = e.to_string();
        assert!(msg.contains(&format!("{bad}")) && msg.contains("0 (dense coupling)"), "{msg}");
    }
    let json = r#"{"solver": {"coupling_radius_m": 0.1}}"#;
    assert!(PlantConfig::from_json(json).unwrap_err().to_string().contains("solver.coupling_radius_m"));
    let mut ok = PlantConfig::default();
    ok.solver.coupling_radius_m = ok.heaters.gap_m;
    assert!(Simulator::new(ok, 0).is_ok());
}
