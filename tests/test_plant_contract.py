"""One Plant contract, run against every Plant implementation in the repository.

Each implementation is one ``(id, factory)`` entry of :data:`PLANTS`; the factory returns a
:class:`PlantUnderTest`: the plant plus a read-back of the heater commands it currently holds
(the contract checks "all heaters off" through it). A new plant (the lab rig, a rig mock, a
wrapper) joins the whole suite by appending one entry to :data:`PLANTS`.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pytest

from loop_harness import ModelPlant, fit_linear_model
from thermorust.config.plant import PlantConfig
from thermorust.config.timeline import AmbientChange, CameraFault, HeaterFault, Timeline
from thermorust.plant.faults import AmbientPlant, CameraFaultPlant, HeaterFaultPlant
from thermorust.plant.protocol import Capability, Plant, UnsupportedCapability
from thermorust.plant.simulated import SimulatedPlant


@dataclass(frozen=True)
class PlantUnderTest:
    plant: Plant
    #: the heater commands (W) the plant currently holds, read back from the implementation
    commanded_w: Callable[[], npt.NDArray[np.float64]]


def _simulated() -> PlantUnderTest:
    # a 7 x 5 sheet under the default 5 x 3 bank: the same physics as the default, ~1 ms per step
    cfg = PlantConfig.default().replace(sheet={"nx": 7, "ny": 5}, zones={"rows": 5, "cols": 3}, heaters={"gap_m": 0.08})
    plant = SimulatedPlant(cfg, seed=3)
    return PlantUnderTest(plant, plant.powers)


def _model_plant() -> PlantUnderTest:
    plant = ModelPlant(fit_linear_model())
    return PlantUnderTest(plant, lambda: np.asarray(plant.applied[-1] if plant.applied else np.zeros(plant.n_heaters)))


def _heater_fault() -> PlantUnderTest:
    # degraded, not dead, so that every zone still heats at full power
    inner = _simulated().plant
    plant = HeaterFaultPlant(
        inner, [HeaterFault(0.0, 0, "degraded", fraction=0.5), HeaterFault(0.0, 1, "stuck", level_w=0.0)]
    )
    return PlantUnderTest(plant, plant.commanded)


def _camera_fault() -> PlantUnderTest:
    sim = _simulated().plant
    assert isinstance(sim, SimulatedPlant)
    # a hot region and a freeze far in the future: frames stay fresh and valid within the suite
    plant = CameraFaultPlant(
        sim, [CameraFault(0.0, "hot", zones=(2,), offset_c=5.0), CameraFault(1e6, "freeze")], rois=sim.rois
    )
    return PlantUnderTest(plant, sim.powers)


def _ambient() -> PlantUnderTest:
    sim = _simulated().plant
    assert isinstance(sim, SimulatedPlant)
    timeline = Timeline([100.0] * sim.n_zones, 21.0, [AmbientChange(0.0, 15.0, 600.0)])
    return PlantUnderTest(AmbientPlant(sim, timeline), sim.powers)


def _sheet_cycle() -> PlantUnderTest:
    from thermorust.config.production import ProductionSettings
    from thermorust.experiments.production import SheetCyclePlant

    sim = _simulated().plant
    assert isinstance(sim, SimulatedPlant)
    plant = SheetCyclePlant(sim, ProductionSettings(sheets=3, unload_s=12.0, idle_power_w=50.0, warmup_s=30.0))
    plant.next_sheet()
    return PlantUnderTest(plant, sim.powers)


def _virtual_rig() -> PlantUnderTest:
    # RigPlant (heater link, lab clock, frame checks, interlocks) on the virtual rig at 600x
    pytest.importorskip("serial")
    from thermorust.rig.config import RigConfig
    from thermorust.rig.virtual_rig import open_virtual_rig

    plant = open_virtual_rig(RigConfig.virtual_rig(600.0, interlocks={"overrun_limit_fraction": None}))

    def commanded() -> npt.NDArray[np.float64]:
        # what the plant says it holds must be what the device's outputs follow
        held = plant.commanded_w()
        levels = np.asarray(plant.virtual.device_levels())
        assert np.array_equal(levels, plant.config.calibration.levels_for(held.tolist())), (levels, held)
        return held

    return PlantUnderTest(plant, commanded)


#: every Plant implementation: (test id, factory). Append yours here.
PLANTS: list[tuple[str, Callable[[], PlantUnderTest]]] = [
    ("simulated", _simulated),
    ("model-plant", _model_plant),
    ("heater-fault", _heater_fault),
    ("camera-fault", _camera_fault),
    ("ambient", _ambient),
    ("sheet-cycle", _sheet_cycle),
    ("rig-virtual", _virtual_rig),
]


@pytest.fixture(params=[factory for _, factory in PLANTS], ids=[name for name, _ in PLANTS])
def put(request: pytest.FixtureRequest) -> Iterator[PlantUnderTest]:
    subject: PlantUnderTest = request.param()
    yield subject
    subject.plant.close()


def test_is_a_plant_with_sane_dimensions_and_scales(put: PlantUnderTest) -> None:
    plant = put.plant
    assert isinstance(plant, Plant)
    assert isinstance(plant.n_heaters, int) and plant.n_heaters >= 1
    assert isinstance(plant.n_zones, int) and plant.n_zones >= 1
    assert math.isfinite(plant.p_max_w) and plant.p_max_w > 0
    assert math.isfinite(plant.kelvin_per_count) and plant.kelvin_per_count > 0


def test_clock_starts_at_zero_and_advances_by_what_it_is_given(put: PlantUnderTest) -> None:
    plant = put.plant
    plant.reset()
    assert plant.time_s == 0.0
    expected = 0.0
    for seconds in (6.0, 2.5, 0.1, 12.0, 0.0):
        plant.advance(seconds)
        expected += seconds
        assert plant.time_s == pytest.approx(expected, rel=0.0, abs=1e-9), seconds
    plant.reset()
    assert plant.time_s == 0.0


def _bad_commands(n: int, p_max: float) -> list[tuple[str, npt.NDArray[np.float64]]]:
    ok = np.full(n, 0.5 * p_max)

    def with_first(value: float) -> npt.NDArray[np.float64]:
        u = ok.copy()
        u[0] = value
        return u

    return [
        ("one heater too many", np.full(n + 1, 0.5 * p_max)),
        ("one heater too few", np.full(n - 1, 0.5 * p_max)),
        ("a column instead of a vector", ok[:, None]),
        ("negative", with_first(-1.0)),
        ("above p_max_w", with_first(p_max * 1.001 + 1e-3)),
        ("NaN", with_first(math.nan)),
        ("infinite", with_first(math.inf)),
    ]


def test_apply_accepts_the_bounds_and_rejects_bad_commands_without_changing_state(put: PlantUnderTest) -> None:
    plant = put.plant
    n = plant.n_heaters
    plant.apply(np.zeros(n))
    plant.apply(np.full(n, plant.p_max_w))  # both bounds are inside the closed range
    held = np.full(n, 0.25 * plant.p_max_w)
    plant.apply(held)
    assert np.array_equal(put.commanded_w(), held)
    for what, bad in _bad_commands(n, plant.p_max_w):
        with pytest.raises(ValueError, match="powers_w"):
            plant.apply(bad)
        assert np.array_equal(put.commanded_w(), held), f"a rejected command ({what}) changed the heaters"


def test_frame_and_zone_temperatures(put: PlantUnderTest) -> None:
    plant = put.plant
    plant.reset()
    frame = plant.read_frame()
    assert isinstance(frame, np.ndarray) and frame.ndim == 2 and frame.dtype == np.uint16 and frame.size > 0
    zones = plant.zone_temperatures()
    assert isinstance(zones, np.ndarray) and zones.shape == (plant.n_zones,)
    assert np.issubdtype(zones.dtype, np.floating) and np.all(np.isfinite(zones))


def _call_capability(plant: Plant, capability: Capability) -> npt.NDArray[np.float64]:
    if capability is Capability.HEATER_TEMPERATURES:
        return plant.heater_temperatures()
    if capability is Capability.SHEET_TEMPERATURES:
        return plant.sheet_temperatures()
    assert capability is Capability.RUN_SEQUENCE  # the enum has exactly these three members
    return plant.run_sequence(np.full((4, plant.n_heaters), 0.5 * plant.p_max_w), sample_time_s=6.0)


def test_capabilities_are_declared_and_only_declared_ones_work(put: PlantUnderTest) -> None:
    plant = put.plant
    caps = plant.capabilities
    assert isinstance(caps, frozenset) and all(isinstance(c, Capability) for c in caps)
    assert set(Capability) == {
        Capability.HEATER_TEMPERATURES,
        Capability.SHEET_TEMPERATURES,
        Capability.RUN_SEQUENCE,
    }, "a new Capability needs a case in _call_capability"
    for capability in Capability:
        plant.reset()
        if capability not in caps:
            with pytest.raises(UnsupportedCapability, match=capability.value) as info:
                _call_capability(plant, capability)
            assert info.value.capability is capability
            continue
        out = _call_capability(plant, capability)
        assert np.all(np.isfinite(out)), capability
        if capability is Capability.HEATER_TEMPERATURES:
            assert out.shape == (plant.n_heaters,)
        elif capability is Capability.SHEET_TEMPERATURES:
            assert out.ndim == 2 and out.size > 0
        else:
            assert out.shape == (4, plant.n_zones)
            assert plant.time_s == pytest.approx(4 * 6.0, rel=0.0, abs=1e-9)  # four samples of 6 s ran


def test_seed_and_configuration_are_provenance_ready(put: PlantUnderTest) -> None:
    plant = put.plant
    seed = plant.seed
    assert seed is None or (isinstance(seed, int) and not isinstance(seed, bool))
    config = plant.configuration()
    assert isinstance(config, dict)
    assert json.loads(json.dumps(config, allow_nan=False)) == config


def test_close_is_idempotent_and_turns_every_heater_off(put: PlantUnderTest) -> None:
    plant = put.plant
    plant.apply(np.full(plant.n_heaters, plant.p_max_w))
    assert np.all(put.commanded_w() == plant.p_max_w)
    plant.close()
    assert np.array_equal(put.commanded_w(), np.zeros(plant.n_heaters))
    plant.close()
    assert np.array_equal(put.commanded_w(), np.zeros(plant.n_heaters))


def test_with_block_closes_on_an_exception(put: PlantUnderTest) -> None:
    plant = put.plant
    with pytest.raises(RuntimeError, match="camera lost"):
        with plant as entered:
            assert entered is plant
            plant.apply(np.full(plant.n_heaters, plant.p_max_w))
            raise RuntimeError("camera lost")
    assert np.array_equal(put.commanded_w(), np.zeros(plant.n_heaters))


def test_full_power_heats_the_zones(put: PlantUnderTest) -> None:
    plant = put.plant
    plant.reset()
    before = plant.zone_temperatures()
    plant.apply(np.full(plant.n_heaters, plant.p_max_w))
    for _ in range(5):
        plant.advance(6.0)
    after = plant.zone_temperatures()
    # 30 s at full power: ~1.2 C on the small simulated sheet, far more on the harness model;
    # 0.2 C is well above the camera noise (NETD ~0.05 K, averaged over each zone)
    assert after.mean() > before.mean() + 0.2, (before, after)
    assert np.all(after > before), (before, after)
