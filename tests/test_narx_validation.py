"""Validation measures, residual correlation bands, N-step prediction bookkeeping, outputs."""

from __future__ import annotations

import json
import math
from pathlib import Path
from statistics import NormalDist
from typing import Any

import numpy as np
import pytest

from narx_testsystem import linear_dataset, make_dataset
from thermorust.identification.dataset import Dataset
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
    # the 99 % band and the share of lags inside it, recomputed from their definitions: two-sided
    # normal quantile (stdlib, not the module's constant) over sqrt(number of one-step residuals)
    n_res = r["test_samples"] - m.max_lag
    band = NormalDist().inv_cdf(0.995) / math.sqrt(n_res)
    assert res["autocorrelation_band"] == pytest.approx(band, rel=1e-12)
    for j, acf in enumerate(res["autocorrelation"]):
        off_zero = [abs(v) for lag, v in zip(res["lags"], acf, strict=True) if lag != 0]
        share = sum(v <= band for v in off_zero) / len(off_zero)
        assert res["autocorrelation_share_inside"][j] == pytest.approx(share, abs=1e-12), j
    paths = write_validation(r, tmp_path / "val")
    js = json.loads(paths["json"].read_text())
    assert js["summary"]["1"]["paper_fit_min"] == r["summary"]["1"]["paper_fit_min"]
    for key in ("one_step", "autocorrelation", "cross_correlation_diag", "horizon"):
        assert paths[key].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


class _ZeroPredictor:
    """A stand-in model whose every prediction is 0: its one-step residuals are the data itself,
    so the residual statistics of ``validate`` can be checked on series with known correlation."""

    max_lag = 1
    n_heaters = 1

    def __init__(self, n_zones: int) -> None:
        self.n_zones = n_zones

    def simulate_batch(self, y0: np.ndarray, u: np.ndarray) -> np.ndarray:
        return np.zeros((y0.shape[0], u.shape[1], self.n_zones))


def _share_inside_by_hand(e: np.ndarray, max_lag: int = 25) -> float:
    """Share of the lags 1..max_lag (and their mirror images) whose sample autocorrelation lies in
    the 99 % white-noise band +-z_0.995 / sqrt(N), written out from the definition."""
    e = e - e.mean()
    n = e.size
    band = NormalDist().inv_cdf(0.995) / math.sqrt(n)
    den = float(np.dot(e, e))
    inside = sum(abs(float(np.dot(e[k:], e[:-k])) / den) <= band for k in range(1, max_lag + 1))
    return 2 * inside / (2 * max_lag)  # r(-k) = r(k): each lag counts on both sides


def _residual_shares(y: np.ndarray) -> tuple[list[float], list[float]]:
    """(validate's shares, hand-computed shares) for residuals equal to y's test segment."""
    n, z = y.shape
    r: dict[str, Any] = validate(_ZeroPredictor(z), Dataset(np.zeros((n, 1)), y, 6.0), horizons=(1,))
    e = y[r["test_start_index"] + _ZeroPredictor.max_lag :]  # one-step residuals = y (prediction 0)
    return r["residuals"]["autocorrelation_share_inside"], [_share_inside_by_hand(e[:, j]) for j in range(z)]


def test_white_residuals_fall_inside_the_99_percent_band() -> None:
    # 20 independent white series, 2000 test samples each: every off-zero lag is inside with
    # probability 0.99, so the mean share over 20 x 50 lags is 0.99 +- 0.003 (1 sd)
    y = np.random.default_rng(5).normal(size=(8000, 20))
    share, by_hand = _residual_shares(y)
    assert share == pytest.approx(by_hand, abs=1e-12)
    assert 0.975 <= float(np.mean(share)) <= 1.0, share
    assert min(share) >= 0.9, share  # 6 of 50 lags outside would have probability ~1e-6 per series


def test_autocorrelated_residuals_fall_outside_the_band() -> None:
    # AR(1) with phi = 0.95: r(k) ~ 0.95^k >= 0.28 for k <= 25, the band is 2.58 / sqrt(2000) ~ 0.058
    rng = np.random.default_rng(6)
    w = rng.normal(size=(8000, 3))
    y = np.zeros_like(w)
    for k in range(1, y.shape[0]):
        y[k] = 0.95 * y[k - 1] + w[k]
    share, by_hand = _residual_shares(y)
    assert share == pytest.approx(by_hand, abs=1e-12)
    assert max(share) <= 0.1, share


def test_command_line_fit_and_validate(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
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
