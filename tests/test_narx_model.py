"""NARX model: regressor layout, JSON file, analytic Jacobian, linearization, Rust vs numpy."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from narx_testsystem import linear_dataset, make_dataset
from thermorust.identification.narx import FitOptions, ModelFileError, NarxModel, WaveletOptions, fit_narx
from thermorust.identification.narx.io import as_version


@pytest.fixture(scope="module", params=["level", "increment"])
def fitted(request: pytest.FixtureRequest) -> tuple[NarxModel, np.ndarray]:
    ds = make_dataset(n_stage=80, noise=0.02)
    m = fit_narx(ds, FitOptions(target=request.param, wavelet=WaveletOptions(max_units=8, nonlinear_dims=3)))
    x, _ = m.build_regressors(ds.outputs_c, ds.inputs_w)
    return m, x


def test_regressor_layout_and_simulate_match_predict(fitted: tuple[NarxModel, np.ndarray]) -> None:
    m, _ = fitted
    y = np.array([[30.0, 31, 32], [40, 41, 42], [50, 51, 52]])
    u = np.array([[1.0, 2, 3], [4, 5, 6]])
    x = m.regressor(y, u)
    assert np.array_equal(x, [50, 51, 52, 40, 41, 42, 4, 5, 6, 1, 2, 3])
    assert m.regressor_names()[:4] == ["T0(t-1)", "T1(t-1)", "T2(t-1)", "T0(t-2)"]
    rng = np.random.default_rng(0)
    u_seq = rng.uniform(0, 500, (12, 3))
    sim = m.simulate(y[:2], u_seq)
    yy = list(y[:2])
    for k in range(2, 12):
        yy.append(m.predict(m.regressor(np.array(yy), u_seq[:k])))
    assert np.allclose(sim, np.array(yy), rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="y_init"):
        m.simulate(y, u_seq)


def test_json_round_trip_is_exact(fitted: tuple[NarxModel, np.ndarray], tmp_path: Path) -> None:
    m, x = fitted
    m.save(tmp_path / "m.json")
    back = NarxModel.load(tmp_path / "m.json")
    assert back.to_json() == m.to_json()
    assert np.array_equal(back.predict(x[:200]), m.predict(x[:200]))
    assert np.array_equal(back.jacobian(x[7]), m.jacobian(x[7]))
    d = json.loads(m.to_json())
    assert d["format"] == "thermorust.narx" and d["version"] == 4
    assert len(d["bases"]) == 1 and {o["basis"] for o in d["outputs"]} == {0}  # one shared basis, stored once
    # the same model written for a version-2 reader (r, P, Q in every output) reads back identically
    v2 = NarxModel.from_json(json.dumps(as_version(d, 2)))
    assert v2.to_json() == m.to_json()
    assert d["regressor_layout"] == m.regressor_names()


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda d: d.update(version=5), "version = 5"),
        (lambda d: d.update(format="x"), "format"),
        (lambda d: d.pop("scaling"), "scaling"),
        (lambda d: d["scaling"].update(y_scale=[1.0]), "scaling.y_scale"),
        (lambda d: d["scaling"].update(u_scale=[0.0, 1.0, 1.0]), "u_scale"),
        (lambda d: d["bases"][0].update(r=[0.0]), r"bases\[0\].r"),
        (lambda d: d["outputs"][1].update(basis=1), r"outputs\[1\].basis"),
        (
            lambda d: d["outputs"][0]["wavelets"].update(
                dilation=[-1.0] * len(d["outputs"][0]["wavelets"]["dilation"])
            ),
            "dilation",
        ),
        (lambda d: d.update(target="speed"), "target"),
        (lambda d: d.update(output_lags=0), "output_lags"),
        (lambda d: d.update(outputs=d["outputs"][:2]), "outputs"),
    ],
)
def test_malformed_files_give_clear_errors(
    fitted: tuple[NarxModel, np.ndarray], mutate: Callable[[dict[str, Any]], object], match: str
) -> None:
    m, _ = fitted
    d = json.loads(m.to_json())
    mutate(d)
    text = json.dumps(d)
    with pytest.raises(ModelFileError, match=match):
        NarxModel.from_json(text)
    with pytest.raises(ValueError):  # the Rust reader refuses it too
        from thermorust._core import WaveletNarx

        WaveletNarx.from_json(text)


def test_not_json_is_rejected() -> None:
    with pytest.raises(ModelFileError, match="not valid JSON"):
        NarxModel.from_json("{nope")


def _fd_jacobian(m: NarxModel, x: np.ndarray) -> np.ndarray:
    cols = []
    for i in range(x.shape[0]):
        h = 1e-5 * max(1.0, abs(x[i]))
        e = np.zeros_like(x)
        e[i] = h
        cols.append((m.predict(x + e) - m.predict(x - e)) / (2 * h))
    return np.array(cols).T


@settings(max_examples=20, deadline=None)
@given(idx=st.integers(0, 10_000), shift=st.floats(-5.0, 5.0))
def test_jacobian_matches_finite_differences(fitted: tuple[NarxModel, np.ndarray], idx: int, shift: float) -> None:
    m, xs = fitted
    x = xs[idx % xs.shape[0]].copy()
    x[: m.n_zones] += shift  # off the data as well
    assert np.max(np.abs(m.jacobian(x) - _fd_jacobian(m, x))) < 1e-6


@settings(max_examples=20, deadline=None)
@given(idx=st.integers(0, 10_000), shift=st.floats(-20.0, 20.0))
def test_rust_matches_numpy(fitted: tuple[NarxModel, np.ndarray], idx: int, shift: float) -> None:
    m, xs = fitted
    r = m.to_rust()
    x = xs[idx % xs.shape[0]] + shift
    assert r.n_zones == m.n_zones and r.n_heaters == m.n_heaters and r.lags == m.lags
    y = m.predict(x)
    assert np.max(np.abs(r.evaluate(x) - y)) <= 1e-10 * max(1.0, np.max(np.abs(y)))
    assert np.max(np.abs(r.jacobian(x) - m.jacobian(x))) <= 1e-10
    for a, b in zip(r.linearize(x), m.linearize(x), strict=False):
        assert a.shape == b.shape
        assert np.max(np.abs(a - b), initial=0.0) <= 1e-10 * max(1.0, np.max(np.abs(b), initial=0.0))


def test_rust_rejects_bad_regressors(fitted: tuple[NarxModel, np.ndarray]) -> None:
    m, xs = fitted
    r = m.to_rust()
    with pytest.raises(ValueError, match="expected 12"):
        r.evaluate(np.zeros(5))
    with pytest.raises(ValueError, match="not finite"):
        r.jacobian(np.full(12, np.nan))


def test_linearized_model_at_the_operating_point(fitted: tuple[NarxModel, np.ndarray]) -> None:
    m, xs = fitted
    x_op = xs[300]
    a, b, c, d, e, f = m.linearize(x_op)
    nr = m.n_regressors
    assert a.shape == (nr, nr) and b.shape == (nr, 3) and c.shape == (3, nr) and d.shape == (3, 3)
    assert not d.any()
    y_op = m.predict(x_op)
    assert np.allclose(c @ x_op + f, y_op, rtol=0, atol=1e-10)
    u = np.array([120.0, 250.0, 480.0])
    x_next = a @ x_op + b @ u + e
    want = np.concatenate([y_op, x_op[:3], u, x_op[6:9]])
    assert np.allclose(x_next, want, rtol=0, atol=1e-10)
    # first-order accuracy: the linear prediction error shrinks quadratically near X_op
    dx = np.random.default_rng(1).normal(size=nr)
    errs = [np.max(np.abs(m.predict(x_op + s * dx) - (c @ (x_op + s * dx) + f))) for s in (0.1, 0.05)]
    assert errs[1] < errs[0] / 3.0


def test_linearized_arx_reproduces_multi_step_simulation() -> None:
    ds = linear_dataset(600)
    m = fit_narx(ds, FitOptions(nonlinear=False))
    x = m.regressor(ds.outputs_c[:100], ds.inputs_w[:100])
    a, b, c, d, e, f = m.to_rust().linearize(x)
    u = ds.inputs_w[100:160]
    sim = m.simulate(ds.outputs_c[98:100], ds.inputs_w[98:160])[2:]
    xs, ys = x.copy(), []
    for k in range(60):
        ys.append(c @ xs + f)
        xs = a @ xs + b @ u[k] + e
    assert np.allclose(np.array(ys), sim, rtol=0, atol=1e-8)
