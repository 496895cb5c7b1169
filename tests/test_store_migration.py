"""A run store written by schema version 1 (the code before named signals) opens, reports and
exports the same after its migration to version 2.

``fixtures/store_v1.sqlite.gz`` is a 1080 s paper-sim closed loop stored by that code, and
``fixtures/store_v1_run1.csv.gz`` is the CSV that code exported from it: the expected values come
from the old code, not from the migration under test.
"""

from __future__ import annotations

import csv
import gzip
import math
import shutil
import sqlite3
from pathlib import Path

import pytest

from thermorust.analysis.report import run_metrics
from thermorust.store.run_store import RunStore
from thermorust.store.schema import SCHEMA_VERSION

FIXTURES = Path(__file__).parent / "fixtures"


@pytest.fixture()
def v1_store(tmp_path: Path) -> Path:
    path = tmp_path / "v1.sqlite"
    with gzip.open(FIXTURES / "store_v1.sqlite.gz", "rb") as src, open(path, "wb") as dst:
        shutil.copyfileobj(src, dst)
    with sqlite3.connect(path) as db:  # the fixture really is version 1
        assert db.execute("SELECT value FROM store_meta WHERE key='schema_version'").fetchone() == ("1",)
    return path


def _old_csv() -> list[dict[str, str]]:
    with gzip.open(FIXTURES / "store_v1_run1.csv.gz", "rt", encoding="utf-8", newline="") as fh:
        return list(csv.DictReader(fh))


def _same_cell(new: str, old: str) -> bool:
    try:
        a, b = float(new), float(old)
    except ValueError:
        return new == old
    return (math.isnan(a) and math.isnan(b)) or a == b


def test_a_version_1_store_exports_the_same_csv_after_migration(v1_store: Path, tmp_path: Path) -> None:
    with RunStore(v1_store) as store:
        out = store.export_csv(1, tmp_path / "new.csv")
    with open(out, newline="", encoding="utf-8") as fh:
        new = list(csv.DictReader(fh))
    old = _old_csv()
    assert len(new) == len(old) == 181
    assert sorted(new[0]) == sorted(old[0])  # same columns (order: core columns, then signals)
    for k, (a, b) in enumerate(zip(new, old, strict=False)):
        bad = [c for c in b if not _same_cell(a[c], b[c])]
        assert not bad, (k, bad[:5])


def test_a_version_1_store_reports_the_same_metrics(v1_store: Path, tmp_path: Path) -> None:
    with RunStore(v1_store) as store:
        run = store.load_run(1)
        stored = run.info["metrics"]  # written by the version-1 code when the run ended
        assert run.info["status"] == "completed" and run.n_samples == 181
        assert sorted(run.signals) == ["disturbance_c", "iterations", "max_slack", "predicted_c", "solve_time_s"]
        assert run_metrics(run) == stored
    with sqlite3.connect(v1_store) as db:
        assert db.execute("SELECT value FROM store_meta WHERE key='schema_version'").fetchone() == (
            str(SCHEMA_VERSION),
        )
        cols = [r[1] for r in db.execute("PRAGMA table_info(samples)")]
        assert "predicted_c" not in cols and "signals_json" in cols


def test_migration_is_done_once_and_a_newer_store_is_refused(v1_store: Path) -> None:
    with RunStore(v1_store):
        pass
    with RunStore(v1_store) as store:  # already current: opens without migrating again
        assert store.run_info(1)["n_samples"] == 181
    with sqlite3.connect(v1_store) as db:
        db.execute("UPDATE store_meta SET value='99' WHERE key='schema_version'")
    with pytest.raises(ValueError, match=f"schema_version 99; this thermorust reads versions 1..{SCHEMA_VERSION}"):
        RunStore(v1_store)


def test_a_failed_migration_leaves_the_version_1_store_untouched(
    v1_store: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import thermorust.store.schema as schema

    def broken(db: sqlite3.Connection) -> None:
        db.execute("ALTER TABLE runs ADD COLUMN signals_json TEXT NOT NULL DEFAULT '{}'")
        raise OSError("disk full")

    monkeypatch.setattr(schema, "_v1_to_v2", broken)
    with pytest.raises(OSError, match="disk full"):
        RunStore(v1_store)
    with sqlite3.connect(v1_store) as db:
        assert db.execute("SELECT value FROM store_meta WHERE key='schema_version'").fetchone() == ("1",)
        assert "signals_json" not in [r[1] for r in db.execute("PRAGMA table_info(runs)")]
