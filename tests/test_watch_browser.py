"""The live page in a real browser (headless Chromium from Debian's packages, through Selenium and
the system chromedriver) against a live closed loop on the simulator.

Assertions are in samples: the page shows sample k once the store holds it, and never a sample the
store does not hold; the stop button ends the run at the next period with every heater off. The
test writes a screenshot of the page (``$THERMORUST_SCREENSHOT_DIR``, else pytest's tmp dir).
Skipped without chromium/chromedriver/selenium unless THERMORUST_REQUIRE_BROWSER=1 (CI).
"""

from __future__ import annotations

import os
import sqlite3
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from watch_harness import PacedPlant, PIController, browser_fixture, chromium_paths, synthetic_store, wait_for

pytest.importorskip("plotly", reason="the live view serves plotly.js from the plotly package: pip install '.[watch]'")

from thermorust.config.scenario import load_scenario
from thermorust.experiments.closed_loop import STOPPED_BY_OPERATOR, RunResult, run_closed_loop
from thermorust.plant.simulated import SimulatedPlant
from thermorust.store.run_store import RunStore
from thermorust.watch import Watcher

PACE_S = 0.3  # wall seconds per 6 s sample: the simulated loop runs 20 times faster than the rig
TIMEOUT_S = 20.0  # bound on every wait; the assertions themselves count samples


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    chromium_paths()  # skip (or fail in CI) with what to install
    yield from browser_fixture()


def _store_k(db: Path) -> int:
    with sqlite3.connect(f"file:{db}?mode=ro", uri=True) as con:
        (k,) = con.execute("SELECT COALESCE(MAX(k), -1) FROM samples WHERE run_id = 1").fetchone()
    return int(k)


def _page_k(drv: Any) -> int:
    return int(drv.execute_script("return (window.__watch && window.__watch.shownK) ?? -1"))


def _text(drv: Any, element_id: str) -> str:
    return str(drv.find_element("id", element_id).text)


def _screenshot(drv: Any, tmp_path: Path, name: str) -> Path:
    out = Path(os.environ.get("THERMORUST_SCREENSHOT_DIR", "") or tmp_path)
    out.mkdir(parents=True, exist_ok=True)
    path = out / name
    drv.set_window_size(1500, 1250)
    drv.save_screenshot(str(path))
    print(f"screenshot: {path}")
    return path


def test_the_page_follows_a_live_closed_loop_and_its_stop_button_ends_it(browser: Any, tmp_path: Path) -> None:
    db = tmp_path / "runs.sqlite"
    scenario = load_scenario("paper-sim").with_overrides(duration_s=1500.0, snapshot_times_s=[0.0, 60.0, 120.0])
    result: dict[str, Any] = {}
    with RunStore(db) as store:  # the run exists before the watcher opens the store
        pass
    plant = PacedPlant(SimulatedPlant(), PACE_S)

    def loop() -> None:
        with RunStore(db) as store:
            try:
                result["run"] = run_closed_loop(plant, PIController(15, plant.p_max_w), scenario, store)
            except BaseException as err:  # surfaced by the assertions below
                result["error"] = err

    runner = threading.Thread(target=loop, daemon=True)
    runner.start()
    try:
        wait_for(lambda: _store_k(db) >= 0, TIMEOUT_S, "the first stored sample")
        with Watcher(db, port=0).start() as watcher:
            browser.get(watcher.url)
            wait_for(lambda: browser.execute_script("return window.__watch && window.__watch.firstDrawMs"),
                     TIMEOUT_S, "the first draw")  # fmt: skip
            assert _text(browser, "run-status") == "RUNNING"
            # the page shows each sample the store holds, and none it does not hold yet
            seen = [-1]
            for _ in range(4):
                k_store = wait_for(lambda: (k := _store_k(db)) > seen[-1] and k + 1, TIMEOUT_S, "a new sample") - 1
                k_page = wait_for(lambda k=k_store: (p := _page_k(browser)) >= k and p + 1, TIMEOUT_S,
                                  f"the page to show sample {k_store}") - 1  # fmt: skip
                assert k_page <= _store_k(db)
                assert int(_text(browser, "sample-k")) >= k_store
                seen.append(k_page)
            assert seen == sorted(set(seen))  # it updated as each new sample arrived
            rows = browser.find_elements("css selector", "#zone-table tbody tr")
            assert len(rows) == 15
            assert "camera frame" in _text(browser, "sheet-caption")
            # nothing on the page can start heating or change a setting: one control, the stop
            # (the charts' own zoom and pan controls change only the view)
            controls = browser.execute_script(
                "return [...document.querySelectorAll('button, input, select, textarea, form, [contenteditable]')]"
                ".filter(e => !e.closest('.plot')).map(e => e.id)"
            )
            assert controls == ["token-input", "stop-button"]
            assert not browser.find_element("id", "token-input").is_displayed()  # loopback: the page holds the token
            _screenshot(browser, tmp_path, "watch-running.png")

            browser.find_element("id", "stop-button").click()
            with RunStore(db) as store:
                wait_for(lambda: store.stop_requested(1) is not None, TIMEOUT_S, "the stop request in the store")
            k_request = _store_k(db)
            runner.join(TIMEOUT_S)
            assert not runner.is_alive() and "error" not in result
            run: RunResult = result["run"]
            assert run.status == STOPPED_BY_OPERATOR
            with RunStore(db) as store:
                data = store.load_run(1)
            # the stop is the next period (or the one after, if the request landed mid-sample)
            assert k_request + 1 <= data.k[-1] <= k_request + 2, (k_request, data.k[-1])
            assert data.status[-1] == "stopped" and np.all(data.powers_w[-1] == 0.0)
            assert np.all(plant.applied[-1] == 0.0) and plant.closed
            wait_for(lambda: _text(browser, "run-status") == STOPPED_BY_OPERATOR.upper(), TIMEOUT_S,
                     "the page to show the stop")  # fmt: skip
            wait_for(lambda: _text(browser, "heaters") == "all off", TIMEOUT_S, "heaters all off on the page")
            assert _page_k(browser) == int(data.k[-1])
            assert not browser.find_element("id", "stop-button").is_enabled()
            _screenshot(browser, tmp_path, "watch-stopped.png")
    finally:
        if runner.is_alive():  # a failed assertion: end the loop the way the operator would
            with RunStore(db) as store:
                store.request_stop(1, "test teardown")
        runner.join(TIMEOUT_S)


def test_a_20000_sample_run_draws_and_zooms_to_full_resolution(browser: Any, tmp_path: Path) -> None:
    db = tmp_path / "long.sqlite"
    synthetic_store(db, 20000)
    with Watcher(db, port=0).start() as watcher:
        browser.get(watcher.url)
        ms = wait_for(lambda: browser.execute_script("return window.__watch && window.__watch.firstDrawMs"),
                      TIMEOUT_S, "the first draw")  # fmt: skip
        print(f"20000-sample run drawn {ms:.0f} ms after navigation (benchmarks/watch_live.py measures it)")
        assert _page_k(browser) == 19999 and _text(browser, "sample-k") == "19999"
        assert "min/max per bucket" in _text(browser, "res-temps")
        n_points = browser.execute_script("return document.getElementById('temp-plot').data[0].x.length")
        assert n_points <= 1202
        browser.execute_script("Plotly.relayout('temp-plot', {'xaxis.range': [6000, 9000]})")
        wait_for(lambda: "full resolution" in _text(browser, "res-temps"), TIMEOUT_S, "the zoomed series")
        xs = browser.execute_script("return document.getElementById('temp-plot').data[0].x")
        assert len(xs) == 503 and xs[1] == 6000.0 and xs[-2] == 9000.0  # every sample in the window
        pxs = browser.execute_script("return document.getElementById('power-plot').layout.xaxis.range")
        assert pxs == [6000, 9000]  # the heater plot follows the zoom
