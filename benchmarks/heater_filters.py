"""The stored-heat model: NARX with and without heater filters, side by side.

For every seed: the demo's identification experiment (random levels, 12000 samples, nominal
plant), then two fits on the same data: the plain NARX (heater_filters = 0, the default) and the
NARX with one heater filter whose time constant is identified from the training data
(``--tau`` fixes it instead). Prints the N-step paper fit on the test quarter (worst and mean
zone) for both, and the ``paper-sim`` closed loop of both with the default controller settings or
``--set`` overrides.

    python benchmarks/heater_filters.py --seeds 0 1 2
    python benchmarks/heater_filters.py --seeds 0 --tau 120 --set nc=2
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path
from typing import Any

from thermorust.config.overrides import parse_overrides
from thermorust.config.plant import PlantConfig
from thermorust.config.scenario import load_scenario
from thermorust.experiments.pipeline import DEMO_SAMPLES, identify, run_scenario
from thermorust.identification.narx import FitOptions, fit_narx
from thermorust.identification.validation import validate
from thermorust.store.run_store import RunStore

HORIZONS = (1, 10, 30, 50, 80, 100)


def _fits(v: dict[str, Any]) -> str:
    s = v["summary"]
    return "  ".join(f"{s[str(h)]['paper_fit_min']:6.2f}/{s[str(h)]['paper_fit_mean']:6.2f}" for h in HORIZONS)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    ap.add_argument("--samples", type=int, default=DEMO_SAMPLES)
    ap.add_argument("--tau", type=float, help="heater filter time constant (s); default: identified")
    ap.add_argument("--set", action="append", metavar="KEY=VALUE", help="controller setting override (repeatable)")
    args = ap.parse_args()
    overrides = parse_overrides(args.set)
    config = PlantConfig.default()
    scenario = load_scenario("paper-sim")
    tmp = Path(tempfile.mkdtemp(prefix="thermorust-filters-"))
    print(
        f"paper-sim, {args.samples} samples, overrides {overrides or 'none'}, "
        f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"
    )
    print("paper fit on the test quarter, worst/mean zone, N = " + ", ".join(map(str, HORIZONS)))
    for seed in args.seeds:
        ident = identify(config, args.samples, seed, tmp / f"s{seed}")
        taus = None if args.tau is None else (args.tau,)
        filt = fit_narx(ident.dataset, FitOptions(heater_filters=1, heater_filter_tau_s=taus))
        search = filt.fit_info.get("heater_filter_search")
        if search:
            trials = ", ".join(f"{t['time_constants_s'][0]:g} s {t['rmse_c']:.3f}" for t in search["trials"])
            print(f"seed {seed} tau search, {search['horizon']}-step RMSE (C) of the linear ARX: {trials}")
        filt_path = tmp / f"s{seed}" / "model_filter.json"
        filt.save(filt_path)
        for name, model, path in (("plain", ident.model, ident.model_path), ("filter", filt, filt_path)):
            v = validate(model, ident.dataset, HORIZONS)
            with RunStore(tmp / f"s{seed}" / f"{name}.sqlite") as store:
                res = run_scenario(scenario, model, path, store, config=config, overrides=overrides)
            m = res.metrics
            tau = "" if not model.input_filter_tau_s else f" tau {model.input_filter_tau_s[0]:g} s"
            print(f"seed {seed} {name:<6}{tau:<14} fits {_fits(v)}")
            print(
                f"{'':>28}loop: overshoot {m['max_overshoot']:.3f} C, settling {m['settling_time_s']} s, "
                f"avg err {m['avg_error_after_1000s']:.3f} C, max err {m['max_error_after_1000s']:.3f} C, "
                f"step {m['step_ms_mean']:.3f} ms",
                flush=True,
            )


if __name__ == "__main__":
    main()
