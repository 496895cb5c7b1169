"""The closed-loop runner: plant <-> controller at the scenario's sample time, logged to a run store.

The runner knows only the :class:`~thermorust.plant.protocol.Plant` and
:class:`~thermorust.control.protocol.Controller` protocols, so the same code drives the simulator
and the lab rig with any controller. Timing per sample k (t_k = k * Ts):

1. read the zone temperatures y_k through the camera path (``plant.zone_temperatures()``);
2. the controller decides u_k from y_k and the history it keeps;
3. ``plant.apply(u_k)``, log the sample (one committed transaction), let Ts pass.

The run records n_steps + 1 samples (t = 0 .. duration). Whatever happens (a finished run, an
exception, Ctrl-C) the heaters end off: ``plant.close()`` runs in ``finally``. A plant that ends
the run itself (the rig's interlocks, its lab clock) raises
:class:`~thermorust.plant.protocol.PlantStopped`; the run then ends with that status and the
runner returns normally (the heaters are off, nothing is left to propagate). Ctrl-C ends it
``interrupted``, SIGTERM (SystemExit 143 from the CLI) ``terminated``.

Scenario timelines (schema 2): the reference logged and passed at sample k is the timeline's map
at t_k. A frame that is missing (:class:`~thermorust.plant.protocol.FrameUnavailable`), frozen or
implausible (:class:`~thermorust.control.estimation.FrameGuard`) is never passed on: the
controller gets an all-NaN measurement and bridges it or raises ``SafeStop``; then every heater
goes off and the run ends ``stopped safely``. The runner adds its own signals: ``frame_valid``
and, with ``Capability.SHEET_TEMPERATURES``, the whole-sheet measures of
:mod:`thermorust.analysis.sheet`.

Once per period, after reading y_k, the runner polls the store for an operator's stop request
(``thermorust watch`` writes it). On a request every heater goes off at once, sample k is logged
with zero powers and status ``stopped``, and the run ends with status ``stopped by operator``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from thermorust.analysis.metrics import compute_metrics
from thermorust.analysis.sheet import SHEET_SIGNALS, sheet_measures, zone_index
from thermorust.config.scenario import Scenario
from thermorust.control.estimation import FrameGuard, SafeStop
from thermorust.control.protocol import Controller, check_signals
from thermorust.plant.camera import counts_to_celsius
from thermorust.plant.protocol import Capability, FrameUnavailable, Plant, PlantStopped
from thermorust.store.run_store import RUN_STATUSES, RunStore, Sample
from thermorust.store.signals import SignalSpec

log = logging.getLogger(__name__)
STOPPED_BY_OPERATOR = "stopped by operator"
STOPPED_SAFELY = "stopped safely"
RUNNER_SIGNALS: dict[str, SignalSpec] = {
    "frame_valid": SignalSpec(
        "scalar", "1", "1 when this sample's frame was used, 0 when refused", column="frame_valid"
    ),
    **SHEET_SIGNALS,
}


def _read_zones(plant: Plant, guard: FrameGuard, n: int) -> tuple[Any, str | None]:
    """This sample's zone temperatures, or all NaN and the reason the frame was refused."""
    try:
        y = np.asarray(plant.zone_temperatures(), dtype=np.float64)
    except FrameUnavailable:
        y = None
    reason = guard.check(y)
    return (np.full(n, np.nan) if reason is not None else y), reason


def guard_last(y: Any, last: Any) -> Any:
    """What to log as the temperatures of a sample: y when measured, else the last logged values."""
    a = np.asarray(y, dtype=np.float64)
    return a if np.all(np.isfinite(a)) else last


def _sheet_zones(plant: Plant) -> Any:
    """Zone of each sheet element, when the plant shows its sheet and says how zones tile it."""
    if Capability.SHEET_TEMPERATURES not in plant.capabilities:
        return None
    zones = plant.configuration().get("zones") or {}
    rows, cols = zones.get("rows"), zones.get("cols")
    if not (isinstance(rows, int) and isinstance(cols, int) and rows * cols == plant.n_zones):
        return None
    ny, nx = np.asarray(plant.sheet_temperatures()).shape
    return zone_index(ny, nx, rows, cols)


@dataclass
class RunResult:
    run_id: int
    status: str
    metrics: dict[str, Any]
    n_samples: int
    store_path: Path


def check_compatible(plant: Plant, controller: Controller, scenario: Scenario) -> None:
    """Refuse, before anything is logged, a run whose plant, controller/model and scenario disagree."""
    problems = []
    if plant.n_zones != scenario.n_zones:
        problems.append(
            f"scenario {scenario.name!r} has {scenario.n_zones} zone references but the plant has {plant.n_zones} zones"
        )
    for name, have, want in (
        ("n_zones", controller.n_zones, plant.n_zones),
        ("n_heaters", controller.n_heaters, plant.n_heaters),
    ):
        if int(have) != int(want):
            problems.append(f"the controller's model has {name} = {have} but the plant has {want}")
    ts = controller.sample_time_s
    if ts is not None and abs(float(ts) - scenario.sample_time_s) > 1e-9 * scenario.sample_time_s:
        problems.append(
            f"the controller's model was identified at sample_time_s = {float(ts):g} s but scenario "
            f"{scenario.name!r} runs at sample_time_s = {scenario.sample_time_s:g} s"
        )
    if float(controller.p_max_w) > float(plant.p_max_w) * (1 + 1e-12):
        problems.append(
            f"controller setting p_max_w = {float(controller.p_max_w):g} W exceeds the plant's heater "
            f"limit p_max_w = {float(plant.p_max_w):g} W"
        )
    missing = sorted(c.value for c in controller.requires - plant.capabilities)
    if missing:
        problems.append(
            f"the controller needs {missing} from the plant, which {type(plant).__name__} does not "
            f"provide (its capabilities: {sorted(c.value for c in plant.capabilities)})"
        )
    if problems:
        raise ValueError("; ".join(problems))


def _snapshot(store: RunStore, run_id: int, plant: Plant, t: float, kelvin_per_count: float) -> None:
    try:
        store.add_snapshot(run_id, t, "camera_c", counts_to_celsius(plant.read_frame(), kelvin_per_count))
    except FrameUnavailable:
        log.warning("run %d: no camera frame for the snapshot at t = %.1f s", run_id, t)
    if Capability.SHEET_TEMPERATURES in plant.capabilities:
        store.add_snapshot(run_id, t, "sheet_c", np.asarray(plant.sheet_temperatures(), dtype=np.float64))


def _advance_to(plant: Plant, t0: float, t_target: float) -> None:
    """Advance to t_target (run time); on the rig the step's own compute time is thus absorbed."""
    dt = t_target - (plant.time_s - t0)
    if dt < -1e-6:
        log.warning("sample overrun: run time %.3f s is past the target %.3f s", plant.time_s - t0, t_target)
    if dt > 1e-9:
        plant.advance(dt)


def _stop(plant: Plant, store: RunStore, run_id: int, k: int, t: float, y: Any, reference: Any) -> None:
    """The operator's stop: every heater off now, and sample k logged with the zero command."""
    off = np.zeros(plant.n_heaters)
    plant.apply(off)
    store.append_sample(
        run_id, Sample(k=k, time_s=t, temperatures_c=y, reference_c=reference, powers_w=off, status="stopped")
    )
    log.warning("run %d: stop requested by the operator; heaters off at sample %d (t = %.1f s)", run_id, k, t)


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
    check_compatible(plant, controller, scenario)
    kpc = plant.kelvin_per_count
    ts = scenario.sample_time_s
    reference = scenario.reference()
    clash = sorted(set(controller.signals) & set(RUNNER_SIGNALS))
    if clash:
        raise ValueError(f"controller signals {clash} clash with the runner's own {sorted(RUNNER_SIGNALS)}")
    run_id = store.create_run(
        scenario=scenario.to_dict(),
        plant_config=plant.configuration(),
        controller=controller.describe(),
        signals={**controller.signals, **RUNNER_SIGNALS},
        n_zones=plant.n_zones,
        n_heaters=plant.n_heaters,
        sample_time_s=ts,
        plant_kind=type(plant).__name__,
        model_path=model_path,
    )
    status = "failed"
    primary: BaseException | None = None
    n_samples = 0
    pending = list(scenario.snapshot_times_s)
    stopped = False
    safe_stop: str | None = None
    guard = FrameGuard()
    try:
        plant.reset()
        t0 = plant.time_s
        sheet_zones = _sheet_zones(plant)
        for _attempt in range(5):  # the run starts from a valid frame (re-read without waiting)
            y, refused = _read_zones(plant, guard, plant.n_zones)
            if refused is None:
                break
        else:
            raise FrameUnavailable(f"no valid camera frame at the start of the run ({refused})")
        controller.reset(y)
        controller_y = y
        first = True
        steps = range(scenario.n_steps + 1)
        if progress:
            from tqdm import tqdm

            steps = tqdm(steps, desc=f"closed loop {scenario.name}", unit="step", leave=False)
        for k in steps:
            t = plant.time_s - t0
            refused = None
            if not first:
                y, refused = _read_zones(plant, guard, plant.n_zones)
            first = False
            reference = scenario.reference_at(float(t))
            while pending and pending[0] <= t + 1e-9:  # snapshot at t = 0, or missed by rounding
                _snapshot(store, run_id, plant, pending.pop(0), kpc)
            if store.stop_requested(run_id) is not None:
                stopped = True
                _stop(plant, store, run_id, k, float(t), guard_last(y, controller_y), reference)
                n_samples += 1
                break
            try:
                step = controller.step(y, reference)
            except SafeStop as err:
                safe_stop = str(err)
                off = np.zeros(plant.n_heaters)
                plant.apply(off)
                log.error("run %d: %s (sample %d, t = %.1f s)", run_id, err, k, t)
                store.append_sample(
                    run_id,
                    Sample(
                        k=k,
                        time_s=float(t),
                        temperatures_c=guard_last(y, controller_y),
                        reference_c=reference,
                        powers_w=off,
                        status=f"stopped: {err}",
                        signals={"frame_valid": 0.0},
                    ),
                )
                n_samples += 1
                break
            check_signals(step, controller.signals, plant.n_zones, plant.n_heaters)
            plant.apply(step.u)
            signals = dict(step.signals)
            signals["frame_valid"] = 0.0 if refused else 1.0
            if sheet_zones is not None:
                signals.update(sheet_measures(plant.sheet_temperatures(), reference, sheet_zones))
            logged_y = y if refused is None else step.signals.get("estimate_c", guard_last(y, controller_y))
            controller_y = np.asarray(logged_y, dtype=np.float64)
            store.append_sample(
                run_id,
                Sample(
                    k=k,
                    time_s=float(t),
                    temperatures_c=logged_y,
                    reference_c=reference,
                    powers_w=step.u,
                    status=step.status if refused is None else f"{step.status}; frame refused: {refused}",
                    step_time_s=step.step_time_s,
                    fallback=step.fallback,
                    signals=signals,
                ),
            )
            n_samples += 1
            if k == scenario.n_steps:
                break
            # Let one sample time pass, stopping at requested snapshot times inside it.
            t_end = k * ts + ts
            while pending and pending[0] < t_end - 1e-9:
                ts_snap = pending.pop(0)
                _advance_to(plant, t0, ts_snap)
                _snapshot(store, run_id, plant, ts_snap, kpc)
            _advance_to(plant, t0, t_end)
        status = STOPPED_BY_OPERATOR if stopped else STOPPED_SAFELY if safe_stop else "completed"
    except PlantStopped as err:
        # heaters already off; the run ends with the plant's status (plant.close() still runs)
        status = err.status if err.status in RUN_STATUSES else "failed"
        log.error("run %d stopped by the plant: %s", run_id, err)
    except BaseException as err:
        primary = err
        if isinstance(err, SystemExit) and err.code == 128 + 15:  # SIGTERM through the CLI
            status = "terminated"
        else:
            status = "interrupted" if isinstance(err, (KeyboardInterrupt, SystemExit)) else "failed"
        raise
    finally:
        # Each clean-up step runs even if an earlier one fails; a secondary failure is logged and
        # never hides the exception that ended the run.
        close_error: BaseException | None = None
        try:
            plant.close()  # heaters off on every exit path
        except BaseException as err:
            close_error = err
            log.exception("plant.close() failed: the heaters may still be on")
            if status == "completed":
                status = "failed"
        metrics: dict[str, Any] | None = None
        try:
            if n_samples:
                run = store.load_run(run_id)
                metrics = compute_metrics(
                    run.time_s, run.temperatures_c, run.reference_c, run.step_time_s, run.fallback
                )
        except Exception:
            log.exception("could not compute the metrics of run %d", run_id)
        try:
            store.finish_run(run_id, status, metrics)
        except Exception:
            log.exception("could not mark run %d as %s in the store", run_id, status)
        if status not in ("completed", STOPPED_BY_OPERATOR, STOPPED_SAFELY):
            log.error("closed-loop run %d ended with status %s after %d samples", run_id, status, n_samples)
        if close_error is not None and primary is None:
            raise close_error
    return RunResult(run_id=run_id, status=status, metrics=metrics or {}, n_samples=n_samples, store_path=store.path)
