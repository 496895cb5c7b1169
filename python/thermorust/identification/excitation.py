"""Identification experiment input: the paper's PRBS staircase (section V-A).

Every heater gets its own seeded pseudo-random binary sequence between a lower and an upper
bound. The band [lo, lo + band] starts at [lo_start, lo_start + band] and its lower bound rises
by ``rise_w`` every ``stage_minutes`` up to ``lo_max_w``, stays there a second stage and falls
the same way. Defaults: [0,100] -> [400,500] -> [0,100], ten 200-minute stages at 6 s = 20000
samples. The binary level is redrawn every ``min_hold_s`` (a fair coin, so holds are geometric
multiples of it): long enough that the sheet and heater time constants (~100-300 s) respond,
short enough to keep the spectrum rich.

The staircase never shows a hot sheet with heaters at 0 W (0 W occurs only in the first, cold
stage), so a model fitted on it alone extrapolates at the down-steps. A second, full-range
experiment, ``prbs_staircase(band_w=500, rise_w=0, lo_max_w=0, min_hold_s=120)``, fitted together
with the staircase (``fit_narx([staircase, wide])``) covers that corner.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import numpy.typing as npt


@dataclass(frozen=True)
class StaircaseParams:
    n_heaters: int = 15
    sample_time_s: float = 6.0
    lo_start_w: float = 0.0
    band_w: float = 100.0
    rise_w: float = 100.0
    lo_max_w: float = 400.0
    stage_minutes: float = 200.0
    min_hold_s: float = 60.0
    seed: int = 0
    n_samples: int | None = None  # None: the full staircase; else truncated / last band extended


@dataclass(frozen=True)
class Excitation:
    """Heater powers powers_w[k] (W) applied over [k Ts, (k+1) Ts), and how they were made."""

    powers_w: npt.NDArray[np.float64]
    sample_time_s: float
    seed: int
    params: dict[str, Any]
    kind: str = "prbs_staircase"  # which generator made it (written by to_json)

    @property
    def n_samples(self) -> int:
        return int(self.powers_w.shape[0])

    @property
    def n_heaters(self) -> int:
        return int(self.powers_w.shape[1])

    def to_json(self) -> str:
        return json.dumps({"kind": self.kind, **self.params})


def _check(name: str, value: float, ok: bool, allowed: str) -> None:
    if not ok:
        raise ValueError(f"{name} = {value!r}; allowed: {allowed}")


def stage_lower_bounds(lo_start_w: float, rise_w: float, lo_max_w: float) -> list[float]:
    """Lower bound of each stage: up from lo_start to lo_max, then down again (top held twice)."""
    n_up = int(round((lo_max_w - lo_start_w) / rise_w)) + 1 if rise_w > 0 else 1
    up = [lo_start_w + i * rise_w for i in range(n_up)]
    return up + up[::-1]


def prbs_staircase(
    n_heaters: int = 15,
    *,
    sample_time_s: float = 6.0,
    lo_start_w: float = 0.0,
    band_w: float = 100.0,
    rise_w: float = 100.0,
    lo_max_w: float = 400.0,
    stage_minutes: float = 200.0,
    min_hold_s: float = 60.0,
    seed: int = 0,
    n_samples: int | None = None,
    p_max_w: float = 500.0,
) -> Excitation:
    """The PRBS staircase; see the module docstring. Independent, seeded sequence per heater."""
    _check("n_heaters", n_heaters, isinstance(n_heaters, int) and n_heaters >= 1, "an integer >= 1")
    _check("sample_time_s", sample_time_s, sample_time_s > 0 and math.isfinite(sample_time_s), "> 0")
    _check("band_w", band_w, band_w > 0, "> 0")
    _check("rise_w", rise_w, rise_w >= 0, ">= 0")
    _check("lo_start_w", lo_start_w, lo_start_w >= 0, ">= 0")
    _check("lo_max_w", lo_max_w, lo_max_w >= lo_start_w, f">= lo_start_w = {lo_start_w}")
    _check("lo_max_w + band_w", lo_max_w + band_w, lo_max_w + band_w <= p_max_w, f"<= p_max_w = {p_max_w}")
    _check("stage_minutes", stage_minutes, stage_minutes * 60.0 >= sample_time_s, f">= one sample ({sample_time_s} s)")
    _check("min_hold_s", min_hold_s, min_hold_s >= sample_time_s, f">= sample_time_s = {sample_time_s}")
    if n_samples is not None:
        _check("n_samples", n_samples, isinstance(n_samples, int) and n_samples >= 1, "an integer >= 1 or None")
    stage_len = int(round(stage_minutes * 60.0 / sample_time_s))
    hold = int(round(min_hold_s / sample_time_s))
    los = stage_lower_bounds(lo_start_w, rise_w, lo_max_w)
    lo = np.repeat(np.asarray(los, dtype=np.float64), stage_len)
    n = lo.shape[0] if n_samples is None else n_samples
    if n > lo.shape[0]:
        lo = np.concatenate([lo, np.full(n - lo.shape[0], los[-1])])
    lo = lo[:n]
    rng = np.random.default_rng(seed)
    n_clocks = -(-n // hold)
    bits = rng.integers(0, 2, size=(n_clocks, n_heaters)).astype(np.float64)
    bits = np.repeat(bits, hold, axis=0)[:n]
    powers = lo[:, None] + band_w * bits
    params = asdict(
        StaircaseParams(
            n_heaters, sample_time_s, lo_start_w, band_w, rise_w, lo_max_w, stage_minutes, min_hold_s, seed, n_samples
        )
    )
    return Excitation(powers, float(sample_time_s), int(seed), params)


def random_levels(
    n_heaters: int,
    n_samples: int,
    seed: int,
    *,
    sample_time_s: float = 6.0,
    p_max_w: float = 500.0,
    min_hold_s: float = 30.0,
    max_hold_s: float = 300.0,
    extreme_fraction: float = 0.3,
) -> Excitation:
    """Independent random power levels per heater, held for random times.

    Each heater holds a level for a uniform random time in [min_hold_s, max_hold_s): with
    probability ``extreme_fraction`` the level is 0 or p_max (the moves a servo controller makes
    at start-up), otherwise uniform in [0, p_max]. Unlike the staircase, whose slowly rising band
    ties every heater's power to the sheet temperature, this decorrelates the two and excites the
    large, fast power changes of closed-loop operation (``benchmarks/loop_seeds.py`` compares the
    closed loops of models identified with each).
    """
    _check("n_heaters", n_heaters, isinstance(n_heaters, int) and n_heaters >= 1, "an integer >= 1")
    _check("n_samples", n_samples, isinstance(n_samples, int) and n_samples >= 1, "an integer >= 1")
    _check("sample_time_s", sample_time_s, sample_time_s > 0 and math.isfinite(sample_time_s), "> 0")
    _check("p_max_w", p_max_w, p_max_w > 0 and math.isfinite(p_max_w), "> 0")
    _check("min_hold_s", min_hold_s, min_hold_s >= sample_time_s, f">= sample_time_s = {sample_time_s}")
    _check("max_hold_s", max_hold_s, max_hold_s > min_hold_s, f"> min_hold_s = {min_hold_s}")
    _check("extreme_fraction", extreme_fraction, 0.0 <= extreme_fraction <= 1.0, "within [0, 1]")
    rng = np.random.default_rng(seed)
    lo, hi = int(round(min_hold_s / sample_time_s)), int(round(max_hold_s / sample_time_s))
    u = np.empty((n_samples, n_heaters))
    for h in range(n_heaters):
        k = 0
        while k < n_samples:
            hold = int(rng.integers(lo, hi))
            if rng.random() < extreme_fraction:
                level = float(rng.choice([0.0, p_max_w]))
            else:
                level = float(rng.uniform(0.0, p_max_w))
            u[k : k + hold, h] = level
            k += hold
    params = {
        "n_heaters": n_heaters,
        "n_samples": n_samples,
        "seed": seed,
        "sample_time_s": sample_time_s,
        "p_max_w": p_max_w,
        "min_hold_s": min_hold_s,
        "max_hold_s": max_hold_s,
        "extreme_fraction": extreme_fraction,
    }
    return Excitation(u, float(sample_time_s), int(seed), params, kind="random_levels")


def staircase_for_length(
    n_heaters: int, n_samples: int, seed: int, sample_time_s: float = 6.0, p_max_w: float = 500.0
) -> Any:
    """The paper's PRBS staircase squeezed into ``n_samples``: every band gets its share.

    With 20000 samples this is the paper's experiment (200-minute stages); a shorter experiment
    keeps all ten stages (so the model still sees 0..p_max) with shorter stages. The bands scale
    with the plant's heater limit: [0, p_max/5] up to [4/5 p_max, p_max] (the paper's 100 W at 500 W).
    """
    n_stages = 10  # [0,100] .. [400,500] and back, the top held twice
    stage_minutes = max(n_samples / n_stages * sample_time_s / 60.0, sample_time_s / 60.0)
    band = p_max_w / 5.0
    return prbs_staircase(
        n_heaters,
        sample_time_s=sample_time_s,
        stage_minutes=min(stage_minutes, 200.0),
        seed=seed,
        n_samples=n_samples,
        band_w=band,
        rise_w=band,
        lo_max_w=p_max_w - band,
        p_max_w=p_max_w,
    )


def coverage_levels(
    n_heaters: int,
    n_samples: int,
    seed: int,
    *,
    staircase_fraction: float = 0.5,
    sample_time_s: float = 6.0,
    p_max_w: float = 500.0,
    heatup_s: float = 0.0,
    reheat: bool = True,
    heatup_band_w: float | None = None,
    heatup_hold_s: float = 12.0,
) -> Excitation:
    """The default identification input: the paper's staircase, then random levels, in one experiment.

    The staircase's sustained top bands drive the sheet to the hottest temperatures the heaters
    reach (random levels alone, whose 15 independent heaters rarely sit high together for long,
    stop some 35 C short); the random levels that follow give the large, fast moves of closed-loop
    operation, a hot sheet under cold heaters, and the held-out tail. The share was chosen by the
    measurements in benchmarks/RESULTS.md, "Identification coverage". On the rig, ``p_max_w`` is
    the configured safe maximum, which bounds the covered range.

    ``heatup_s`` > 0 adds the production heat-up regime, which neither part contains (no sample
    has the whole bank at p_max): the experiment opens with every heater at ``p_max_w`` for
    ``heatup_s`` from ambient, cut by the staircase's first, lowest band; with ``reheat`` the
    random-level part opens with a second full-bank segment of the same length, from the sheet
    the staircase's last low band left partly cooled. Both segments replace samples of their part,
    so ``n_samples`` and the held-out tail are unchanged. In a segment each heater is its own
    seeded binary sequence in [p_max - ``heatup_band_w``, p_max] on a ``heatup_hold_s`` clock
    (default band p_max / 5, the staircase's): with every heater equal (band 0) the data would
    fix only the bank's sum there, not each heater's share, which the fault detector tests.
    """
    _check("n_samples", n_samples, isinstance(n_samples, int) and n_samples >= 2, "an integer >= 2")
    _check("staircase_fraction", staircase_fraction, 0.0 < staircase_fraction < 1.0, "within (0, 1)")
    _check("sample_time_s", sample_time_s, sample_time_s > 0 and math.isfinite(sample_time_s), "> 0")
    _check("p_max_w", p_max_w, p_max_w > 0 and math.isfinite(p_max_w), "> 0")
    _check(
        "heatup_s",
        heatup_s,
        heatup_s == 0.0 or (math.isfinite(heatup_s) and heatup_s >= sample_time_s),
        f"0 (off) or a finite time >= sample_time_s = {sample_time_s}",
    )
    _check("reheat", reheat, isinstance(reheat, bool), "True or False")
    band = p_max_w / 5.0 if heatup_band_w is None else float(heatup_band_w)
    _check("heatup_band_w", band, 0.0 <= band <= p_max_w, f"None (p_max_w / 5) or within [0, {p_max_w}]")
    _check(
        "heatup_hold_s",
        heatup_hold_s,
        math.isfinite(heatup_hold_s) and heatup_hold_s >= sample_time_s,
        f">= sample_time_s = {sample_time_s}",
    )
    n_stair = max(int(round(staircase_fraction * n_samples)), 1)
    n_heat = int(round(heatup_s / sample_time_s))
    n_levels = n_samples - n_stair
    # each segment must leave most of its part: at most a quarter of it
    if n_heat > 0:
        _check(
            "heatup_s",
            heatup_s,
            4 * n_heat <= n_stair and (not reheat or 4 * n_heat <= n_levels),
            f"at most a quarter of each part it opens ({n_stair} and {n_levels} samples of {sample_time_s} s)",
        )
    n_reheat = n_heat if reheat else 0
    stair = staircase_for_length(n_heaters, n_stair - n_heat, seed, sample_time_s, p_max_w)
    levels = random_levels(n_heaters, n_levels - n_reheat, seed, sample_time_s=sample_time_s, p_max_w=p_max_w)
    params: dict[str, Any] = {
        "n_heaters": n_heaters,
        "n_samples": n_samples,
        "seed": seed,
        "sample_time_s": sample_time_s,
        "p_max_w": p_max_w,
        "staircase_fraction": staircase_fraction,
        "staircase": stair.params,
        "random_levels": levels.params,
    }
    if n_heat > 0:  # written only when on, so that models made without it keep their exact params
        params.update(heatup_s=float(heatup_s), reheat=reheat, heatup_band_w=band, heatup_hold_s=float(heatup_hold_s))
    # its own stream (seed + 1 offset), so that the staircase and the random levels keep their draws
    rng = np.random.default_rng([seed, 1])
    hold = int(round(heatup_hold_s / sample_time_s))
    segments = []
    for _ in range(2 if n_reheat else 1):
        bits = rng.integers(0, 2, size=(-(-n_heat // hold), n_heaters)).astype(np.float64)
        segments.append(float(p_max_w) - band * np.repeat(bits, hold, axis=0)[:n_heat])
    first, second = segments[0], (segments[1] if n_reheat else np.empty((0, n_heaters)))
    powers = np.concatenate([first, stair.powers_w, second, levels.powers_w])
    return Excitation(powers, float(sample_time_s), int(seed), params, kind="coverage")
