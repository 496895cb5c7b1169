"""Validation measures, residual correlation bands, N-step prediction bookkeeping, outputs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from narx_testsystem import linear_dataset, make_dataset
from thermorust.identification.narx import FitOptions, WaveletOptions, fit_narx
from thermorust.identification.validation import (
    correlation,
    matlab_fit,
    n_step_predictions,
    paper_fit,
    validate,
    write_validation,
)


def test_fit_measures_closed_form() -> None:
    y = np.array([[0.0], [1.0], [2.0], [3.0]])
    assert paper_fit(y, y)[0] == 100.0 and matlab_fit(y, y)[0] == 100.0
    # constant offset 0.3: RMSE 0.3, range 3 -> 90; |y - mean| = sqrt(5) -> 100 (1 - 0.6 / sqrt 5)
    assert np.isclose(paper_fit(y, y + 0.3)[0], 90.0)
    assert np.isclose(matlab_fit(y, y + 0.3)[0], 100 * (1 - 0.6 / np.sqrt(5.0)))
    assert np.isclose(matlab_fit(y, np.full_like(y, 1.5))[0], 0.0)


def test_correlation_of_white_noise_and_ar1() -> None:
    rng = np.random.default_rng(0)
    e = rng.normal(size=20000)
    r = correlation(e, e, 25)
    assert r[25] == 1.0
    inside = np.abs(np.delete(r, 25)) <= 2.58 / np.sqrt(e.size)
    assert inside.mean() > 0.9
    a = np.zeros(20000)
    for k in range(1, a.size):
        a[k] = 0.8 * a[k - 1] + e[k]
    ra = correlation(a, a, 5)
    assert np.allclose(ra[5:], 0.8 ** np.arange(6), atol=0.03)
    # cross-correlation sign convention: b(t) = a(t - 3) peaks at tau = +3
    b = np.roll(e, 3)
    rc = correlation(b, e, 5)
    assert int(np.argmax(rc)) - 5 == 3


def test_n_step_predictions_are_exact_for_the_true_linear_model() -> None:
    ds = linear_dataset(800)
    m = fit_narx(ds, FitOptions(nonlinear=False, train_fraction=1.0))
    y, u = ds.outputs_c[600:], ds.inputs_w[600:]
    p = n_step_predictions(m, y, u, 30)
    assert p.shape == (198, 30, 2)
    for s, k in [(0, 0), (5, 29), (100, 12)]:
        assert np.allclose(p[s, k], y[2 + s + k], atol=1e-6)
    assert np.isnan(p[197, 1]).all()  # past the end of the data
    r = validate(m, ds, horizons=(1, 10, 30))
    for h in ("1", "10", "30"):
        assert min(r["n_step"][h]["paper_fit"]) > 99.999


def test_validate_reports_and_figures(tmp_path: Path) -> None:
    ds = make_dataset(n_stage=80, noise=0.02)
    m = fit_narx(ds, FitOptions(wavelet=WaveletOptions(max_units=6, nonlinear_dims=3)))
    r = validate(m, ds, horizons=(1, 10, 50))
    assert r["horizons"] == [1, 10, 50] and r["test_start_index"] == 600
    assert r["n_step"]["50"]["n_samples"] == r["test_samples"] - 2 - 49
    # accuracy degrades with the horizon
    fits = [np.mean(r["n_step"][h]["paper_fit"]) for h in ("1", "10", "50")]
    assert fits[0] > fits[1] > fits[2]
    res = r["residuals"]
    assert len(res["lags"]) == 51 and np.allclose(np.asarray(res["autocorrelation"])[:, 25], 1.0)
    assert 0.0 <= min(res["autocorrelation_share_inside"]) <= 1.0
    paths = write_validation(r, tmp_path / "val")
    js = json.loads(paths["json"].read_text())
    assert js["summary"]["1"]["paper_fit_min"] == r["summary"]["1"]["paper_fit_min"]
    for key in ("one_step", "autocorrelation", "cross_correlation_diag", "horizon"):
        assert paths[key].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_command_line_fit_and_validate(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    from thermorust.cli.app import main

    make_dataset(n_stage=60, noise=0.02, seed=3).save(tmp_path / "exp0.npz")
    make_dataset(n_stage=60, noise=0.02, seed=4).save(tmp_path / "exp1.npz")
    assert (
        main(
            [
                "fit",
                str(tmp_path / "exp0.npz"),
                str(tmp_path / "exp1.npz"),
                "--out",
                str(tmp_path / "m.json"),
                "--units",
                "3",
                "--nonlinear-dims",
                "2",
            ]
        )
        == 0
    )
    assert "2 experiment(s)" in capsys.readouterr().out
    assert (
        main(
            [
                "validate",
                "--model",
                str(tmp_path / "m.json"),
                "--dataset",
                str(tmp_path / "exp0.npz"),
                "--out",
                str(tmp_path / "v"),
            ]
        )
        == 0
    )
    js = json.loads((tmp_path / "v" / "validation.json").read_text())
    assert js["horizons"] == [1, 10, 30, 50, 80, 100]
    model = json.loads((tmp_path / "m.json").read_text())
    assert max(zone["units"] for zone in model["fit_info"]["zones"]) <= 3
    # a bad option is a user error naming it (exit 2), not a traceback
    with pytest.raises(SystemExit) as exit_info:
        main(["fit", str(tmp_path / "exp0.npz"), "--out", str(tmp_path / "m2.json"), "--units", "0"])
    assert exit_info.value.code == 2 and "--units must be >= 1, got 0" in capsys.readouterr().err
