//! Replays the MPC steps of a recorded closed loop and prints where each step's time goes:
//! `cargo run --release -p mpc_core --example mpc_replay -- DIR [FIRST] [LAST]`.
//!
//! DIR holds `stepNNNN.bin` (the linearized model, state, previous input and reference of one
//! `LinearMpc::step` call) and `stepNNNN.json` (that controller's settings), as written by
//! `benchmarks/scale_step_profile.py --dump DIR`. One controller per distinct settings text, as
//! in the NARX-MPC (approach / regulation instances keep their own warm starts). Per step: CPU
//! time of the prediction (condensing), of the objective (Phi'Q Phi), and of the whole step, the
//! QP solve time and its iterations. Times are process CPU time (the machine may be shared);
//! with `REPEAT=n`, the minimum over n repetitions of each phase, and wall times too. `THREADS=n`
//! sets `solver.condense_threads` (default: the recorded settings').
//!
//! Also per step: `qp_ms`, the wall time of the whole QP stage (the backend's assembly of its QP,
//! bound fixing, factors, warm start and iterations; `solve_ms` is the solver call alone), and
//! medians per regime of the 240-heater loop (heat-up 0-19, approach 20-109, regulation 110-).
//! `REF_OUT=FILE` writes every step's status, iterations, objective and input plan (exact bits);
//! `REF_IN=FILE` compares this build's against such a file, step by step (largest |du| relative
//! to the plan's largest input, iteration and status differences), so two builds can be compared.
use std::collections::HashMap;
use std::fs;
use std::io::Read;
use std::path::Path;

use mpc_core::condense::Prediction;
use mpc_core::nalgebra::{DMatrix, DVector};
use mpc_core::qp::{Objective, QpLayout};
use mpc_core::{LinearMpc, MpcSettings, StateSpace};

/// CPU time of the process (s, all its threads: the condensing may run on several),
/// clock_gettime(CLOCK_PROCESS_CPUTIME_ID).
fn cpu_s() -> f64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: a valid timespec out-pointer for clock_gettime.
    unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

/// Monotonic wall time (s).
fn wall_s() -> f64 {
    use std::sync::OnceLock;
    static T0: OnceLock<std::time::Instant> = OnceLock::new();
    T0.get_or_init(std::time::Instant::now).elapsed().as_secs_f64()
}

struct Reader(Vec<u8>, usize);

impl Reader {
    fn u64(&mut self) -> usize {
        let v = u64::from_le_bytes(self.0[self.1..self.1 + 8].try_into().unwrap());
        self.1 += 8;
        v as usize
    }
    fn f64s(&mut self, n: usize) -> Vec<f64> {
        (0..n).map(|_| f64::from_bits(self.u64() as u64)).collect()
    }
    fn sparse(&mut self, r: usize, c: usize) -> DMatrix<f64> {
        let nnz = self.u64();
        let idx: Vec<usize> = (0..nnz).map(|_| self.u64()).collect();
        let val = self.f64s(nnz);
        let mut m = DMatrix::zeros(r, c);
        for (&i, &v) in idx.iter().zip(&val) {
            m.as_mut_slice()[i] = v;
        }
        m
    }
}

struct Step {
    model: StateSpace,
    x0: Vec<f64>,
    u_prev: Vec<f64>,
    reference: Vec<f64>,
}

fn read_step(path: &Path) -> Step {
    let mut buf = Vec::new();
    fs::File::open(path).expect("step file").read_to_end(&mut buf).unwrap();
    let mut r = Reader(buf, 0);
    let (nx, nu, ny, nref) = (r.u64(), r.u64(), r.u64(), r.u64());
    let (a, b, c, d) = (r.sparse(nx, nx), r.sparse(nx, nu), r.sparse(ny, nx), r.sparse(ny, nu));
    let (e, f) = (DVector::from_vec(r.f64s(nx)), DVector::from_vec(r.f64s(ny)));
    let (x0, u_prev, reference) = (r.f64s(nx), r.f64s(nu), r.f64s(nref));
    Step { model: StateSpace::new(a, b, c, d, e, f).expect("model"), x0, u_prev, reference }
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        f64::NAN
    } else {
        v[v.len() / 2]
    }
}

/// One step's recorded outcome: (status, iterations, objective, input plan), by step.
type RefStep = (String, u32, f64, Vec<f64>);

fn read_ref(path: &str) -> HashMap<usize, RefStep> {
    let text = fs::read_to_string(path).expect("REF_IN file");
    let mut out = HashMap::new();
    for line in text.lines() {
        let f: Vec<&str> = line.split_whitespace().collect();
        let bits = |s: &str| f64::from_bits(u64::from_str_radix(s, 16).expect("hex bits"));
        let k: usize = f[0].parse().unwrap();
        let u = f[4..].iter().map(|s| bits(s)).collect();
        out.insert(k, (f[1].to_string(), f[2].parse().unwrap(), bits(f[3]), u));
    }
    out
}

/// Medians per regime of the recorded 240-heater loop.
fn regime_medians(label: &str, ks: &[usize], v: &[f64]) {
    let mut parts = Vec::new();
    for (name, lo, hi) in [("heat-up 0-19", 0, 20), ("approach 20-109", 20, 110), ("regulation 110-", 110, usize::MAX)]
    {
        let mut sel: Vec<f64> = ks.iter().zip(v).filter(|(k, _)| (lo..hi).contains(*k)).map(|(_, &x)| x).collect();
        if !sel.is_empty() {
            parts.push(format!("{name}: {:.2}", median(&mut sel)));
        }
    }
    let mut all = v.to_vec();
    println!("{label} medians: {}; all: {:.2}", parts.join(", "), median(&mut all));
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let dir = Path::new(args.first().expect("usage: mpc_replay DIR [FIRST] [LAST]"));
    let first: usize = args.get(1).map_or(0, |s| s.parse().unwrap());
    let last: usize = args.get(2).map_or(usize::MAX, |s| s.parse().unwrap());
    let mut names: Vec<_> = fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n.starts_with("step") && n.ends_with(".bin"))
        .collect();
    names.sort();
    let mut ctl: HashMap<String, (LinearMpc, Prediction, Objective)> = HashMap::new();
    let (mut t_pred, mut t_obj, mut t_step, mut t_solve, mut iters) = (vec![], vec![], vec![], vec![], vec![]);
    let (mut w_pred, mut w_obj, mut w_step) = (vec![], vec![], vec![]);
    let (mut ks, mut t_qp) = (vec![], vec![]);
    let reference_in = std::env::var("REF_IN").ok().map(|p| read_ref(&p));
    let mut reference_out = std::env::var("REF_OUT").ok().map(|p| fs::File::create(p).expect("REF_OUT file"));
    let (mut worst_du, mut worst_k, mut iter_diff, mut status_diff, mut obj_rel) =
        (0.0f64, 0usize, 0usize, 0usize, 0.0f64);
    let mut record = |k: usize, sol: &mpc_core::MpcSolution| {
        use std::io::Write;
        let u = sol.u_sequence.as_slice();
        if let Some(f) = reference_out.as_mut() {
            let hex: Vec<String> = u.iter().map(|v| format!("{:x}", v.to_bits())).collect();
            let line = format!(
                "{k} {} {} {:x} {}",
                sol.status.as_str(),
                sol.iterations,
                sol.objective.to_bits(),
                hex.join(" ")
            );
            writeln!(f, "{line}").unwrap();
        }
        if let Some((status, it, objective, ur)) = reference_in.as_ref().and_then(|r| r.get(&k)) {
            let scale = ur.iter().fold(1.0f64, |a, v| a.max(v.abs()));
            let du = u.iter().zip(ur).fold(0.0f64, |a, (x, y)| a.max((x - y).abs())) / scale;
            if du > worst_du {
                (worst_du, worst_k) = (du, k);
            }
            iter_diff += usize::from(*it != sol.iterations);
            status_diff += usize::from(status != sol.status.as_str());
            obj_rel = obj_rel.max((sol.objective - objective).abs() / objective.abs().max(1.0));
        }
    };
    println!("step  inst  pred_ms  obj_ms  step_ms  solve_ms  qp_ms  iters  status");
    for name in &names {
        let k: usize = name[4..name.len() - 4].parse().unwrap();
        let settings = fs::read_to_string(dir.join(format!("step{k:04}.json"))).unwrap();
        let st = read_step(&dir.join(name));
        let n_inst = ctl.len();
        let (mpc, pred, obj) = ctl.entry(settings.clone()).or_insert_with(|| {
            let mut s = MpcSettings::from_json(&settings).expect("settings");
            // THREADS=n: the condensing's thread count instead of the recorded settings'
            if let Ok(t) = std::env::var("THREADS") {
                s.solver.condense_threads = t.parse().expect("THREADS: a positive integer");
            }
            let threads = s.solver.condense_threads as usize;
            let (mut pred, mut obj) = (Prediction::default(), Objective::default());
            (pred.threads, obj.threads) = (threads, threads);
            (LinearMpc::new(s).unwrap(), pred, obj)
        });
        let s = mpc.settings().clone();
        if let Ok(reps) = std::env::var("REPEAT") {
            // min CPU over repetitions of each phase (robust to a shared machine)
            let reps: usize = reps.parse().unwrap();
            if (first..=last).contains(&k) {
                let zero = vec![0.0; st.model.ny()];
                let lay = QpLayout::new(&s, st.model.nu(), st.model.ny(), false);
                let (mut bp, mut bo, mut wp, mut wo) = (f64::INFINITY, f64::INFINITY, f64::INFINITY, f64::INFINITY);
                for _ in 0..reps {
                    let (c0, v0) = (cpu_s(), wall_s());
                    pred.compute(&st.model, &st.x0, &st.u_prev, &zero, s.np, s.nc);
                    let (c1, v1) = (cpu_s(), wall_s());
                    obj.compute(&lay, &s, pred, &st.reference);
                    let (c2, v2) = (cpu_s(), wall_s());
                    bp = bp.min(c1 - c0);
                    bo = bo.min(c2 - c1);
                    wp = wp.min(v1 - v0);
                    wo = wo.min(v2 - v1);
                }
                t_pred.push(1e3 * bp);
                t_obj.push(1e3 * bo);
                w_pred.push(1e3 * wp);
                w_obj.push(1e3 * wo);
            }
            let (c0, v0) = (cpu_s(), wall_s());
            let sol = mpc.step(&st.model, &st.x0, &st.u_prev, &st.reference, None).expect("step");
            let (c1, v1) = (cpu_s(), wall_s());
            record(k, &sol);
            if (first..=last).contains(&k) {
                t_step.push(1e3 * (c1 - c0));
                w_step.push(1e3 * (v1 - v0));
                t_solve.push(1e3 * sol.solve_time_s);
                t_qp.push(1e3 * sol.qp_time_s);
                iters.push(sol.iterations as f64);
                ks.push(k);
            }
            continue;
        }
        // The phases on their own (a second workspace, so the controller's state is untouched).
        let c0 = cpu_s();
        pred.compute(&st.model, &st.x0, &st.u_prev, &vec![0.0; st.model.ny()], s.np, s.nc);
        let c1 = cpu_s();
        let lay = QpLayout::new(&s, st.model.nu(), st.model.ny(), false);
        obj.compute(&lay, &s, pred, &st.reference);
        let c2 = cpu_s();
        let sol = mpc.step(&st.model, &st.x0, &st.u_prev, &st.reference, None).expect("step");
        let c3 = cpu_s();
        record(k, &sol);
        println!(
            "{k:4}  {n_inst:4}  {:7.1}  {:6.1}  {:7.1}  {:8.1}  {:5.1}  {:5}  {}",
            1e3 * (c1 - c0),
            1e3 * (c2 - c1),
            1e3 * (c3 - c2),
            1e3 * sol.solve_time_s,
            1e3 * sol.qp_time_s,
            sol.iterations,
            sol.status.as_str()
        );
        if (first..=last).contains(&k) {
            t_pred.push(1e3 * (c1 - c0));
            t_obj.push(1e3 * (c2 - c1));
            t_step.push(1e3 * (c3 - c2));
            t_solve.push(1e3 * sol.solve_time_s);
            t_qp.push(1e3 * sol.qp_time_s);
            iters.push(sol.iterations as f64);
            ks.push(k);
        }
    }
    regime_medians("step CPU ms", &ks, &t_step);
    regime_medians("QP stage wall ms", &ks, &t_qp);
    regime_medians("solver wall ms", &ks, &t_solve);
    regime_medians("iterations", &ks, &iters);
    if reference_in.is_some() {
        println!(
            "against REF_IN: largest |du| / max|u_ref| {worst_du:.3e} (step {worst_k}), objective rel {obj_rel:.3e}, iteration counts differ on {iter_diff} steps, status on {status_diff}"
        );
    }
    let span = if last == usize::MAX { format!("steps {first}..") } else { format!("steps {first}..={last}") };
    println!(
        "{span}: medians pred {:.1} ms, objective {:.1} ms, step {:.1} ms CPU, solve {:.1} ms wall, {} iterations",
        median(&mut t_pred),
        median(&mut t_obj),
        median(&mut t_step),
        median(&mut t_solve),
        median(&mut iters)
    );
    if !w_step.is_empty() {
        println!(
            "{span}: wall medians pred {:.1} ms, objective {:.1} ms, step {:.1} ms",
            median(&mut w_pred),
            median(&mut w_obj),
            median(&mut w_step)
        );
    }
}
