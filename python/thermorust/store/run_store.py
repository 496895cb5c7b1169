"""Run store: an embedded SQLite historian for closed-loop runs.

One database file holds many runs. Each run has its metadata (scenario, plant configuration,
controller settings, sha256 of the model file, package version, start/end time, status, metrics)
and one row per control sample (zone temperatures, references, heater powers, predicted outputs,
disturbance estimate, solver status and time, fallback flag), plus sheet-temperature snapshots.

Durability: WAL journal, ``synchronous=FULL`` and one transaction per sample, so killing the
process mid-run loses at most the sample in flight; every committed sample is intact. Vectors are
JSON arrays (exact: Python writes floats with ``repr``), 2-D fields are little-endian float32
blobs with their shape. Nothing is pickled.
"""
from __future__ import annotations

import csv
import datetime as _dt
import hashlib
import json
import sqlite3
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np
import numpy.typing as npt

STORE_SCHEMA_VERSION = 1

_SCHEMA = """
CREATE TABLE IF NOT EXISTS store_meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS runs (
    run_id INTEGER PRIMARY KEY AUTOINCREMENT,
    scenario_name TEXT NOT NULL,
    scenario_json TEXT NOT NULL,
    plant_kind TEXT NOT NULL,
    plant_config_json TEXT NOT NULL,
    controller_json TEXT NOT NULL,
    model_path TEXT,
    model_sha256 TEXT,
    package_version TEXT NOT NULL,
    n_zones INTEGER NOT NULL,
    n_heaters INTEGER NOT NULL,
    sample_time_s REAL NOT NULL,
    started_utc TEXT NOT NULL,
    finished_utc TEXT,
    status TEXT NOT NULL,
    metrics_json TEXT
);
CREATE TABLE IF NOT EXISTS samples (
    run_id INTEGER NOT NULL REFERENCES runs(run_id),
    k INTEGER NOT NULL,
    time_s REAL NOT NULL,
    temperatures_c TEXT NOT NULL,
    reference_c TEXT NOT NULL,
    powers_w TEXT NOT NULL,
    predicted_c TEXT,
    disturbance_c TEXT,
    status TEXT NOT NULL,
    iterations INTEGER NOT NULL,
    solve_time_s REAL NOT NULL,
    step_time_s REAL NOT NULL,
    fallback INTEGER NOT NULL,
    max_slack REAL NOT NULL,
    PRIMARY KEY (run_id, k)
);
CREATE TABLE IF NOT EXISTS snapshots (
    run_id INTEGER NOT NULL REFERENCES runs(run_id),
    time_s REAL NOT NULL,
    kind TEXT NOT NULL,
    ny INTEGER NOT NULL,
    nx INTEGER NOT NULL,
    data BLOB NOT NULL,
    PRIMARY KEY (run_id, time_s, kind)
);
"""

RUN_STATUSES = ("running", "completed", "failed", "interrupted")


@dataclass(frozen=True)
class Sample:
    """One control sample: what was measured at ``time_s`` and what the controller decided."""

    k: int
    time_s: float
    temperatures_c: npt.NDArray[np.float64]
    reference_c: npt.NDArray[np.float64]
    powers_w: npt.NDArray[np.float64]
    predicted_c: npt.NDArray[np.float64] | None = None  # model prediction for the next sample
    disturbance_c: npt.NDArray[np.float64] | None = None
    status: str = "solved"
    iterations: int = 0
    solve_time_s: float = 0.0
    step_time_s: float = 0.0
    fallback: bool = False
    max_slack: float = 0.0


@dataclass
class RunData:
    """A run's samples as arrays ([N] or [N, Z] / [N, H]) plus its metadata row."""

    info: dict[str, Any]
    k: npt.NDArray[np.int64]
    time_s: npt.NDArray[np.float64]
    temperatures_c: npt.NDArray[np.float64]
    reference_c: npt.NDArray[np.float64]
    powers_w: npt.NDArray[np.float64]
    predicted_c: npt.NDArray[np.float64]  # NaN where the controller made no prediction
    disturbance_c: npt.NDArray[np.float64]
    status: list[str]
    iterations: npt.NDArray[np.int64]
    solve_time_s: npt.NDArray[np.float64]
    step_time_s: npt.NDArray[np.float64]
    fallback: npt.NDArray[np.bool_]
    max_slack: npt.NDArray[np.float64]
    snapshots: list[tuple[float, str, npt.NDArray[np.float32]]] = field(default_factory=list)

    @property
    def n_samples(self) -> int:
        return int(self.time_s.shape[0])


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _utc_now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def _vec(name: str, value: npt.ArrayLike, n: int) -> str:
    a = np.asarray(value, dtype=np.float64)
    if a.shape != (n,):
        raise ValueError(f"sample field {name} must have shape ({n},), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"sample field {name} has non-finite entries: {a.tolist()}")
    return json.dumps(a.tolist())


def _unvec(text: str | None, n: int) -> npt.NDArray[np.float64]:
    if text is None:
        return np.full(n, np.nan)
    return np.asarray(json.loads(text), dtype=np.float64)


class RunStore:
    """A SQLite file of runs. Use as a context manager or call :meth:`close`."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if self.path.exists() and self.path.is_dir():
            raise ValueError(f"run store path {str(self.path)!r} is a directory; give a .sqlite file path")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._db = sqlite3.connect(str(self.path), isolation_level=None, timeout=30.0)
        try:
            row = self._initialise()
        except sqlite3.DatabaseError as err:
            self._db.close()
            raise ValueError(f"{str(self.path)!r} is not a thermorust run store: {err}") from None
        if int(row[0]) != STORE_SCHEMA_VERSION:
            self._db.close()
            raise ValueError(
                f"run store {str(self.path)!r} has schema_version {row[0]}; this thermorust reads {STORE_SCHEMA_VERSION}"
            )
        self._dims: dict[int, tuple[int, int]] = {}

    def _initialise(self, timeout_s: float = 30.0) -> tuple[str]:
        """WAL mode, schema, schema version; returns the stored version row.

        Another process (a live run, a reader) may be creating the same new store at this moment.
        Switching to WAL can answer "database is locked" without waiting on the busy timeout, so
        creation is retried until ``timeout_s``; INSERT OR IGNORE lets only the first writer win.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self._db.execute("PRAGMA journal_mode=WAL")
                self._db.execute("PRAGMA synchronous=FULL")
                self._db.execute("PRAGMA foreign_keys=ON")
                self._db.executescript(_SCHEMA)
                self._db.execute("INSERT OR IGNORE INTO store_meta VALUES ('schema_version', ?)",
                                 (str(STORE_SCHEMA_VERSION),))
                return self._db.execute("SELECT value FROM store_meta WHERE key='schema_version'").fetchone()
            except sqlite3.OperationalError as err:
                if "locked" not in str(err) or time.monotonic() > deadline:
                    raise
                time.sleep(0.01)

    # -- context manager ---------------------------------------------------------------------
    def __enter__(self) -> "RunStore":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._db is not None:
            self._db.close()
            self._db = None  # type: ignore[assignment]

    # -- writing -----------------------------------------------------------------------------
    def create_run(
        self,
        *,
        scenario: dict[str, Any],
        plant_config: dict[str, Any],
        controller: dict[str, Any],
        n_zones: int,
        n_heaters: int,
        sample_time_s: float,
        plant_kind: str = "simulator",
        model_path: str | Path | None = None,
        model_sha256: str | None = None,
        package_version: str | None = None,
    ) -> int:
        """Register a run (status ``running``) and return its id."""
        if package_version is None:
            from thermorust import __version__ as package_version
        if model_path is not None and model_sha256 is None:
            model_sha256 = sha256_file(model_path)
        if n_zones < 1 or n_heaters < 1:
            raise ValueError(f"n_zones = {n_zones} and n_heaters = {n_heaters} must be >= 1")
        cur = self._db.execute(
            "INSERT INTO runs (scenario_name, scenario_json, plant_kind, plant_config_json, controller_json,"
            " model_path, model_sha256, package_version, n_zones, n_heaters, sample_time_s, started_utc, status)"
            " VALUES (?,?,?,?,?,?,?,?,?,?,?,?, 'running')",
            (
                str(scenario.get("name", "")),
                json.dumps(scenario),
                plant_kind,
                json.dumps(plant_config),
                json.dumps(controller),
                None if model_path is None else str(model_path),
                model_sha256,
                str(package_version),
                int(n_zones),
                int(n_heaters),
                float(sample_time_s),
                _utc_now(),
            ),
        )
        run_id = int(cur.lastrowid)
        self._dims[run_id] = (int(n_zones), int(n_heaters))
        return run_id

    def _run_dims(self, run_id: int) -> tuple[int, int]:
        if run_id not in self._dims:
            row = self._db.execute("SELECT n_zones, n_heaters FROM runs WHERE run_id=?", (run_id,)).fetchone()
            if row is None:
                raise ValueError(f"run {run_id} does not exist in {str(self.path)!r}")
            self._dims[run_id] = (int(row[0]), int(row[1]))
        return self._dims[run_id]

    def append_sample(self, run_id: int, s: Sample) -> None:
        """Write one sample in its own committed transaction."""
        nz, nh = self._run_dims(run_id)
        row = (
            run_id,
            int(s.k),
            float(s.time_s),
            _vec("temperatures_c", s.temperatures_c, nz),
            _vec("reference_c", s.reference_c, nz),
            _vec("powers_w", s.powers_w, nh),
            None if s.predicted_c is None else _vec("predicted_c", s.predicted_c, nz),
            None if s.disturbance_c is None else _vec("disturbance_c", s.disturbance_c, nz),
            str(s.status),
            int(s.iterations),
            float(s.solve_time_s),
            float(s.step_time_s),
            int(bool(s.fallback)),
            float(s.max_slack),
        )
        with self._db:  # BEGIN ... COMMIT around the single insert
            self._db.execute("BEGIN")
            self._db.execute("INSERT INTO samples VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?)", row)

    def add_snapshot(self, run_id: int, time_s: float, kind: str, field_c: npt.ArrayLike) -> None:
        """Store a 2-D temperature field (deg C), e.g. the camera image or the simulated sheet."""
        a = np.asarray(field_c, dtype="<f4")
        if a.ndim != 2:
            raise ValueError(f"snapshot {kind!r} must be a 2-D field, got shape {a.shape}")
        self._run_dims(run_id)
        with self._db:
            self._db.execute("BEGIN")
            self._db.execute(
                "INSERT OR REPLACE INTO snapshots VALUES (?,?,?,?,?,?)",
                (run_id, float(time_s), str(kind), a.shape[0], a.shape[1], a.tobytes()),
            )

    def finish_run(self, run_id: int, status: str, metrics: dict[str, Any] | None = None) -> None:
        if status not in RUN_STATUSES:
            raise ValueError(f"run status {status!r} is not one of {RUN_STATUSES}")
        self._run_dims(run_id)
        with self._db:
            self._db.execute("BEGIN")
            self._db.execute(
                "UPDATE runs SET status=?, finished_utc=?, metrics_json=? WHERE run_id=?",
                (status, _utc_now(), None if metrics is None else json.dumps(metrics), run_id),
            )

    # -- reading -----------------------------------------------------------------------------
    def run_ids(self) -> list[int]:
        return [int(r[0]) for r in self._db.execute("SELECT run_id FROM runs ORDER BY run_id")]

    def resolve(self, run: int | str) -> int:
        """A run id from an int, a numeric string or ``latest``."""
        if isinstance(run, str):
            if run == "latest":
                ids = self.run_ids()
                if not ids:
                    raise ValueError(f"run store {str(self.path)!r} holds no runs")
                return ids[-1]
            if not run.isdigit():
                raise ValueError(f"run {run!r} must be a run id (integer) or 'latest'")
            run = int(run)
        self._run_dims(int(run))
        return int(run)

    def run_info(self, run_id: int) -> dict[str, Any]:
        cur = self._db.execute("SELECT * FROM runs WHERE run_id=?", (run_id,))
        row = cur.fetchone()
        if row is None:
            raise ValueError(f"run {run_id} does not exist in {str(self.path)!r}")
        info = dict(zip([d[0] for d in cur.description], row))
        for key in ("scenario_json", "plant_config_json", "controller_json", "metrics_json"):
            text = info.pop(key)
            info[key[: -len("_json")]] = None if text is None else json.loads(text)
        info["n_samples"] = int(self._db.execute("SELECT COUNT(*) FROM samples WHERE run_id=?", (run_id,)).fetchone()[0])
        return info

    def iter_samples(self, run_id: int) -> Iterator[Sample]:
        nz, nh = self._run_dims(run_id)
        for row in self._db.execute("SELECT * FROM samples WHERE run_id=? ORDER BY k", (run_id,)):
            yield Sample(
                k=int(row[1]),
                time_s=float(row[2]),
                temperatures_c=_unvec(row[3], nz),
                reference_c=_unvec(row[4], nz),
                powers_w=_unvec(row[5], nh),
                predicted_c=None if row[6] is None else _unvec(row[6], nz),
                disturbance_c=None if row[7] is None else _unvec(row[7], nz),
                status=str(row[8]),
                iterations=int(row[9]),
                solve_time_s=float(row[10]),
                step_time_s=float(row[11]),
                fallback=bool(row[12]),
                max_slack=float(row[13]),
            )

    def snapshots(self, run_id: int) -> list[tuple[float, str, npt.NDArray[np.float32]]]:
        self._run_dims(run_id)
        out = []
        for t, kind, ny, nx, data in self._db.execute(
            "SELECT time_s, kind, ny, nx, data FROM snapshots WHERE run_id=? ORDER BY time_s, kind", (run_id,)
        ):
            out.append((float(t), str(kind), np.frombuffer(data, dtype="<f4").reshape(int(ny), int(nx)).copy()))
        return out

    def load_run(self, run_id: int) -> RunData:
        info = self.run_info(run_id)
        nz, nh = self._run_dims(run_id)
        samples = list(self.iter_samples(run_id))
        n = len(samples)

        def stack(name: str, width: int) -> npt.NDArray[np.float64]:
            if n == 0:
                return np.zeros((0, width))
            return np.vstack([getattr(s, name) if getattr(s, name) is not None else np.full(width, np.nan) for s in samples])

        return RunData(
            info=info,
            k=np.array([s.k for s in samples], dtype=np.int64),
            time_s=np.array([s.time_s for s in samples], dtype=np.float64),
            temperatures_c=stack("temperatures_c", nz),
            reference_c=stack("reference_c", nz),
            powers_w=stack("powers_w", nh),
            predicted_c=stack("predicted_c", nz),
            disturbance_c=stack("disturbance_c", nz),
            status=[s.status for s in samples],
            iterations=np.array([s.iterations for s in samples], dtype=np.int64),
            solve_time_s=np.array([s.solve_time_s for s in samples], dtype=np.float64),
            step_time_s=np.array([s.step_time_s for s in samples], dtype=np.float64),
            fallback=np.array([s.fallback for s in samples], dtype=bool),
            max_slack=np.array([s.max_slack for s in samples], dtype=np.float64),
            snapshots=self.snapshots(run_id),
        )

    # -- export ------------------------------------------------------------------------------
    def _table(self, run_id: int) -> tuple[list[str], list[Sequence[Any]]]:
        nz, nh = self._run_dims(run_id)
        cols = (
            ["k", "time_s"]
            + [f"T{z + 1}_c" for z in range(nz)]
            + [f"r{z + 1}_c" for z in range(nz)]
            + [f"P{h + 1}_w" for h in range(nh)]
            # row k holds the controller's prediction, made at sample k, of T at sample k + 1
            + [f"Tnext_pred{z + 1}_c" for z in range(nz)]
            + [f"d{z + 1}_c" for z in range(nz)]
            + ["status", "iterations", "solve_time_s", "step_time_s", "fallback", "max_slack"]
        )
        rows: list[Sequence[Any]] = []
        for s in self.iter_samples(run_id):
            pred = s.predicted_c if s.predicted_c is not None else np.full(nz, np.nan)
            dist = s.disturbance_c if s.disturbance_c is not None else np.full(nz, np.nan)
            rows.append(
                [s.k, s.time_s, *s.temperatures_c.tolist(), *s.reference_c.tolist(), *s.powers_w.tolist(),
                 *pred.tolist(), *dist.tolist(), s.status, s.iterations, s.solve_time_s, s.step_time_s,
                 int(s.fallback), s.max_slack]
            )
        return cols, rows

    def export_csv(self, run_id: int, path: str | Path) -> Path:
        """One row per sample; column names carry units. ``Tnext_predZ_c`` on row k is the prediction,
        made at sample k, of zone Z at sample k + 1 (compare with ``TZ_c`` on row k + 1); NaN marks a
        missing prediction (a fallback step)."""
        cols, rows = self._table(self.resolve(run_id))
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(cols)
            w.writerows([[repr(v) if isinstance(v, float) else v for v in row] for row in rows])
        return path

    def export_parquet(self, run_id: int, path: str | Path) -> Path:
        """Same columns as the CSV, plus the run metadata as Parquet key-value metadata."""
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError:
            raise ImportError(
                "Parquet export needs pyarrow, which is not installed: pip install 'thermorust[export]' (or pyarrow)"
            ) from None
        run_id = self.resolve(run_id)
        cols, rows = self._table(run_id)
        columns = list(zip(*rows)) if rows else [[] for _ in cols]
        arrays = {}
        for name, values in zip(cols, columns):
            if name == "status":
                arrays[name] = pa.array(list(values), type=pa.string())
            elif name in ("k", "iterations", "fallback"):
                arrays[name] = pa.array(list(values), type=pa.int64())
            else:
                arrays[name] = pa.array(list(values), type=pa.float64())
        table = pa.table(arrays)
        info = self.run_info(run_id)
        meta = {b"thermorust_run": json.dumps(info, default=str).encode("utf-8")}
        table = table.replace_schema_metadata(meta)
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, str(path))
        return path
