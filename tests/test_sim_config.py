"""PlantConfig: defaults agree with Rust, round-trips, TOML, and every bad input is named."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from thermorust import _core
from thermorust.config.plant import PAPER_LAB_REFERENCE_C, PAPER_SIM_REFERENCE_C, PlantConfig
from thermorust.plant.simulated import SimulatedPlant, steady_state_powers


def test_python_defaults_equal_rust_defaults() -> None:
    assert PlantConfig.default().to_dict() == json.loads(_core.default_config_json())


def test_round_trip_dict_json_and_toml(tmp_path: Path) -> None:
    cfg = PlantConfig.default().replace(sheet={"nx": 40}, sag={"enabled": True})
    assert PlantConfig.from_dict(cfg.to_dict()) == cfg
    assert PlantConfig.from_json(cfg.to_json()) == cfg
    assert json.loads(_core.validate_config_json(cfg.to_json())) == cfg.to_dict()
    p = tmp_path / "plant.toml"
    p.write_text("schema_version = 1\n[sheet]\nnx = 40\n[sag]\nenabled = true\n")
    assert PlantConfig.from_toml(p) == cfg


def test_reference_maps() -> None:
    assert len(PAPER_SIM_REFERENCE_C) == 15 and len(PAPER_LAB_REFERENCE_C) == 15
    assert PAPER_SIM_REFERENCE_C[0] == 165.5 and PAPER_LAB_REFERENCE_C[14] == 53.0


@pytest.mark.parametrize(
    "d,needle",
    [
        ({"bogus": 1}, "bogus"),
        ({"sheet": {"thikness_m": 0.002}}, "sheet.thikness_m"),
        ({"schema_version": 2}, "schema_version = 2"),
        ({"sheet": {"nx": 0}}, "sheet.nx = 0"),
        ({"sheet": {"ny": 0}}, "sheet.ny = 0"),
        ({"sheet": {"length_x_m": -0.75}}, "sheet.length_x_m = -0.75"),
        ({"sheet": {"thickness_m": 0.0}}, "sheet.thickness_m = 0"),
        ({"heaters": {"gap_m": 0.0}}, "heaters.gap_m = 0"),
        ({"heaters": {"gap_m": -0.1}}, "heaters.gap_m = -0.1"),
        ({"heaters": {"face_x_m": 0.3}}, "heaters.face_x_m = 0.3"),
        ({"sheet": {"absorptivity": 1.5}}, "sheet.absorptivity = 1.5"),
        ({"heaters": {"p_max_w": float("nan")}}, "heaters.p_max_w = nan"),
        ({"environment": {"h_top_w_m2k": float("inf")}}, "environment.h_top_w_m2k = inf"),
        ({"sheet": {"nx": 2.5}}, "sheet.nx = 2.5"),
        ({"sag": {"enabled": 1}}, "sag.enabled = 1"),
        ({"solver": {"dt_s": 0.0}}, "solver.dt_s = 0"),
        ({"zones": {"rows": 50}}, "zones.rows = 50"),
        ({"camera": {"netd_k": 50.0}}, "camera.netd_k = 50"),
        ({"camera": {"sheet_right_px": 400.0}}, "camera.sheet_right_px = 400"),
    ],
)
def test_bad_config_is_named(d: dict, needle: str) -> None:
    with pytest.raises(ValueError) as e:
        PlantConfig.from_dict(d)
    assert needle in str(e.value), str(e.value)


def test_rust_rejects_unknown_json_keys_too() -> None:
    d = PlantConfig.default().to_dict()
    d["camera"]["fps"] = 30
    with pytest.raises(ValueError, match="fps"):
        _core.validate_config_json(json.dumps(d))


def test_dt_above_stability_limit_is_named() -> None:
    limit = SimulatedPlant().stability_limit_s
    cfg = PlantConfig.default().replace(solver={"dt_s": 1.5 * limit})
    with pytest.raises(ValueError, match=r"solver\.dt_s = .*stability limit"):
        SimulatedPlant(cfg)
    SimulatedPlant(PlantConfig.default().replace(solver={"dt_s": 0.99 * limit}))


def _err(fn: Callable[..., object], *a: object) -> str:
    with pytest.raises(ValueError) as e:
        fn(*a)
    return str(e.value)


def test_bad_powers_are_named() -> None:
    p = SimulatedPlant()
    ok = np.full(15, 100.0)
    for bad, needle in [(np.nan, "NaN"), (np.inf, "inf"), (-1.0, "-1"), (500.5, "500.5")]:
        u = ok.copy()
        u[4] = bad
        msg = _err(p.apply, u)
        assert "powers_w[4]" in msg and needle in msg and "[0, 500]" in msg, msg
        seq = np.tile(ok, (3, 1))
        seq[2, 7] = bad
        msg = _err(p.run_sequence, seq)
        assert "powers_w[2, 7]" in msg and needle in msg, msg
    assert "(14,)" in _err(p.apply, np.zeros(14))
    assert "(2, 14)" in _err(p.run_sequence, np.zeros((2, 14)))
    assert "sample_time_s = 0" in _err(p.run_sequence, np.zeros((2, 15)), 0.0)
    assert "seconds = -1" in _err(p.advance, -1.0)
    assert "seconds = NaN" in _err(p.advance, float("nan"))
    assert p.time_s == 0.0  # nothing ran


def test_bad_steady_state_requests_are_named() -> None:
    cfg = PlantConfig.default()
    assert "zone_refs_c" in _err(steady_state_powers, cfg, np.full(14, 100.0))
    assert "zone_refs_c[3] = NaN" in _err(steady_state_powers, cfg, np.where(np.arange(15) == 3, np.nan, 100.0))
    # far too hot for 500 W heaters: names the heaters that would need more
    msg = _err(steady_state_powers, cfg, np.full(15, 400.0))
    assert "needs heater" in msg and "[0, 500]" in msg, msg


def test_seed_validation() -> None:
    assert "seed = -1" in _err(SimulatedPlant, None, -1)


def test_power_factor_round_trips_and_is_validated_per_index() -> None:
    assert PlantConfig().heaters.power_factor == ()
    f = [0.95 + 0.01 * h for h in range(15)]
    cfg = PlantConfig.from_dict({"heaters": {"power_factor": f}})
    assert cfg.heaters.power_factor == tuple(f)
    assert PlantConfig.from_json(cfg.to_json()) == cfg
    bad = list(f)
    bad[4] = 2.5
    with pytest.raises(ValueError, match=r"heaters\.power_factor\[4\] = 2\.5.*\(0, 2\]"):
        PlantConfig.from_dict({"heaters": {"power_factor": bad}})
    with pytest.raises(ValueError, match=r"heaters\.power_factor = 3 values"):
        PlantConfig.from_dict({"heaters": {"power_factor": [1.0, 1.0, 1.0]}})
    with pytest.raises(ValueError, match=r"heaters\.power_factor\[1\] = 'x'"):
        PlantConfig.from_dict({"heaters": {"power_factor": [1.0, "x"]}})
    with pytest.raises(ValueError, match=r"heaters\.power_factor = 1\.0: allowed a list"):
        PlantConfig.from_dict({"heaters": {"power_factor": 1.0}})
