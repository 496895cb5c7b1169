"""``thermorust`` command line: simulate, identify, validate, run, report, export, demo.

Every command prints where it wrote its files. Bad arguments exit with status 2 and one line
``thermorust: error: ...`` naming the argument.

Identification experiment: by default ``random-levels`` (independent random power levels per
heater, held 30-300 s, 30 % of them at 0 or 500 W); ``--excitation staircase`` gives the paper's
PRBS staircase (section V-A) squeezed into ``--samples``. On paper-sim with the default controller,
models from 12000 samples, seeds 0-4 (``python benchmarks/loop_seeds.py``): random levels gave
0.026-0.039 C average and 0.14-0.19 C maximum error after 1000 s, 0.09-0.26 C overshoot and
372-408 s settling; the staircase 0.062-0.55 C average and 0.25-2.6 C maximum error (seed 3
misses the 1 C target), 0.09-0.51 C overshoot and 384-396 s.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import logging
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

DEFAULT_STORE = "thermorust-runs.sqlite"
FULL_SAMPLES = 20000  # the paper's identification experiment (6 s x 20000 = 33 h)
DEMO_SAMPLES = 12000  # enough for the random-level experiment; keeps the demo well under 3 minutes


class CliError(Exception):
    """A user error: printed as one line, exit status 2."""


@contextlib.contextmanager
def _user_input(what: str) -> Iterator[None]:
    """ValueErrors raised while reading the user's input are user errors (exit 2), named by ``what``;
    ValueErrors anywhere else are bugs and keep their traceback."""
    try:
        yield
    except CliError:
        raise
    except (ValueError, FileNotFoundError) as err:
        raise CliError(f"{what}: {err}") from err


# ----------------------------------------------------------------------------- helpers
def _progress(args: argparse.Namespace) -> bool:
    return not getattr(args, "no_progress", False)


def _say(msg: str) -> None:
    print(msg, flush=True)


def _parse_powers(text: str, n: int, p_max: float) -> np.ndarray:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise CliError(f"--power {text!r} must be one number or {n} comma-separated numbers (W)") from None
    if len(values) == 1:
        values = values * n
    if len(values) != n:
        raise CliError(f"--power has {len(values)} values; give one or {n} (one per heater)")
    arr = np.asarray(values)
    if not np.all(np.isfinite(arr)) or np.any(arr < 0) or np.any(arr > p_max):
        raise CliError(f"--power values must lie within [0, {p_max:g}] W, got {values}")
    return arr


def _parse_overrides(items: Sequence[str] | None) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items or []:
        if "=" not in item:
            raise CliError(f"--set {item!r} must look like KEY=VALUE (e.g. --set beta=1e-4)")
        key, value = item.split("=", 1)
        try:
            out[key.strip()] = json.loads(value)
        except json.JSONDecodeError:
            out[key.strip()] = value
    return out


def _positive_int(name: str):  # argparse type factory
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {text!r}") from None
        if v < 1:
            raise argparse.ArgumentTypeError(f"{name} must be >= 1, got {v}")
        return v

    return parse


def _positive_float(name: str):
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not np.isfinite(v) or v <= 0:
            raise argparse.ArgumentTypeError(f"{name} must be > 0, got {text}")
        return v

    return parse


def _plant_config(path: str | None) -> Any:
    from thermorust.config.plant import PlantConfig

    if path is None:
        return PlantConfig.default()
    if not Path(path).is_file():
        raise CliError(f"--config {path!r}: no such file")
    with _user_input(f"--config {path!r}"):
        return PlantConfig.from_toml(path)


def _load_model(path: str) -> Any:
    from thermorust.identification.narx import NarxModel

    if not Path(path).is_file():
        raise CliError(f"--model {path!r}: no such file")
    with _user_input(f"--model {path!r}"):
        return NarxModel.load(path)


def _load_dataset(path: str) -> Any:
    from thermorust.identification.dataset import Dataset

    if not Path(path).is_file():
        raise CliError(f"--dataset {path!r}: no such file")
    with _user_input(f"--dataset {path!r}"):
        return Dataset.load(path)


def _open_store(path: str, must_exist: bool = False) -> Any:
    from thermorust.store.run_store import RunStore

    if must_exist and not Path(path).is_file():
        raise CliError(f"--store {path!r}: no such run store (run `thermorust run` first)")
    return RunStore(path)


# ----------------------------------------------------------------------------- pipeline steps
EXCITATIONS = ("random-levels", "staircase", "both")


def identify(config: Any, n_samples: int, seed: int, out_dir: Path, *, linear: bool = False,
             excitation: str = "random-levels", progress: bool = True) -> tuple[Any, Any, Path, Path]:
    """Excitation experiment(s) on the simulator, then the NARX fit.

    ``excitation``: ``random-levels`` (default), ``staircase`` (the paper's), or ``both`` (two
    experiments of n_samples / 2 each, fitted together without joining them). Returns
    (dataset used for validation, model, dataset path, model path).
    """
    from thermorust.identification.dataset import generate_dataset
    from thermorust.identification.excitation import random_levels, staircase_for_length
    from thermorust.identification.narx import FitOptions, fit_narx
    from thermorust.plant.simulated import SimulatedPlant

    if excitation not in EXCITATIONS:  # argparse checks the CLI's choices; this guards Python callers
        raise ValueError(f"excitation = {excitation!r}; allowed: {', '.join(EXCITATIONS)}")
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    datasets = []
    with SimulatedPlant(config, seed=seed) as plant:
        h = plant.n_heaters
        p_max = plant.p_max_w
        if excitation == "both":
            n_half = max(n_samples // 2, 1)
            plans = [staircase_for_length(h, n_half, seed, p_max_w=p_max), random_levels(h, n_half, seed, p_max_w=p_max)]
        elif excitation == "staircase":
            plans = [staircase_for_length(h, n_samples, seed, p_max_w=p_max)]
        else:
            plans = [random_levels(h, n_samples, seed, p_max_w=p_max)]
        for exc in plans:
            plant.reset()
            datasets.append(generate_dataset(plant, exc))
    if progress:
        hours = sum(e.n_samples * e.sample_time_s for e in plans) / 3600
        _say(f"  identification experiment ({excitation}): {sum(e.n_samples for e in plans)} samples "
             f"({hours:.1f} h simulated) in {time.perf_counter() - t0:.1f} s")
    ds_path = out_dir / "dataset.npz"
    datasets[-1].save(ds_path)  # the last experiment: its tail is the validation test set
    for i, ds in enumerate(datasets[:-1]):
        ds.save(out_dir / f"dataset_{i + 1}.npz")
    dataset = datasets[-1]
    t0 = time.perf_counter()
    model = fit_narx(datasets, FitOptions(nonlinear=not linear))
    if progress:
        _say(f"  NARX fit in {time.perf_counter() - t0:.1f} s")
    model_path = out_dir / "model.json"
    model.save(model_path)
    return dataset, model, ds_path, model_path


def run_scenario(scenario: Any, model: Any, model_path: str | Path, store: Any, *, config: Any = None,
                 overrides: dict[str, Any] | None = None, progress: bool = True) -> Any:
    """One closed loop of ``scenario`` on the simulator with the NARX-MPC controller."""
    from thermorust.control.mpc.narx_mpc import ControllerSettings, NarxMpcController
    from thermorust.experiments.closed_loop import check_compatible, run_closed_loop
    from thermorust.config.scenario import simulated_plant

    with _user_input(f"scenario {scenario.name!r} [plant]"):
        plant = simulated_plant(scenario, config)
    with plant:  # closed even if the controller cannot be built
        # the heater bound comes from the plant unless the scenario or the user sets it (lower only)
        with _user_input("controller settings (scenario [controller] and --set)"):
            settings = ControllerSettings(p_max_w=plant.p_max_w).with_overrides({**scenario.controller,
                                                                                 **(overrides or {})})
        if settings.p_max_w > plant.p_max_w:
            raise CliError(f"controller setting p_max_w = {settings.p_max_w:g} W exceeds the plant's heater limit "
                           f"{plant.p_max_w:g} W")
        controller = NarxMpcController(model, settings, model_path=str(model_path))
        with _user_input("model and scenario"):
            check_compatible(plant, controller, scenario)
        return run_closed_loop(plant, controller, scenario, store, progress=progress, model_path=model_path)


def write_run_outputs(store: Any, run_id: int, out_dir: Path, validation: dict[str, Any] | None = None) -> Path:
    """metrics.json (recomputed from the store) and report.md + figures."""
    from thermorust.analysis.metrics import write_metrics
    from thermorust.analysis.report import run_metrics, write_report

    run = store.load_run(run_id)
    metrics = run_metrics(run)
    metrics.update({"run_id": run_id, "scenario": run.info["scenario_name"], "status": run.info["status"],
                    "n_samples": run.n_samples, "store": str(store.path)})
    write_metrics(metrics, out_dir / "metrics.json")
    return write_report(store, run_id, out_dir, validation=validation)


# ----------------------------------------------------------------------------- commands
def cmd_simulate(args: argparse.Namespace) -> int:
    from thermorust.plant.simulated import SimulatedPlant

    config = _plant_config(args.config)
    n = int(round(args.duration / args.sample_time))
    if abs(n * args.sample_time - args.duration) > 1e-9 or n < 1:
        raise CliError(f"--duration {args.duration} must be a positive multiple of --sample-time {args.sample_time}")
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


def cmd_identify(args: argparse.Namespace) -> int:
    config = _plant_config(args.config)
    _, _, ds_path, model_path = identify(config, args.samples, args.seed, Path(args.out), linear=args.linear,
                                         excitation=args.excitation, progress=_progress(args))
    _say(f"wrote {ds_path} and {model_path}")
    return 0


def cmd_fit(args: argparse.Namespace) -> int:
    from thermorust.identification.narx import FitOptions, WaveletOptions, fit_narx

    datasets = [_load_dataset(path) for path in args.datasets]
    wavelet = {k: v for k, v in (("max_units", args.units), ("nonlinear_dims", args.nonlinear_dims)) if v is not None}
    options = FitOptions(output_lags=args.lags[0], input_lags=args.lags[1], nonlinear=not args.linear,
                         wavelet=WaveletOptions(**wavelet), refine_iterations=args.refine)
    with _user_input("--lags/--units/--nonlinear-dims/--refine"):
        model = fit_narx(datasets, options)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    model.save(out)
    units = [zone["units"] for zone in model.fit_info["zones"]]
    _say(f"wrote {out}: fitted on {len(datasets)} experiment(s) in {model.fit_info['fit_seconds']:.1f} s, "
         f"units per zone {units}")
    return 0


def cmd_validate(args: argparse.Namespace) -> int:
    from thermorust.identification.validation import validate, write_validation

    model = _load_model(args.model)
    dataset = _load_dataset(args.dataset)
    with _user_input("--model/--dataset"):
        result = validate(model, dataset)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_validation(result, out)
    _say(f"wrote validation results into {out}")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from thermorust.config.scenario import load_scenario

    with _user_input(f"scenario {args.scenario!r}"):
        scenario = load_scenario(args.scenario)
    if args.duration is not None:
        with _user_input(f"--duration {args.duration:g}"):
            scenario = scenario.with_overrides(duration_s=args.duration)
    model = _load_model(args.model)
    config = _plant_config(args.config) if args.config else None
    overrides = _parse_overrides(args.set)
    out = Path(args.out) if args.out else None
    with _open_store(args.store) as store:
        result = run_scenario(scenario, model, args.model, store, config=config, overrides=overrides,
                              progress=_progress(args))
        _say(f"run {result.run_id} ({result.status}, {result.n_samples} samples) stored in {store.path}")
        if out is not None:
            report = write_run_outputs(store, result.run_id, out)
            _say(f"wrote {out / 'metrics.json'} and {report}")
    _say(json.dumps(result.metrics))
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    out = Path(args.out)
    validation = None
    if args.validation:
        if not Path(args.validation).is_file():
            raise CliError(f"--validation {args.validation!r}: no such file")
        validation = json.loads(Path(args.validation).read_text(encoding="utf-8"))
    with _open_store(args.store, must_exist=True) as store:
        with _user_input(f"run {args.run!r}"):
            run_id = store.resolve(args.run)
        report = write_run_outputs(store, run_id, out, validation)
        status = store.run_info(run_id)["status"]
    if status != "completed":
        print(f"thermorust: warning: run {run_id} is incomplete (status {status!r}; 'running' means its process "
              "died or is still running): metrics cover the logged samples only", file=sys.stderr)
    _say(f"wrote {report} and {out / 'metrics.json'}")
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    with _open_store(args.store, must_exist=True) as store:
        with _user_input(f"run {args.run!r}"):
            run_id = store.resolve(args.run)
        fmt = args.format or ("parquet" if str(args.out).endswith(".parquet") else "csv")
        try:
            path = store.export_parquet(run_id, args.out) if fmt == "parquet" else store.export_csv(run_id, args.out)
        except ImportError as err:  # pyarrow is optional
            raise CliError(str(err)) from err
    _say(f"wrote run {run_id} to {path}")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    from thermorust.config.plant import PlantConfig
    from thermorust.config.scenario import load_scenario
    from thermorust.identification.validation import validate, write_validation

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    progress = _progress(args)
    with _user_input(f"scenario {args.scenario!r}"):
        scenario = load_scenario(args.scenario)
    if args.duration is not None:
        with _user_input(f"--duration {args.duration:g}"):
            scenario = scenario.with_overrides(duration_s=args.duration)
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
        dataset, model, ds_path, model_path = identify(config, args.samples, args.seed, out,
                                                       excitation=args.excitation, progress=progress)
        done("identify")
        validation = validate(model, dataset)
        write_validation(validation, out)
        done("validate")
        validation_doc = _read_json(out / "validation.json")
        with _open_store(str(out / "runs.sqlite")) as store:
            result = run_scenario(scenario, model, model_path, store, config=config,
                                  overrides=_parse_overrides(args.set), progress=progress)
            done("closed loop")
            report = write_run_outputs(store, result.run_id, out, validation_doc)
            done("report")
    finally:
        if bar is not None:
            bar.close()
    _say(f"demo finished in {time.perf_counter() - t_start:.1f} s: {out / 'metrics.json'}, "
         f"{out / 'validation.json'}, {report}")
    _say(json.dumps(result.metrics))
    return 0


def _read_json(path: Path) -> dict[str, Any] | None:
    if not path.is_file():
        return None
    return json.loads(path.read_text(encoding="utf-8"))


# ----------------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="thermorust", description="NARX-MPC for the heating phase of thermoforming")
    p.add_argument("-v", "--verbose", action="store_true", help="log controller warnings and solver fallbacks")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def progress_flag(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("--no-progress", action="store_true", help="no progress bars")

    sp = sub.add_parser("simulate", help="open-loop simulation with constant heater powers -> CSV")
    sp.add_argument("--config", help="plant configuration TOML (default: the nominal plant)")
    sp.add_argument("--power", default="250", help="W for every heater, or one comma-separated value per heater")
    sp.add_argument("--duration", type=_positive_float("--duration"), default=600.0, help="seconds (default 600)")
    sp.add_argument("--sample-time", type=_positive_float("--sample-time"), default=6.0)
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--out", required=True, help="CSV file to write")
    sp.set_defaults(func=cmd_simulate)

    sp = sub.add_parser("identify", help="identification experiment on the simulator + NARX fit")
    sp.add_argument("--config", help="plant configuration TOML (default: the nominal plant)")
    sp.add_argument("--samples", type=_positive_int("--samples"), default=FULL_SAMPLES,
                    help=f"experiment length in 6 s samples (default {FULL_SAMPLES}, the paper's)")
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--linear", action="store_true", help="fit the linear ARX model instead of the wavelet NARX")
    sp.add_argument("--excitation", choices=EXCITATIONS, default="random-levels",
                    help="identification input: random-levels (default), the paper's staircase, or both")
    sp.add_argument("--out", required=True, help="directory for dataset.npz and model.json")
    progress_flag(sp)
    sp.set_defaults(func=cmd_identify)

    sp = sub.add_parser("fit", help="fit a NARX model on one or several stored experiments (dataset .npz)")
    sp.add_argument("datasets", nargs="+", help="dataset files; regressors never span two experiments")
    sp.add_argument("--out", required=True, help="model file to write (JSON)")
    sp.add_argument("--linear", action="store_true", help="linear ARX (no wavelet network)")
    sp.add_argument("--lags", type=_positive_int("--lags"), nargs=2, default=(2, 2), metavar=("NA", "NB"),
                    help="output and input lags (default 2 2, the paper's)")
    sp.add_argument("--units", type=_positive_int("--units"),
                    help="most wavelet units per zone (default: thermorust.identification.narx.WaveletOptions.max_units)")
    sp.add_argument("--nonlinear-dims", type=_positive_int("--nonlinear-dims"),
                    help="principal directions the units see (default: WaveletOptions.nonlinear_dims)")
    sp.add_argument("--refine", type=int, default=0, help="least-squares refinement evaluations per zone (default 0: off)")
    sp.set_defaults(func=cmd_fit)

    sp = sub.add_parser("validate", help="N-step-ahead fits and residual tests of a model on a dataset")
    sp.add_argument("--model", required=True)
    sp.add_argument("--dataset", required=True)
    sp.add_argument("--out", required=True, help="directory for validation.json and figures")
    sp.set_defaults(func=cmd_validate)

    sp = sub.add_parser("run", help="closed-loop NARX-MPC run of a scenario on the simulator")
    sp.add_argument("scenario", help="shipped scenario name (paper-sim, paper-lab-refs) or a TOML file")
    sp.add_argument("--model", required=True, help="NARX model file (model.json)")
    sp.add_argument("--store", default=DEFAULT_STORE, help=f"run store (default ./{DEFAULT_STORE})")
    sp.add_argument("--out", help="directory for metrics.json, report.md and figures")
    sp.add_argument("--config", help="plant configuration TOML (scenario [plant] keys still apply)")
    sp.add_argument("--duration", type=_positive_float("--duration"), help="override the scenario length (s)")
    sp.add_argument("--set", action="append", metavar="KEY=VALUE", help="controller setting override (repeatable)")
    progress_flag(sp)
    sp.set_defaults(func=cmd_run)

    sp = sub.add_parser("report", help="report.md, metrics.json and figures of a stored run")
    sp.add_argument("run", help="run id or 'latest'")
    sp.add_argument("--store", default=DEFAULT_STORE)
    sp.add_argument("--out", required=True)
    sp.add_argument("--validation", help="validation.json to include")
    sp.set_defaults(func=cmd_report)

    sp = sub.add_parser("export", help="export a stored run to CSV or Parquet")
    sp.add_argument("run", help="run id or 'latest'")
    sp.add_argument("--store", default=DEFAULT_STORE)
    sp.add_argument("--format", choices=["csv", "parquet"], help="default: from the file suffix")
    sp.add_argument("--out", required=True)
    sp.set_defaults(func=cmd_export)

    sp = sub.add_parser("demo", help="the whole pipeline: identify, fit, validate, closed loop, report")
    sp.add_argument("--out", required=True, help="directory for everything the demo writes")
    sp.add_argument("--samples", type=_positive_int("--samples"), default=DEMO_SAMPLES,
                    help=f"identification samples (default {DEMO_SAMPLES} = 20 h simulated; the paper used 20000)")
    sp.add_argument("--scenario", default="paper-sim")
    sp.add_argument("--excitation", choices=EXCITATIONS, default="random-levels")
    sp.add_argument("--duration", type=_positive_float("--duration"), help="override the closed-loop length (s)")
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--set", action="append", metavar="KEY=VALUE", help="controller setting override (repeatable)")
    progress_flag(sp)
    sp.set_defaults(func=cmd_demo)
    return p


SIGTERM_EXIT = 128 + signal.SIGTERM


def _raise_system_exit(signum: int, frame: Any) -> None:
    # An exception, not an exit: every `finally` and `with` on the way out runs (heaters off,
    # run marked "interrupted" in the store).
    raise SystemExit(128 + signum)


@contextlib.contextmanager
def terminate_on_sigterm() -> Iterator[None]:
    """While inside, SIGTERM raises SystemExit(143) in the main thread instead of killing at once."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise_system_exit)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.ERROR,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        with terminate_on_sigterm():
            return int(args.func(args))
    except CliError as err:
        print(f"thermorust: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("thermorust: interrupted (heaters off)", file=sys.stderr)
        return 130
    except SystemExit as stop:
        if stop.code == SIGTERM_EXIT:
            print("thermorust: terminated by SIGTERM (heaters off)", file=sys.stderr)
            return SIGTERM_EXIT
        raise


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
