//! Quick cost breakdown of the identification-sized job (benchmarks/sim_speed.py has the
//! side-by-side numbers). On a loaded machine compare CPU time:
//!   /usr/bin/time -f %U cargo run -p sheet_sim --release --example timing -- physics 20000
use sheet_sim::{PlantConfig, Simulator};
use std::time::Instant;

fn main() {
    let mode = std::env::args().nth(1).unwrap_or_else(|| "all".into());
    let n: usize = std::env::args().nth(2).map(|s| s.parse().unwrap()).unwrap_or(20000);
    let mut cfg = PlantConfig::default();
    if mode.starts_with("sag") {
        cfg.sag.enabled = true;
        cfg.sag.exact_view_factors = mode == "sag-exact";
    }
    let mut sim = Simulator::new(cfg, 0).unwrap();
    // Hot start and alternating powers keep the sag engaged and changing at every step.
    let hot = vec![273.15 + 120.0; sim.n_elements()];
    sim.set_state(&hot, &[673.15; 15]).unwrap();
    sim.apply(&[300.0; 15]).unwrap();
    let t = Instant::now();
    if mode != "camera" {
        for k in 0..n {
            sim.apply(&[if k % 2 == 0 { 300.0 } else { 350.0 }; 15]).unwrap();
            sim.advance(6.0).unwrap();
        }
        println!("final sag amplitude {:.4} m", sim.sag_amplitude_m());
    }
    let mut z = vec![0.0; 15];
    if mode == "camera" || mode == "all" {
        for _ in 0..n {
            sim.zone_temperatures(&mut z);
        }
    }
    println!("{mode}: {:.3} s wall for {n} samples", t.elapsed().as_secs_f64());
}
