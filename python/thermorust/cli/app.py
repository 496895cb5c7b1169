"""``thermorust`` command line: simulate, identify, fit, validate, run, report, export, demo.

A thin layer: each command parses its arguments, calls :mod:`thermorust.experiments.pipeline`
or the module that owns the work, and prints where it wrote its files. Bad arguments exit with
status 2 and one line ``thermorust: error: ...`` naming the argument.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import signal
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from thermorust.config.overrides import parse_overrides
from thermorust.config.plant import PlantConfig
from thermorust.errors import UserInputError, user_input
from thermorust.experiments import pipeline
from thermorust.experiments.pipeline import DEMO_SAMPLES, EXCITATIONS, FULL_SAMPLES
from thermorust.identification.dataset import Dataset
from thermorust.identification.narx import FitOptions, NarxModel, WaveletOptions, fit_narx
from thermorust.identification.validation import validate, write_validation
from thermorust.plant.simulated import SimulatedPlant
from thermorust.store.run_store import RunStore

DEFAULT_STORE = "thermorust-runs.sqlite"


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


def _plant_config(path: str | None) -> PlantConfig:
    if path is None:
        return PlantConfig.default()
    if not Path(path).is_file():
        raise UserInputError(f"--config {path!r}: no such file")
    with user_input(f"--config {path!r}"):
        return PlantConfig.from_toml(path)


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


def cmd_identify(args: argparse.Namespace) -> int:
    config = _plant_config(args.config)
    ident = pipeline.identify(
        config,
        args.samples,
        args.seed,
        Path(args.out),
        linear=args.linear,
        excitation=args.excitation,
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
    dataset = _load_dataset(args.dataset)
    with user_input("--model/--dataset"):
        result = validate(model, dataset)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_validation(result, out)
    _say(f"wrote validation results into {out}")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    scenario = pipeline.load_scenario_for_run(args.scenario, args.duration)
    model = _load_model(args.model)
    config = _plant_config(args.config) if args.config else None
    overrides = parse_overrides(args.set)
    out = Path(args.out) if args.out else None
    with _open_store(args.store) as store:
        result = pipeline.run_scenario(
            scenario, model, args.model, store, config=config, overrides=overrides, progress=_progress(args)
        )
        _say(f"run {result.run_id} ({result.status}, {result.n_samples} samples) stored in {store.path}")
        if out is not None:
            report = pipeline.write_run_outputs(store, result.run_id, out)
            _say(f"wrote {out / 'metrics.json'} and {report}")
    _say(json.dumps(result.metrics))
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


def cmd_demo(args: argparse.Namespace) -> int:
    out = Path(args.out)
    result = pipeline.demo(
        out,
        samples=args.samples,
        scenario=args.scenario,
        excitation=args.excitation,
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
    sp.add_argument(
        "--samples",
        type=_positive_int("--samples"),
        default=FULL_SAMPLES,
        help=f"experiment length in 6 s samples (default {FULL_SAMPLES}, the paper's)",
    )
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--linear", action="store_true", help="fit the linear ARX model instead of the wavelet NARX")
    sp.add_argument(
        "--excitation",
        choices=EXCITATIONS,
        default="random-levels",
        help="identification input: random-levels (default), the paper's staircase, or both",
    )
    sp.add_argument("--out", required=True, help="directory for dataset.npz and model.json")
    progress_flag(sp)
    sp.set_defaults(func=cmd_identify)

    sp = sub.add_parser("fit", help="fit a NARX model on one or several stored experiments (dataset .npz)")
    sp.add_argument("datasets", nargs="+", help="dataset files; regressors never span two experiments")
    sp.add_argument("--out", required=True, help="model file to write (JSON)")
    sp.add_argument("--linear", action="store_true", help="linear ARX (no wavelet network)")
    sp.add_argument(
        "--lags",
        type=_positive_int("--lags"),
        nargs=2,
        default=(2, 2),
        metavar=("NA", "NB"),
        help="output and input lags (default 2 2, the paper's)",
    )
    sp.add_argument(
        "--units",
        type=_positive_int("--units"),
        help="most wavelet units per zone (default: thermorust.identification.narx.WaveletOptions.max_units)",
    )
    sp.add_argument(
        "--nonlinear-dims",
        type=_positive_int("--nonlinear-dims"),
        help="principal directions the units see (default: WaveletOptions.nonlinear_dims)",
    )
    sp.add_argument(
        "--refine", type=int, default=0, help="least-squares refinement evaluations per zone (default 0: off)"
    )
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
    sp.add_argument(
        "--samples",
        type=_positive_int("--samples"),
        default=DEMO_SAMPLES,
        help=f"identification samples (default {DEMO_SAMPLES} = 20 h simulated; the paper used 20000)",
    )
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
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.ERROR, format="%(levelname)s %(name)s: %(message)s"
    )
    try:
        with terminate_on_sigterm():
            return int(args.func(args))
    except UserInputError as err:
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
