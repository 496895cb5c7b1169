"""Where the learned policy's steady error comes from: the NARX-MPC run in shadow beside it.

    python benchmarks/policy_shadow.py --model runs/compare/ident/model.json --policy runs/compare/policy.json

The policy drives paper-sim; at every sample the teacher (NARX-MPC, its history fed the applied
input) is asked what it would do. Prints, over t >= 1200 s, per zone: the mean error, its
standard deviation (offset or oscillation?), the teacher's mean move from the applied input
and the policy's own mean move.
"""

from __future__ import annotations

import argparse

import numpy as np
from threadpoolctl import threadpool_limits

from thermorust.config.controller import ControllerSettings
from thermorust.config.scenario import load_scenario
from thermorust.control.baselines.learned import LearnedPolicyController, MlpPolicy
from thermorust.control.mpc.narx_mpc import NarxMpcController
from thermorust.identification.narx import NarxModel
from thermorust.plant.simulated import simulated_plant


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True)
    ap.add_argument("--policy", required=True)
    ap.add_argument("--duration", type=float, default=2400.0)
    args = ap.parse_args()
    sc = load_scenario("paper-sim")
    learner = LearnedPolicyController(MlpPolicy.load(args.policy))
    teacher = NarxMpcController(NarxModel.load(args.model), ControllerSettings())
    r = sc.reference()
    e_late, t_moves, p_moves = [], [], []
    with threadpool_limits(1, "blas"), simulated_plant(sc) as plant:
        y = plant.zone_temperatures()
        learner.reset(y)
        teacher.reset(y)
        for k in range(int(args.duration / sc.sample_time_s)):
            u_prev = learner.last_input.copy()
            u_teacher = teacher.step(y, r).u
            step = learner.step(y, r)
            teacher.observe_applied(step.u)
            if k * sc.sample_time_s >= 1200.0:
                e_late.append(r - y)
                t_moves.append(u_teacher - u_prev)
                p_moves.append(step.u - u_prev)
            plant.apply(step.u)
            plant.advance(sc.sample_time_s)
            y = plant.zone_temperatures()
    e, tm, pm = np.array(e_late), np.array(t_moves), np.array(p_moves)
    np.set_printoptions(precision=3, suppress=True, linewidth=140)
    print("mean error per zone [C]        ", e.mean(axis=0))
    print("error std per zone [C]         ", e.std(axis=0))
    print("teacher's mean move [W/sample] ", tm.mean(axis=0))
    print("policy's mean move [W/sample]  ", pm.mean(axis=0))


if __name__ == "__main__":
    main()
