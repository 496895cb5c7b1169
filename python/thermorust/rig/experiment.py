"""The identification experiment on a rig: planned, bounded, logged sample by sample, resumable.

The excitation is planned once from its seed (``plan.json``) and every sample is committed to
``experiment.sqlite`` as it is taken (SQLite WAL: a killed process loses nothing committed).
Started again with the same plan, the experiment continues from the first missing sample in a new
session; a session may be on another day or another sheet. The fit treats each session's
contiguous samples as a separate experiment, so no regressor spans a gap.

Bounded by the rig's limits: before each sample the planned powers are scaled by
``clip((limit - hottest pixel) / margin, 0, 1)``, ``limit`` being the lower of the
over-temperature interlock and the top of the camera's range; the applied (not the planned)
powers are logged and fitted.
"""

from __future__ import annotations

import json
import sqlite3
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from thermorust.errors import UserInputError
from thermorust.identification.dataset import Dataset
from thermorust.identification.excitation import Excitation, coverage_levels, random_levels, staircase_for_length
from thermorust.identification.narx import FitOptions, NarxModel, fit_narx
from thermorust.plant.camera import counts_to_celsius
from thermorust.plant.protocol import Plant, PlantStopped

LOG_SCHEMA = "thermorust.identification_log"
LOG_VERSION = 1
MIN_SEGMENT = 20  # shorter sessions are kept in the log but not fitted

Say = Callable[[str], None]


def plan_excitation(kind: str, n_heaters: int, n_samples: int, seed: int, p_max_w: float) -> Excitation:
    if kind == "random-levels":
        return random_levels(n_heaters, n_samples, seed, p_max_w=p_max_w)
    if kind == "staircase":
        return staircase_for_length(n_heaters, n_samples, seed, p_max_w=p_max_w)
    if kind == "coverage":  # p_max_w is the rig's configured safe maximum: it bounds the covered range
        return coverage_levels(n_heaters, n_samples, seed, p_max_w=p_max_w)
    raise UserInputError(f"excitation = {kind!r} on a rig: allowed coverage, random-levels, staircase")


def derate(hottest_c: float, limit_c: float, margin_c: float) -> float:
    """Power factor 1 below ``limit - margin``, falling linearly to 0 at the limit."""
    return float(np.clip((limit_c - hottest_c) / margin_c, 0.0, 1.0))


class ExperimentLog:
    """``experiment.sqlite``: the plan, the sessions and every sample (k, session, t, y, u, factor)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.db = sqlite3.connect(self.path, isolation_level=None)
        self.db.execute("PRAGMA journal_mode=WAL")
        self.db.execute("PRAGMA synchronous=FULL")
        self.db.executescript(
            """
            CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
            CREATE TABLE IF NOT EXISTS sessions (session INTEGER PRIMARY KEY, started_unix REAL NOT NULL,
                first_k INTEGER NOT NULL, status TEXT NOT NULL);
            CREATE TABLE IF NOT EXISTS samples (k INTEGER PRIMARY KEY, session INTEGER NOT NULL,
                time_s REAL NOT NULL, outputs_c TEXT NOT NULL, inputs_w TEXT NOT NULL, factor REAL NOT NULL);
            """
        )

    def plan(self) -> dict[str, Any] | None:
        row = self.db.execute("SELECT value FROM meta WHERE key='plan'").fetchone()
        return None if row is None else dict(json.loads(row[0]))

    def set_plan(self, plan: dict[str, Any]) -> None:
        self.db.execute("INSERT INTO meta VALUES ('schema', ?)", (json.dumps([LOG_SCHEMA, LOG_VERSION]),))
        self.db.execute("INSERT INTO meta VALUES ('plan', ?)", (json.dumps(plan),))

    def next_k(self) -> int:
        """The first missing sample index (samples are taken in order)."""
        row = self.db.execute("SELECT MAX(k) FROM samples").fetchone()
        return 0 if row[0] is None else int(row[0]) + 1

    def new_session(self, first_k: int) -> int:
        cur = self.db.execute(
            "INSERT INTO sessions (started_unix, first_k, status) VALUES (?, ?, 'running')", (time.time(), first_k)
        )
        return int(cur.lastrowid or 0)

    def end_session(self, session: int, status: str) -> None:
        self.db.execute("UPDATE sessions SET status=? WHERE session=?", (status, session))

    def append(self, k: int, session: int, t: float, y: npt.ArrayLike, u: npt.ArrayLike, factor: float) -> None:
        self.db.execute(
            "INSERT INTO samples VALUES (?, ?, ?, ?, ?, ?)",
            (k, session, t, json.dumps(np.asarray(y).tolist()), json.dumps(np.asarray(u).tolist()), factor),
        )

    def sessions(self) -> list[dict[str, Any]]:
        rows = self.db.execute("SELECT session, started_unix, first_k, status FROM sessions ORDER BY session")
        return [dict(zip(("session", "started_unix", "first_k", "status"), r, strict=True)) for r in rows]

    def segments(self) -> list[tuple[int, npt.NDArray[np.int64], npt.NDArray[np.float64], npt.NDArray[np.float64]]]:
        """(session, k, outputs, inputs) of each contiguous run of samples within one session."""
        rows = self.db.execute("SELECT k, session, outputs_c, inputs_w FROM samples ORDER BY k").fetchall()
        out = []
        start = 0
        for i in range(1, len(rows) + 1):
            if i == len(rows) or rows[i][1] != rows[i - 1][1] or rows[i][0] != rows[i - 1][0] + 1:
                part = rows[start:i]
                ks = np.array([r[0] for r in part], dtype=np.int64)
                y = np.array([json.loads(r[2]) for r in part], dtype=np.float64)
                u = np.array([json.loads(r[3]) for r in part], dtype=np.float64)
                out.append((int(part[0][1]), ks, y, u))
                start = i
        return out

    def close(self) -> None:
        self.db.close()


@dataclass
class RigIdentified:
    n_samples: int
    sessions: int
    segments_fitted: int
    model: NarxModel | None
    model_path: Path | None
    dataset_paths: list[Path]
    status: str


def run_identification(
    plant: Plant,
    out_dir: Path,
    n_samples: int,
    seed: int,
    *,
    excitation: str = "random-levels",
    limit_c: float,
    margin_c: float,
    linear: bool = False,
    time_scale: float = 1.0,
    progress: bool = False,
    say: Say = lambda _: None,
) -> RigIdentified:
    """Run (or continue) the planned excitation on ``plant``, then fit on every session's segment."""
    out_dir.mkdir(parents=True, exist_ok=True)
    exc = plan_excitation(excitation, plant.n_heaters, n_samples, seed, plant.p_max_w)
    plan = {
        "excitation": excitation,
        "n_samples": n_samples,
        "seed": seed,
        "sample_time_s": exc.sample_time_s,
        "p_max_w": plant.p_max_w,
        "n_heaters": plant.n_heaters,
        "n_zones": plant.n_zones,
    }
    log = ExperimentLog(out_dir / "experiment.sqlite")
    status = "completed"
    try:
        stored = log.plan()
        if stored is None:
            log.set_plan(plan)
            (out_dir / "plan.json").write_text(json.dumps(plan, indent=2) + "\n", encoding="utf-8")
        elif stored != plan:
            diff = {k: (stored.get(k), plan[k]) for k in plan if stored.get(k) != plan[k]}
            raise UserInputError(
                f"{out_dir} holds an experiment with another plan (stored vs given: {diff}); use another --out "
                "or the same --samples/--seed/--excitation"
            )
        k0 = log.next_k()
        ts = exc.sample_time_s
        if k0 < n_samples:
            remaining = n_samples - k0
            say(
                f"  identification on the rig: samples {k0}..{n_samples - 1} ({remaining} x {ts:g} s = "
                f"{remaining * ts / 3600:.2f} h lab time, about {remaining * ts / time_scale / 60:.1f} min wall)"
                + (f", continuing session {len(log.sessions()) + 1}" if k0 else "")
            )
            session = log.new_session(k0)
            steps: Any = range(k0, n_samples)
            if progress:
                from tqdm import tqdm

                steps = tqdm(steps, total=n_samples, initial=k0, desc="identification", unit="sample")
            try:
                with plant:
                    plant.reset()
                    for k in steps:
                        y = np.asarray(plant.zone_temperatures(), dtype=np.float64)
                        hottest = float(counts_to_celsius(plant.read_frame(), plant.kelvin_per_count).max())
                        factor = derate(hottest, limit_c, margin_c)
                        u = exc.powers_w[k] * factor
                        plant.apply(u)
                        log.append(k, session, plant.time_s, y, u, factor)
                        plant.advance(ts)
            except PlantStopped as err:
                status = err.status
                say(f"  stopped by the rig: {err}; run the same command again to continue")
            except BaseException:
                log.end_session(session, "interrupted")
                raise
            finally:
                if progress:
                    steps.close()
            log.end_session(session, status)
        if log.next_k() < n_samples:
            return RigIdentified(log.next_k(), len(log.sessions()), 0, None, None, [], status)
        return _fit(log, exc, plant, out_dir, linear, say)
    finally:
        log.close()


def _fit(log: ExperimentLog, exc: Excitation, plant: Plant, out_dir: Path, linear: bool, say: Say) -> RigIdentified:
    segments = log.segments()
    datasets = []
    for session, ks, y, u in segments:
        if len(ks) < MIN_SEGMENT:
            say(f"  session {session}: samples {ks[0]}..{ks[-1]} too short to fit ({len(ks)} < {MIN_SEGMENT})")
            continue
        datasets.append(
            Dataset(
                u,
                y,
                exc.sample_time_s,
                json.dumps(plant.configuration()),
                exc.seed,
                -1 if plant.seed is None else int(plant.seed),
                exc.to_json(),
            )
        )
    if not datasets:
        raise UserInputError(f"no session of {MIN_SEGMENT} samples or more in {log.path} to fit")
    paths = []
    for i, ds in enumerate(datasets[:-1]):
        paths.append(out_dir / f"dataset_{i + 1}.npz")
        ds.save(paths[-1])
    paths.append(out_dir / "dataset.npz")  # the last segment: its tail validates the model
    datasets[-1].save(paths[-1])
    model = fit_narx(datasets, FitOptions(nonlinear=not linear))
    model_path = out_dir / "model.json"
    model.save(model_path)
    say(f"  NARX fit on {len(datasets)} segment(s) ({sum(d.n_samples for d in datasets)} samples)")
    return RigIdentified(log.next_k(), len(log.sessions()), len(datasets), model, model_path, paths, "completed")
