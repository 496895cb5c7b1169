"""The closed-loop runner: plant <-> controller at the scenario's sample time, logged to a run store.

The runner knows only the :class:`~thermorust.plant.Plant` protocol, so the same code drives the
simulator and the lab rig. Timing per sample k (t_k = k * Ts):

1. read the zone temperatures y_k through the camera path (``plant.zone_temperatures()``);
2. the controller decides u_k from y_k and the history it keeps;
3. ``plant.apply(u_k)``, log the sample (one committed transaction), let Ts pass.

The run records n_steps + 1 samples (t = 0 .. duration). Whatever happens (a finished run, an
exception, Ctrl-C) the heaters end off: ``plant.close()`` runs in ``finally``.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from thermorust.metrics import compute_metrics
from thermorust.plant import Plant
from thermorust.scenario import Scenario
from thermorust.store import RunStore, Sample

log = logging.getLogger(__name__)
KELVIN_PER_COUNT = 0.04
ZERO_C_IN_K = 273.15


@dataclass(frozen=True)
class ControlStep:
    """What a controller returns for one sample."""

    u: npt.NDArray[np.float64]
    predicted_c: npt.NDArray[np.float64] | None = None  # model prediction of y_{k+1}
    disturbance_c: npt.NDArray[np.float64] | None = None
    status: str = "solved"
    iterations: int = 0
    solve_time_s: float = 0.0
    step_time_s: float = 0.0
    fallback: bool = False
    max_slack: float = 0.0


class Controller(Protocol):
    """What the runner needs from a controller (NarxMpcController implements it)."""

    def reset(self, y0: npt.NDArray[np.float64]) -> None: ...

    def step(self, y: npt.NDArray[np.float64], reference: npt.NDArray[np.float64]) -> ControlStep: ...

    def describe(self) -> dict[str, Any]:
        """Settings and model identity for the run log (JSON-serialisable)."""
        ...


@dataclass
class RunResult:
    run_id: int
    status: str
    metrics: dict[str, Any]
    n_samples: int
    store_path: Path
    snapshot_times_s: list[float] = field(default_factory=list)


def frame_to_celsius(frame: npt.ArrayLike) -> npt.NDArray[np.float32]:
    """Radiometric counts (temperature-linear, 0.04 K per count) to deg C."""
    counts = np.asarray(frame)
    return (counts.astype(np.float32) * np.float32(KELVIN_PER_COUNT) - np.float32(ZERO_C_IN_K)).astype(np.float32)


def _plant_config_dict(plant: Plant) -> dict[str, Any]:
    cfg = getattr(plant, "config", None)
    if cfg is not None and hasattr(cfg, "to_dict"):
        try:
            return dict(cfg.to_dict())
        except Exception as err:  # metadata only: never stop a run for it
            log.warning("could not serialise the plant configuration: %s", err)
    return {}


def _snapshot(store: RunStore, run_id: int, plant: Plant, t: float) -> None:
    store.add_snapshot(run_id, t, "camera_c", frame_to_celsius(plant.read_frame()))
    sheet = getattr(plant, "sheet_temperatures", None)
    if callable(sheet):
        store.add_snapshot(run_id, t, "sheet_c", np.asarray(sheet(), dtype=np.float64))


def _advance_to(plant: Plant, t0: float, t_target: float) -> None:
    """Advance to t_target (run time); on the rig the step's own compute time is thus absorbed."""
    dt = t_target - (plant.time_s - t0)
    if dt < -1e-6:
        log.warning("sample overrun: run time %.3f s is past the target %.3f s", plant.time_s - t0, t_target)
    if dt > 1e-9:
        plant.advance(dt)


def run_closed_loop(
    plant: Plant,
    controller: Controller,
    scenario: Scenario,
    store: RunStore,
    *,
    progress: bool = False,
    model_path: str | Path | None = None,
) -> RunResult:
    """Run ``scenario`` on ``plant`` with ``controller``, logging every sample to ``store``."""
    if plant.n_zones != scenario.n_zones:
        raise ValueError(
            f"scenario {scenario.name!r} has {scenario.n_zones} zone references but the plant has {plant.n_zones} zones"
        )
    ts = scenario.sample_time_s
    reference = scenario.reference()
    describe = controller.describe() if hasattr(controller, "describe") else {}
    run_id = store.create_run(
        scenario=scenario.to_dict(),
        plant_config=_plant_config_dict(plant),
        controller=describe,
        n_zones=plant.n_zones,
        n_heaters=plant.n_heaters,
        sample_time_s=ts,
        plant_kind=type(plant).__name__,
        model_path=model_path,
    )
    status = "failed"
    n_samples = 0
    pending = list(scenario.snapshot_times_s)
    try:
        plant.reset()
        t0 = plant.time_s
        y = np.asarray(plant.zone_temperatures(), dtype=np.float64)
        controller.reset(y)
        steps = range(scenario.n_steps + 1)
        if progress:
            from tqdm import tqdm

            steps = tqdm(steps, desc=f"closed loop {scenario.name}", unit="step", leave=False)
        for k in steps:
            t = plant.time_s - t0
            if k > 0:
                y = np.asarray(plant.zone_temperatures(), dtype=np.float64)
            while pending and pending[0] <= t + 1e-9:  # snapshot at t = 0, or missed by rounding
                _snapshot(store, run_id, plant, pending.pop(0))
            step = controller.step(y, reference)
            plant.apply(step.u)
            store.append_sample(
                run_id,
                Sample(k=k, time_s=float(t), temperatures_c=y, reference_c=reference, powers_w=step.u,
                       predicted_c=step.predicted_c, disturbance_c=step.disturbance_c, status=step.status,
                       iterations=step.iterations, solve_time_s=step.solve_time_s, step_time_s=step.step_time_s,
                       fallback=step.fallback, max_slack=step.max_slack),
            )
            n_samples += 1
            if k == scenario.n_steps:
                break
            # Let one sample time pass, stopping at requested snapshot times inside it.
            t_end = k * ts + ts
            while pending and pending[0] < t_end - 1e-9:
                ts_snap = pending.pop(0)
                _advance_to(plant, t0, ts_snap)
                _snapshot(store, run_id, plant, ts_snap)
            _advance_to(plant, t0, t_end)
        status = "completed"
    except KeyboardInterrupt:
        status = "interrupted"
        raise
    finally:
        plant.close()  # heaters off on every exit path
        metrics: dict[str, Any] | None = None
        if n_samples:
            run = store.load_run(run_id)
            metrics = compute_metrics(run.time_s, run.temperatures_c, run.reference_c, run.step_time_s, run.fallback)
        store.finish_run(run_id, status, metrics)
        if status != "completed":
            log.error("closed-loop run %d ended with status %s after %d samples", run_id, status, n_samples)
    return RunResult(run_id=run_id, status=status, metrics=metrics or {}, n_samples=n_samples,
                     store_path=store.path, snapshot_times_s=list(scenario.snapshot_times_s))
