//! Prints per-step timing breakdown: `cargo run --release -p mpc_core --example mpc_profile -- ROWS COLS NP NC [STEPS]`.
use mpc_core::testmodel::{narx_state, narx_thermal};
use mpc_core::{ConstraintSteps, LinearMpc, MpcSettings};

fn main() {
    let a: Vec<usize> = std::env::args().skip(1).map(|s| s.parse().expect("integer")).collect();
    let (rows, cols, np, nc) = (a[0], a[1], a[2], a[3]);
    let steps: ConstraintSteps = match a.get(4) {
        Some(&s) => ConstraintSteps::Steps((1..=np).filter(|k| k % s == 0 || *k == 1).collect()),
        None => ConstraintSteps::All,
    };
    let n = rows * cols;
    let models = [narx_thermal(rows, cols, 21.0, 0.0), narx_thermal(rows, cols, 21.0, 0.2)];
    // PAPER=1: the criterion bench's case (the paper's reference map, repeated).
    const MAP: [f64; 15] =
        [165.5, 130.3, 118.2, 167.5, 127.6, 117.0, 165.4, 125.5, 114.8, 166.9, 129.8, 117.1, 167.0, 136.3, 119.7];
    let r: Vec<f64> =
        if std::env::var("PAPER").is_ok() { (0..n).map(|i| MAP[i % 15]).collect() } else { vec![150.0; n] };
    let y: Vec<f64> = r.iter().map(|v| v - 20.0).collect();
    let u = vec![200.0; n];
    let x0 = narx_state(&y, &u);
    let mut sv = mpc_core::SolverSettings::criterion_bench();
    sv.iterative_refinement = std::env::var("REFINE").is_ok();
    sv.equilibrate = std::env::var("EQOFF").is_err();
    if let Ok(m) = std::env::var("METHOD") {
        sv.direct_solve_method = m;
    }
    if let Ok(t) = std::env::var("TOL") {
        let t: f64 = t.parse().unwrap();
        sv.tol_gap_abs = t;
        sv.tol_gap_rel = t;
        sv.tol_feas = t;
    }
    let s = MpcSettings::criterion_bench()
        .into_builder()
        .np(np)
        .nc(nc)
        .constraint_steps(steps)
        .output_upper(std::env::var("NOOUT").is_err())
        .solver(sv)
        .build()
        .unwrap();
    let mut mpc = LinearMpc::new(s).unwrap();
    let mut st = vec![];
    let mut so = vec![];
    for k in 0..20 {
        let t = std::time::Instant::now();
        let (cq, tq) = {
            let q = mpc.condensed_qp(&models[k % 2], &x0, &u, &r, None).unwrap();
            (q, t.elapsed().as_secs_f64())
        };
        let sol = mpc.step(&models[k % 2], &x0, &u, &r, None).unwrap();
        if k == 0 {
            println!("n={} m={} nnzA={}", cq.h.nrows(), cq.a.nrows(), cq.a.iter().filter(|v| **v != 0.0).count());
        }
        st.push(sol.step_time_s);
        so.push(sol.solve_time_s);
        if k == 3 {
            println!("{:?}", mpc.linear_solver_info());
        }
        if k < 20 {
            print!("rows {:?} ", mpc.working_rows());
            println!("rebuilt {} status {} iters {} step {:.3} ms solve {:.3} ms condensed_qp(dense) {:.3} ms slack {:.2e} u0 {:.2}", sol.solver_rebuilt, sol.status, sol.iterations, sol.step_time_s*1e3, sol.solve_time_s*1e3, tq*1e3, sol.max_slack, sol.u[0]);
        }
    }
    if std::env::var("STEPS_ONLY").is_ok() {
        for k in 0..2000 {
            mpc.step(&models[k % 2], &x0, &u, &r, None).unwrap();
        }
        return;
    }
    {
        use mpc_core::condense::Prediction;
        use mpc_core::qp::{Objective, QpLayout};
        let s = mpc.settings().clone();
        let mut pred = Prediction::default();
        let mut obj = Objective::default();
        let lay = QpLayout::new(&s, n, n, false);
        let (mut c, mut rw, mut v, mut b) = (vec![], vec![], vec![], vec![]);
        let d = vec![0.0; n];
        let reps = 200;
        let mut t = [0.0f64; 4];
        for k in 0..reps {
            let t0 = std::time::Instant::now();
            pred.compute(&models[k % 2], &x0, &u, &d, np, nc);
            let t1 = std::time::Instant::now();
            obj.compute(&lay, &s, &pred, &r);
            let t2 = std::time::Instant::now();
            lay.fill_a(&pred.phi, &mut c, &mut rw, &mut v);
            lay.fill_p(&obj.h, &mut c, &mut rw, &mut v);
            let t3 = std::time::Instant::now();
            lay.fill_b(&s, &pred, &u, &r, &mut b);
            let t4 = std::time::Instant::now();
            t[0] += (t1 - t0).as_secs_f64();
            t[1] += (t2 - t1).as_secs_f64();
            t[2] += (t3 - t2).as_secs_f64();
            t[3] += (t4 - t3).as_secs_f64();
        }
        println!(
            "mean us: predict {:.1} objective {:.1} fill A+P {:.1} fill b {:.1}",
            t[0] / reps as f64 * 1e6,
            t[1] / reps as f64 * 1e6,
            t[2] / reps as f64 * 1e6,
            t[3] / reps as f64 * 1e6
        );
    }
    st.sort_by(|a, b| a.partial_cmp(b).unwrap());
    so.sort_by(|a, b| a.partial_cmp(b).unwrap());
    println!(
        "median step {:.3} ms, median solve {:.3} ms, min step {:.3} ms, min solve {:.3} ms",
        st[10] * 1e3,
        so[10] * 1e3,
        st[0] * 1e3,
        so[0] * 1e3
    );
}

#[allow(dead_code)]
pub fn breakdown() {}
