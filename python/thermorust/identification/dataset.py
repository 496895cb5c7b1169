"""Identification datasets: one experiment = inputs, camera zone temperatures, sample time,
plant configuration, seed. Stored as versioned npz (allow_pickle=False, strings as unicode
arrays). Several datasets are several experiments; the fit never joins them into one record."""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from thermorust.identification.excitation import Excitation
from thermorust.plant.protocol import Capability, Plant

SCHEMA = "thermorust.dataset"
SCHEMA_VERSION = 1
FloatArray = npt.NDArray[np.float64]


class DatasetFileError(ValueError):
    """The dataset file is malformed, of another schema, or of an unsupported version."""


@dataclass(frozen=True)
class Dataset:
    """inputs_w[k] (W) is applied over [k Ts, (k+1) Ts); outputs_c[k] (deg C) is measured at k Ts,
    before inputs_w[k] acts."""

    inputs_w: FloatArray
    outputs_c: FloatArray
    sample_time_s: float
    plant_config_json: str = "{}"
    seed: int = -1  # excitation seed
    plant_seed: int = -1
    excitation_json: str = "{}"

    def __post_init__(self) -> None:
        u = np.asarray(self.inputs_w, dtype=np.float64)
        y = np.asarray(self.outputs_c, dtype=np.float64)
        if u.ndim != 2 or y.ndim != 2 or u.shape[0] != y.shape[0]:
            raise ValueError(f"inputs_w {u.shape} and outputs_c {y.shape} must be (N, H) and (N, Z) with equal N")
        if not (np.all(np.isfinite(u)) and np.all(np.isfinite(y))):
            raise ValueError("inputs_w and outputs_c must be finite")
        if not (self.sample_time_s > 0):
            raise ValueError(f"sample_time_s = {self.sample_time_s}; must be > 0")
        for name in ("plant_config_json", "excitation_json"):
            try:
                json.loads(getattr(self, name))
            except (TypeError, json.JSONDecodeError) as exc:
                raise ValueError(f"{name} is not a JSON string ({exc})") from None
        object.__setattr__(self, "inputs_w", u)
        object.__setattr__(self, "outputs_c", y)

    @property
    def n_samples(self) -> int:
        return int(self.inputs_w.shape[0])

    @property
    def n_heaters(self) -> int:
        return int(self.inputs_w.shape[1])

    @property
    def n_zones(self) -> int:
        return int(self.outputs_c.shape[1])

    @property
    def plant_config(self) -> dict[str, Any]:
        return json.loads(self.plant_config_json)

    def split(self, train_fraction: float = 0.75) -> tuple[Dataset, Dataset]:
        """(first train_fraction, rest) as two datasets of the same experiment."""
        if not 0.0 < train_fraction < 1.0:
            raise ValueError(f"train_fraction = {train_fraction}; must be in (0, 1)")
        k = int(np.floor(train_fraction * self.n_samples))
        return self.slice(0, k), self.slice(k, self.n_samples)

    def slice(self, start: int, stop: int) -> Dataset:
        return Dataset(
            self.inputs_w[start:stop],
            self.outputs_c[start:stop],
            self.sample_time_s,
            self.plant_config_json,
            self.seed,
            self.plant_seed,
            self.excitation_json,
        )

    def save(self, path: str | Path) -> None:
        np.savez_compressed(
            path,
            schema=np.array(SCHEMA),
            schema_version=np.array(SCHEMA_VERSION, dtype=np.int64),
            inputs_w=self.inputs_w,
            outputs_c=self.outputs_c,
            sample_time_s=np.array(self.sample_time_s, dtype=np.float64),
            plant_config_json=np.array(self.plant_config_json),
            seed=np.array(self.seed, dtype=np.int64),
            plant_seed=np.array(self.plant_seed, dtype=np.int64),
            excitation_json=np.array(self.excitation_json),
        )

    @staticmethod
    def load(path: str | Path) -> Dataset:
        try:
            with np.load(path, allow_pickle=False) as f:
                keys = set(f.files)
                need = {
                    "schema",
                    "schema_version",
                    "inputs_w",
                    "outputs_c",
                    "sample_time_s",
                    "plant_config_json",
                    "seed",
                    "plant_seed",
                    "excitation_json",
                }
                if "schema" in keys and str(f["schema"]) != SCHEMA:
                    raise DatasetFileError(f"{path}: schema = {str(f['schema'])!r}; expected {SCHEMA!r}")
                if "schema_version" in keys and int(f["schema_version"]) != SCHEMA_VERSION:
                    raise DatasetFileError(
                        f"{path}: schema_version = {int(f['schema_version'])}; this thermorust reads {SCHEMA_VERSION}"
                    )
                missing = need - keys
                if missing:
                    raise DatasetFileError(f"{path}: missing arrays {sorted(missing)}")
                return Dataset(
                    f["inputs_w"].astype(np.float64),
                    f["outputs_c"].astype(np.float64),
                    float(f["sample_time_s"]),
                    str(f["plant_config_json"]),
                    int(f["seed"]),
                    int(f["plant_seed"]),
                    str(f["excitation_json"]),
                )
        except DatasetFileError:
            raise
        except ValueError as exc:
            raise DatasetFileError(f"{path}: not a valid dataset file ({exc})") from None
        except OSError as exc:
            raise DatasetFileError(f"{path}: cannot read dataset ({exc})") from None


def load_datasets(paths: Iterable[str | Path]) -> list[Dataset]:
    """Several experiments, each kept separate."""
    out = [Dataset.load(p) for p in paths]
    if not out:
        raise ValueError("no dataset paths given")
    return out


def generate_dataset(plant: Plant, excitation: Excitation) -> Dataset:
    """Run the excitation on a plant and record the camera zone temperatures.

    A plant declaring ``Capability.RUN_SEQUENCE`` (the simulator) runs the whole sequence in one
    call; any other :class:`~thermorust.plant.protocol.Plant` is driven sample by sample
    (measure, then apply). The plant's seed (-1 for a physical plant) and configuration are
    recorded in the file.
    """
    u = np.asarray(excitation.powers_w, dtype=np.float64)
    if u.ndim != 2 or u.shape[1] != plant.n_heaters:
        raise ValueError(f"excitation has shape {u.shape}; the plant has {plant.n_heaters} heaters")
    if np.any(u < 0) or np.any(u > plant.p_max_w):
        raise ValueError(f"excitation powers must be within [0, {plant.p_max_w}] W")
    ts = float(excitation.sample_time_s)
    if Capability.RUN_SEQUENCE in plant.capabilities:
        y = np.asarray(plant.run_sequence(u, sample_time_s=ts), dtype=np.float64)
    else:
        y = np.empty((u.shape[0], plant.n_zones))
        for k in range(u.shape[0]):
            y[k] = plant.zone_temperatures()
            plant.apply(u[k])
            plant.advance(ts)
    plant_seed = plant.seed
    return Dataset(
        u,
        y,
        ts,
        json.dumps(plant.configuration()),
        int(excitation.seed),
        -1 if plant_seed is None else int(plant_seed),
        excitation.to_json(),
    )


def as_dataset_list(datasets: Dataset | Sequence[Dataset]) -> list[Dataset]:
    return [datasets] if isinstance(datasets, Dataset) else list(datasets)
