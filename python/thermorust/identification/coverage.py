"""Validation of one model across several experiments, each beside the range it covers.

A model scores well on the tail of its own experiment and can still collapse on an experiment
that drives the sheet hotter than its data did. :func:`validate_experiments` therefore scores
every dataset given, says which temperatures and powers each covers beside the training range,
and how many of its regressors lie outside the model's validity domain
(:mod:`thermorust.identification.domain`).

Which samples are scored: an experiment the model was fitted on (recognised by the fingerprint
of its arrays, recorded at fit time) on its held-out tail, as :func:`validate` does; any other
experiment whole, since none of it was training data.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from thermorust.identification.domain import domain_of
from thermorust.identification.validation import DEFAULT_HORIZONS, validate

FloatArray = npt.NDArray[np.float64]
TAIL_FRACTION = 0.25  # the paper's test share of its own experiment


def fingerprint(outputs_c: npt.ArrayLike, inputs_w: npt.ArrayLike) -> str:
    """sha256 of an experiment's float64 arrays: identifies training data without storing it."""
    h = hashlib.sha256()
    for a in (outputs_c, inputs_w):
        arr = np.ascontiguousarray(np.asarray(a, dtype=np.float64))
        h.update(str(arr.shape).encode())
        h.update(arr.tobytes())
    return h.hexdigest()


def data_ranges(outputs_c: npt.ArrayLike, inputs_w: npt.ArrayLike) -> dict[str, Any]:
    """Temperature and power ranges of an experiment: overall and per zone / heater."""
    y = np.asarray(outputs_c, dtype=np.float64)
    u = np.asarray(inputs_w, dtype=np.float64)
    return {
        "zone_c": [float(y.min()), float(y.max())],
        "zone_max_c": y.max(axis=0).tolist(),
        "heater_w": [float(u.min()), float(u.max())],
        "mean_heater_w_max": float(u.mean(axis=1).max()),
    }


def training_ranges(model: Any) -> dict[str, Any] | None:
    """The ranges the model's training data covered (from its validity domain), or None."""
    dom = domain_of(model)
    if dom is None:
        return None
    return {
        "zone_c": [float(dom.zone_range_c[:, 0].min()), float(dom.zone_range_c[:, 1].max())],
        "zone_max_c": dom.zone_range_c[:, 1].tolist(),
        "heater_w": [float(dom.heater_range_w[:, 0].min()), float(dom.heater_range_w[:, 1].max())],
    }


def extrapolated_share(model: Any, outputs_c: npt.ArrayLike, inputs_w: npt.ArrayLike) -> dict[str, Any] | None:
    """Share of an experiment's regressors outside the validity domain, and the largest distance."""
    dom = domain_of(model)
    if dom is None:
        return None
    x, _ = model.build_regressors(outputs_c, inputs_w)
    dist = np.asarray(dom.distance(x))
    return {"share": float(np.mean(dist > 0)), "max_distance": float(dist.max()), "n_regressors": int(dist.size)}


def validate_experiments(
    model: Any,
    datasets: Sequence[Any],
    names: Sequence[str] | None = None,
    horizons: Sequence[int] = DEFAULT_HORIZONS,
) -> list[dict[str, Any]]:
    """:func:`validate` on every dataset (tail of a training experiment, else whole), each with
    its ranges and extrapolated share. Returns one validation dict per dataset, in order, each
    with an ``experiment`` entry summarising the above."""
    if not datasets:
        raise ValueError("datasets is empty; give at least one experiment")
    labels = list(names) if names is not None else [f"dataset {i + 1}" for i in range(len(datasets))]
    if len(labels) != len(datasets):
        raise ValueError(f"{len(labels)} names for {len(datasets)} datasets")
    trained_on = set(getattr(model, "fit_info", {}).get("training_fingerprints", []))
    results = []
    for label, ds in zip(labels, datasets, strict=True):
        y, u = np.asarray(ds.outputs_c), np.asarray(ds.inputs_w)
        own = fingerprint(y, u) in trained_on
        frac = TAIL_FRACTION if own else 1.0
        res = validate(model, ds, horizons, test_fraction=frac)
        k0 = res["test_start_index"]
        res["experiment"] = {
            "name": label,
            "excitation": _excitation_kind(ds),
            "seed": int(getattr(ds, "seed", -1)),
            "n_samples": int(y.shape[0]),
            "scored": f"held-out tail ({frac:.0%})" if own else "whole experiment (not training data)",
            "training_data": own,
            "ranges": data_ranges(y[k0:], u[k0:]),
            "extrapolated": extrapolated_share(model, y[k0:], u[k0:]),
            "worst_zone_fit": {h: s["paper_fit_min"] for h, s in res["summary"].items()},
        }
        results.append(res)
    return results


def _excitation_kind(ds: Any) -> str:
    import json

    try:
        return str(json.loads(getattr(ds, "excitation_json", "{}") or "{}").get("kind", "unknown"))
    except (ValueError, AttributeError):
        return "unknown"


def experiments_table(model: Any, results: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The JSON-ready side-by-side summary: training range, then one row per experiment."""
    return {"training_range": training_ranges(model), "experiments": [r["experiment"] for r in results]}


def format_table(table: dict[str, Any]) -> str:
    """Plain-text table of :func:`experiments_table` for the terminal and the report."""
    lines = []
    tr = table.get("training_range")
    if tr:
        lines.append(
            f"training data: zones {tr['zone_c'][0]:.1f}..{tr['zone_c'][1]:.1f} C, "
            f"heaters {tr['heater_w'][0]:.0f}..{tr['heater_w'][1]:.0f} W"
        )
    else:
        lines.append("training data: range unknown (model file without a validity domain)")
    hz = list(table["experiments"][0]["worst_zone_fit"]) if table["experiments"] else []
    head = f"{'experiment':<28} {'scored':<10} {'zones C':>13} {'heaters W':>10} {'extrap.':>8}  " + " ".join(
        f"{'N=' + h:>7}" for h in hz
    )
    lines.append(head)
    for e in table["experiments"]:
        r = e["ranges"]
        ex = e["extrapolated"]
        lines.append(
            f"{e['name'][:28]:<28} {'tail' if e['training_data'] else 'whole':<10} "
            f"{r['zone_c'][0]:6.1f}..{r['zone_c'][1]:5.1f} {r['heater_w'][0]:4.0f}..{r['heater_w'][1]:4.0f} "
            f"{'n/a' if ex is None else format(100 * ex['share'], '.1f') + ' %':>8}  "
            + " ".join(f"{e['worst_zone_fit'][h]:7.2f}" for h in hz)
        )
    lines.append("(fits: worst zone, paper measure 100 (1 - RMSE / range); extrap.: regressors outside the domain)")
    return "\n".join(lines)
