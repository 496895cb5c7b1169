"""The main job as a library: identify -> fit -> validate -> closed loop -> report.

The CLI, the benchmarks and the tests call these functions; the CLI only parses arguments and
prints. Inputs a user gave (configurations, scenarios, overrides) that cannot be used raise
:class:`~thermorust.errors.UserInputError` naming the input.

Identification experiment: by default ``coverage`` (the paper's PRBS staircase, then random
levels, in one experiment); ``random-levels`` (independent random power levels per heater, held
30-300 s, 30 % of them at 0 or 500 W) and ``staircase`` (section V-A, squeezed into the sample
count) alone; ``both`` fits the two as separate experiments. How the kinds compare is measured in
``benchmarks/RESULTS.md`` ("Identification coverage and validity domain").
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from thermorust.analysis.metrics import write_metrics
from thermorust.analysis.phases import timeline_metrics
from thermorust.analysis.reachability import check_reachability, governor_map
from thermorust.analysis.report import run_metrics, write_report
from thermorust.config.controller import ControllerSettings, large_bank_overrides, plant_circuits
from thermorust.config.plant import PlantConfig
from thermorust.config.scenario import Scenario, load_scenario
from thermorust.control.estimation import plant_zone_noise_c
from thermorust.control.heatup_fault import HeatupFaultTest
from thermorust.control.mpc.narx_mpc import NarxMpcController
from thermorust.errors import UserInputError, user_input
from thermorust.experiments.closed_loop import RunResult, check_compatible, run_closed_loop
from thermorust.identification.coverage import experiments_table, format_table, validate_experiments
from thermorust.identification.dataset import Dataset, generate_dataset
from thermorust.identification.domain import domain_of
from thermorust.identification.excitation import coverage_levels, random_levels, staircase_for_length
from thermorust.identification.narx import FitOptions, NarxModel, fit_narx
from thermorust.identification.validation import write_validation
from thermorust.plant.faults import scenario_plant
from thermorust.plant.protocol import Plant
from thermorust.plant.simulated import SimulatedPlant
from thermorust.store.run_store import RunStore

EXCITATIONS = ("coverage", "random-levels", "staircase", "both")
DEFAULT_EXCITATION = "coverage"  # chosen by measurement: benchmarks/RESULTS.md, "Identification coverage"
# the demo's second validation experiment: another kind and seed, shorter than the paper's to keep the
# demo quick, and hotter than random levels alone get (its top band is the staircase's)
DEMO_CHECK_SAMPLES = 4000
DEMO_CHECK_SEED_OFFSET = 5
FULL_SAMPLES = 20000  # the paper's identification experiment (6 s x 20000 = 33 h)
DEMO_SAMPLES = 12000  # enough for the random-level experiment; keeps the demo well under 3 minutes

Say = Callable[[str], None]


def _quiet(_: str) -> None:
    pass


@dataclass
class Identified:
    """What :func:`identify` made: the dataset whose tail validates the model, and both files."""

    dataset: Dataset
    model: NarxModel
    dataset_path: Path
    model_path: Path


def identify(
    config: PlantConfig,
    n_samples: int,
    seed: int,
    out_dir: Path,
    *,
    linear: bool = False,
    excitation: str = DEFAULT_EXCITATION,
    heatup_s: float = 0.0,
    say: Say = _quiet,
) -> Identified:
    """Excitation experiment(s) on the simulator, then the NARX fit.

    ``excitation``: ``coverage`` (default: the staircase then random levels in one experiment),
    ``random-levels``, ``staircase`` (the paper's), or ``both`` (two experiments of n_samples / 2
    each, fitted together without joining them). Writes
    ``dataset.npz`` (the last experiment; ``dataset_1.npz`` the first of two) and ``model.json``.
    ``heatup_s``: the ``coverage`` experiment's full-bank heat-up segments (:func:`coverage_levels`).
    """
    if excitation not in EXCITATIONS:
        raise UserInputError(f"excitation = {excitation!r}; allowed: {', '.join(EXCITATIONS)}")
    if heatup_s != 0.0 and excitation != "coverage":
        raise UserInputError(f"heatup_s = {heatup_s!r} with excitation = {excitation!r}; allowed: only with coverage")
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    datasets = []
    with SimulatedPlant(config, seed=seed) as plant:
        h = plant.n_heaters
        p_max = plant.p_max_w
        if excitation == "both":
            n_half = max(n_samples // 2, 1)
            plans = [
                staircase_for_length(h, n_half, seed, p_max_w=p_max),
                random_levels(h, n_half, seed, p_max_w=p_max),
            ]
        elif excitation == "staircase":
            plans = [staircase_for_length(h, n_samples, seed, p_max_w=p_max)]
        elif excitation == "random-levels":
            plans = [random_levels(h, n_samples, seed, p_max_w=p_max)]
        else:
            with user_input("coverage excitation"):
                plans = [coverage_levels(h, n_samples, seed, p_max_w=p_max, heatup_s=heatup_s)]
        for exc in plans:
            plant.reset()
            datasets.append(generate_dataset(plant, exc))
    hours = sum(e.n_samples * e.sample_time_s for e in plans) / 3600
    say(
        f"  identification experiment ({excitation}): {sum(e.n_samples for e in plans)} samples "
        f"({hours:.1f} h simulated) in {time.perf_counter() - t0:.1f} s"
    )
    ds_path = out_dir / "dataset.npz"
    datasets[-1].save(ds_path)  # the last experiment: its tail is the validation test set
    for i, ds in enumerate(datasets[:-1]):
        ds.save(out_dir / f"dataset_{i + 1}.npz")
    t0 = time.perf_counter()
    model = fit_narx(datasets, FitOptions(nonlinear=not linear))
    say(f"  NARX fit in {time.perf_counter() - t0:.1f} s")
    model_path = out_dir / "model.json"
    model.save(model_path)
    return Identified(datasets[-1], model, ds_path, model_path)


@dataclass
class Validated:
    """What :func:`validate_on` wrote: one directory per dataset, and the side-by-side table."""

    results: list[dict[str, Any]]
    table: dict[str, Any]
    table_text: str
    dirs: list[Path]


def validate_on(model: NarxModel, datasets: list[Dataset], names: list[str], out_dir: Path) -> Validated:
    """Validate on every dataset (:func:`validate_experiments`): the first into ``out_dir``, the
    others into ``out_dir/<name>``; every validation.json carries the side-by-side table."""
    results = validate_experiments(model, datasets, names)
    table = experiments_table(model, results)
    dirs: list[Path] = []
    seen: set[str] = set()
    for i, (res, name) in enumerate(zip(results, names, strict=True)):
        sub = name if name not in seen else f"{name}_{i + 1}"
        seen.add(sub)
        d = out_dir if i == 0 else out_dir / sub
        res["experiments"] = table
        write_validation(res, d)
        dirs.append(d)
    return Validated(results, table, format_table(table), dirs)


def check_experiment(config: PlantConfig, seed: int, n_samples: int = DEMO_CHECK_SAMPLES) -> Dataset:
    """A validation experiment of another kind than the default: the paper's staircase."""
    with SimulatedPlant(config, seed=seed) as plant:
        return generate_dataset(plant, staircase_for_length(plant.n_heaters, n_samples, seed, p_max_w=plant.p_max_w))


def reference_warnings(model: NarxModel, scenario: Scenario) -> list[str]:
    """Warnings, before a run, for reference maps outside the model's identified temperature range."""
    dom = domain_of(model)
    if dom is None:
        return [
            "the model file has no validity domain (written before thermorust recorded one): "
            "its identified range is unknown"
        ]
    out = []
    for label, refs in _reference_maps(scenario):
        for kind, rows in (("above", dom.zones_above(refs)), ("below", dom.zones_below(refs))):
            if rows:
                zones = ", ".join(f"zone {j + 1} ({r:.1f} C vs {lim:.1f} C)" for j, r, lim in rows)
                out.append(
                    f"{label}: reference {kind} the identified temperature range in {zones}; "
                    "the model extrapolates there"
                )
    return out


def _reference_maps(scenario: Scenario) -> list[tuple[str, Any]]:
    """Every reference map the scenario asks for (label, map); today one map per scenario."""
    return [(f"scenario {scenario.name!r}", scenario.reference())]


def narx_mpc_for(
    scenario: Scenario,
    plant: Plant,
    model: NarxModel,
    model_path: str | Path,
    overrides: dict[str, Any] | None = None,
) -> NarxMpcController:
    """The NARX-MPC controller of a scenario: the shipped settings, the heater bound and supply
    circuits of the plant, then the scenario's [controller] table, then ``overrides`` (e.g. the
    CLI's ``--set``)."""
    with user_input("controller settings (scenario [controller] and --set)"):
        # the plant's supply circuits (the rig file's [power] table) bound the QP too
        circuits = plant_circuits(plant.configuration())
        # large banks: the documented preset first (config/controller.py large_bank_overrides)
        settings = ControllerSettings(p_max_w=plant.p_max_w, circuits=circuits).with_overrides(
            {**large_bank_overrides(model.n_zones), **scenario.controller, **(overrides or {})}
        )
    if settings.estimator != "measured" and settings.measurement_noise_c is None:
        noise = plant_zone_noise_c(plant)  # the camera's NETD over each zone's pixels, if it says
        if noise is not None:
            settings = dataclasses.replace(settings, measurement_noise_c=tuple(float(v) for v in noise))
    if settings.p_max_w > plant.p_max_w:
        raise UserInputError(
            f"controller setting p_max_w = {settings.p_max_w:g} W exceeds the plant's heater limit {plant.p_max_w:g} W"
        )
    with user_input("controller settings and model"):
        controller = NarxMpcController(model, settings, model_path=str(model_path))
    with user_input("model and scenario"):
        check_compatible(plant, controller, scenario)
    if scenario.events:  # the QP plans against the timeline's maps over its horizon
        timeline, ts, n = scenario.timeline, scenario.sample_time_s, settings.np
        controller.reference_plan = lambda k: timeline.reference_trajectory(k * ts, n, ts)
    configured = _configured_plant(plant)
    controller.retarget = _governor_of(configured)
    controller.heatup_test = _heatup_test_of(configured, controller)
    return controller


def _configured_plant(plant: Plant) -> PlantConfig | None:
    """The plant's configuration with its faults not told (the controller must find them), or
    None for a plant without a simulator configuration (the rig without a lab-like model)."""
    cfg_dict = {k: v for k, v in plant.configuration().items() if k != "faults"}
    try:
        return PlantConfig.from_dict(cfg_dict)
    except (ValueError, TypeError, KeyError):
        return None


def _heatup_test_of(cfg: PlantConfig | None, controller: NarxMpcController) -> HeatupFaultTest | None:
    """The heat-up fault test on the configured plant (control/heatup_fault.py), or None when it
    is off or there is no configuration of this bank."""
    s = controller.settings
    if cfg is None or not (s.fault_detection and s.fault_heatup):
        return None
    if (cfg.zones.rows * cfg.zones.cols, cfg.heaters.rows * cfg.heaters.cols) != (
        controller.n_zones,
        controller.n_heaters,
    ):
        return None
    return HeatupFaultTest(
        cfg,
        sample_time_s=controller.sample_time_s,
        threshold=s.fault_heatup_threshold,
        confirm=s.fault_confirm,
        end_s=s.fault_heatup_end_s,
    )


def _governor_of(cfg: PlantConfig | None) -> Any:
    """The reference governor's map on the configured plant, or None without a configuration."""
    if cfg is None:
        return None
    return lambda r, upper: governor_map(cfg, r, upper)


def run_scenario(
    scenario: Scenario,
    model: NarxModel,
    model_path: str | Path,
    store: RunStore,
    *,
    config: PlantConfig | None = None,
    overrides: dict[str, Any] | None = None,
    progress: bool = False,
    plant: Plant | None = None,
) -> RunResult:
    """One closed loop of ``scenario`` with the NARX-MPC controller, on ``plant`` (e.g. the rig;
    it is closed at the end) or, by default, on the simulator built from the scenario and ``config``.
    A scenario with a ``[production]`` table is a sequence of sheets: run it with
    :func:`thermorust.experiments.production.run_production_scenario`."""
    if scenario.production is not None:
        raise UserInputError(
            f"scenario {scenario.name!r} has a [production] table (a sequence of sheets): run it with "
            "`thermorust run` or experiments.production.run_production_scenario, not as one closed loop"
        )
    if plant is None:
        with user_input(f"scenario {scenario.name!r} [plant] and events"):
            plant = scenario_plant(scenario, config)
    with plant:  # closed even if the controller cannot be built
        controller = narx_mpc_for(scenario, plant, model, model_path, overrides)
        return run_closed_loop(plant, controller, scenario, store, progress=progress, model_path=model_path)


def scenario_reachability(scenario: Scenario, config: PlantConfig | None = None) -> list[dict[str, Any]]:
    """Reachability of each phase's map (analysis/reachability.py) on the scenario's plant as it
    runs (its heater faults at the phase start bound those heaters) and, where they differ, on the
    nominal heaters: ``[{"start_s", "plant": {...}, "nominal": {...}?}]``."""
    with user_input(f"scenario {scenario.name!r} [plant]"):
        cfg = plant_config_of(scenario, config)
    tl = scenario.timeline
    out = []
    for t0 in tl.phase_starts():
        r = _phase_map(scenario, t0)
        upper = [cfg.heaters.p_max_w] * cfg.n_heaters
        for f in tl.heater_faults:
            if f.active(t0):
                upper[f.heater] = cfg.heaters.p_max_w if f.mode == "stuck" else f.fraction * cfg.heaters.p_max_w
        entry: dict[str, Any] = {"start_s": t0, "plant": check_reachability(cfg, r, upper).to_dict()}
        if any(u != cfg.heaters.p_max_w for u in upper):
            entry["nominal"] = check_reachability(cfg, r).to_dict()
        out.append(entry)
    return out


def _phase_map(scenario: Scenario, t0: float) -> Any:
    """The map a phase settles to: the reference just before the next change (after any ramp)."""
    starts = scenario.timeline.phase_starts()
    later = [t for t in starts if t > t0 + 1e-9]
    t_end = later[0] - 1e-6 if later else scenario.duration_s
    return scenario.reference_at(t_end)


def plant_config_of(scenario: Scenario, config: PlantConfig | None = None) -> PlantConfig:
    from thermorust.config.scenario import plant_config

    return plant_config(scenario, config)


def write_run_outputs(store: RunStore, run_id: int, out_dir: Path, validation: dict[str, Any] | None = None) -> Path:
    """metrics.json (recomputed from the store) and report.md + figures; returns the report path."""
    run = store.load_run(run_id)
    metrics = run_metrics(run)
    metrics.update(timeline_metrics(run))
    try:
        scenario = Scenario.from_dict(run.info.get("scenario") or {})
        base = PlantConfig.from_dict({k: v for k, v in (run.info.get("plant_config") or {}).items() if k != "faults"})
        metrics["reachability"] = scenario_reachability(scenario.with_overrides(plant={}), base)
    except ValueError as err:  # a run stored by an older version, or an unknown plant
        metrics["reachability"] = f"not checked: {err}"
    metrics.update(
        {
            "run_id": run_id,
            "scenario": run.info["scenario_name"],
            "status": run.info["status"],
            "n_samples": run.n_samples,
            "store": str(store.path),
        }
    )
    write_metrics(metrics, out_dir / "metrics.json")
    return write_report(store, run_id, out_dir, validation=validation, scenario_metrics=metrics)


def load_scenario_for_run(name_or_path: str, duration_s: float | None = None) -> Scenario:
    """A shipped or user scenario, optionally shortened or lengthened to ``duration_s``."""
    with user_input(f"scenario {name_or_path!r}"):
        scenario = load_scenario(name_or_path)
    if duration_s is not None:
        with user_input(f"--duration {duration_s:g}"):
            scenario = scenario.with_overrides(duration_s=duration_s)
    return scenario


@dataclass
class DemoResult:
    out_dir: Path
    run: RunResult
    report_path: Path
    seconds: float


def demo(
    out_dir: Path,
    *,
    samples: int = DEMO_SAMPLES,
    scenario: str = "paper-sim",
    excitation: str = DEFAULT_EXCITATION,
    duration_s: float | None = None,
    seed: int = 0,
    heatup_s: float = 0.0,
    overrides: dict[str, Any] | None = None,
    progress: bool = False,
    say: Say = _quiet,
) -> DemoResult:
    """The whole pipeline on the nominal simulated plant, everything written into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    chosen = load_scenario_for_run(scenario, duration_s)
    config = PlantConfig.default()
    stages = ["identify", "validate", "closed loop", "report"]
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(stages), desc="demo", unit="stage")

    def done(stage: str) -> None:
        if bar is not None:
            bar.set_postfix_str(stage)
            bar.update(1)

    try:
        ident = identify(config, samples, seed, out_dir, excitation=excitation, heatup_s=heatup_s, say=say)
        done("identify")
        # the tail of the model's own experiment, and a second experiment of another kind and seed
        check_seed = seed + DEMO_CHECK_SEED_OFFSET
        check = check_experiment(config, check_seed, min(DEMO_CHECK_SAMPLES, samples))
        check.save(out_dir / "check_dataset.npz")
        validated = validate_on(
            ident.model, [ident.dataset, check], ["dataset", f"staircase_seed{check_seed}"], out_dir
        )
        say(validated.table_text)
        done("validate")
        for warning in reference_warnings(ident.model, chosen):
            say(f"  warning: {warning}")
        validation_doc = json.loads((out_dir / "validation.json").read_text(encoding="utf-8"))
        with RunStore(out_dir / "runs.sqlite") as store:
            result = run_scenario(
                chosen, ident.model, ident.model_path, store, config=config, overrides=overrides, progress=progress
            )
            done("closed loop")
            report = write_run_outputs(store, result.run_id, out_dir, validation_doc)
            done("report")
    finally:
        if bar is not None:
            bar.close()
    return DemoResult(out_dir, result, report, time.perf_counter() - t_start)
