"""Sweep heaters.area_factor and report whether the paper's simulator reference map is
reachable in steady state, and with how much headroom on the busiest heater.

Run (after `pip install -e .`): python crates/sheet_sim/tools/calibrate_area_factor.py
The default 1.4 is the round value above the 15 % headroom line (see tests/test_sim_physics.py).
"""
import numpy as np

from thermorust.config.plant import PAPER_SIM_REFERENCE_C, PlantConfig
from thermorust.plant.simulated import steady_state

base = PlantConfig.default()
print(f"{'area_factor':>11s} {'busiest [W]':>11s} {'least [W]':>10s} {'headroom':>9s}  reachable")
for af in np.round(np.arange(1.0, 1.61, 0.05), 2):
    cfg = base.replace(heaters={"area_factor": float(af)})
    p = steady_state(cfg, PAPER_SIM_REFERENCE_C)["powers_w"]
    ok = p.min() >= 0 and p.max() <= cfg.heaters.p_max_w
    print(f"{af:11.2f} {p.max():11.1f} {p.min():10.1f} {100 * (1 - p.max() / cfg.heaters.p_max_w):8.1f}%  {ok}")
