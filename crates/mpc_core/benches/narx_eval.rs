//! Evaluation, Jacobian and affine linearization of a 15-zone NARX wavelet network (the work the
//! controller does every 6 s). The model has the shape `thermorust.identification.narx.fit_narx` produces on
//! the nominal plant (2+2 lags: 60 regressors, full-rank P, 30 units per zone), with seeded
//! random parameters; `q` is the nonlinear (whitened) dimension: 4 is the fit default, 60 = all.
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use mpc_core::narx::WaveletNarx;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;
use std::time::Duration;

fn list(v: impl Iterator<Item = f64>) -> String {
    format!("[{}]", v.map(|x| format!("{x:?}")).collect::<Vec<_>>().join(","))
}

fn mat(rng: &mut ChaCha8Rng, r: usize, c: usize, s: f64) -> String {
    format!("[{}]", (0..r).map(|_| list((0..c).map(|_| rng.random_range(-s..s)))).collect::<Vec<_>>().join(","))
}

fn model_json(zones: usize, q: usize, units: usize) -> String {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let n = 4 * zones;
    let (r, p, qm) = (list((0..n).map(|_| 0.0)), mat(&mut rng, n, n, 0.2), mat(&mut rng, n, q, 0.3));
    let outs: Vec<String> = (0..zones)
        .map(|_| {
            let ks = units / 3;
            let kw = units - ks;
            let u = |rng: &mut ChaCha8Rng, k: usize| {
                format!(
                    r#"{{"coefficient":{},"dilation":{},"centre":{}}}"#,
                    list((0..k).map(|_| rng.random_range(-0.5..0.5))),
                    list((0..k).map(|_| rng.random_range(0.3..2.0))),
                    mat(rng, k, q, 1.0)
                )
            };
            format!(
                r#"{{"offset":0.1,"r":{r},"P":{p},"L":{},"Q":{qm},"scaling_functions":{},"wavelets":{}}}"#,
                list((0..n).map(|_| rng.random_range(-0.2..0.2))),
                u(&mut rng, ks),
                u(&mut rng, kw)
            )
        })
        .collect();
    let z = zones;
    format!(
        r#"{{"format":"thermorust.narx","version":1,"n_zones":{z},"n_heaters":{z},"output_lags":2,"input_lags":2,
        "sample_time_s":6.0,"target":"level","scaling":{{"y_offset":{},"y_scale":{},"u_offset":{},"u_scale":{}}},
        "outputs":[{}]}}"#,
        list((0..z).map(|_| 120.0)),
        list((0..z).map(|_| 40.0)),
        list((0..z).map(|_| 250.0)),
        list((0..z).map(|_| 140.0)),
        outs.join(",")
    )
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("narx_15_zones");
    g.warm_up_time(Duration::from_millis(500)).measurement_time(Duration::from_secs(2)).sample_size(30);
    for q in [4usize, 60] {
        let m = WaveletNarx::from_json(&model_json(15, q, 30)).expect("valid model");
        let x: Vec<f64> = (0..60).map(|i| if i < 30 { 120.0 + i as f64 } else { 250.0 }).collect();
        g.bench_function(BenchmarkId::new("evaluate", format!("q{q}")), |b| {
            b.iter(|| m.evaluate(black_box(&x)).unwrap())
        });
        g.bench_function(BenchmarkId::new("evaluate_jacobian", format!("q{q}")), |b| {
            b.iter(|| m.evaluate_with_jacobian(black_box(&x)).unwrap())
        });
        g.bench_function(BenchmarkId::new("linearize", format!("q{q}")), |b| {
            b.iter(|| m.linearize(black_box(&x)).unwrap())
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
