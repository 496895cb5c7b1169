"""The ``thermorust`` commands: each parses nothing itself, calls the library and prints."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from thermorust.config.overrides import parse_overrides
from thermorust.config.plant import PlantConfig
from thermorust.config.scenario import Scenario
from thermorust.errors import UserInputError, user_input
from thermorust.experiments import pipeline
from thermorust.identification.dataset import Dataset
from thermorust.identification.narx import FitOptions, NarxModel, WaveletOptions, fit_narx
from thermorust.plant.simulated import SimulatedPlant
from thermorust.store.run_store import RunStore


# ----------------------------------------------------------------------------- helpers
def _progress(args: argparse.Namespace) -> bool:
    return not getattr(args, "no_progress", False)


def _say(msg: str) -> None:
    print(msg, flush=True)


def _parse_powers(text: str, n: int, p_max: float) -> np.ndarray:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise UserInputError(f"--power {text!r} must be one number or {n} comma-separated numbers (W)") from None
    if len(values) == 1:
        values = values * n
    if len(values) != n:
        raise UserInputError(f"--power has {len(values)} values; give one or {n} (one per heater)")
    arr = np.asarray(values)
    if not np.all(np.isfinite(arr)) or np.any(arr < 0) or np.any(arr > p_max):
        raise UserInputError(f"--power values must lie within [0, {p_max:g}] W, got {values}")
    return arr


def _plant_config(path: str | None, flag: str = "--config") -> PlantConfig:
    if path is None:
        return PlantConfig.default()
    if not Path(path).is_file():
        raise UserInputError(f"{flag} {path!r}: no such file")
    with user_input(f"{flag} {path!r}"):
        return PlantConfig.from_toml(path)


def _config_or_preset(value: str, flag: str) -> PlantConfig:
    """A plant configuration TOML file, or the name of a shipped preset (PlantConfig.preset)."""
    if Path(value).is_file():
        return _plant_config(value, flag)
    with user_input(f"{flag} {value!r} (no such file; as a preset name)"):
        return PlantConfig.preset(value)


def _load_model(path: str) -> NarxModel:
    if not Path(path).is_file():
        raise UserInputError(f"--model {path!r}: no such file")
    with user_input(f"--model {path!r}"):
        return NarxModel.load(path)


def _load_dataset(path: str) -> Dataset:
    if not Path(path).is_file():
        raise UserInputError(f"--dataset {path!r}: no such file")
    with user_input(f"--dataset {path!r}"):
        return Dataset.load(path)


def _open_store(path: str, must_exist: bool = False) -> RunStore:
    if must_exist and not Path(path).is_file():
        raise UserInputError(f"--store {path!r}: no such run store (run `thermorust run` first)")
    return RunStore(path)


# ----------------------------------------------------------------------------- commands
def cmd_simulate(args: argparse.Namespace) -> int:
    config = _plant_config(args.config)
    n = int(round(args.duration / args.sample_time))
    if abs(n * args.sample_time - args.duration) > 1e-9 or n < 1:
        raise UserInputError(
            f"--duration {args.duration} must be a positive multiple of --sample-time {args.sample_time}"
        )
    with SimulatedPlant(config, seed=args.seed) as plant:
        powers = _parse_powers(args.power, plant.n_heaters, plant.p_max_w)
        y = np.asarray(plant.run_sequence(np.tile(powers, (n, 1)), sample_time_s=args.sample_time))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    t = np.arange(n) * args.sample_time
    header = "time_s," + ",".join(f"T{z + 1}_c" for z in range(y.shape[1]))
    np.savetxt(out, np.column_stack([t, y]), delimiter=",", header=header, comments="", fmt="%.6g")
    _say(f"wrote {out} ({n} samples; final zone temperatures {np.round(y[-1], 1).tolist()})")
    return 0


def _say_if(args: argparse.Namespace) -> Callable[[str], None]:
    return _say if _progress(args) else (lambda _: None)


def _rig_cli():  # the rig needs the [rig] extra: imported only when a command uses it
    try:
        from thermorust.rig import cli as rig_cli
    except ImportError as err:
        raise UserInputError(str(err)) from err
    return rig_cli


def cmd_identify(args: argparse.Namespace) -> int:
    config = _plant_config(args.config)
    if getattr(args, "rig", None):
        return int(_rig_cli().identify(args, config if args.config else None, _say, _progress(args)))
    ident = pipeline.identify(
        config,
        args.samples,
        args.seed,
        Path(args.out),
        linear=args.linear,
        excitation=args.excitation,
        heatup_s=args.heatup_s,
        say=_say_if(args),
    )
    _say(f"wrote {ident.dataset_path} and {ident.model_path}")
    return 0


def cmd_fit(args: argparse.Namespace) -> int:
    datasets = [_load_dataset(path) for path in args.datasets]
    wavelet = {k: v for k, v in (("max_units", args.units), ("nonlinear_dims", args.nonlinear_dims)) if v is not None}
    options = FitOptions(
        output_lags=args.lags[0],
        input_lags=args.lags[1],
        nonlinear=not args.linear,
        wavelet=WaveletOptions(**wavelet),
        refine_iterations=args.refine,
    )
    with user_input("--lags/--units/--nonlinear-dims/--refine"):
        model = fit_narx(datasets, options)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    model.save(out)
    units = [zone["units"] for zone in model.fit_info["zones"]]
    _say(
        f"wrote {out}: fitted on {len(datasets)} experiment(s) in {model.fit_info['fit_seconds']:.1f} s, "
        f"units per zone {units}"
    )
    return 0


def cmd_validate(args: argparse.Namespace) -> int:
    model = _load_model(args.model)
    paths = list(args.dataset)
    datasets = [_load_dataset(path) for path in paths]
    with user_input("--model/--dataset"):
        written = pipeline.validate_on(model, datasets, [Path(p).stem for p in paths], Path(args.out))
    _say(written.table_text)
    _say(f"wrote validation results into {', '.join(str(d) for d in written.dirs)}")
    return 0


def cmd_upkeep(args: argparse.Namespace) -> int:
    from thermorust.identification import upkeep

    model = _load_model(args.model)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with _open_store(args.store, must_exist=True) as store:
        with user_input(f"--runs {args.runs}"):
            run_ids = [store.resolve(r) for r in args.runs] if args.runs else store.run_ids()
            result = upkeep.residual_drift(model, store, run_ids)
        _say(upkeep.format_drift(result))
        doc: dict[str, object] = {"model": args.model, "store": str(store.path), "residuals": result}
        if args.refit is not None:
            runs = [upkeep.run_dataset(store, r) for r in run_ids if r not in result["skipped_runs"]]
            extra = [_load_dataset(p) for p in args.refit]
            with user_input("--refit"):
                new = upkeep.refit(extra + runs)
                new.save(out / "model.json")
                after = upkeep.residual_drift(new, store, run_ids)
            doc["refit"] = {"model": str(out / "model.json"), "datasets": list(args.refit), "residuals": after}
            _say("re-fitted model on the same runs:\n" + upkeep.format_drift(after))
            _say(f"wrote {out / 'model.json'}")
    (out / "upkeep.json").write_text(json.dumps(doc, indent=1), encoding="utf-8")
    _say(f"wrote {out / 'upkeep.json'}")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    scenario = pipeline.load_scenario_for_run(args.scenario, args.duration)
    model = _load_model(args.model)
    config = _plant_config(args.config) if args.config else None
    overrides = parse_overrides(args.set)
    out = Path(args.out) if args.out else None
    for warning in pipeline.reference_warnings(model, scenario):  # before the run, so it can be stopped
        print(f"thermorust: warning: {warning}", file=sys.stderr)
    if scenario.production is not None:
        return _run_production(args, scenario, model, config, overrides, out)
    plant = _rig_cli().open_for_scenario(args.rig, scenario, config) if getattr(args, "rig", None) else None
    with _open_store(args.store) as store:
        result = pipeline.run_scenario(
            scenario,
            model,
            args.model,
            store,
            config=config,
            overrides=overrides,
            progress=_progress(args),
            plant=plant,
        )
        _say(f"run {result.run_id} ({result.status}, {result.n_samples} samples) stored in {store.path}")
        if out is not None:
            report = pipeline.write_run_outputs(store, result.run_id, out)
            _say(f"wrote {out / 'metrics.json'} and {report}")
    _say(json.dumps(result.metrics))
    return 0


def _run_production(
    args: argparse.Namespace,
    scenario: Scenario,
    model: NarxModel,
    config: PlantConfig | None,
    overrides: dict[str, Any],
    out: Path | None,
) -> int:
    """A scenario with a [production] table: its sheets in sequence, one stored run each."""
    from thermorust.experiments import production

    if getattr(args, "rig", None):
        raise UserInputError(
            f"scenario {scenario.name!r} has a [production] table: production cycles run on the simulator "
            "(the rig has no way to load a sheet by itself)"
        )
    with _open_store(args.store) as store:
        result = production.run_production_scenario(
            scenario, model, args.model, store, config=config, overrides=overrides, progress=_progress(args)
        )
        for i, (run_id, status) in enumerate(zip(result.run_ids, result.statuses, strict=True)):
            m = result.per_sheet[i]
            _say(
                f"sheet {i + 1}: run {run_id} ({status}), overshoot {m.get('max_overshoot')}, "
                f"settling {m.get('settling_time_s')} s"
            )
        _say(f"production {result.status}: {len(result.run_ids)} of {result.settings.sheets} sheets in {store.path}")
        if out is not None:
            report = production.write_production_outputs(store, result, out)
            _say(f"wrote {out / 'metrics.json'} and {report} (each sheet's in {out}/sheet-N/)")
    _say(json.dumps({**result.metrics, "spread": result.spread}))
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    out = Path(args.out)
    validation = None
    if args.validation:
        if not Path(args.validation).is_file():
            raise UserInputError(f"--validation {args.validation!r}: no such file")
        validation = json.loads(Path(args.validation).read_text(encoding="utf-8"))
    with _open_store(args.store, must_exist=True) as store:
        with user_input(f"run {args.run!r}"):
            run_id = store.resolve(args.run)
        report = pipeline.write_run_outputs(store, run_id, out, validation)
        status = store.run_info(run_id)["status"]
    if status != "completed":
        print(
            f"thermorust: warning: run {run_id} is incomplete (status {status!r}; 'running' means its process "
            "died or is still running): metrics cover the logged samples only",
            file=sys.stderr,
        )
    _say(f"wrote {report} and {out / 'metrics.json'}")
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    with _open_store(args.store, must_exist=True) as store:
        with user_input(f"run {args.run!r}"):
            run_id = store.resolve(args.run)
        fmt = args.format or ("parquet" if str(args.out).endswith(".parquet") else "csv")
        try:
            path = store.export_parquet(run_id, args.out) if fmt == "parquet" else store.export_csv(run_id, args.out)
        except ImportError as err:  # pyarrow is optional
            raise UserInputError(str(err)) from err
    _say(f"wrote run {run_id} to {path}")
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from thermorust.experiments.compare import CONTROLLERS, compare
    from thermorust.experiments.imitation import ImitationOptions

    scenario = pipeline.load_scenario_for_run(args.scenario, args.duration)
    model = _load_model(args.model)
    config = _config_or_preset(args.config, "--config") if args.config else None
    known = _config_or_preset(args.known_config, "--known-config") if args.known_config else None
    controllers = CONTROLLERS if not args.controllers else tuple(c.strip() for c in args.controllers.split(","))
    if args.policy is not None and not Path(args.policy).is_file():
        raise UserInputError(f"--policy {args.policy!r}: no such file")
    given = {
        "episodes": args.episodes,
        "dagger_rounds": args.dagger_rounds,
        "dagger_episodes": args.dagger_episodes,
        "validation_episodes": args.validation_episodes,
        "ensemble_rounds": args.ensemble_rounds,
        "hidden": tuple(args.hidden) if args.hidden else None,
        "max_iter": args.max_iter,
        "duration_s": args.train_duration,
        "seed": args.seed,
    }
    ampc_config = _plant_config(args.ampc_model_config, "--ampc-model-config") if args.ampc_model_config else None
    with user_input("policy training options (--episodes, --dagger-rounds, --dagger-episodes, --hidden, ...)"):
        imitation = ImitationOptions(**{k: v for k, v in given.items() if v is not None})
    result = compare(
        scenario,
        model,
        args.model,
        Path(args.out),
        config=config,
        overrides=parse_overrides(args.set),
        policy=args.policy,
        imitation=imitation,
        controllers=controllers,
        ampc_model_config=ampc_config,
        known_config=known,
        say=_say_if(args),
    )
    figure = f", {result.figure_path}" if result.figure_path else ""
    _say(f"wrote {result.markdown_path}, {result.json_path}{figure}")
    for line in result.document["verdicts"]:
        _say(line)
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    out = Path(args.out)
    result = pipeline.demo(
        out,
        samples=args.samples,
        scenario=args.scenario,
        excitation=args.excitation,
        heatup_s=args.heatup_s,
        duration_s=args.duration,
        seed=args.seed,
        overrides=parse_overrides(args.set),
        progress=_progress(args),
        say=_say_if(args),
    )
    _say(
        f"demo finished in {result.seconds:.1f} s: {out / 'metrics.json'}, {out / 'validation.json'}, "
        f"{result.report_path}"
    )
    _say(json.dumps(result.run.metrics))
    return 0


def cmd_watch(args: argparse.Namespace) -> int:
    from thermorust.watch import Watcher

    if not Path(args.store).is_file():
        raise UserInputError(f"--store {args.store!r}: no such run store (start `thermorust run` first)")
    with user_input("thermorust watch"):
        watcher = Watcher(args.store, args.run, host=args.host, port=args.port, allow_remote=args.allow_remote)
    with watcher:
        what = "the latest run (follows a newer one)" if args.run == "latest" else f"run {args.run}"
        _say(f"watching {what} of {args.store} at {watcher.url}")
        if watcher.server.remote:
            _say("listening beyond this machine: the stop button needs the token carried after '#' in that URL")
        _say("Ctrl-C ends the watcher (the run goes on)")
        try:
            watcher.serve_forever()
        except (KeyboardInterrupt, SystemExit) as stop:  # Ctrl-C, or SIGTERM (SystemExit(143) from main)
            _say("watcher ended; the run, if any, goes on (this command never turns heaters on or off)")
            return 143 if isinstance(stop, SystemExit) else 0
    return 0


def cmd_rig_check(args: argparse.Namespace) -> int:
    return int(_rig_cli().check(args, _say))


def cmd_rig_roi(args: argparse.Namespace) -> int:
    return int(_rig_cli().calibrate_roi(args, _say))


def cmd_sweep(args: argparse.Namespace) -> int:
    from thermorust.experiments.sweep import Study, run_sweep

    if args.workers is not None and args.scheduler is not None:
        raise UserInputError("--workers and --scheduler: allowed one of them (the cluster has its own workers)")
    with user_input(f"study {args.study!r}"):
        study = Study.from_toml(args.study)
    # run_sweep raises UserInputError for what the user gave; any other error is a bug and keeps its traceback
    result = run_sweep(
        study,
        args.model,
        args.out,
        controller=args.controller,
        workers=args.workers,
        scheduler=args.scheduler,
        overrides=parse_overrides(args.set),
        progress=_progress(args),
    )
    _say(
        f"sweep {study.name}: {len(result.rows)} cases ({result.ran} run now) in {result.seconds:.1f} s; "
        f"wrote {result.summary_path}"
    )
    return 0
