//! The two-thread `run_sequence` pipeline gives exactly (bit for bit) the sequential result and
//! leaves the plant in exactly the same state.
use sheet_sim::{PlantConfig, Simulator};

fn inputs(n: usize, nh: usize, seed: u64) -> Vec<f64> {
    let mut s = seed;
    (0..n * nh)
        .map(|_| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            500.0 * ((s >> 11) as f64 / (1u64 << 53) as f64)
        })
        .collect()
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn state(sim: &Simulator) -> (Vec<u64>, Vec<u64>, Vec<u64>, u64, u64, u64) {
    let l = sim.ledger();
    let ledger =
        [l.sheet_radiation, l.sheet_convection, l.sheet_loss, l.sheet_conduction, l.heater_power, l.heater_loss];
    (
        bits(sim.sheet_k()),
        bits(sim.heater_k()),
        bits(&ledger),
        sim.time_s().to_bits(),
        sim.frame_index(),
        sim.sag_amplitude_m().to_bits(),
    )
}

fn check(cfg: PlantConfig, n: usize, ts: f64, hot: bool) {
    let mut a = Simulator::new(cfg.clone(), 7).unwrap();
    let mut b = Simulator::new(cfg, 7).unwrap();
    if hot {
        let t = vec![393.15; a.n_elements()];
        let th = vec![673.15; a.n_heaters()];
        a.set_state(&t, &th).unwrap();
        b.set_state(&t, &th).unwrap();
    }
    let nh = a.n_heaters();
    // Two calls in a row: the second continues from the state (and frame counter) of the first.
    for round in 0..2 {
        let u = inputs(n, nh, 11 + round);
        let ya = a.run_sequence_sequential(&u, ts).unwrap();
        let yb = b.run_sequence_pipelined(&u, ts).unwrap();
        assert_eq!(ya.len(), n * a.n_zones());
        assert_eq!(bits(&ya), bits(&yb), "zone temperatures differ (n = {n}, round {round})");
        assert_eq!(state(&a), state(&b), "final state differs (n = {n}, round {round})");
    }
}

#[test]
fn pipelined_equals_sequential_default() {
    // Chunk boundaries: less than one chunk, exactly one, several with a partial last one.
    for n in [0, 1, 5, 64, 300] {
        check(PlantConfig::default(), n, 6.0, false);
    }
}

#[test]
fn pipelined_equals_sequential_with_sag_and_remainder_step() {
    let mut cfg = PlantConfig::default();
    cfg.sag.enabled = true;
    // 6.3 s is not a whole number of internal steps: exercises the remainder step too.
    check(cfg, 200, 6.3, true);
}

#[test]
fn run_sequence_picks_an_identical_path() {
    let cfg = PlantConfig::default();
    let mut a = Simulator::new(cfg.clone(), 3).unwrap();
    let mut b = Simulator::new(cfg, 3).unwrap();
    let u = inputs(400, a.n_heaters(), 5);
    let ya = a.run_sequence(&u, 6.0).unwrap();
    let yb = b.run_sequence_sequential(&u, 6.0).unwrap();
    assert_eq!(bits(&ya), bits(&yb));
    assert_eq!(state(&a), state(&b));
}

#[test]
fn pipelined_rejects_bad_input_before_running() {
    let mut a = Simulator::new(PlantConfig::default(), 0).unwrap();
    let mut u = inputs(300, a.n_heaters(), 1);
    u[299 * 15 + 4] = f64::NAN;
    let e = a.run_sequence_pipelined(&u, 6.0).unwrap_err().to_string();
    assert!(e.contains("powers_w[299, 4]"), "{e}");
    assert_eq!(a.frame_index(), 0);
    assert_eq!(a.time_s(), 0.0);
}
