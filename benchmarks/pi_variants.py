"""Decentralized PI on paper-sim: the anti-windup variants side by side, with the same SIMC gains.

    python benchmarks/pi_variants.py

Tunes once by the documented rule (step test + FOPDT + SIMC, docs/baselines.md), then runs the
closed loop with clamping + integral band (the default), clamping alone and back-calculation
alone, and prints the paper's metrics of each and the fitted FOPDT parameters per zone.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from thermorust.config.scenario import load_scenario
from thermorust.control.baselines.pi import PiController, steady_state_feedforward, tune_pi
from thermorust.experiments.closed_loop import run_closed_loop
from thermorust.plant.simulated import simulated_plant
from thermorust.store.run_store import RunStore


def main() -> None:
    scenario = load_scenario("paper-sim")
    ref = scenario.reference()
    with simulated_plant(scenario) as plant:
        tuning = tune_pi(plant, ref, steady_state_feedforward(plant.config)(ref))
    print("zone  K [C/W]  tau [s]  theta [s]  Kp [W/C]  Ti [s]")
    for z, (f, kp, ti) in enumerate(zip(tuning.fits, tuning.gains.kp_w_per_c, tuning.gains.ti_s, strict=True)):
        print(f"{z + 1:4d}  {f.gain_c_per_w:7.3f}  {f.tau_s:7.1f}  {f.dead_time_s:9.1f}  {kp:8.2f}  {ti:6.1f}")
    variants = {
        "clamping + 10 C integral band (default)": {"anti_windup": "clamping", "integral_band_c": 10.0},
        "clamping, no band": {"anti_windup": "clamping", "integral_band_c": None},
        "back-calculation, no band": {"anti_windup": "back-calculation", "integral_band_c": None},
    }
    with tempfile.TemporaryDirectory() as tmp, RunStore(Path(tmp) / "runs.sqlite") as store:
        for name, kw in variants.items():
            plant = simulated_plant(scenario)
            pi = PiController.for_plant(plant, tuning.gains, tuning=tuning, reference_c=ref, **kw)  # type: ignore[arg-type]
            m = run_closed_loop(plant, pi, scenario, store).metrics
            print(
                f"{name:42s} avg {m['avg_error_after_1000s']:.3f}  max {m['max_error_after_1000s']:.3f}  "
                f"overshoot {m['max_overshoot']:.2f}  settling {m['settling_time_s']}"
            )


if __name__ == "__main__":
    main()
