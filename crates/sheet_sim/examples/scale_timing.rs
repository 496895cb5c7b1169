//! CPU cost of the simulator per control sample on the banks of benchmarks/scale.py (15, 48,
//! 120, 240 heaters): the physics (6 internal steps) and the camera zone means, separately.
//!   cargo run -p sheet_sim --release --example scale_timing -- 2000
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
    for n in [15, 48, 120, 240] {
        let cfg = bank(n);
        let c0 = cpu_s();
        let mut sim = Simulator::new(cfg, 0).unwrap();
        let build = cpu_s() - c0;
        let nh = sim.n_heaters();
        let mut z = vec![0.0; sim.n_zones()];
        let (mut phys, mut cam) = (0.0, 0.0);
        for k in 0..samples {
            let p: Vec<f64> = (0..nh).map(|h| if (h + k / 10) % 3 == 0 { 400.0 } else { 150.0 }).collect();
            let c0 = cpu_s();
            sim.zone_temperatures(&mut z);
            let c1 = cpu_s();
            sim.apply(&p).unwrap();
            sim.advance(6.0).unwrap();
            let c2 = cpu_s();
            cam += c1 - c0;
            phys += c2 - c1;
        }
        println!(
            "{n:4} heaters {:5} elements: build {:.3} s, physics {:.3} ms/sample, camera {:.3} ms/sample",
            sim.n_elements(),
            build,
            1e3 * phys / samples as f64,
            1e3 * cam / samples as f64
        );
    }
}
