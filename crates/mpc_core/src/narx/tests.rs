//! Tests of the NARX evaluation: the formula, analytic Jacobians, linearization, the regressor
//! layout and the model-file checks.
use super::*;

/// A hand-written 2-zone, 1-heater model with one scaling function and one wavelet per zone.
fn model_json(target: &str) -> String {
    // n = 2*2 + 1*2 = 6 regressors; Q has q = 2 columns.
    let q = "[[0.5,0.1],[0.2,-0.3],[0.0,0.4],[0.1,0.1],[-0.2,0.3],[0.3,0.0]]";
    let p = "[[1,0],[0,1],[0,0],[0,0],[0,0],[0,0]]";
    let out = |a: f64| {
        format!(
            r#"{{"offset":{a},"r":[0.1,0.2,0.3,0.4,0.5,0.6],"P":{p},"L":[0.7,-0.2],"Q":{q},
            "scaling_functions":{{"coefficient":[{a}],"dilation":[0.8],"centre":[[0.1,-0.2]]}},
            "wavelets":{{"coefficient":[-0.3],"dilation":[1.3],"centre":[[0.4,0.2]]}}}}"#
        )
    };
    format!(
        r#"{{"format":"thermorust.narx","version":1,"n_zones":2,"n_heaters":1,"output_lags":2,
        "input_lags":2,"sample_time_s":6.0,"target":"{target}",
        "scaling":{{"y_offset":[100.0,90.0],"y_scale":[30.0,20.0],"u_offset":[250.0],"u_scale":[140.0]}},
        "outputs":[{},{}]}}"#,
        out(0.25),
        out(-0.5)
    )
}

const X: [f64; 6] = [120.0, 95.0, 118.0, 93.0, 300.0, 200.0];

/// Direct transcription of the formula, independent of the optimised path.
fn reference(m: &str, x: &[f64]) -> Vec<f64> {
    let v: serde_json::Value = serde_json::from_str(m).unwrap();
    let f = |v: &serde_json::Value| v.as_f64().unwrap();
    let sc = &v["scaling"];
    let xo = [
        f(&sc["y_offset"][0]),
        f(&sc["y_offset"][1]),
        f(&sc["y_offset"][0]),
        f(&sc["y_offset"][1]),
        f(&sc["u_offset"][0]),
        f(&sc["u_offset"][0]),
    ];
    let xsc = [
        f(&sc["y_scale"][0]),
        f(&sc["y_scale"][1]),
        f(&sc["y_scale"][0]),
        f(&sc["y_scale"][1]),
        f(&sc["u_scale"][0]),
        f(&sc["u_scale"][0]),
    ];
    let xs: Vec<f64> = (0..6).map(|i| (x[i] - xo[i]) / xsc[i]).collect();
    (0..2)
        .map(|j| {
            let o = &v["outputs"][j];
            let xc: Vec<f64> = (0..6).map(|i| xs[i] - f(&o["r"][i])).collect();
            let mut g = f(&o["offset"]);
            // (x - r) P L
            for i in 0..6 {
                for c in 0..2 {
                    g += xc[i] * f(&o["P"][i][c]) * f(&o["L"][c]);
                }
            }
            let z: Vec<f64> = (0..2).map(|c| (0..6).map(|i| xc[i] * f(&o["Q"][i][c])).sum()).collect();
            for (key, wav) in [("scaling_functions", false), ("wavelets", true)] {
                let u = &o[key];
                let b = f(&u["dilation"][0]);
                let rho: f64 = (0..2).map(|c| (b * (z[c] - f(&u["centre"][0][c]))).powi(2)).sum();
                let val = if wav { (2.0 - rho) * (-rho / 2.0).exp() } else { (-rho / 2.0).exp() };
                g += f(&u["coefficient"][0]) * val;
            }
            if v["target"] == "increment" {
                g += xs[j];
            }
            f(&sc["y_offset"][j]) + f(&sc["y_scale"][j]) * g
        })
        .collect()
}

#[test]
fn evaluate_matches_formula() {
    for t in ["level", "increment"] {
        let js = model_json(t);
        let m = WaveletNarx::from_json(&js).unwrap();
        let y = m.evaluate(&X).unwrap();
        let r = reference(&js, &X);
        for j in 0..2 {
            assert!((y[j] - r[j]).abs() < 1e-12 * (1.0 + r[j].abs()), "{t}: {} vs {}", y[j], r[j]);
        }
    }
}

#[test]
fn jacobian_matches_central_differences() {
    for t in ["level", "increment"] {
        let m = WaveletNarx::from_json(&model_json(t)).unwrap();
        let jac = m.jacobian(&X).unwrap();
        for i in 0..6 {
            let hstep = 1e-5 * X[i].abs().max(1.0);
            let mut xp = X;
            let mut xm = X;
            xp[i] += hstep;
            xm[i] -= hstep;
            let d = (m.evaluate(&xp).unwrap() - m.evaluate(&xm).unwrap()) / (2.0 * hstep);
            for j in 0..2 {
                assert!((d[j] - jac[(j, i)]).abs() < 1e-6, "{t} d y{j}/d x{i}: fd {} vs {}", d[j], jac[(j, i)]);
            }
        }
    }
}

#[test]
fn linearized_model_reproduces_one_step_at_operating_point() {
    let m = WaveletNarx::from_json(&model_json("level")).unwrap();
    let ss = m.linearize(&X).unwrap();
    let x = DVector::from_column_slice(&X);
    let y_lin = &ss.c * &x + &ss.f;
    let y_nl = m.evaluate(&X).unwrap();
    assert!((y_lin - &y_nl).amax() < 1e-10);
    // next state from the linear model = shift of the nonlinear step
    let u = [310.0];
    let x_next = &ss.a * &x + &ss.b * DVector::from_column_slice(&u) + &ss.e;
    let want = m.shift(&X, y_nl.as_slice(), &u).unwrap();
    assert!((x_next - want).amax() < 1e-10);
}

#[test]
fn regressor_and_shift_layout() {
    let m = WaveletNarx::from_json(&model_json("level")).unwrap();
    let y = DMatrix::from_row_slice(3, 2, &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
    let u = DMatrix::from_row_slice(2, 1, &[7.0, 8.0]);
    let x = m.regressor(&y, &u).unwrap();
    assert_eq!(x.as_slice(), &[5.0, 6.0, 3.0, 4.0, 8.0, 7.0]);
    let xn = m.shift(x.as_slice(), &[9.0, 10.0], &[11.0]).unwrap();
    assert_eq!(xn.as_slice(), &[9.0, 10.0, 5.0, 6.0, 11.0, 8.0]);
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(64))]
    /// Anywhere in (and well outside) the operating range: analytic = numerical Jacobian,
    /// optimised evaluation = the formula.
    #[test]
    fn jacobian_and_value_hold_everywhere(
        t in proptest::collection::vec(20.0f64..250.0, 4),
        u in proptest::collection::vec(0.0f64..500.0, 2),
        inc in proptest::bool::ANY,
    ) {
        let js = model_json(if inc { "increment" } else { "level" });
        let m = WaveletNarx::from_json(&js).unwrap();
        let x = [t[0], t[1], t[2], t[3], u[0], u[1]];
        let (y, jac) = m.evaluate_with_jacobian(&x).unwrap();
        let r = reference(&js, &x);
        for j in 0..2 {
            proptest::prop_assert!((y[j] - r[j]).abs() < 1e-10 * (1.0 + r[j].abs()));
        }
        for i in 0..6 {
            let h = 1e-5 * x[i].abs().max(1.0);
            let (mut xp, mut xm) = (x, x);
            xp[i] += h;
            xm[i] -= h;
            let d = (m.evaluate(&xp).unwrap() - m.evaluate(&xm).unwrap()) / (2.0 * h);
            for j in 0..2 {
                proptest::prop_assert!((d[j] - jac[(j, i)]).abs() < 1e-6, "d y{}/d x{}: {} vs {}", j, i, d[j], jac[(j, i)]);
            }
        }
    }
}

#[test]
fn bad_files_are_rejected_with_clear_errors() {
    let good = model_json("level");
    let err = |s: &str| WaveletNarx::from_json(s).unwrap_err().to_string();
    assert!(err("{not json").contains("not valid JSON"));
    assert!(err(&good.replace("\"version\":1", "\"version\":3")).contains("version"));
    // version 2 must say which heater filters it has
    assert!(err(&good.replace("\"version\":1", "\"version\":2")).contains("input_filters"));
    assert!(err(&good.replace("thermorust.narx", "other")).contains("format"));
    assert!(err(&good.replace("\"level\"", "\"speed\"")).contains("target"));
    assert!(err(&good.replace("\"y_scale\":[30.0,20.0]", "\"y_scale\":[30.0]")).contains("y_scale"));
    assert!(err(&good.replace("\"dilation\":[0.8]", "\"dilation\":[-0.8]")).contains("dilation"));
    let m = WaveletNarx::from_json(&good).unwrap();
    assert!(m.evaluate(&[1.0; 5]).unwrap_err().to_string().contains("expected 6"));
    assert!(m.evaluate(&[f64::NAN; 6]).unwrap_err().to_string().contains("not finite"));
}

/// The 2-zone model of `model_json` in version 2 with one heater filter (tau 60 s): n = 7.
fn filter_model_json() -> String {
    let q = "[[0.5,0.1],[0.2,-0.3],[0.0,0.4],[0.1,0.1],[-0.2,0.3],[0.3,0.0],[0.25,-0.15]]";
    let p = "[[1,0],[0,1],[0,0],[0,0],[0,0],[0,0],[0.5,0.5]]";
    let out = |a: f64| {
        format!(
            r#"{{"offset":{a},"r":[0.1,0.2,0.3,0.4,0.5,0.6,0.7],"P":{p},"L":[0.7,-0.2],"Q":{q},
            "scaling_functions":{{"coefficient":[{a}],"dilation":[0.8],"centre":[[0.1,-0.2]]}},
            "wavelets":{{"coefficient":[-0.3],"dilation":[1.3],"centre":[[0.4,0.2]]}}}}"#
        )
    };
    format!(
        r#"{{"format":"thermorust.narx","version":2,"n_zones":2,"n_heaters":1,"output_lags":2,
        "input_lags":2,"sample_time_s":6.0,"target":"level","input_filters":{{"time_constants_s":[60.0]}},
        "scaling":{{"y_offset":[100.0,90.0],"y_scale":[30.0,20.0],"u_offset":[250.0],"u_scale":[140.0]}},
        "outputs":[{},{}]}}"#,
        out(0.25),
        out(-0.5)
    )
}

#[test]
fn version_1_reads_as_version_2_without_filters() {
    let v1 = model_json("level");
    let v2 = v1.replace("\"version\":1", "\"version\":2,\"input_filters\":{\"time_constants_s\":[]}");
    let (a, b) = (WaveletNarx::from_json(&v1).unwrap(), WaveletNarx::from_json(&v2).unwrap());
    assert!(a.filter_poles().is_empty() && b.filter_poles().is_empty());
    assert_eq!(a.evaluate(&X).unwrap(), b.evaluate(&X).unwrap());
    assert_eq!(a.linearize(&X).unwrap().a, b.linearize(&X).unwrap().a);
}

#[test]
fn heater_filter_layout_jacobian_and_linearization() {
    let m = WaveletNarx::from_json(&filter_model_json()).unwrap();
    let a_f = (-6.0f64 / 60.0).exp();
    assert_eq!(m.n_regressors(), 7);
    assert!((m.filter_poles()[0] - a_f).abs() < 1e-15);
    // regressor: w(t-1) from 0 W over the whole input history, by the recurrence written out
    let y = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 3.0, 4.0]);
    let u = DMatrix::from_row_slice(3, 1, &[100.0, 200.0, 300.0]);
    let x = m.regressor(&y, &u).unwrap();
    let w = ((1.0 - a_f) * 100.0 * a_f + (1.0 - a_f) * 200.0) * a_f + (1.0 - a_f) * 300.0;
    assert_eq!(&x.as_slice()[..6], &[3.0, 4.0, 1.0, 2.0, 300.0, 200.0]);
    assert!((x[6] - w).abs() < 1e-12);
    let xn = m.shift(x.as_slice(), &[5.0, 6.0], &[400.0]).unwrap();
    assert!((xn[6] - (a_f * w + (1.0 - a_f) * 400.0)).abs() < 1e-12);
    // Jacobian by central differences, the filter entry included
    let xo = [120.0, 95.0, 118.0, 93.0, 300.0, 200.0, 260.0];
    let jac = m.jacobian(&xo).unwrap();
    for i in 0..7 {
        let h = 1e-5 * xo[i].abs().max(1.0);
        let (mut xp, mut xm) = (xo, xo);
        xp[i] += h;
        xm[i] -= h;
        let d = (m.evaluate(&xp).unwrap() - m.evaluate(&xm).unwrap()) / (2.0 * h);
        for j in 0..2 {
            assert!((d[j] - jac[(j, i)]).abs() < 1e-6, "d y{j}/d x{i}: {} vs {}", d[j], jac[(j, i)]);
        }
    }
    assert!(jac[(0, 6)].abs() > 1e-3, "the filter regressor enters the model");
    // linearization: the next state of the linear model is the nonlinear shift
    let ss = m.linearize(&xo).unwrap();
    let xv = DVector::from_column_slice(&xo);
    let y_nl = m.evaluate(&xo).unwrap();
    let x_next = &ss.a * &xv + &ss.b * DVector::from_column_slice(&[310.0]) + &ss.e;
    let want = m.shift(&xo, y_nl.as_slice(), &[310.0]).unwrap();
    assert!((x_next - want).amax() < 1e-10);
    let bad = filter_model_json().replace("[60.0]", "[-1.0]");
    assert!(WaveletNarx::from_json(&bad).unwrap_err().to_string().contains("time_constants_s[0]"));
}

#[test]
fn the_validity_domain_section_is_skipped_and_changes_nothing() {
    let plain = model_json("level");
    let with_domain = plain.replacen(
        "\"outputs\":",
        r#""validity_domain":{"version":1,"centre":[0,0],"projection":[[1.0]],"facets":[[1.0,-1.0]],
        "zone_range_c":[[21.0,250.0]],"heater_range_w":[[0.0,500.0]]},"outputs":"#,
        1,
    );
    assert!(with_domain.contains("validity_domain"));
    let a = WaveletNarx::from_json(&plain).unwrap();
    let b = WaveletNarx::from_json(&with_domain).unwrap();
    assert_eq!(a.evaluate(&X).unwrap(), b.evaluate(&X).unwrap());
    assert_eq!(a.jacobian(&X).unwrap(), b.jacobian(&X).unwrap());
}

/// `filter_model_json` rewritten as version 3: its outputs' identical (r, P, Q) moved to `bases`.
fn shared_basis_json() -> String {
    let mut v: serde_json::Value = serde_json::from_str(&filter_model_json()).unwrap();
    let mut basis = serde_json::Map::new();
    for o in v["outputs"].as_array_mut().unwrap() {
        let o = o.as_object_mut().unwrap();
        for key in ["r", "P", "Q"] {
            basis.insert(key.to_string(), o.remove(key).unwrap());
        }
        o.insert("basis".into(), 0.into());
    }
    v["bases"] = serde_json::Value::Array(vec![serde_json::Value::Object(basis)]);
    v["version"] = 3.into();
    v.to_string()
}

#[test]
fn version_3_shared_bases_read_like_per_output_copies() {
    let (a, b) =
        (WaveletNarx::from_json(&filter_model_json()).unwrap(), WaveletNarx::from_json(&shared_basis_json()).unwrap());
    let xo = [120.0, 95.0, 118.0, 93.0, 300.0, 200.0, 260.0];
    assert_eq!(a.evaluate(&xo).unwrap(), b.evaluate(&xo).unwrap());
    assert_eq!(a.jacobian(&xo).unwrap(), b.jacobian(&xo).unwrap());
    let bad = shared_basis_json().replace("\"basis\":0", "\"basis\":3");
    assert!(WaveletNarx::from_json(&bad).unwrap_err().to_string().contains("outputs[0].basis"));
    let none = shared_basis_json().replace("\"version\":3", "\"version\":2");
    assert!(WaveletNarx::from_json(&none).unwrap_err().to_string().contains("r/P/Q"));
}

/// `shared_basis_json` as a neighbourhood model (version 4): output j sees only `seen[j]`, its
/// basis the rows of those entries; and, as the independent reference, the same functions in
/// version 3 with the full basis whose rows outside `seen[j]` are zero (then (x - r) P and
/// (x - r) Q do not depend on those entries, so both files define the same functions).
fn neighbourhood_jsons(seen: [&[usize]; 2]) -> (String, String) {
    let v: serde_json::Value = serde_json::from_str(&shared_basis_json()).unwrap();
    let basis = &v["bases"][0];
    let rows = |key: &str, ix: &[usize], keep: bool| -> serde_json::Value {
        let all = basis[key].as_array().unwrap();
        let pick: Vec<serde_json::Value> = if keep {
            ix.iter().map(|&i| all[i].clone()).collect()
        } else {
            all.iter()
                .enumerate()
                .map(|(i, row)| {
                    if ix.contains(&i) || !row.is_array() {
                        row.clone()
                    } else {
                        serde_json::Value::Array(vec![0.0.into(); row.as_array().unwrap().len()])
                    }
                })
                .collect()
        };
        serde_json::Value::Array(pick)
    };
    let (mut local, mut padded) = (v.clone(), v.clone());
    let mut lb = Vec::new();
    let mut pb = Vec::new();
    for (j, ix) in seen.iter().enumerate() {
        let mut b = serde_json::Map::new();
        let mut p = serde_json::Map::new();
        for key in ["r", "P", "Q"] {
            b.insert(key.into(), rows(key, ix, true));
            p.insert(key.into(), rows(key, ix, false));
        }
        lb.push(serde_json::Value::Object(b));
        pb.push(serde_json::Value::Object(p));
        local["outputs"][j]["basis"] = j.into();
        local["outputs"][j]["regressors"] = ix.to_vec().into();
        padded["outputs"][j]["basis"] = j.into();
    }
    local["bases"] = lb.into();
    padded["bases"] = pb.into();
    local["version"] = 4.into();
    (local.to_string(), padded.to_string())
}

#[test]
fn version_4_neighbourhood_outputs_match_the_zero_padded_global_model() {
    let (local, padded) = neighbourhood_jsons([&[0, 2, 4, 6], &[1, 3, 5]]);
    let (a, b) = (WaveletNarx::from_json(&local).unwrap(), WaveletNarx::from_json(&padded).unwrap());
    for xo in [[120.0, 95.0, 118.0, 93.0, 300.0, 200.0, 260.0], [60.0, 40.0, 70.0, 45.0, 0.0, 500.0, 100.0]] {
        let (ya, ja) = a.evaluate_with_jacobian(&xo).unwrap();
        let (yb, jb) = b.evaluate_with_jacobian(&xo).unwrap();
        assert!((ya - yb).amax() < 1e-12);
        assert!((&ja - &jb).amax() < 1e-12 * jb.amax().max(1.0));
        // the rows are zero outside each output's neighbourhood
        for i in [1, 3, 5] {
            assert_eq!(ja[(0, i)], 0.0);
        }
        for i in [0, 2, 4, 6] {
            assert_eq!(ja[(1, i)], 0.0);
        }
    }
    // bad neighbourhoods are refused, naming the field
    let err = |s: &str| WaveletNarx::from_json(s).unwrap_err().to_string();
    assert!(err(&local.replace("\"regressors\":[1,3,5]", "\"regressors\":[3,1,5]")).contains("outputs[1].regressors"));
    assert!(err(&local.replace("\"regressors\":[1,3,5]", "\"regressors\":[1,3,9]")).contains("outputs[1].regressors"));
    let short = err(&local.replace("\"regressors\":[1,3,5]", "\"regressors\":[1,3]"));
    assert!(short.contains("bases[1].r"), "{short}");
}

#[test]
fn evaluate_rows_matches_row_by_row() {
    let (local, _) = neighbourhood_jsons([&[0, 2, 4, 6], &[1, 3, 5]]);
    for text in [local, shared_basis_json(), filter_model_json()] {
        let m = WaveletNarx::from_json(&text).unwrap();
        let x =
            DMatrix::from_fn(5, 7, |r, c| 40.0 + 17.0 * ((r * 7 + c) as f64).sin() + if c >= 4 { 200.0 } else { 60.0 });
        let batch = m.evaluate_rows(&x).unwrap();
        for r in 0..5 {
            let row: Vec<f64> = x.row(r).iter().copied().collect();
            let y = m.evaluate(&row).unwrap();
            for j in 0..2 {
                assert!((batch[(r, j)] - y[j]).abs() <= 1e-10 * y[j].abs().max(1.0), "row {r} zone {j}");
            }
        }
        assert!(m.evaluate_rows(&DMatrix::zeros(2, 6)).unwrap_err().to_string().contains("regressors"));
    }
}
