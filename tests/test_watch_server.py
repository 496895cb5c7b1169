"""The watcher without a browser: downsampling, the reader, the HTTP API and its safety rules."""

from __future__ import annotations

import http.client
import json
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from thermorust.cli import main
from thermorust.store.run_store import RunStore, Sample
from thermorust.watch import RunReader, Watcher, minmax_indices
from thermorust.watch.reader import MAX_POINTS
from thermorust.watch.server import TOKEN_HEADER
from watch_harness import synthetic_store


def test_minmax_keeps_every_peak_and_bounds_the_points() -> None:
    rng = np.random.default_rng(0)
    v = rng.normal(size=20000)
    v[12345], v[777] = 50.0, -50.0
    idx = minmax_indices(v.size, v, 1000)
    assert idx.size <= 1002 and idx[0] == 0 and idx[-1] == v.size - 1
    assert np.all(np.diff(idx) > 0)
    assert 12345 in idx and 777 in idx
    assert minmax_indices(300, v[:300], 1000).tolist() == list(range(300))


@pytest.fixture(scope="module")
def long_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    db = tmp_path_factory.mktemp("watch") / "long.sqlite"
    synthetic_store(db, 20000)
    return db


def test_a_20000_sample_run_is_sent_downsampled_and_a_zoom_at_full_resolution(long_run: Path) -> None:
    reader = RunReader(long_run)
    reader.refresh(force=True)
    assert reader.n_samples == 20000 and reader.last_k() == 19999
    s = reader.series()
    assert not s["full_resolution"] and s["k_last"] == 19999
    assert len(s["temps"]) == 15 and len(s["powers"]) == 15
    assert all(len(tr["x"]) <= MAX_POINTS + 2 for tr in s["temps"] + s["refs"] + s["powers"])
    # the overshoot peak of every zone survives the downsampling
    with RunStore(long_run) as store:
        run = store.load_run(1)
    for z in range(15):
        assert max(s["temps"][z]["y"]) == pytest.approx(run.temperatures_c[:, z].max(), abs=0.006)
    w = reader.series(6000.0, 6000.0 + 6 * 500)
    assert w["full_resolution"] and len(w["temps"][0]["x"]) == 503  # the window and one sample either side
    assert w["temps"][3]["y"] == pytest.approx(np.round(run.temperatures_c[999:1502, 3], 2).tolist())
    st = reader.state(since_k=19990)
    assert st["new"]["k"] == list(range(19991, 20000)) and st["running"] and st["n_samples"] == 20000
    assert st["remaining_s"] == pytest.approx(st["duration_s"] - 19999 * 6.0)
    assert [z["zone"] for z in st["zones"]] == list(range(1, 16))
    assert reader.state(since_k=0)["new"] is None  # too many: the page reloads the series instead
    sheet = reader.snapshot()
    assert sheet["kind"] == "zone_map" and np.asarray(sheet["z"]).shape == (5, 3)
    reader.close()


class _Client:
    def __init__(self, watcher: Watcher) -> None:
        self.host, self.port = "127.0.0.1", watcher.server.server_address[1]

    def request(self, method: str, path: str, body: Any = None, headers: dict[str, str] | None = None) -> Any:
        con = http.client.HTTPConnection(self.host, self.port, timeout=10)
        try:
            data = None if body is None else json.dumps(body).encode()
            hdrs = {"Content-Type": "application/json", **(headers or {})}
            con.request(method, path, body=data, headers=hdrs)
            r = con.getresponse()
            raw = r.read()
            ctype = r.getheader("Content-Type", "")
            return r.status, (json.loads(raw) if "json" in ctype else raw), dict(r.getheaders())
        finally:
            con.close()


@pytest.fixture
def live(tmp_path: Path) -> Iterator[tuple[Watcher, _Client, Path]]:
    db = tmp_path / "runs.sqlite"
    synthetic_store(db, 50)
    with Watcher(db, port=0).start() as w:
        yield w, _Client(w), db


def test_the_api_shows_new_samples_and_only_the_tokened_stop_changes_anything(
    live: tuple[Watcher, _Client, Path],
) -> None:
    w, c, db = live
    code, page, headers = c.request("GET", "/")
    assert code == 200 and b"Stop: heaters off" in page
    assert "frame-ancestors 'none'" in headers["Content-Security-Policy"]
    scripts = re.findall(rb'<script src="([^"]+)"', page)
    assert scripts == [b"/static/charts.js", b"/static/watch.js"]  # the page's only scripts, both its own
    for text in [page, c.request("GET", "/static/watch.css")[1]] + [c.request("GET", s.decode())[1] for s in scripts]:
        assert b"https://" not in text and b"http://" not in text  # nothing from the internet
    code, js, _ = c.request("GET", "/static/charts.js")
    assert code == 200 and b"ThermoCharts" in js
    assert c.request("GET", "/api/state?since=49")[1]["new"]["k"] == []
    with RunStore(db) as store:
        store.append_sample(1, Sample(50, 300.0, np.full(15, 50.0), np.full(15, 100.0), np.full(15, 400.0)))
    w.reader.refresh(force=True)
    st = c.request("GET", "/api/state?since=49")[1]
    assert st["k_last"] == 50 and st["new"]["k"] == [50] and st["new"]["temps"][0] == [50.0]
    assert c.request("GET", "/api/series?t0=abc")[0] == 400
    assert c.request("GET", "/nothing")[0] == 404
    # the stop request: token, JSON, this server's Host only; nothing else is accepted
    assert c.request("POST", "/api/stop", {"run_id": 1})[0] == 403
    assert c.request("POST", "/api/stop", {"run_id": 1}, {TOKEN_HEADER: "x" * 32})[0] == 403
    assert c.request("POST", "/api/start", {"run_id": 1}, {TOKEN_HEADER: w.token})[0] == 404
    assert c.request("PUT", "/api/stop", {"run_id": 1}, {TOKEN_HEADER: w.token})[0] == 501
    evil = {TOKEN_HEADER: w.token, "Host": "evil.example:80"}
    assert c.request("POST", "/api/stop", {"run_id": 1}, evil)[0] == 421
    assert c.request("GET", "/api/state", None, {"Host": "evil.example"})[0] == 421
    with RunStore(db) as store:
        assert store.stop_requested(1) is None
    code, ans, _ = c.request("POST", "/api/stop", {"run_id": 1}, {TOKEN_HEADER: w.token})
    assert code == 202 and ans["requested"]
    assert c.request("POST", "/api/stop", {"run_id": 1}, {TOKEN_HEADER: w.token})[0] == 409
    with RunStore(db) as store:
        req = store.stop_requested(1)
        assert req is not None and req["source"].startswith("thermorust watch")
    assert c.request("GET", "/api/state")[1]["stop_request"] is not None


def test_listening_beyond_loopback_needs_the_flag_and_keeps_the_token_off_the_page(tmp_path: Path) -> None:
    db = tmp_path / "runs.sqlite"
    synthetic_store(db, 5)
    with pytest.raises(ValueError, match="needs --allow-remote"):
        Watcher(db, host="0.0.0.0", port=0)
    code = main(["watch", "--store", str(db), "--host", "0.0.0.0", "--port", "0"])
    assert code == 2
    assert main(["watch", "--store", str(tmp_path / "none.sqlite")]) == 2
    assert not (tmp_path / "none.sqlite").exists()  # the watcher creates no store
    # a remote page is served without the token; it is given after '#' in the printed URL
    with Watcher(db, port=0) as w:
        w.server.remote = True
        w.start()
        page = _Client(w).request("GET", "/")[1]
        assert w.token.encode() not in page and b'"token": null' in page
    with Watcher(db, port=0) as w:
        assert "#token=" not in w.url and w.url.startswith("http://127.0.0.1:")
