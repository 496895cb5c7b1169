//! Controller properties: closed-form optimum without constraints, soft bounds and slack,
//! offset-free closed loop, in-place updates equal fresh solves, fallback, input validation.
// Index loops over zones and heaters mirror the formulas these tests check against.
#![allow(clippy::needless_range_loop)]
use mpc_core::nalgebra::{DMatrix, DVector};
use mpc_core::settings::MpcSettingsBuilder;
use mpc_core::testmodel::{narx_state, narx_thermal};
use mpc_core::{
    output_disturbance, Circuit, ConstraintSteps, Fallback, LinearMpc, MpcError, MpcSettings, MpcStatus, PerChannel,
    QpMethod, SolverSettings, StateSpace,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The tests run on the criterion configuration (Np 30, Nc 3, every step constrained,
/// clarabel tolerances 1e-8) unless they set a field themselves.
fn bench() -> MpcSettingsBuilder {
    MpcSettings::criterion_bench().into_builder()
}

fn clarabel() -> SolverSettings {
    SolverSettings { method: QpMethod::Clarabel, ..SolverSettings::criterion_bench() }
}

/// A random stable model (spectral norm of A scaled to 0.9) with affine terms.
fn random_model(rng: &mut ChaCha8Rng, nx: usize, nu: usize, ny: usize, with_d: bool) -> StateSpace {
    let mut g = |r, c| DMatrix::from_fn(r, c, |_, _| rng.random_range(-1.0..1.0));
    let a0 = g(nx, nx);
    let norm = a0.clone().svd(false, false).singular_values.max();
    let a = a0 * (0.9 / norm);
    let b = g(nx, nu);
    let c = g(ny, nx);
    let d = if with_d { g(ny, nu) * 0.3 } else { DMatrix::zeros(ny, nu) };
    let e = g(nx, 1).column(0).into_owned();
    let f = g(ny, 1).column(0).into_owned();
    StateSpace::new(a, b, c, d, e, f).unwrap()
}

/// Predictions by plain forward simulation (independent of the condensing code).
fn simulate(
    m: &StateSpace,
    x0: &[f64],
    u_prev: &[f64],
    du: &DVector<f64>,
    np: usize,
    nc: usize,
    dist: &[f64],
) -> DVector<f64> {
    let (nu, ny) = (m.nu(), m.ny());
    let mut x = DVector::from_column_slice(x0);
    let mut u = DVector::from_column_slice(u_prev);
    let mut y = DVector::zeros(np * ny);
    for k in 0..=np {
        if k < nc {
            u += du.rows(k * nu, nu);
        }
        if k >= 1 {
            let yk = &m.c * &x + &m.d * &u + &m.f + DVector::from_column_slice(dist);
            y.rows_mut((k - 1) * ny, ny).copy_from(&yk);
        }
        x = &m.a * &x + &m.b * &u + &m.e;
    }
    y
}

fn unconstrained(np: usize, nc: usize, alpha: PerChannel, beta: PerChannel) -> MpcSettings {
    bench().np(np).nc(nc).alpha(alpha).beta(beta).u_bounds(-1e9, 1e9).output_upper(false).build().unwrap()
}

#[test]
fn unconstrained_solution_equals_least_squares() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for trial in 0..6 {
        let (nx, nu, ny) = (rng.random_range(1..7), rng.random_range(1..4), rng.random_range(1..4));
        let (np, nc) = (rng.random_range(3..12), 0);
        let nc = rng.random_range(1..=np.min(4)).max(nc);
        let m = random_model(&mut rng, nx, nu, ny, trial % 2 == 0);
        let alpha: Vec<f64> = (0..ny).map(|_| rng.random_range(0.5..2.0)).collect();
        let beta: Vec<f64> = (0..nu).map(|_| rng.random_range(0.01..0.5)).collect();
        let x0: Vec<f64> = (0..nx).map(|_| rng.random_range(-1.0..1.0)).collect();
        let u_prev: Vec<f64> = (0..nu).map(|_| rng.random_range(-1.0..1.0)).collect();
        let r: Vec<f64> = (0..ny).map(|_| rng.random_range(-2.0..2.0)).collect();
        let dist: Vec<f64> = (0..ny).map(|_| rng.random_range(-0.5..0.5)).collect();

        // Least squares on columns obtained by simulating unit moves.
        let ndu = nc * nu;
        let y0 = simulate(&m, &x0, &u_prev, &DVector::zeros(ndu), np, nc, &dist);
        let mut phi = DMatrix::zeros(np * ny, ndu);
        for j in 0..ndu {
            let mut e = DVector::zeros(ndu);
            e[j] = 1.0;
            phi.set_column(j, &(simulate(&m, &x0, &u_prev, &e, np, nc, &dist) - &y0));
        }
        let w = DVector::from_fn(np * ny, |i, _| alpha[i % ny].sqrt());
        let rr = DVector::from_fn(np * ny, |i, _| r[i % ny]);
        let mut stacked = DMatrix::zeros(np * ny + ndu, ndu);
        let mut rhs = DVector::zeros(np * ny + ndu);
        for i in 0..np * ny {
            stacked.set_row(i, &(phi.row(i) * w[i]));
            rhs[i] = w[i] * (rr[i] - y0[i]);
        }
        for j in 0..ndu {
            stacked[(np * ny + j, j)] = beta[j % nu].sqrt();
        }
        let du_ls = stacked.svd(true, true).solve(&rhs, 1e-14).unwrap();

        let mut mpc = LinearMpc::new(unconstrained(np, nc, alpha.clone().into(), beta.clone().into())).unwrap();
        let sol = mpc.step(&m, &x0, &u_prev, &r, Some(&dist)).unwrap();
        assert_eq!(sol.status, MpcStatus::Solved);
        assert!(!sol.fallback);
        for j in 0..nc {
            for c in 0..nu {
                let got = sol.du_sequence[(j, c)];
                let want = du_ls[j * nu + c];
                assert!((got - want).abs() <= 1e-6 * (1.0 + want.abs()), "trial {trial} du[{j},{c}] {got} vs {want}");
            }
        }
        // Predicted outputs are the simulated ones.
        let y = simulate(&m, &x0, &u_prev, &du_ls, np, nc, &dist);
        for k in 0..np {
            for i in 0..ny {
                assert!((sol.y_pred[(k, i)] - y[k * ny + i]).abs() < 1e-6 * (1.0 + y[k * ny + i].abs()));
            }
        }
    }
}

fn thermal_case() -> (StateSpace, Vec<f64>, Vec<f64>, Vec<f64>) {
    let m = narx_thermal(2, 2, 21.0, 0.1);
    let r = vec![150.0, 140.0, 145.0, 135.0];
    let y = vec![100.0; 4];
    let u = vec![100.0; 4];
    (m, narx_state(&y, &u), u, r)
}

#[test]
fn reachable_bound_leaves_slack_zero_and_bounds_hold() {
    let (m, x0, u, r) = thermal_case();
    let s = bench().np(20).nc(3).t_over(1.0).du_max(Some(80.0.into())).build().unwrap();
    let mut mpc = LinearMpc::new(s).unwrap();
    let sol = mpc.step(&m, &x0, &u, &r, None).unwrap();
    assert_eq!(sol.status, MpcStatus::Solved);
    assert!(sol.max_slack < 1e-6, "slack {}", sol.max_slack);
    for k in 0..20 {
        for i in 0..4 {
            assert!(sol.y_pred[(k, i)] <= r[i] + 1.0 + 1e-6);
        }
    }
    let mut prev = u.clone();
    for j in 0..3 {
        for c in 0..4 {
            let v = sol.u_sequence[(j, c)];
            assert!((0.0..=500.0).contains(&v));
            assert!((v - prev[c]).abs() <= 80.0 + 1e-6);
        }
        prev = (0..4).map(|c| sol.u_sequence[(j, c)]).collect();
    }
}

#[test]
fn unreachable_bound_uses_slack_and_still_solves() {
    // Start 30 C above every reference: even all heaters off cannot satisfy y_1 <= r.
    let (m, _, _, r) = thermal_case();
    let y: Vec<f64> = r.iter().map(|v| v + 30.0).collect();
    let u = vec![300.0; 4];
    let x0 = narx_state(&y, &u);
    let mut mpc = LinearMpc::new(bench().np(15).nc(2).build().unwrap()).unwrap();
    let sol = mpc.step(&m, &x0, &u, &r, None).unwrap();
    assert_eq!(sol.status, MpcStatus::Solved);
    assert!(!sol.fallback);
    assert!(sol.max_slack > 1.0, "slack {}", sol.max_slack);
    // The slack equals the worst violation of the returned plan.
    let worst = (0..15)
        .flat_map(|k| (0..4).map(move |i| (k, i)))
        .map(|(k, i)| sol.y_pred[(k, i)] - r[i])
        .fold(f64::MIN, f64::max);
    assert!((sol.max_slack - worst).abs() < 1e-5 * worst.abs().max(1.0), "{} vs {worst}", sol.max_slack);
    // Cooling as fast as possible: all heaters off.
    assert!(sol.u.iter().all(|v| *v < 1e-5), "u {:?}", sol.u);
}

#[test]
fn closed_loop_with_output_disturbance_has_zero_steady_state_error() {
    let plant = narx_thermal(2, 2, 21.0, 0.1);
    let d_true = DVector::from_vec(vec![3.0, -2.0, 5.0, 1.0]);
    let r = vec![150.0, 140.0, 145.0, 135.0];
    let s = bench().np(20).nc(3).t_over(2.0).build().unwrap();
    let mut mpc = LinearMpc::new(s).unwrap();
    let mut x = DVector::from_vec(narx_state(&[21.0; 4], &[0.0; 4]));
    let mut u = vec![0.0; 4];
    let mut y = DVector::zeros(4);
    for _ in 0..400 {
        y = &plant.c * &x + &plant.f + &d_true;
        let d = output_disturbance(&plant, x.as_slice(), &u, y.as_slice()).unwrap();
        let sol = mpc.step(&plant, x.as_slice(), &u, &r, Some(d.as_slice())).unwrap();
        assert!(!sol.fallback, "{}", sol.status);
        u = sol.u.iter().copied().collect();
        x = &plant.a * &x + &plant.b * DVector::from_column_slice(&u) + &plant.e;
    }
    for i in 0..4 {
        assert!((y[i] - r[i]).abs() < 1e-4, "zone {i}: y {} r {}", y[i], r[i]);
    }
    // Rebuilds happen only while the screening working set grows.
    assert!(mpc.solver_setups() <= 20, "{} solver setups in 400 steps", mpc.solver_setups());
}

#[test]
fn screening_gives_the_full_problem_optimum() {
    // Heat-up from ambient with tight bounds: many rows become active over the horizon.
    let m = narx_thermal(5, 3, 21.0, 0.2);
    let r: Vec<f64> = (0..15).map(|i| 110.0 + 4.0 * i as f64).collect();
    for (np, nc, t_under) in [(30usize, 3usize, None), (20, 2, Some(5.0)), (12, 5, None)] {
        let base =
            bench().np(np).nc(nc).t_over(0.5).t_under(t_under.map(PerChannel::Scalar)).du_max(Some(150.0.into()));
        let mut active_set = LinearMpc::new(base.clone().build().unwrap()).unwrap();
        let base = base.solver(clarabel());
        let mut screened = LinearMpc::new(base.clone().screening(true).build().unwrap()).unwrap();
        let mut full = LinearMpc::new(base.screening(false).build().unwrap()).unwrap();
        for k in 0..6 {
            let y: Vec<f64> = r.iter().enumerate().map(|(i, v)| v - 40.0 + 9.0 * k as f64 + (i % 4) as f64).collect();
            let u = vec![100.0 + 60.0 * k as f64; 15];
            let x0 = narx_state(&y, &u);
            let a = screened.step(&m, &x0, &u, &r, None).unwrap();
            let b = full.step(&m, &x0, &u, &r, None).unwrap();
            let c = active_set.step(&m, &x0, &u, &r, None).unwrap();
            assert_eq!(a.status, MpcStatus::Solved);
            assert_eq!(b.status, MpcStatus::Solved);
            assert_eq!((c.status, c.qp_method), (MpcStatus::Solved, QpMethod::ActiveSet));
            // The active-set solver (QP in u, all rows) reaches the same optimum as clarabel.
            let rel_c = (c.objective - b.objective).abs() / b.objective.abs().max(1.0);
            assert!(rel_c < 1e-6, "active set vs clarabel, np {np} nc {nc} step {k}: rel {rel_c:e}");
            let rel = (a.objective - b.objective).abs() / b.objective.abs().max(1.0);
            assert!(rel < 1e-6, "np {np} nc {nc} step {k}: {} vs {} (rel {rel:e})", a.objective, b.objective);
            assert!((a.max_slack - b.max_slack).abs() < 1e-4 * (1.0 + b.max_slack));
            // The screened plan satisfies every bound of the full problem (up to its slack).
            for kk in 0..np {
                for i in 0..15 {
                    assert!(a.y_pred[(kk, i)] <= r[i] + 0.5 + a.max_slack + 1e-5);
                }
            }
        }
        assert_eq!(full.solver_setups(), 1);
    }
}

#[test]
fn in_place_updates_match_fresh_solver() {
    let models = [narx_thermal(5, 3, 21.0, 0.0), narx_thermal(5, 3, 21.0, 0.3)];
    let r: Vec<f64> = (0..15).map(|i| 120.0 + 3.0 * i as f64).collect();
    let s = bench().np(12).nc(2).screening(false).solver(clarabel()).build().unwrap();
    let mut reused = LinearMpc::new(s.clone()).unwrap();
    for k in 0..4 {
        let y: Vec<f64> = r.iter().map(|v| v - 10.0 + 8.0 * k as f64).collect();
        let u = vec![150.0 + 20.0 * k as f64; 15];
        let x0 = narx_state(&y, &u);
        let a = reused.step(&models[k % 2], &x0, &u, &r, None).unwrap();
        let b = LinearMpc::new(s.clone()).unwrap().step(&models[k % 2], &x0, &u, &r, None).unwrap();
        assert_eq!(a.status, MpcStatus::Solved);
        assert_eq!(a.solver_rebuilt, k == 0);
        assert!(
            (a.objective - b.objective).abs() <= 1e-7 * b.objective.abs().max(1.0),
            "{} vs {}",
            a.objective,
            b.objective
        );
        // Same optimum. The plan is only as sharp as the objective is curved: heater combinations
        // that barely move any zone cost only beta * du^2, so u agrees to a fraction of a watt.
        for c in 0..15 {
            assert!((a.u[c] - b.u[c]).abs() < 0.5, "step {k} heater {c}: {} vs {}", a.u[c], b.u[c]);
        }
    }
    assert_eq!(reused.solver_setups(), 1);
}

#[test]
fn failed_solve_falls_back_safely() {
    let (m, x0, _, r) = thermal_case();
    let u_prev = vec![600.0, 100.0, -5.0, 250.0];
    for (fb, want) in [(Fallback::HoldPrevious, vec![500.0, 100.0, 0.0, 250.0]), (Fallback::AllOff, vec![0.0; 4])] {
        // clarabel alone with one iteration; the active set with one step and no clarabel rescue.
        let only_clarabel = SolverSettings { max_iter: 1, ..clarabel() };
        let only_active_set =
            SolverSettings { active_set_max_iter: 1, clarabel_on_failure: false, ..SolverSettings::criterion_bench() };
        for solver in [only_clarabel, only_active_set] {
            let s = bench().np(10).nc(2).fallback(fb).solver(solver).build().unwrap();
            let mut mpc = LinearMpc::new(s).unwrap();
            let sol = mpc.step(&m, &x0, &u_prev, &r, None).unwrap();
            assert_eq!(sol.status, MpcStatus::MaxIterations);
            assert!(sol.fallback);
            assert_eq!(sol.u.as_slice(), want.as_slice());
            for j in 0..2 {
                assert_eq!(sol.u_sequence.row(j).iter().copied().collect::<Vec<_>>(), want);
            }
        }
    }
}

#[test]
fn clarabel_takes_over_when_the_active_set_solve_fails() {
    let (m, x0, u_prev, r) = thermal_case();
    let starved = SolverSettings { active_set_max_iter: 1, ..SolverSettings::criterion_bench() };
    let s = bench().np(10).nc(2).solver(starved).build().unwrap();
    let sol = LinearMpc::new(s).unwrap().step(&m, &x0, &u_prev, &r, None).unwrap();
    assert_eq!((sol.status, sol.qp_method, sol.fallback), (MpcStatus::Solved, QpMethod::Clarabel, false));
    assert!(sol.solves >= 2, "the failed active-set solve and clarabel's");
    let reference = LinearMpc::new(bench().np(10).nc(2).solver(clarabel()).build().unwrap())
        .unwrap()
        .step(&m, &x0, &u_prev, &r, None)
        .unwrap();
    assert!((sol.objective - reference.objective).abs() <= 1e-7 * reference.objective.abs().max(1.0));
}

#[test]
fn active_set_and_clarabel_agree_over_random_models_and_settings() {
    // Random models (with and without D), random horizons, move limits and lower bounds, a
    // warm-started active-set controller against a fresh clarabel one at every step.
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let mut compared = 0;
    for case in 0..40 {
        let (nx, nu, ny) = (rng.random_range(1..8), rng.random_range(1..5), rng.random_range(1..5));
        let m = random_model(&mut rng, nx, nu, ny, case % 2 == 0);
        let np = rng.random_range(1..15);
        let nc = rng.random_range(1..=np.min(4));
        let du_max = (case % 3 == 0).then(|| PerChannel::Scalar(rng.random_range(5.0..50.0)));
        let t_under = (case % 4 == 0).then(|| PerChannel::Scalar(rng.random_range(0.5..3.0)));
        let terminal = (case % 5 < 2).then(|| PerChannel::Scalar(rng.random_range(0.1..2.0)));
        // a circuit over the first heaters, limit between their lower-bound floor and their maximum
        let k = 1 + nu / 2;
        let circuits = if case % 3 == 1 {
            vec![Circuit { heaters: (0..k).collect(), limit_w: rng.random_range(-15.0..15.0) * k as f64 }]
        } else {
            Vec::new()
        };
        let b = bench()
            .np(np)
            .nc(nc)
            .u_bounds(-20.0, 20.0)
            .beta(1e-2)
            .t_over(0.2)
            .du_max(du_max)
            .t_under(t_under)
            .terminal_tolerance(terminal)
            .circuits(circuits.clone());
        let mut fast = LinearMpc::new(b.clone().build().unwrap()).unwrap();
        let slow_settings = b.solver(clarabel()).build().unwrap();
        let r: Vec<f64> = (0..ny).map(|_| rng.random_range(-3.0..3.0)).collect();
        let mut x0: Vec<f64> = (0..nx).map(|_| rng.random_range(-2.0..2.0)).collect();
        let mut u_prev: Vec<f64> = (0..nu).map(|_| rng.random_range(-20.0..20.0)).collect();
        for _step in 0..5 {
            let a = fast.step(&m, &x0, &u_prev, &r, None).unwrap();
            let c = LinearMpc::new(slow_settings.clone()).unwrap().step(&m, &x0, &u_prev, &r, None).unwrap();
            assert_eq!(c.status, MpcStatus::Solved);
            assert_eq!((a.status, a.qp_method), (MpcStatus::Solved, QpMethod::ActiveSet), "case {case}");
            // clarabel stops at a 1e-8 duality gap; the active set is exact up to rounding, so
            // it may sit slightly lower, never higher.
            let rel = (a.objective - c.objective) / c.objective.abs().max(1.0);
            assert!(
                rel.abs() < 1e-5 && rel < 1e-8,
                "case {case}: active set {} vs clarabel {} (rel {rel:e})",
                a.objective,
                c.objective
            );
            for j in 0..nc {
                for i in 0..nu {
                    assert!(a.u_sequence[(j, i)] >= -20.0 - 1e-9 && a.u_sequence[(j, i)] <= 20.0 + 1e-9);
                }
                for circ in &circuits {
                    let sum: f64 = circ.heaters.iter().map(|&h| a.u_sequence[(j, h)]).sum();
                    assert!(sum <= circ.limit_w + 1e-7, "case {case}: circuit sum {sum} > {}", circ.limit_w);
                }
            }
            assert!((a.terminal_slack - c.terminal_slack).abs() < 1e-4 * (1.0 + c.terminal_slack), "case {case}");
            // Next step: apply u, move the state.
            let u = a.u.clone();
            let x = &m.a * DVector::from_column_slice(&x0) + &m.b * &u + &m.e;
            x0 = x.iter().copied().collect();
            u_prev = u.iter().copied().collect();
            compared += 1;
        }
    }
    assert_eq!(compared, 200);
}

#[test]
fn overflowing_data_falls_back_without_panicking() {
    let (m, x0, u, r) = thermal_case();
    let mut big = m.clone();
    big.c *= 1e200;
    let mut mpc = LinearMpc::new(bench().np(10).nc(2).build().unwrap()).unwrap();
    let sol = mpc.step(&big, &x0, &u, &r, None).unwrap();
    assert!(sol.fallback);
    assert_eq!(sol.status, MpcStatus::NumericalError);
    assert_eq!(sol.u.as_slice(), u.as_slice());
    // The controller recovers on sane data.
    let sol = mpc.step(&m, &x0, &u, &r, None).unwrap();
    assert_eq!(sol.status, MpcStatus::Solved);
}

fn err_text(r: Result<impl std::fmt::Debug, MpcError>) -> String {
    r.expect_err("expected an error").to_string()
}

#[test]
fn invalid_input_gives_clear_errors() {
    let (m, x0, u, r) = thermal_case();
    let mut mpc = LinearMpc::new(bench().np(10).nc(2).build().unwrap()).unwrap();
    assert!(err_text(mpc.step(&m, &x0[..5], &u, &r, None)).contains("x0 has length 5, expected 16"));
    assert!(err_text(mpc.step(&m, &x0, &u[..3], &r, None)).contains("u_prev has length 3"));
    assert!(err_text(mpc.step(&m, &x0, &u, &r[..1], None)).contains("reference has length 1"));
    assert!(err_text(mpc.step(&m, &x0, &u, &r, Some(&[0.0; 3]))).contains("disturbance has length 3"));
    let mut bad = x0.clone();
    bad[2] = f64::NAN;
    assert!(err_text(mpc.step(&m, &bad, &u, &r, None)).contains("x0[2] = NaN"));
    let mut rn = r.clone();
    rn[0] = f64::INFINITY;
    assert!(err_text(mpc.step(&m, &x0, &u, &rn, None)).contains("reference[0] = inf"));
    for name in ["A", "B", "C", "D"] {
        let mut mm = m.clone();
        let target = match name {
            "A" => &mut mm.a,
            "B" => &mut mm.b,
            "C" => &mut mm.c,
            _ => &mut mm.d,
        };
        target[(1, 2)] = f64::NAN;
        let e = err_text(mpc.step(&mm, &x0, &u, &r, None));
        assert!(e.contains(&format!("model matrix {name}[1, 2] = NaN")), "{e}");
    }
    let mut mm = m.clone();
    mm.e[0] = f64::NAN;
    assert!(err_text(mpc.step(&mm, &x0, &u, &r, None)).contains("e[0] = NaN"));
    let mut mm = m.clone();
    mm.b = DMatrix::zeros(16, 3);
    assert!(err_text(mpc.step(&mm, &x0, &u, &r, None)).contains("model matrix D has shape (4, 4), expected (4, 3)"));
    assert!(StateSpace::new(
        DMatrix::zeros(2, 3),
        DMatrix::zeros(2, 1),
        DMatrix::zeros(1, 2),
        DMatrix::zeros(1, 1),
        DVector::zeros(2),
        DVector::zeros(1)
    )
    .is_err());

    // Settings.
    let e = err_text(bench().np(5).nc(6).build());
    assert!(e.contains("settings.nc = 6") && e.contains("np = 5"), "{e}");
    assert!(err_text(bench().alpha(-1.0).build()).contains("settings.alpha[0] = -1"));
    assert!(err_text(bench().beta(vec![0.1, -0.2]).build()).contains("settings.beta[1] = -0.2"));
    assert!(err_text(bench().u_bounds(10.0, 5.0).build())
        .contains("settings.u_min[0] = 10; allowed: <= settings.u_max[0] = 5"));
    assert!(err_text(bench().np(10).constraint_steps(vec![0, 3]).build()).contains("constraint_steps[0] = 0"));
    assert!(err_text(bench().np(10).constraint_steps(vec![4, 3]).build()).contains("strictly increasing"));
    assert!(err_text(bench().du_max(Some(0.0.into())).build()).contains("du_max[0] = 0"));
    // Per-channel lengths are checked against the model.
    let mut m2 = LinearMpc::new(bench().np(10).nc(2).alpha(vec![1.0, 2.0]).build().unwrap()).unwrap();
    assert!(err_text(m2.step(&m, &x0, &u, &r, None)).contains("settings.alpha has 2 entries"));
    assert!(err_text(MpcSettings::from_json(r#"{"np": 10, "bogus": 1}"#)).contains("unknown field `bogus`"));
}

#[test]
fn settings_round_trip_through_json() {
    let s = bench()
        .np(17)
        .nc(4)
        .beta(vec![0.1, 0.2])
        .du_max(Some(50.0.into()))
        .constraint_steps(vec![1, 5, 17])
        .build()
        .unwrap();
    let back = MpcSettings::from_json(&s.to_json()).unwrap();
    assert_eq!(s, back);
    assert_eq!(MpcSettings::from_json("{}").unwrap(), MpcSettings::default());
    for steps in [ConstraintSteps::All, ConstraintSteps::FirstQuarterLast] {
        let s = bench().constraint_steps(steps).build().unwrap();
        assert_eq!(MpcSettings::from_json(&s.to_json()).unwrap(), s);
    }
}

#[test]
fn shipped_defaults_and_the_criterion_configuration() {
    let d = MpcSettings::default();
    assert_eq!((d.np, d.nc), (20, 1));
    assert_eq!((d.alpha.clone(), d.beta.clone()), (PerChannel::Scalar(1.0), PerChannel::Scalar(1e-4)));
    assert_eq!((d.u_min.clone(), d.u_max.clone()), (PerChannel::Scalar(0.0), PerChannel::Scalar(500.0)));
    assert_eq!(d.constraint_steps, ConstraintSteps::FirstQuarterLast);
    assert_eq!(d.constrained_steps(), vec![1, 5, 20]);
    assert_eq!((d.slack_linear, d.slack_quadratic, d.fallback), (1e3, 1e3, Fallback::HoldPrevious));
    let sv = &d.solver;
    assert_eq!((sv.method, sv.max_iter), (QpMethod::ActiveSet, 100));
    assert_eq!((sv.tol_gap_abs, sv.tol_gap_rel, sv.tol_feas), (1e-6, 1e-6, 1e-6));
    // The rule follows np: a user who changes np keeps a valid setting.
    assert_eq!(bench().np(12).build().unwrap().constrained_steps(), (1..=12).collect::<Vec<_>>());
    assert_eq!(MpcSettings::builder().np(12).build().unwrap().constrained_steps(), vec![1, 3, 12]);
    let c = MpcSettings::criterion_bench();
    assert_eq!((c.np, c.nc, c.constraint_steps.clone()), (30, 3, ConstraintSteps::All));
    assert_eq!(c.solver.tol_feas, 1e-8);
    assert_eq!(
        MpcSettings {
            np: 20,
            nc: 1,
            constraint_steps: ConstraintSteps::FirstQuarterLast,
            solver: d.solver.clone(),
            ..c
        },
        d
    );
    // JSON: the rule names, a list, and a clear refusal of null.
    let s = MpcSettings::from_json(r#"{"constraint_steps": "all"}"#).unwrap();
    assert_eq!(s.constrained_steps(), (1..=20).collect::<Vec<_>>());
    let s = MpcSettings::from_json(r#"{"np": 8, "constraint_steps": "first_quarter_last"}"#).unwrap();
    assert_eq!(s.constrained_steps(), vec![1, 2, 8]);
    let e = err_text(MpcSettings::from_json(r#"{"constraint_steps": null}"#));
    assert!(e.contains("settings.constraint_steps = null") && e.contains("\"all\""), "{e}");
    let e = err_text(MpcSettings::from_json(r#"{"np": 4, "constraint_steps": [1, 5]}"#));
    assert!(e.contains("settings.constraint_steps[1] = 5") && e.contains("1..=4"), "{e}");
    assert!(matches!(
        MpcSettings::builder().nc(0).build(),
        Err(MpcError::InvalidSetting { ref field, ref value, .. }) if field == "nc" && value == "0"
    ));
}

#[test]
fn large_bank_prediction_and_screening_match_references() {
    // 6 x 4 = 24 zones: nx = 96, so the prediction takes the dense-row (gemm) path.
    let m = narx_thermal(6, 4, 21.0, 0.2);
    let n = 24;
    let r: Vec<f64> = (0..n).map(|i| 120.0 + 2.0 * i as f64).collect();
    let y: Vec<f64> = r.iter().map(|v| v - 15.0).collect();
    let u = vec![150.0; n];
    let x0 = narx_state(&y, &u);
    let s = MpcSettings::large_bank(5).unwrap();
    assert_eq!((s.nc, s.constraint_steps.clone()), (1, ConstraintSteps::Steps(vec![1, 5])));
    let mut mpc = LinearMpc::new(s.clone()).unwrap();
    let qp = mpc.condensed_qp(&m, &x0, &u, &r, None).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let du = DVector::from_fn(n, |_, _| rng.random_range(-50.0..50.0));
    let sim = simulate(&m, &x0, &u, &du, 5, 1, &vec![0.0; n]);
    let pred = &qp.y0 + &qp.phi * &du;
    assert!((pred - &sim).amax() < 1e-9 * (1.0 + sim.amax()));
    // Two constrained steps x 24 zones = 48 rows: screened, and equal to the full problem.
    let mut full = LinearMpc::new(MpcSettings { screening: false, ..s }).unwrap();
    let a = mpc.step(&m, &x0, &u, &r, None).unwrap();
    let b = full.step(&m, &x0, &u, &r, None).unwrap();
    assert_eq!((a.status, b.status), (MpcStatus::Solved, MpcStatus::Solved));
    assert!(mpc.working_rows().0 < 48, "screening did not reduce the rows");
    let rel = (a.objective - b.objective).abs() / b.objective.abs().max(1.0);
    assert!(rel < 1e-6, "{} vs {} (rel {rel:e})", a.objective, b.objective);
}

#[test]
fn a_qp_that_is_not_strictly_convex_goes_to_clarabel() {
    // No quadratic slack penalty: the slack directions have zero curvature, which the dual
    // active-set method cannot take; clarabel solves the step instead.
    let (m, x0, u_prev, r) = thermal_case();
    let s = bench().np(10).nc(2).slack_penalty(1e3, 0.0).build().unwrap();
    let sol = LinearMpc::new(s.clone()).unwrap().step(&m, &x0, &u_prev, &r, None).unwrap();
    assert_eq!((sol.status, sol.qp_method, sol.fallback), (MpcStatus::Solved, QpMethod::Clarabel, false));
    let mut no_rescue = s;
    no_rescue.solver.clarabel_on_failure = false;
    let sol = LinearMpc::new(no_rescue).unwrap().step(&m, &x0, &u_prev, &r, None).unwrap();
    assert_eq!((sol.status, sol.fallback), (MpcStatus::NumericalError, true));
}

#[test]
fn terminal_constraint_binds_changes_the_plan_and_reports_its_slack() {
    // A heavy move weight makes the plan heat too gently to end the horizon near r; the
    // terminal constraint |y_Np - r| <= 2 then forces more power now.
    let (m, x0, u, r) = thermal_case();
    let base = bench().np(20).nc(2).beta(1.0).t_over(1.0);
    for solver in [SolverSettings::criterion_bench(), clarabel()] {
        let free = LinearMpc::new(base.clone().solver(solver.clone()).build().unwrap())
            .unwrap()
            .step(&m, &x0, &u, &r, None)
            .unwrap();
        let gap_free = (0..4).map(|i| (r[i] - free.y_pred[(19, i)]).abs()).fold(0.0, f64::max);
        assert!(gap_free > 5.0, "the unconstrained plan must end far from r (gap {gap_free})");
        assert_eq!(free.terminal_slack, 0.0, "terminal constraint off: no slack reported");
        let tight =
            LinearMpc::new(base.clone().terminal_tolerance(Some(2.0.into())).solver(solver.clone()).build().unwrap())
                .unwrap()
                .step(&m, &x0, &u, &r, None)
                .unwrap();
        assert_eq!(tight.status, MpcStatus::Solved);
        for i in 0..4 {
            let e = (tight.y_pred[(19, i)] - r[i]).abs();
            assert!(e <= 2.0 + 1e-5, "{:?}: zone {i} ends {e} from r", solver.method);
        }
        assert!(tight.terminal_slack < 1e-6);
        assert!((0..4).any(|c| tight.u[c] > free.u[c] + 1.0), "the plan changes: more power now");
        // Out of reach (tolerance 0.5 C with every input capped at 120 W): the slack is the violation.
        let capped = base.clone().u_bounds(0.0, 120.0).terminal_tolerance(Some(0.5.into())).solver(solver.clone());
        let sol = LinearMpc::new(capped.build().unwrap()).unwrap().step(&m, &x0, &u, &r, None).unwrap();
        let worst = (0..4).map(|i| (sol.y_pred[(19, i)] - r[i]).abs() - 0.5).fold(f64::MIN, f64::max);
        assert!(
            worst > 1.0 && (sol.terminal_slack - worst).abs() < 1e-5 * worst.max(1.0),
            "{} vs {worst}",
            sol.terminal_slack
        );
    }
}

#[test]
fn circuit_limit_binds_on_every_move_in_both_solvers() {
    // Heaters 0 and 1 share a 300 W circuit; the map wants far more from both.
    let (m, x0, u, r) = thermal_case();
    let circ = vec![Circuit { heaters: vec![0, 1], limit_w: 300.0 }];
    let mut objectives = Vec::new();
    for solver in [SolverSettings::criterion_bench(), clarabel()] {
        let free = LinearMpc::new(bench().np(20).nc(3).solver(solver.clone()).build().unwrap())
            .unwrap()
            .step(&m, &x0, &u, &r, None)
            .unwrap();
        assert!(free.u[0] + free.u[1] > 400.0, "without the circuit the plan uses {} W", free.u[0] + free.u[1]);
        let s = bench().np(20).nc(3).circuits(circ.clone()).solver(solver.clone()).build().unwrap();
        let sol = LinearMpc::new(s).unwrap().step(&m, &x0, &u, &r, None).unwrap();
        assert_eq!(sol.status, MpcStatus::Solved);
        for j in 0..3 {
            let sum = sol.u_sequence[(j, 0)] + sol.u_sequence[(j, 1)];
            assert!(sum <= 300.0 + 1e-6, "{:?} move {j}: {sum} W", solver.method);
        }
        assert!(sol.u[0] + sol.u[1] > 300.0 - 1e-3, "the limit binds: {} W", sol.u[0] + sol.u[1]);
        objectives.push(sol.objective);
    }
    let rel = (objectives[0] - objectives[1]).abs() / objectives[1].abs().max(1.0);
    assert!(rel < 1e-5, "active set {} vs clarabel {}", objectives[0], objectives[1]);
    // settings errors name the field
    let bad = bench().circuits(vec![Circuit { heaters: vec![0, 9], limit_w: 300.0 }]).build().unwrap();
    let e = LinearMpc::new(bad).unwrap().step(&m, &x0, &u, &r, None).unwrap_err().to_string();
    assert!(e.contains("circuits[0].heaters"), "{e}");
    let e = bench().circuits(vec![Circuit { heaters: vec![0, 0], limit_w: 1.0 }]).build().unwrap_err().to_string();
    assert!(e.contains("distinct"), "{e}");
    let e =
        bench().terminal_tolerance(Some(5.0.into())).terminal_slack_penalty(0.0, 0.0).build().unwrap_err().to_string();
    assert!(e.contains("terminal_slack_linear"), "{e}");
}

/// A reference trajectory (np maps, step-major) gives the least-squares optimum against that
/// trajectory, computed here from simulated unit-move columns (independent of the condensing).
#[test]
fn reference_trajectory_unconstrained_equals_least_squares() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for trial in 0..4 {
        let (nx, nu, ny) = (rng.random_range(2..6), rng.random_range(1..3), rng.random_range(1..4));
        let (np, nc) = (rng.random_range(4..10), rng.random_range(1..3));
        let m = random_model(&mut rng, nx, nu, ny, trial % 2 == 1);
        let x0: Vec<f64> = (0..nx).map(|_| rng.random_range(-1.0..1.0)).collect();
        let u_prev: Vec<f64> = (0..nu).map(|_| rng.random_range(-1.0..1.0)).collect();
        let traj: Vec<f64> = (0..np * ny).map(|_| rng.random_range(-2.0..2.0)).collect();
        let ndu = nc * nu;
        let zero = vec![0.0; ny];
        let y0 = simulate(&m, &x0, &u_prev, &DVector::zeros(ndu), np, nc, &zero);
        let (alpha, beta): (f64, f64) = (1.3, 0.2);
        let mut stacked = DMatrix::zeros(np * ny + ndu, ndu);
        let mut rhs = DVector::zeros(np * ny + ndu);
        for j in 0..ndu {
            let mut e = DVector::zeros(ndu);
            e[j] = 1.0;
            let col = simulate(&m, &x0, &u_prev, &e, np, nc, &zero) - &y0;
            for i in 0..np * ny {
                stacked[(i, j)] = alpha.sqrt() * col[i];
            }
            stacked[(np * ny + j, j)] = beta.sqrt();
        }
        for i in 0..np * ny {
            rhs[i] = alpha.sqrt() * (traj[i] - y0[i]);
        }
        let du_ls = stacked.svd(true, true).solve(&rhs, 1e-14).unwrap();
        let mut mpc = LinearMpc::new(unconstrained(np, nc, alpha.into(), beta.into())).unwrap();
        let sol = mpc.step(&m, &x0, &u_prev, &traj, None).unwrap();
        assert_eq!(sol.status, MpcStatus::Solved);
        for j in 0..nc {
            for c in 0..nu {
                let (got, want) = (sol.du_sequence[(j, c)], du_ls[j * nu + c]);
                assert!((got - want).abs() <= 1e-6 * (1.0 + want.abs()), "trial {trial} du[{j},{c}] {got} vs {want}");
            }
        }
    }
}

/// The soft output bound follows the trajectory step by step; a trajectory that repeats one map
/// is the same problem as that map; any other length is refused.
#[test]
fn reference_trajectory_bounds_each_step_and_reduces_to_one_map() {
    let (m, x0, u, r) = thermal_case();
    let ny = r.len();
    for method in [QpMethod::ActiveSet, QpMethod::Clarabel] {
        let s = bench()
            .np(10)
            .nc(2)
            .constraint_steps(ConstraintSteps::All)
            .solver(SolverSettings { method, ..SolverSettings::criterion_bench() })
            .build()
            .unwrap();
        let np = s.np;
        let mut one = LinearMpc::new(s.clone()).unwrap();
        let mut rep = LinearMpc::new(s.clone()).unwrap();
        let repeated: Vec<f64> = (0..np).flat_map(|_| r.iter().copied()).collect();
        let a = one.step(&m, &x0, &u, &r, None).unwrap();
        let b = rep.step(&m, &x0, &u, &repeated, None).unwrap();
        for c in 0..u.len() {
            assert!((a.u[c] - b.u[c]).abs() < 1e-9 * (1.0 + a.u[c].abs()), "{method:?}: {} vs {}", a.u[c], b.u[c]);
        }
        // A ramp from 110 C rising 2 C per step: every constrained step's prediction stays
        // below its own r_k + t_over (slack zero: the ramp starts above the free response).
        let ramp: Vec<f64> = (0..np).flat_map(|k| (0..ny).map(move |_| 110.0 + 2.0 * (k + 1) as f64)).collect();
        let mut mpc = LinearMpc::new(s.clone()).unwrap();
        let sol = mpc.step(&m, &x0, &u, &ramp, None).unwrap();
        assert!(!sol.fallback, "{method:?}: {:?}", sol.status);
        let t_over = s.t_over.get(0);
        for k in 0..np {
            for i in 0..ny {
                let bound = ramp[k * ny + i] + t_over + sol.max_slack;
                assert!(sol.y_pred[(k, i)] <= bound + 1e-6, "{method:?} step {} zone {i}", k + 1);
            }
        }
        let bad = vec![100.0; ny * np + 1];
        assert!(err_text(mpc.step(&m, &x0, &u, &bad, None)).contains("reference"));
    }
}
