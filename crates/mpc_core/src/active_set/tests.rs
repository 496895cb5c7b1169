//! Tests of the active-set solver: KKT conditions on random, degenerate and ill-conditioned
//! QPs, warm starts, bound fixing, changing sizes.
use super::*;
use nalgebra::{DMatrix, DVector};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A random strictly convex QP with a known feasible point (so it is feasible).
fn random_qp(rng: &mut ChaCha8Rng, n: usize, m: usize, bounded: bool) -> DenseQp {
    let mut qp = DenseQp::default();
    qp.resize(n, m);
    let f = DMatrix::from_fn(n + 2, n, |_, _| rng.random_range(-1.0..1.0));
    qp.h = f.transpose() * &f + DMatrix::identity(n, n) * 1e-3;
    qp.g = DVector::from_fn(n, |_, _| rng.random_range(-10.0..10.0));
    let z_feas = DVector::from_fn(n, |_, _| rng.random_range(-1.0..1.0));
    qp.at = DMatrix::from_fn(n, m, |_, _| rng.random_range(-1.0..1.0));
    let az = qp.at.transpose() * &z_feas;
    qp.b = DVector::from_fn(m, |i, _| az[i] + rng.random_range(0.0..0.5));
    if bounded {
        for i in 0..n {
            if rng.random_bool(0.7) {
                qp.lb[i] = z_feas[i] - rng.random_range(0.0..0.5);
            }
            if rng.random_bool(0.7) {
                qp.ub[i] = z_feas[i] + rng.random_range(0.0..0.5);
            }
        }
    }
    qp
}

/// KKT conditions of the convex QP: primal and dual feasibility, stationarity, complementarity.
/// Together they certify optimality independently of how the point was found.
fn assert_kkt(qp: &DenseQp, s: &ActiveSetSolver) {
    assert_kkt_of(qp, &s.z, s.active_set());
}

fn assert_kkt_of(qp: &DenseQp, z: &DVector<f64>, active: impl Iterator<Item = (Constraint, f64)>) {
    let az = qp.at.transpose() * z;
    for i in 0..qp.m() {
        assert!(az[i] <= qp.b[i] + 1e-8 * (1.0 + qp.b[i].abs()), "row {i} violated by {}", az[i] - qp.b[i]);
    }
    for i in 0..qp.n() {
        assert!(z[i] >= qp.lb[i] - 1e-8 && z[i] <= qp.ub[i] + 1e-8, "bound {i}");
    }
    // grad + sum mult * a = 0 with a = -n.
    let mut grad = &qp.h * z + &qp.g;
    for (c, u) in active {
        assert!(u >= -1e-9, "negative multiplier {u} on {c:?}");
        match c {
            Constraint::Row(i) => {
                grad.axpy(u, &qp.at.column(i), 1.0);
                assert!((az[i] - qp.b[i]).abs() < 1e-7 * (1.0 + qp.b[i].abs()), "active row {i} not tight");
            }
            Constraint::Lower(i) => {
                grad[i] -= u;
                assert!((z[i] - qp.lb[i]).abs() < 1e-8);
            }
            Constraint::Upper(i) => {
                grad[i] += u;
                assert!((z[i] - qp.ub[i]).abs() < 1e-8);
            }
        }
    }
    let scale = 1.0 + qp.g.amax() + (&qp.h * z).amax();
    assert!(grad.amax() < 1e-8 * scale, "stationarity residual {}", grad.amax());
}

#[test]
fn unconstrained_is_the_newton_point() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let qp = random_qp(&mut rng, 7, 0, false);
    let mut s = ActiveSetSolver::default();
    assert_eq!(s.solve(&qp), ActiveSetStatus::Solved);
    let z_ref = qp.h.clone().cholesky().unwrap().solve(&(-&qp.g));
    assert!((&s.z - z_ref).amax() < 1e-10);
    assert_eq!(s.iterations, 0);
}

#[test]
fn random_qps_satisfy_kkt() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut s = ActiveSetSolver::default();
    let (mut drops, mut actives) = (0, 0);
    for trial in 0..400 {
        let n = rng.random_range(1..25);
        let m = rng.random_range(0..60);
        let qp = random_qp(&mut rng, n, m, trial % 3 != 0);
        assert_eq!(s.solve(&qp), ActiveSetStatus::Solved, "trial {trial} n {n} m {m}");
        assert_kkt(&qp, &s);
        let q = s.active_set().count();
        actives += q;
        drops += s.iterations - q;
    }
    // The draws exercise the method: many active constraints and many drops.
    assert!(actives > 1000 && drops > 100, "actives {actives} drops {drops}");
}

#[test]
fn degenerate_rows_and_fixed_variables() {
    // Duplicated rows, a row equal to a bound, and lb == ub: dependent active normals.
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut s = ActiveSetSolver::default();
    let mut solved = 0;
    for _ in 0..100 {
        let mut qp = random_qp(&mut rng, 6, 8, true);
        let c0 = qp.at.column(0).clone_owned();
        qp.at.set_column(1, &c0);
        qp.b[1] = qp.b[0];
        qp.at.column_mut(2).fill(0.0);
        qp.at[(3, 2)] = 1.0;
        qp.b[2] = qp.ub[3].min(qp.b[2]);
        qp.lb[4] = 0.1;
        qp.ub[4] = 0.1;
        let st = s.solve(&qp);
        // The fixed variable and modified rows may make some draws infeasible; feasible ones
        // must satisfy KKT.
        if st == ActiveSetStatus::Solved {
            assert_kkt(&qp, &s);
            assert!((s.z[4] - 0.1).abs() < 1e-9);
            solved += 1;
        } else {
            assert_eq!(st, ActiveSetStatus::Infeasible);
        }
    }
    assert!(solved > 50, "only {solved} of 100 degenerate draws were feasible");
}

#[test]
fn warm_start_from_a_nearby_problem_gives_the_same_optimum_in_fewer_steps() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let (mut cold_iters, mut warm_iters) = (0, 0);
    for _ in 0..50 {
        let mut qp = random_qp(&mut rng, 20, 40, true);
        let mut warm = ActiveSetSolver::default();
        assert_eq!(warm.solve(&qp), ActiveSetStatus::Solved);
        // Perturb g and b a little, as the next MPC step does.
        for v in qp.g.iter_mut() {
            *v += rng.random_range(-0.05..0.05);
        }
        for v in qp.b.iter_mut() {
            *v += rng.random_range(0.0..0.01);
        }
        let mut cold = ActiveSetSolver::new(ActiveSetSettings { warm_start: false, ..Default::default() });
        assert_eq!(cold.solve(&qp), ActiveSetStatus::Solved);
        assert_eq!(warm.solve(&qp), ActiveSetStatus::Solved);
        assert_kkt(&qp, &warm);
        assert!((&warm.z - &cold.z).amax() < 1e-8);
        assert!(warm.warm_started > 0);
        cold_iters += cold.iterations;
        warm_iters += warm.iterations;
    }
    assert!(warm_iters * 3 < cold_iters, "warm {warm_iters} vs cold {cold_iters} steps");
}

#[test]
fn bound_fixing_follows_a_sequence_of_problems_to_the_same_optima() {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let (mut rounds, mut fixed, mut released, mut extended) = (0, 0, 0, 0);
    for _ in 0..30 {
        let mut qp = random_qp(&mut rng, 24, 30, true);
        // Strong linear terms push many variables onto their bounds, as a heat-up does.
        qp.g *= 10.0;
        let mut bf = BoundFixingSolver::default();
        let mut plain = ActiveSetSolver::new(ActiveSetSettings { warm_start: false, ..Default::default() });
        for _step in 0..8 {
            assert_eq!(bf.solve(&qp), ActiveSetStatus::Solved);
            assert_eq!(plain.solve(&qp), ActiveSetStatus::Solved);
            assert!((&bf.z - &plain.z).amax() < 1e-8, "bound fixing and plain solve differ");
            assert_kkt_of(&qp, &bf.z, bf.active_set());
            rounds += bf.rounds;
            fixed += bf.fixed_count;
            released += (bf.rounds > 1) as usize;
            extended += bf.extended_rounds;
            for v in qp.g.iter_mut() {
                *v += rng.random_range(-3.0..3.0);
            }
        }
    }
    // Fixing happened, and so did releasing (the fixed set was sometimes wrong).
    assert!(fixed > 500 && released > 10, "fixed {fixed} released-in {released} of {rounds} rounds");
    // Released rounds went through the extended factors (and still met the plain solve).
    assert!(extended > 10, "extended rounds {extended}");
}

/// `qp` without its last `k` variables, those fixed at `zf`: the reduced problem of bound fixing.
fn without_last(qp: &DenseQp, k: usize, zf: &DVector<f64>) -> DenseQp {
    let (n, m) = (qp.n(), qp.m());
    let no = n - k;
    let mut r = DenseQp::default();
    r.resize(no, m);
    r.h.copy_from(&qp.h.view((0, 0), (no, no)));
    r.g = qp.g.rows(0, no) + qp.h.view((0, no), (no, k)) * zf;
    r.at.copy_from(&qp.at.view((0, 0), (no, m)));
    r.b = &qp.b - qp.at.view((no, 0), (k, m)).transpose() * zf;
    r.lb.copy_from(&qp.lb.rows(0, no));
    r.ub.copy_from(&qp.ub.rows(0, no));
    r
}

#[test]
fn extended_factors_give_the_cold_optimum() {
    // Solve with the last k variables fixed, then free them through `solve_extended`: the
    // result must be the optimum of the whole problem (a cold solve and KKT checked directly).
    let mut rng = ChaCha8Rng::seed_from_u64(31);
    let (mut extended, mut active, mut tried) = (0, 0, 0);
    for trial in 0..60 {
        let n = rng.random_range(4..40);
        let m = rng.random_range(0..50);
        let k = rng.random_range(1..n.min(12));
        let qp = random_qp(&mut rng, n, m, trial % 4 != 0);
        let zf = DVector::from_fn(k, |i, _| {
            let (lo, hi) = (qp.lb[n - k + i], qp.ub[n - k + i]);
            if lo.is_finite() {
                lo
            } else if hi.is_finite() {
                hi
            } else {
                0.0
            }
        });
        let small = without_last(&qp, k, &zf);
        let mut s = ActiveSetSolver::default();
        if s.solve(&small) != ActiveSetStatus::Solved {
            continue; // fixing made it infeasible: not the case under test
        }
        active += s.active_set().count();
        tried += 1;
        assert_eq!(s.solve_extended(&qp, n - k), ActiveSetStatus::Solved, "trial {trial}");
        extended += usize::from(s.extended == k);
        assert_kkt(&qp, &s);
        let mut cold = ActiveSetSolver::new(ActiveSetSettings { warm_start: false, ..Default::default() });
        assert_eq!(cold.solve(&qp), ActiveSetStatus::Solved);
        assert!((&s.z - &cold.z).amax() < 1e-8 * (1.0 + cold.z.amax()), "trial {trial}");
        // Its factors stay valid for the next solve from them: a plain warm solve of qp.
        assert_eq!(s.solve(&qp), ActiveSetStatus::Solved);
        assert!((&s.z - &cold.z).amax() < 1e-8 * (1.0 + cold.z.amax()));
    }
    // Well-conditioned draws: every one extended.
    assert!(extended == tried && tried > 30 && active > 100, "extended {extended} of {tried}, active {active}");
}

#[test]
fn an_extension_with_a_tiny_pivot_factors_anew() {
    // The new variable duplicates an old one up to 1e-12: its Schur complement h_pp - |t|^2 is
    // all cancellation, so the factors are not extended but computed again (same optimum).
    let mut rng = ChaCha8Rng::seed_from_u64(32);
    let base = random_qp(&mut rng, 8, 12, true);
    let n = 9;
    let mut qp = DenseQp::default();
    qp.resize(n, 12);
    let mut t = DMatrix::zeros(n, 8); // z_full -> z_base: variable 8 acts like variable 3
    for i in 0..8 {
        t[(i, i)] = 1.0;
    }
    t[(8, 3)] = 1.0;
    qp.h = &t * &base.h * t.transpose();
    qp.h[(8, 8)] += 1e-12 * qp.h[(8, 8)];
    qp.g = &t * &base.g;
    qp.at = &t * &base.at;
    qp.b.copy_from(&base.b);
    qp.lb.rows_mut(0, 8).copy_from(&base.lb);
    qp.ub.rows_mut(0, 8).copy_from(&base.ub);
    qp.lb[8] = 0.0;
    qp.ub[8] = 0.0;
    let small = without_last(&qp, 1, &DVector::zeros(1));
    let mut s = ActiveSetSolver::default();
    assert_eq!(s.solve(&small), ActiveSetStatus::Solved);
    qp.ub[8] = 1.0;
    let st = s.solve_extended(&qp, 8);
    assert_eq!(s.extended, 0, "the tiny pivot must not be extended");
    let mut cold = ActiveSetSolver::new(ActiveSetSettings { warm_start: false, ..Default::default() });
    assert_eq!(st, cold.solve(&qp));
    if st == ActiveSetStatus::Solved {
        assert!((&s.z - &cold.z).amax() < 1e-6 * (1.0 + cold.z.amax()));
    }
}

#[test]
fn warm_bounds_on_the_last_variables_first_give_the_same_optimum() {
    // The reversed-factor path of the warm start (bounds on variables n-1, n-2, ... first).
    let mut rng = ChaCha8Rng::seed_from_u64(33);
    let mut used = 0;
    for trial in 0..60 {
        let n = rng.random_range(3..30);
        let m = rng.random_range(0..40);
        let qp = random_qp(&mut rng, n, m, true);
        let mut cold = ActiveSetSolver::new(ActiveSetSettings { warm_start: false, ..Default::default() });
        assert_eq!(cold.solve(&qp), ActiveSetStatus::Solved);
        // Bounds active at the optimum, any bound on the trailing variables, then the rows.
        let mut warm: Vec<Constraint> =
            (0..n)
                .rev()
                .take(n / 2)
                .map(|i| {
                    if rng.random_bool(0.5) && qp.lb[i].is_finite() {
                        Constraint::Lower(i)
                    } else {
                        Constraint::Upper(i)
                    }
                })
                .collect();
        warm.extend(cold.active_set().map(|(c, _)| c).filter(|c| matches!(c, Constraint::Row(_))));
        let mut s = ActiveSetSolver::default();
        assert_eq!(s.solve_from(&qp, &warm), ActiveSetStatus::Solved, "trial {trial}");
        assert_kkt(&qp, &s);
        assert!((&s.z - &cold.z).amax() < 1e-8 * (1.0 + cold.z.amax()), "trial {trial}");
        used += usize::from(n / 2 >= 2);
    }
    assert!(used > 40);
}

#[test]
fn all_finite_finds_every_non_finite_value() {
    for len in [0usize, 1, 7, 8, 9, 64, 1001] {
        let v: Vec<f64> = (0..len).map(|i| (i as f64 - 3.0) * 1e300).collect();
        assert!(super::types::all_finite(&v), "len {len}");
        for pos in [0, len / 2, len.saturating_sub(1)] {
            for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
                if len == 0 {
                    continue;
                }
                let mut w = v.clone();
                w[pos] = bad;
                assert!(!super::types::all_finite(&w), "len {len} pos {pos} {bad}");
            }
        }
    }
}

#[test]
fn bound_fixing_frees_fixed_slacks_when_their_rows_tighten() {
    // Soft rows a_i'x - s_i <= b_i with s >= 0, as the MPC output bounds. First solve: rows
    // slack, every s_i = 0 (fixed in the next solve). Then b drops below what the box on x
    // allows, so the reduced problem with s fixed is infeasible and the slacks must be freed.
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let (nx, ns) = (10, 5);
    let n = nx + ns;
    let mut qp = DenseQp::default();
    qp.resize(n, ns);
    let f = DMatrix::from_fn(nx + 2, nx, |_, _| rng.random_range(-1.0..1.0));
    qp.h.view_mut((0, 0), (nx, nx)).copy_from(&(f.transpose() * &f + DMatrix::identity(nx, nx)));
    for i in nx..n {
        qp.h[(i, i)] = 10.0;
        qp.g[i] = 5.0;
        qp.lb[i] = 0.0;
    }
    for i in 0..nx {
        qp.g[i] = rng.random_range(-3.0..3.0);
        qp.lb[i] = -1.0;
        qp.ub[i] = 1.0;
    }
    for r in 0..ns {
        for i in 0..nx {
            qp.at[(i, r)] = rng.random_range(0.5..1.0);
        }
        qp.at[(nx + r, r)] = -1.0;
        qp.b[r] = 100.0;
    }
    let mut bf = BoundFixingSolver::default();
    assert_eq!(bf.solve(&qp), ActiveSetStatus::Solved);
    qp.b.fill(-20.0);
    assert_eq!(bf.solve(&qp), ActiveSetStatus::Solved);
    assert!(bf.infeasible_rounds >= 1, "the fixed slacks made the reduced problem infeasible");
    assert_kkt_of(&qp, &bf.z, bf.active_set());
    let mut plain = ActiveSetSolver::new(ActiveSetSettings { warm_start: false, ..Default::default() });
    assert_eq!(plain.solve(&qp), ActiveSetStatus::Solved);
    assert!((&bf.z - &plain.z).amax() < 1e-8);
    assert!(bf.z.rows(nx, ns).min() > 1.0, "every slack is in use");
}

#[test]
fn fixed_variables_with_ill_conditioned_h_are_not_infeasible() {
    // lb == ub with H of condition ~1e8: rounding drift in z used to make the opposite
    // bound look violated (reported Infeasible). Found in review.
    let mut bad = 0;
    for seed in 0..200u64 {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n = 40;
        let f = DMatrix::from_fn(8, n, |_, _| rng.random_range(-1.0..1.0));
        let mut qp = DenseQp::default();
        qp.resize(n, 0);
        qp.h = f.transpose() * &f + DMatrix::identity(n, n) * 1e-6;
        qp.g = DVector::from_fn(n, |_, _| rng.random_range(-100.0..100.0));
        for i in 0..n {
            (qp.lb[i], qp.ub[i]) = if i % 5 == 0 { (0.3, 0.3) } else { (-1.0, 1.0) };
        }
        let mut s = ActiveSetSolver::default();
        if s.solve(&qp) != ActiveSetStatus::Solved {
            bad += 1;
        } else {
            assert!((0..n).all(|i| s.z[i] >= qp.lb[i] - 1e-9 && s.z[i] <= qp.ub[i] + 1e-9));
        }
    }
    assert_eq!(bad, 0, "z = 0.3 is feasible for every draw");
}

#[test]
fn bound_fixing_sees_inconsistent_bounds_of_fixed_variables() {
    let mut qp = DenseQp::default();
    qp.resize(2, 0);
    qp.h = DMatrix::identity(2, 2);
    qp.g = DVector::from_row_slice(&[10.0, 0.0]);
    qp.lb[0] = 0.0;
    qp.ub[0] = 1.0;
    let mut bf = BoundFixingSolver::default();
    assert_eq!(bf.solve(&qp), ActiveSetStatus::Solved); // z0 fixed at lb = 0 next time
    qp.ub[0] = -1.0;
    assert_eq!(bf.solve(&qp), ActiveSetStatus::Infeasible);
    qp.ub[0] = 1.0;
    qp.lb[1] = f64::INFINITY;
    assert_eq!(ActiveSetSolver::default().solve(&qp), ActiveSetStatus::Infeasible);
}

#[test]
fn one_solver_across_changing_sizes_and_empty_problems() {
    // State carried between calls (factors, candidates, fixed set, warm start) must never
    // leak into a problem of another size.
    let mut rng = ChaCha8Rng::seed_from_u64(31);
    let mut bf = BoundFixingSolver::default();
    let mut plain = ActiveSetSolver::default();
    for trial in 0..150 {
        let n = rng.random_range(1..30);
        let m = if trial % 7 == 0 { 0 } else { rng.random_range(0..60) };
        let qp = random_qp(&mut rng, n, m, true);
        for _repeat in 0..2 {
            assert_eq!(bf.solve(&qp), ActiveSetStatus::Solved, "trial {trial}");
            assert_kkt_of(&qp, &bf.z, bf.active_set());
            assert_eq!(plain.solve(&qp), ActiveSetStatus::Solved, "trial {trial}");
            assert_kkt(&qp, &plain);
        }
    }
    let empty = DenseQp::default();
    assert_eq!(bf.solve(&empty), ActiveSetStatus::Solved);
    assert_eq!(bf.z.len(), 0);
    assert_eq!(plain.solve(&empty), ActiveSetStatus::Solved);
}

#[test]
fn infeasible_and_nonconvex_are_reported() {
    let mut qp = DenseQp::default();
    qp.resize(2, 2);
    qp.h = DMatrix::identity(2, 2);
    qp.at = DMatrix::from_row_slice(2, 2, &[1.0, -1.0, 0.0, 0.0]); // z0 <= -1, -z0 <= -1
    qp.b = DVector::from_row_slice(&[-1.0, -1.0]);
    let mut s = ActiveSetSolver::default();
    assert_eq!(s.solve(&qp), ActiveSetStatus::Infeasible);
    qp.b = DVector::from_row_slice(&[1.0, 1.0]);
    qp.lb[1] = 2.0;
    qp.ub[1] = 1.0;
    assert_eq!(s.solve(&qp), ActiveSetStatus::Infeasible);
    qp.lb[1] = f64::NEG_INFINITY;
    qp.h[(1, 1)] = -1.0;
    assert_eq!(s.solve(&qp), ActiveSetStatus::NotStrictlyConvex);
    qp.h[(1, 1)] = 1.0;
    qp.g[0] = f64::NAN;
    assert_eq!(s.solve(&qp), ActiveSetStatus::NumericalError);
}

#[test]
fn candidates_persist_and_results_do_not_depend_on_them() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let qp = random_qp(&mut rng, 12, 80, true);
    let mut s = ActiveSetSolver::default();
    assert_eq!(s.solve(&qp), ActiveSetStatus::Solved);
    let (z1, scans1) = (s.z.clone(), s.full_scans);
    assert!(s.candidate_rows() > 0);
    assert_eq!(s.solve(&qp), ActiveSetStatus::Solved);
    assert!(s.full_scans <= scans1);
    assert_eq!(s.full_scans, 1, "a repeated solve needs only the final confirming scan");
    assert!((&s.z - &z1).amax() < 1e-10);
    s.reset_candidates();
    assert_eq!(s.solve(&qp), ActiveSetStatus::Solved);
    assert!((&s.z - &z1).amax() < 1e-10);
}
