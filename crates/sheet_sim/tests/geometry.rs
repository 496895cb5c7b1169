//! Configurable geometry: sag view factors, a 16 x 15 bank on a large sheet, zone layout.
use sheet_sim::model::{Coupling, Geometry, SagTable, SAG_CHEB_DEGREE};
use sheet_sim::steady::steady_state;
use sheet_sim::{PlantConfig, Simulator};

#[test]
fn chebyshev_sag_view_factors_match_exact_c13() {
    let mut cfg = PlantConfig::default();
    cfg.sheet.nx = 15;
    cfg.sheet.ny = 10;
    cfg.sag.enabled = true;
    let geo = Geometry::new(&cfg);
    let tab = SagTable::new(&cfg, &geo);
    let mut f = Vec::new();
    for s in [0.0, 0.003, 0.0111, 0.02, cfg.sag.max_m] {
        tab.eval(&geo, s, 15, &mut f);
        let exact = Coupling::new(&cfg, &geo, s);
        let err = f.iter().zip(&exact.f).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(err < 1e-13, "degree {SAG_CHEB_DEGREE}, s = {s}: max abs error {err}");
    }
}

#[test]
fn sag_moves_the_sheet_away_and_lowers_absorbed_power() {
    let mut cfg = PlantConfig::default();
    cfg.sag.enabled = true;
    let mut sim = Simulator::new(cfg.clone(), 0).unwrap();
    let flat_sum: f64 = sim.coupling().f.iter().sum();
    let t = vec![273.15 + 160.0; sim.n_elements()];
    sim.set_state(&t, &[700.0; 15]).unwrap();
    let s = sim.sag_amplitude_m();
    let expect = cfg.sag.max_m * (1.0 - (-(160.0 - cfg.sag.glass_transition_c) / cfg.sag.softening_scale_k).exp());
    assert!((s - expect).abs() < 1e-15);
    let sag_sum: f64 = sim.coupling().f.iter().sum();
    assert!(sag_sum < flat_sum);
    // Below the glass transition there is no sag at all.
    let t = vec![273.15 + 70.0; sim.n_elements()];
    sim.set_state(&t, &[700.0; 15]).unwrap();
    assert_eq!(sim.sag_amplitude_m(), 0.0);
    // The steady map costs more power with sag than without.
    let refs = [150.0; 15];
    let flat = steady_state(&PlantConfig::default(), &refs).unwrap();
    let sag = steady_state(&cfg, &refs).unwrap();
    assert!(sag.powers_w.iter().sum::<f64>() > flat.powers_w.iter().sum::<f64>());
}

#[test]
fn sixteen_by_fifteen_bank_on_a_large_sheet() {
    let mut cfg = PlantConfig::default();
    cfg.heaters.rows = 16;
    cfg.heaters.cols = 15;
    cfg.zones.rows = 16;
    cfg.zones.cols = 15;
    cfg.sheet.length_x_m = 15.0 * 0.25;
    cfg.sheet.width_y_m = 16.0 * 0.1;
    cfg.sheet.nx = 45;
    cfg.sheet.ny = 32;
    let mut sim = Simulator::new(cfg.clone(), 1).unwrap();
    assert_eq!((sim.n_heaters(), sim.n_zones()), (240, 240));
    // Heater index = row * cols + col: heater 15 is the first of row 1, one pitch further in y.
    let (h0, h15) = (sim.geometry().heaters[0], sim.geometry().heaters[15]);
    assert!((h15.y0 - h0.y0 - 0.1).abs() < 1e-12 && (h15.x0 - h0.x0).abs() < 1e-12);
    let mut p = vec![0.0; 240];
    p[7 * 15 + 7] = 500.0;
    sim.apply(&p).unwrap();
    sim.advance(600.0).unwrap();
    let mut z = vec![0.0; 240];
    sim.zone_temperatures(&mut z);
    let hottest = z.iter().enumerate().fold((0, f64::MIN), |a, (i, &v)| if v > a.1 { (i, v) } else { a });
    assert_eq!(hottest.0, 7 * 15 + 7, "the zone under the only powered heater is the hottest");
    assert!(z[0] < 22.0, "a far corner stays near ambient: {}", z[0]);
}
