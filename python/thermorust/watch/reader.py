"""A read-only, incremental view of one run in a run store, for the live page.

The reader opens the SQLite file read-only (``mode=ro``): WAL lets it read beside the runner, which
keeps writing one committed transaction per sample. Each :meth:`RunReader.refresh` fetches only the
samples after the last one it holds (the primary key is (run_id, k)), so a poll costs a few
indexed reads however long the run is. What the page draws is computed from that in-memory copy:
downsampled series (:func:`minmax_indices`), the per-zone error table, the run's status, its
fallbacks and interlocks, and the latest sheet map with the zone grid.
"""

from __future__ import annotations

import json
import math
import sqlite3
import threading
import time
import urllib.parse
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
LATE_S = 1000.0  # the metrics' "after 1000 s" (thermorust.analysis.metrics)
MAX_POINTS = 1200  # points per trace the page is sent for a view; min and max of each bucket are kept


def minmax_indices(n: int, values: FloatArray, max_points: int = MAX_POINTS) -> npt.NDArray[np.int64]:
    """Indices of samples that draw ``values[i0:i0+n]`` (shape [n]) at ``max_points`` points: all of
    them if they fit, else the first and the last sample and the minimum and the maximum (in time
    order) of each of ``max_points // 2`` equal buckets, so no peak (an overshoot) is lost."""
    return minmax_columns(np.asarray(values, dtype=np.float64)[:n, None], max_points)[0]


def minmax_columns(values: FloatArray, max_points: int = MAX_POINTS) -> list[npt.NDArray[np.int64]]:
    """:func:`minmax_indices` of every column of ``values`` (shape [n, m]) at once: the buckets are
    the same for every column, so one gather and one arg-reduce serve them all."""
    n, m = values.shape
    if n <= max_points:
        return [np.arange(n, dtype=np.int64)] * m
    buckets = max(max_points // 2, 1)
    edges = np.linspace(0, n, buckets + 1).astype(np.int64)
    starts, stops = edges[:-1], edges[1:]
    width = int((stops - starts).max())
    # pad every bucket to the widest with its own first sample, then arg-reduce along the bucket
    idx = starts[:, None] + np.arange(width)[None, :]
    idx = np.where(idx < stops[:, None], idx, starts[:, None])
    v = values[idx]  # [buckets, width, m]
    rows = np.arange(buckets)[:, None]
    pair = np.sort(np.stack([idx[rows, np.argmin(v, axis=1)], idx[rows, np.argmax(v, axis=1)]], axis=1), axis=1)
    out = []
    for j in range(m):
        # buckets are disjoint and in order, so the sequence is sorted: dropping repeats makes it unique
        seq = np.concatenate(([0], pair[:, :, j].ravel(), [n - 1])).astype(np.int64)
        out.append(seq[np.concatenate(([True], np.diff(seq) != 0))])
    return out


def _round(a: npt.ArrayLike, digits: int = 3) -> list[Any]:
    """Rounded values as (nested) lists; NaN and infinities as None (JSON null: the page shows a gap)."""
    r = np.round(np.asarray(a, dtype=np.float64), digits)
    bad = ~np.isfinite(r)
    if bad.any():
        r = r.astype(object)
        r[bad] = None
    out: list[Any] = r.tolist()
    return out


class _Grow:
    """A float array [n, width] that grows by doubling its capacity."""

    def __init__(self, width: int) -> None:
        self.a = np.zeros((256, width))
        self.n = 0

    def extend(self, rows: FloatArray) -> None:
        m = rows.shape[0]
        if self.n + m > self.a.shape[0]:
            cap = max(self.a.shape[0] * 2, self.n + m)
            b = np.zeros((cap, self.a.shape[1]))
            b[: self.n] = self.a[: self.n]
            self.a = b
        self.a[self.n : self.n + m] = rows
        self.n += m

    @property
    def view(self) -> FloatArray:
        return self.a[: self.n]


class RunReader:
    """The latest (``run="latest"``: follows a newer run when one starts) or a given run of a store.

    Thread-safe: the page's requests arrive on several threads; one lock guards the connection and
    the cached arrays. :meth:`refresh` is rate-limited to ``min_interval_s`` so many open pages
    cost no more than one.
    """

    def __init__(self, path: str | Path, run: int | str = "latest", *, min_interval_s: float = 0.1) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise ValueError(f"run store {str(self.path)!r}: no such file")
        uri = "file:" + urllib.parse.quote(str(self.path.resolve())) + "?mode=ro"
        self._db = sqlite3.connect(uri, uri=True, check_same_thread=False, timeout=5.0)
        self._lock = threading.RLock()
        self._min_interval_s = float(min_interval_s)
        self._last_refresh = -math.inf
        self.follow = run == "latest"
        version = int(self._one("SELECT value FROM store_meta WHERE key='schema_version'")[0])
        if version < 3:
            raise ValueError(
                f"run store {str(self.path)!r} has schema_version {version}; open it once with this thermorust "
                "(e.g. `thermorust report`) so that it gains the stop-request table (version 3)"
            )
        self.run_id = self._resolve(run)
        self.version = 0  # bumped whenever the reader switches to a newer run (following the latest)
        self._load_run()

    # -- plumbing -----------------------------------------------------------------------------
    def _one(self, sql: str, args: tuple[Any, ...] = ()) -> tuple[Any, ...]:
        row = self._db.execute(sql, args).fetchone()
        if row is None:
            raise ValueError(f"run store {str(self.path)!r}: nothing for {sql!r} {args}")
        return tuple(row)

    def _resolve(self, run: int | str) -> int:
        if run == "latest":
            (rid,) = self._one("SELECT MAX(run_id) FROM runs")
            if rid is None:
                raise ValueError(f"run store {str(self.path)!r} holds no runs")
            return int(rid)
        if isinstance(run, str) and not run.isdigit():
            raise ValueError(f"run {run!r} must be a run id (integer) or 'latest'")
        rid = int(run)
        if self._db.execute("SELECT 1 FROM runs WHERE run_id=?", (rid,)).fetchone() is None:
            raise ValueError(f"run {rid} does not exist in {str(self.path)!r}")
        return rid

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def _load_run(self) -> None:
        cur = self._db.execute("SELECT * FROM runs WHERE run_id=?", (self.run_id,))
        info = dict(zip([d[0] for d in cur.description], cur.fetchone(), strict=True))
        self.info: dict[str, Any] = info
        self.scenario: dict[str, Any] = json.loads(info["scenario_json"])
        self.plant_config: dict[str, Any] = json.loads(info["plant_config_json"])
        self.n_zones, self.n_heaters = int(info["n_zones"]), int(info["n_heaters"])
        self.sample_time_s = float(info["sample_time_s"])
        self.k = _Grow(1)
        self.t = _Grow(1)
        self.temps = _Grow(self.n_zones)
        self.refs = _Grow(self.n_zones)
        self.powers = _Grow(self.n_heaters)
        self.fallback = _Grow(1)
        self.statuses: list[str] = []
        self.status_counts: dict[str, list[Any]] = {}  # status -> [count, last k]
        self.stop: dict[str, str] | None = None
        self.snapshot_key: tuple[float, str] | None = None
        self._last_refresh = -math.inf

    # -- refresh ------------------------------------------------------------------------------
    def refresh(self, force: bool = False) -> None:
        """Read what the runner committed since the last refresh (new samples, status, stop
        request, newest snapshot); switch to a newer run when following the latest."""
        with self._lock:
            now = time.monotonic()
            if not force and now - self._last_refresh < self._min_interval_s:
                return
            self._last_refresh = now
            if self.follow:
                (rid,) = self._one("SELECT MAX(run_id) FROM runs")
                if rid is not None and int(rid) != self.run_id:
                    self.run_id = int(rid)
                    self.version += 1
                    self._load_run()
                    self._last_refresh = now
            status, finished, metrics = self._one(
                "SELECT status, finished_utc, metrics_json FROM runs WHERE run_id=?", (self.run_id,)
            )
            self.info.update(status=status, finished_utc=finished, metrics_json=metrics)
            last = int(self.k.view[-1, 0]) if self.k.n else -1
            rows = self._db.execute(
                "SELECT k, time_s, temperatures_c, reference_c, powers_w, status, fallback"
                " FROM samples WHERE run_id=? AND k>? ORDER BY k",
                (self.run_id, last),
            ).fetchall()
            if rows:
                self._append(rows)
            row = self._db.execute(
                "SELECT requested_utc, source FROM stop_requests WHERE run_id=?", (self.run_id,)
            ).fetchone()
            self.stop = None if row is None else {"requested_utc": str(row[0]), "source": str(row[1])}
            snap = self._db.execute(
                "SELECT time_s, kind FROM snapshots WHERE run_id=? ORDER BY time_s DESC, kind='camera_c' DESC LIMIT 1",
                (self.run_id,),
            ).fetchone()
            self.snapshot_key = None if snap is None else (float(snap[0]), str(snap[1]))

    def _append(self, rows: list[tuple[Any, ...]]) -> None:
        # one JSON parse for all rows of a column: much faster than one per row on a 20000-sample load
        def parse(col: int) -> FloatArray:
            return np.asarray(json.loads("[" + ",".join(r[col] for r in rows) + "]"), dtype=np.float64)

        self.k.extend(np.array([[r[0]] for r in rows], dtype=np.float64))
        self.t.extend(np.array([[r[1]] for r in rows], dtype=np.float64))
        self.temps.extend(parse(2).reshape(len(rows), self.n_zones))
        self.refs.extend(parse(3).reshape(len(rows), self.n_zones))
        self.powers.extend(parse(4).reshape(len(rows), self.n_heaters))
        self.fallback.extend(np.array([[float(r[6])] for r in rows]))
        for r in rows:
            st = str(r[5])
            self.statuses.append(st)
            if st != "ok":
                entry = self.status_counts.setdefault(st, [0, 0])
                entry[0] += 1
                entry[1] = int(r[0])

    # -- what the page draws --------------------------------------------------------------------
    @property
    def n_samples(self) -> int:
        return self.k.n

    def last_k(self) -> int:
        return int(self.k.view[-1, 0]) if self.k.n else -1

    def _slice(self, t0: float | None, t1: float | None) -> tuple[int, int]:
        t = self.t.view[:, 0]
        i0 = 0 if t0 is None else int(np.searchsorted(t, t0, side="left"))
        i1 = t.shape[0] if t1 is None else int(np.searchsorted(t, t1, side="right"))
        # one sample either side, so a zoomed line runs to the plot's edges
        return max(i0 - 1, 0), min(i1 + 1, t.shape[0])

    def series(self, t0: float | None = None, t1: float | None = None, max_points: int = MAX_POINTS) -> dict[str, Any]:
        """Each zone's temperature and reference and each heater's power over [t0, t1] (the whole
        run by default): full resolution when the window holds at most ``max_points`` samples,
        else min/max per bucket, per trace."""
        with self._lock:
            i0, i1 = self._slice(t0, t1)
            n = i1 - i0
            t = self.t.view[i0:i1, 0]

            def traces(a: FloatArray) -> list[dict[str, list[Any]]]:
                cols = a[i0:i1]
                picks = minmax_columns(cols, max_points)
                return [{"x": _round(t[idx], 3), "y": _round(cols[idx, j], 2)} for j, idx in enumerate(picks)]

            return {
                "run_id": self.run_id,
                "version": self.version,
                "k_last": int(self.k.view[i1 - 1, 0]) if n else -1,
                "n_samples": n,
                "full_resolution": n <= max_points,
                "temps": traces(self.temps.view),
                "refs": traces(self.refs.view),
                "powers": traces(self.powers.view),
            }

    def new_samples(self, since_k: int, limit: int = 600) -> dict[str, Any] | None:
        """Raw samples with k > since_k (what the page appends), or None if more than ``limit``
        arrived (the page then reloads the downsampled series)."""
        kk = self.k.view[:, 0]
        i0 = int(np.searchsorted(kk, since_k, side="right"))
        if self.k.n - i0 > limit:
            return None
        return {
            "k": kk[i0:].astype(np.int64).tolist(),
            "t": _round(self.t.view[i0:, 0], 3),
            "temps": _round(self.temps.view[i0:].T, 2),
            "refs": _round(self.refs.view[i0:].T, 2),
            "powers": _round(self.powers.view[i0:].T, 1),
        }

    def zone_table(self) -> list[dict[str, Any]]:
        """Per zone: latest temperature and reference, T - r, max |T - r| after 1000 s, and the
        largest overshoot (T - r > 0) so far."""
        if not self.k.n:
            return []
        temps, refs, t = self.temps.view, self.refs.view, self.t.view[:, 0]
        dev = temps - refs
        late = t >= LATE_S - 1e-6
        max_late = np.abs(dev[late]).max(axis=0) if late.any() else np.full(self.n_zones, np.nan)
        over = np.maximum(dev, 0.0).max(axis=0)
        rows = []
        for z in range(self.n_zones):
            rows.append(
                {
                    "zone": z + 1,
                    "temperature_c": round(float(temps[-1, z]), 2),
                    "reference_c": round(float(refs[-1, z]), 2),
                    "error_c": round(float(dev[-1, z]), 2),
                    "max_abs_error_after_1000s_c": None if math.isnan(max_late[z]) else round(float(max_late[z]), 2),
                    "max_overshoot_c": round(float(over[z]), 2),
                }
            )
        return rows

    def state(self, since_k: int = -1) -> dict[str, Any]:
        """Everything the page shows except the series and the sheet map (those on request)."""
        with self._lock:
            self.refresh()
            n = self.k.n
            fb = self.fallback.view[:, 0] > 0.5
            tail = 0
            for v in fb[::-1]:
                if not v:
                    break
                tail += 1
            duration = float(self.scenario.get("duration_s", math.nan))
            elapsed = float(self.t.view[-1, 0]) if n else 0.0
            running = self.info["status"] == "running"
            n_total = int(round(duration / self.sample_time_s)) + 1 if math.isfinite(duration) else None
            interlocks = {s: c for s, c in self.status_counts.items() if "interlock" in s.lower()}
            events = {s: c for s, c in self.status_counts.items() if s not in interlocks}
            return {
                "run_id": self.run_id,
                "version": self.version,
                "follow_latest": self.follow,
                "scenario": str(self.info["scenario_name"]),
                "plant": str(self.info["plant_kind"]),
                "status": str(self.info["status"]),
                "running": running,
                "started_utc": self.info["started_utc"],
                "finished_utc": self.info["finished_utc"],
                "sample_time_s": self.sample_time_s,
                "k_last": self.last_k(),
                "n_samples": n,
                "n_samples_planned": n_total,
                "elapsed_s": elapsed,
                "duration_s": duration if math.isfinite(duration) else None,
                "remaining_s": (max(duration - elapsed, 0.0) if running else 0.0) if math.isfinite(duration) else None,
                "last_sample_status": self.statuses[-1] if n else None,
                "powers_w_last": _round(self.powers.view[-1], 1) if n else None,
                "fallback_steps": int(fb.sum()),
                "consecutive_fallbacks": tail,
                "interlocks": [{"status": s, "count": c[0], "last_k": c[1]} for s, c in interlocks.items()],
                "events": [{"status": s, "count": c[0], "last_k": c[1]} for s, c in events.items()],
                "stop_request": self.stop,
                "snapshot": None if self.snapshot_key is None else list(self.snapshot_key),
                "zones": self.zone_table(),
                "new": self.new_samples(since_k) if since_k >= -1 else None,
            }

    def snapshot(self, max_px: int = 160) -> dict[str, Any]:
        """The newest stored sheet map (camera frame preferred), shrunk to at most ``max_px``
        columns, with each zone's rectangle in its own coordinates; or, before any snapshot, the
        zone map (latest zone temperatures on the zone grid)."""
        with self._lock:
            key = self.snapshot_key
            if key is None:
                return self._zone_map()
            row = self._db.execute(
                "SELECT ny, nx, data FROM snapshots WHERE run_id=? AND time_s=? AND kind=?",
                (self.run_id, key[0], key[1]),
            ).fetchone()
            if row is None:
                return self._zone_map()
            ny, nx = int(row[0]), int(row[1])
            field = np.frombuffer(row[2], dtype="<f4").reshape(ny, nx).astype(np.float64)
            step = max(1, math.ceil(nx / max_px))
            small = field[::step, ::step]
            return {
                "kind": key[1],
                "time_s": key[0],
                "z": _round(small, 1),
                "dx": step,
                "width": nx,
                "height": ny,
                "zones": self._zone_rects(key[1], ny, nx),
            }

    def _zone_map(self) -> dict[str, Any]:
        rows, cols = self._zone_grid()
        z = None
        if self.k.n and rows * cols == self.n_zones:
            z = _round(self.temps.view[-1].reshape(rows, cols), 1)
        rects = [[c, c + 1, r, r + 1] for r in range(rows) for c in range(cols)]
        return {"kind": "zone_map", "time_s": float(self.t.view[-1, 0]) if self.k.n else None, "z": z,
                "dx": 1, "width": cols, "height": rows, "zones": rects}  # fmt: skip

    def _zone_grid(self) -> tuple[int, int]:
        zones = self.plant_config.get("zones", {}) if isinstance(self.plant_config, dict) else {}
        rows, cols = int(zones.get("rows", 0) or 0), int(zones.get("cols", 0) or 0)
        if rows * cols != self.n_zones:
            rows, cols = self.n_zones, 1
        return rows, cols

    def _zone_rects(self, kind: str, ny: int, nx: int) -> list[list[float]]:
        """[x0, x1, y0, y1] per zone in the snapshot's pixel (or element) coordinates."""
        try:
            from thermorust.config.plant import PlantConfig
            from thermorust.plant.camera import zone_rois

            rois = zone_rois(PlantConfig.from_dict(self.plant_config)).astype(np.float64)
            cam = self.plant_config["camera"]
        except Exception:  # a plant whose configuration is not a simulator's: an even grid over the field
            rows, cols = self._zone_grid()
            return [[c * nx / cols, (c + 1) * nx / cols, r * ny / rows, (r + 1) * ny / rows]
                    for r in range(rows) for c in range(cols)]  # fmt: skip
        if kind == "camera_c":
            return [[r[2], r[3], r[0], r[1]] for r in rois.tolist()]
        # the simulated sheet: map the camera's sheet rectangle onto the element grid
        left, right = float(cam["sheet_left_px"]), float(cam["sheet_right_px"])
        top, bottom = float(cam["sheet_top_px"]), float(cam["sheet_bottom_px"])
        sx, sy = nx / (right - left), ny / (bottom - top)
        return [[(r[2] - left) * sx, (r[3] - left) * sx, (r[0] - top) * sy, (r[1] - top) * sy] for r in rois.tolist()]
