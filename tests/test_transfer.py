"""The transfer procedure (experiments/transfer.py) at reduced size; full figures from
``benchmarks/lab_like_transfer.py``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from thermorust.config.plant import PlantConfig
from thermorust.experiments.pipeline import identify
from thermorust.experiments.transfer import TransferSettings, model_check, transfer
from thermorust.identification.dataset import Dataset


def test_transfer_updates_the_model_on_the_target_plant(tmp_path: Path) -> None:
    ident = identify(PlantConfig.default(), 1200, 0, tmp_path / "src")
    settings = TransferSettings(on_plant_samples=600, on_plant_weight=4, seed=7)
    tr = transfer(ident.model, [ident.dataset], PlantConfig.preset("lab-like"), tmp_path / "tr", settings)
    assert (tmp_path / "tr" / "model.json").is_file() and (tmp_path / "tr" / "on_plant.npz").is_file()
    on_plant = Dataset.load(tmp_path / "tr" / "on_plant.npz")
    assert on_plant.n_samples == 600
    np.testing.assert_array_equal(on_plant.outputs_c, tr.on_plant.outputs_c)
    # the source model's one-step error is larger on the target plant than on its own data
    assert tr.check_target["rmse_worst_c"] > tr.check_source["rmse_worst_c"]
    # the update fitted the on-plant data: its one-step error there is smaller than the source model's
    assert tr.check_updated["rmse_mean_c"] < tr.check_target["rmse_mean_c"]
    share = tr.check_target["outside_domain_share"]
    assert share is not None and 0.0 <= share <= 1.0
    assert tr.overrides == {"disturbance_gain": 0.2, "np": 40}


def test_model_check_is_the_rms_of_the_one_step_residuals(tmp_path: Path) -> None:
    ident = identify(PlantConfig.default(), 600, 1, tmp_path)
    ds = ident.dataset
    x, y = ident.model.build_regressors(ds.outputs_c, ds.inputs_w)
    res = np.array([y[i] - ident.model.predict(x[i]) for i in range(0, len(x))])  # one regressor at a time
    check = model_check(ident.model, ds)
    assert check["rmse_worst_c"] == pytest.approx(float(np.sqrt((res**2).mean(axis=0)).max()), rel=1e-9)
    assert check["bias_mean_c"] == pytest.approx(float(res.mean()), rel=1e-9, abs=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"on_plant_samples": 10}, r"transfer.on_plant_samples = 10: allowed an integer >= 50"),
        ({"on_plant_weight": 0}, r"transfer.on_plant_weight = 0"),
        ({"disturbance_gain": 0.0}, r"transfer.disturbance_gain = 0.0: allowed a number in \(0, 1\]"),
        ({"np": True}, r"transfer.np = True"),
    ],
)
def test_bad_transfer_settings_are_named(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        TransferSettings(**kwargs)  # type: ignore[arg-type]  # wrong types on purpose
