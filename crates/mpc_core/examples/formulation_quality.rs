//! Closed-loop control quality of the full vs the reduced (large-bank) formulation on a linear
//! plant: `cargo run --release -p mpc_core --example formulation_quality -- ROWS COLS [STEPS] [full|reduced|both] [REDUCED_NP] [REDUCED_NC]`
//! (reduced = `MpcSettings::large_bank(REDUCED_NP)`, with Nc = REDUCED_NC if given).
//!
//! Plant: `narx_thermal(rows, cols, 21, 0.2)` (gains skewed by up to +-10%); the controller's
//! model is the nominal `narx_thermal(rows, cols, 21, 0)`, so offset-free tracking rests on the
//! output-disturbance estimate. Start at ambient (21 C), heaters off, reference 150 C +- 5 C. Prints per formulation: mean |r - y| over the run (IAE per zone and step), mean |r - y|
//! over the last quarter, worst overshoot max(y - r), steps until every zone is within 2 C, and
//! the median/max controller step time.
use mpc_core::testmodel::{narx_state, narx_thermal};
use mpc_core::{output_disturbance, LinearMpc, MpcSettings};
use nalgebra::DVector;

const PAPER_MAP: [f64; 15] =
    [165.5, 130.3, 118.2, 167.5, 127.6, 117.0, 165.4, 125.5, 114.8, 166.9, 129.8, 117.1, 167.0, 136.3, 119.7];

fn run(name: &str, s: MpcSettings, rows: usize, cols: usize, steps: usize) {
    let n = rows * cols;
    let plant = narx_thermal(rows, cols, 21.0, 0.2);
    let model = narx_thermal(rows, cols, 21.0, 0.0);
    // The paper's map is not reachable under the zero-overshoot bound on this plant (heating a
    // 167 C zone lifts its 118 C neighbour above its reference), so both formulations would
    // carry the same residual; a reachable profile, 150 C +- 5 C, shows the formulation's effect.
    let r: Vec<f64> = (0..n).map(|i| 150.0 + 5.0 * ((PAPER_MAP[i % 15] - 140.0) / 30.0).round()).collect();
    let mut u = vec![0.0; n];
    let mut x = DVector::from_vec(narx_state(&vec![21.0; n], &u));
    let mut mpc = LinearMpc::new(s).expect("valid settings");
    let (mut iae, mut iae_tail, mut over, mut settle) = (0.0f64, 0.0f64, f64::NEG_INFINITY, None);
    let mut times = Vec::with_capacity(steps);
    let tail0 = steps - steps / 4;
    for t in 0..steps {
        let y = &plant.c * &x + &plant.f; // D = 0
        let ys = y.as_slice();
        let err: Vec<f64> = (0..n).map(|i| r[i] - ys[i]).collect();
        iae += err.iter().map(|e| e.abs()).sum::<f64>() / n as f64;
        if t >= tail0 {
            iae_tail += err.iter().map(|e| e.abs()).sum::<f64>() / n as f64;
        }
        over = over.max(err.iter().map(|e| -e).fold(f64::NEG_INFINITY, f64::max));
        if settle.is_none() && err.iter().all(|e| e.abs() <= 2.0) {
            settle = Some(t);
        }
        // The controller's model sees the same regressor state as the plant (measured lags).
        let d = output_disturbance(&model, x.as_slice(), &u, ys).expect("finite");
        let sol = mpc.step(&model, x.as_slice(), &u, &r, Some(d.as_slice())).expect("valid input");
        assert!(!sol.fallback, "{name}: step {t} status {}", sol.status);
        times.push(sol.step_time_s);
        u.copy_from_slice(sol.u.as_slice());
        x = &plant.a * &x + &plant.b * DVector::from_column_slice(&u) + &plant.e;
    }
    times.sort_by(|a, b| a.partial_cmp(b).unwrap());
    println!(
        "{name:>8} {n:>4} heaters: mean|e| {:.3} C, last-quarter mean|e| {:.4} C, max overshoot {:.3} C, within 2 C after {} steps, step median {:.3} ms max {:.3} ms",
        iae / steps as f64,
        iae_tail / (steps - tail0) as f64,
        over,
        settle.map_or("never".to_string(), |k| k.to_string()),
        times[times.len() / 2] * 1e3,
        times[times.len() - 1] * 1e3,
    );
}

fn main() {
    let a: Vec<String> = std::env::args().skip(1).collect();
    let rows: usize = a.first().map_or(5, |v| v.parse().expect("rows"));
    let cols: usize = a.get(1).map_or(3, |v| v.parse().expect("cols"));
    let steps: usize = a.get(2).map_or(120, |v| v.parse().expect("steps"));
    let which = a.get(3).map_or("both", |v| v.as_str());
    if which != "reduced" {
        run("full", MpcSettings::criterion_bench(), rows, cols, steps);
    }
    if which != "full" {
        let np: usize = a.get(4).map_or(30, |v| v.parse().expect("reduced np"));
        let mut s = MpcSettings::large_bank(np).unwrap();
        if let Some(nc) = a.get(5) {
            s.nc = nc.parse().expect("reduced nc");
            s.validate().expect("valid nc");
        }
        run("reduced", s, rows, cols, steps);
    }
}
