//! `heaters.power_factor`: the heat element h receives is factor[h] x the commanded power.
use sheet_sim::config::KELVIN;
use sheet_sim::model::heater_steady_k;
use sheet_sim::steady::steady_state;
use sheet_sim::{PlantConfig, SimError, Simulator};

fn factors() -> Vec<f64> {
    (0..15).map(|h| 0.9 + 0.015 * h as f64).collect()
}

/// A heater at factor f and command P settles where the loss balance a(th^4-Ta^4)+b(th-Ta)
/// has the root for f*P (the independent closed-form root of `heater_steady_k`), and not at P's.
#[test]
fn steady_heater_temperature_at_factor_f_equals_factor_one_at_f_times_p() {
    let mut cfg = PlantConfig::default();
    cfg.heaters.power_factor = factors();
    let mut sim = Simulator::new(cfg.clone(), 0).unwrap();
    let p = 300.0;
    sim.apply(&[p; 15]).unwrap();
    sim.advance(6000.0).unwrap();
    let nominal = PlantConfig::default();
    for (h, &f) in factors().iter().enumerate() {
        let want = heater_steady_k(&nominal, f * p);
        let got = sim.heater_k()[h];
        assert!((got - want).abs() < 1e-3, "heater {h} f={f}: {got} K vs {want} K");
    }
    // The spread is real: the weakest and strongest heaters differ by more than 10 K.
    let k = sim.heater_k();
    assert!(k[14] - k[0] > 10.0, "{} vs {}", k[14] - KELVIN, k[0] - KELVIN);
}

#[test]
fn energy_ledger_counts_the_heat_received() {
    let mut cfg = PlantConfig::default();
    cfg.heaters.power_factor = factors();
    let mut sim = Simulator::new(cfg, 0).unwrap();
    let h0: f64 = sim.heater_k().iter().sum::<f64>() * sim.config().heaters.heat_capacity_j_k;
    sim.apply(&[200.0; 15]).unwrap();
    sim.advance(600.0).unwrap();
    let l = sim.ledger();
    let received: f64 = factors().iter().map(|f| 200.0 * f * 600.0).sum();
    assert!((l.heater_power - received).abs() < 1e-6 * received, "{} vs {received}", l.heater_power);
    let h_stored = sim.heater_k().iter().sum::<f64>() * sim.config().heaters.heat_capacity_j_k - h0;
    assert!(((h_stored - (l.heater_power + l.heater_loss)) / h_stored).abs() < 1e-6);
}

/// The steady-state inverse returns commands: factor x command is the nominal heat.
#[test]
fn steady_state_commands_divide_by_the_factor() {
    let refs =
        [120.0, 110.0, 105.0, 121.0, 111.0, 104.0, 119.0, 110.0, 106.0, 120.0, 112.0, 105.0, 121.0, 110.0, 104.0];
    let nominal = steady_state(&PlantConfig::default(), &refs).unwrap();
    let mut cfg = PlantConfig::default();
    cfg.heaters.power_factor = factors();
    let spread = steady_state(&cfg, &refs).unwrap();
    for (h, f) in factors().iter().enumerate() {
        let (a, b) = (nominal.powers_w[h], spread.powers_w[h] * f);
        assert!((a - b).abs() < 1e-6 * a, "heater {h}: {a} vs {b}");
    }
}

#[test]
fn empty_or_all_ones_is_the_nominal_plant_bit_for_bit() {
    let mut ones = PlantConfig::default();
    ones.heaters.power_factor = vec![1.0; 15];
    let mut a = Simulator::new(PlantConfig::default(), 1).unwrap();
    let mut b = Simulator::new(ones, 1).unwrap();
    let p: Vec<f64> = (0..15).map(|h| 100.0 + 20.0 * h as f64).collect();
    let seq: Vec<f64> = (0..20).flat_map(|_| p.clone()).collect();
    let za = a.run_sequence(&seq, 6.0).unwrap();
    let zb = b.run_sequence(&seq, 6.0).unwrap();
    assert_eq!(za.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), zb.iter().map(|v| v.to_bits()).collect::<Vec<_>>());
}

#[test]
fn invalid_factors_name_key_index_value_and_range() {
    let mut cfg = PlantConfig::default();
    cfg.heaters.power_factor = vec![1.0; 14];
    match cfg.validate() {
        Err(SimError::Invalid { name, .. }) => assert_eq!(name, "heaters.power_factor"),
        other => panic!("{other:?}"),
    }
    for bad in [0.0, -0.1, 2.5, f64::NAN] {
        let mut f = vec![1.0; 15];
        f[7] = bad;
        cfg.heaters.power_factor = f;
        let e = cfg.validate().unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("heaters.power_factor[7]") && msg.contains("(0, 2]"), "{msg}");
    }
}
