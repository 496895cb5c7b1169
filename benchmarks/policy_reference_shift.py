"""The learned policy on a plant it does not know, with corrections added at inference: a
reference shift, a faster integral state, a damping term. The policy is run on r' = r + s instead of r, with per zone
s <- s + (Ts / T_s) g_z dz(e_z), where e = r - y is the true error, g_z is the policy's own rest
gate (|e_z| within its integral band, |dy_z| within its rest band; ``learned.rest_weights``) and
dz(e) = sign(e) max(|e| - d, 0) is an optional dead zone d. Its feed-forward and network then see
the shifted map, so the correction acts through the network's own gain (50-200 W/C near rest),
where the policy's integral state z, scaled by the steady-state Jacobian, acts through 2-23 W/C.

    python benchmarks/policy_reference_shift.py --model M --policy P [--perturbed-model M2] 0 240 240:0.2 0:0:16

Each argument is T_s[:d[:k[:kd]]] (T_s = 0: no shift; k: the integral state's gain K_I scaled by
k, default 1; kd: a damping term u <- u - kd J (g * dy) added to the command, J the policy's
feed-forward Jacobian, dy = y(t) - y(t-1) and g its integral band weight per zone, so it acts
within 4 C of the reference only; default 0; "0" is the policy as shipped). Runs the nominal plant and
benchmarks/configs/perturbed_plant.toml and prints the average and maximum error after 1000 s
and the overshoot; with the teachers' figures (the NARX-MPC on the nominal model, and on
--perturbed-model, identified on the perturbed plant) their ratios.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
from pathlib import Path

import numpy as np
import numpy.typing as npt

from thermorust.config.plant import PlantConfig
from thermorust.config.scenario import load_scenario
from thermorust.control.baselines.learned import DY_SCALE, E_SCALE, LearnedPolicyController, MlpPolicy, rest_weights
from thermorust.experiments.closed_loop import run_closed_loop
from thermorust.experiments.compare import compare
from thermorust.identification.narx import NarxModel
from thermorust.plant.simulated import simulated_plant
from thermorust.store.run_store import RunStore

PERTURBED = Path(__file__).parent / "configs" / "perturbed_plant.toml"


class ReferenceShift(LearnedPolicyController):
    """The policy on r + s, s the gated integral of the true error (module docstring)."""

    def __init__(
        self, policy: MlpPolicy, shift_time_s: float, dead_zone_c: float = 0.0, ki_scale: float = 1.0, kd: float = 0.0
    ) -> None:
        self.shift_time_s, self.dead_zone_c, self.kd = shift_time_s, dead_zone_c, kd
        if ki_scale != 1.0:
            assert policy.integral_gain is not None
            policy = dataclasses.replace(policy, integral_gain=policy.integral_gain * ki_scale)
        super().__init__(policy)

    def reset(self, y0: npt.ArrayLike) -> None:
        super().reset(y0)
        self._s = np.zeros(self.n_zones)
        self._gate = np.zeros(self.n_zones)
        self._e = np.zeros(self.n_zones)

    def features(self, y: np.ndarray, reference: np.ndarray) -> np.ndarray:
        r = np.asarray(reference, dtype=np.float64)
        pol = self.policy
        true_x = super().features(y, r)  # the gate on the true error and dy
        dy_band = pol.integral_rest_dy_c or (0.01, 0.03)
        self._gate = rest_weights(true_x, self.n_zones, pol.integral_band_c, dy_band)
        self._e = r - y
        return super().features(y, r + self._s)

    def command(self, features: np.ndarray) -> np.ndarray:
        u = super().command(features)
        if not self.kd:
            return u
        z, pol = self.n_zones, self.policy
        e, dy = features[:z] * E_SCALE, features[2 * z : 3 * z] * DY_SCALE
        inner, outer = pol.integral_band_c
        g = np.clip((outer - np.abs(e)) / (outer - inner), 0.0, 1.0)
        assert pol.feedforward_jacobian is not None  # a position-form policy
        return np.asarray(u - self.kd * (pol.feedforward_jacobian @ (g * dy)))

    def observe_applied(self, y: np.ndarray, u: np.ndarray) -> None:
        if self._x is not None and self.shift_time_s > 0:
            e = self._e
            moved = np.sign(e) * np.maximum(np.abs(e) - self.dead_zone_c, 0.0)
            self._s = self._s + self.sample_time_s / self.shift_time_s * self._gate * moved
        super().observe_applied(y, u)


def run(policy: MlpPolicy, spec: str, config: PlantConfig | None, out: Path) -> dict[str, float]:
    t_s, d, k, kd = ([*spec.split(":"), "", "", ""])[:4]
    scenario = load_scenario("paper-sim")
    ctl = ReferenceShift(policy, float(t_s), float(d or 0.0), float(k or 1.0), float(kd or 0.0))
    with RunStore(out / "runs.sqlite") as store, simulated_plant(scenario, config) as plant:
        return dict(run_closed_loop(plant, ctl, scenario, store).metrics)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True, help="the nominal plant's NARX model (the teacher)")
    ap.add_argument("--perturbed-model", help="a NARX model identified on the perturbed plant (its teacher)")
    ap.add_argument("--policy", required=True)
    ap.add_argument("specs", nargs="+", help="T_s[:dead zone[:K_I scale[:kd]]] per run; 0: as shipped")
    args = ap.parse_args()
    scenario = load_scenario("paper-sim")
    policy = MlpPolicy.load(args.policy)
    perturbed = PlantConfig.from_toml(PERTURBED)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        teachers: dict[str, float | None] = {"nominal": None, "perturbed": None}
        for name, m, cfg in (("nominal", args.model, None), ("perturbed", args.perturbed_model, perturbed)):
            if m is not None:
                res = compare(scenario, NarxModel.load(m), m, out / name, config=cfg, controllers=("narx-mpc",))
                teachers[name] = res.rows[0].metrics["avg_error_after_1000s"]
        print(f"teachers' average error after 1000 s: {teachers}")
        print("T_s[:d] | plant | average error [C] | ratio | maximum error [C] | overshoot [C]")
        for spec in args.specs:
            for name, cfg in (("nominal", None), ("perturbed", perturbed)):
                m = run(policy, spec, cfg, out)
                a, t = m["avg_error_after_1000s"], teachers[name]
                ratio = "-" if t is None else f"{a / t:.2f}x"
                rest = f"{m['max_error_after_1000s']:.3f} | {m['max_overshoot']:.3f}"
                print(f"{spec} | {name} | {a:.4f} | {ratio} | {rest}", flush=True)


if __name__ == "__main__":
    main()
