"""Robustness studies: a grid or Monte Carlo of plant parameters, each case one closed loop.

A study file (TOML) names a base scenario, the parameters (any numeric ``PlantConfig`` key path
such as ``heaters.gap_m`` or ``environment.h_top_w_m2k``) and, per group, their values (a grid:
every combination) or distributions (Monte Carlo: ``count`` draws from ``seed``). ``[derived]``
rules set a key from another one (the paper's "h" is h_top with h_bot = h_top / 5)::

    schema_version = 1
    name = "my-study"
    scenario = "paper-sim"          # shipped name or TOML path
    duration_s = 1500.0             # optional override
    [derived]
    "environment.h_bot_w_m2k" = { from = "environment.h_top_w_m2k", factor = 0.2 }
    [[grid]]
    name = "h-d"
    fixed = { "sheet.absorptivity" = 0.8 }
    parameters = { "environment.h_top_w_m2k" = [2.5, 5.0], "heaters.gap_m" = [0.15, 0.17] }
    [[monte_carlo]]
    name = "mc"
    seed = 1
    count = 20
    parameters = { "heaters.gap_m" = { distribution = "normal", mean = 0.15, std = 0.005 } }

Execution: one ``submit``/``as_completed`` path over either a local process pool (default, one
worker per core) or a Dask distributed cluster (``scheduler="tcp://host:port"``). Each case writes
its run to ``OUT/cases/<case>.sqlite`` (the run store) and, when its result arrives, one line to
``OUT/cases.jsonl`` (flushed and fsynced); a sweep started again on the same ``OUT`` runs only the
cases that have no line. On a remote cluster the model and ``OUT`` must be on a filesystem the
workers share.

Each case first checks whether the scenario's map is reachable on that plant
(:func:`thermorust.experiments.pipeline.scenario_reachability`, the definition of
``analysis/reachability.py``); unreachable cases still run, but are reported apart and are not
counted in the controller's worst case.
"""

from __future__ import annotations

import csv
import dataclasses
import itertools
import json
import math
import os
import time
import tomllib
import typing
import uuid
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from thermorust.config.plant import _SECTIONS
from thermorust.config.scenario import Scenario
from thermorust.errors import UserInputError

STUDY_SCHEMA_VERSION = 1
STUDIES_DIR = Path(__file__).resolve().parent.parent / "config" / "studies"
CONTROLLERS = ("narx-mpc",)
LEDGER = "cases.jsonl"
# Paper's robustness worst case (overshoot < 7 C, average error < 2 C) and this project's goal.
PAPER_WORST = {"max_overshoot": 7.0, "avg_error_after_1000s": 2.0}
GOAL_WORST = {"max_overshoot": 1.0, "avg_error_after_1000s": 0.1}
ROW_METRICS = ("avg_error_after_1000s", "max_error_after_1000s", "max_overshoot", "settling_time_s", "fallback_steps")
DISTRIBUTIONS = {"uniform": ("low", "high"), "normal": ("mean", "std"), "choice": ("values",)}


# ----------------------------------------------------------------------------- study file
def _numeric_keys() -> dict[str, str]:
    """Every scalar numeric PlantConfig key path -> its type name ("float" | "int")."""
    out = {}
    for section, cls in _SECTIONS.items():
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            t = hints[f.name]
            if t in (float, int):
                out[f"{section}.{f.name}"] = t.__name__
    return out


def _check_key(key: Any, where: str) -> str:
    keys = _numeric_keys()
    if not isinstance(key, str) or key not in keys:
        raise ValueError(
            f"{where}: parameter {key!r} is not a numeric plant key; allowed: section.key of PlantConfig, "
            f"e.g. environment.h_top_w_m2k, heaters.gap_m, sheet.absorptivity, sheet.thickness_m"
        )
    return key


def _finite(where: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{where} = {v!r}: allowed a finite number")
    return float(v)


@dataclass(frozen=True)
class Derived:
    target: str
    source: str
    factor: float


@dataclass(frozen=True)
class Group:
    """One grid (every combination of ``values``) or Monte Carlo set (``count`` draws)."""

    name: str
    kind: str  # "grid" | "monte_carlo"
    parameters: dict[str, Any]  # grid: key -> list of values; MC: key -> distribution table
    fixed: dict[str, float] = field(default_factory=dict)
    seed: int = 0
    count: int = 0


@dataclass(frozen=True)
class Case:
    case_id: str
    group: str
    index: int
    params: dict[str, float]  # every plant key set in this case (varied, fixed and derived)
    varied: dict[str, float]  # the group's own parameters only (the heatmap axes)


@dataclass(frozen=True)
class Study:
    name: str
    scenario: str
    groups: tuple[Group, ...]
    derived: tuple[Derived, ...] = ()
    duration_s: float | None = None
    description: str = ""
    source_dir: Path | None = None  # a relative scenario path is read from here

    @classmethod
    def from_dict(cls, d: Any, source: str = "study", source_dir: Path | None = None) -> Study:
        if not isinstance(d, dict):
            raise ValueError(f"{source}: expected a table")
        allowed = {"schema_version", "name", "description", "scenario", "duration_s", "derived", "grid", "monte_carlo"}
        bad = sorted(set(d) - allowed)
        if bad:
            raise ValueError(f"{source}: unknown key(s) {bad}; allowed: {sorted(allowed)}")
        if d.get("schema_version") != STUDY_SCHEMA_VERSION:
            raise ValueError(f"{source}: schema_version = {d.get('schema_version')!r}; allowed {STUDY_SCHEMA_VERSION}")
        for req in ("name", "scenario"):
            if not isinstance(d.get(req), str) or not d[req]:
                raise ValueError(f"{source}: {req} must be a non-empty string, got {d.get(req)!r}")
        duration = d.get("duration_s")
        if duration is not None and _finite(f"{source}: duration_s", duration) <= 0:
            raise ValueError(f"{source}: duration_s = {duration!r}: allowed > 0")
        derived = []
        for target, rule in (d.get("derived") or {}).items():
            where = f"{source}: derived {target!r}"
            _check_key(target, where)
            if not isinstance(rule, dict) or set(rule) != {"from", "factor"}:
                raise ValueError(f"{where} = {rule!r}: allowed {{ from = KEY, factor = NUMBER }}")
            derived.append(Derived(target, _check_key(rule["from"], where), _finite(f"{where}.factor", rule["factor"])))
        groups: list[Group] = []
        for kind in ("grid", "monte_carlo"):
            tables = d.get(kind) or []
            if not isinstance(tables, list):
                raise ValueError(f"{source}: [[{kind}]] must be an array of tables")
            for i, g in enumerate(tables):
                groups.append(_group(kind, g, f"{source}: {kind}[{i}]", derived))
        if not groups:
            raise ValueError(f"{source}: no [[grid]] or [[monte_carlo]] group")
        names = [g.name for g in groups]
        if len(set(names)) != len(names):
            raise ValueError(f"{source}: group names must be unique, got {names}")
        return cls(
            d["name"], d["scenario"], tuple(groups), tuple(derived), duration, str(d.get("description", "")), source_dir
        )

    @classmethod
    def from_toml(cls, path: str | Path) -> Study:
        p = Path(path)
        if not p.is_file() and (STUDIES_DIR / f"{path}.toml").is_file():
            p = STUDIES_DIR / f"{path}.toml"  # a shipped study by name
        if not p.is_file():
            shipped = sorted(q.stem for q in STUDIES_DIR.glob("*.toml"))
            raise ValueError(f"study {str(path)!r}: no such file and not a shipped study {shipped}")
        try:
            data = tomllib.loads(p.read_text(encoding="utf-8"))
        except tomllib.TOMLDecodeError as err:
            raise ValueError(f"study file {str(p)!r} is not valid TOML: {err}") from None
        return cls.from_dict(data, f"study file {str(p)!r}", p.parent)

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "scenario": self.scenario,
            "duration_s": self.duration_s,
            "derived": [dataclasses.asdict(r) for r in self.derived],
            "groups": [dataclasses.asdict(g) for g in self.groups],
        }

    def cases(self) -> list[Case]:
        return [c for g in self.groups for c in _expand(g, self.derived)]


def _group(kind: str, g: Any, where: str, derived: list[Derived]) -> Group:
    if not isinstance(g, dict):
        raise ValueError(f"{where}: expected a table")
    allowed = {"name", "parameters", "fixed"} | ({"seed", "count"} if kind == "monte_carlo" else set())
    bad = sorted(set(g) - allowed)
    if bad:
        raise ValueError(f"{where}: unknown key(s) {bad}; allowed: {sorted(allowed)}")
    name = g.get("name")
    if not isinstance(name, str) or not name.replace("-", "").replace("_", "").isalnum():
        raise ValueError(f"{where}: name = {name!r}: allowed letters, digits, - and _")
    params = g.get("parameters")
    if not isinstance(params, dict) or not params:
        raise ValueError(f"{where}: parameters must be a non-empty table of KEY = values")
    fixed_in = g.get("fixed") or {}
    fixed = {_check_key(k, f"{where}.fixed"): _finite(f"{where}.fixed.{k}", v) for k, v in fixed_in.items()}
    targets = {r.target for r in derived}
    out: dict[str, Any] = {}
    for key, spec in params.items():
        _check_key(key, f"{where}.parameters")
        if key in fixed or key in targets:
            raise ValueError(f"{where}: parameter {key!r} is also fixed or derived; allowed in one place only")
        pw = f"{where}.parameters.{key}"
        if kind == "grid":
            if not isinstance(spec, list) or not spec:
                raise ValueError(f"{pw} = {spec!r}: allowed a non-empty list of numbers")
            vals = [_finite(f"{pw}[{i}]", v) for i, v in enumerate(spec)]
            if len(set(vals)) != len(vals):
                raise ValueError(f"{pw} = {spec!r}: values must be distinct")
            out[key] = vals
        else:
            dist = spec.get("distribution") if isinstance(spec, dict) else None
            if dist not in DISTRIBUTIONS or set(spec) != {"distribution", *DISTRIBUTIONS[dist]}:
                allowed_d = "; ".join(f"{{ distribution = '{k}', {', '.join(a)} }}" for k, a in DISTRIBUTIONS.items())
                raise ValueError(f"{pw} = {spec!r}: allowed one of {allowed_d}")
            if dist == "choice":
                if not isinstance(spec["values"], list) or not spec["values"]:
                    raise ValueError(f"{pw}.values = {spec['values']!r}: allowed a non-empty list of numbers")
                table = {"distribution": dist, "values": [_finite(f"{pw}.values", v) for v in spec["values"]]}
            else:
                a, b = (_finite(f"{pw}.{k}", spec[k]) for k in DISTRIBUTIONS[dist])
                if (dist == "uniform" and not a < b) or (dist == "normal" and not b > 0):
                    raise ValueError(f"{pw} = {spec!r}: allowed low < high (uniform) or std > 0 (normal)")
                table = {"distribution": dist, DISTRIBUTIONS[dist][0]: a, DISTRIBUTIONS[dist][1]: b}
            out[key] = table
    seed, count = g.get("seed", 0), g.get("count", 0)
    if kind == "monte_carlo":
        for k, v in (("seed", seed), ("count", count)):
            if isinstance(v, bool) or not isinstance(v, int) or v < (0 if k == "seed" else 1):
                raise ValueError(f"{where}.{k} = {v!r}: allowed an integer >= {0 if k == 'seed' else 1}")
    return Group(name, kind, out, fixed, seed, count)


def _expand(g: Group, derived: Iterable[Derived]) -> Iterator[Case]:
    keys = list(g.parameters)
    if g.kind == "grid":
        combos: Iterable[tuple[float, ...]] = itertools.product(*(g.parameters[k] for k in keys))
    else:
        rng = np.random.default_rng(g.seed)
        draws = []
        for _ in range(g.count):
            row = []
            for k in keys:
                s = g.parameters[k]
                if s["distribution"] == "uniform":
                    row.append(float(rng.uniform(s["low"], s["high"])))
                elif s["distribution"] == "normal":
                    row.append(float(rng.normal(s["mean"], s["std"])))
                else:
                    row.append(float(s["values"][int(rng.integers(len(s["values"])))]))
            draws.append(tuple(row))
        combos = draws
    for i, values in enumerate(combos):
        varied = dict(zip(keys, values, strict=True))
        params = {**g.fixed, **varied}
        for r in derived:
            if r.source in params and r.target not in params:
                params[r.target] = r.factor * params[r.source]
        yield Case(f"{g.name}-{i:04d}", g.name, i, params, varied)


def case_scenario(base: Scenario, params: dict[str, float], duration_s: float | None) -> Scenario:
    """The base scenario with the case's plant keys in its [plant] table (ambient: the scenario's)."""
    plant = json.loads(json.dumps(base.plant))
    ambient = base.ambient_c
    types = _numeric_keys()
    for key, value in params.items():
        if key == "environment.ambient_c":
            ambient = value  # plant_config() sets ambient from the scenario
            continue
        section, name = key.split(".")
        plant.setdefault(section, {})[name] = int(round(value)) if types[key] == "int" else value
    changes: dict[str, Any] = {"plant": plant, "ambient_c": ambient}
    if duration_s is not None:
        changes["duration_s"] = duration_s
    return base.with_overrides(**changes)


# ----------------------------------------------------------------------------- one case
def run_case(task: dict[str, Any]) -> dict[str, Any]:
    """Run one case (in a worker process); returns its ledger row. Plain JSON in and out."""
    from thermorust.experiments import pipeline
    from thermorust.identification.narx import NarxModel
    from thermorust.store.run_store import RunStore

    t0 = time.perf_counter()
    scenario = Scenario.from_dict(task["scenario"])
    params = task["params"]
    row: dict[str, Any] = {"case": task["case_id"], "group": task["group"], "params": params, "varied": task["varied"]}
    try:
        phases = pipeline.scenario_reachability(scenario)
    except ValueError as err:  # a parameter the plant refuses (e.g. gap outside Rust's range)
        row.update(status="invalid plant", error=str(err), reachable=None, seconds=time.perf_counter() - t0)
        return row
    reach = [p["plant"] for p in phases]
    row["reachable"] = all(r["reachable"] for r in reach)
    gaps = [g["gap_c"] for r in reach for g in r["zone_gaps"]]
    row["unreachable_way"] = (
        None
        if row["reachable"]
        else "both ways (some zones too cold, others too hot)"
        if (min(gaps) < 0 < max(gaps))
        else "too cold (needs > p_max)"
        if max(gaps) < 0
        else "too hot (needs < 0 W)"
    )
    row["reachability"] = "; ".join(r["summary"] for r in reach)
    store_path = Path(task["store_path"])
    store_path.parent.mkdir(parents=True, exist_ok=True)
    for suffix in ("", "-wal", "-shm", "-journal"):  # a case killed mid-run left a partial store
        Path(str(store_path) + suffix).unlink(missing_ok=True)
    model = NarxModel.load(task["model_path"])
    with RunStore(store_path) as store:
        result = pipeline.run_scenario(scenario, model, task["model_path"], store, overrides=task.get("overrides"))
        flags = store.load_run(result.run_id).signals.get("heater_fault")
    row.update({k: result.metrics.get(k) for k in ROW_METRICS})
    # heaters the fault detector flagged: on a perturbed plant with healthy heaters, false alarms
    last = np.nan_to_num(np.asarray(flags)[-1]) if flags is not None and len(flags) else np.zeros(0)
    row["heaters_flagged"] = [int(j) + 1 for j in np.flatnonzero(last > 0)]
    row.update(status=result.status, run_store=str(store_path), run_id=result.run_id)
    row["seconds"] = time.perf_counter() - t0
    return row


# ----------------------------------------------------------------------------- executors
class Executor:
    """The one submit/as_completed path over a local process pool or a Dask cluster."""

    def __init__(self, workers: int | None = None, scheduler: str | None = None) -> None:
        self.scheduler = scheduler
        if scheduler is not None:
            if not scheduler.startswith("tcp://"):
                raise UserInputError(f"scheduler = {scheduler!r}: allowed tcp://HOST:PORT")
            try:
                from distributed import Client
            except ImportError:
                raise UserInputError(
                    "scheduler given but the 'distributed' package is missing: pip install thermorust[sweep]"
                ) from None
            self._client = Client(scheduler, timeout="30s")
            self.workers = len(self._client.scheduler_info().get("workers", {}))
        else:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            n = workers if workers is not None else (os.cpu_count() or 1)
            if n < 1:
                raise UserInputError(f"workers = {workers!r}: allowed >= 1")
            # spawn: a fresh interpreter per worker, no forked copy of the parent's Rust state
            self._pool = ProcessPoolExecutor(n, mp_context=multiprocessing.get_context("spawn"))
            self.workers = n

    def submit(self, fn: Callable[[dict[str, Any]], dict[str, Any]], task: dict[str, Any]) -> Any:
        if self.scheduler is not None:
            return self._client.submit(fn, task, pure=False)
        return self._pool.submit(fn, task)

    def as_completed(self, futures: list[Any]) -> Iterator[Any]:
        if self.scheduler is not None:
            from distributed import as_completed

            return iter(as_completed(futures))
        from concurrent.futures import as_completed as local_completed

        return iter(local_completed(futures))

    def close(self) -> None:
        if self.scheduler is not None:
            self._client.close()
        else:
            self._pool.shutdown(wait=True, cancel_futures=True)


# ----------------------------------------------------------------------------- ledger
def read_ledger(out: Path) -> list[dict[str, Any]]:
    """Committed rows; a last line cut by a kill is ignored (its case runs again)."""
    path = out / LEDGER
    if not path.is_file():
        return []
    rows = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows


def _append(out: Path, row: dict[str, Any]) -> None:
    with open(out / LEDGER, "a", encoding="utf-8") as f:
        f.write(json.dumps(row) + "\n")
        f.flush()
        os.fsync(f.fileno())


@dataclass
class SweepResult:
    out_dir: Path
    rows: list[dict[str, Any]]
    ran: int  # cases run by this call (the rest came from the ledger)
    seconds: float
    summary_path: Path


def run_sweep(
    study: Study,
    model_path: str | Path,
    out: str | Path,
    *,
    controller: str = "narx-mpc",
    workers: int | None = None,
    scheduler: str | None = None,
    overrides: dict[str, Any] | None = None,
    progress: bool = False,
) -> SweepResult:
    """Run the study's missing cases, commit each as it arrives, then write the table, heatmaps
    and summary. A different study or model in an existing ``out`` is refused, not mixed in."""
    from thermorust.experiments.pipeline import load_scenario_for_run
    from thermorust.store.run_store import sha256_file

    if controller not in CONTROLLERS:
        raise UserInputError(f"controller = {controller!r}: allowed {list(CONTROLLERS)}")
    from thermorust.config.controller import ControllerSettings
    from thermorust.errors import user_input

    with user_input("controller settings (--set)"):  # refused here, not in every worker
        ControllerSettings().with_overrides(overrides or {})
    model = Path(model_path).resolve()
    if not model.is_file():
        raise UserInputError(f"model {str(model_path)!r}: no such file")
    out_dir = Path(out).resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    scen_arg = study.scenario
    if study.source_dir is not None and (study.source_dir / scen_arg).is_file():
        scen_arg = str(study.source_dir / scen_arg)
    base = load_scenario_for_run(scen_arg)
    ident = {
        "study": study.to_dict(),
        "scenario": base.to_dict(),
        "model_sha256": sha256_file(model),
        "controller": controller,
        "overrides": overrides or {},
    }
    ident_path = out_dir / "study.json"
    if ident_path.is_file():
        before = json.loads(ident_path.read_text(encoding="utf-8"))
        if before != json.loads(json.dumps(ident)):
            raise UserInputError(
                f"out = {str(out_dir)!r} holds a sweep of another study, scenario, model or settings; "
                "allowed: the same ones (to resume) or a new directory"
            )
    else:
        ident_path.write_text(json.dumps(ident, indent=1), encoding="utf-8")
    cases = study.cases()
    done = {r["case"] for r in read_ledger(out_dir)}
    todo = [c for c in cases if c.case_id not in done]
    session = uuid.uuid4().hex[:12]
    t0 = time.perf_counter()
    ran = 0
    if todo:
        ex = Executor(workers, scheduler)
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=len(cases), initial=len(cases) - len(todo), desc=f"sweep {study.name}", unit="case")
        try:
            futures = [
                ex.submit(
                    run_case,
                    {
                        "case_id": c.case_id,
                        "group": c.group,
                        "params": c.params,
                        "varied": c.varied,
                        "scenario": case_scenario(base, c.params, study.duration_s).to_dict(),
                        "model_path": str(model),
                        "store_path": str(out_dir / "cases" / f"{c.case_id}.sqlite"),
                        "overrides": overrides or {},
                    },
                )
                for c in todo
            ]
            for fut in ex.as_completed(futures):
                row = fut.result()
                row["session"] = session
                _append(out_dir, row)
                ran += 1
                if bar is not None:
                    bar.update(1)
        finally:
            if bar is not None:
                bar.close()
            ex.close()
    order = {c.case_id: i for i, c in enumerate(cases)}
    rows = sorted((r for r in read_ledger(out_dir) if r["case"] in order), key=lambda r: order[r["case"]])
    summary = write_sweep_report(study, rows, out_dir)
    return SweepResult(out_dir, rows, ran, time.perf_counter() - t0, summary)


# ----------------------------------------------------------------------------- results
def worst_case(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Worst metric over completed, reachable cases (None when there is none)."""
    ok = [r for r in rows if r.get("reachable") and r.get("status") == "completed"]
    n_unreachable = sum(r.get("reachable") is False for r in rows)
    out: dict[str, Any] = {"reachable_cases": len(ok), "unreachable_cases": n_unreachable}
    for k in ("max_overshoot", "avg_error_after_1000s"):
        vals = [(r[k], r["case"]) for r in ok if r.get(k) is not None]
        out[k] = max(vals)[0] if vals else None
        out[f"{k}_case"] = max(vals)[1] if vals else None
    return out


def _fmt(v: Any) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, float):
        return f"{v:.3g}"
    return str(v)


def write_sweep_report(study: Study, rows: list[dict[str, Any]], out: Path) -> Path:
    """cases.csv (one row per case), a heatmap PNG per two-parameter grid, summary.md."""
    keys = sorted({k for r in rows for k in r["params"]})
    with open(out / "cases.csv", "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["case", "group", *keys, "reachable", "unreachable_way", *ROW_METRICS, "heaters_flagged", "status"])
        for r in rows:
            w.writerow(
                [r["case"], r["group"], *(r["params"].get(k, "") for k in keys), r.get("reachable")]
                + [r.get("unreachable_way") or "", *(r.get(k) for k in ROW_METRICS)]
                + [" ".join(map(str, r.get("heaters_flagged") or [])), r.get("status")]
            )
    figures = []
    for g in study.groups:
        if g.kind == "grid" and len(g.parameters) == 2:
            figures.append(_heatmap(g, [r for r in rows if r["group"] == g.name], out))
    worst = worst_case(rows)
    lines = [f"# Sweep `{study.name}`", "", study.description, ""]
    lines += [
        f"{len(rows)} of {len(study.cases())} cases done; {worst['reachable_cases']} reachable, "
        f"{worst['unreachable_cases']} unreachable (reported apart: physics, not the controller).",
        "",
        "## Worst case over reachable cases",
        "",
        "| metric | this sweep | case | paper (robustness) | goal |",
        "|---|---|---|---|---|",
    ]
    for k, label in (("max_overshoot", "max overshoot [C]"), ("avg_error_after_1000s", "avg error after 1000 s [C]")):
        lines.append(
            f"| {label} | {_fmt(worst[k])} | {worst[f'{k}_case'] or ''} | < {PAPER_WORST[k]:g} | <= {GOAL_WORST[k]:g} |"
        )
    head = " | reachable | avg err | overshoot | fallbacks | heaters flagged |"
    lines += ["", "## Cases", "", "| case | " + " | ".join(keys) + head]
    lines.append("|---" * (len(keys) + 6) + "|")
    for r in rows:
        reach = "yes" if r.get("reachable") else f"no: {r.get('unreachable_way') or r.get('status')}"
        vals = " | ".join(_fmt(r["params"].get(k)) for k in keys)
        lines.append(
            f"| {r['case']} | {vals} | {reach} | {_fmt(r.get('avg_error_after_1000s'))} | "
            f"{_fmt(r.get('max_overshoot'))} | {_fmt(r.get('fallback_steps'))} | "
            f"{', '.join(map(str, r.get('heaters_flagged') or [])) or '-'} |"
        )
    unreach = [r for r in rows if r.get("reachable") is False]
    if unreach:
        lines += ["", "## Unreachable cases", ""]
        lines += [f"- {r['case']}: {r['reachability']}" for r in unreach]
    if figures:
        lines += ["", "## Heatmaps (hatched: map unreachable on that plant)", ""]
        lines += [f"![{p.stem}]({p.name})" for p in figures]
    path = out / "summary.md"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def _heatmap(g: Group, rows: list[dict[str, Any]], out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    kx, ky = list(g.parameters)
    xs, ys = g.parameters[kx], g.parameters[ky]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    for ax, (metric, title) in zip(
        axes,
        (("avg_error_after_1000s", "average error after 1000 s [C]"), ("max_overshoot", "max overshoot [C]")),
        strict=True,
    ):
        grid = np.full((len(ys), len(xs)), np.nan)
        unreachable = np.zeros_like(grid, dtype=bool)
        for r in rows:
            i, j = ys.index(r["varied"][ky]), xs.index(r["varied"][kx])
            v = r.get(metric)
            grid[i, j] = np.nan if v is None else v
            unreachable[i, j] = r.get("reachable") is not True
        im = ax.imshow(grid, origin="lower", cmap="viridis", aspect="auto")
        fig.colorbar(im, ax=ax)
        for i, j in itertools.product(range(len(ys)), range(len(xs))):
            if unreachable[i, j]:
                ax.add_patch(Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, hatch="///", edgecolor="white", lw=0))
            if np.isfinite(grid[i, j]):
                ax.text(j, i, f"{grid[i, j]:.2g}", ha="center", va="center", fontsize=9, bbox={"fc": "w", "lw": 0})
        ax.set_xticks(range(len(xs)), [f"{v:g}" for v in xs])
        ax.set_yticks(range(len(ys)), [f"{v:g}" for v in ys])
        ax.set_xlabel(kx)
        ax.set_ylabel(ky)
        ax.set_title(title)
    fig.suptitle(f"{g.name}: fixed {g.fixed or '-'} (hatched: unreachable map)")
    path = out / f"heatmap-{g.name}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
