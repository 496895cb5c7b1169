"""Run store: an embedded SQLite historian for closed-loop runs.

One database file holds many runs. Each run has its metadata (scenario, plant configuration,
controller settings, sha256 of the model file, package version, start/end time, status, metrics,
the controller's declared signals) and one row per control sample: what every run has (zone
temperatures, references, heater powers, status, step time, fallback flag) plus the named signals
of its controller (an MPC's prediction and solver figures, a PI's integrator state), plus 2-D
snapshots (camera image, simulated sheet).

Durability: WAL journal, ``synchronous=FULL`` and one transaction per sample, so killing the
process mid-run loses at most the sample in flight; every committed sample is intact. Vectors are
JSON arrays (exact: Python writes floats with ``repr``), 2-D fields are little-endian float32
blobs with their shape. Nothing is pickled. A store written by an older version is migrated when
opened (:mod:`thermorust.store.schema`).
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import logging
import math
import sqlite3
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from thermorust.store.schema import SCHEMA, SCHEMA_VERSION, migrate
from thermorust.store.signals import SignalSpec, SignalValue

log = logging.getLogger(__name__)
STORE_SCHEMA_VERSION = SCHEMA_VERSION
RUN_STATUSES = (
    "running",
    "completed",
    "failed",
    "interrupted",  # Ctrl-C
    "stopped by operator",  # thermorust watch
    # the rig (thermorust.rig.interlocks): heaters off, the run ended by the plant itself
    "terminated",  # SIGTERM
    "overrun",
    "interlock_over_temperature",
    "interlock_camera_silent",
    "interlock_camera_frozen",
    "interlock_link_lost",
    "interlock_watchdog",
    "stopped safely",  # the controller could not go on (no valid frame): heaters off
)


@dataclass(frozen=True)
class Sample:
    """One control sample: what was measured at ``time_s``, what the controller decided, and the
    controller's named signals of that step."""

    k: int
    time_s: float
    temperatures_c: npt.NDArray[np.float64]
    reference_c: npt.NDArray[np.float64]
    powers_w: npt.NDArray[np.float64]
    status: str = "ok"
    step_time_s: float = 0.0
    fallback: bool = False
    signals: Mapping[str, SignalValue] = field(default_factory=dict)


@dataclass
class RunData:
    """A run's samples as arrays ([N] or [N, Z] / [N, H]) plus its metadata row.

    ``signals[name]`` is [N] for a scalar signal and [N, n] for a vector one, NaN where a step
    did not report it; ``signal_specs`` says what each is.
    """

    info: dict[str, Any]
    k: npt.NDArray[np.int64]
    time_s: npt.NDArray[np.float64]
    temperatures_c: npt.NDArray[np.float64]
    reference_c: npt.NDArray[np.float64]
    powers_w: npt.NDArray[np.float64]
    status: list[str]
    step_time_s: npt.NDArray[np.float64]
    fallback: npt.NDArray[np.bool_]
    signal_specs: dict[str, SignalSpec] = field(default_factory=dict)
    signals: dict[str, npt.NDArray[np.float64]] = field(default_factory=dict)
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
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


def _vec(name: str, value: npt.ArrayLike, n: int) -> str:
    a = np.asarray(value, dtype=np.float64)
    if a.shape != (n,):
        raise ValueError(f"sample field {name} must have shape ({n},), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"sample field {name} has non-finite entries: {a.tolist()}")
    return json.dumps(a.tolist())


def _signals_json(signals: Mapping[str, SignalValue], specs: Mapping[str, SignalSpec], nz: int, nh: int) -> str:
    out: dict[str, Any] = {}
    for name, value in signals.items():
        spec = specs.get(name)
        if spec is None:
            raise ValueError(f"sample signal {name!r} is not declared for this run (declared: {sorted(specs)})")
        if spec.size == "scalar":
            v = value.item() if isinstance(value, np.ndarray) and value.size == 1 else value
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise ValueError(f"sample signal {name!r} = {value!r} must be a number")
            if not math.isfinite(float(v)):
                raise ValueError(f"sample signal {name!r} = {v!r} must be finite")
            out[name] = int(v) if spec.dtype == "int" else float(v)
        else:
            out[name] = json.loads(_vec(f"signal {name}", value, spec.length(nz, nh)))
    return json.dumps(out)


class RunStore:
    """A SQLite file of runs. Use as a context manager or call :meth:`close`."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if self.path.exists() and self.path.is_dir():
            raise ValueError(f"run store path {str(self.path)!r} is a directory; give a .sqlite file path")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._db: sqlite3.Connection | None = sqlite3.connect(str(self.path), isolation_level=None, timeout=30.0)
        try:
            version = self._initialise()
            if version != SCHEMA_VERSION:
                migrate(self.db, version)
                log.info("run store %s migrated from schema_version %d to %d", self.path, version, SCHEMA_VERSION)
        except sqlite3.DatabaseError as err:
            self.close()
            raise ValueError(f"{str(self.path)!r} is not a thermorust run store: {err}") from None
        except ValueError as err:
            self.close()
            raise ValueError(f"run store {str(self.path)!r}: {err}") from None
        except BaseException:
            self.close()
            raise
        self._dims: dict[int, tuple[int, int]] = {}
        self._specs: dict[int, dict[str, SignalSpec]] = {}

    @property
    def db(self) -> sqlite3.Connection:
        if self._db is None:
            raise ValueError(f"run store {str(self.path)!r} is closed")
        return self._db

    def _initialise(self, timeout_s: float = 30.0) -> int:
        """WAL mode, schema, schema version; returns the stored version.

        Another process (a live run, a reader) may be creating the same new store at this moment.
        Switching to WAL can answer "database is locked" without waiting on the busy timeout, so
        creation is retried until ``timeout_s``; INSERT OR IGNORE lets only the first writer win.
        An older store is migrated afterwards.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self.db.execute("PRAGMA journal_mode=WAL")
                self.db.execute("PRAGMA synchronous=FULL")
                self.db.execute("PRAGMA foreign_keys=ON")
                self.db.executescript(SCHEMA)  # IF NOT EXISTS: an older store keeps its tables as they are
                self.db.execute("INSERT OR IGNORE INTO store_meta VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),))
                row = self.db.execute("SELECT value FROM store_meta WHERE key='schema_version'").fetchone()
                return int(row[0])
            except sqlite3.OperationalError as err:
                if "locked" not in str(err) or time.monotonic() > deadline:
                    raise
                time.sleep(0.01)

    # -- context manager ---------------------------------------------------------------------
    def __enter__(self) -> RunStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._db is not None:
            self._db.close()
            self._db = None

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
        signals: Mapping[str, SignalSpec] | None = None,
        model_path: str | Path | None = None,
        model_sha256: str | None = None,
        package_version: str | None = None,
    ) -> int:
        """Register a run (status ``running``) with the named signals its samples may carry."""
        if package_version is None:
            from thermorust import __version__ as package_version
        if model_path is not None and model_sha256 is None:
            model_sha256 = sha256_file(model_path)
        if n_zones < 1 or n_heaters < 1:
            raise ValueError(f"n_zones = {n_zones} and n_heaters = {n_heaters} must be >= 1")
        specs = dict(signals or {})
        cur = self.db.execute(
            "INSERT INTO runs (scenario_name, scenario_json, plant_kind, plant_config_json, controller_json,"
            " model_path, model_sha256, package_version, n_zones, n_heaters, sample_time_s, started_utc, status,"
            " signals_json) VALUES (?,?,?,?,?,?,?,?,?,?,?,?, 'running', ?)",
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
                json.dumps({name: spec.to_dict() for name, spec in specs.items()}),
            ),
        )
        run_id = int(cur.lastrowid or 0)
        self._dims[run_id] = (int(n_zones), int(n_heaters))
        self._specs[run_id] = specs
        return run_id

    def _run_dims(self, run_id: int) -> tuple[int, int]:
        if run_id not in self._dims:
            row = self.db.execute("SELECT n_zones, n_heaters FROM runs WHERE run_id=?", (run_id,)).fetchone()
            if row is None:
                raise ValueError(f"run {run_id} does not exist in {str(self.path)!r}")
            self._dims[run_id] = (int(row[0]), int(row[1]))
        return self._dims[run_id]

    def signal_specs(self, run_id: int) -> dict[str, SignalSpec]:
        """The named signals declared for a run, in declaration order."""
        if run_id not in self._specs:
            self._run_dims(run_id)
            (text,) = self.db.execute("SELECT signals_json FROM runs WHERE run_id=?", (run_id,)).fetchone()
            self._specs[run_id] = {name: SignalSpec.from_dict(d) for name, d in json.loads(text).items()}
        return self._specs[run_id]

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
            str(s.status),
            float(s.step_time_s),
            int(bool(s.fallback)),
            _signals_json(s.signals, self.signal_specs(run_id), nz, nh),
        )
        with self.db:  # BEGIN ... COMMIT around the single insert
            self.db.execute("BEGIN")
            self.db.execute("INSERT INTO samples VALUES (?,?,?,?,?,?,?,?,?,?)", row)

    def add_snapshot(self, run_id: int, time_s: float, kind: str, field_c: npt.ArrayLike) -> None:
        """Store a 2-D temperature field (deg C), e.g. the camera image or the simulated sheet."""
        a = np.asarray(field_c, dtype="<f4")
        if a.ndim != 2:
            raise ValueError(f"snapshot {kind!r} must be a 2-D field, got shape {a.shape}")
        self._run_dims(run_id)
        with self.db:
            self.db.execute("BEGIN")
            self.db.execute(
                "INSERT OR REPLACE INTO snapshots VALUES (?,?,?,?,?,?)",
                (run_id, float(time_s), str(kind), a.shape[0], a.shape[1], a.tobytes()),
            )

    def finish_run(self, run_id: int, status: str, metrics: dict[str, Any] | None = None) -> None:
        if status not in RUN_STATUSES:
            raise ValueError(f"run status {status!r} is not one of {RUN_STATUSES}")
        self._run_dims(run_id)
        with self.db:
            self.db.execute("BEGIN")
            self.db.execute(
                "UPDATE runs SET status=?, finished_utc=?, metrics_json=? WHERE run_id=?",
                (status, _utc_now(), None if metrics is None else json.dumps(metrics), run_id),
            )

    # -- the operator's stop request (schema version 3) ---------------------------------------
    def request_stop(self, run_id: int, source: str) -> bool:
        """Ask the runner of a running run to turn every heater off and end the run; the runner
        polls :meth:`stop_requested` once per sample period. Returns False if the run is not
        running (nothing is written) or already has a request (the first one is kept)."""
        self._run_dims(run_id)
        with self.db:
            self.db.execute("BEGIN IMMEDIATE")
            (status,) = self.db.execute("SELECT status FROM runs WHERE run_id=?", (run_id,)).fetchone()
            if status != "running":
                return False
            cur = self.db.execute(
                "INSERT OR IGNORE INTO stop_requests VALUES (?,?,?)", (run_id, _utc_now(), str(source))
            )
            return cur.rowcount == 1

    def stop_requested(self, run_id: int) -> dict[str, str] | None:
        """The stop request of a run (requested_utc, source), or None."""
        row = self.db.execute("SELECT requested_utc, source FROM stop_requests WHERE run_id=?", (run_id,)).fetchone()
        return None if row is None else {"requested_utc": str(row[0]), "source": str(row[1])}

    # -- reading -----------------------------------------------------------------------------
    def run_ids(self) -> list[int]:
        return [int(r[0]) for r in self.db.execute("SELECT run_id FROM runs ORDER BY run_id")]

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
        cur = self.db.execute("SELECT * FROM runs WHERE run_id=?", (run_id,))
        row = cur.fetchone()
        if row is None:
            raise ValueError(f"run {run_id} does not exist in {str(self.path)!r}")
        info = dict(zip([d[0] for d in cur.description], row, strict=False))
        for key in ("scenario_json", "plant_config_json", "controller_json", "metrics_json", "signals_json"):
            text = info.pop(key)
            info[key[: -len("_json")]] = None if text is None else json.loads(text)
        info["n_samples"] = int(self.db.execute("SELECT COUNT(*) FROM samples WHERE run_id=?", (run_id,)).fetchone()[0])
        return info

    def iter_samples(self, run_id: int) -> Iterator[Sample]:
        self._run_dims(run_id)
        specs = self.signal_specs(run_id)
        for row in self.db.execute(
            "SELECT k, time_s, temperatures_c, reference_c, powers_w, status, step_time_s, fallback, signals_json"
            " FROM samples WHERE run_id=? ORDER BY k",
            (run_id,),
        ):
            raw = json.loads(row[8])
            signals: dict[str, SignalValue] = {
                name: (v if specs[name].size == "scalar" else np.asarray(v, dtype=np.float64))
                for name, v in raw.items()
            }
            yield Sample(
                k=int(row[0]),
                time_s=float(row[1]),
                temperatures_c=np.asarray(json.loads(row[2]), dtype=np.float64),
                reference_c=np.asarray(json.loads(row[3]), dtype=np.float64),
                powers_w=np.asarray(json.loads(row[4]), dtype=np.float64),
                status=str(row[5]),
                step_time_s=float(row[6]),
                fallback=bool(row[7]),
                signals=signals,
            )

    def snapshots(self, run_id: int) -> list[tuple[float, str, npt.NDArray[np.float32]]]:
        self._run_dims(run_id)
        out = []
        for t, kind, ny, nx, data in self.db.execute(
            "SELECT time_s, kind, ny, nx, data FROM snapshots WHERE run_id=? ORDER BY time_s, kind", (run_id,)
        ):
            out.append((float(t), str(kind), np.frombuffer(data, dtype="<f4").reshape(int(ny), int(nx)).copy()))
        return out

    def load_run(self, run_id: int) -> RunData:
        info = self.run_info(run_id)
        nz, nh = self._run_dims(run_id)
        specs = self.signal_specs(run_id)
        samples = list(self.iter_samples(run_id))
        n = len(samples)

        def stack(rows: list[npt.NDArray[np.float64]], width: int) -> npt.NDArray[np.float64]:
            return np.vstack(rows) if rows else np.zeros((0, width))

        signals: dict[str, npt.NDArray[np.float64]] = {}
        for name, spec in specs.items():
            width = spec.length(nz, nh)
            a = np.full((n, width), np.nan)
            for i, s in enumerate(samples):
                if name in s.signals:
                    a[i] = np.asarray(s.signals[name], dtype=np.float64).reshape(-1)
            signals[name] = a[:, 0] if spec.size == "scalar" else a
        return RunData(
            info=info,
            k=np.array([s.k for s in samples], dtype=np.int64),
            time_s=np.array([s.time_s for s in samples], dtype=np.float64),
            temperatures_c=stack([s.temperatures_c for s in samples], nz),
            reference_c=stack([s.reference_c for s in samples], nz),
            powers_w=stack([s.powers_w for s in samples], nh),
            status=[s.status for s in samples],
            step_time_s=np.array([s.step_time_s for s in samples], dtype=np.float64),
            fallback=np.array([s.fallback for s in samples], dtype=bool),
            signal_specs=specs,
            signals=signals,
            snapshots=self.snapshots(run_id),
        )

    # -- export ------------------------------------------------------------------------------
    def export_csv(self, run_id: int | str, path: str | Path) -> Path:
        """One row per sample (see :func:`thermorust.store.export.export_csv`)."""
        from thermorust.store.export import export_csv

        return export_csv(self, self.resolve(run_id), path)

    def export_parquet(self, run_id: int | str, path: str | Path) -> Path:
        """Same columns as the CSV, plus the run metadata (see :func:`thermorust.store.export.export_parquet`)."""
        from thermorust.store.export import export_parquet

        return export_parquet(self, self.resolve(run_id), path)
