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

from thermorust.config.scenario import load_scenario
from thermorust.experiments.closed_loop import STOPPED_BY_OPERATOR, RunResult, run_closed_loop
from thermorust.plant.simulated import SimulatedPlant
from thermorust.store.run_store import RunStore
from thermorust.watch import Watcher
from watch_harness import PacedPlant, PIController, browser_fixture, chromium_paths, synthetic_store, wait_for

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
    from selenium.webdriver.common.action_chains import ActionChains

    db = tmp_path / "long.sqlite"
    synthetic_store(db, 20000)
    with Watcher(db, port=0).start() as watcher:
        browser.get(watcher.url)
        ms = wait_for(lambda: browser.execute_script("return window.__watch && window.__watch.firstDrawMs"),
                      TIMEOUT_S, "the first draw")  # fmt: skip
        print(f"20000-sample run drawn {ms:.0f} ms after navigation (benchmarks/watch_live.py measures it)")
        assert _page_k(browser) == 19999 and _text(browser, "sample-k") == "19999"
        assert "min/max per bucket" in _text(browser, "res-temps")
        n_points = browser.execute_script("return window.__watch.charts.temps.series[0].x.length")
        assert n_points <= 1202
        for chart in ("temps", "powers", "sheet"):
            assert _coloured_pixels(browser, chart) > 500, chart  # traces (or the heat map) are drawn
        # the operator drags across the temperature chart from t = 6000 s to 9000 s
        _drag(browser, "temps", 6000.0, 9000.0)
        wait_for(lambda: "full resolution" in _text(browser, "res-temps"), TIMEOUT_S, "the zoomed series")
        view = browser.execute_script("return window.__watch.charts.temps.view")
        assert 5900 < view[0] < 6100 and 8900 < view[1] < 9100, view  # the drag's ends, to a pixel
        xs = browser.execute_script("return window.__watch.charts.temps.series[0].x")
        in_window = [k * 6.0 for k in range(20000) if view[0] <= k * 6.0 <= view[1]]  # the store's t = k Ts
        assert xs[1:-1] == in_window and xs[0] < view[0] and xs[-1] > view[1]  # every sample, one beyond each end
        assert browser.execute_script("return window.__watch.charts.powers.view") == view  # the heater chart follows
        assert browser.execute_script("return window.__watch.charts.powers.series[0].x") == xs
        # a double click goes back to the whole run, downsampled
        overlay = browser.find_element("css selector", "#temp-plot .chart-overlay")
        ActionChains(browser).double_click(overlay).perform()
        wait_for(lambda: "min/max per bucket" in _text(browser, "res-temps"), TIMEOUT_S, "the whole run again")
        views = browser.execute_script("return [window.__watch.charts.temps.view, window.__watch.charts.powers.view]")
        assert views == [None, None]
        # an exact window (a drag's ends fall on whole pixels): the samples 1000..1500 and one either side
        browser.execute_script("window.__watch.charts.powers.setView([6000, 9000], true)")
        wait_for(lambda: "full resolution" in _text(browser, "res-temps"), TIMEOUT_S, "the zoomed series")
        xs = browser.execute_script("return window.__watch.charts.temps.series[0].x")
        assert len(xs) == 503 and xs[1] == 6000.0 and xs[-2] == 9000.0  # every sample in the window
        assert browser.execute_script("return window.__watch.charts.temps.view") == [6000, 9000]


def _drag(drv: Any, chart: str, t0: float, t1: float) -> None:
    """Press the mouse at run time t0 on ``chart``, move to t1, release (the chart's own x scale)."""
    x0, x1, y = drv.execute_script(
        """const c = window.__watch.charts[arguments[0]];
        c.area.scrollIntoView({block: "center"});
        const f = c.frame, r = c.overlay.getBoundingClientRect();
        const X = (v) => r.left + f.P.l + (v - f.xr[0]) * (f.P.r - f.P.l) / (f.xr[1] - f.xr[0]);
        return [X(arguments[1]), X(arguments[2]), r.top + (f.P.t + f.P.b) / 2];""",
        chart,
        t0,
        t1,
    )
    from selenium.webdriver.common.action_chains import ActionChains

    actions = ActionChains(drv)
    pointer = actions.w3c_actions.pointer_action
    pointer.move_to_location(round(x0), round(y)).pointer_down()
    pointer.move_to_location(round((x0 + x1) / 2), round(y)).move_to_location(round(x1), round(y)).pointer_up()
    actions.perform()


def _coloured_pixels(drv: Any, chart: str) -> int:
    """Pixels of ``chart``'s canvas in a saturated colour: the traces or the heat map, not the grey
    grid, frame and labels."""
    return int(
        drv.execute_script(
            """const cv = window.__watch.charts[arguments[0]].canvas;
            const d = cv.getContext("2d").getImageData(0, 0, cv.width, cv.height).data;
            let n = 0;
            for (let i = 0; i < d.length; i += 4) {
              if (d[i + 3] > 200 && Math.max(d[i], d[i + 1], d[i + 2]) - Math.min(d[i], d[i + 1], d[i + 2]) > 60) n++;
            }
            return n;""",
            chart,
        )
    )
