"""Physics seen through the Python API: energy closure, feasibility, view factors, stability."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from thermorust import _core
from thermorust.config.plant import PAPER_SIM_REFERENCE_C, PlantConfig
from thermorust.plant.simulated import SimulatedPlant, steady_state, steady_state_powers


def test_energy_in_minus_out_equals_stored() -> None:
    p = SimulatedPlant()
    rng = np.random.default_rng(3)
    e0 = p.sheet_temperatures().sum() * p.element_capacity_j_k
    p.run_sequence(rng.uniform(0, 500, (60, 15)), 6.0)
    led = p.energy_ledger()
    stored = p.sheet_temperatures().sum() * p.element_capacity_j_k - e0
    net = led["sheet_radiation"] + led["sheet_convection"] + led["sheet_loss"] + led["sheet_conduction"]
    assert stored > 1e5
    assert abs(stored - net) < 1e-6 * stored
    assert led["sheet_radiation"] > 0 > led["sheet_convection"] and led["sheet_loss"] < 0


def test_paper_map_reachable_with_15_percent_headroom() -> None:
    cfg = PlantConfig.default()
    ss = steady_state(cfg, PAPER_SIM_REFERENCE_C)
    pw = ss["powers_w"]
    assert np.all(pw >= 0.0)
    assert pw.max() <= 0.85 * cfg.heaters.p_max_w, pw.max()
    np.testing.assert_allclose(steady_state_powers(cfg, PAPER_SIM_REFERENCE_C), pw)
    # With the bare face area (area_factor 1) the corners are out of reach (docs/design.md section 2).
    bare = cfg.replace(heaters={"area_factor": 1.0})
    try:
        steady_state_powers(bare, PAPER_SIM_REFERENCE_C)
        reachable = True
    except ValueError as e:
        reachable = False
        assert "needs heater" in str(e)
    assert not reachable


def _point_to_rect(x: np.ndarray, y: np.ndarray, r: tuple[float, ...], z: float) -> np.ndarray:
    def corner(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        sa, sb = np.hypot(a, z), np.hypot(b, z)
        return (a / sa * np.arctan(b / sa) + b / sb * np.arctan(a / sb)) / (2 * np.pi)

    x0, x1, y0, y1 = r
    return corner(x1 - x, y1 - y) - corner(x0 - x, y1 - y) - corner(x1 - x, y0 - y) + corner(x0 - x, y0 - y)


def _quad(r1: tuple[float, ...], r2: tuple[float, ...], z: float, panels: int = 8) -> float:
    g, w = np.polynomial.legendre.leggauss(8)
    ex = np.linspace(r1[0], r1[1], panels + 1)
    ey = np.linspace(r1[2], r1[3], panels + 1)
    xs = ((ex[:-1] + ex[1:])[:, None] / 2 + (ex[1] - ex[0]) / 2 * g[None, :]).ravel()
    ys = ((ey[:-1] + ey[1:])[:, None] / 2 + (ey[1] - ey[0]) / 2 * g[None, :]).ravel()
    wx, wy = np.tile(w, panels), np.tile(w, panels)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    return float((wx[:, None] * wy[None, :] * _point_to_rect(X, Y, r2, z)).sum() / (4 * panels**2))


rect = st.tuples(st.floats(-0.4, 0.4), st.floats(0.02, 0.3), st.floats(-0.4, 0.4), st.floats(0.02, 0.3)).map(
    lambda t: (t[0], t[0] + t[1], t[2], t[2] + t[3])
)


@given(r1=rect, r2=rect, z=st.floats(0.05, 0.6))
@settings(max_examples=40, deadline=None)
def test_view_factor_binding_against_quadrature_and_reciprocity(r1: tuple, r2: tuple, z: float) -> None:
    f12 = _core.view_factor_parallel(r1, r2, z)
    f21 = _core.view_factor_parallel(r2, r1, z)
    a1 = (r1[1] - r1[0]) * (r1[3] - r1[2])
    a2 = (r2[1] - r2[0]) * (r2[3] - r2[2])
    assert abs(a1 * f12 - a2 * f21) <= 1e-12 * a1 * f12 + 1e-16
    assert abs(f12 - _quad(r1, r2, z)) <= 1e-6 * f12


def test_view_factor_binding_rejects_bad_input() -> None:
    import pytest

    with pytest.raises(ValueError, match="z = 0"):
        _core.view_factor_parallel((0, 1, 0, 1), (0, 1, 0, 1), 0.0)
    with pytest.raises(ValueError, match="r1"):
        _core.view_factor_parallel((1, 0, 0, 1), (0, 1, 0, 1), 1.0)
