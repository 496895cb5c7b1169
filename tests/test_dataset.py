"""Dataset npz: exact round trip, schema/version checks, generation on plants."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from thermorust.identification.dataset import Dataset, DatasetFileError, generate_dataset, load_datasets
from thermorust.identification.excitation import prbs_staircase
from thermorust.plant.protocol import PlantBase


def _ds(n: int = 50, seed: int = 0) -> Dataset:
    rng = np.random.default_rng(seed)
    return Dataset(rng.uniform(0, 500, (n, 3)), 21 + rng.random((n, 4)), 6.0, json.dumps({"a": 1.5}), seed, 7, "{}")


def test_round_trip_is_exact(tmp_path: Path) -> None:
    ds = _ds()
    ds.save(tmp_path / "d.npz")
    back = Dataset.load(tmp_path / "d.npz")
    assert np.array_equal(back.inputs_w, ds.inputs_w) and np.array_equal(back.outputs_c, ds.outputs_c)
    assert (back.sample_time_s, back.seed, back.plant_seed) == (6.0, 0, 7)
    assert back.plant_config == {"a": 1.5}
    many = load_datasets([tmp_path / "d.npz", tmp_path / "d.npz"])
    assert len(many) == 2


def test_wrong_version_schema_and_missing_fields(tmp_path: Path) -> None:
    ds = _ds()
    base = dict(
        schema=np.array("thermorust.dataset"),
        schema_version=np.array(1),
        inputs_w=ds.inputs_w,
        outputs_c=ds.outputs_c,
        sample_time_s=np.array(6.0),
        plant_config_json=np.array("{}"),
        seed=np.array(0),
        plant_seed=np.array(0),
        excitation_json=np.array("{}"),
    )
    np.savez(tmp_path / "v2.npz", **{**base, "schema_version": np.array(2)})
    with pytest.raises(DatasetFileError, match="schema_version = 2"):
        Dataset.load(tmp_path / "v2.npz")
    np.savez(tmp_path / "other.npz", **{**base, "schema": np.array("something.else")})
    with pytest.raises(DatasetFileError, match="schema"):
        Dataset.load(tmp_path / "other.npz")
    del base["outputs_c"]
    np.savez(tmp_path / "missing.npz", **base)
    with pytest.raises(DatasetFileError, match="outputs_c"):
        Dataset.load(tmp_path / "missing.npz")
    # an object array would need pickle to load: refused
    base["outputs_c"] = np.array([{"x": 1}] * 50, dtype=object)
    np.savez(tmp_path / "obj.npz", **base)
    with pytest.raises(DatasetFileError, match="not a valid dataset"):
        Dataset.load(tmp_path / "obj.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(DatasetFileError):
        Dataset.load(tmp_path / "junk.npz")


def test_invalid_contents_rejected() -> None:
    with pytest.raises(ValueError, match="equal N"):
        Dataset(np.zeros((5, 2)), np.zeros((4, 2)), 6.0)
    with pytest.raises(ValueError, match="finite"):
        Dataset(np.full((5, 2), np.nan), np.zeros((5, 2)), 6.0)
    with pytest.raises(ValueError, match="plant_config_json"):
        Dataset(np.zeros((5, 2)), np.zeros((5, 2)), 6.0, plant_config_json="{bad")


class _FirstOrderPlant(PlantBase):
    """Sample-by-sample plant (no run_sequence capability): T+ = T + 0.1 (21 + 0.1 P - T) per 6 s."""

    n_heaters = 2
    n_zones = 2
    p_max_w = 500.0

    def __init__(self) -> None:
        self.t = np.full(2, 21.0)
        self.p = np.zeros(2)

    def zone_temperatures(self) -> np.ndarray:
        return self.t.copy()

    def apply(self, p: np.ndarray) -> None:
        self.p = np.asarray(p, dtype=float)

    def advance(self, s: float) -> None:
        self.t = self.t + 0.1 * (21.0 + 0.1 * self.p - self.t)


def test_generate_on_a_sample_by_sample_plant_follows_the_timing_convention() -> None:
    ex = prbs_staircase(2, n_samples=200, seed=3)
    ds = generate_dataset(_FirstOrderPlant(), ex)
    y, u = ds.outputs_c, ds.inputs_w
    assert np.allclose(y[0], 21.0)
    # y[k+1] depends on u[k] (measured before u[k+1] is applied)
    assert np.allclose(y[1:], y[:-1] + 0.1 * (21.0 + 0.1 * u[:-1] - y[:-1]))
    assert json.loads(ds.excitation_json)["seed"] == 3
    assert ds.plant_seed == -1 and json.loads(ds.plant_config_json) == {}  # a plant without seed or configuration


def test_generate_rejects_out_of_range_excitation() -> None:
    ex = prbs_staircase(3, n_samples=10)
    with pytest.raises(ValueError, match="heaters"):
        generate_dataset(_FirstOrderPlant(), ex)
