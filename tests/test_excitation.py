"""PRBS staircase: schedule, binary levels, hold time, seeding, parameter errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from thermorust.identification.excitation import coverage_levels, prbs_staircase, random_levels, stage_lower_bounds


def test_default_is_the_papers_experiment() -> None:
    ex = prbs_staircase()
    assert ex.powers_w.shape == (20000, 15)
    assert ex.sample_time_s == 6.0
    stage = 2000  # 200 minutes at 6 s
    expected_lo = [0, 100, 200, 300, 400, 400, 300, 200, 100, 0]
    for i, lo in enumerate(expected_lo):
        block = ex.powers_w[i * stage : (i + 1) * stage]
        assert set(np.unique(block)) == {lo, lo + 100.0}, f"stage {i}"
    assert ex.powers_w.min() == 0.0 and ex.powers_w.max() == 500.0


def test_levels_change_only_on_the_hold_clock_and_heaters_are_independent() -> None:
    ex = prbs_staircase(4, min_hold_s=60.0, stage_minutes=100.0, seed=5)
    u = ex.powers_w
    stage = 1000
    lo = np.repeat(np.array(stage_lower_bounds(0, 100, 400)), stage)
    b = (u - lo[:, None]) / 100.0
    assert set(np.unique(b)) == {0.0, 1.0}
    changes = np.nonzero(np.any(np.diff(b, axis=0) != 0, axis=1))[0] + 1
    assert np.all(changes % 10 == 0), "binary level may only switch every min_hold (10 samples)"
    # independent, roughly fair coins: each heater on about half of the time, pairs uncorrelated
    assert np.all(np.abs(b.mean(axis=0) - 0.5) < 0.06)
    c = np.corrcoef(b.T)
    assert np.max(np.abs(c - np.eye(4))) < 0.15


def test_seeded_and_reproducible() -> None:
    a = prbs_staircase(3, seed=1, n_samples=500)
    b = prbs_staircase(3, seed=1, n_samples=500)
    c = prbs_staircase(3, seed=2, n_samples=500)
    assert np.array_equal(a.powers_w, b.powers_w)
    assert not np.array_equal(a.powers_w, c.powers_w)
    assert json.loads(a.to_json())["seed"] == 1


def test_n_samples_truncates_or_extends_the_last_band() -> None:
    short = prbs_staircase(2, n_samples=100)
    assert short.powers_w.shape == (100, 2) and short.powers_w.max() <= 100.0
    long = prbs_staircase(2, n_samples=21000)
    assert set(np.unique(long.powers_w[20000:])) <= {0.0, 100.0}


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"n_heaters": 0}, "n_heaters"),
        ({"sample_time_s": -1.0}, "sample_time_s"),
        ({"band_w": 0.0}, "band_w"),
        ({"lo_max_w": 450.0}, "lo_max_w + band_w"),
        ({"min_hold_s": 1.0}, "min_hold_s"),
        ({"n_samples": 0}, "n_samples"),
    ],
)
def test_bad_parameters_are_named(kwargs: dict, name: str) -> None:
    with pytest.raises(ValueError, match=name.replace("+", r"\+")):
        prbs_staircase(**kwargs)


@settings(max_examples=25, deadline=None)
@given(
    lo_start=st.sampled_from([0.0, 50.0, 100.0]),
    band=st.sampled_from([50.0, 100.0]),
    rise=st.sampled_from([50.0, 100.0]),
    hold=st.integers(1, 20),
    seed=st.integers(0, 2**32 - 1),
)
def test_powers_stay_within_the_stage_band(lo_start: float, band: float, rise: float, hold: int, seed: int) -> None:
    lo_max = 300.0
    ex = prbs_staircase(
        3,
        lo_start_w=lo_start,
        band_w=band,
        rise_w=rise,
        lo_max_w=lo_max,
        stage_minutes=5.0,
        min_hold_s=6.0 * hold,
        seed=seed,
    )
    los = stage_lower_bounds(lo_start, rise, lo_max)
    lo = np.repeat(np.asarray(los), 50)
    assert ex.powers_w.shape == (lo.shape[0], 3)
    off = ex.powers_w - lo[:, None]
    assert np.all((off == 0.0) | (off == band))
    assert ex.powers_w.min() >= 0.0 and ex.powers_w.max() <= 500.0


def test_full_range_companion_experiment() -> None:
    ex = prbs_staircase(15, band_w=500.0, rise_w=0.0, lo_max_w=0.0, min_hold_s=120.0, seed=3, n_samples=3000)
    assert set(np.unique(ex.powers_w)) == {0.0, 500.0}
    assert ex.powers_w.shape == (3000, 15)


def test_coverage_heatup_segments_replace_samples_of_their_part() -> None:
    n, h, ts = 1200, 3, 6.0
    plain = coverage_levels(h, n, 4)
    ex = coverage_levels(h, n, 4, heatup_s=60.0, heatup_band_w=0.0)
    assert ex.powers_w.shape == plain.powers_w.shape == (n, h)
    assert "heatup_s" not in plain.params  # off: the params (and the model files) are as before
    assert ex.params["heatup_s"] == 60.0 and ex.params["reheat"] is True
    k = int(60.0 / ts)  # 10 samples: every heater at p_max from ambient, then the staircase's lowest band
    assert np.all(ex.powers_w[:k] == 500.0)
    assert ex.powers_w[k].max() <= 100.0
    # the second segment opens the random levels (second half), then the random levels of the same seed
    assert np.all(ex.powers_w[n // 2 : n // 2 + k] == 500.0)
    rest = random_levels(h, n // 2 - k, 4)
    np.testing.assert_array_equal(ex.powers_w[n // 2 + k :], rest.powers_w)
    assert ex.params["random_levels"]["n_samples"] == n // 2 - k
    # without reheat only the first segment; the random levels are those of the plain experiment
    once = coverage_levels(h, n, 4, heatup_s=60.0, heatup_band_w=0.0, reheat=False)
    np.testing.assert_array_equal(once.powers_w[n // 2 :], plain.powers_w[n // 2 :])
    assert json.loads(ex.to_json())["heatup_s"] == 60.0


def test_coverage_heatup_default_band_dithers_each_heater_below_p_max() -> None:
    h, k = 15, 40  # 240 s at 6 s
    ex = coverage_levels(h, 2000, 1, heatup_s=240.0)  # band p_max / 5, clock 12 s
    seg = ex.powers_w[:k]
    assert set(np.unique(seg)) == {400.0, 500.0}
    assert np.all(seg[0::2] == seg[1::2]), "levels may only switch every 2 samples"
    # each heater its own sequence: no two heaters' columns equal over the segment
    cols = {tuple(seg[:, j]) for j in range(h)}
    assert len(cols) == h
    assert ex.params["heatup_band_w"] == 100.0 and ex.params["heatup_hold_s"] == 12.0


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"heatup_s": -6.0}, "heatup_s"),
        ({"heatup_s": 3.0}, "heatup_s"),
        ({"heatup_s": float("nan")}, "heatup_s"),
        ({"heatup_s": float("inf")}, "heatup_s"),
        ({"heatup_s": 6.0 * 151}, "heatup_s"),  # 151 samples > a quarter of a 600-sample part
        ({"heatup_s": 60.0, "heatup_band_w": 600.0}, "heatup_band_w"),
        ({"heatup_s": 60.0, "heatup_band_w": -1.0}, "heatup_band_w"),
        ({"heatup_s": 60.0, "heatup_hold_s": 1.0}, "heatup_hold_s"),
    ],
)
def test_coverage_heatup_bad_values_are_named(kwargs: dict, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        coverage_levels(3, 1200, 0, **kwargs)


def test_cli_heatup_errors_are_one_line_user_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from thermorust.cli.app import main

    out = str(tmp_path / "m")
    assert main(["identify", "--samples", "200", "--heatup-s", "-5", "--out", out]) == 2
    assert "heatup_s = -5.0" in capsys.readouterr().err
    assert main(["identify", "--samples", "200", "--heatup-s", "60", "--excitation", "staircase", "--out", out]) == 2
    assert "only with coverage" in capsys.readouterr().err
