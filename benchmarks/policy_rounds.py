"""The learned policy round by round: trains with the given ImitationOptions (JSON), saves every
round's policy (D/round<k>.json) and runs each alone through `compare` on the scenario, beside
the teacher, so the rounds' closed-loop errors can be set against the held-out validation errors
that pick a round (``validation_episodes``).

    python benchmarks/policy_rounds.py --model M --out D '{"seed": 1, "validation_episodes": 4}'

Prints, per round, the validation error, the average error after 1000 s, its ratio to the
teacher's, the maximum error and the overshoot; then the same for the returned policy (the
selected round, or with ``ensemble_rounds`` the mean of several), and the training time.

    python benchmarks/policy_rounds.py --rescore D --seed 1 --reference scenario --draws 4

scores the saved rounds of D on the held-out validation draws of that seed again (no training):
per round the mean and median over the draws and each draw's error.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from pathlib import Path

import numpy as np

from thermorust.config.scenario import Scenario, load_scenario, plant_config
from thermorust.control.baselines.learned import MlpPolicy
from thermorust.experiments.compare import compare
from thermorust.experiments.imitation import (
    VALIDATION_REFERENCES,
    ImitationOptions,
    train_policy,
    validation_draws,
    validation_error,
)
from thermorust.identification.narx import NarxModel


def rescore(d: Path, scenario: Scenario, seed: int, reference: str, n_draws: int, damping: float | None) -> None:
    opts = ImitationOptions(seed=seed, validation_episodes=n_draws, validation_reference=reference)
    draws = validation_draws(scenario, plant_config(scenario, None), opts)
    n_steps = int(round(scenario.duration_s / scenario.sample_time_s))
    print("round | mean [C] | median [C] | per draw [C]")
    k = 0
    while (d / f"round{k}.json").is_file():
        pol = MlpPolicy.load(d / f"round{k}.json")
        if damping is not None:  # rounds saved without the deployed damping (before file version 5)
            pol = dataclasses.replace(pol, damping_samples=damping)
        per = [validation_error(pol, [dr], n_steps, scenario.sample_time_s) for dr in draws]
        print(f"{k} | {np.mean(per):.4f} | {np.median(per):.4f} | " + " ".join(f"{p:.4f}" for p in per), flush=True)
        k += 1


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model")
    ap.add_argument("--out")
    ap.add_argument("--scenario", default="paper-sim")
    ap.add_argument("options", nargs="?", default="{}", help="ImitationOptions as JSON")
    ap.add_argument("--rescore", help="a directory of saved rounds to score again (no training)")
    ap.add_argument("--seed", type=int, default=0, help="--rescore: the training seed (its validation draws)")
    ap.add_argument("--reference", choices=VALIDATION_REFERENCES, default="drawn", help="--rescore: validation maps")
    ap.add_argument("--draws", type=int, default=4, help="--rescore: validation draws")
    ap.add_argument("--damping", type=float, help="--rescore: set the rounds' damping_samples to this first")
    args = ap.parse_args()
    if args.rescore:
        rescore(Path(args.rescore), load_scenario(args.scenario), args.seed, args.reference, args.draws, args.damping)
        return
    if args.model is None or args.out is None:
        ap.error("--model and --out are needed to train")
    opts = json.loads(args.options)
    for key in ("hidden", "integral_band_c", "integral_rest_dy_c"):
        if opts.get(key) is not None:
            opts[key] = tuple(opts[key])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    scenario = load_scenario(args.scenario)
    model = NarxModel.load(args.model)
    teacher = compare(scenario, model, args.model, out / "teacher", controllers=("narx-mpc",)).rows[0].metrics
    t_avg = teacher["avg_error_after_1000s"]
    print(f"teacher: average error {t_avg:.5f} C")

    def save(rnd: int, pol: MlpPolicy) -> None:
        pol.save(out / f"round{rnd}.json")

    t0, c0 = time.perf_counter(), time.process_time()
    pol = train_policy(model, scenario, options=ImitationOptions(**opts), say=print, on_round=save)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    pol.save(out / "policy.json")
    print("round | validation [C] | average error [C] | ratio | maximum error [C] | overshoot [C]")
    for info in pol.info["rounds"]:
        k = info["round"]
        res = compare(
            scenario, model, args.model, out / f"r{k}", policy=out / f"round{k}.json", controllers=("learned",)
        )
        m = res.rows[0].metrics
        v = info.get("validation_error_c")
        print(
            f"{k} | {'-' if v is None else f'{v:.4f}'} | {m['avg_error_after_1000s']:.4f} | "
            f"{m['avg_error_after_1000s'] / t_avg:.2f}x | {m['max_error_after_1000s']:.3f} | {m['max_overshoot']:.3f}"
        )
    res = compare(scenario, model, args.model, out / "policy", policy=out / "policy.json", controllers=("learned",))
    m = res.rows[0].metrics
    kept = pol.info.get("ensemble_rounds") or [pol.info["selected_round"]]
    print(
        f"returned policy (rounds {kept}): average error {m['avg_error_after_1000s']:.4f} C, "
        f"{m['avg_error_after_1000s'] / t_avg:.2f}x, maximum error {m['max_error_after_1000s']:.3f} C, "
        f"overshoot {m['max_overshoot']:.3f} C"
    )
    print(f"selected round {pol.info['selected_round']}; training {wall:.0f} s wall, {cpu:.0f} s CPU")
    print(f"load average {os.getloadavg()}")


if __name__ == "__main__":
    main()
