"""What the NARX-MPC planned against what happened, for one zone of a ``paper-sim`` heat-up.

Every third sample from ``--start`` s: the zone's temperature minus its reference now, the
disturbance estimate, the plan's predicted value at steps 1, 5, 10 and 20 (minus r), and the
measured values at the same times. Plans of Nc >= 2 are receding (only their first move is
applied), so the later steps compare a plan with what the later plans did; a plan that already
predicts y > r is the QP choosing the slack, not a model error.

    python benchmarks/plan_vs_realised.py --zone 8 --set nc=2 --set constraint_steps=all
    python benchmarks/plan_vs_realised.py --model runs/demo/model.json --zone 5
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from thermorust.config.controller import ControllerSettings
from thermorust.config.overrides import parse_overrides
from thermorust.config.plant import PlantConfig
from thermorust.config.scenario import load_scenario
from thermorust.control.mpc.narx_mpc import NarxMpcController
from thermorust.experiments.pipeline import DEMO_SAMPLES, identify
from thermorust.identification.narx import NarxModel
from thermorust.plant.simulated import simulated_plant

STEPS = (1, 5, 10, 20)


class _Recorder:
    """Wraps the controller's linear MPC and keeps every plan's predicted outputs."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.plans: list[np.ndarray] = []

    def step(self, *args: Any, **kwargs: Any) -> Any:
        res = self.inner.step(*args, **kwargs)
        self.plans.append(np.asarray(res.y_pred))
        return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", help="model file; default: identify one (demo experiment, --seed)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--zone", type=int, default=8, help="zone number 1..15")
    ap.add_argument("--start", type=float, default=120.0)
    ap.add_argument("--stop", type=float, default=300.0)
    ap.add_argument("--set", action="append", metavar="KEY=VALUE", help="controller setting override (repeatable)")
    args = ap.parse_args()
    if args.model:
        model = NarxModel.load(args.model)
    else:
        model = identify(PlantConfig.default(), DEMO_SAMPLES, args.seed, Path(tempfile.mkdtemp())).model
    scenario = load_scenario("paper-sim")
    r = scenario.reference()
    settings = ControllerSettings().with_overrides(parse_overrides(args.set))
    ctrl = NarxMpcController(model, settings)
    rec = _Recorder(ctrl.mpc)
    ctrl.mpc = rec
    z = args.zone - 1
    ts = scenario.sample_time_s
    n = int(round(args.stop / ts)) + max(STEPS) + 1
    ys, ds = [], []
    with simulated_plant(scenario) as plant:
        y = plant.zone_temperatures()
        ctrl.reset(y)
        for _ in range(n):
            step = ctrl.step(y, r)
            ys.append(y)
            ds.append(float(step.signals["disturbance_c"][z]))
            plant.apply(step.u)
            plant.advance(ts)
            y = plant.zone_temperatures()
    ya = np.array(ys)
    print(f"zone {args.zone}, r = {r[z]:g} C, settings overrides {parse_overrides(args.set) or 'none'}")
    print(f"{'t s':>5} {'y-r':>7} {'d':>6}   plan-r at steps {STEPS}      measured-r at the same times")
    for k in range(int(args.start / ts), int(args.stop / ts) + 1, 3):
        plan = rec.plans[k][:, z]
        idx = [s - 1 for s in STEPS if s <= plan.shape[0]]
        real = [ya[k + s, z] - r[z] for s in STEPS if s <= plan.shape[0]]
        print(
            f"{k * ts:5.0f} {ya[k, z] - r[z]:7.1f} {ds[k]:6.2f}   "
            + " ".join(f"{plan[i] - r[z]:6.1f}" for i in idx)
            + "      "
            + " ".join(f"{v:6.1f}" for v in real)
        )


if __name__ == "__main__":
    main()
