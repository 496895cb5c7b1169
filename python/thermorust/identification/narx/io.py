"""Versioned JSON model file. Floats are written with repr (json's default), so a save/load
round trip is exact; every array is shape-checked on load and a bad file names the bad field.

Version 2 adds ``input_filters.time_constants_s`` (the heater filters of the regressor, see
:mod:`thermorust.identification.narx.model`); version 1 files are read as models without them.
Version 3 stores the regressor bases (centring r, linear directions P, nonlinear directions Q)
once in ``bases`` and each output names its basis by index (``"basis": k``): a fit shares one
basis across all zones, and per-zone copies made a 240-zone file gigabytes long. Versions 1 and
2 (r, P, Q inside every output) are still read. Version 4 adds the neighbourhood model: an
output may carry ``"regressors"``, the ascending positions in the full regressor of the entries
it sees, and its basis is then over those entries only (one basis per zone, of the size of its
neighbourhood, so the file grows linearly with the bank); a basis's ``"P": null`` is the
identity (full-rank neighbourhoods: the linear weights are then L itself). Files are written as version 4;
:func:`as_version` rewrites a model without neighbourhoods for older readers."""

from __future__ import annotations

import json
import math
from typing import TYPE_CHECKING, Any

import numpy as np

from thermorust.identification import domain
from thermorust.identification.narx.wavenet import OutputFunction, UnitSet

if TYPE_CHECKING:  # the model calls this module; at run time nothing here imports it back
    from thermorust.identification.narx.model import NarxModel

FORMAT = "thermorust.narx"
VERSION = 4
READABLE_VERSIONS = (1, 2, 3, 4)


class ModelFileError(ValueError):
    """The model file is malformed, of another format, or of an unsupported version."""


def _units(u: UnitSet) -> dict[str, Any]:
    return {"coefficient": u.coefficient.tolist(), "dilation": u.dilation.tolist(), "centre": u.centre.tolist()}


def _shared_bases(model: NarxModel) -> tuple[list[dict[str, Any]], list[int]]:
    """Distinct (r, P, Q) of the outputs, each once, and every output's index into them."""
    bases: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    index: list[int] = []
    for f in model.outputs:
        for k, (r, p, q) in enumerate(bases):
            if r.shape != f.r.shape or p.shape != f.p.shape or q.shape != f.q_mat.shape:
                continue
            same = (r is f.r or np.array_equal(r, f.r)) and (p is f.p or np.array_equal(p, f.p))
            if same and (q is f.q_mat or np.array_equal(q, f.q_mat)):
                index.append(k)
                break
        else:
            index.append(len(bases))
            bases.append((f.r, f.p, f.q_mat))
    # version 4: P = null is the identity (a full-rank neighbourhood basis, see fit._fit_local)
    return [{"r": r.tolist(), "P": None if _identity(p) else p.tolist(), "Q": q.tolist()} for r, p, q in bases], index


def _identity(p: np.ndarray) -> bool:
    return p.shape[0] == p.shape[1] and p.shape[0] > 0 and bool(np.array_equal(p, np.eye(p.shape[0])))


def model_to_dict(model: NarxModel) -> dict[str, Any]:
    bases, index = _shared_bases(model)
    return {
        "format": FORMAT,
        "version": VERSION,
        "n_zones": model.n_zones,
        "n_heaters": model.n_heaters,
        "output_lags": model.output_lags,
        "input_lags": model.input_lags,
        "sample_time_s": float(model.sample_time_s),
        "target": model.target,
        "input_filters": {"time_constants_s": [float(t) for t in model.input_filter_tau_s]},
        "regressor_layout": model.regressor_names(),
        "scaling": {
            "y_offset": model.y_offset.tolist(),
            "y_scale": model.y_scale.tolist(),
            "u_offset": model.u_offset.tolist(),
            "u_scale": model.u_scale.tolist(),
        },
        "bases": bases,
        "outputs": [
            {
                "offset": float(f.offset),
                "basis": k,
                "L": f.l_coef.tolist(),
                "scaling_functions": _units(f.scaling),
                "wavelets": _units(f.wavelets),
                **({} if f.index is None else {"regressors": f.index.tolist()}),
            }
            for f, k in zip(model.outputs, index, strict=True)
        ],
        "fit_info": model.fit_info,
        **({} if model.validity_domain is None else {domain.SECTION: model.validity_domain.to_dict()}),
    }


def as_version(d: dict[str, Any], version: int) -> dict[str, Any]:
    """A version-4 model dict rewritten for an older reader (3: the same without neighbourhoods;
    1 or 2: bases copied into every output; 1 also drops the heater filters, so it needs a model
    without them). Versions before 4 have no neighbourhoods: a model with some is refused."""
    if d.get("version") != VERSION or version not in READABLE_VERSIONS:
        raise ValueError(f"as_version: converts a version-{VERSION} dict to one of {list(READABLE_VERSIONS)}")
    if version == VERSION:
        return dict(d)
    if any("regressors" in o for o in d["outputs"]):
        raise ValueError(f"as_version: version {version} has no neighbourhood outputs; this model has some")
    if any(b["P"] is None for b in d["bases"]):  # older readers know no identity shorthand
        d = {**d, "bases": [{**b, "P": np.eye(len(b["r"])).tolist()} if b["P"] is None else b for b in d["bases"]]}
    if version == 3:
        return {**d, "version": 3}
    if version == 1 and d["input_filters"]["time_constants_s"]:
        raise ValueError("as_version: version 1 has no heater filters; this model has some")
    out = {k: v for k, v in d.items() if k != "bases"}
    out["version"] = version
    out["outputs"] = [{**{k: v for k, v in o.items() if k != "basis"}, **d["bases"][o["basis"]]} for o in d["outputs"]]
    if version == 1:
        del out["input_filters"]
    return out


def model_to_json(model: NarxModel) -> str:
    return json.dumps(model_to_dict(model), allow_nan=False)


def _get(d: Any, key: str, where: str) -> Any:
    if not isinstance(d, dict) or key not in d:
        raise ModelFileError(f"model file: missing field {where}{key}")
    return d[key]


def _array(value: Any, shape: tuple[int | None, ...], where: str) -> np.ndarray:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ModelFileError(f"model file: {where} is not a numeric array ({exc})") from None
    if arr.size == 0 and len(shape) == 2 and shape[1] is not None:
        arr = arr.reshape(0, shape[1]) if shape[0] in (None, 0) else arr
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape, strict=False)):
        raise ModelFileError(f"model file: {where} has shape {arr.shape}; expected {shape} (None = any)")
    if not np.all(np.isfinite(arr)):
        raise ModelFileError(f"model file: {where} contains NaN or infinite values")
    return arr


def _int(value: Any, where: str, lo: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < lo:
        raise ModelFileError(f"model file: {where} = {value!r}; expected an integer >= {lo}")
    return value


def _load_units(d: Any, q: int, where: str) -> UnitSet:
    coef = _array(_get(d, "coefficient", where), (None,), where + "coefficient")
    k = coef.shape[0]
    dil = _array(_get(d, "dilation", where), (k,), where + "dilation")
    cen = _array(_get(d, "centre", where), (k, q), where + "centre")
    if k and np.any(dil <= 0):
        raise ModelFileError(f"model file: {where}dilation must be > 0")
    return UnitSet(coef, dil, cen)


def _index(value: Any, n: int, where: str) -> np.ndarray:
    if not isinstance(value, list) or not value or any(isinstance(v, bool) or not isinstance(v, int) for v in value):
        raise ModelFileError(f"model file: {where} must be a non-empty list of integers")
    idx = np.asarray(value, dtype=np.int64)
    if idx.min() < 0 or idx.max() >= n or np.any(np.diff(idx) <= 0):
        raise ModelFileError(f"model file: {where} must be strictly increasing positions in 0..{n - 1}")
    return idx


def _basis(o: Any, n: int | None, w: str, identity_ok: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r = _array(_get(o, "r", w), (n,), w + "r")
    n = r.shape[0]
    p_raw = _get(o, "P", w)
    if p_raw is None and identity_ok:
        p = np.eye(n)
    else:
        p = _array(p_raw, (n, None), w + "P") if isinstance(p_raw, list) and len(p_raw) else np.zeros((n, 0))
        if not isinstance(p_raw, list):
            raise ModelFileError(
                f"model file: {w}P must be a list of rows" + (" or null (identity)" if identity_ok else "")
            )
    q_raw = _get(o, "Q", w)
    qm = _array(q_raw, (n, None), w + "Q") if len(q_raw) else np.zeros((n, 0))
    return r, p, qm


def model_fields_from_dict(d: Any, source: str = "<string>") -> dict[str, Any]:
    """The validated constructor arguments of :class:`NarxModel` from a model file's JSON object."""
    if not isinstance(d, dict):
        raise ModelFileError(f"model file {source}: top level must be a JSON object")
    fmt = d.get("format")
    if fmt != FORMAT:
        raise ModelFileError(f"model file {source}: format = {fmt!r}; expected {FORMAT!r}")
    ver = d.get("version")
    if isinstance(ver, bool) or not isinstance(ver, int) or ver not in READABLE_VERSIONS:
        raise ModelFileError(
            f"model file {source}: version = {ver!r}; this thermorust reads versions {list(READABLE_VERSIONS)}"
        )
    nz = _int(_get(d, "n_zones", ""), "n_zones", 1)
    nh = _int(_get(d, "n_heaters", ""), "n_heaters", 1)
    na = _int(_get(d, "output_lags", ""), "output_lags", 1)
    nb = _int(_get(d, "input_lags", ""), "input_lags", 1)
    ts = _get(d, "sample_time_s", "")
    if not isinstance(ts, (int, float)) or isinstance(ts, bool) or not math.isfinite(ts) or ts <= 0:
        raise ModelFileError(f"model file: sample_time_s = {ts!r}; expected a positive number")
    target = _get(d, "target", "")
    if target not in ("level", "increment"):
        raise ModelFileError(f"model file: target = {target!r}; expected 'level' or 'increment'")
    taus: list[float] = []
    if ver >= 2:
        filt = _get(d, "input_filters", "")
        tau_arr = _array(_get(filt, "time_constants_s", "input_filters."), (None,), "input_filters.time_constants_s")
        if np.any(tau_arr <= 0):
            raise ModelFileError(
                f"model file: input_filters.time_constants_s = {tau_arr.tolist()}; every entry must be > 0 (s)"
            )
        taus = tau_arr.tolist()
    n = nz * na + nh * (nb + len(taus))
    sc = _get(d, "scaling", "")
    y_off = _array(_get(sc, "y_offset", "scaling."), (nz,), "scaling.y_offset")
    y_sc = _array(_get(sc, "y_scale", "scaling."), (nz,), "scaling.y_scale")
    u_off = _array(_get(sc, "u_offset", "scaling."), (nh,), "scaling.u_offset")
    u_sc = _array(_get(sc, "u_scale", "scaling."), (nh,), "scaling.u_scale")
    if np.any(y_sc <= 0) or np.any(u_sc <= 0):
        raise ModelFileError("model file: scaling.y_scale and scaling.u_scale must be > 0")
    outs = _get(d, "outputs", "")
    if not isinstance(outs, list) or len(outs) != nz:
        raise ModelFileError(f"model file: outputs must be a list of n_zones = {nz} output functions")
    bases: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    if ver >= 3:
        raw = _get(d, "bases", "")
        if not isinstance(raw, list) or not raw:
            raise ModelFileError("model file: bases must be a non-empty list of {r, P, Q} objects")
        # version 4: a basis is as long as the neighbourhood of the outputs that use it
        basis_len: dict[int, int] = {}
        for o in outs if ver >= 4 else ():
            k, ix = (o.get("basis"), o.get("regressors")) if isinstance(o, dict) else (None, None)
            if isinstance(k, int) and not isinstance(k, bool):
                basis_len.setdefault(k, len(ix) if isinstance(ix, list) else n)
        bases = [_basis(b, n if ver == 3 else basis_len.get(k), f"bases[{k}].", ver >= 4) for k, b in enumerate(raw)]
    functions = []
    for j, o in enumerate(outs):
        w = f"outputs[{j}]."
        off = _array(_get(o, "offset", w), (), w + "offset")
        if ver >= 3:
            k = _get(o, "basis", w)
            if isinstance(k, bool) or not isinstance(k, int) or not 0 <= k < len(bases):
                raise ModelFileError(f"model file: {w}basis = {k!r}; expected an index in 0..{len(bases) - 1}")
            r, p, qm = bases[k]  # shared, not copied: one basis for many zones
        else:
            r, p, qm = _basis(o, n, w)
        index = None
        if ver >= 4 and "regressors" in o:
            index = _index(o["regressors"], n, w + "regressors")
        if r.shape[0] != (n if index is None else index.shape[0]):
            want = "n_regressors" if index is None else "its regressors"
            raise ModelFileError(
                f"model file: {w}basis has {r.shape[0]} entries; expected {want} = "
                f"{n if index is None else index.shape[0]}"
            )
        l_coef = _array(_get(o, "L", w), (p.shape[1],), w + "L")
        q = qm.shape[1]
        s_units = _load_units(_get(o, "scaling_functions", w), q, w + "scaling_functions.")
        w_units = _load_units(_get(o, "wavelets", w), q, w + "wavelets.")
        functions.append(OutputFunction(float(off), r, p, l_coef, qm, s_units, w_units, index))
    info = d.get("fit_info", {})
    dom = None
    if domain.SECTION in d:  # optional section (files written before it existed have none)
        try:
            dom = domain.ValidityDomain.from_dict(d[domain.SECTION])
        except domain.DomainError as exc:
            raise ModelFileError(f"model file {source}: {exc}") from None
        if dom.n_regressors != n or dom.zone_range_c.shape[0] != nz or dom.heater_range_w.shape[0] != nh:
            raise ModelFileError(
                f"model file {source}: {domain.SECTION} is for {dom.n_regressors} regressors / "
                f"{dom.zone_range_c.shape[0]} zones / {dom.heater_range_w.shape[0]} heaters; "
                f"the model has {n} / {nz} / {nh}"
            )
    return dict(
        n_zones=nz,
        n_heaters=nh,
        output_lags=na,
        input_lags=nb,
        sample_time_s=float(ts),
        target=target,
        y_offset=y_off,
        y_scale=y_sc,
        u_offset=u_off,
        u_scale=u_sc,
        outputs=functions,
        fit_info=info if isinstance(info, dict) else {},
        input_filter_tau_s=tuple(taus),
        validity_domain=dom,
    )


def parse_model_json(text: str, source: str = "<string>") -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise ModelFileError(f"model file {source}: not valid JSON ({exc})") from None
