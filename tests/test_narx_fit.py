"""NARX fitting: exact linear ARX recovery, experiment boundaries, the wavelet network beating
ARX on a known nonlinear system, option errors."""

from __future__ import annotations

import numpy as np
import pytest

from narx_testsystem import A1, A2, B1, B2, C0, linear_dataset, make_dataset
from thermorust.identification.dataset import Dataset
from thermorust.identification.narx import FitOptions, NarxModel, WaveletOptions, fit_narx
from thermorust.identification.validation import validate


def _arx_coefficients(model: NarxModel) -> tuple[np.ndarray, np.ndarray]:
    """[T(t-1), T(t-2), u(t-1), u(t-2)] coefficients and constant, from the Jacobian (exact for ARX)."""
    x = np.zeros(model.n_regressors)
    jac = model.jacobian(x)
    return jac, model.predict(x)


def test_linear_arx_recovers_a_known_system_exactly() -> None:
    ds = linear_dataset()
    m = fit_narx(ds, FitOptions(nonlinear=False, train_fraction=1.0))
    assert m.is_linear
    jac, const = _arx_coefficients(m)
    want = np.hstack([A1, A2, B1, B2])
    assert np.max(np.abs(jac - want)) < 1e-8
    assert np.max(np.abs(const - C0)) < 1e-6


def test_several_experiments_never_share_a_regressor() -> None:
    # two runs from different initial temperatures: joined naively, the seam would create a
    # regressor that no linear ARX explains, and the recovery would no longer be exact
    a = linear_dataset(600, seed=1, y0=21.0)
    b = linear_dataset(600, seed=2, y0=80.0)
    m = fit_narx([a, b], FitOptions(nonlinear=False, train_fraction=1.0))
    jac, const = _arx_coefficients(m)
    assert np.max(np.abs(jac - np.hstack([A1, A2, B1, B2]))) < 1e-8
    joined = Dataset(np.vstack([a.inputs_w, b.inputs_w]), np.vstack([a.outputs_c, b.outputs_c]), 6.0)
    mj = fit_narx(joined, FitOptions(nonlinear=False, train_fraction=1.0))
    jac_j, _ = _arx_coefficients(mj)
    assert np.max(np.abs(jac_j - np.hstack([A1, A2, B1, B2]))) > 1e-6
    assert m.fit_info["n_experiments"] == 2
    assert m.fit_info["n_train_samples"] == 2 * (600 - 2)


def test_level_and_increment_targets_give_the_same_arx() -> None:
    ds = make_dataset(n_stage=100)
    lv = fit_narx(ds, FitOptions(nonlinear=False))
    inc = fit_narx(ds, FitOptions(nonlinear=False, target="increment"))
    x, _ = lv.build_regressors(ds.outputs_c, ds.inputs_w)
    assert np.max(np.abs(lv.predict(x) - inc.predict(x))) < 1e-8


def test_wavelet_network_beats_arx_on_a_nonlinear_system() -> None:
    ds = make_dataset(n_stage=300, noise=0.02)
    arx = fit_narx(ds, FitOptions(nonlinear=False))
    wn = fit_narx(ds, FitOptions(wavelet=WaveletOptions(max_units=20, nonlinear_dims=3)))
    assert not wn.is_linear and all(z["units"] > 0 for z in wn.fit_info["zones"])
    r_arx = validate(arx, ds, horizons=(1, 100))
    r_wn = validate(wn, ds, horizons=(1, 100))
    f_arx = np.asarray(r_arx["n_step"]["100"]["paper_fit"])
    f_wn = np.asarray(r_wn["n_step"]["100"]["paper_fit"])
    assert np.all(np.asarray(r_wn["n_step"]["1"]["paper_fit"]) > 99.8)
    # known system: ARX ~88, wavelet network ~95 at N = 100 (measured); demand a clear margin
    assert np.all(f_wn > f_arx + 2.0), (f_arx, f_wn)


def test_more_units_never_raise_the_training_error_and_gcv_picks_the_count() -> None:
    ds = make_dataset(n_stage=100, noise=0.02)
    y_scale = ds.outputs_c.std(axis=0)  # the fit scales each output by its training std (train_fraction 1)
    caps, penalty = (1, 2, 4, 8, 16, 64), 2.0
    fits = [
        fit_narx(
            ds,
            FitOptions(
                train_fraction=1.0, wavelet=WaveletOptions(max_units=cap, nonlinear_dims=3, gcv_penalty=penalty)
            ),
        )
        for cap in caps
    ]
    for j in range(3):
        zones = [f.fit_info["zones"][j] for f in fits]
        units = [z["units"] for z in zones]
        rmse = [z["train_rmse_c"] for z in zones]
        gcv = [z["gcv_min"] for z in zones]
        # forward selection is greedy, so a larger cap only extends the sequence of candidate sets:
        # more units are kept, never fewer, and each extra unit can only lower the least-squares error
        assert all(u <= cap for u, cap in zip(units, caps, strict=True)), units
        assert units == sorted(units) and units[0] == 1, units
        assert all(b <= a * (1 + 1e-9) for a, b in zip(rmse, rmse[1:], strict=False)), rmse
        assert rmse[-1] < 0.8 * rmse[0], rmse  # the units do explain something: not vacuous
        assert units[-1] < 64  # GCV stopped before the cap: the count is chosen, not the cap
        # GCV(k) = RSS_k / N / (1 - penalty (n_fixed + k) / N)^2 on the scaled output, from the
        # training error and the count of linear terms (constant + principal directions)
        for f, z in zip(fits, zones, strict=True):
            n = f.fit_info["n_train_samples"]
            n_fixed = 1 + f.fit_info["linear_dims"]
            want = (z["train_rmse_c"] / y_scale[j]) ** 2 / (1 - penalty * (n_fixed + z["units"]) / n) ** 2
            assert z["gcv_min"] == pytest.approx(want, rel=1e-9)
        assert all(g > 0 for g in gcv) and all(b <= a for a, b in zip(gcv, gcv[1:], strict=False)), gcv


def test_gcv_stops_adding_units_on_a_linear_system() -> None:
    ds = linear_dataset(1500, seed=4)
    noisy = Dataset(ds.inputs_w, ds.outputs_c + np.random.default_rng(0).normal(0, 0.05, ds.outputs_c.shape), 6.0)
    m = fit_narx(noisy, FitOptions(wavelet=WaveletOptions(max_units=25, gcv_penalty=2.0)))
    # nothing nonlinear to explain: GCV keeps only a few units (noise fitting is penalised)
    assert all(z["units"] <= 5 for z in m.fit_info["zones"]), m.fit_info["zones"]


def test_refinement_does_not_increase_training_error() -> None:
    ds = make_dataset(n_stage=60, noise=0.02)
    base = FitOptions(train_fraction=1.0, wavelet=WaveletOptions(max_units=4, nonlinear_dims=2))
    m0 = fit_narx(ds, base)
    m1 = fit_narx(ds, FitOptions(train_fraction=1.0, wavelet=base.wavelet, refine_iterations=6))
    e0 = [z["train_rmse_c"] for z in m0.fit_info["zones"]]
    e1 = [z["train_rmse_c"] for z in m1.fit_info["zones"]]
    assert all(b <= a * (1 + 1e-12) for a, b in zip(e0, e1, strict=False))
    assert any(b < a * 0.9999 for a, b in zip(e0, e1, strict=False))


@pytest.mark.parametrize(
    "opts, name",
    [
        (FitOptions(output_lags=0), "output_lags"),
        (FitOptions(target="speed"), "target"),
        (FitOptions(train_fraction=1.5), "train_fraction"),
        (FitOptions(refine_iterations=-1), "refine_iterations"),
    ],
)
def test_bad_options_are_named(opts: FitOptions, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        fit_narx(linear_dataset(100), opts)


def test_inconsistent_experiments_are_rejected() -> None:
    a = linear_dataset(100)
    b = Dataset(a.inputs_w, a.outputs_c, 5.0)
    with pytest.raises(ValueError, match="sample_time_s"):
        fit_narx([a, b])
    with pytest.raises(ValueError, match="empty"):
        fit_narx([])
