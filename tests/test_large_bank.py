"""The large-bank controller preset and the per-zone Kalman filter (issue 15)."""

from __future__ import annotations

import numpy as np
import pytest

from thermorust.config.controller import LARGE_BANK_ZONES, ControllerSettings, large_bank_overrides
from thermorust.control.estimation import OutputKalman


def test_the_per_zone_filter_is_the_full_filter_on_a_model_without_coupling() -> None:
    # with diagonal A_k, Q and R the full filter's cross-zone covariances stay zero, so dropping
    # them changes nothing: the two must agree to rounding, with and without a measurement
    rng = np.random.default_rng(3)
    z, na = 6, 2
    jac = [np.diag(1.5 + 0.1 * rng.random(z)), np.diag(-0.6 + 0.05 * rng.random(z))]
    sigma = 0.01 + 0.01 * rng.random(z)
    full = OutputKalman(z, na, sigma, 2e-3, 7e-3)
    zone = OutputKalman(z, na, sigma, 2e-3, 7e-3, decoupled=True)
    y0 = 100.0 + rng.random((na, z))
    full.reset(y0)
    zone.reset(y0)
    for k in range(25):
        f = 100.0 + rng.random(z)
        y = None if k in (4, 5) else 100.0 + rng.random(z)
        np.testing.assert_allclose(zone.update(f, jac, y), full.update(f, jac, y), atol=1e-11)
        np.testing.assert_allclose(zone.d, full.d, atol=1e-11)
    # zone 0's gain on its own T equals the full gain's diagonal entry
    assert zone.gain[0, 0] == pytest.approx(full.gain[0, 0], rel=1e-9)


def test_the_preset_applies_from_the_large_bank_size_and_can_be_overridden() -> None:
    assert large_bank_overrides(LARGE_BANK_ZONES - 1) == {}
    preset = large_bank_overrides(240)
    s = ControllerSettings().with_overrides(preset)
    assert (s.kalman_decoupled, s.fault_detection, s.kalman_disturbance_c) == (True, False, 2e-3)
    assert s.np == ControllerSettings().np  # the shipped horizon
    assert ControllerSettings().with_overrides({**preset, "fault_detection": True}).fault_detection
    with pytest.raises(ValueError, match="n_zones"):
        large_bank_overrides(0)
