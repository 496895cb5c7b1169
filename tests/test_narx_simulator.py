"""End to end on the real simulator (short experiment): excitation -> dataset file -> fit ->
model file -> validation, and the Rust model agreeing with numpy on simulator regressors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from thermorust.config.plant import PlantConfig
from thermorust.identification.dataset import Dataset, generate_dataset
from thermorust.identification.excitation import prbs_staircase
from thermorust.identification.narx import FitOptions, NarxModel, WaveletOptions, fit_narx
from thermorust.identification.validation import validate
from thermorust.plant.simulated import SimulatedPlant


def test_identify_the_simulator_end_to_end(tmp_path: Path) -> None:
    plant = SimulatedPlant(PlantConfig.default(), seed=0)
    # 10 stages of 20 minutes (200 samples each): the full staircase, compressed
    ex = prbs_staircase(plant.n_heaters, stage_minutes=20.0, min_hold_s=60.0, seed=1)
    ds = generate_dataset(plant, ex)
    assert ds.outputs_c.shape == (2000, plant.n_zones)
    assert ds.plant_seed == 0  # the plant's own seed, recorded without being passed (was -1)
    assert json.loads(ds.plant_config_json) == json.loads(json.dumps(plant.config.to_dict()))
    ds.save(tmp_path / "exp.npz")
    ds = Dataset.load(tmp_path / "exp.npz")
    # heating is visible and the run starts at ambient
    assert np.all(ds.outputs_c[0] < 30.0) and np.all(ds.outputs_c.max(axis=0) > 100.0)
    m = fit_narx(ds, FitOptions(wavelet=WaveletOptions(max_units=20)))
    m.save(tmp_path / "model.json")
    m = NarxModel.load(tmp_path / "model.json")
    r = validate(m, ds, horizons=(1, 30))
    assert min(r["n_step"]["1"]["paper_fit"]) > 99.5
    # measured 95.0 (min over zones); on so short an experiment the linear ARX is as good
    # (97.2): the wavelet network needs the full 20000-sample experiment to pay off
    assert min(r["n_step"]["30"]["paper_fit"]) > 92.0
    assert all(z["units"] > 0 for z in m.fit_info["zones"])
    x, _ = m.build_regressors(ds.outputs_c, ds.inputs_w)
    rust = m.to_rust()
    for i in (10, 1000, 1990):
        assert np.max(np.abs(rust.evaluate(x[i]) - m.predict(x[i]))) < 1e-10 * 300
        assert np.max(np.abs(rust.jacobian(x[i]) - m.jacobian(x[i]))) < 1e-10
