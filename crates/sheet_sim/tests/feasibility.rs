//! The paper's simulator reference map is reachable in steady state with margin.
use sheet_sim::steady::steady_state;
use sheet_sim::PlantConfig;

pub const PAPER_SIM_REFERENCE_C: [f64; 15] =
    [165.5, 130.3, 118.2, 167.5, 127.6, 117.0, 165.4, 125.5, 114.8, 166.9, 129.8, 117.1, 167.0, 136.3, 119.7];

#[test]
fn paper_reference_map_reachable_with_headroom() {
    let cfg = PlantConfig::default();
    let ss = steady_state(&cfg, &PAPER_SIM_REFERENCE_C).unwrap();
    let pmax = cfg.heaters.p_max_w;
    let busiest = ss.powers_w.iter().cloned().fold(f64::MIN, f64::max);
    let least = ss.powers_w.iter().cloned().fold(f64::MAX, f64::min);
    println!("steady powers {:?}", ss.powers_w.iter().map(|p| format!("{p:.1}")).collect::<Vec<_>>());
    println!("busiest {busiest:.1} W (headroom {:.1} %), least {least:.1} W", 100.0 * (1.0 - busiest / pmax));
    assert!(least >= 0.0, "a heater would need negative power: {least}");
    assert!(busiest <= 0.85 * pmax, "busiest heater {busiest} W leaves < 15 % headroom");
    // The powers really hold the map: simulate to steady state from the solved state's powers.
    let mut sim = sheet_sim::Simulator::new(cfg.clone(), 0).unwrap();
    sim.set_state(&ss.sheet_k, &ss.heater_k).unwrap();
    sim.apply(&ss.powers_w).unwrap();
    sim.advance(600.0).unwrap();
    let mut z = vec![0.0; 15];
    // noise-free check via the weights: compare sheet drift instead
    let drift = sim.sheet_k().iter().zip(&ss.sheet_k).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    assert!(drift < 1e-6, "steady state drifts by {drift} K in 600 s");
    sim.zone_temperatures(&mut z);
    for (a, b) in z.iter().zip(PAPER_SIM_REFERENCE_C) {
        assert!((a - b).abs() < 0.1, "zone {a} vs reference {b}");
    }
}
