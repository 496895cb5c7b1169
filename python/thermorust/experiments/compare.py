"""The paper's controller comparison (its Table III; docs/design.md section 5.2), measured here.

Every controller runs the same scenario on a fresh plant with the same configuration and seed,
logged into one run store:

- ``narx-mpc``: the paper's controller on the identified NARX model (the shipped settings, the
  scenario's [controller] table, the overrides);
- ``ampc``: adaptive MPC on the physics model, the same settings and QP (needs the heater
  temperatures);
- ``pi``: decentralized PI, tuned by the documented rule (SIMC on a step test, docs/baselines.md);
- ``learned``: the MLP policy imitating the NARX-MPC (trained here, or loaded with ``policy``);
- ``full-power``: every heater at p_max until the last zone is within the band: the settling time
  no controller can beat (:func:`~thermorust.analysis.settling_bound.scenario_settling_bound`,
  the one implementation shared with the settling benchmark).

:func:`compare` writes ``comparison.md`` (the table beside the paper's numbers and a plain
verdict per metric), ``comparison.json``, ``compare_worst_zone.png`` and ``runs.sqlite``.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from thermorust.analysis.settling_bound import scenario_settling_bound
from thermorust.config.plant import PlantConfig
from thermorust.config.scenario import Scenario, plant_config
from thermorust.control.baselines.learned import LearnedPolicyController, MlpPolicy
from thermorust.control.baselines.pi import PiController, PiTuning, steady_state_feedforward, tune_pi
from thermorust.control.mpc.adaptive import AdaptiveMpcController
from thermorust.control.protocol import Controller
from thermorust.errors import UserInputError, user_input
from thermorust.experiments.closed_loop import run_closed_loop
from thermorust.experiments.imitation import ImitationOptions, train_policy
from thermorust.experiments.pipeline import narx_mpc_for
from thermorust.plant.simulated import SimulatedPlant, simulated_plant
from thermorust.store.run_store import RunStore

Say = Callable[[str], None]
CONTROLLERS = ("narx-mpc", "ampc", "pi", "learned", "full-power")
LABELS = {
    "narx-mpc": "NARX-MPC",
    "ampc": "AMPC",
    "pi": "PI",
    "learned": "learned policy",
    "full-power": "full power (bound)",
}
MODEL_RELIANCE = {
    "narx-mpc": "NARX model identified from data",
    "ampc": "physics model from the plant configuration",
    "pi": "step-test FOPDT fit per zone (tuning only)",
    "learned": "NARX-MPC as teacher (training only)",
    "full-power": "none",
}
# The paper's Table III columns on its simulator, nominal plant (docs/design.md section 5.2).
PAPER = {
    "ampc": {
        "needs_heater_temperatures": True,
        "step_ms_mean": 921.0,
        "avg_error_after_1000s": 1.5,
        "max_error_after_1000s": 5.0,
        "max_overshoot": 12.0,
        "settling_time_s": 650.0,
    },
    "drl": {
        "needs_heater_temperatures": False,
        "step_ms_mean": 11.0,
        "avg_error_after_1000s": 1.8,
        "max_error_after_1000s": 8.0,
        "max_overshoot": 11.8,
        "settling_time_s": 765.0,
    },
    "narx-mpc": {
        "needs_heater_temperatures": False,
        "step_ms_mean": 90.0,
        "avg_error_after_1000s": 0.7,
        "max_error_after_1000s": 1.4,
        "max_overshoot": 2.0,
        "settling_time_s": 560.0,
    },
}
ACCURACY = ("avg_error_after_1000s", "max_error_after_1000s", "max_overshoot", "settling_time_s")
# The fairness goals: a baseline's average error within this factor of the NARX-MPC's.
ERROR_FACTOR_GOALS = {"ampc": 2.0, "learned": 3.0}


@dataclass
class Row:
    key: str
    needs_heater_temperatures: bool
    metrics: dict[str, Any] = field(default_factory=dict)
    run_id: int | None = None
    status: str = "not run"
    note: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {
            "controller": self.key,
            "label": LABELS[self.key],
            "model_reliance": MODEL_RELIANCE[self.key],
            "needs_heater_temperatures": self.needs_heater_temperatures,
            "run_id": self.run_id,
            "status": self.status,
            "note": self.note,
            "metrics": self.metrics,
        }


@dataclass
class Comparison:
    out_dir: Path
    rows: list[Row]
    markdown_path: Path
    json_path: Path
    figure_path: Path | None
    seconds: dict[str, float]
    document: dict[str, Any]

    def row(self, key: str) -> Row:
        return next(r for r in self.rows if r.key == key)


def _quiet(_: str) -> None:
    pass


def compare(
    scenario: Scenario,
    model: Any,
    model_path: str | Path,
    out_dir: str | Path,
    *,
    config: PlantConfig | None = None,
    overrides: dict[str, Any] | None = None,
    policy: str | Path | MlpPolicy | None = None,
    imitation: ImitationOptions | None = None,
    controllers: Sequence[str] = CONTROLLERS,
    ampc_model_config: PlantConfig | None = None,
    known_config: PlantConfig | None = None,
    say: Say = _quiet,
) -> Comparison:
    """Run every controller of ``controllers`` on ``scenario`` and write the comparison.

    ``known_config``: the plant configuration the user has (geometry and datasheet values, as
    written before any calibration), with the scenario's [plant] keys and ambient applied. The
    parts that are not identified from data on the plant are built from it: the AMPC's physics
    model, the PI's steady-state feed-forward and the simulator the learned policy trains on.
    Default: the true plant's own configuration, exact as only a simulator study can have it.
    The NARX model (``model``) and the PI's step test always come from the plant itself.
    ``ampc_model_config``: the AMPC's model alone, as given (overrides ``known_config``)."""
    unknown = sorted(set(controllers) - set(CONTROLLERS))
    if unknown or not controllers:
        raise UserInputError(f"controllers {list(controllers)}: allowed a non-empty subset of {list(CONTROLLERS)}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with threadpool_limits(1, "blas"):  # small matrices: BLAS threads only contend (benchmarks/RESULTS.md, "Baselines")
        known = None if known_config is None else plant_config(scenario, known_config)
        args = (policy, imitation, controllers, ampc_model_config, known)
        return _compare(scenario, model, model_path, out, config, overrides or {}, *args, say)


def _fresh_plant(scenario: Scenario, config: PlantConfig | None) -> SimulatedPlant:
    with user_input(f"scenario {scenario.name!r} [plant]"):
        return simulated_plant(scenario, config)


def _compare(
    scenario: Scenario,
    model: Any,
    model_path: str | Path,
    out: Path,
    config: PlantConfig | None,
    overrides: dict[str, Any],
    policy_in: str | Path | MlpPolicy | None,
    imitation: ImitationOptions | None,
    controllers: Sequence[str],
    ampc_model_config: PlantConfig | None,
    known: PlantConfig | None,
    say: Say,
) -> Comparison:
    seconds: dict[str, float] = {}
    rows: list[Row] = []
    extra: dict[str, Any] = {}
    ref = scenario.reference()
    with RunStore(out / "runs.sqlite") as store:
        # The NARX-MPC's settings are every MPC's settings (same horizons, weights and bounds).
        with _fresh_plant(scenario, config) as probe:
            teacher = narx_mpc_for(scenario, probe, model, model_path, overrides)
            plant_cfg = probe.config
        settings = teacher.settings

        def run(key: str, make: Callable[[SimulatedPlant], Controller], needs_heaters: bool) -> Row:
            row = Row(key, needs_heaters)
            t0 = time.perf_counter()
            with _fresh_plant(scenario, config) as plant:
                controller = make(plant)
                res = run_closed_loop(plant, controller, scenario, store, model_path=model_path)
            seconds[key] = time.perf_counter() - t0
            row.run_id, row.status, row.metrics = res.run_id, res.status, dict(res.metrics)
            say(f"  {LABELS[key]}: {res.status}, {_brief(row.metrics)} ({seconds[key]:.1f} s)")
            return row

        for key in controllers:
            if key == "narx-mpc":
                rows.append(run(key, lambda p: narx_mpc_for(scenario, p, model, model_path, overrides), False))
            elif key == "ampc":
                rows.append(
                    run(
                        key,
                        lambda p: AdaptiveMpcController.for_plant(
                            p,
                            settings,
                            sample_time_s=scenario.sample_time_s,
                            model_config=ampc_model_config if ampc_model_config is not None else known,
                        ),
                        True,
                    )
                )
            elif key == "pi":
                with _fresh_plant(scenario, config) as tp:
                    if tp.n_zones != tp.n_heaters:
                        rows.append(Row(key, False, note=f"not applicable: {tp.n_zones} zones, {tp.n_heaters} heaters"))
                        continue
                    t0 = time.perf_counter()
                    ff = steady_state_feedforward(known if known is not None else tp.config)(ref)
                    tuning = tune_pi(tp, ref, ff, sample_time_s=scenario.sample_time_s)
                    seconds["pi_tuning"] = time.perf_counter() - t0
                extra["pi_tuning"] = tuning.to_dict()

                def make_pi(p: SimulatedPlant, t: PiTuning = tuning) -> Controller:
                    return PiController.for_plant(
                        p, t.gains, sample_time_s=scenario.sample_time_s, tuning=t, reference_c=ref, model_config=known
                    )

                rows.append(run(key, make_pi, False))
            elif key == "learned":
                t0 = time.perf_counter()
                if isinstance(policy_in, MlpPolicy):
                    pol, where = policy_in, "given"
                elif policy_in is not None:
                    with user_input(f"--policy {str(policy_in)!r}"):
                        pol = MlpPolicy.load(policy_in)
                    where = str(policy_in)
                else:
                    say("  training the learned policy (imitation of the NARX-MPC)")
                    base = (
                        known if known is not None else config
                    )  # train_policy applies the scenario's [plant] keys to it again: idempotent
                    pol = train_policy(model, scenario, config=base, settings=settings, options=imitation, say=say)
                    where = str(pol.save(out / "policy.json"))
                    seconds["policy_training"] = time.perf_counter() - t0
                extra["policy"] = {"path": where, "training": pol.info}

                def make_learned(p: SimulatedPlant, q: MlpPolicy = pol) -> Controller:
                    return LearnedPolicyController(q, p_max_w=min(q.p_max_w, p.p_max_w))

                rows.append(run(key, make_learned, False))
            else:  # full-power
                t0 = time.perf_counter()
                with user_input(f"scenario {scenario.name!r} [plant]"):
                    bound = scenario_settling_bound(scenario, config)
                seconds[key] = time.perf_counter() - t0
                extra["settling_bound"] = bound.to_dict()
                rows.append(
                    Row(
                        key,
                        False,
                        metrics={"settling_time_s": bound.bound_s},
                        status="completed",
                        note="settling bound only (analysis/settling_bound.py)",
                    )
                )
        by_key = {r.key: r for r in rows}
        if known is not None:
            extra["known_config"] = known.to_dict()
            extra["known_config_differs"] = config_differences(known.to_dict(), plant_cfg.to_dict())
            notes = {
                "ampc": "physics model from the user's configuration, not the plant's",
                "pi": "feed-forward from the user's configuration; gains from the step test on the plant",
                "learned": "trained on simulators around the user's configuration",
            }
            for key, note in notes.items():
                if key in by_key and not by_key[key].note:
                    by_key[key].note = note
        if ampc_model_config is not None:
            extra["ampc_model_config"] = ampc_model_config.to_dict()
            if "ampc" in by_key:
                by_key["ampc"].note = "physics model from a configuration other than the plant's (model mismatch)"
        doc = _document(scenario, rows, seconds, extra)
        json_path = out / "comparison.json"
        json_path.write_text(json.dumps(doc, indent=2, default=_jsonable) + "\n", encoding="utf-8")
        figure = _figure(store, rows, out / "compare_worst_zone.png")
    md = out / "comparison.md"
    md.write_text(_markdown(scenario, rows, doc, figure), encoding="utf-8")
    return Comparison(out, rows, md, json_path, figure, seconds, doc)


def config_differences(known: dict[str, Any], plant: dict[str, Any], prefix: str = "") -> list[str]:
    """Dotted keys where the plant's configuration differs from the user's: ``"a.b: known -> plant"``."""
    out: list[str] = []
    for k in sorted(set(known) | set(plant)):
        a, b = known.get(k), plant.get(k)
        if isinstance(a, dict) and isinstance(b, dict):
            out += config_differences(a, b, f"{prefix}{k}.")
        elif a != b:
            out.append(f"{prefix}{k}: {_short(a)} -> {_short(b)}")
    return out


def _short(v: Any) -> str:
    text = json.dumps(v, default=_jsonable)
    return text if len(text) <= 40 else text[:37] + "..."


def _jsonable(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    raise TypeError(f"not JSON-serialisable: {type(v).__name__}")


def _brief(m: dict[str, Any]) -> str:
    parts = []
    for k, name in (
        ("avg_error_after_1000s", "avg"),
        ("max_error_after_1000s", "max"),
        ("max_overshoot", "overshoot"),
        ("settling_time_s", "settling"),
        ("step_ms_mean", "step ms"),
    ):
        v = m.get(k)
        parts.append(f"{name} {'-' if v is None else f'{v:.3g}'}")
    return ", ".join(parts)


METRIC_NAMES = {
    "avg_error_after_1000s": ("average error after 1000 s", "°C"),
    "max_error_after_1000s": ("maximum error after 1000 s", "°C"),
    "max_overshoot": ("maximum overshoot", "°C"),
    "settling_time_s": ("settling time", "s"),
}


def _versus(v: float, nv: float, unit: str) -> str:
    """How a value compares with the NARX-MPC's: the difference and the ratio."""
    diff = f"{abs(v - nv):.3g} {unit} {'lower' if v < nv else 'higher'}"
    return f"{diff}, {v / nv:.2f}x the NARX-MPC's" if nv > 0 else diff


def _verdicts(rows: list[Row]) -> tuple[list[str], dict[str, Any]]:
    """Plain sentences: who wins each accuracy and overshoot metric and by how much, where a
    baseline beats the NARX-MPC, and whether each fairness goal is met."""
    lines: list[str] = []
    goals: dict[str, Any] = {}
    by = {r.key: r for r in rows}
    narx = by.get("narx-mpc")
    controllers = [r for r in rows if r.key != "full-power" and r.metrics]
    beaten: list[str] = []
    winners: dict[str, Any] = {}
    for metric in ACCURACY:
        name, unit = METRIC_NAMES[metric]
        vals: list[tuple[float, Row]] = [
            (float(r.metrics[metric]), r) for r in controllers if r.metrics.get(metric) is not None
        ]
        if not vals:
            lines.append(f"- {name}: no controller defines it in this run.")
            continue
        best_v, best = min(vals, key=lambda t: t[0])
        winners[metric] = {"controller": best.key, "value": best_v}
        if narx is None or narx.metrics.get(metric) is None:
            lines.append(f"- {name}: best is {LABELS[best.key]} ({best_v:.3g} {unit}).")
            continue
        nv = float(narx.metrics[metric])
        others = sorted(((v, r) for v, r in vals if r.key != "narx-mpc"), key=lambda t: t[0])
        beaters = [(v, r) for v, r in others if v < nv]
        ties = [LABELS[r.key] for v, r in others if v == nv]
        tie = f" ({', '.join(ties)} ties with it)" if ties else ""
        if beaters:
            beaten.append(name)
            v, r = beaters[0]
            line = (
                f"- {name}: **{LABELS[r.key]} wins**, {v:.3g} {unit} against the NARX-MPC's {nv:.3g} {unit} "
                f"({_versus(v, nv, unit)})"
            )
            more = [f"{LABELS[q.key]} {w:.3g} {unit} ({_versus(w, nv, unit)})" for w, q in beaters[1:]]
            if more:
                line += "; also better than the NARX-MPC: " + "; ".join(more)
            lines.append(line + tie + ".")
        elif others:
            v, r = next(((w, q) for w, q in others if w > nv), others[0])
            lines.append(
                f"- {name}: the NARX-MPC is best with {nv:.3g} {unit}{tie}; next is {LABELS[r.key]} with "
                f"{v:.3g} {unit} ({_versus(v, nv, unit)})."
            )
        else:
            lines.append(f"- {name}: the NARX-MPC {nv:.3g} {unit} (no baseline defines it).")
    if narx is not None and len(controllers) > 1:
        if beaten:
            lines.insert(
                0,
                f"- **A baseline beats the NARX-MPC on {len(beaten)} of {len(ACCURACY)} accuracy and "
                f"overshoot metrics** ({', '.join(beaten)}).",
            )
        else:
            lines.insert(0, "- The NARX-MPC is best (or tied) on every accuracy and overshoot metric.")
        goals["narx_best_on_every_metric"] = not beaten
    goals["winners"] = winners
    bound = by.get("full-power")
    if bound is not None and bound.metrics.get("settling_time_s") is not None:
        lines.append(f"- settling bound (every heater at p_max): {bound.metrics['settling_time_s']:.0f} s.")
    for key, factor in ERROR_FACTOR_GOALS.items():
        goal_row = by.get(key)
        if goal_row is None or narx is None:
            continue
        a, n = goal_row.metrics.get("avg_error_after_1000s"), narx.metrics.get("avg_error_after_1000s")
        if a is None or n is None or n <= 0:
            goals[key] = {"goal": f"average error <= {factor:g} x NARX-MPC", "ratio": None, "met": None}
            continue
        ratio = a / n
        goals[key] = {"goal": f"average error <= {factor:g} x NARX-MPC", "ratio": ratio, "met": ratio <= factor}
        lines.append(
            f"- goal {LABELS[key]} average error within {factor:g}x of the NARX-MPC's: "
            f"{ratio:.2f}x, {'met' if ratio <= factor else 'missed'}."
        )
    return lines, goals


def _document(scenario: Scenario, rows: list[Row], seconds: dict[str, float], extra: dict[str, Any]) -> dict[str, Any]:
    verdicts, goals = _verdicts(rows)
    return {
        "scenario": scenario.to_dict(),
        "rows": [r.to_dict() for r in rows],
        "paper": PAPER,
        "paper_source": "docs/design.md section 5.2 (the paper's simulator, nominal plant)",
        "verdicts": verdicts,
        "goals": goals,
        "seconds": seconds,
        **extra,
    }


def _fmt(v: Any, digits: int = 3) -> str:
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if not math.isfinite(v):
            return "—"
        return f"{v:.{digits}g}" if abs(v) < 1000 else f"{v:.0f}"
    return str(v)


def _markdown(scenario: Scenario, rows: list[Row], doc: dict[str, Any], figure: Path | None) -> str:
    lines = [
        f"# Controller comparison: {scenario.name}"
        + (", on a plant other than the user's configuration" if "known_config" in doc else ""),
        "",
        f"Every controller on the same plant, seed ({scenario.seed}) and scenario ({scenario.duration_s:g} s at "
        f"{scenario.sample_time_s:g} s). The paper's numbers (its simulator, nominal plant) are in the last columns. "
        "Errors in °C, times in s; online computation is the wall time of one controller step on this machine.",
        "",
    ]
    head = ["metric", *[LABELS[r.key] for r in rows], "paper NARX-MPC", "paper AMPC", "paper MPC-guided DRL"]
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|" + "---|" * len(head))
    paper_cols = [PAPER["narx-mpc"], PAPER["ampc"], PAPER["drl"]]
    reliance = " | ".join(MODEL_RELIANCE[r.key] for r in rows)
    lines.append(f"| model reliance | {reliance} | NARX | physics | NARX-MPC (training) |")
    lines.append(
        "| needs heater temperature feedback | "
        + " | ".join(_fmt(r.needs_heater_temperatures) for r in rows)
        + " | "
        + " | ".join(_fmt(p["needs_heater_temperatures"]) for p in paper_cols)
        + " |"
    )
    for key, name in (
        ("step_ms_mean", "mean online computation [ms]"),
        ("step_ms_p99", "p99 online computation [ms]"),
        ("avg_error_after_1000s", "average error after 1000 s [°C]"),
        ("max_error_after_1000s", "maximum error after 1000 s [°C]"),
        ("max_overshoot", "maximum overshoot [°C]"),
        ("settling_time_s", "settling time (±10 °C) [s]"),
        ("fallback_steps", "fallback steps"),
    ):
        cells = [_fmt(r.metrics.get(key)) for r in rows]
        paper = [_fmt(p.get(key)) for p in paper_cols]
        lines.append(f"| {name} | " + " | ".join(cells) + " | " + " | ".join(paper) + " |")
    if "known_config" in doc:
        diffs = doc["known_config_differs"]
        lines += [
            "",
            "**The plant is not the configuration the user has.** The AMPC's physics model, the PI's feed-forward "
            "and the policy's training simulators are built from the user's configuration; the NARX model and the "
            f"PI's step test come from the plant. They differ in {len(diffs)} keys (user's -> plant's): "
            + ("; ".join(f"`{d}`" for d in diffs) if diffs else "none")
            + ".",
        ]
    lines += ["", "## Verdict", "", *doc["verdicts"], ""]
    notes = [f"- {LABELS[r.key]}: {r.note}" for r in rows if r.note]
    if notes:
        lines += ["## Notes", "", *notes, ""]
    if "pi_tuning" in doc:
        t = doc["pi_tuning"]
        lines += [
            "## PI tuning",
            "",
            f"Rule: {t['rule']} (docs/baselines.md). Kp [W/°C]: {', '.join(f'{v:.3g}' for v in t['kp_w_per_c'])}; "
            f"Ti [s]: {', '.join(f'{v:.0f}' for v in t['ti_s'])}.",
            "",
        ]
    if "policy" in doc:
        p = doc["policy"]
        lines += ["## Learned policy", "", f"Policy file: `{p['path']}`.", ""]
    if doc["seconds"]:
        lines += [
            "## Wall time of each stage [s]",
            "",
            ", ".join(f"{k} {v:.1f}" for k, v in doc["seconds"].items()),
            "",
        ]
    if figure is not None:
        lines += ["## Worst zone", "", f"![worst zone and its heater]({figure.name})", ""]
    return "\n".join(lines)


def _figure(store: RunStore, rows: list[Row], path: Path) -> Path | None:
    """The zone with the largest overshoot over all runs: its temperature and its heater's input
    for every controller (the mean heater input when zones and heaters are not paired)."""
    runs = [(r, store.load_run(r.run_id)) for r in rows if r.run_id is not None]
    if not runs:
        return None
    from thermorust.analysis.graphics import plt

    over = np.max([np.max(d.temperatures_c - d.reference_c, axis=0) for _, d in runs], axis=0)
    z = int(np.argmax(over))
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True, constrained_layout=True)
    for r, d in runs:
        ax1.plot(d.time_s, d.temperatures_c[:, z], label=LABELS[r.key])
        u = d.powers_w[:, z] if d.powers_w.shape[1] == d.temperatures_c.shape[1] else d.powers_w.mean(axis=1)
        ax2.step(d.time_s, u, where="post", label=LABELS[r.key])
    ref = np.asarray(runs[0][1].reference_c)
    ax1.plot(runs[0][1].time_s, ref[:, z] if ref.ndim == 2 else np.full(len(runs[0][1].time_s), ref[z]), "k--", lw=1)
    ax1.set_ylabel(f"zone {z + 1} [°C]")
    ax1.legend(loc="lower right", fontsize=8)
    ax1.grid(alpha=0.3)
    ax2.set_ylabel(f"heater {z + 1} [W]" if runs[0][1].powers_w.shape[1] == ref.shape[-1] else "mean heater [W]")
    ax2.set_xlabel("time [s]")
    ax2.grid(alpha=0.3)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
