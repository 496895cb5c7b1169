"""Lab clock deadline jitter at real time (1x): sample k is due at k * period on a LabClock; each
wait sleeps to its absolute deadline, as RigPlant.advance does. Prints the wake-up lateness
(median, p99, max), the overruns (a wait that starts past its deadline) and the drift of the
last deadline, with the machine's load average (``os.getloadavg()``) at the start and the end.
Goal: p99 <= 20 ms over 5 minutes.

usage: PYTHONPATH=python python benchmarks/rig_clock.py [--minutes 5] [--period 0.1] [--work-ms 2]
``--work-ms`` busy work per sample (the controller's compute) before the wait.
"""

from __future__ import annotations

import argparse
import logging
import os
import statistics
import time

from thermorust.rig.clock import LabClock


def load() -> str:
    return "/".join(f"{x:.2f}" for x in os.getloadavg())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=5.0)
    ap.add_argument("--period", type=float, default=0.1, help="sample period, s (the rig: 6 s; shorter: more samples)")
    ap.add_argument("--work-ms", type=float, default=2.0)
    a = ap.parse_args()
    if not a.minutes > 0 or not a.period > 0 or a.work_ms < 0:
        raise SystemExit("--minutes and --period must be > 0, --work-ms >= 0")
    logging.getLogger("thermorust.rig.clock").setLevel(logging.ERROR)  # overruns are counted below
    n = int(a.minutes * 60 / a.period)
    clock = LabClock(1.0)
    l0 = load()
    clock.start()
    for k in range(1, n + 1):
        t_end = time.perf_counter() + a.work_ms / 1e3
        while time.perf_counter() < t_end:  # compute, spun (not slept)
            pass
        deadline = k * a.period
        clock.check_start(deadline, a.period, None)
        clock.sleep_until(deadline)
    drift = clock.now() - n * a.period
    late = sorted(clock.stats.lateness_s)
    p99 = late[min(len(late) - 1, int(0.99 * len(late)))]
    print(
        f"{n} deadlines every {a.period:g} s over {a.minutes:g} min at 1x ({a.work_ms:g} ms work each); "
        f"load {l0} -> {load()}"
    )
    print(
        f"lateness median {1e3 * statistics.median(late):.3f} ms, p99 {1e3 * p99:.3f} ms, max {1e3 * late[-1]:.3f} ms; "
        f"overruns {clock.stats.overruns} (worst {1e3 * clock.stats.worst_overrun_s:.3f} ms); "
        f"time at the end minus the last deadline {1e3 * drift:.3f} ms"
    )


if __name__ == "__main__":
    main()
