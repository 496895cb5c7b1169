"""Validity domain, validation across experiments, stable extrapolation and model upkeep (issue 18)."""

from __future__ import annotations

import functools
import json
from pathlib import Path

import numpy as np
import pytest

from thermorust.config.plant import PlantConfig
from thermorust.config.scenario import load_scenario
from thermorust.control.mpc.narx_mpc import NarxMpcController
from thermorust.experiments.pipeline import reference_warnings, run_scenario, validate_on
from thermorust.identification.coverage import fingerprint
from thermorust.identification.dataset import Dataset, generate_dataset
from thermorust.identification.domain import ValidityDomain, build_domain
from thermorust.identification.excitation import coverage_levels, random_levels, staircase_for_length
from thermorust.identification.narx import FitOptions, NarxModel, WaveletOptions, fit_narx
from thermorust.identification.narx.io import ModelFileError
from thermorust.identification.upkeep import residual_drift, run_dataset
from thermorust.plant.simulated import SimulatedPlant
from thermorust.store.run_store import RunStore

N_ID = 3000  # 5 h: enough for the checks below, small for CI


@functools.cache
def _experiment(kind: str, seed: int, n: int, p_max_w: float = 500.0) -> Dataset:
    with SimulatedPlant(PlantConfig.default(), seed=seed) as plant:
        h = plant.n_heaters
        exc = {
            "coverage": lambda: coverage_levels(h, n, seed, p_max_w=p_max_w),
            "random-levels": lambda: random_levels(h, n, seed, p_max_w=p_max_w),
            "staircase": lambda: staircase_for_length(h, n, seed, p_max_w=p_max_w),
        }[kind]()
        return generate_dataset(plant, exc)


@functools.cache
def _model(kind: str = "coverage", p_max_w: float = 500.0) -> NarxModel:
    return fit_narx(_experiment(kind, 0, N_ID, p_max_w), FitOptions(wavelet=WaveletOptions(max_units=15)))


# --------------------------------------------------------------- the domain itself
def test_domain_distance_is_the_distance_to_the_hull_in_whitened_units() -> None:
    # a symmetric grid on [-1, 1]^2: isotropic covariance, so whitening only divides by sigma
    # (any rotation of the principal directions keeps distances to the square)
    g = np.linspace(-1.0, 1.0, 21)
    pts = np.array([(a, b) for a in g for b in g])
    sigma = float(pts[:, 0].std())
    dom = build_domain(pts, pts, pts)
    assert np.all(dom.distance(pts) == 0.0)
    assert dom.distance(np.array([0.3, -0.2])) == 0.0
    assert dom.distance(np.array([2.0, 0.0])) == pytest.approx(1.0 / sigma, rel=1e-9)
    assert dom.distance(np.array([0.0, -1.5])) == pytest.approx(0.5 / sigma, rel=1e-9)
    np.testing.assert_array_equal(dom.zone_range_c, [[-1.0, 1.0], [-1.0, 1.0]])
    # the file form round-trips exactly and is validated
    back = ValidityDomain.from_dict(json.loads(json.dumps(dom.to_dict())))
    np.testing.assert_array_equal(back.facets, dom.facets)
    bad = dom.to_dict()
    bad["facets"] = [[1.0, 2.0]]
    with pytest.raises(ValueError, match="validity_domain.facets"):
        ValidityDomain.from_dict(bad)
    with pytest.raises(ValueError, match="version"):
        ValidityDomain.from_dict({**dom.to_dict(), "version": 9})


def test_the_model_file_carries_the_domain_and_old_files_still_load(tmp_path: Path) -> None:
    m = _model()
    assert m.validity_domain is not None
    m.save(tmp_path / "m.json")
    back = NarxModel.load(tmp_path / "m.json")
    np.testing.assert_array_equal(back.validity_domain.facets, m.validity_domain.facets)
    doc = json.loads((tmp_path / "m.json").read_text())
    # a separate section: the file's format version is the one a model without a domain gets
    m_plain = NarxModel.from_dict({k: v for k, v in doc.items() if k != "validity_domain"})
    assert doc["version"] == json.loads(m_plain.to_json())["version"]
    # a file written before domains existed: loads, no domain, the controller reports no distance
    old = {k: v for k, v in doc.items() if k != "validity_domain"}
    m_old = NarxModel.from_dict(old)
    assert m_old.validity_domain is None
    ctl = NarxMpcController(m_old)
    ctl.reset(np.full(15, 21.0))
    assert "domain_distance" not in ctl.step(np.full(15, 21.0), np.full(15, 150.0)).signals
    # the Rust reader skips the section: same numbers as numpy and as the file without it
    x, _ = m.build_regressors(
        _experiment("coverage", 0, N_ID).outputs_c[:50], _experiment("coverage", 0, N_ID).inputs_w[:50]
    )
    rust_new, rust_old = back.to_rust(), m_old.to_rust()
    for i in (0, 20, 40):
        np.testing.assert_array_equal(rust_new.evaluate(x[i]), rust_old.evaluate(x[i]))
        assert np.max(np.abs(rust_new.evaluate(x[i]) - m.predict(x[i]))) < 1e-9
    # a broken section is named
    doc["validity_domain"]["projection"] = [[1.0]]
    with pytest.raises(ModelFileError, match="validity_domain"):
        NarxModel.from_dict(doc)


# ------------------------------------------------------------------- controller, run
def test_the_controller_reports_the_distance_outside_the_domain() -> None:
    m = _model()
    ctl = NarxMpcController(m)
    assert ctl.signals["domain_distance"].size == "scalar"
    ds = _experiment("coverage", 0, N_ID)
    k = N_ID // 2  # a regressor of the training data, mid-experiment
    ctl.reset(ds.outputs_c[k - 1], ds.inputs_w[k - 1])
    inside = ctl.step(ds.outputs_c[k], ds.outputs_c[k]).signals["domain_distance"]
    ctl.reset(np.full(15, 400.0))  # a sheet far hotter than any training sample
    outside = ctl.step(np.full(15, 400.0), np.full(15, 400.0)).signals["domain_distance"]
    assert outside > 1.0 > inside >= 0.0


def test_run_warns_before_a_reference_map_above_the_identified_range_naming_the_zones() -> None:
    m = _model("random-levels", p_max_w=200.0)  # a cool experiment: zones stay well below 165 C
    hi = m.validity_domain.zone_range_c[:, 1]
    scenario = load_scenario("paper-sim")
    warnings = reference_warnings(m, scenario)
    above = [j + 1 for j in range(15) if scenario.reference_c[j] > hi[j]]
    assert above and len(warnings) == 1
    for zone in above:
        assert f"zone {zone} (" in warnings[0]
    assert "above the identified temperature range" in warnings[0]
    assert reference_warnings(_model(), scenario) == []  # the default experiment covers the map


def test_the_report_flags_extrapolated_steps(tmp_path: Path) -> None:
    from thermorust.analysis.report import write_report

    m = _model("random-levels", p_max_w=200.0)
    m.save(tmp_path / "cool.json")
    scenario = load_scenario("paper-sim").with_overrides(duration_s=120.0)
    with RunStore(tmp_path / "r.sqlite") as store:
        res = run_scenario(scenario, m, tmp_path / "cool.json", store)
        run = store.load_run(res.run_id)
        dist = run.signals["domain_distance"]
        assert np.all(np.isfinite(dist)) and np.any(dist > 0)  # heaters at full power: never in its data
        text = write_report(store, res.run_id, tmp_path / "rep").read_text()
    assert "The model extrapolated" in text and f"at {int(np.sum(dist > 0))} of" in text


# ---------------------------------------------------------------- stable extrapolation
def test_free_run_30_percent_above_the_training_range_stays_bounded_without_clipping() -> None:
    m = _model("random-levels", p_max_w=250.0)
    t_lo, t_hi = float(m.validity_domain.zone_range_c[:, 0].min()), float(m.validity_domain.zone_range_c[:, 1].max())
    start = t_hi + 0.3 * (t_hi - t_lo)  # 30 % of the training span above its top
    n = 1500  # 2.5 h: many sheet time constants
    u = np.full((n, m.n_heaters), 250.0)  # the hottest input the data saw, on every heater
    y = m.simulate(np.full((m.max_lag, m.n_zones), start), u)
    assert np.all(np.isfinite(y))
    # bounded: it settles to a fixed point (the last 500 samples, 50 min, move < 0.5 C) within one
    # training span of the start, and never below ambient - 5 C. Not accurate there: the simulator
    # settles at 143-185 C under this input, the model up to about 45 C higher (RESULTS.md)
    assert np.ptp(y[-500:], axis=0).max() < 0.5
    assert y.max() < start + (t_hi - t_lo) and y.min() > 16.0
    # the linear part alone (units vanish far away) is a stable recursion
    th = np.stack([f.p @ f.l_coef for f in m.outputs])
    z, na = m.n_zones, m.output_lags
    a = np.zeros((z * na, z * na))
    a[:z] = th[:, : z * na]
    a[z:, :-z] = np.eye(z * (na - 1))
    assert np.max(np.abs(np.linalg.eigvals(a))) < 1.0


def test_an_unstable_linear_part_is_contracted_and_the_free_run_stays_bounded() -> None:
    # 1200 samples: too short; its least-squares linear part has poles up to about 1.04 (measured),
    # and unstabilized its N = 100 free run left the data by thousands of degrees
    m = fit_narx(_experiment("coverage", 0, 1200))
    st = m.fit_info["stability"]
    assert st["linear_radius_before"] > 1.0 and (st["poles_moved"] > 0 or st["contraction"] < 1.0)
    # independent companion matrix of the linear part (lag blocks of theta = P L, scaled units)
    th = np.stack([f.p @ f.l_coef for f in m.outputs])
    a = np.zeros((30, 30))
    a[:15] = th[:, :30]
    a[15:, :15] = np.eye(15)
    assert np.max(np.abs(np.linalg.eigvals(a))) == pytest.approx(0.995, abs=1e-6)
    t_hi = float(m.validity_domain.zone_range_c[:, 1].max())
    rng = np.random.default_rng(3)
    u = np.repeat(rng.uniform(0.0, 500.0, size=(100, 15)), 50, axis=0)  # 5000 samples, any levels
    y = m.simulate(np.full((2, 15), 1.3 * t_hi), u)
    assert np.all(np.isfinite(y)) and np.abs(y).max() < 3.0 * t_hi


# ----------------------------------------------------------- validation across experiments
def test_validate_scores_training_tail_and_other_experiments_whole(tmp_path: Path) -> None:
    m = _model()
    own = _experiment("coverage", 0, N_ID)
    other = _experiment("staircase", 5, 1200)
    assert fingerprint(own.outputs_c, own.inputs_w) in m.fit_info["training_fingerprints"]
    v = validate_on(m, [own, other], ["own", "stair5"], tmp_path)
    e_own, e_other = (r["experiment"] for r in v.results)
    assert e_own["training_data"] and v.results[0]["test_start_index"] == int(0.75 * N_ID)
    assert not e_other["training_data"] and v.results[1]["test_start_index"] == 0
    assert e_other["ranges"]["zone_c"][1] == pytest.approx(float(other.outputs_c.max()))
    # its held-out tail lies inside the training range; at this reduced size (2250 training samples)
    # 1.6 % of it is flagged (full size, 12000: RESULTS.md "Validity domain")
    assert e_own["extrapolated"]["share"] <= 0.03
    saved = json.loads((tmp_path / "stair5" / "validation.json").read_text())
    assert saved["experiments"]["training_range"]["zone_c"][1] == pytest.approx(
        float(own.outputs_c[: int(0.75 * N_ID)].max())
    )
    assert "training data: zones" in v.table_text and "stair5" in v.table_text


# --------------------------------------------------------------------------- upkeep
def test_upkeep_residuals_of_stored_runs_and_their_drift(tmp_path: Path) -> None:
    m = _model()
    m.save(tmp_path / "m.json")
    scenario = load_scenario("paper-sim").with_overrides(duration_s=90.0)
    with RunStore(tmp_path / "r.sqlite") as store:
        ids = [run_scenario(scenario, m, tmp_path / "m.json", store).run_id for _ in range(3)]
        ds = run_dataset(store, ids[0])
        run = store.load_run(ids[0])
        np.testing.assert_array_equal(ds.outputs_c, run.temperatures_c)
        out = residual_drift(m, store, ids)
        assert residual_drift(m, store, ids[:2])["drift"] is None  # a slope needs three runs
    # independent residuals: y(t) - F(X_t) by hand from the regressor layout
    y, u = run.temperatures_c, run.powers_w
    x = np.concatenate([y[1:-1], y[:-2], u[1:-1], u[:-2]], axis=1)
    by_hand = np.sqrt(np.mean((y[2:] - m.predict(x)) ** 2, axis=0))
    np.testing.assert_allclose(out["runs"][0]["rmse_c"], by_hand, rtol=1e-12)
    slope = np.polyfit(np.arange(3.0), [r["rmse_c"][0] for r in out["runs"]], 1)[0]
    assert out["drift"]["rmse_slope_c_per_run"][0] == pytest.approx(slope, abs=1e-12)


# ------------------------------------------------------------------------------ CLI
def test_cli_validate_several_datasets_run_warning_and_upkeep(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from thermorust.cli import main

    own, other = _experiment("coverage", 0, N_ID), _experiment("staircase", 5, 1200)
    own.save(tmp_path / "own.npz")
    other.save(tmp_path / "stair5.npz")
    _model().save(tmp_path / "m.json")
    _model("random-levels", p_max_w=200.0).save(tmp_path / "cool.json")
    args = ["validate", "--model", str(tmp_path / "m.json"), "--dataset", str(tmp_path / "own.npz")]
    assert main([*args, str(tmp_path / "stair5.npz"), "--out", str(tmp_path / "val")]) == 0
    printed = capsys.readouterr().out
    assert "training data: zones" in printed and "stair5" in printed and "whole" in printed
    assert (tmp_path / "val" / "validation.json").is_file()
    assert json.loads((tmp_path / "val" / "stair5" / "validation.json").read_text())["test_start_index"] == 0

    db = str(tmp_path / "runs.sqlite")
    run = ["run", "paper-sim", "--duration", "30", "--store", db, "--model"]
    assert main([*run, str(tmp_path / "cool.json")]) == 0
    err = capsys.readouterr().err
    assert "warning" in err and "above the identified temperature range" in err and "zone 1 (165.5 C" in err
    for _ in range(2):
        assert main([*run, str(tmp_path / "m.json")]) == 0
    assert "above the identified" not in capsys.readouterr().err

    up = ["upkeep", "--model", str(tmp_path / "m.json"), "--store", db, "--out", str(tmp_path / "up")]
    assert main([*up, "--refit", str(tmp_path / "own.npz")]) == 0
    doc = json.loads((tmp_path / "up" / "upkeep.json").read_text())
    assert [r["run_id"] for r in doc["residuals"]["runs"]] == [1, 2, 3]
    assert doc["residuals"]["drift"] is not None and doc["refit"]["residuals"]["runs"]
    assert NarxModel.load(tmp_path / "up" / "model.json").validity_domain is not None
