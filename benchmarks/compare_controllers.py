"""The paper's Table III, measured: NARX-MPC, AMPC, PI, the learned policy and the full-power
bound on paper-sim (or any scenario), with the policy trained at full size, then a step-time
microbenchmark of every controller.

    python benchmarks/compare_controllers.py --out runs/compare                  # identify 12000 samples first
    python benchmarks/compare_controllers.py --model runs/demo/model.json --out runs/compare
    python benchmarks/compare_controllers.py --model M --out D --policy D/policy.json   # reuse a trained policy
    python benchmarks/compare_controllers.py --model M --out D2 --policy D/policy.json \
        --ampc-model-config benchmarks/configs/ampc_mismatch.toml      # AMPC with a miscalibrated model
    python benchmarks/compare_controllers.py --out D --second-plant none  # the nominal table only

The second tables (``--second-plant``, default benchmarks/configs/perturbed_plant.toml and the
lab-like preset; written to D/<plant>/) run the comparison on a plant that is not the
configuration the user has, as on a real machine: the NARX model is identified on that plant
(``--samples``), the PI's step test runs on it, and the AMPC's physics model and the PI's
feed-forward come from the nominal configuration (``compare(known_config=...)``). The learned
policy is the one of the first table (trained on simulators around the nominal configuration),
deployed unchanged.

Prints the comparison tables (comparison.md), the issue's goals met or missed (AMPC average error
<= 2x the NARX-MPC's, learned policy <= 3x; step time: learned <= 0.1 ms, AMPC <= 20 ms,
PI <= 0.05 ms), the wall time of each stage and the load average (timings depend on load).
The step microbenchmark calls each controller's step on the measured zone temperatures of
its own run, 2000 times with BLAS limited to one thread, and gives the median and mean.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from thermorust.config.controller import ControllerSettings
from thermorust.config.plant import PlantConfig
from thermorust.config.scenario import load_scenario, plant_config
from thermorust.control.baselines.learned import LearnedPolicyController, MlpPolicy
from thermorust.control.baselines.pi import PiController, PiGains
from thermorust.control.mpc.adaptive import AdaptiveMpcController
from thermorust.control.mpc.narx_mpc import NarxMpcController
from thermorust.experiments.compare import compare
from thermorust.experiments.imitation import ImitationOptions
from thermorust.experiments.pipeline import identify
from thermorust.identification.narx import NarxModel
from thermorust.plant.simulated import simulated_plant
from thermorust.store.run_store import RunStore

STEP_GOALS_MS = {"learned": 0.1, "ampc": 20.0, "pi": 0.05}


def _identify(config: PlantConfig, samples: int, out: Path) -> tuple[NarxModel, Path]:
    t0 = time.perf_counter()
    ident = identify(config, samples, 0, out / "ident")
    print(f"identified {ident.model_path} in {time.perf_counter() - t0:.1f} s")
    return ident.model, ident.model_path


def _step_bench(out: Path, scenario_name: str, model: NarxModel, reps: int) -> dict[str, tuple[float, float]]:
    """Median and mean step time (ms) of each controller on the zone temperatures of its own run."""
    doc_rows = {}
    doc = json.loads((out / "comparison.json").read_text(encoding="utf-8"))
    for row in doc["rows"]:
        doc_rows[row["controller"]] = row
    scenario = load_scenario(scenario_name)
    ref = scenario.reference()
    res: dict[str, tuple[float, float]] = {}
    with RunStore(out / "runs.sqlite") as store:
        for key, row in doc_rows.items():
            if row["run_id"] is None:
                continue
            run = store.load_run(row["run_id"])
            plant = simulated_plant(scenario)
            plant.apply(np.full(plant.n_heaters, 250.0))
            plant.advance(300.0)  # heaters warm: AMPC reads real temperatures
            settings = ControllerSettings(p_max_w=plant.p_max_w).with_overrides(scenario.controller)
            if key == "narx-mpc":
                c = NarxMpcController(model, settings)
            elif key == "ampc":
                c = AdaptiveMpcController.for_plant(plant, settings)
            elif key == "pi":
                t = doc["pi_tuning"]
                c = PiController.for_plant(plant, PiGains(tuple(t["kp_w_per_c"]), tuple(t["ti_s"])), reference_c=ref)
            else:
                c = LearnedPolicyController(MlpPolicy.load(doc["policy"]["path"]))
            ys = run.temperatures_c
            c.reset(ys[0])
            times = np.empty(reps)
            for i in range(reps):
                y = ys[i % ys.shape[0]]
                t0 = time.perf_counter()
                c.step(y, ref)
                times[i] = time.perf_counter() - t0
            res[key] = (float(np.median(times) * 1e3), float(np.mean(times) * 1e3))
            plant.close()
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", help="NARX model (default: identify one from --samples)")
    ap.add_argument("--samples", type=int, default=12000)
    ap.add_argument("--scenario", default="paper-sim")
    ap.add_argument("--out", required=True)
    ap.add_argument("--policy", help="trained policy file (skip training)")
    ap.add_argument("--ampc-model-config", help="plant TOML for the AMPC's model (model mismatch study)")
    ap.add_argument("--reps", type=int, default=2000, help="step microbenchmark calls per controller")
    ap.add_argument(
        "--second-plant",
        nargs="+",
        default=[str(Path(__file__).parent / "configs" / "perturbed_plant.toml"), "lab-like"],
        help="plant presets or TOMLs for the second tables ('none': skip them)",
    )
    ap.add_argument("--reuse-models", action="store_true", help="reuse D/<plant>/ident/model.json where it exists")
    args = ap.parse_args()
    out = Path(args.out)
    t_all = time.perf_counter()
    scenario = load_scenario(args.scenario)
    if args.model:
        model_path = Path(args.model)
        model = NarxModel.load(model_path)
    else:
        model, model_path = _identify(plant_config(scenario), args.samples, out)
    ampc_config = PlantConfig.from_toml(args.ampc_model_config) if args.ampc_model_config else None
    result = compare(
        scenario,
        model,
        model_path,
        out,
        policy=args.policy,
        imitation=ImitationOptions(),
        ampc_model_config=ampc_config,
        say=print,
    )
    print()
    print(result.markdown_path.read_text(encoding="utf-8"))
    with threadpool_limits(1, "blas"):
        steps = _step_bench(out, args.scenario, model, args.reps)
    print("step microbenchmark (ms): median / mean, goal")
    for key, (med, mean) in steps.items():
        goal = STEP_GOALS_MS.get(key)
        verdict = "" if goal is None else f"  goal <= {goal:g}: {'met' if med <= goal else 'missed'} (median)"
        print(f"  {key:10s} {med:8.4f} / {mean:8.4f}{verdict}")
    for second_plant in [] if args.second_plant == ["none"] else args.second_plant:
        name = Path(second_plant).stem
        second = PlantConfig.from_toml(second_plant) if Path(second_plant).is_file() else None
        second = second or PlantConfig.preset(second_plant)
        out2 = out / name
        print(f"\nsecond table: the {name} plant, the user's configuration nominal")
        if args.reuse_models and (out2 / "ident" / "model.json").is_file():
            model2_path = out2 / "ident" / "model.json"
            model2 = NarxModel.load(model2_path)
        else:
            model2, model2_path = _identify(plant_config(scenario, second), args.samples, out2)
        result2 = compare(
            scenario,
            model2,
            model2_path,
            out2,
            config=second,
            policy=result.document["policy"]["path"] if "policy" in result.document else None,
            known_config=PlantConfig.default(),
            say=print,
        )
        print()
        print(result2.markdown_path.read_text(encoding="utf-8"))
    cpu = time.process_time()  # this process's CPU time: less dependent on the machine's load than the wall time
    print(f"total {time.perf_counter() - t_all:.1f} s wall, {cpu:.1f} s CPU; load average {os.getloadavg()}")


if __name__ == "__main__":
    main()
