//! One explicit step at 30 x 20 and 75 x 50, with and without sag (sag: view factors
//! re-evaluated every step, Chebyshev interpolant and exact C-13), and one camera zone read.
use criterion::{criterion_group, criterion_main, Criterion};
use sheet_sim::{PlantConfig, Simulator};
use std::hint::black_box;

fn hot_sim(nx: usize, ny: usize, sag: bool, exact: bool) -> Simulator {
    let mut cfg = PlantConfig::default();
    cfg.sheet.nx = nx;
    cfg.sheet.ny = ny;
    cfg.sag.enabled = sag;
    cfg.sag.exact_view_factors = exact;
    let mut sim = Simulator::new(cfg, 0).unwrap();
    let t = vec![273.15 + 150.0; nx * ny];
    sim.set_state(&t, &[273.15 + 450.0; 15]).unwrap();
    sim.apply(&[300.0; 15]).unwrap();
    sim
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("step");
    for (nx, ny) in [(30, 20), (75, 50)] {
        for (name, sag, exact) in [("flat", false, false), ("sag_chebyshev", true, false), ("sag_exact", true, true)] {
            let mut sim = hot_sim(nx, ny, sag, exact);
            // Alternate the powers so the sheet never settles: the mean temperature, hence the sag
            // amplitude and the view factors, change at every step.
            let mut k = 0u64;
            g.bench_function(format!("{nx}x{ny}/{name}"), |b| {
                b.iter(|| {
                    k += 1;
                    sim.apply(&[if k % 2 == 0 { 300.0 } else { 320.0 }; 15]).unwrap();
                    let s0 = sim.sag_amplitude_m();
                    sim.step(black_box(1.0));
                    black_box(s0);
                })
            });
        }
    }
    g.finish();
    let mut sim = hot_sim(30, 20, false, false);
    let mut z = vec![0.0; 15];
    c.bench_function("camera/zone_temperatures_30x20", |b| b.iter(|| sim.zone_temperatures(black_box(&mut z))));
    c.bench_function("camera/read_frame_30x20", |b| b.iter(|| black_box(sim.read_frame())));
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20).warm_up_time(std::time::Duration::from_millis(500)).measurement_time(std::time::Duration::from_secs(2));
    targets = bench
}
criterion_main!(benches);
