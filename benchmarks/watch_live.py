"""The live view's three figures (issue 16): page load of a 20000-sample run, update latency after a
stored sample, and the watcher's CPU share while a run goes on.

    python benchmarks/watch_live.py [--samples 20000] [--live 30] [--period 1.0]

Needs Debian's chromium and chromium-driver and selenium. A run of ``--samples`` synthetic samples
(15 zones, first-order responses towards the paper's reference map, 15 heaters) is written
straight into a fresh store, marked running; ``thermorust watch`` serves it as a separate process
on 127.0.0.1; headless Chromium loads the page:

- page load: navigation start to the end of the first draw (charts, sheet map, table), as the page
  records it in ``window.__watch.firstDrawMs``; ``cold`` is a fresh browser profile (nothing
  cached: the page's scripts fetched and compiled for the first time), ``warm`` a reload;
- update latency: the script appends one sample every ``--period`` s (a committed transaction, as
  the runner does) and notes the wall time of each commit; the page notes (``Date.now()``) when it
  shows each sample; latency = shown - committed, over ``--live`` samples;
- CPU share: the watcher process's user + system CPU time (``/proc/PID/stat``) over the live part,
  divided by the wall time, with the page open and polling. The rig stores a sample every 6 s; the
  default period of 1 s is six times as busy.
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from thermorust.store.run_store import RunStore, Sample  # noqa: E402 (after sys.path: tests/ holds the helpers)
from watch_harness import TS, open_chromium, synthetic, synthetic_store, wait_for  # noqa: E402 (as above)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


DRAWN = "return window.__watch && window.__watch.firstDrawMs"
CLI = "import sys; from thermorust.cli import main; sys.exit(main())"


PHASES = ("script", "state", "seriesJson", "charts", "sheet")


Timing = dict[str, float]


def page_load(url: str, repeats: int) -> tuple[list[float], list[float], list[Timing], list[Timing]]:
    """First-draw times (ms after navigation start) of ``repeats`` fresh browsers (cold) and two reloads
    each (warm), and the page's phases (``window.__watch.timing``) of each load."""
    cold: list[float] = []
    warm: list[float] = []
    cold_ph: list[Timing] = []
    warm_ph: list[Timing] = []
    for _ in range(repeats):
        drv = open_chromium()
        try:
            for i in range(3):
                drv.get(url)
                ms = wait_for(lambda d=drv: d.execute_script(DRAWN), 30, "draw")
                (cold if i == 0 else warm).append(float(ms))
                (cold_ph if i == 0 else warm_ph).append(drv.execute_script("return window.__watch.timing"))
        finally:
            drv.quit()
    return cold, warm, cold_ph, warm_ph


def phases(loads: list[Timing]) -> str:
    if not all(loads):
        return "not recorded by this page"
    return ", ".join(f"{p} {statistics.median(t[p] for t in loads):.0f}" for p in PHASES)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--samples", type=int, default=20000)
    ap.add_argument("--live", type=int, default=30, help="samples appended while the page is open")
    ap.add_argument("--period", type=float, default=1.0, help="wall seconds between appended samples")
    ap.add_argument("--repeats", type=int, default=3, help="fresh browsers for the page-load figure")
    ap.add_argument("--screenshot", help="PNG of the page at the end")
    args = ap.parse_args()
    print(f"load average (1 min) at start: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    tmp = Path(tempfile.mkdtemp(prefix="watch-bench-"))
    db = tmp / "runs.sqlite"
    t0 = time.perf_counter()
    run_id = synthetic_store(db, args.samples)
    print(f"store: {args.samples} samples written in {time.perf_counter() - t0:.1f} s ({db})")
    port = free_port()
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1] / "python")}
    watcher = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys; from thermorust.cli import main; sys.exit(main())",
            "watch",
            "--store",
            str(db),
            "--port",
            str(port),
            str(run_id),
        ],
        env=env,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert watcher.stdout is not None
        print(watcher.stdout.readline().strip())
        url = f"http://127.0.0.1:{port}/"
        # the watcher reads the whole run once, at its first request; that is not the page's load
        t0 = time.perf_counter()
        urllib.request.urlopen(url + "api/state", timeout=60).read()
        print(f"watcher's first read of the run's {args.samples} samples: {1000 * (time.perf_counter() - t0):.0f} ms")
        cold, warm, cold_ph, warm_ph = page_load(url, args.repeats)
        print(f"page load, {args.samples} samples: cold {', '.join(f'{v:.0f}' for v in cold)} ms; "
              f"warm {', '.join(f'{v:.0f}' for v in warm)} ms (median {statistics.median(warm):.0f} ms)")  # fmt: skip
        print(f"  phases, median ms after navigation start: cold: {phases(cold_ph)}; warm: {phases(warm_ph)}")

        drv = open_chromium()
        try:
            drv.get(url)
            wait_for(lambda: drv.execute_script(DRAWN), 30, "draw")
            rng = np.random.default_rng(1)
            committed: dict[int, float] = {}
            c0, w0 = cpu_s(watcher.pid), time.monotonic()
            with RunStore(db) as store:
                for i in range(args.live):
                    k = args.samples + i
                    temps, ref, powers = synthetic(np.array([k]), rng)
                    store.append_sample(run_id, Sample(k, k * TS, temps[0], ref[0], powers[0]))
                    committed[k] = time.time() * 1000.0
                    time.sleep(args.period)
            c1, w1 = cpu_s(watcher.pid), time.monotonic()
            last = args.samples + args.live - 1
            wait_for(lambda: drv.execute_script(f"return window.__watch.shownK >= {last}"), 10, "the last sample")
            shown = {int(k): float(v) for k, v in drv.execute_script("return window.__watch.shownAt").items()}
            lat = [shown[k] - committed[k] for k in committed if k in shown]
            missed = [k for k in committed if k not in shown]
            print(
                f"update latency over {len(lat)} samples (every {args.period:g} s): "
                f"median {statistics.median(lat):.0f} ms, max {max(lat):.0f} ms; "
                f"samples never shown on their own: {len(missed)}"
            )
            share = 100.0 * (c1 - c0) / (w1 - w0)
            print(f"watcher CPU: {c1 - c0:.2f} s over {w1 - w0:.1f} s = {share:.2f} % of a core (the page polls 2/s)")
            if args.screenshot:
                drv.save_screenshot(args.screenshot)
                print(f"screenshot: {args.screenshot}")
        finally:
            drv.quit()
    finally:
        watcher.terminate()
        watcher.wait(timeout=10)
    print(f"load average (1 min) at the end: {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
