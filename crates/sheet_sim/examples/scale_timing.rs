//! CPU cost of the simulator per control sample on the banks of benchmarks/scale.py (15, 48,
//! 120, 240 heaters): the physics (6 internal steps) and the camera zone means, separately.
//!   cargo run -p sheet_sim --release --example scale_timing -- SAMPLES [RADII [SIZES [sag]]]
//!   e.g. `-- 1000 0,0.375 48,120,240`: the dense and a sparse coupling side by side, with the
//!   largest zone and element differences of each against the first.
use sheet_sim::{PlantConfig, Simulator};

fn cpu_s() -> f64 {
    let mut ts = libc_timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: CLOCK_THREAD_CPUTIME_ID = 3 on Linux; ts is a valid out pointer.
    unsafe { clock_gettime(3, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}
#[repr(C)]
struct libc_timespec {
    tv_sec: i64,
    tv_nsec: i64,
}
extern "C" {
    fn clock_gettime(clk: i32, ts: *mut libc_timespec) -> i32;
}

pub fn bank(n: usize) -> PlantConfig {
    let mut cfg = PlantConfig::default();
    let (cols, rows) = match n {
        15 => return cfg,
        48 => (8, 6),
        120 => (12, 10),
        240 => (16, 15),
        _ => panic!("size {n}"),
    };
    cfg.sheet.length_x_m = 0.15 * cols as f64;
    cfg.sheet.width_y_m = 0.1 * rows as f64;
    cfg.sheet.nx = 6 * cols;
    cfg.sheet.ny = 4 * rows;
    cfg.heaters.rows = rows;
    cfg.heaters.cols = cols;
    cfg.heaters.pitch_x_m = 0.15;
    cfg.heaters.pitch_y_m = 0.1;
    cfg.heaters.face_x_m = 0.122;
    cfg.heaters.face_y_m = 0.06;
    cfg.zones.rows = rows;
    cfg.zones.cols = cols;
    cfg
}

fn main() {
    let samples: usize = std::env::args().nth(1).map(|s| s.parse().unwrap()).unwrap_or(1000);
    let radii: Vec<f64> =
        std::env::args().nth(2).map_or(vec![0.0], |s| s.split(',').map(|v| v.parse().unwrap()).collect());
    let sizes: Vec<usize> =
        std::env::args().nth(3).map_or(vec![15, 48, 120, 240], |s| s.split(',').map(|v| v.parse().unwrap()).collect());
    for n in sizes {
        let mut sims = Vec::new();
        for &r in &radii {
            let mut cfg = bank(n);
            cfg.solver.coupling_radius_m = r;
            // 4th argument "sag": the sheet sags (from 20 C on), so the coupling is refreshed
            // from its sag table at every internal step
            if std::env::args().nth(4).as_deref() == Some("sag") {
                cfg.sag.enabled = true;
                cfg.sag.glass_transition_c = 20.0;
            }
            let c0 = cpu_s();
            let sim = Simulator::new(cfg, 0).unwrap();
            sims.push((r, sim, cpu_s() - c0, 0.0, 0.0, 0.0f64, 0.0f64));
        }
        let nh = sims[0].1.n_heaters();
        let nz = sims[0].1.n_zones();
        let mut z = vec![vec![0.0; nz]; sims.len()];
        let mut seed = 7u64;
        let mut p = vec![0.0; nh];
        for k in 0..samples {
            if k % 10 == 0 {
                for v in p.iter_mut() {
                    seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                    *v = 500.0 * ((seed >> 11) as f64 / (1u64 << 53) as f64);
                }
            }
            for (j, s) in sims.iter_mut().enumerate() {
                let c0 = cpu_s();
                s.1.zone_temperatures(&mut z[j]);
                let c1 = cpu_s();
                s.1.apply(&p).unwrap();
                s.1.advance(6.0).unwrap();
                let c2 = cpu_s();
                s.4 += c1 - c0;
                s.3 += c2 - c1;
            }
            for j in 1..sims.len() {
                let dz = z[j].iter().zip(&z[0]).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
                let de =
                    sims[j].1.sheet_k().iter().zip(sims[0].1.sheet_k()).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
                sims[j].5 = sims[j].5.max(dz);
                sims[j].6 = sims[j].6.max(de);
            }
        }
        for (r, sim, build, phys, cam, dz, de) in &sims {
            let (fmax, fmean) = sim.coupling().far_fraction();
            println!(
                "{n:4} heaters {:5} elements radius {r:5.3}: build {build:.3} s, physics {:.3} ms/sample, camera {:.3} ms/sample, pairs {}, far share max {fmax:.4} mean {fmean:.4}, max |dzone| {dz:.4} K, max |delement| {de:.4} K vs first",
                sim.n_elements(),
                1e3 * phys / samples as f64,
                1e3 * cam / samples as f64,
                sim.coupling().n_exact_pairs(),
            );
        }
    }
}
