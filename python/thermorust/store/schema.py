"""The run store's SQLite schema, its version, and the migration from every older version.

Version 2: a sample row holds what every run has (time, zone temperatures, references, heater
powers, status, step time, fallback flag) plus a JSON object of the controller's named signals;
each run row declares its signals (name -> size, unit, description, CSV column). Version 1 had
NARX-MPC columns (predicted_c, disturbance_c, iterations, solve_time_s, max_slack) in every
sample row; :func:`migrate` moves them into named signals, in one transaction.

Version 3 adds ``stop_requests``: at most one row per run, written by an operator's tool (the
live view, ``thermorust watch``) and polled by the closed-loop runner once per sample period.
A version-2 store gains the empty table when opened.
"""

from __future__ import annotations

import json
import sqlite3

SCHEMA_VERSION = 3

SAMPLES_DDL = """
CREATE TABLE IF NOT EXISTS samples (
    run_id INTEGER NOT NULL REFERENCES runs(run_id),
    k INTEGER NOT NULL,
    time_s REAL NOT NULL,
    temperatures_c TEXT NOT NULL,
    reference_c TEXT NOT NULL,
    powers_w TEXT NOT NULL,
    status TEXT NOT NULL,
    step_time_s REAL NOT NULL,
    fallback INTEGER NOT NULL,
    signals_json TEXT NOT NULL DEFAULT '{}',
    PRIMARY KEY (run_id, k)
);
"""

STOP_REQUESTS_DDL = """
CREATE TABLE IF NOT EXISTS stop_requests (
    run_id INTEGER PRIMARY KEY REFERENCES runs(run_id),
    requested_utc TEXT NOT NULL,
    source TEXT NOT NULL
);
"""

SCHEMA = (
    """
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
    metrics_json TEXT,
    signals_json TEXT NOT NULL DEFAULT '{}'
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
    + SAMPLES_DDL
    + STOP_REQUESTS_DDL
)

# The signals a version-1 run carried, declared as the NARX-MPC controller declares them.
V1_SIGNALS = {
    "predicted_c": {
        "size": "zones",
        "unit": "C",
        "column": "Tnext_pred{i}_c",
        "description": "model prediction, made at this sample, of the next sample's zone temperatures",
    },
    "disturbance_c": {
        "size": "zones",
        "unit": "C",
        "column": "d{i}_c",
        "description": "output-disturbance estimate held over the horizon",
    },
    "iterations": {
        "size": "scalar",
        "unit": "1",
        "column": "iterations",
        "dtype": "int",
        "description": "QP solver iterations",
    },
    "solve_time_s": {
        "size": "scalar",
        "unit": "s",
        "column": "solve_time_s",
        "description": "wall time of the QP solve",
    },
    "max_slack": {
        "size": "scalar",
        "unit": "C",
        "column": "max_slack",
        "description": "largest slack of the soft output bound",
    },
}


def migrate(db: sqlite3.Connection, version: int) -> int:
    """Bring a store of ``version`` up to :data:`SCHEMA_VERSION` in one transaction; returns the
    version it had. A store newer than this code is refused."""
    if version == SCHEMA_VERSION:
        return version
    if version > SCHEMA_VERSION or version < 1:
        raise ValueError(f"run store schema_version {version}; this thermorust reads versions 1..{SCHEMA_VERSION}")
    db.execute("BEGIN IMMEDIATE")
    try:
        # another process may have migrated it while this one waited for the lock
        current = int(db.execute("SELECT value FROM store_meta WHERE key='schema_version'").fetchone()[0])
        if current == 1:
            _v1_to_v2(db)
            current = 2
        if current == 2:
            _v2_to_v3(db)
        db.execute("COMMIT")
    except BaseException:
        db.execute("ROLLBACK")
        raise
    return version


def _v1_to_v2(db: sqlite3.Connection) -> None:
    db.execute("ALTER TABLE runs ADD COLUMN signals_json TEXT NOT NULL DEFAULT '{}'")
    db.execute("UPDATE runs SET signals_json = ?", (json.dumps(V1_SIGNALS),))
    db.execute("ALTER TABLE samples RENAME TO samples_v1")
    db.execute(SAMPLES_DDL)
    rows = db.execute(
        "SELECT run_id, k, time_s, temperatures_c, reference_c, powers_w, status, step_time_s, fallback,"
        " predicted_c, disturbance_c, iterations, solve_time_s, max_slack FROM samples_v1 ORDER BY run_id, k"
    )
    out = []
    for *core, predicted, disturbance, iterations, solve_time_s, max_slack in rows:
        signals: dict[str, object] = {"iterations": int(iterations), "solve_time_s": float(solve_time_s)}
        if max_slack is not None:  # a NaN slack was stored as NULL
            signals["max_slack"] = float(max_slack)
        for name, text in (("predicted_c", predicted), ("disturbance_c", disturbance)):
            if text is not None:  # NULL: no prediction at that step (a fallback)
                signals[name] = json.loads(text)
        out.append((*core, json.dumps(signals)))
    db.executemany("INSERT INTO samples VALUES (?,?,?,?,?,?,?,?,?,?)", out)
    db.execute("DROP TABLE samples_v1")
    db.execute("UPDATE store_meta SET value = '2' WHERE key = 'schema_version'")


def _v2_to_v3(db: sqlite3.Connection) -> None:
    db.execute(STOP_REQUESTS_DDL)
    db.execute("UPDATE store_meta SET value = '3' WHERE key = 'schema_version'")
