"""Ensembles of a training's saved rounds (benchmarks/policy_rounds.py writes D/round<k>.json and
D/policy.json with every round's held-out validation error), fused by
``learned.ensemble_policy`` and run alone through `compare` on the scenario, beside the teacher:

    python benchmarks/policy_ensemble.py --model M --last-round 6 D0 D1 D2

For every directory: each round alone, then the ensembles ``best K`` (the K rounds with the
lowest validation errors among rounds 0..last-round, ranked as
``ImitationOptions.ensemble_rounds`` ranks them) and ``last K`` (rounds
last-round-K+1..last-round), K = 2..5. Printed: the average error after 1000 s, its ratio to
the teacher's, the maximum error, the overshoot and the fused network's step time (median of
2000 calls, BLAS on one thread). With ``--plant P.toml`` the policies run on that plant instead
(the teacher's figure then comes from ``--teacher-avg``, e.g. the NARX-MPC identified on that
plant). The validation errors come from D/policy.json, or, for a training stopped early, from
the printed lines "imitation round k ..., validation X C" of its log D.log (policy_rounds.py's
output).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from thermorust.config.plant import PlantConfig
from thermorust.config.scenario import load_scenario
from thermorust.control.baselines.learned import LearnedPolicyController, MlpPolicy, ensemble_policy
from thermorust.experiments.compare import compare
from thermorust.identification.narx import NarxModel


def step_ms(pol: MlpPolicy, reference: np.ndarray, reps: int = 2000) -> float:
    c = LearnedPolicyController(pol)
    rng = np.random.default_rng(0)
    c.reset(reference - 20.0)
    times = np.empty(reps)
    with threadpool_limits(1, "blas"):
        for i in range(reps):
            y = reference - 0.5 + rng.normal(0.0, 0.2, size=reference.size)
            t0 = time.perf_counter()
            c.step(y, reference)
            times[i] = time.perf_counter() - t0
    return float(np.median(times) * 1e3)


def validation_errors(d: Path) -> dict[int, float]:
    if (d / "policy.json").is_file():
        rounds = json.loads((d / "policy.json").read_text(encoding="utf-8"))["info"]["rounds"]
        return {int(r["round"]): float(r["validation_error_c"]) for r in rounds}
    text = d.with_suffix(".log").read_text(encoding="utf-8")
    found = re.findall(r"imitation round (\d+) .*validation ([0-9.]+) C", text)
    return {int(k): float(e) for k, e in found if (d / f"round{k}.json").is_file()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True)
    ap.add_argument("--scenario", default="paper-sim")
    ap.add_argument("--last-round", type=int, default=6, help="rounds considered: 0..last-round")
    ap.add_argument("--plant", help="plant TOML to run the policies on (default: the scenario's)")
    ap.add_argument("--teacher-avg", type=float, help="the teacher's average error on --plant [C]")
    ap.add_argument("--sizes", default="2,3,4,5", help="ensemble sizes K")
    ap.add_argument("--damping", type=float, help="set the rounds' damping_samples to this first")
    ap.add_argument("dirs", nargs="+")
    args = ap.parse_args()
    scenario = load_scenario(args.scenario)
    model = NarxModel.load(args.model)
    config = PlantConfig.from_toml(args.plant) if args.plant else None
    work = Path(args.dirs[0]) / "ensembles"
    if args.teacher_avg is not None:
        t_avg = args.teacher_avg
    else:
        teacher = compare(scenario, model, args.model, work / "teacher", config=config, controllers=("narx-mpc",))
        t_avg = teacher.rows[0].metrics["avg_error_after_1000s"]
    print(f"teacher: average error {t_avg:.5f} C")
    sizes = [int(k) for k in args.sizes.split(",")]
    print("dir | policy | rounds | average error [C] | ratio | maximum error [C] | overshoot [C] | step median [ms]")
    for d in map(Path, args.dirs):
        v = {k: e for k, e in validation_errors(d).items() if k <= args.last_round}
        rounds = {k: MlpPolicy.load(d / f"round{k}.json") for k in v}
        if args.damping is not None:  # rounds saved without the deployed damping (before file version 5)
            rounds = {k: dataclasses.replace(p, damping_samples=args.damping) for k, p in rounds.items()}
        by_score = sorted(v, key=lambda k: (v[k], k))  # as ImitationOptions.ensemble_rounds ranks them
        specs: list[tuple[str, list[int]]] = [(f"round {k}", [k]) for k in sorted(v)]
        for kk in sizes:
            specs.append((f"best {kk}", sorted(by_score[:kk])))
            specs.append((f"last {kk}", list(range(args.last_round - kk + 1, args.last_round + 1))))
        for name, ks in specs:
            pol = rounds[ks[0]] if len(ks) == 1 else ensemble_policy([rounds[k] for k in ks])
            res = compare(
                scenario,
                model,
                args.model,
                work / d.name / name.replace(" ", ""),
                config=config,
                known_config=PlantConfig.default() if config is not None else None,
                policy=pol,
                controllers=("learned",),
            )
            m = res.rows[0].metrics
            a = m["avg_error_after_1000s"]
            ms = step_ms(pol, scenario.reference())
            print(
                f"{d.name} | {name} | {','.join(map(str, ks))} | {a:.4f} | {a / t_avg:.2f}x | "
                f"{m['max_error_after_1000s']:.3f} | {m['max_overshoot']:.3f} | {ms:.3f}",
                flush=True,
            )


if __name__ == "__main__":
    main()
