"""Moving a model identified on one plant (the nominal simulator) to another (the lab-like plant, a rig).

What a control engineer does before the first closed loop on the new plant, as one library call
(:func:`transfer`):

1. **On-plant check.** A short identification experiment on the target plant (the default
   excitation, ``on_plant_samples`` samples: 1500 = 2.5 h at 6 s, a quarter of the source's
   6000). The source model's one-step residuals and its share of regressors outside its
   validity domain on that experiment, beside the same figures on the source plant's own data,
   say whether the model transfers as it is.
2. **Model update.** The model is fitted again on the source experiments plus the on-plant one,
   the on-plant experiment counted ``on_plant_weight`` times (repeated as separate experiments:
   a short experiment would otherwise be outweighed by the long source data).
3. **Robust disturbance estimator.** The transferred model runs with ``disturbance_gain`` (the
   offset-free correction's filter gain) lowered from the shipped 0.5: the equation-error
   estimate d = y - F(X_t) enters every step of the autoregression, so a residual the model
   cannot explain (on the lab-like plant: the bank's radiation reflected by the sheet into the
   camera, which follows the heaters within seconds) is amplified about 1 / (1 - rho) over the
   horizon (rho: the spectral radius of the model's linear part); at 0.5 the loop limit-cycles.
4. **A longer horizon.** ``np`` samples of prediction (40 = 4 min, shipped 20): with one move
   held over the horizon (nc = 1) the plan must stay below the map for longer, which covers the
   heater elements' cooling (time constant about 234 s) that a 2-minute plan does not see; the
   updated model still carries the source's error there.

Why each step, and what it buys, is measured in ``benchmarks/RESULTS.md`` section 14
(``benchmarks/lab_like_transfer.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from thermorust.config.plant import PlantConfig
from thermorust.identification.dataset import Dataset, generate_dataset
from thermorust.identification.domain import domain_of
from thermorust.identification.excitation import coverage_levels
from thermorust.identification.narx import FitOptions, NarxModel, fit_narx
from thermorust.identification.upkeep import one_step_residuals
from thermorust.plant.simulated import SimulatedPlant


@dataclass(frozen=True)
class TransferSettings:
    on_plant_samples: int = 1500  # the on-plant experiment (1500 x 6 s = 2.5 h)
    on_plant_weight: int = 4  # times the on-plant experiment counts in the update fit
    disturbance_gain: float = 0.2  # the transferred model's estimator gain (shipped: 0.5)
    np: int = 40  # the transferred model's prediction horizon (shipped: 20)
    seed: int = 100  # the on-plant experiment's excitation seed

    def __post_init__(self) -> None:
        for name, lo in (("on_plant_samples", 50), ("on_plant_weight", 1), ("seed", 0), ("np", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ValueError(f"invalid transfer.{name} = {v!r}: allowed an integer >= {lo}")
        g = self.disturbance_gain
        if isinstance(g, bool) or not isinstance(g, (int, float)) or not (math.isfinite(g) and 0.0 < g <= 1.0):
            raise ValueError(f"invalid transfer.disturbance_gain = {g!r}: allowed a number in (0, 1]")

    def controller_overrides(self) -> dict[str, Any]:
        """The controller settings the transferred model runs with."""
        return {"disturbance_gain": float(self.disturbance_gain), "np": int(self.np)}


def model_check(model: NarxModel, dataset: Dataset) -> dict[str, Any]:
    """One-step residuals of ``model`` on ``dataset`` (RMSE per zone, worst, mean bias) and the share
    of its regressors outside the model's validity domain (None without a domain)."""
    res = one_step_residuals(model, dataset)
    rmse = np.sqrt(np.mean(res**2, axis=0))
    dom = domain_of(model)
    share = None
    if dom is not None:
        x, _ = model.build_regressors(dataset.outputs_c, dataset.inputs_w)
        share = float(np.mean(np.asarray(dom.distance(x)) > 0.0))
    return {
        "rmse_worst_c": float(rmse.max()),
        "rmse_mean_c": float(rmse.mean()),
        "bias_mean_c": float(res.mean()),
        "outside_domain_share": share,
    }


@dataclass
class Transferred:
    model: NarxModel
    model_path: Path
    on_plant: Dataset
    check_source: dict[str, Any]  # the source model on its own (last) experiment
    check_target: dict[str, Any]  # the source model on the on-plant experiment
    check_updated: dict[str, Any]  # the updated model on the on-plant experiment
    settings: TransferSettings
    overrides: dict[str, Any] = field(default_factory=dict)


def transfer(
    source_model: NarxModel,
    source_datasets: list[Dataset],
    target: PlantConfig,
    out_dir: Path,
    settings: TransferSettings | None = None,
) -> Transferred:
    """The three steps of the module docstring on the simulated ``target`` plant; writes
    ``on_plant.npz`` and ``model.json`` into ``out_dir``. Run the result with
    ``overrides`` as the controller's settings (``narx_mpc_for(..., overrides=...)``)."""
    s = settings or TransferSettings()
    if not source_datasets:
        raise ValueError("source_datasets is empty: the update fits on the source experiments plus the on-plant one")
    out_dir.mkdir(parents=True, exist_ok=True)
    with SimulatedPlant(target, seed=s.seed) as plant:
        if plant.n_heaters != source_model.n_heaters or plant.n_zones != source_model.n_zones:
            raise ValueError(
                f"target plant has {plant.n_zones} zones / {plant.n_heaters} heaters; the model "
                f"{source_model.n_zones} / {source_model.n_heaters}"
            )
        plant.reset()
        on_plant = generate_dataset(
            plant, coverage_levels(plant.n_heaters, s.on_plant_samples, s.seed, p_max_w=plant.p_max_w)
        )
    on_plant.save(out_dir / "on_plant.npz")
    model = fit_narx([*source_datasets, *([on_plant] * s.on_plant_weight)], FitOptions(nonlinear=True))
    model.save(out_dir / "model.json")
    return Transferred(
        model=model,
        model_path=out_dir / "model.json",
        on_plant=on_plant,
        check_source=model_check(source_model, source_datasets[-1]),
        check_target=model_check(source_model, on_plant),
        check_updated=model_check(model, on_plant),
        settings=s,
        overrides=s.controller_overrides(),
    )
