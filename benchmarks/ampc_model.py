"""The AMPC's lumped physics model against the simulator, and the cost of one discretization.

    python benchmarks/ampc_model.py

Prints: the lumped steady state (powers, heater temperatures) against the Rust steady-state
solver on the paper map; a 900 s open-loop heat-up against the simulator's camera zones; the
one-step linearized prediction against the nonlinear model; and the time of one
linearize + discretize, with BLAS limited to one thread and with its default threads.
"""

from __future__ import annotations

import os
import time

import numpy as np
from threadpoolctl import threadpool_limits

from thermorust.config.plant import PAPER_SIM_REFERENCE_C, PlantConfig
from thermorust.control.mpc.physics_model import KELVIN, ZoneLumpedModel
from thermorust.plant.simulated import SimulatedPlant, steady_state


def _time_discretize(m: ZoneLumpedModel, x: np.ndarray, u: np.ndarray, n: int = 300) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        m.discretize(x, u, 6.0)
    return (time.perf_counter() - t0) / n * 1e3


def main() -> None:
    cfg = PlantConfig.default()
    m = ZoneLumpedModel(cfg)
    ref = np.array(PAPER_SIM_REFERENCE_C)
    sim, mod = steady_state(cfg, ref), m.steady_state(ref)
    print(
        f"steady state: max |dP| {np.abs(mod['powers_w'] - sim['powers_w']).max():.2f} W, "
        f"max |dtheta| {np.abs(mod['heater_c'] - sim['heater_c']).max():.2f} C"
    )
    p = np.full((150, 15), 300.0)
    p[:, ::2] = 150.0
    y = SimulatedPlant(cfg, seed=0).run_sequence(p, 6.0)
    xm = m.simulate(np.full(30, 21.0 + KELVIN), p, 6.0)[:, :15] - KELVIN
    print(f"open-loop 900 s heat-up: max |model - simulator camera| {np.abs(xm - y).max():.3f} C")
    x = np.concatenate([np.full(15, 100.0), np.full(15, 300.0)]) + KELVIN
    d = m.discretize(x, p[0], 6.0)
    nl = m.simulate(x, p[:2], 6.0, substeps=60)[1]
    print(f"one-step linearized vs nonlinear: {np.abs(d.A @ x + d.B @ p[0] + d.e - nl).max() * 1e3:.3f} mK")
    print(f"linearize + discretize, default BLAS threads: {_time_discretize(m, x, p[0]):.3f} ms")
    with threadpool_limits(1, "blas"):
        print(f"linearize + discretize, one BLAS thread:      {_time_discretize(m, x, p[0]):.3f} ms")
    print(f"load average {os.getloadavg()}")


if __name__ == "__main__":
    main()
