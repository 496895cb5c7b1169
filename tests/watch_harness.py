"""Live-view test harness: a cheap controller, a plant paced to wall time, and headless Chromium.

A plain module (imported by the tests/test_watch_*.py modules, not collected). The controller is a
proportional-integral law, not the NARX-MPC: the live view is about what the store holds while a
loop runs, and the PI needs no fitted model. :class:`PacedPlant` makes the simulator take a fixed
wall time per sample so a browser can watch samples arrive.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from thermorust.config.plant import PlantConfig
from thermorust.control.protocol import ControlStep
from thermorust.plant.protocol import Capability
from thermorust.store.run_store import RunStore
from thermorust.store.signals import SignalSpec

CHROMIUM_PACKAGES = "chromium chromium-driver"


REF = [165.5, 130.3, 118.2, 167.5, 127.6, 117, 165.4, 125.5, 114.8, 166.9, 129.8, 117.1, 167, 136.3, 119.7]
TS = 6.0


def synthetic(k: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = k[:, None] * TS
    ref = np.broadcast_to(np.asarray(REF), (k.size, 15))
    temps = 21 + (ref - 21) * (1 - np.exp(-t / 300.0)) + rng.normal(0, 0.3, (k.size, 15))
    powers = np.clip(250 + 200 * np.sin(t / 900.0 + np.arange(15)) + rng.normal(0, 20, (k.size, 15)), 0, 500)
    return temps, ref, powers


def synthetic_store(path: Path, n: int) -> int:
    """A store with one running run of ``n`` synthetic samples (15 zones and heaters, the nominal
    zone grid), written in one transaction (fast); returns the run id."""
    with RunStore(path) as store:
        run_id = store.create_run(
            scenario={"name": "bench-live", "duration_s": (n + 10000) * TS, "sample_time_s": TS},
            plant_config=PlantConfig.default().to_dict(),  # the nominal zone grid
            controller={"kind": "benchmark writer"},
            n_zones=15,
            n_heaters=15,
            sample_time_s=TS,
            plant_kind="synthetic",
        )
        k = np.arange(n)
        temps, ref, powers = synthetic(k, np.random.default_rng(0))
        rows = [
            (run_id, int(i), float(i * TS), json.dumps(temps[i].tolist()), json.dumps(ref[i].tolist()),
             json.dumps(powers[i].tolist()), "ok", 0.0, 0, "{}")
            for i in range(n)
        ]  # fmt: skip
        # one transaction for the fixture; the live part below writes one committed sample at a time
        with store.db:
            store.db.execute("BEGIN")
            store.db.executemany("INSERT INTO samples VALUES (?,?,?,?,?,?,?,?,?,?)", rows)
        return run_id


class PIController:
    """u_z = clip(ff + kp (r - y) + ki sum(r - y) Ts, 0, p_max) for heater z over zone z."""

    def __init__(self, n: int, p_max_w: float, kp: float = 40.0, ki: float = 0.15, ff: float = 150.0) -> None:
        self.n, self._p_max, self.kp, self.ki, self.ff = n, float(p_max_w), kp, ki, ff
        self._i = np.zeros(n)

    n_zones = property(lambda self: self.n)
    n_heaters = property(lambda self: self.n)
    sample_time_s = None
    p_max_w = property(lambda self: self._p_max)
    requires: frozenset[Capability] = frozenset()

    @property
    def signals(self) -> Mapping[str, SignalSpec]:
        return {"integral_w": SignalSpec(size="zones", unit="W", description="integral term")}

    def reset(self, y0: Any) -> None:
        self._i = np.zeros(self.n)

    def step(self, y: Any, reference: Any) -> ControlStep:
        e = np.asarray(reference) - np.asarray(y)
        self._i = np.clip(self._i + self.ki * e * 6.0, -self._p_max, self._p_max)
        u = np.clip(self.ff + self.kp * e + self._i, 0.0, self._p_max)
        return ControlStep(u=u, signals={"integral_w": self._i.copy()})

    def describe(self) -> dict[str, Any]:
        return {"kind": "test PI", "kp": self.kp, "ki": self.ki, "ff": self.ff}


class PacedPlant:
    """Delegates to a plant; each ``advance`` also waits ``wall_s_per_sample`` of wall time per Ts,
    and every command applied is recorded (the stop must end with all heaters at 0 W)."""

    def __init__(self, inner: Any, wall_s_per_sample: float, ts: float = 6.0) -> None:
        self._inner, self._pace, self._ts = inner, wall_s_per_sample, ts
        self.applied: list[np.ndarray] = []
        self.closed = False

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)

    def apply(self, powers_w: Any) -> None:
        self.applied.append(np.asarray(powers_w, dtype=np.float64).copy())
        self._inner.apply(powers_w)

    def advance(self, seconds: float) -> None:
        time.sleep(self._pace * seconds / self._ts)
        self._inner.advance(seconds)

    def close(self) -> None:
        self.closed = True
        self._inner.close()

    def __enter__(self) -> PacedPlant:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _require_browser() -> bool:
    return os.environ.get("THERMORUST_REQUIRE_BROWSER", "") not in ("", "0")


def chromium_paths() -> tuple[str, str]:
    """Debian's chromium and chromedriver, or skip (fail with THERMORUST_REQUIRE_BROWSER=1, as .ci/run sets)."""
    missing = []
    try:
        import selenium  # noqa: F401 (only whether it is installed)
    except ImportError:
        missing.append("selenium (pip install 'thermorust[test]')")
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    driver = shutil.which("chromedriver")
    if browser is None or driver is None:
        missing.append(f"chromium and chromedriver (apt-get install {CHROMIUM_PACKAGES})")
    if missing:
        msg = "browser tests need " + " and ".join(missing)
        if _require_browser():
            pytest.fail(msg + " (THERMORUST_REQUIRE_BROWSER is set)")
        pytest.skip(msg)
    assert browser is not None and driver is not None
    return browser, driver


def open_chromium(width: int = 1500, height: int = 1150) -> Any:
    """Headless Chromium through Selenium and the system chromedriver (no driver or browser download)."""
    browser, driver = chromium_paths()
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = browser
    for arg in (
        "--headless=new",
        "--no-sandbox",  # root in a container
        "--disable-dev-shm-usage",
        "--disable-gpu",
        f"--window-size={width},{height}",
        "--no-first-run",
        "--disable-extensions",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
    ):
        opts.add_argument(arg)
    return webdriver.Chrome(service=Service(executable_path=driver), options=opts)


def wait_for(pred: Any, timeout_s: float, what: str, interval_s: float = 0.05) -> Any:
    """Poll ``pred`` until it returns something truthy; bounded by ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        v = pred()
        if v:
            return v
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(interval_s)


def browser_fixture() -> Iterator[Any]:
    drv = open_chromium()
    try:
        yield drv
    finally:
        drv.quit()
