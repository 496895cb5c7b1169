"""The time-optimal study on a 2 x 2 bank: its camera map, its sensitivities, and what it can claim."""

from __future__ import annotations

import numpy as np
import pytest

from thermorust.analysis.settling_bound import full_power_settling_bound
from thermorust.analysis.time_optimal import TimeOptimalStudy, camera_weights, noise_free
from thermorust.config.plant import PlantConfig
from thermorust.plant.simulated import SimulatedPlant

SMALL = dict(
    sheet={"length_x_m": 0.5, "width_y_m": 0.2, "nx": 10, "ny": 8},
    heaters={"rows": 2, "cols": 2, "pitch_x_m": 0.25, "pitch_y_m": 0.1},
    zones={"rows": 2, "cols": 2},
)
REF = np.array([150.0, 130.0, 140.0, 120.0])


@pytest.fixture(scope="module")
def study() -> TimeOptimalStudy:
    cfg = PlantConfig.default().replace(**SMALL)
    return TimeOptimalStudy(cfg, REF, hold_s=120.0, tail_s=120.0, check_s=900.0)


def test_camera_weights_are_pixel_shares_and_reproduce_the_camera() -> None:
    plant = SimulatedPlant(noise_free(PlantConfig.default().replace(**SMALL)), seed=1)
    w, c = camera_weights(plant)
    # every ROI lies on the sheet: the shares of each zone's pixels sum to one, no background
    assert np.allclose(w.sum(axis=1), 1.0, atol=1e-9) and np.allclose(c, 0.0, atol=1e-9)
    assert np.all(w >= 0.0)
    rng = np.random.default_rng(3)
    sheet = rng.uniform(20.0, 180.0, (8, 10))
    plant.set_state(sheet, plant.heater_temperatures())
    # the quantised camera is within half a count (0.02 K) of the weighted sheet
    assert np.max(np.abs(plant.zone_temperatures() - (w @ sheet.ravel() + c))) <= 0.02 + 1e-9


def test_pulse_sensitivities_are_causal_nonnegative_and_predict_a_small_change(study: TimeOptimalStudy) -> None:
    n, n_free = 20, 6
    u = np.tile(study.u_ss, (n, 1))
    y, jac = study.sensitivities(u, n_free)
    nz, nh = REF.size, 4
    j4 = jac.reshape(n, nz, n_free, nh)  # [sample k - 1, zone, pulse sample b, heater]
    for b in range(n_free):
        assert np.all(j4[:b, :, b, :] == 0.0)  # a pulse at b shows first in y(b + 1)
        assert np.all(j4[b, :, b, :] > 0.0)  # and heats every zone (every view factor is > 0)
    assert np.all(jac >= -1e-9)  # heat only flows from the heaters: no input cools a zone
    du = np.zeros((n, nh))
    du[2, 1], du[4, 3] = 100.0, -60.0
    y_new, _ = study.simulate(u + du)
    pred = y[1:].ravel() + jac @ du[:n_free].ravel()
    change = np.max(np.abs(y_new[1:] - y[1:]))
    assert change > 0.1 and np.max(np.abs(pred - y_new[1:].ravel())) < 0.05 * change


def test_below_the_full_power_bound_nothing_is_found_and_well_above_a_witness_is(study: TimeOptimalStudy) -> None:
    cfg = PlantConfig.default().replace(**SMALL)
    bound = full_power_settling_bound(cfg, REF, horizon_s=900.0)
    assert bound.bound_s is not None
    early = study.solve(bound.bound_s - 6.0, iterations=4, box_check=False)
    # no input heats faster than full power, so no margin beats the full-power run's
    k_star, _, n_all = study.layout(bound.bound_s - 6.0)
    y_full, _ = study.simulate(np.full((n_all, 4), 500.0))
    assert not early.feasible and early.margin_c <= study.margins(y_full, k_star)[0] < 0.0
    late = study.solve(1.5 * bound.bound_s, iterations=15, box_check=False)
    assert late.feasible and late.powers_w is not None
    # the witness checked on a fresh plant with the noisy camera: settled by t*, no overshoot
    u = np.vstack([late.powers_w, np.tile(study.u_ss, (80, 1))])
    with SimulatedPlant(cfg, seed=0) as plant:
        zones = plant.run_sequence(u, 6.0)
    err = zones - REF
    outside = np.flatnonzero(np.any(np.abs(err) > 10.0, axis=1))
    assert (outside[-1] + 1) * 6.0 <= 1.5 * bound.bound_s
    assert np.max(err) <= study.t_over + 0.01  # 0.3 C, plus the camera's noise on a zone mean
    assert np.all((late.powers_w >= 0.0) & (late.powers_w <= 500.0))


def test_bad_arguments_are_named() -> None:
    cfg = PlantConfig.default().replace(**SMALL)
    with pytest.raises(ValueError, match="t_over_c"):
        TimeOptimalStudy(cfg, REF, t_over_c=-1.0)
    with pytest.raises(ValueError, match="reference_c"):
        TimeOptimalStudy(cfg, REF[:3])
    with pytest.raises(ValueError, match="tstar_s"):
        TimeOptimalStudy(cfg, REF).solve(0.0)
