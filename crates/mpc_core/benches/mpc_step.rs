//! One controller step (condense + fill the QP + solve) on a stable coupled thermal model in the
//! NARX shape (2 output lags, 2 input lags: nx = 4 * zones). Two linearizations alternate so
//! every step really changes A, B, C, e, f, and the active-set warm start always comes from the
//! other linearization's QP. Every group runs the default solver (dense active set) and, side by
//! side, clarabel (`method = clarabel`, in-place data updates, screening) on the same steps.
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use mpc_core::testmodel::{narx_state, narx_thermal};
use mpc_core::{LinearMpc, MpcSettings, QpMethod, StateSpace};
use std::hint::black_box;
use std::time::Duration;

const PAPER_MAP: [f64; 15] =
    [165.5, 130.3, 118.2, 167.5, 127.6, 117.0, 165.4, 125.5, 114.8, 166.9, 129.8, 117.1, 167.0, 136.3, 119.7];

struct Case {
    models: [StateSpace; 2],
    x0: Vec<f64>,
    u_prev: Vec<f64>,
    r: Vec<f64>,
}

fn case(rows: usize, cols: usize) -> Case {
    let n = rows * cols;
    let r: Vec<f64> = (0..n).map(|i| PAPER_MAP[i % 15]).collect();
    // Mid heat-up: 20 C below the references, heaters at 200 W.
    let y: Vec<f64> = r.iter().map(|v| v - 20.0).collect();
    let u_prev = vec![200.0; n];
    Case {
        models: [narx_thermal(rows, cols, 21.0, 0.0), narx_thermal(rows, cols, 21.0, 0.2)],
        x0: narx_state(&y, &u_prev),
        u_prev,
        r,
    }
}

fn run(c: &mut Criterion, group: &str, id: BenchmarkId, cs: &Case, s: MpcSettings, samples: usize) {
    let mut mpc = LinearMpc::new(s).expect("valid settings");
    let mut k = 0usize;
    let mut g = c.benchmark_group(group);
    g.warm_up_time(Duration::from_millis(500)).measurement_time(Duration::from_secs(2)).sample_size(samples);
    g.bench_function(id, |b| {
        b.iter(|| {
            k += 1;
            let sol = mpc.step(&cs.models[k % 2], &cs.x0, &cs.u_prev, &cs.r, None).expect("valid input");
            assert!(!sol.fallback, "status {}", sol.status);
            black_box(sol.u[0])
        })
    });
    g.finish();
}

fn with_clarabel(mut s: MpcSettings) -> MpcSettings {
    s.solver.method = QpMethod::Clarabel;
    s
}

fn horizons(c: &mut Criterion) {
    let cs = case(5, 3);
    for np in [20usize, 30, 50] {
        for nc in [2usize, 3, 5] {
            let s = MpcSettings::criterion_bench().into_builder().np(np).nc(nc).build().unwrap();
            let id = || BenchmarkId::new(format!("np{np}"), format!("nc{nc}"));
            run(c, "step_15x15_nx60", id(), &cs, s.clone(), 30);
            run(c, "step_15x15_nx60_clarabel", id(), &cs, with_clarabel(s), 30);
        }
    }
}

/// Large banks use the reduced formulation `MpcSettings::large_bank(5)`: Nc = 1 (inputs held),
/// Np = 5, output bound on steps 1 and 5. The full Np = 30, Nc = 3 formulation at 240 heaters
/// puts a dense 720 x 720 KKT block plus ~700 dense output rows into clarabel's LDL, which made
/// this bench run for minutes. Closed-loop quality of the reduced vs the full formulation:
/// `cargo run --release -p mpc_core --example formulation_quality` (figures in
/// `benchmarks/RESULTS.md`). With `--features faer` the clarabel group uses its supernodal
/// solver.
fn scaling(c: &mut Criterion) {
    let method = if cfg!(feature = "faer") { "faer" } else { "qdldl" };
    for (rows, cols) in [(5usize, 3usize), (10, 6), (15, 9), (16, 15)] {
        let cs = case(rows, cols);
        let s = MpcSettings::large_bank(5).unwrap();
        let id = || BenchmarkId::new("heaters", rows * cols);
        run(c, "scaling_large_bank_np5_nc1", id(), &cs, s.clone(), 10);
        let mut sc = with_clarabel(s);
        sc.solver.direct_solve_method = method.into();
        run(c, &format!("scaling_large_bank_np5_nc1_clarabel_{method}"), id(), &cs, sc, 10);
    }
}

criterion_group!(benches, horizons, scaling);
criterion_main!(benches);
