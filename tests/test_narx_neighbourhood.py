"""Neighbourhood NARX (issue 15): each zone's function on the zones and heaters within a radius.

Reduced bank for CI (6 x 4 heaters, 1500 samples); the 240-heater figures come from
benchmarks/scale.py."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from thermorust.config.plant import PlantConfig
from thermorust.control.mpc.narx_mpc import NarxMpcController
from thermorust.identification.dataset import Dataset, generate_dataset
from thermorust.identification.excitation import coverage_levels
from thermorust.identification.narx import FitOptions, NarxModel, fit_narx
from thermorust.identification.narx.io import ModelFileError, as_version
from thermorust.identification.narx.neighbourhood import default_radius, neighbours, regressor_index
from thermorust.plant.simulated import SimulatedPlant

COLS, ROWS = 6, 4


def _bank() -> PlantConfig:
    return PlantConfig.default().replace(
        sheet={"length_x_m": 0.15 * COLS, "width_y_m": 0.1 * ROWS, "nx": 6 * COLS, "ny": 4 * ROWS},
        heaters={"rows": ROWS, "cols": COLS, "pitch_x_m": 0.15, "pitch_y_m": 0.1, "face_x_m": 0.122, "face_y_m": 0.06},
        zones={"rows": ROWS, "cols": COLS},
    )


@pytest.fixture(scope="module")
def data() -> Dataset:
    with SimulatedPlant(_bank(), seed=0) as plant:
        return generate_dataset(plant, coverage_levels(plant.n_heaters, 1500, 0, p_max_w=plant.p_max_w))


@pytest.fixture(scope="module")
def local(data: Dataset) -> NarxModel:
    return fit_narx(data, FitOptions(neighbourhood_radius=1.5))


def test_neighbours_are_the_grid_disc() -> None:
    zones, heaters = neighbours((ROWS, COLS), (ROWS, COLS), 1.5)
    # hand count on a 4 x 6 grid: a corner sees itself and 3 others, an interior zone its 3 x 3 block
    assert zones[0].tolist() == [0, 1, 6, 7]
    assert zones[1 * COLS + 1].tolist() == [0, 1, 2, 6, 7, 8, 12, 13, 14]
    assert all(np.array_equal(z, h) for z, h in zip(zones, heaters, strict=True))  # one zone per heater
    z2, _ = neighbours((ROWS, COLS), (ROWS, COLS), 2.0)  # + the 4 at two pitches: 13 when inside
    assert len(z2[1 * COLS + 2]) == 12 and len(z2[2 * COLS + 2]) == 12  # only 4 rows: one row short
    z5, _ = neighbours((5, 5), (5, 5), 2.0)
    assert len(z5[12]) == 13
    # a coarser zone grid over the bank: zone centres mapped onto the heater grid
    zc, hc = neighbours((2, 3), (ROWS, COLS), 1.0)
    assert [len(z) for z in zc] == [1] * 6 and hc[0].tolist() == [0, 1, 6, 7]  # zones 2 pitches apart
    # the paper's 5 x 3 bank keeps the whole bank by default; large banks a radius of 3 pitches
    assert math.isinf(default_radius(15)) and default_radius(240) == 3.0
    idx = regressor_index(np.array([0, 2]), np.array([1]), 4, 3, 2, 2, 1)
    assert idx.tolist() == [0, 2, 4, 6, 8 + 1, 8 + 3 + 1, 8 + 6 + 1]
    with pytest.raises(ValueError, match="neighbourhood_radius"):
        neighbours((2, 2), (2, 2), -1.0)


def test_each_zone_sees_its_neighbourhood_only(local: NarxModel, data: Dataset) -> None:
    info = local.fit_info["neighbourhood"]
    assert info["radius"] == 1.5 and info["zone_grid"] == [ROWS, COLS]
    assert info["regressors_per_zone"] == [16, 36]  # 4 x 4 at a corner, 9 x 4 inside (na = nb = 2)
    x, _ = local.build_regressors(data.outputs_c[:200], data.inputs_w[:200])
    jac = local.jacobian(x[150])
    z = ROWS * COLS
    for j, f in enumerate(local.outputs):
        assert f.index is not None
        outside = np.setdiff1d(np.arange(local.n_regressors), f.index)
        assert np.all(jac[j, outside] == 0.0)
    # the zone at (0, 0) does not depend on T of zone (3, 5) nor on heater (3, 5)
    far = 3 * COLS + 5
    assert jac[0, far] == 0.0 and jac[0, 2 * z + far] == 0.0
    # analytic Jacobian against central differences, and Rust against numpy
    eps = 1e-4
    fd = np.stack(
        [(local.predict(x[150] + eps * e) - local.predict(x[150] - eps * e)) / (2 * eps) for e in np.eye(x.shape[1])],
        axis=1,
    )
    np.testing.assert_allclose(jac, fd, atol=1e-6)
    core = local.to_rust()
    np.testing.assert_allclose(np.asarray(core.evaluate(x[150])), local.predict(x[150]), atol=1e-10)
    np.testing.assert_allclose(np.asarray(core.jacobian(x[150])), jac, atol=1e-12)


def test_version_4_file_round_trip_and_size(local: NarxModel, data: Dataset, tmp_path: Path) -> None:
    local.save(tmp_path / "m.json")
    back = NarxModel.load(tmp_path / "m.json")
    x, _ = local.build_regressors(data.outputs_c[:100], data.inputs_w[:100])
    np.testing.assert_array_equal(back.predict(x), local.predict(x))
    d = json.loads((tmp_path / "m.json").read_text())
    assert d["version"] == 4 and len(d["bases"]) == ROWS * COLS  # one basis per zone, of its own size
    assert [len(b["r"]) for b in d["bases"]] == [len(o["regressors"]) for o in d["outputs"]]
    # P is the identity (full-rank neighbourhoods), stored as null; the stored numbers per zone
    # are bounded by the largest neighbourhood m, not by the bank: r, L, Q (m x q), offset, units
    assert all(b["P"] is None for b in d["bases"])
    m, q, k = 36, 4, local.fit_info["options"]["wavelet"]["max_units"]
    assert local.n_parameters <= ROWS * COLS * (1 + m * (2 + q) + k * (2 + q))
    with pytest.raises(ValueError, match="neighbourhood"):
        as_version(d, 3)
    bad = json.loads(json.dumps(d))
    bad["outputs"][3]["regressors"] = bad["outputs"][3]["regressors"][::-1]
    with pytest.raises(ModelFileError, match=r"outputs\[3\].regressors"):
        NarxModel.from_dict(bad)


def test_local_fit_is_no_worse_than_the_global_one_and_drives_the_controller(local: NarxModel, data: Dataset) -> None:
    glob = fit_narx(data, FitOptions(neighbourhood_radius=math.inf))
    assert glob.fit_info["neighbourhood"]["radius"] is None and not glob.is_neighbourhood
    x, y = local.build_regressors(data.outputs_c, data.inputs_w)
    test = slice(int(0.75 * x.shape[0]), None)
    rmse = {
        name: float(np.sqrt(np.mean((m.predict(x[test]) - y[test]) ** 2)))
        for name, m in (("local", local), ("global", glob))
    }
    # the held-out one-step error: fewer parameters on the same data generalise at least as well
    assert rmse["local"] <= 1.1 * rmse["global"], rmse
    ctl = NarxMpcController(local)
    ctl.reset(data.outputs_c[0])
    for _ in range(3):
        step = ctl.step(data.outputs_c[0], np.full(ROWS * COLS, 120.0))
        assert not step.fallback and np.all(step.u >= 0) and np.all(step.u <= ctl.p_max_w)


def test_stabilizing_a_neighbourhood_model_keeps_its_slow_poles(local: NarxModel) -> None:
    from thermorust.identification import stability as st

    m = NarxModel.from_json(local.to_json())
    z = m.n_zones
    b = st._ar_blocks(m)
    b[:, :z] *= 1.05  # push the slow poles outside the unit circle
    st._set_ar_blocks(m, b)
    assert st.linear_part_radius(m) > 1.0
    info = st.stabilize_linear_part(m)
    # the offending poles are clamped (again after each projection on the neighbourhoods), so
    # the uniform contraction that would shorten every time constant is (almost) not needed
    assert info["linear_radius"] < st.MAX_RADIUS + 1e-9 and info["contraction"] > 0.999
    for f in m.outputs:  # still a neighbourhood model: nothing outside its own entries
        assert f.index is not None and f.p.shape[0] == f.index.size


def test_one_pass_linearization_and_the_xi_model_buffers(local: NarxModel, data: Dataset) -> None:
    """The controller's linearization: F and dF/dX from one model pass equal `evaluate` and
    `jacobian` exactly, and the xi-model (whose A, B buffers are rewritten in place each step)
    reproduces, for two different linearizations in a row, T(t+1) = C X_{t+1} + f and the shifts."""
    core = local.to_rust()
    x, _ = local.build_regressors(data.outputs_c[:200], data.inputs_w[:200])
    ctl = NarxMpcController(local)
    z, h, na, nb, nf = ctl.n_zones, ctl.n_heaters, ctl.na, ctl.nb, ctl.nf
    oy, ou = z * na, z * na + h * nb
    rng = np.random.default_rng(3)
    for k in (120, 160):
        f_val, jac = core.evaluate_with_jacobian(x[k])
        assert np.array_equal(np.asarray(f_val), np.asarray(core.evaluate(x[k])))
        assert np.array_equal(np.asarray(jac), np.asarray(core.jacobian(x[k])))
        c_op = np.asarray(jac)
        f_aff = rng.normal(size=z)
        a, b, e = ctl._xi_model(c_op, f_aff)
        # xi = [T(t)..T(t-na+1), u(t-1)..u(t-nb+1), w(t-1)]; X_{t+1} from its definition
        xi, u = rng.normal(size=a.shape[0]), rng.normal(size=h)
        w_prev = xi[oy + h * (nb - 1) :]
        poles = ctl._poles if nf else np.zeros(0)
        w_new = poles * w_prev + (1.0 - poles) * np.tile(u, nf) if nf else np.zeros(0)
        x_next = np.concatenate((xi[:oy], u, xi[oy : oy + h * (nb - 1)], w_new))
        assert x_next.size == ou + h * nf
        nxt = a @ xi + b @ u + e
        np.testing.assert_allclose(nxt[:z], c_op @ x_next + f_aff, rtol=1e-12, atol=1e-9)
        np.testing.assert_array_equal(nxt[z:oy], xi[: oy - z])  # T lags shift
        if nb >= 2:
            np.testing.assert_array_equal(nxt[oy : oy + h], u)  # u(t) becomes u(t-1)
        np.testing.assert_allclose(nxt[oy + h * (nb - 1) :], w_new, rtol=1e-14, atol=1e-12)
