"""The live page's HTTP server: Python's own threading HTTP server, the page, and a JSON API.

Routes (everything else is 404; methods other than GET and POST are refused):

- ``GET /``: the page; ``GET /static/...``: its scripts (the page's own and ``charts.js``, the canvas
  charts of this package) and style, all from inside the package (nothing is fetched from the internet);
- ``GET /api/state?since=K``: status, timing, fallbacks, interlocks, the zone table, and the
  samples after K;
- ``GET /api/series[?t0=..&t1=..]``: downsampled series of the run or of a zoomed window;
- ``GET /api/snapshot``: the newest sheet map with the zone grid;
- ``POST /api/stop``: the only request that changes anything: it asks the runner to turn the
  heaters off and end the run. It needs the server's token in the ``X-Thermorust-Token`` header.

Safe by default: the server listens on 127.0.0.1 only. Another address needs ``allow_remote``;
then the page does not carry the token, and the operator gives it (the URL printed at start
carries it after ``#``, which browsers never send to a server). Requests whose Host header names
another host are refused (DNS rebinding); the page may not be framed; its script comes only from
this server (Content-Security-Policy).
"""

from __future__ import annotations

import hmac
import http.server
import ipaddress
import json
import logging
import math
import secrets
import threading
import urllib.parse
from importlib import resources
from pathlib import Path
from typing import Any

from thermorust.store.run_store import RunStore
from thermorust.watch.reader import RunReader

log = logging.getLogger(__name__)
LOOPBACK = "127.0.0.1"
TOKEN_HEADER = "X-Thermorust-Token"
STATIC = {
    "/static/charts.js": ("charts.js", "text/javascript; charset=utf-8"),
    "/static/watch.js": ("watch.js", "text/javascript; charset=utf-8"),
    "/static/watch.css": ("watch.css", "text/css; charset=utf-8"),
}
CSP = (
    "default-src 'none'; script-src 'self'; style-src 'self' 'unsafe-inline'; img-src 'self' data:; "
    "connect-src 'self'; frame-ancestors 'none'; base-uri 'none'; form-action 'none'"
)


def _static(name: str) -> bytes:
    return (resources.files("thermorust.watch") / "static" / name).read_bytes()


def is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


class WatchServer(http.server.ThreadingHTTPServer):
    daemon_threads = True
    allow_reuse_address = False

    def __init__(self, reader: RunReader, host: str, port: int, token: str, remote: bool) -> None:
        self.reader, self.token, self.remote = reader, token, remote
        self.files = {route: (_static(name), ctype) for route, (name, ctype) in STATIC.items()}
        super().__init__((host, port), _Handler)
        bound = self.server_address[1]
        names = {"127.0.0.1", "localhost", "[::1]"} | ({host} if remote else set())
        self.allowed_hosts = {f"{n}:{bound}" for n in names}


class _Handler(http.server.BaseHTTPRequestHandler):
    server: WatchServer
    protocol_version = "HTTP/1.1"
    # headers and body go out as two writes; with Nagle's algorithm the body then waits for the
    # client's delayed ACK (about 40 ms on Linux) on every keep-alive response
    disable_nagle_algorithm = True

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 (the base class's name)
        log.debug("%s " + format, self.address_string(), *args)

    # -- responses ------------------------------------------------------------------------------
    def _send(self, code: int, body: bytes, ctype: str) -> None:
        self.send_response(code)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("X-Frame-Options", "DENY")
        self.send_header("Content-Security-Policy", CSP)
        self.send_header("Referrer-Policy", "no-referrer")
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, code: int, obj: Any) -> None:
        self._send(code, json.dumps(obj, allow_nan=False, separators=(",", ":")).encode(), "application/json")

    def _host_ok(self) -> bool:
        if self.headers.get("Host", "") in self.server.allowed_hosts:
            return True
        self._json(421, {"error": "unexpected Host header"})
        return False

    # -- GET ------------------------------------------------------------------------------------
    def do_GET(self) -> None:  # noqa: N802 (http.server's naming)
        if not self._host_ok():
            return
        url = urllib.parse.urlsplit(self.path)
        q = urllib.parse.parse_qs(url.query)
        reader = self.server.reader
        try:
            if url.path == "/":
                self._send(200, self._page(), "text/html; charset=utf-8")
            elif url.path in self.server.files:
                body, ctype = self.server.files[url.path]
                self._send(200, body, ctype)
            elif url.path == "/api/state":
                self._json(200, _finite(reader.state(_int(q, "since", -1))))
            elif url.path == "/api/series":
                reader.refresh()
                # no _finite pass over ~10^5 values: the series' floats come from _round (finite or None)
                self._json(200, reader.series(_float(q, "t0"), _float(q, "t1")))
            elif url.path == "/api/snapshot":
                reader.refresh()
                self._json(200, _finite(reader.snapshot()))
            else:
                self._json(404, {"error": f"no such page {url.path!r}"})
        except ValueError as err:
            self._json(400, {"error": str(err)})

    do_HEAD = do_GET

    def _page(self) -> bytes:
        config = {"remote": self.server.remote, "token": None if self.server.remote else self.server.token}
        html = _static("index.html").decode()
        return html.replace("__CONFIG__", json.dumps(config).replace("<", "\\u003c")).encode()

    # -- POST: the stop request only -----------------------------------------------------------
    def do_POST(self) -> None:  # noqa: N802 (http.server's naming)
        if not self._host_ok():
            return
        length = int(self.headers.get("Content-Length", "0") or 0)
        body = self.rfile.read(min(length, 4096)) if length > 0 else b""
        if urllib.parse.urlsplit(self.path).path != "/api/stop":
            self._json(404, {"error": "the only request that changes anything is POST /api/stop"})
            return
        token = self.headers.get(TOKEN_HEADER, "")
        if not hmac.compare_digest(token.encode(), self.server.token.encode()):
            self._json(403, {"error": f"the stop request needs the watcher's token in {TOKEN_HEADER}"})
            return
        if not self.headers.get("Content-Type", "").startswith("application/json"):
            self._json(415, {"error": "the stop request is JSON"})
            return
        try:
            run_id = int(json.loads(body or b"{}")["run_id"])
        except (ValueError, KeyError, TypeError):
            self._json(400, {"error": 'the stop request is {"run_id": N}'})
            return
        reader = self.server.reader
        try:
            with RunStore(reader.path) as store:
                ok = store.request_stop(run_id, source=f"thermorust watch ({self.client_address[0]})")
                status = store.run_info(run_id)["status"]
        except ValueError as err:
            self._json(404, {"error": str(err)})
            return
        reader.refresh(force=True)
        log.warning("stop requested for run %d from %s (accepted: %s)", run_id, self.client_address[0], ok)
        self._json(202 if ok else 409, {"run_id": run_id, "requested": ok, "status": status})


def _int(q: dict[str, list[str]], name: str, default: int) -> int:
    try:
        return int(q[name][0]) if name in q else default
    except ValueError:
        raise ValueError(f"{name} must be an integer, got {q[name][0]!r}") from None


def _float(q: dict[str, list[str]], name: str) -> float | None:
    if name not in q:
        return None
    try:
        v = float(q[name][0])
    except ValueError:
        raise ValueError(f"{name} must be a number, got {q[name][0]!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {q[name][0]!r}")
    return v


def _finite(obj: Any) -> Any:
    """NaN and infinities as JSON null (the page shows a dash)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    return obj


class Watcher:
    """``thermorust watch`` as a library: serve the live page of ``run`` (``latest`` follows the
    newest run) of the store at ``path``. :meth:`start` serves on a background thread (tests,
    notebooks); :meth:`serve_forever` blocks (the CLI). ``port=0`` picks a free port."""

    def __init__(
        self,
        path: str | Path,
        run: int | str = "latest",
        *,
        host: str = LOOPBACK,
        port: int = 8765,
        allow_remote: bool = False,
        token: str | None = None,
    ) -> None:
        remote = not is_loopback(host)
        if remote and not allow_remote:
            raise ValueError(
                f"--host {host!r} is not a loopback address: listening there needs --allow-remote "
                "(the page then asks for the token printed at start before it can send a stop request)"
            )
        if token is not None and len(token) < 16:
            raise ValueError("the token must be at least 16 characters")
        with RunStore(path):  # migrates an older store so the stop-request table exists
            pass
        self.reader = RunReader(path, run)
        self.token = token or secrets.token_urlsafe(24)
        try:
            self.server = WatchServer(self.reader, host, port, self.token, remote)
        except BaseException:
            self.reader.close()
            raise
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        host, port = str(self.server.server_address[0]), int(self.server.server_address[1])
        base = f"http://{host}:{port}/"
        return base + f"#token={self.token}" if self.server.remote else base

    def start(self) -> Watcher:
        self._thread = threading.Thread(target=self.server.serve_forever, kwargs={"poll_interval": 0.2}, daemon=True)
        self._thread.start()
        return self

    def serve_forever(self) -> None:
        self.server.serve_forever(poll_interval=0.5)

    def close(self) -> None:
        if self._thread is not None:
            self.server.shutdown()
            self._thread.join(timeout=5)
            self._thread = None
        self.server.server_close()
        self.reader.close()

    def __enter__(self) -> Watcher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
