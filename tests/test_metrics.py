"""Metrics on hand-made signals whose answers are known in closed form."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from thermorust.analysis.metrics import METRIC_KEYS, compute_metrics, read_metrics, settling_time, write_metrics


def test_settling_time_is_first_time_after_which_all_zones_stay_in_band() -> None:
    t = np.arange(11, dtype=float) * 6.0
    err = np.zeros((11, 2))
    err[:4, 0] = 20.0  # zone 1 enters the band at sample 4 ...
    err[6, 1] = -10.5  # ... but zone 2 leaves it once at sample 6
    assert settling_time(t, err, 10.0) == 42.0
    err[6, 1] = -10.0  # the band is closed: exactly 10 C is inside
    assert settling_time(t, err, 10.0) == 24.0
    assert settling_time(t, np.zeros((11, 2))) == 0.0
    err[-1, 0] = 11.0  # outside at the end: never settled
    assert settling_time(t, err) is None


def _percentile_by_hand(values: list[float], q: float) -> float:
    """Hyndman & Fan definition 7 (linear interpolation between order statistics, the default of
    R, Excel PERCENTILE.INC and NumPy): 1-based position h = (n - 1) q / 100 + 1 in the sorted
    values, x_floor(h) + (h - floor(h)) (x_floor(h)+1 - x_floor(h))."""
    x = sorted(values)
    h = (len(x) - 1) * q / 100.0 + 1.0
    lo = int(h)  # floor: h >= 1
    if lo >= len(x):
        return x[-1]
    return x[lo - 1] + (h - lo) * (x[lo] - x[lo - 1])


def test_percentile_by_hand_on_hand_checked_values() -> None:
    # [1, 2, 3, 4, 5, 100]: p50 at h = 3.5 -> 3 + 0.5 (4 - 3) = 3.5; p99 at h = 5.95 -> 5 + 0.95 (100 - 5)
    assert _percentile_by_hand([5, 1, 100, 3, 2, 4], 50) == 3.5
    assert _percentile_by_hand([5, 1, 100, 3, 2, 4], 99) == pytest.approx(95.25)
    assert _percentile_by_hand([7.0], 99) == 7.0 and _percentile_by_hand([1.0, 3.0], 100) == 3.0


def test_errors_after_1000s_overshoot_and_steps() -> None:
    t = np.array([0.0, 500.0, 994.0, 1000.0, 1006.0, 1500.0])
    r = np.array([100.0, 50.0])
    y = np.array(
        [
            [21.0, 21.0],
            [103.0, 40.0],  # overshoot 3 in zone 1 before 1000 s counts
            [100.0, 80.0],  # 30 above in zone 2 at 994 s: the largest overshoot, not in the late set
            [99.0, 50.5],  # |e| = 1, 0.5
            [100.0, 48.0],  # 0, 2
            [101.5, 50.0],  # 1.5, 0
        ]
    )
    step = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 100.0]) * 1e-3
    fb = np.array([0, 0, 1, 0, 1, 0])
    m = compute_metrics(t, y, r, step, fb)
    assert m["avg_error_after_1000s"] == pytest.approx((1 + 0.5 + 0 + 2 + 1.5 + 0) / 6)
    assert m["max_error_after_1000s"] == pytest.approx(2.0)
    assert m["max_overshoot"] == pytest.approx(30.0)
    assert m["settling_time_s"] == 1000.0
    # 1, 2, 3, 4, 5, 100 ms: mean 115 / 6; p50 and p99 by definition 7 of Hyndman & Fan (see
    # _percentile_by_hand): h = 3.5 -> 3 + 0.5 (4 - 3) = 3.5, h = 5.95 -> 5 + 0.95 (100 - 5) = 95.25
    assert m["step_ms_mean"] == pytest.approx(115.0 / 6)
    assert m["step_ms_p50"] == pytest.approx(3.5)
    assert m["step_ms_p99"] == pytest.approx(95.25)
    assert m["fallback_steps"] == 2
    assert set(METRIC_KEYS) <= set(m)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(1e-4, 1.0, allow_nan=False), min_size=1, max_size=40))
def test_step_statistics_follow_their_definitions(step_s: list[float]) -> None:
    n = len(step_s)
    m = compute_metrics(np.arange(n) * 6.0, np.zeros((n, 1)), [0.0], step_s, np.zeros(n))
    ms = [s * 1e3 for s in step_s]
    assert m["step_ms_mean"] == pytest.approx(sum(ms) / n, rel=1e-12)
    assert m["step_ms_p50"] == pytest.approx(_percentile_by_hand(ms, 50), rel=1e-12)
    assert m["step_ms_p99"] == pytest.approx(_percentile_by_hand(ms, 99), rel=1e-12)


def test_time_varying_reference_and_undefined_metrics() -> None:
    t = np.array([0.0, 6.0, 12.0])
    y = np.array([[20.0], [30.0], [40.0]])
    r = np.array([[25.0], [25.0], [45.0]])
    m = compute_metrics(t, y, r)
    assert m["max_overshoot"] == pytest.approx(5.0)
    assert m["avg_error_after_1000s"] is None and m["max_error_after_1000s"] is None
    assert m["step_ms_mean"] is None and m["fallback_steps"] == 0
    assert m["settling_time_s"] == 0.0


def test_bad_shapes_are_rejected_with_names() -> None:
    with pytest.raises(ValueError, match="reference_c"):
        compute_metrics([0.0, 1.0], np.zeros((2, 3)), np.zeros(2))
    with pytest.raises(ValueError, match="temperatures_c"):
        compute_metrics([0.0, 1.0], np.zeros((3, 3)), np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        compute_metrics([0.0, 1.0], np.array([[np.nan], [1.0]]), np.zeros(1))


@settings(max_examples=60, deadline=None)
@given(
    arrays(np.float64, st.tuples(st.integers(1, 30), st.integers(1, 4)), elements=st.floats(-25, 25, allow_nan=False))
)
def test_settling_time_definition_holds(err: np.ndarray) -> None:
    t = np.arange(err.shape[0]) * 6.0
    ts = settling_time(t, err, 10.0)
    inside = np.all(np.abs(err) <= 10.0, axis=1)
    if ts is None:
        assert not inside[-1]
    else:
        k = int(ts / 6.0)
        assert np.all(inside[k:])
        assert k == 0 or not inside[k - 1]


def test_metrics_json_roundtrip_keeps_key_order(tmp_path) -> None:
    m = compute_metrics([0.0, 1000.0], np.array([[10.0], [11.0]]), [12.0], [0.001, 0.002], [0, 0])
    m["run_id"] = 3
    p = write_metrics(m, tmp_path / "metrics.json")
    back = read_metrics(p)
    assert list(back)[: len(METRIC_KEYS)] == list(METRIC_KEYS)
    assert back == json.loads(json.dumps(m))
    with pytest.raises(ValueError, match="not finite"):
        write_metrics({"max_overshoot": float("nan")}, tmp_path / "bad.json")


def test_after_1000s_has_one_definition_for_metrics_and_figures() -> None:
    from thermorust.analysis.metrics import late_mask

    t = np.array([994.0, 999.9999999, 1000.0, 1006.0])  # a summed 6 s clock may land a hair low
    assert late_mask(t).tolist() == [False, True, True, True]
    y = np.array([[90.0], [99.0], [99.0], [99.0]])
    m = compute_metrics(t, y, np.array([100.0]))
    assert m["avg_error_after_1000s"] == 1.0 and m["max_error_after_1000s"] == 1.0
