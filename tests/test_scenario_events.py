"""Scenario timelines, fault wrappers, the controller through faults, reachability, phase metrics.

Expected values come from closed forms (ramps, energies), from an independent configuration
(ambient set at construction vs changed at run time), from the other steady-state solver
(reachability's nearest map checked by the Newton inverse), or from hand-built runs.
"""

from __future__ import annotations

import numpy as np
import pytest

from loop_harness import REF, ModelPlant, fit_linear_model
from thermorust.analysis.phases import energy_kwh, phase_metrics, smoothness
from thermorust.analysis.reachability import check_reachability
from thermorust.config.controller import ControllerSettings
from thermorust.config.plant import PlantConfig
from thermorust.config.scenario import Scenario, load_scenario
from thermorust.config.timeline import CameraFault, HeaterFault
from thermorust.control.estimation import FrameGuard
from thermorust.control.mpc.narx_mpc import NarxMpcController
from thermorust.experiments.closed_loop import run_closed_loop
from thermorust.plant.faults import AmbientPlant, CameraFaultPlant, HeaterFaultPlant
from thermorust.plant.protocol import FrameUnavailable
from thermorust.plant.simulated import SimulatedPlant, steady_state
from thermorust.store.run_store import RunStore, Sample

PAPER = [165.5, 130.3, 118.2, 167.5, 127.6, 117.0, 165.4, 125.5, 114.8, 166.9, 129.8, 117.1, 167.0, 136.3, 119.7]
SMALL = PlantConfig.default().replace(sheet={"nx": 7, "ny": 5}, heaters={"gap_m": 0.08})


def _scenario(events: list[dict], **kw: object) -> Scenario:
    data = {"schema_version": 2, "name": "t", "reference_c": [100.0, 110.0, 120.0], "duration_s": 600.0}
    data.update(kw)
    data["events"] = events
    return Scenario.from_dict(data)


# --------------------------------------------------------------------------- timeline
def test_reference_steps_and_ramps_follow_their_closed_form() -> None:
    s = _scenario(
        [
            {"t_s": 60.0, "kind": "reference", "reference_c": 130.0, "zones": [1], "ramp_c_per_s": 0.5},
            {"t_s": 120.0, "kind": "reference", "reference_c": [90.0, 140.0], "zones": [2, 3]},
        ]
    )
    assert np.array_equal(s.reference_at(59.0), [100.0, 110.0, 120.0])
    assert s.reference_at(80.0)[0] == pytest.approx(100.0 + 0.5 * 20.0)  # on the ramp
    assert s.reference_at(200.0)[0] == 130.0  # 30 C at 0.5 C/s: there after 60 s
    assert np.array_equal(s.reference_at(120.0)[1:], [90.0, 140.0])
    traj = s.timeline.reference_trajectory(54.0, 3, 6.0)  # maps at 60, 66, 72 s
    assert traj[:, 0] == pytest.approx([100.0, 103.0, 106.0])
    assert s.timeline.phase_starts() == [0.0, 60.0, 120.0]


def test_ambient_ramp_and_round_trip_and_version_one() -> None:
    s = _scenario([{"t_s": 100.0, "kind": "ambient", "ambient_c": 14.0, "over_s": 200.0}])
    assert s.timeline.ambient_at(50.0) == 21.0
    assert s.timeline.ambient_at(200.0) == pytest.approx(17.5)
    assert s.timeline.ambient_at(400.0) == pytest.approx(14.0)
    assert Scenario.from_dict(s.to_dict()) == s
    v1 = load_scenario("paper-sim")
    assert v1.events == () and np.array_equal(v1.reference_at(500.0), PAPER)


@pytest.mark.parametrize(
    "event, match",
    [
        ({"t_s": 0.0, "kind": "heater", "heater": 16, "mode": "dead"}, r"heater = 16 must be an integer in 1\.\.15"),
        ({"t_s": 0.0, "kind": "heater", "heater": 1, "mode": "degraded"}, "needs fraction"),
        ({"t_s": 0.0, "kind": "camera", "mode": "drop", "probability": 1.5}, "probability = 1.5"),
        ({"t_s": 0.0, "kind": "camera", "mode": "melt"}, "mode = 'melt'"),
        ({"t_s": 700.0, "kind": "ambient", "ambient_c": 10.0}, "t_s = 700"),
        ({"t_s": 0.0, "kind": "reference", "reference_c": 10.0}, r"reference_c\[0\] = 10"),
        ({"t_s": 0.0, "kind": "reference", "reference_c": 150.0, "rate": 1}, r"unknown key\(s\) \['rate'\]"),
    ],
)
def test_bad_events_name_the_problem(event: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        _scenario([event], reference_c=[100.0] * 15)


def test_shipped_event_scenarios_load() -> None:
    for name in ("step-up", "evening", "dead-heater", "weak-heater", "flaky-camera"):
        s = load_scenario(name)
        assert s.events, name
    assert load_scenario("step-up").reference_at(900.0)[0] == 160.0


# --------------------------------------------------------------------------- wrappers
def test_heater_faults_deliver_what_they_model_and_energy_adds_up() -> None:
    sim = SimulatedPlant(SMALL, seed=1)
    faults = [
        HeaterFault(0.0, 0, "dead"),
        HeaterFault(0.0, 1, "degraded", fraction=0.85),
        HeaterFault(30.0, 2, "stuck", level_w=250.0),
    ]
    plant = HeaterFaultPlant(sim, faults)
    plant.reset()
    plant.apply(np.full(15, 400.0))
    assert sim.powers()[:3] == pytest.approx([0.0, 340.0, 400.0])
    plant.advance(60.0)  # the stuck fault starts inside this interval, at 30 s
    assert sim.powers()[2] == 250.0
    # heater energy: 60 s of everything, heater 3 at 400 W for 30 s then 250 W
    expected = 60.0 * (0.0 + 340.0 + 12 * 400.0) + 30.0 * 400.0 + 30.0 * 250.0
    assert sim.energy_ledger()["heater_power"] == pytest.approx(expected, rel=1e-9)
    assert np.array_equal(plant.commanded(), np.full(15, 400.0))


def test_camera_faults_drop_freeze_and_occlude() -> None:
    sim = SimulatedPlant(SMALL, seed=2)
    faults = [
        CameraFault(0.0, "drop", probability=0.1),
        CameraFault(60.0, "freeze", frames=2),
        CameraFault(0.0, "occlude", zones=(4,), level_c=30.0),
    ]
    plant = CameraFaultPlant(sim, faults, seed=5, rois=sim.rois)
    plant.reset()
    dropped = 0
    for _ in range(1000):
        try:
            y = plant.zone_temperatures()
            assert y[4] == 30.0
        except FrameUnavailable:
            dropped += 1
    assert 70 <= dropped <= 130  # binomial(1000, 0.1): mean 100, sd 9.5
    plant.apply(np.full(15, 300.0))
    plant.advance(66.0)
    frames = []
    while len(frames) < 3:
        try:
            frames.append(plant.zone_temperatures())
        except FrameUnavailable:
            continue
    guard = FrameGuard()
    verdicts = [guard.check(f) for f in frames]
    assert verdicts[0] is None or verdicts[0].startswith("frozen")  # first: fresh or the old frozen one
    assert sum(v is not None and v.startswith("frozen") for v in verdicts) >= 1
    assert sum(m == "frozen" for _, m, _ in plant.log) == 2


def test_ambient_change_equals_a_plant_built_at_that_ambient() -> None:
    cold = SMALL.replace(environment={"ambient_c": 14.0}, camera={"netd_k": 0.0})
    ref = SimulatedPlant(cold)
    timeline = _scenario([{"t_s": 0.0, "kind": "ambient", "ambient_c": 14.0}], reference_c=[100.0] * 15).timeline
    changed = AmbientPlant(SimulatedPlant(SMALL.replace(camera={"netd_k": 0.0})), timeline)
    for p in (ref, changed):
        p.reset()
        p.set_state(np.full((5, 7), 14.0), np.full(15, 14.0)) if p is ref else p.sim.set_state(
            np.full((5, 7), 14.0), np.full(15, 14.0)
        )
        p.apply(np.full(15, 200.0))
        p.advance(3000.0)
    assert changed.zone_temperatures() == pytest.approx(ref.zone_temperatures(), abs=0.05)
    with pytest.raises(ValueError, match="ambient changes need the simulator"):
        AmbientPlant(ModelPlant(fit_linear_model()), timeline)  # type: ignore[arg-type]  # the point of the test


# --------------------------------------------------------------------------- controller through faults
def _run(plant, settings: ControllerSettings, scenario: Scenario, tmp_path):  # type: ignore[no-untyped-def]
    model = fit_linear_model()
    ctrl = NarxMpcController(model, settings)
    with RunStore(tmp_path / "r.sqlite") as store:
        res = run_closed_loop(plant, ctrl, scenario, store)
        return res, store.load_run(res.run_id), ctrl


def _loop_scenario(duration: float = 600.0, events: list | None = None) -> Scenario:
    return Scenario.from_dict(
        {
            "schema_version": 2,
            "name": "loop",
            "reference_c": REF.tolist(),
            "duration_s": duration,
            "events": events or [],
        }
    )


def test_dropped_frames_are_bridged_and_never_a_frozen_one_used(tmp_path) -> None:  # type: ignore[no-untyped-def]
    inner = ModelPlant(fit_linear_model())
    faults = [CameraFault(6.0, "drop", probability=0.2), CameraFault(120.0, "freeze", frames=1)]
    plant = CameraFaultPlant(inner, faults, seed=3)
    res, run, _ = _run(plant, ControllerSettings(max_missing_frames=5), _loop_scenario(), tmp_path)
    assert res.status == "completed"
    refused_times = set(run.time_s[run.signals["frame_valid"] < 0.5].round(6))
    faulty = [(t, m) for t, m, channel in plant.log if channel == "zones"]
    for t, mode in faulty:
        assert round(t, 6) in refused_times, (t, mode)  # every dropped or frozen frame was refused
    assert any(m == "frozen" for _, m in faulty)
    assert np.all(run.signals["measured"][run.signals["frame_valid"] < 0.5] == 0.0)


def test_camera_lost_stops_safely_with_heaters_off(tmp_path) -> None:  # type: ignore[no-untyped-def]
    inner = ModelPlant(fit_linear_model())
    plant = CameraFaultPlant(inner, [CameraFault(60.0, "drop", probability=1.0)], seed=0)
    res, run, _ = _run(plant, ControllerSettings(max_missing_frames=2), _loop_scenario(), tmp_path)
    assert res.status == "stopped safely"
    assert run.time_s[-1] == pytest.approx(60.0 + 2 * 6.0)  # two bridged samples, the third stops
    assert np.all(run.powers_w[-1] == 0.0) and np.all(inner.applied[-1] == 0.0)


def test_declared_out_of_service_heater_stays_at_zero(tmp_path) -> None:  # type: ignore[no-untyped-def]
    res, run, ctrl = _run(
        ModelPlant(fit_linear_model()), ControllerSettings(out_of_service=(2,)), _loop_scenario(), tmp_path
    )
    assert res.status == "completed"
    assert np.all(run.powers_w[:, 1] == 0.0) and np.any(run.powers_w[:, 0] > 0)
    assert ctrl.out_of_service == frozenset({1})


def test_no_false_flags_on_an_exact_model_and_a_dead_heater_is_found(tmp_path) -> None:  # type: ignore[no-untyped-def]
    _, run, ctrl = _run(ModelPlant(fit_linear_model()), ControllerSettings(), _loop_scenario(900.0), tmp_path / "a")
    assert ctrl.flagged_heaters == frozenset()
    plant = HeaterFaultPlant(ModelPlant(fit_linear_model()), [HeaterFault(300.0, 1, "dead")])
    (tmp_path / "b").mkdir()
    _, run, ctrl = _run(plant, ControllerSettings(), _loop_scenario(900.0), tmp_path / "b")
    assert ctrl.flagged_heaters == frozenset({1})
    first = run.time_s[np.flatnonzero(run.signals["heater_fault"][:, 1] > 0.5)[0]]
    assert 300.0 < first <= 420.0


def test_reference_ramp_is_planned_over_the_horizon(tmp_path) -> None:  # type: ignore[no-untyped-def]
    events = [
        {
            "t_s": 300.0,
            "kind": "reference",
            "reference_c": (REF + 10).tolist(),
            "zones": [1, 2, 3],
            "ramp_c_per_s": 0.05,
        }
    ]
    sc = _loop_scenario(900.0, events)
    model = fit_linear_model()
    tl = sc.timeline
    lag = {}
    for preview in (True, False):
        ctrl = NarxMpcController(model, ControllerSettings(reference_preview=preview))
        n = ctrl.settings.np
        ctrl.reference_plan = lambda k, n=n: tl.reference_trajectory(k * 6.0, n, 6.0)
        with RunStore(tmp_path / f"r{preview}.sqlite") as store:
            res = run_closed_loop(ModelPlant(model), ctrl, sc, store)
            run = store.load_run(res.run_id)
        ramp = (run.time_s > 320.0) & (run.time_s < 480.0)
        lag[preview] = float(np.mean(np.abs(run.reference_c[ramp] - run.temperatures_c[ramp])))
        assert np.max(run.temperatures_c - run.reference_c) < 0.05  # no overshoot either way
    # held at today's map, the output bound y <= r keeps the plan below today's value: it lags far
    # behind; planned against the ramp it follows within a fraction of a degree
    assert lag[True] < 0.3 and lag[False] > 4 * lag[True]


# --------------------------------------------------------------------------- reachability, phases
def test_paper_map_reachable_and_far_gap_plant_unreachable_both_ways() -> None:
    ok = check_reachability(None, PAPER)
    assert ok.reachable and 0 < ok.powers_w.max() < 500.0
    cfg = PlantConfig.default().replace(environment={"h_top_w_m2k": 10.0, "h_bot_w_m2k": 2.0}, heaters={"gap_m": 0.18})
    bad = check_reachability(cfg, PAPER)
    assert not bad.reachable
    gaps = dict(bad.zone_gaps)
    assert min(gaps.values()) < -0.5 and max(gaps.values()) > 0.5  # too cold and too hot zones
    assert "too cold" in bad.summary() and "too hot" in bad.summary()
    # the nearest map is held by powers inside the bounds, says the independent Newton inverse
    p = steady_state(cfg, bad.nearest_c)["powers_w"]
    assert np.all(p > -1.0) and np.all(p < 501.0)


def test_phase_metrics_from_a_hand_built_run(tmp_path) -> None:  # type: ignore[no-untyped-def]
    sc = _scenario([{"t_s": 60.0, "kind": "reference", "reference_c": 120.0, "zones": [1]}], duration_s=120.0)
    with RunStore(tmp_path / "h.sqlite") as store:
        rid = store.create_run(
            scenario=sc.to_dict(),
            plant_config={},
            controller={},
            signals={},
            n_zones=3,
            n_heaters=1,
            sample_time_s=6.0,
            plant_kind="hand",
        )
        for k in range(21):
            t = 6.0 * k
            r = sc.reference_at(t)
            y = r.copy()
            if t >= 60.0:  # after the step: 2 C short, then 1.5 C over at 84 s, then exact from 96 s
                y[0] = 118.0 if t < 84.0 else 121.5 if t < 96.0 else 120.0
            store.append_sample(
                rid, Sample(k=k, time_s=t, temperatures_c=y, reference_c=r, powers_w=np.array([100.0 + k]))
            )
        run = store.load_run(rid)
    phases = phase_metrics(run)
    assert [p["start_s"] for p in phases] == [0.0, 60.0]
    assert phases[1]["max_overshoot"] == pytest.approx(1.5)
    assert phases[1]["settling_1c_s"] == pytest.approx(36.0)  # 96 s - 60 s
    assert phases[1]["settling_10c_s"] == pytest.approx(0.0)
    assert energy_kwh(run) == pytest.approx(sum((100.0 + k) * 6.0 for k in range(20)) / 3.6e6)
    assert smoothness(run, after_s=0.0) == pytest.approx(1.0)
