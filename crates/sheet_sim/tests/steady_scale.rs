//! The sparse steady-state inverse on a reduced bank (4 x 3): it holds the map in a long
//! open-loop run, and an unreachable map is reported with the heaters and the way it fails.
use sheet_sim::steady::{out_of_bounds, steady_state, steady_state_powers};
use sheet_sim::{PlantConfig, Simulator};
mod common;
use common::bank4x3;

fn settle(cfg: &PlantConfig, powers: &[f64], seconds: f64) -> Vec<f64> {
    let mut sim = Simulator::new(cfg.clone(), 0).unwrap();
    sim.apply(powers).unwrap();
    sim.advance(seconds).unwrap();
    let mut z = vec![0.0; sim.n_zones()];
    sim.zone_temperatures(&mut z);
    z
}

#[test]
fn steady_powers_hold_the_map_in_a_long_open_loop_run() {
    let cfg = bank4x3();
    // a map with a warmer middle (the edges lose more heat, so their heaters work harder)
    let refs: Vec<f64> = (0..12)
        .map(|z| 130.0 + 4.0 * (1.5 - ((z % 4) as f64 - 1.5).abs()) + 2.0 * (1.0 - ((z / 4) as f64 - 1.0).abs()))
        .collect();
    let p = steady_state_powers(&cfg, &refs).unwrap();
    assert!(p.iter().all(|&v| v > 0.0 && v < cfg.heaters.p_max_w));
    // from a cold start, the simulator's own time stepping reaches the map
    let z = settle(&cfg, &p, 6000.0);
    for (k, (a, b)) in z.iter().zip(&refs).enumerate() {
        assert!((a - b).abs() < 0.1, "zone {k}: {a:.3} C after 6000 s vs reference {b}");
    }
}

#[test]
fn unreachable_maps_are_reported_with_heaters_and_direction() {
    let cfg = bank4x3();
    let mut refs = vec![150.0; 12];
    refs[5] = 60.0; // an inner zone far colder than its neighbours: its heater would need < 0 W
    let ss = steady_state(&cfg, &refs).unwrap(); // returns: the virtual powers
    let bad = out_of_bounds(&cfg, &ss.powers_w);
    assert!(bad.iter().any(|&(h, p)| h == 5 && p < 0.0), "{bad:?}");
    let msg = steady_state_powers(&cfg, &refs).unwrap_err().to_string();
    assert!(msg.contains("heater 5") && msg.contains("below 0 W") && msg.contains("unreachable"), "{msg}");
    // physical check: heater 5 off, the others at their (clipped) powers: zone 5 stays hotter
    let mut p: Vec<f64> = ss.powers_w.iter().map(|v| v.clamp(0.0, cfg.heaters.p_max_w)).collect();
    p[5] = 0.0;
    let z = settle(&cfg, &p, 6000.0);
    assert!(z[5] > refs[5] + 5.0, "zone 5 reaches {:.1} C with its heater off", z[5]);

    let hot = vec![600.0; 12]; // beyond full power everywhere
    let msg = steady_state_powers(&cfg, &hot).unwrap_err().to_string();
    assert!(msg.contains("above p_max"), "{msg}");
    let z = settle(&cfg, &[cfg.heaters.p_max_w; 12], 6000.0);
    assert!(z.iter().all(|&t| t < 600.0), "full power stays below the map: {z:?}");
}
