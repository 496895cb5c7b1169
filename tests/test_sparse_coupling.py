"""The sparse radiative coupling (``solver.coupling_radius_m``) through the Python plant: its key
in TOML and PlantConfig, its validation, the paper's plant unchanged, and a reduced bank near the
dense one (the physics tests are ``crates/sheet_sim/tests/sparse_coupling.rs``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from thermorust.config.plant import PlantConfig
from thermorust.plant.simulated import SimulatedPlant


def _bank4x3(radius: float) -> PlantConfig:
    """4 x 3 heaters at the 16 x 15 bank's pitch and faces, 0.025 m elements."""
    return PlantConfig.default().replace(
        sheet={"length_x_m": 0.6, "width_y_m": 0.3, "nx": 24, "ny": 12},
        heaters={"rows": 3, "cols": 4, "pitch_x_m": 0.15, "pitch_y_m": 0.1, "face_x_m": 0.122, "face_y_m": 0.06},
        zones={"rows": 3, "cols": 4},
        solver={"coupling_radius_m": radius},
    )


def test_the_default_is_the_dense_coupling() -> None:
    assert PlantConfig.default().solver.coupling_radius_m == 0.0
    with SimulatedPlant(PlantConfig.default(), seed=0) as plant:
        s = plant.coupling_summary()
    assert s == {"exact_pairs": 600.0 * 15, "far_share_max": 0.0, "far_share_mean": 0.0}


def test_radius_from_toml_and_bad_values_named(tmp_path: Path) -> None:
    p = tmp_path / "bank.toml"
    p.write_text("[solver]\ncoupling_radius_m = 0.45\n")
    assert PlantConfig.from_toml(p).solver.coupling_radius_m == 0.45
    for bad in (0.1, -0.5, 200.5):
        with pytest.raises(ValueError) as e:
            PlantConfig.default().replace(solver={"coupling_radius_m": bad})
        msg = str(e.value)
        assert f"solver.coupling_radius_m = {bad}" in msg and "0 (dense coupling)" in msg, msg
    with pytest.raises(ValueError, match="solver.coupling_radius_m"):
        PlantConfig.from_dict({"solver": {"coupling_radius_m": "far"}})


def test_windows_covering_the_paper_sheet_give_the_same_measurements() -> None:
    rng = np.random.default_rng(0)
    u = rng.uniform(0.0, 500.0, size=(300, 15))
    ys = []
    for radius in (0.0, 0.45):  # 0.45 m around every heater covers the 0.75 x 0.5 m sheet
        with SimulatedPlant(PlantConfig.default().replace(solver={"coupling_radius_m": radius}), seed=4) as plant:
            ys.append(plant.run_sequence(u, sample_time_s=6.0))
            assert plant.coupling_summary()["far_share_max"] == 0.0
    assert np.array_equal(ys[0], ys[1])


def test_a_reduced_bank_with_a_far_field_stays_near_the_dense_plant() -> None:
    rng = np.random.default_rng(1)
    u = np.repeat(rng.uniform(0.0, 500.0, size=(30, 12)), 10, axis=0)  # 300 samples, 30 levels
    ys, shares = [], []
    for radius in (0.0, 0.15):
        with SimulatedPlant(_bank4x3(radius), seed=2) as plant:
            ys.append(plant.run_sequence(u, sample_time_s=6.0))
            shares.append(plant.coupling_summary())
    assert shares[1]["far_share_max"] > 0.05 and shares[1]["exact_pairs"] < shares[0]["exact_pairs"]
    # radius = the gap, the smallest allowed: a fifth of the coupling in the far field, still
    # within a few tenths of a degree of the dense plant (the benchmark's radii do far better)
    assert np.max(np.abs(ys[1] - ys[0])) < 0.5
    assert np.max(np.abs(ys[1] - ys[0])) > 0.0
