"""Export of a stored run: one row per sample, CSV or Parquet.

Columns: ``k``, ``time_s``, ``T1_c..``, ``r1_c..``, ``P1_w..``, ``status``, ``step_time_s``,
``fallback``, then every named signal the controller declared, under the column names it
declared (a NARX-MPC run: ``Tnext_predZ_c``, ``dZ_c``, ``iterations``, ``solve_time_s``,
``max_slack``). ``Tnext_predZ_c`` on row k is the prediction, made at sample k, of zone Z at
sample k + 1 (compare with ``TZ_c`` on row k + 1). A value a step did not report is NaN in the
CSV and null in Parquet.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from thermorust.store.signals import SignalSpec

if TYPE_CHECKING:  # the store calls into this module, not the other way round at import
    from thermorust.store.run_store import RunStore


def _signal_columns(name: str, spec: SignalSpec, nz: int, nh: int) -> list[str]:
    template = spec.column or (name if spec.size == "scalar" else f"{name}_{{i}}")
    if spec.size == "scalar":
        return [template]
    return [template.format(i=i + 1) for i in range(spec.length(nz, nh))]


def table(store: RunStore, run_id: int) -> tuple[list[str], list[list[Any]], dict[str, str]]:
    """Column names, rows and each column's type ("float", "int" or "str")."""
    info = store.run_info(run_id)
    nz, nh = int(info["n_zones"]), int(info["n_heaters"])
    specs = store.signal_specs(run_id)
    cols = (
        ["k", "time_s"]
        + [f"T{z + 1}_c" for z in range(nz)]
        + [f"r{z + 1}_c" for z in range(nz)]
        + [f"P{h + 1}_w" for h in range(nh)]
        + ["status", "step_time_s", "fallback"]
    )
    types = {c: "float" for c in cols}
    types.update(k="int", status="str", fallback="int")
    for name, spec in specs.items():
        for c in _signal_columns(name, spec, nz, nh):
            cols.append(c)
            types[c] = spec.dtype
    if len(set(cols)) != len(cols):
        raise ValueError(f"run {run_id}: the declared signal columns repeat a column name: {cols}")
    rows: list[list[Any]] = []
    for s in store.iter_samples(run_id):
        row: list[Any] = [
            s.k,
            s.time_s,
            *s.temperatures_c.tolist(),
            *s.reference_c.tolist(),
            *s.powers_w.tolist(),
            s.status,
            s.step_time_s,
            int(s.fallback),
        ]
        for name, spec in specs.items():
            n = spec.length(nz, nh)
            value = s.signals.get(name)
            values = [math.nan] * n if value is None else np.asarray(value, dtype=np.float64).reshape(-1).tolist()
            row.extend(int(v) if spec.dtype == "int" and not math.isnan(v) else v for v in values)
        rows.append(row)
    return cols, rows, types


def export_csv(store: RunStore, run_id: int, path: str | Path) -> Path:
    """One row per sample; column names carry units; floats written exactly (``repr``)."""
    cols, rows, _ = table(store, run_id)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        w.writerows([[repr(v) if isinstance(v, float) else v for v in row] for row in rows])
    return path


def export_parquet(store: RunStore, run_id: int, path: str | Path) -> Path:
    """Same columns as the CSV, plus the run metadata as Parquet key-value metadata."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise ImportError(
            "Parquet export needs pyarrow, which is not installed: pip install 'thermorust[export]' (or pyarrow)"
        ) from None
    cols, rows, types = table(store, run_id)
    columns = list(zip(*rows, strict=False)) if rows else [() for _ in cols]
    arrow_type = {"str": pa.string(), "int": pa.int64(), "float": pa.float64()}
    arrays = {}
    for name, values in zip(cols, columns, strict=False):
        kind = types[name]
        if kind == "int":  # a missing count is null, not NaN
            values = tuple(None if isinstance(v, float) and math.isnan(v) else v for v in values)
        arrays[name] = pa.array(list(values), type=arrow_type[kind])
    meta = {b"thermorust_run": json.dumps(store.run_info(run_id), default=str).encode("utf-8")}
    out = pa.table(arrays).replace_schema_metadata(meta)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(out, str(path))
    return path
