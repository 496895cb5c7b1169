"""``thermorust`` command line: simulate, identify, fit, validate, run, report, export, compare, demo, watch.

A thin layer: each command (:mod:`thermorust.cli.commands`) calls
:mod:`thermorust.experiments.pipeline` or the module that owns the work, and prints where it
wrote its files. Bad arguments exit with status 2 and one line ``thermorust: error: ...``
naming the argument.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import signal
import sys
import threading
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np

from thermorust.cli.commands import (
    cmd_compare,
    cmd_demo,
    cmd_export,
    cmd_fit,
    cmd_identify,
    cmd_report,
    cmd_rig_check,
    cmd_rig_roi,
    cmd_run,
    cmd_simulate,
    cmd_sweep,
    cmd_upkeep,
    cmd_validate,
    cmd_watch,
)
from thermorust.errors import UserInputError
from thermorust.experiments.compare import CONTROLLERS as COMPARE_CONTROLLERS
from thermorust.experiments.pipeline import DEFAULT_EXCITATION, DEMO_SAMPLES, EXCITATIONS, FULL_SAMPLES

DEFAULT_STORE = "thermorust-runs.sqlite"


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


# ----------------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="thermorust", description="NARX-MPC for the heating phase of thermoforming")
    p.add_argument("-v", "--verbose", action="store_true", help="log controller warnings and solver fallbacks")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def progress_flag(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("--no-progress", action="store_true", help="no progress bars")

    def rig_flag(sp: argparse.ArgumentParser, what: str) -> None:
        sp.add_argument("--rig", metavar="RIG", help=f"{what}: a rig configuration TOML, or 'virtual'")

    def heatup_flag(sp: argparse.ArgumentParser) -> None:
        sp.add_argument(
            "--heatup-s",
            type=float,
            default=0.0,
            help="coverage only: open the staircase and the random levels with the bank near p_max for this "
            "long (s; the production heat-up regime; default 0, off)",
        )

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
        default=DEFAULT_EXCITATION,
        help="identification input: coverage (default: the paper's staircase then random levels), "
        "random-levels, the staircase alone, or both as two experiments",
    )
    heatup_flag(sp)
    sp.add_argument("--out", required=True, help="directory for dataset.npz and model.json")
    rig_flag(sp, "run the experiment on the rig: logged sample by sample to OUT, resumed if run again")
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

    sp = sub.add_parser("validate", help="N-step-ahead fits and residual tests of a model on one or several datasets")
    sp.add_argument("--model", required=True)
    sp.add_argument(
        "--dataset",
        required=True,
        nargs="+",
        help="dataset files: a training experiment is scored on its held-out tail, any other whole",
    )
    sp.add_argument(
        "--out",
        required=True,
        help="directory for validation.json and figures (the first dataset; the others in OUT/<dataset name>/)",
    )
    sp.set_defaults(func=cmd_validate)

    sp = sub.add_parser(
        "upkeep", help="re-validate a model on stored closed-loop runs: one-step residual drift, optional re-fit"
    )
    sp.add_argument("--model", required=True)
    sp.add_argument("--store", default=DEFAULT_STORE, help=f"run store (default ./{DEFAULT_STORE})")
    sp.add_argument("--runs", nargs="+", help="run ids in order (default: every run in the store)")
    sp.add_argument("--out", required=True, help="directory for upkeep.json (and model.json with --refit)")
    sp.add_argument(
        "--refit",
        nargs="*",
        metavar="DATASET",
        help="also fit a new model on the runs plus these identification datasets, validated on the runs",
    )
    sp.set_defaults(func=cmd_upkeep)

    sp = sub.add_parser(
        "run",
        help="closed-loop NARX-MPC run of a scenario on the simulator ([production]: its sheets in sequence)",
    )
    sp.add_argument("scenario", help="shipped scenario name (paper-sim, production-lab-like, ...) or a TOML file")
    sp.add_argument("--model", required=True, help="NARX model file (model.json)")
    sp.add_argument("--store", default=DEFAULT_STORE, help=f"run store (default ./{DEFAULT_STORE})")
    sp.add_argument("--out", help="directory for metrics.json, report.md and figures")
    sp.add_argument("--config", help="plant configuration TOML (scenario [plant] keys still apply)")
    sp.add_argument(
        "--duration",
        type=_positive_float("--duration"),
        help="override the scenario length (s; per sheet in production)",
    )
    sp.add_argument("--set", action="append", metavar="KEY=VALUE", help="controller setting override (repeatable)")
    rig_flag(sp, "run on the rig instead of the simulator")
    progress_flag(sp)
    sp.set_defaults(func=cmd_run)

    sp = sub.add_parser("sweep", help="robustness study: a grid / Monte Carlo of plant parameters, resumable")
    sp.add_argument("study", help="study TOML (or a shipped study name, e.g. paper-robustness)")
    sp.add_argument("--model", required=True, help="NARX model file (model.json), identified on the nominal plant")
    sp.add_argument("--out", required=True, help="directory: cases.jsonl ledger, per-case run stores, report")
    sp.add_argument("--controller", default="narx-mpc", help="controller to sweep (default narx-mpc)")
    sp.add_argument("--workers", type=_positive_int("--workers"), help="local pool size (default: one per core)")
    sp.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="Dask scheduler (needs thermorust[sweep])")
    sp.add_argument("--set", action="append", metavar="KEY=VALUE", help="controller setting override (repeatable)")
    progress_flag(sp)
    sp.set_defaults(func=cmd_sweep)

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

    sp = sub.add_parser("watch", help="live page of a run in the browser (127.0.0.1), with a stop button")
    sp.add_argument("run", nargs="?", default="latest", help="run id, or 'latest' (default: follows the newest run)")
    sp.add_argument("--store", default=DEFAULT_STORE, help=f"run store (default ./{DEFAULT_STORE})")
    sp.add_argument("--port", type=int, default=8765, help="TCP port (default 8765; 0 picks a free one)")
    sp.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1, this machine only)")
    sp.add_argument(
        "--allow-remote",
        action="store_true",
        help="allow a --host that is not a loopback address; the stop button then needs the printed token",
    )
    sp.set_defaults(func=cmd_watch)

    sp = sub.add_parser("compare", help="every controller on the same plant and scenario: the paper's Table III")
    sp.add_argument("scenario", help="shipped scenario name (paper-sim, paper-lab-refs) or a TOML file")
    sp.add_argument("--model", required=True, help="NARX model file (model.json) of the NARX-MPC (and the teacher)")
    sp.add_argument("--out", required=True, help="directory for comparison.md/.json, the figure and runs.sqlite")
    sp.add_argument(
        "--config", help="the plant: configuration TOML or preset name (nominal, lab-like); scenario [plant] keys apply"
    )
    sp.add_argument(
        "--known-config",
        help="the configuration the user has (TOML or preset, e.g. nominal) for the AMPC's model, the PI's "
        "feed-forward and the policy's training; default: the plant's own (exact)",
    )
    sp.add_argument("--duration", type=_positive_float("--duration"), help="override the scenario length (s)")
    sp.add_argument("--set", action="append", metavar="KEY=VALUE", help="MPC setting override (NARX-MPC and AMPC)")
    sp.add_argument("--policy", help="learned policy file (policy.json) from an earlier compare; default: train one")
    sp.add_argument(
        "--ampc-model-config",
        help="plant configuration TOML the AMPC's physics model uses (default: the true plant's; model mismatch)",
    )
    sp.add_argument(
        "--controllers",
        help=f"comma-separated subset of {','.join(COMPARE_CONTROLLERS)} (default: all)",
    )
    sp.add_argument("--episodes", type=_positive_int("--episodes"), help="policy training: behaviour-cloning episodes")
    sp.add_argument("--dagger-rounds", type=int, help="policy training: DAgger rounds (0: behaviour cloning only)")
    sp.add_argument("--dagger-episodes", type=int, help="policy training: episodes per DAgger round")
    sp.add_argument(
        "--validation-episodes",
        type=int,
        help="policy training: held-out closed-loop draws that pick the best round (0: the last round)",
    )
    sp.add_argument(
        "--ensemble-rounds",
        type=int,
        help="policy training: average the networks of this many best-validated rounds (1: one round)",
    )
    sp.add_argument("--hidden", type=_positive_int("--hidden"), nargs="+", help="policy hidden layer sizes")
    sp.add_argument("--max-iter", type=_positive_int("--max-iter"), help="policy training: L-BFGS iterations per fit")
    sp.add_argument("--train-duration", type=_positive_float("--train-duration"), help="policy training episode (s)")
    sp.add_argument("--seed", type=int, default=0, help="policy training seed (default 0)")
    progress_flag(sp)
    sp.set_defaults(func=cmd_compare)

    sp = sub.add_parser("demo", help="the whole pipeline: identify, fit, validate, closed loop, report")
    sp.add_argument("--out", required=True, help="directory for everything the demo writes")
    sp.add_argument(
        "--samples",
        type=_positive_int("--samples"),
        default=DEMO_SAMPLES,
        help=f"identification samples (default {DEMO_SAMPLES} = 20 h simulated; the paper used 20000)",
    )
    sp.add_argument("--scenario", default="paper-sim")
    sp.add_argument("--excitation", choices=EXCITATIONS, default=DEFAULT_EXCITATION)
    heatup_flag(sp)
    sp.add_argument("--duration", type=_positive_float("--duration"), help="override the closed-loop length (s)")
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--set", action="append", metavar="KEY=VALUE", help="controller setting override (repeatable)")
    progress_flag(sp)
    sp.set_defaults(func=cmd_demo)

    rig = sub.add_parser("rig", help="lab rig: check the rig, calibrate the zone regions")
    rig_sub = rig.add_subparsers(dest="rig_command", required=True, metavar="RIG_COMMAND")
    sp = rig_sub.add_parser("check", help="link, firmware, camera, one frame + regions, each heater pulsed")
    sp.add_argument("rig_file", nargs="?", metavar="RIG", help="rig configuration TOML, or 'virtual'")
    rig_flag(sp, "the rig to check (or give it as the argument)")
    sp.add_argument("--out", required=True, help="directory for check.json, frame.npy and roi.png")
    sp.add_argument("--pulse-w", type=_positive_float("--pulse-w"), default=150.0, help="pulse power (default 150 W)")
    sp.add_argument("--pulse-s", type=_positive_float("--pulse-s"), default=60.0, help="pulse length (default 60 s)")
    sp.add_argument("--heaters", help="pulse only these heaters, e.g. 1,2,3 (default: all)")
    sp.set_defaults(func=cmd_rig_check)
    sp = rig_sub.add_parser("roi", help="zone regions from the four sheet corners (pixels), into the rig file")
    sp.add_argument(
        "rig_file", nargs="?", metavar="RIG", help="rig configuration TOML (rewritten with the corners and polygons)"
    )
    rig_flag(sp, "the rig file (or give it as the argument)")
    sp.add_argument(
        "--corners", nargs=4, required=True, metavar="X,Y", help="sheet corners (0,0) (Lx,0) (Lx,Ly) (0,Ly) in pixels"
    )
    sp.add_argument("--frame", help="frame.npy (from `rig check`) to draw the regions over")
    sp.add_argument("--out", default="roi.png", help="overlay PNG (default roi.png)")
    sp.set_defaults(func=cmd_rig_roi)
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
