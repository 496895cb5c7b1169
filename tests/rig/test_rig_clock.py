"""The lab clocks on a fake wall clock: absolute deadlines, and the virtual rig's clock that runs
fast only while the host sleeps on it."""

from __future__ import annotations

import pytest

from thermorust.rig import clock as clock_mod
from thermorust.rig.clock import LabClock, VirtualLabClock


@pytest.fixture
def wall(monkeypatch: pytest.MonkeyPatch) -> list[float]:
    t = [100.0]

    def sleep(s: float) -> None:  # every sleep wakes up 0.2 s late (a loaded machine)
        t[0] += s + 0.2

    monkeypatch.setattr(clock_mod.time, "sleep", sleep)
    return t


def test_lab_clock_scales_all_wall_time_and_keeps_absolute_deadlines(wall: list[float]) -> None:
    c = LabClock(60.0, lambda: wall[0])
    c.start()
    wall[0] += 0.5  # compute: 0.5 wall s = 30 lab s
    assert c.now() == pytest.approx(30.0)
    late = c.sleep_until(36.0)
    assert late == pytest.approx(12.0 - 0.0015 * 60)  # 0.2 s late wake-up, less the spun stretch, x 60
    assert c.sleep_until(42.0) == pytest.approx(47.91 - 42.0)  # already past: no sleep
    late = c.sleep_until(54.0)  # deadlines are absolute: late by the wake-up alone, not by the last one too
    assert c.now() == pytest.approx(54.0 + late) and late == pytest.approx(12.0 - 0.0015 * 60)


def test_virtual_lab_clock_runs_fast_only_while_sleeping_and_stops_at_the_deadline(wall: list[float]) -> None:
    c = VirtualLabClock(60.0, lambda: wall[0])
    c.start()
    wall[0] += 0.5  # compute: 0.5 wall s is 0.5 lab s, as on the real rig
    assert c.now() == pytest.approx(0.5)
    assert c.sleep_until(6.0) == 0.0  # the late wake-up is not lab time: the world stops at the deadline
    assert c.now() == 6.0
    wall[0] += 0.01
    assert c.now() == pytest.approx(6.01)
    e = c.elapsed()
    c.start()  # a restart of the run's time; elapsed() goes on
    assert c.now() == 0.0 and c.elapsed() == e
    c.sleep_until(-1.0)  # a deadline already past: no sleep, no rate change
    wall[0] += 1.0
    assert c.now() == pytest.approx(1.0)
