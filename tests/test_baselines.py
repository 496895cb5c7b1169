"""Baseline controllers (adaptive MPC, PI, learned policy), the full-power bound and `compare`.

Expected values come from independent definitions: the Rust steady-state solver and simulator
for the physics model, closed forms for SIMC and the anti-windup equilibria, an exact
first-order plant for the step-test tuning, and a loop-by-loop forward pass for the policy.
Reduced sizes: a 2 x 2 bank on a small sheet; the full comparison is benchmarks/compare_controllers.py.
"""

from __future__ import annotations

import hashlib
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from thermorust.config.controller import ControllerSettings
from thermorust.config.plant import PlantConfig
from thermorust.config.scenario import Scenario
from thermorust.control.baselines.learned import (
    LearnedPolicyController,
    MlpPolicy,
    fit_mlp,
    policy_features,
    position_features,
    rest_features,
)
from thermorust.control.baselines.pi import (
    Fopdt,
    PiController,
    PiGains,
    fit_fopdt,
    simc_pi,
    tune_pi,
)
from thermorust.control.mpc.adaptive import AdaptiveMpcController
from thermorust.control.mpc.physics_model import KELVIN, ZoneLumpedModel, roi_weights
from thermorust.control.protocol import Controller
from thermorust.experiments.closed_loop import check_compatible, run_closed_loop
from thermorust.plant.protocol import Capability, PlantBase
from thermorust.plant.simulated import SimulatedPlant, steady_state
from thermorust.store.run_store import RunStore

SMALL = dict(
    sheet={"length_x_m": 0.5, "width_y_m": 0.2, "nx": 10, "ny": 8},
    heaters={"rows": 2, "cols": 2, "pitch_x_m": 0.25, "pitch_y_m": 0.1},
    zones={"rows": 2, "cols": 2},
)
SMALL_REF = (150.0, 130.0, 140.0, 120.0)


@pytest.fixture(scope="module")
def small_config() -> PlantConfig:
    return PlantConfig.default().replace(**SMALL)


def small_scenario(duration_s: float = 300.0) -> Scenario:
    return Scenario(name="small", reference_c=SMALL_REF, duration_s=duration_s, plant=SMALL, snapshot_times_s=())


@pytest.fixture(scope="module")
def small_model(small_config: PlantConfig, tmp_path_factory: pytest.TempPathFactory) -> tuple[Any, Path]:
    from thermorust.experiments.pipeline import identify

    ident = identify(small_config, 2000, 0, tmp_path_factory.mktemp("ident"))
    return ident.model, ident.model_path


# ----------------------------------------------------------------------------- physics model
def test_lumped_model_steady_state_matches_the_simulators_steady_state() -> None:
    cfg = PlantConfig.default()
    from thermorust.config.plant import PAPER_SIM_REFERENCE_C

    ref = np.array(PAPER_SIM_REFERENCE_C)
    sim = steady_state(cfg, ref)  # Newton on the full 30 x 20 element model (Rust)
    mod = ZoneLumpedModel(cfg).steady_state(ref)
    np.testing.assert_allclose(mod["powers_w"], sim["powers_w"], atol=5.0, rtol=0.02)
    np.testing.assert_allclose(mod["heater_c"], sim["heater_c"], atol=3.0)


def test_lumped_model_open_loop_response_follows_the_simulator() -> None:
    cfg = PlantConfig.default()
    p = np.full((150, 15), 300.0)
    p[:, ::2] = 150.0
    y = SimulatedPlant(cfg, seed=0).run_sequence(p, 6.0)
    x0 = np.full(30, 21.0 + KELVIN)
    xm = ZoneLumpedModel(cfg).simulate(x0, p, 6.0)[:, :15] - KELVIN
    assert np.abs(xm - y).max() < 1.5  # a 900 s heat-up by 100-150 C


def test_lumped_model_equilibrium_is_a_fixed_point_of_the_discretized_model() -> None:
    m = ZoneLumpedModel(PlantConfig.default())
    ref = np.linspace(110.0, 170.0, 15)
    ss = m.steady_state(ref)
    x = np.concatenate([ref, ss["heater_c"]]) + KELVIN
    np.testing.assert_allclose(m.derivative(x, ss["powers_w"]), 0.0, atol=1e-9)
    d = m.discretize(x, ss["powers_w"], 6.0)
    np.testing.assert_allclose(d.A @ x + d.B @ ss["powers_w"] + d.e, x, atol=1e-8)


def test_lumped_model_jacobian_and_one_step_prediction() -> None:
    m = ZoneLumpedModel(PlantConfig.default())
    rng = np.random.default_rng(1)
    x = np.concatenate([rng.uniform(50, 160, 15), rng.uniform(150, 450, 15)]) + KELVIN
    u = rng.uniform(0, 500, 15)
    a, b = m.jacobian(x)
    num = np.empty_like(a)
    for j in range(x.size):
        h = np.zeros_like(x)
        h[j] = 1e-3
        num[:, j] = (m.derivative(x + h, u) - m.derivative(x - h, u)) / 2e-3
    np.testing.assert_allclose(a, num, atol=1e-9, rtol=1e-6)
    np.testing.assert_allclose(b[15:], np.eye(15) / PlantConfig.default().heaters.heat_capacity_j_k)
    d = m.discretize(x, u, 6.0)
    nonlinear = m.simulate(x, np.vstack([u, u]), 6.0, substeps=60)[1]
    assert np.abs(d.A @ x + d.B @ u + d.e - nonlinear).max() < 5e-3


def test_roi_weights_with_the_whole_zone_are_uniform(small_config: PlantConfig) -> None:
    cfg = small_config.replace(zones={"roi_fraction_x": 1.0, "roi_fraction_y": 1.0})
    w = roi_weights(cfg)
    # 10 x 8 elements, 2 x 2 zones: 5 x 4 = 20 elements per zone, 1/20 each
    assert w.shape == (4, 80)
    np.testing.assert_allclose(np.sort(w[0])[-20:], 1 / 20)
    assert np.count_nonzero(w[0]) == 20
    np.testing.assert_allclose(w.sum(axis=1), 1.0)


# ----------------------------------------------------------------------------- AMPC
class ZonesOnlyPlant(PlantBase):
    """A simulated plant that, like the rig, declares no heater temperatures."""

    def __init__(self, inner: SimulatedPlant) -> None:
        self.inner = inner

    def __getattr__(self, name: str) -> Any:
        if name in ("heater_temperatures", "sheet_temperatures", "run_sequence"):
            raise AttributeError(name)
        return getattr(self.inner, name)

    n_heaters = property(lambda self: self.inner.n_heaters)
    n_zones = property(lambda self: self.inner.n_zones)
    p_max_w = property(lambda self: self.inner.p_max_w)
    kelvin_per_count = property(lambda self: self.inner.kelvin_per_count)
    time_s = property(lambda self: self.inner.time_s)

    def configuration(self) -> dict[str, Any]:
        return self.inner.configuration()

    def close(self) -> None:
        self.inner.close()


def test_ampc_refuses_a_plant_without_heater_temperatures(small_config: PlantConfig) -> None:
    plant = ZonesOnlyPlant(SimulatedPlant(small_config))
    assert Capability.HEATER_TEMPERATURES not in plant.capabilities
    with pytest.raises(ValueError, match="heater surface temperatures"):
        AdaptiveMpcController.for_plant(plant)
    # built for another plant, the runner refuses it on this one before logging anything
    ampc = AdaptiveMpcController.for_plant(SimulatedPlant(small_config))
    with pytest.raises(ValueError, match="heater_temperatures"):
        check_compatible(plant, ampc, small_scenario())


def test_ampc_uses_the_narx_mpc_settings(small_config: PlantConfig) -> None:
    from thermorust.control.mpc.narx_mpc import make_mpc

    s = ControllerSettings(np=12, nc=1, alpha=2.0, beta=1e-3)
    ampc = AdaptiveMpcController.for_plant(SimulatedPlant(small_config), s)
    assert ampc._mpc.settings == make_mpc(s).settings  # the NARX-MPC's QP settings, field by field


# ----------------------------------------------------------------------------- PI
def test_pi_clamping_stops_integrating_while_saturated() -> None:
    pi = PiController(PiGains((2.0,), (100.0,)), p_max_w=500.0, integral_band_c=None)
    pi.reset(np.array([20.0]))
    for _ in range(50):  # e = 280 C: v = 560 W > 500 W, pushing further: no integration
        st = pi.step(np.array([20.0]), np.array([300.0]))
        assert st.u[0] == 500.0
    assert st.signals["integrator_w"][0] == 0.0  # type: ignore[index]  # a vector signal
    # the error reverses: with nothing wound up the output leaves the bound at once: 2 * (-1) < 0
    st = pi.step(np.array([301.0]), np.array([300.0]))
    assert st.u[0] == 0.0
    # unsaturated: I grows by Ts kp / ti e = 6 * 2 / 100 * 10 = 1.2 W per sample
    pi.reset(np.array([0.0]))
    for k in range(1, 4):
        st = pi.step(np.array([290.0]), np.array([300.0]))
        assert st.signals["integrator_w"][0] == pytest.approx(1.2 * k)  # type: ignore[index]
        assert st.u[0] == pytest.approx(20.0 + 1.2 * (k - 1))


def test_pi_back_calculation_settles_the_integrator_at_its_equilibrium() -> None:
    # saturated at p_max with Tt = Ti: I -> p_max - u_ff (closed form of the back-calculation fixed point)
    ff = 120.0
    pi = PiController(
        PiGains((2.0,), (60.0,)),
        p_max_w=500.0,
        feedforward=lambda r: np.array([ff]),
        anti_windup="back-calculation",
        integral_band_c=None,
    )
    pi.reset(np.array([20.0]))
    for _ in range(400):
        st = pi.step(np.array([20.0]), np.array([300.0]))
    assert st.signals["integrator_w"][0] == pytest.approx(500.0 - ff, rel=1e-6)  # type: ignore[index]


def test_pi_integral_band_and_bad_settings() -> None:
    pi = PiController(PiGains((1.0,), (50.0,)), p_max_w=500.0, integral_band_c=10.0)
    pi.reset(np.array([0.0]))
    st = pi.step(np.array([100.0]), np.array([120.0]))  # |e| = 20 > 10: no integration
    assert st.signals["integrator_w"][0] == 0.0  # type: ignore[index]
    st = pi.step(np.array([115.0]), np.array([120.0]))
    assert st.signals["integrator_w"][0] == pytest.approx(6.0 * 1.0 / 50.0 * 5.0)  # type: ignore[index]
    with pytest.raises(ValueError, match="anti_windup"):
        PiController(PiGains((1.0,), (50.0,)), p_max_w=500.0, anti_windup="none")
    with pytest.raises(ValueError, match="ti_s"):
        PiGains((1.0,), (0.0,))


def test_fopdt_fit_recovers_a_known_response_and_simc_closed_form() -> None:
    t = np.arange(0, 1500, 6.0)
    k, tau, theta, du = 0.45, 210.0, 48.0, 50.0
    y = 100.0 + k * du * (1 - np.exp(-np.maximum(t - theta, 0) / tau))
    fit = fit_fopdt(t, y, du)
    assert fit.gain_c_per_w == pytest.approx(k, rel=1e-3)
    assert fit.tau_s == pytest.approx(tau, rel=1e-2)
    assert fit.dead_time_s == pytest.approx(theta, abs=1.0)
    kp, ti = simc_pi(Fopdt(0.5, 200.0, 30.0, 0.0), 6.0)
    # theta' = 30 + 3 = 33 = tau_c: kp = 200 / (0.5 * 66), ti = min(200, 4 * 66)
    assert kp == pytest.approx(200.0 / 33.0)
    assert ti == pytest.approx(200.0)


class FirstOrderPlant(PlantBase):
    """Zone z = 21 C + x_z, dx_z/dt = (K_z u_z - x_z) / tau_z, integrated exactly."""

    def __init__(self, gains: np.ndarray, taus: np.ndarray) -> None:
        self.k, self.tau = gains, taus
        self.applied: list[np.ndarray] = []
        self.reset()

    n_heaters = property(lambda self: self.k.size)
    n_zones = property(lambda self: self.k.size)
    p_max_w = 500.0
    kelvin_per_count = 0.04
    time_s = property(lambda self: self._t)

    def reset(self) -> None:
        self._x = np.zeros(self.k.size)
        self._u = np.zeros(self.k.size)
        self._t = 0.0

    def apply(self, powers_w: Any) -> None:
        self._u = np.asarray(powers_w, dtype=float).copy()
        self.applied.append(self._u)

    def advance(self, seconds: float) -> None:
        a = np.exp(-seconds / self.tau)
        self._x = a * self._x + (1 - a) * self.k * self._u
        self._t += seconds

    def read_frame(self) -> Any:
        raise NotImplementedError

    def zone_temperatures(self) -> np.ndarray:
        return 21.0 + self._x

    def close(self) -> None:
        self.apply(np.zeros(self.k.size))


def test_tune_pi_step_test_recovers_a_first_order_plant_and_ends_off() -> None:
    plant = FirstOrderPlant(np.array([0.3, 0.5]), np.array([120.0, 240.0]))
    tun = tune_pi(plant, [100.0, 100.0], [200.0, 480.0], step_w=50.0, settle_s=3000.0, record_s=1800.0)
    np.testing.assert_allclose([f.gain_c_per_w for f in tun.fits], [0.3, 0.5], rtol=0.01)
    np.testing.assert_allclose([f.tau_s for f in tun.fits], [120.0, 240.0], rtol=0.02)
    assert tun.step_w == (50.0, -50.0)  # 480 + 50 would pass p_max: stepped down
    for f, kp, ti in zip(tun.fits, tun.gains.kp_w_per_c, tun.gains.ti_s, strict=True):
        want = simc_pi(f, 6.0)
        assert (kp, ti) == pytest.approx(want)
    assert np.all(plant.applied[-1] == 0.0)


# ----------------------------------------------------------------------------- learned policy
def _loop_network(doc: dict[str, Any], x: np.ndarray) -> np.ndarray:
    """The network from the JSON file, one neuron at a time (independent of MlpPolicy.forward)."""
    h = [(x[i] - doc["x_mean"][i]) / doc["x_std"][i] for i in range(len(x))]
    layers = doc["layers"]
    for li, layer in enumerate(layers):
        out = []
        for row, b in zip(layer["weights"], layer["biases"], strict=True):
            s = b + sum(w * v for w, v in zip(row, h, strict=True))
            out.append(math.tanh(s) if li < len(layers) - 1 else s)
        h = out
    return np.array(h)


def _loop_forward(doc: dict[str, Any], x: np.ndarray) -> np.ndarray:
    """The move as the file's format defines it: version 2 subtracts the network at rest on the
    reference (errors and dy zero, u(t-2) = u(t-1)), written out from the feature layout;
    version 3 subtracts it at rest with the error g_z e_z, g_z = clip((4 - |e_z|) / 2, 0, 1),
    and weights the integral term per zone."""
    if doc["version"] == 1:
        return _loop_network(doc, x)
    z, h = doc["n_zones"], doc["n_heaters"]
    dz = doc["dead_zone_c"]
    e = [50.0 * v for v in x[:z]]
    gz = [min(1.0, max(0.0, (4.0 - abs(v)) / 2.0)) for v in e]

    def through_dead_zone(v: float) -> float:  # sign(e) max(|e| - dz, 0)
        return math.copysign(max(abs(v) - dz, 0.0), v)

    seen = list(x)  # the network's error blocks through the dead zone
    rest = [0.0] * (3 * z) + list(x[3 * z : 4 * z + h]) + list(x[4 * z : 4 * z + h])
    for i in range(z):
        e_dz = through_dead_zone(e[i])
        seen[i], seen[z + i] = e_dz / 50.0, math.tanh(e_dz)
        if doc["version"] == 3:
            a_dz = through_dead_zone(gz[i] * e[i])
            rest[i], rest[z + i] = a_dz / 50.0, math.tanh(a_dz)
    move = _loop_network(doc, np.array(seen)) - _loop_network(doc, np.array(rest))
    if doc.get("integral_gain") is not None:
        if doc["version"] == 3:  # K_I (g * e)
            ge = [g * v for g, v in zip(gz, e, strict=True)]
        else:  # g K_I e, one g from 1 (max |e| <= 2 C) down to 0 (>= 4 C)
            g = min(1.0, max(0.0, (4.0 - max(abs(v) for v in e)) / 2.0))
            ge = [g * v for v in e]
        move = move + np.array([sum(k * v for k, v in zip(row, ge, strict=True)) for row in doc["integral_gain"]])
    return move


def _random_network(rng: np.random.Generator, n_in: int, z: int, h: int, hidden: int) -> dict[str, Any]:
    """The keyword arguments every random test policy shares: a 2-layer network and its scaling."""
    return dict(
        weights=[rng.normal(size=(hidden, n_in)), rng.normal(size=(h, hidden)) * 0.1],
        biases=[rng.normal(size=hidden), rng.normal(size=h) * 0.01],
        x_mean=rng.normal(size=n_in),
        x_std=rng.uniform(0.5, 2.0, size=n_in),
        n_zones=z,
        n_heaters=h,
        p_max_w=500.0,
        sample_time_s=6.0,
    )


def _random_policy(
    z: int = 2, h: int = 2, hidden: int = 5, seed: int = 0, integral: bool = True, gated: bool = True
) -> MlpPolicy:
    rng = np.random.default_rng(seed)
    return MlpPolicy(
        **_random_network(rng, 4 * z + 2 * h, z, h, hidden),
        integral_gain=rng.uniform(0.0, 0.01, size=(h, z)) if integral else None,
        dead_zone_c=0.5 if integral else 0.0,
        gated=gated,
    )


def test_policy_file_round_trip_inference_and_checksum(tmp_path: Path) -> None:
    pol = _random_policy()
    path = pol.save(tmp_path / "policy.json")
    doc = json.loads(path.read_text())
    loaded = MlpPolicy.load(path)
    for scale in (0.004, 0.01, 0.05, 1.0):  # errors 0.2 C (in the dead zone), 0.5, 2.5 (integral half on), 50 C
        x = np.random.default_rng(3).normal(size=12)
        x[:2] = scale * np.sign(x[:2])
        np.testing.assert_allclose(loaded.forward(x), _loop_forward(doc, x), rtol=1e-12, atol=1e-14)
    np.testing.assert_array_equal(loaded.forward(x), pol.forward(x))
    doc["layers"][0]["biases"][0] += 1e-9  # an edited weight
    (tmp_path / "bad.json").write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="checksum"):
        MlpPolicy.load(tmp_path / "bad.json")
    doc = json.loads(path.read_text())
    doc["version"] = 99
    (tmp_path / "v99.json").write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="version"):
        MlpPolicy.load(tmp_path / "v99.json")
    v2 = _random_policy(gated=False)  # a version-2 file: anchor at e = 0, bank-wide g
    doc = json.loads(v2.save(tmp_path / "v2.json").read_text())
    assert doc["version"] == 2
    loaded = MlpPolicy.load(tmp_path / "v2.json")
    assert not loaded.gated
    for scale in (0.004, 0.01, 0.05, 1.0):
        x = np.random.default_rng(5).normal(size=12)
        x[:2] = scale * np.sign(x[:2])
        np.testing.assert_allclose(loaded.forward(x), _loop_forward(doc, x), rtol=1e-12, atol=1e-14)


def test_policy_move_is_zero_at_rest_on_the_reference_and_version_1_files_still_load(tmp_path: Path) -> None:
    pol = _random_policy()
    c = LearnedPolicyController(pol)
    r, u = np.array([120.0, 90.0]), np.array([210.0, 35.0])
    c.reset(r)
    c.observe_applied(r, u)
    c.observe_applied(r, u)  # at rest: y(t) = y(t-1) = r, u(t-1) = u(t-2)
    st = c.step(r, r)
    np.testing.assert_array_equal(st.u, u)  # whatever the weights: no move
    assert np.any(np.abs(pol.network(c.features(r, r))) > 1e-3)  # the raw network is not zero there
    # at rest with errors inside the network's dead zone (0.5 C) only the integral term moves
    y = r - np.array([0.3, -0.2])
    c.reset(y)
    c.observe_applied(y, u)
    c.observe_applied(y, u)
    assert pol.integral_gain is not None
    np.testing.assert_allclose(c.step(y, r).u, u + 500.0 * pol.integral_gain @ (r - y), rtol=1e-12)
    # with zero weights the move is the integral term alone: K_I (g * e), g per zone
    zero = MlpPolicy(
        [w * 0 for w in pol.weights],
        [b * 0 for b in pol.biases],
        pol.x_mean,
        pol.x_std,
        2,
        2,
        500.0,
        6.0,
        integral_gain=np.array([[0.01, 0.002], [0.0, 0.02]]),
        gated=True,
    )
    c0 = LearnedPolicyController(zero)
    for e, g in (([1.0, -0.5], [1.0, 1.0]), ([3.0, 1.0], [0.5, 1.0]), ([0.5, 5.0], [1.0, 0.0])):
        c0.reset(r)
        c0.observe_applied(r, u)
        c0.observe_applied(r, u)
        y = r - np.array(e)
        c0.observe_applied(y, u)  # dy = 0 at y
        st = c0.step(y, r)
        ge = [g[0] * e[0], g[1] * e[1]]
        want = u + 500.0 * np.array([0.01 * ge[0] + 0.002 * ge[1], 0.02 * ge[1]])
        np.testing.assert_allclose(st.u, want, rtol=1e-12, atol=1e-9)
    # a version 1 file (before the rest anchor): the raw network output is the move
    v1 = MlpPolicy(pol.weights, pol.biases, pol.x_mean, pol.x_std, 2, 2, 500.0, 6.0, rest_anchor=False)
    assert v1.integral_gain is None
    path = v1.save(tmp_path / "v1.json")
    doc = json.loads(path.read_text())
    assert doc["version"] == 1
    loaded = MlpPolicy.load(path)
    x = np.random.default_rng(4).normal(size=12)
    assert not loaded.rest_anchor
    np.testing.assert_allclose(loaded.forward(x), _loop_network(doc, x), rtol=1e-12, atol=1e-14)


def test_integral_gain_is_the_steady_state_jacobian(small_config: PlantConfig) -> None:
    from thermorust.experiments.imitation import integral_gain

    r = np.array(SMALL_REF)
    k_i = integral_gain(small_config, r, 6.0, 240.0)
    jac = k_i * small_config.heaters.p_max_w * 240.0 / 6.0
    delta = np.array([0.4, -0.3, 0.2, 0.5])  # a small change of the map: powers change by J delta
    dp = steady_state(small_config, r + delta)["powers_w"] - steady_state(small_config, r)["powers_w"]
    np.testing.assert_allclose(jac @ delta, dp, rtol=0.02, atol=0.02)
    assert np.all(np.diag(jac) > 0)  # a hotter zone needs more of its own heater


def test_fit_mlp_with_the_rest_anchor_learns_an_anchored_map() -> None:
    rng = np.random.default_rng(1)
    x = rng.uniform(-1, 1, size=(600, 12))
    x_rest = rest_features(x, 2, 2)
    assert np.all(x_rest[:, :6] == 0) and np.all(x_rest[:, 10:] == x[:, 8:10])

    def g(a: np.ndarray) -> np.ndarray:
        return np.column_stack([0.3 * np.sin(a[:, 0] + a[:, 8]) + a[:, 10] * a[:, 1], np.tanh(a[:, 2] - a[:, 11])])

    y = g(x) - g(x_rest)
    ws, bs, mean, std, info = fit_mlp(x, y, hidden=(16,), max_iter=500, l2=0.0, x_rest=x_rest)
    pol = MlpPolicy(ws, bs, mean, std, 2, 2, 500.0, 6.0, gated=False)  # the version-2 anchor, x_rest above
    assert np.sqrt(np.mean((pol.forward(x) - y) ** 2)) == pytest.approx(info["train_rmse_fraction"])
    assert info["train_rmse_fraction"] < 0.02 * y.std()


def test_policy_inference_needs_no_scipy(tmp_path: Path) -> None:
    path = _random_policy().save(tmp_path / "policy.json")
    code = (
        "import sys; sys.modules['scipy'] = None\n"
        "import numpy as np\n"
        "from thermorust.control.baselines.learned import LearnedPolicyController, MlpPolicy\n"
        f"c = LearnedPolicyController(MlpPolicy.load({str(path)!r}))\n"
        "c.reset(np.array([21.0, 21.0]))\n"
        "print(c.step(np.array([21.0, 22.0]), np.array([100.0, 90.0])).u.tolist())\n"
        "assert 'scipy' not in [m.split('.')[0] for m in sys.modules if sys.modules[m] is not None]\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert out.returncode == 0, out.stderr


def test_policy_controller_is_the_velocity_form_of_the_network() -> None:
    pol = _random_policy()
    c = LearnedPolicyController(pol)
    c.reset(np.array([21.0, 21.0]))
    y0, r = np.array([21.0, 21.0]), np.array([100.0, 80.0])
    st1 = c.step(y0, r)
    f1 = policy_features(y0, y0, r, np.zeros(2), np.zeros(2), 500.0)
    doc = pol.to_dict()
    np.testing.assert_allclose(st1.u, np.clip(0.0 + 500.0 * _loop_forward(doc, f1), 0, 500))
    y1 = np.array([25.0, 23.0])
    st2 = c.step(y1, r)
    f2 = policy_features(y1, y0, r, st1.u, np.zeros(2), 500.0)
    np.testing.assert_allclose(st2.u, np.clip(st1.u + 500.0 * _loop_forward(doc, f2), 0, 500))


def test_fit_mlp_learns_a_smooth_map() -> None:
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, size=(400, 3))
    y = np.column_stack([np.sin(2 * x[:, 0]) * x[:, 1], x[:, 2] ** 2])
    ws, bs, mean, std, info = fit_mlp(x, y, hidden=(16,), max_iter=400, l2=0.0)
    h = np.tanh(((x - mean) / std) @ ws[0].T + bs[0]) @ ws[1].T + bs[1]
    assert np.sqrt(np.mean((h - y) ** 2)) == pytest.approx(info["train_rmse_fraction"])
    assert info["train_rmse_fraction"] < 0.02  # the targets' spread is about 0.3


# ----------------------------------------------------------------------------- contract
def _controllers(plant: SimulatedPlant, model: Any) -> dict[str, Controller]:
    from thermorust.control.mpc.narx_mpc import NarxMpcController

    ref = np.array(SMALL_REF)
    return {
        "narx-mpc": NarxMpcController(model, ControllerSettings(np=10)),
        "ampc": AdaptiveMpcController.for_plant(plant, ControllerSettings(np=10)),
        "pi": PiController.for_plant(plant, PiGains((8.0,) * 4, (200.0,) * 4), reference_c=ref),
        "learned": LearnedPolicyController(_random_policy(4, 4, 6)),
    }


@pytest.mark.parametrize("name", ["narx-mpc", "ampc", "pi", "learned"])
def test_controller_contract_bounds_record_and_heaters_off(
    name: str, small_config: PlantConfig, small_model: tuple[Any, Path], tmp_path: Path
) -> None:
    scenario = small_scenario(120.0)
    plant = SimulatedPlant(small_config, seed=0)
    controller = _controllers(plant, small_model[0])[name]
    with RunStore(tmp_path / "runs.sqlite") as store:
        res = run_closed_loop(plant, controller, scenario, store)
        run = store.load_run(res.run_id)
    assert res.status == "completed" and run.n_samples == scenario.n_steps + 1
    assert np.all(run.powers_w >= 0.0) and np.all(run.powers_w <= plant.p_max_w)
    assert set(controller.signals) <= set(run.signal_specs)  # the runner may add the plant's own
    for sig in controller.signals:
        if sig != "predicted_c":  # every other signal is reported every step
            assert np.all(np.isfinite(run.signals[sig])), sig
    assert np.all(plant.powers() == 0.0)  # heaters off after the run

    class Boom(RuntimeError):
        pass

    calls = {"n": 0}
    real_step = controller.step

    def failing_step(y: Any, r: Any) -> Any:
        calls["n"] += 1
        if calls["n"] == 4:
            raise Boom("controller fault")
        return real_step(y, r)

    controller.step = failing_step  # type: ignore[method-assign]  # inject a fault mid-run
    with RunStore(tmp_path / "runs2.sqlite") as store, pytest.raises(Boom):
        run_closed_loop(plant, controller, scenario, store)
    assert np.all(plant.powers() == 0.0)  # heaters off on the failure path too


def test_ampc_tracks_the_small_plant(small_config: PlantConfig, tmp_path: Path) -> None:
    scenario = small_scenario(600.0)
    plant = SimulatedPlant(small_config, seed=0)
    with RunStore(tmp_path / "runs.sqlite") as store:
        res = run_closed_loop(plant, AdaptiveMpcController.for_plant(plant), scenario, store)
        run = store.load_run(res.run_id)
    assert res.metrics["fallback_steps"] == 0
    assert np.abs(run.temperatures_c[-10:] - np.array(SMALL_REF)).max() < 1.0
    assert res.metrics["max_overshoot"] < 2.0


# ----------------------------------------------------------------------------- bound and compare
def test_compare_cli_on_a_scenario_file(
    small_config: PlantConfig, small_model: tuple[Any, Path], tmp_path: Path
) -> None:
    from thermorust.cli import main

    scen = tmp_path / "small.toml"
    plant_toml = "\n".join(
        f"[plant.{sec}]\n" + "\n".join(f"{k} = {v}" for k, v in vals.items()) for sec, vals in SMALL.items()
    )
    scen.write_text(
        "schema_version = 1\nname = 'small'\nduration_s = 1080.0\nsample_time_s = 6.0\n"
        f"reference_c = {list(SMALL_REF)}\nsnapshot_times_s = []\n{plant_toml}\n"
    )
    out = tmp_path / "cmp"
    argv = ["compare", str(scen), "--model", str(small_model[1]), "--out", str(out), "--no-progress"]
    argv += ["--episodes", "2", "--dagger-rounds", "1", "--dagger-episodes", "1", "--hidden", "8", "--max-iter", "20"]
    argv += ["--validation-episodes", "1", "--ensemble-rounds", "2"]
    argv += ["--train-duration", "300"]
    assert main(argv) == 0
    doc = json.loads((out / "comparison.json").read_text())
    rows = {r["controller"]: r for r in doc["rows"]}
    assert set(rows) == {"narx-mpc", "ampc", "pi", "learned", "full-power"}
    assert rows["ampc"]["needs_heater_temperatures"] and not rows["narx-mpc"]["needs_heater_temperatures"]
    for key in ("narx-mpc", "ampc", "pi", "learned"):
        assert rows[key]["status"] == "completed"
        assert rows[key]["metrics"]["avg_error_after_1000s"] is not None
    bound = rows["full-power"]["metrics"]["settling_time_s"]
    for key in ("narx-mpc", "ampc", "pi"):
        s = rows[key]["metrics"]["settling_time_s"]
        assert s is None or s >= bound  # nothing settles before the full-power bound
    md = (out / "comparison.md").read_text()
    assert "paper NARX-MPC" in md and "needs heater temperature feedback" in md and "## Verdict" in md
    assert (out / "compare_worst_zone.png").stat().st_size > 0
    assert MlpPolicy.load(out / "policy.json").n_zones == 4
    trained = MlpPolicy.load(out / "policy.json")
    assert "validation_error_c" in trained.info["rounds"][-1]  # --validation-episodes 1
    assert trained.info["ensemble_rounds"] == [0, 1] and trained.version == 5  # --ensemble-rounds 2; damped
    assert [b.size for b in trained.biases[:-1]] == [16]  # two 8-unit networks side by side
    # a second compare reuses the trained policy, on a plant that is not the user's configuration
    known = tmp_path / "known.toml"
    known.write_text("schema_version = 1\n[environment]\nh_top_w_m2k = 6.5\n")
    out2 = tmp_path / "cmp2"
    argv2 = ["compare", str(scen), "--model", str(small_model[1]), "--out", str(out2), "--no-progress"]
    argv2 += ["--policy", str(out / "policy.json"), "--controllers", "ampc,pi,learned", "--known-config", str(known)]
    assert main(argv2) == 0
    assert not (out2 / "policy.json").exists()
    doc2 = json.loads((out2 / "comparison.json").read_text())
    assert doc2["known_config_differs"] == ["environment.h_top_w_m2k: 6.5 -> 5.0"]
    assert doc2["known_config"]["zones"] == {**doc2["known_config"]["zones"], "rows": 2, "cols": 2}  # scenario keys
    rows2 = {r["controller"]: r for r in doc2["rows"]}
    assert all(rows2[k]["status"] == "completed" for k in ("ampc", "pi", "learned"))
    assert "user's configuration" in rows2["ampc"]["note"]
    assert doc2["pi_tuning"]["base_w"] != doc["pi_tuning"]["base_w"]  # from h_top 6.5
    md2 = (out2 / "comparison.md").read_text()
    assert "The plant is not the configuration the user has" in md2


def test_ampc_model_config_is_the_model_and_must_match_the_bank(small_config: PlantConfig) -> None:
    plant = SimulatedPlant(small_config)
    believed = small_config.replace(environment={"h_top_w_m2k": 6.0})
    ampc = AdaptiveMpcController.for_plant(plant, model_config=believed)
    assert ampc.model.h_c == pytest.approx(6.0 + small_config.environment.h_bot_w_m2k)
    with pytest.raises(ValueError, match="15 zones and 15 heaters"):
        AdaptiveMpcController.for_plant(plant, model_config=PlantConfig.default())


@pytest.mark.parametrize("name", ["ampc", "pi", "learned"])
def test_refused_frames_are_held_then_safe_stop(
    name: str, small_config: PlantConfig, small_model: tuple[Any, Path]
) -> None:
    from thermorust.control.estimation import SafeStop

    plant = SimulatedPlant(small_config, seed=0)
    c = _controllers(plant, small_model[0])[name]
    ref = np.array(SMALL_REF)
    y = plant.zone_temperatures()
    c.reset(y)
    for _ in range(3):
        u = c.step(y, ref).u
        plant.apply(u)
        plant.advance(6.0)
        y = plant.zone_temperatures()
    nan = np.full(4, np.nan)
    for _ in range(3):  # max_missing_frames = 3: bridged or held, bounds kept
        st = c.step(nan, ref)
        assert np.all(np.isfinite(st.u)) and np.all((st.u >= 0) & (st.u <= plant.p_max_w))
        if name != "ampc":
            np.testing.assert_array_equal(st.u, u)  # the last input, held
    with pytest.raises(SafeStop):
        c.step(nan, ref)


def test_compare_plant_options_take_a_file_or_a_preset_name(tmp_path: Path) -> None:
    from thermorust.cli.commands import _config_or_preset
    from thermorust.errors import UserInputError

    assert _config_or_preset("lab-like", "--config") == PlantConfig.preset("lab-like")
    assert _config_or_preset("nominal", "--known-config") == PlantConfig.default()
    f = tmp_path / "p.toml"
    f.write_text("schema_version = 1\n[environment]\nh_top_w_m2k = 6.5\n")
    assert _config_or_preset(str(f), "--known-config").environment.h_top_w_m2k == 6.5
    with pytest.raises(UserInputError, match=r"--known-config 'no-such'.*allowed \['nominal'"):
        _config_or_preset("no-such", "--known-config")


def test_integral_term_removes_the_offset_of_a_network_with_a_spurious_rest_point() -> None:
    """One zone, one heater, a static plant y = 21 C + G u. The network's move is A e/50 + B tanh(e),
    which with the version-2 anchor and K_I has a stable rest point at e0 != 0, the root of
    (A/50 + K) e = -B tanh(e), e = 0 itself being unstable. Version 3 anchors the network at the
    present error within 2 C, so the integral term alone acts there and the offset goes to zero."""
    from scipy.optimize import brentq

    gain_c_per_w, p_max, k_i, a, b = 0.2, 500.0, 0.005, 0.25, -0.012  # G p K_I = 0.5: the integral alone is stable
    r = np.array([81.0])  # needs u = 300 W, inside the bounds
    e0 = brentq(lambda e: (a / 50.0 + k_i) * e + b * np.tanh(e), 0.1, 2.0)
    assert 0.5 < e0 < 2.0
    final = {}
    for gated in (False, True):
        pol = MlpPolicy(
            weights=[np.array([[a, b, 0.0, 0.0, 0.0, 0.0]])],
            biases=[np.zeros(1)],
            x_mean=np.zeros(6),
            x_std=np.ones(6),
            n_zones=1,
            n_heaters=1,
            p_max_w=p_max,
            sample_time_s=6.0,
            integral_gain=np.array([[k_i]]),
            gated=gated,
        )
        c = LearnedPolicyController(pol)
        y = np.array([21.0])
        c.reset(y)
        for _ in range(400):
            u = c.step(y, r).u
            assert 0.0 < u[0] < p_max  # never at a bound: an offset would be the network's, not the clip's
            y = 21.0 + gain_c_per_w * u
        final[gated] = float((r - y)[0])
    assert abs(final[False]) == pytest.approx(e0, rel=1e-3)  # version 2 holds the network's rest point
    assert abs(final[True]) < 1e-6  # version 3: no offset


def _position_policy(z: int = 2, h: int = 2, hidden: int = 5, seed: int = 0) -> MlpPolicy:
    rng = np.random.default_rng(seed)
    return MlpPolicy(
        **_random_network(rng, 5 * z, z, h, hidden),
        integral_gain=rng.uniform(0.0, 0.01, size=(h, z)),
        position=True,
        feedforward_u0_w=rng.uniform(100.0, 400.0, size=h),
        feedforward_r0_c=rng.uniform(90.0, 150.0, size=z),
        feedforward_jacobian=rng.uniform(0.5, 3.0, size=(h, z)),
    )


def test_position_form_file_round_trip_and_command_against_its_definition(tmp_path: Path) -> None:
    """Version 4: u = u0 + J (r - r0) + p_max (N(x) + z), x = [e/50, tanh(e), dy/5, dy1/5, (r-21)/150],
    written out from the file; z integrates g K_I e (g = 1 within 2 C of every reference)."""
    pol = _position_policy()
    path = pol.save(tmp_path / "policy.json")
    doc = json.loads(path.read_text())
    assert doc["version"] == 4 and doc["features"] == "e/50, tanh(e/fine_error_c), dy/5, dy1/5, (r-21)/150"
    assert doc["fine_error_c"] == 1.0
    c = LearnedPolicyController(MlpPolicy.load(path))
    r = np.array([120.0, 95.0])
    ys = [np.array([119.0, 96.0]), np.array([119.5, 95.4]), np.array([119.8, 95.1]), np.array([120.3, 94.9])]
    c.reset(ys[0])
    hist = [ys[0], ys[0]]  # y(t-1), y(t-2) start at y0
    z = np.zeros(2)
    table = doc["feedforward"]
    ff = [
        table["u0_w"][i]
        + sum(j * (rv - r0) for j, rv, r0 in zip(table["jacobian_w_per_c"][i], r, table["r0_c"], strict=True))
        for i in range(2)
    ]
    for y in ys:
        dy, dy1 = (y - hist[0]) / 5.0, (hist[0] - hist[1]) / 5.0
        x = np.concatenate([(r - y) / 50.0, np.tanh(r - y), dy, dy1, (r - 21) / 150])
        want = np.clip(np.array(ff) + 500.0 * (_loop_network(doc, x) + z), 0.0, 500.0)
        np.testing.assert_allclose(c.step(y, r).u, want, rtol=1e-12)
        e = r - y  # every |e| <= 2 C: g = 1, and no heater at a bound here
        assert np.all((want > 0) & (want < 500))
        z = z + np.array([sum(k * v for k, v in zip(row, e, strict=True)) for row in doc["integral_gain"]])
        hist = [y, hist[0]]
    np.testing.assert_allclose(c.integral_state, z, rtol=1e-12)
    del doc["feedforward"]  # a version-4 file without its feed-forward is refused, even re-signed
    body = json.dumps({k: v for k, v in doc.items() if k != "sha256"}, sort_keys=True, separators=(",", ":"))
    doc["sha256"] = hashlib.sha256(body.encode()).hexdigest()
    (tmp_path / "noff.json").write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="feedforward"):
        MlpPolicy.load(tmp_path / "noff.json")
    with pytest.raises(ValueError, match="feed-forward"):  # and so is a velocity-form policy that carries one
        _random_policy().__class__(**{**_random_policy().__dict__, "feedforward_u0_w": np.zeros(2)})


def test_position_form_integral_clamps_at_a_bound() -> None:
    """A zero network whose feed-forward already asks for more than p_max: the heater is clipped,
    so a positive error does not charge z (clamping); a negative error does discharge it."""
    pol = MlpPolicy(
        [np.zeros((1, 5))],
        [np.zeros(1)],
        np.zeros(5),
        np.ones(5),
        1,
        1,
        500.0,
        6.0,
        integral_gain=np.array([[0.01]]),
        position=True,
        feedforward_u0_w=np.array([600.0]),
        feedforward_r0_c=np.array([100.0]),
        feedforward_jacobian=np.array([[2.0]]),
    )
    c = LearnedPolicyController(pol)
    c.reset(np.array([99.0]))
    for _ in range(5):
        assert c.step(np.array([99.0]), np.array([100.0])).u[0] == 500.0
    assert c.integral_state[0] == 0.0
    c.step(np.array([101.0]), np.array([100.0]))  # e = -1 C: u still clipped at 500 W, z moves down
    assert c.integral_state[0] == pytest.approx(-0.01)


def test_position_form_removes_the_offset_of_a_biased_network() -> None:
    """One zone, one heater, a static plant y = 21 C + G u. A velocity-form network with a
    spurious rest point (the version-2 test above) keeps it; in the position form the network
    gives a level with a bias (2 W) and a feed-forward 5 W off, and the integral state, the
    only accumulating term, takes both out: the loop ends at e = 0."""
    gain_c_per_w, p_max, k_i, b, bias = 0.2, 500.0, 0.002, 0.005, 0.004
    r = np.array([81.0])  # needs u = 300 W
    pol = MlpPolicy(
        weights=[np.array([[0.0, b, 0.0, 0.0, 0.0]])],
        biases=[np.array([bias])],
        x_mean=np.zeros(5),
        x_std=np.ones(5),
        n_zones=1,
        n_heaters=1,
        p_max_w=p_max,
        sample_time_s=6.0,
        integral_gain=np.array([[k_i]]),
        position=True,
        feedforward_u0_w=np.array([305.0]),
        feedforward_r0_c=np.array([81.0]),
        feedforward_jacobian=np.array([[5.0]]),
    )
    c = LearnedPolicyController(pol)
    y = np.array([79.5])
    c.reset(y)
    for _ in range(400):
        u = c.step(y, r).u
        assert 0.0 < u[0] < p_max
        y = 21.0 + gain_c_per_w * u
    assert abs(float((r - y)[0])) < 1e-6
    assert float(c.integral_state[0]) == pytest.approx((300.0 - 305.0) / p_max - bias, rel=1e-4)


def test_fit_mlp_treats_saturated_targets_as_bounds() -> None:
    """Targets min(2x, 0.5) with the clipped ones marked at_upper: the fit follows 2x below the
    bound and is free above it (it keeps rising), which a plain fit of the clipped values is not."""
    x = np.linspace(-1.0, 1.0, 201).reshape(-1, 1)
    y_true = 2.0 * x
    y = np.minimum(y_true, 0.5)
    upper = y_true >= 0.5
    ws, bs, mean, std, info = fit_mlp(x, y, hidden=(6,), max_iter=600, l2=0.0, at_upper=upper)
    pred = np.tanh(((x - mean) / std) @ ws[0].T + bs[0]) @ ws[1].T + bs[1]
    assert np.max(np.abs(pred[~upper] - y[~upper])) < 0.02
    assert np.all(pred[upper] >= 0.5 - 0.02)
    assert info["train_rmse_fraction"] < 0.01  # the bound targets count as met


def test_position_form_rest_gate_integrates_only_zones_at_rest() -> None:
    """integral_rest_dy_c: per zone, g_z = clip((4 - |e_z|)/2, 0, 1) clip((0.03 - |dy_z|)/0.02, 0, 1).
    A zone still moving (the approach) does not charge z; one at rest off its reference does."""
    k_i = np.array([[0.01, 0.002], [0.003, 0.02]])
    pol = MlpPolicy(
        [np.zeros((2, 10))],
        [np.zeros(2)],
        np.zeros(10),
        np.ones(10),
        2,
        2,
        500.0,
        6.0,
        integral_gain=k_i,
        position=True,
        feedforward_u0_w=np.array([200.0, 200.0]),
        feedforward_r0_c=np.array([100.0, 100.0]),
        feedforward_jacobian=np.eye(2),
        position_anchor=True,
        integral_rest_dy_c=(0.01, 0.03),
    )
    r = np.array([100.0, 100.0])
    c = LearnedPolicyController(MlpPolicy.from_dict(pol.to_dict()))
    c.reset(np.array([99.0, 99.5]))
    c.step(np.array([99.0, 99.5]), r)  # dy = 0: both at rest, e = (1, 0.5)
    np.testing.assert_allclose(c.integral_state, k_i @ np.array([1.0, 0.5]), rtol=1e-12)
    z0 = c.integral_state.copy()
    c.step(np.array([99.0, 99.52]), r)  # zone 2 moves by 0.02 C: half weight; zone 1 at rest
    np.testing.assert_allclose(c.integral_state, z0 + k_i @ np.array([1.0, 0.5 * 0.48]), rtol=1e-12)
    z1 = c.integral_state.copy()
    c.step(np.array([98.0, 97.0]), r)  # both move by > 0.03 C: no integration
    np.testing.assert_allclose(c.integral_state, z1, rtol=0, atol=0)


def test_position_form_anchor_gives_the_feedforward_at_rest_on_the_reference() -> None:
    """With the anchor, u = u_ff(r) + p_max (N(x) - N(x at rest on the reference) + z): at rest on
    the reference (e, dy, dy1 zero) the network adds nothing, whatever its weights, and z stays 0."""
    base = _position_policy(seed=2)
    pol = MlpPolicy(**{**base.__dict__, "position_anchor": True})
    r = np.array([118.0, 101.0])
    c = LearnedPolicyController(MlpPolicy.from_dict(pol.to_dict()))
    c.reset(r)
    want = pol.feedforward(r)
    assert np.all((want > 0) & (want < 500))
    for _ in range(3):
        np.testing.assert_allclose(c.step(r, r).u, want, rtol=1e-12)
    assert np.any(np.abs(pol.network(c.features(r, r))) > 1e-3)  # the raw network is not zero there
    y = r - np.array([0.3, -0.1])  # off the reference the network acts: N(x) - N(x_rest)
    c.reset(y)
    x = position_features(y, y, y, r)
    doc = pol.to_dict()
    x_rest = x * np.r_[np.zeros(8), np.ones(2)]  # errors, dy and dy1 zero; r kept
    want = pol.feedforward(r) + 500.0 * (_loop_network(doc, x) - _loop_network(doc, x_rest))
    np.testing.assert_allclose(c.step(y, r).u, np.clip(want, 0, 500), rtol=1e-12)


def test_version_5_damping_is_the_version_4_command_less_kd_j_g_dy(tmp_path: Path) -> None:
    """Version 5: the version-4 command less kd * J (g_e * dy) [W], written out from the file, with
    g_e = clip((4 - |e_z|)/2, 0, 1) per zone; zero at rest (dy = 0) and beyond 4 C."""
    import dataclasses

    plain = _position_policy()
    damped = MlpPolicy.load(dataclasses.replace(plain, damping_samples=20.0).save(tmp_path / "p5.json"))
    doc = json.loads((tmp_path / "p5.json").read_text())
    assert doc["version"] == 5 and doc["damping_samples"] == 20.0
    assert plain.to_dict()["version"] == 4 and "damping_samples" not in plain.to_dict()
    r = np.array([120.0, 95.0])
    ys = [np.array([119.0, 96.0]), np.array([119.5, 95.4]), np.array([117.0, 95.1]), np.array([114.0, 95.0])]
    c4, c5 = LearnedPolicyController(plain), LearnedPolicyController(damped)
    c4.reset(ys[0])
    c5.reset(ys[0])
    jac = doc["feedforward"]["jacobian_w_per_c"]
    prev = ys[0]
    for y in ys:
        u4 = c4.command(c4.features(y, r))  # unclipped, same history: the damping is all that differs
        u5 = c5.command(c5.features(y, r))
        g = [min(max((4.0 - abs(rv - yv)) / 2.0, 0.0), 1.0) for rv, yv in zip(r, y, strict=True)]
        dy = y - prev
        want = [u4[i] - 20.0 * sum(jac[i][j] * g[j] * dy[j] for j in range(2)) for i in range(2)]
        np.testing.assert_allclose(u5, want, rtol=1e-12)
        c4.observe_applied(y, np.clip(u4, 0, 500))
        c5.observe_applied(y, np.clip(u4, 0, 500))
        prev = y
    assert np.any(g == np.array([0.0, 1.0]))  # the last sample: zone 1 beyond 4 C, undamped
    del doc["damping_samples"]  # a version-5 file without its damping is refused, even re-signed
    body = json.dumps({k: v for k, v in doc.items() if k != "sha256"}, sort_keys=True, separators=(",", ":"))
    doc["sha256"] = hashlib.sha256(body.encode()).hexdigest()
    with pytest.raises(ValueError, match="damping_samples"):
        MlpPolicy.from_dict(doc)
    with pytest.raises(ValueError, match="damping_samples"):
        dataclasses.replace(_random_policy(), damping_samples=1.0)  # velocity form: no damping
    from thermorust.experiments.imitation import ImitationOptions

    with pytest.raises(ValueError, match="damping_samples"):
        ImitationOptions(damping_samples=-1.0)


def test_ensemble_policy_is_the_mean_of_its_members_networks(tmp_path: Path) -> None:
    """K policies that share the feed-forward and the integral fused into one network (the file
    format unchanged): N(x) - N(x_rest) is the members' mean, for one and two hidden layers."""
    import dataclasses

    from thermorust.control.baselines.learned import ensemble_policy

    base = _position_policy(hidden=5)
    for n_hidden in (1, 2):
        members = []
        for k in range(3):
            rng = np.random.default_rng(10 + k)
            net = _random_network(rng, 10, 2, 2, 4 + k)  # the members' widths may differ
            if n_hidden == 2:
                net["weights"].insert(1, rng.normal(size=(3, 4 + k)))
                net["weights"][-1] = rng.normal(size=(2, 3)) * 0.1
                net["biases"].insert(1, rng.normal(size=3))
            keep = {key: net[key] for key in ("weights", "biases", "x_mean", "x_std")}
            members.append(dataclasses.replace(base, **keep))
        ens = MlpPolicy.load(ensemble_policy(members).save(tmp_path / f"ens{n_hidden}.json"))
        assert ens.version == 4 and len(ens.weights) == n_hidden + 1
        rng = np.random.default_rng(0)
        for _ in range(20):
            x = np.concatenate([rng.normal(size=8) * 0.1, (rng.uniform(100, 150, size=2) - 21) / 150])
            want = np.mean([m.forward(x) for m in members], axis=0)
            np.testing.assert_allclose(ens.forward(x), want, rtol=1e-12, atol=1e-14)
        # one controller step: the shared feed-forward plus the mean level
        r, y = np.array([120.0, 95.0]), np.array([119.0, 96.0])
        c = LearnedPolicyController(ens)
        c.reset(y)
        x = position_features(y, y, y, r)
        want = np.clip(base.feedforward(r) + 500.0 * np.mean([m.forward(x) for m in members], axis=0), 0, 500)
        np.testing.assert_allclose(c.step(y, r).u, want, rtol=1e-12)
    other = dataclasses.replace(members[0], feedforward_u0_w=members[0].feedforward_u0_w + 1.0)
    with pytest.raises(ValueError, match="feedforward_u0_w"):
        ensemble_policy([members[0], other])
    with pytest.raises(ValueError, match="members"):
        ensemble_policy([])


def test_imitation_is_reproducible_and_imitates_the_teacher_compare_runs(
    small_model: tuple[Any, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    """A fixed seed gives the same weights bit for bit, and train_policy's own teacher is the
    NARX-MPC exactly as compare builds it (with the camera's zone-mean noise): before, the two
    entry points trained against slightly different teachers and gave other weights."""
    import dataclasses

    from thermorust.experiments import imitation as im
    from thermorust.experiments.pipeline import narx_mpc_for
    from thermorust.plant.simulated import simulated_plant

    model, path = small_model
    scen = small_scenario(duration_s=600.0)  # long enough for the teacher's regulation (its Kalman filter)
    opts = im.ImitationOptions(episodes=2, dagger_rounds=1, dagger_episodes=1, hidden=(8,), max_iter=15)

    def weights(pol: MlpPolicy) -> list[np.ndarray]:
        return [*pol.weights, *pol.biases]

    a = im.train_policy(model, scen, options=opts)
    b = im.train_policy(model, scen, options=opts)
    assert all(np.array_equal(u, v) for u, v in zip(weights(a), weights(b), strict=True))
    with simulated_plant(scen) as probe:
        settings = narx_mpc_for(scen, probe, model, path).settings
    plain = ControllerSettings(p_max_w=settings.p_max_w).with_overrides(scen.controller)
    assert settings.measurement_noise_c != plain.measurement_noise_c  # the difference that mattered
    assert im.teacher_settings(model, scen) == settings
    c = im.train_policy(model, scen, settings=settings, options=opts)
    assert all(np.array_equal(u, v) for u, v in zip(weights(a), weights(c), strict=True))
    d = im.train_policy(model, scen, settings=plain, options=opts)
    assert not all(np.array_equal(u, v) for u, v in zip(weights(a), weights(d), strict=True))
    # the damping is a deployment term: the rounds' data are the undamped network's unless asked
    assert a.damping_samples == opts.damping_samples > 0
    nodamp = im.train_policy(model, scen, options=dataclasses.replace(opts, damping_samples=0.0))
    assert all(np.array_equal(u, v) for u, v in zip(weights(a), weights(nodamp), strict=True))
    drivers: list[float] = []  # the damping of every policy that drives a DAgger episode

    class Recording(LearnedPolicyController):
        def command(self, features: np.ndarray) -> np.ndarray:
            drivers.append(self.policy.damping_samples)
            return super().command(features)

    monkeypatch.setattr(im, "LearnedPolicyController", Recording)
    last = dataclasses.replace(opts, validation_episodes=0)
    for inside, want in ((False, 0.0), (True, opts.damping_samples)):
        drivers.clear()
        im.train_policy(model, scen, options=dataclasses.replace(last, damping_in_rounds=inside))
        assert drivers and set(drivers) == {want}
    with pytest.raises(ValueError, match="damping_in_rounds"):
        im.ImitationOptions(damping_in_rounds=1)  # type: ignore[arg-type]  # the refusal is the test


def test_imitation_ensemble_rounds_average_the_best_validated_rounds(small_model: tuple[Any, Path]) -> None:
    from thermorust.config.scenario import plant_config
    from thermorust.experiments import imitation as im

    scen = small_scenario(duration_s=240.0)
    opts = im.ImitationOptions(
        episodes=2, dagger_rounds=2, dagger_episodes=1, hidden=(8,), max_iter=15, validation_episodes=1,
        ensemble_rounds=2,
    )  # fmt: skip
    seen: dict[int, MlpPolicy] = {}
    pol = im.train_policy(small_model[0], scen, options=opts, on_round=lambda k, p: seen.setdefault(k, p))
    errs = [r["validation_error_c"] for r in pol.info["rounds"]]
    want = sorted(int(k) for k in np.argsort(errs, kind="stable")[:2])
    assert pol.info["ensemble_rounds"] == want
    x = LearnedPolicyController(pol).features(np.array(SMALL_REF) - 1.5, np.array(SMALL_REF))
    mean = np.mean([seen[k].forward(x) for k in want], axis=0)
    np.testing.assert_allclose(pol.forward(x), mean, rtol=1e-12, atol=1e-15)
    draws = im.validation_draws(scen, plant_config(scen, None), opts)
    n_steps = int(round(scen.duration_s / scen.sample_time_s))
    assert pol.info["ensemble_validation_error_c"] == im.validation_error(pol, draws, n_steps, scen.sample_time_s)
    for bad in ({"ensemble_rounds": 4, "dagger_rounds": 2}, {"ensemble_rounds": 2, "validation_episodes": 0}):
        with pytest.raises(ValueError, match="ensemble_rounds"):
            im.ImitationOptions(**bad)


def test_imitation_validation_keeps_the_round_with_the_lowest_held_out_error(small_model: tuple[Any, Path]) -> None:
    from thermorust.config.scenario import plant_config
    from thermorust.experiments import imitation as im

    scen = small_scenario(duration_s=240.0)
    opts = im.ImitationOptions(
        episodes=2, dagger_rounds=2, dagger_episodes=1, hidden=(8,), max_iter=15, validation_episodes=1,
        validation_reference="scenario",
    )  # fmt: skip
    pol = im.train_policy(small_model[0], scen, options=opts)
    errs = [r["validation_error_c"] for r in pol.info["rounds"]]
    assert len(errs) == 3 and all(np.isfinite(errs))
    assert pol.info["selected_round"] == int(np.argmin(errs))
    # the same held-out draw (a plant drawn from its own generator, the scenario's map by default),
    # rebuilt here, scores the returned policy at the minimum
    v_rng = np.random.default_rng([opts.seed, 1])
    cfg, _ = im._draw_episode(v_rng, scen, plant_config(scen, None), opts.power_margin)
    r = scen.reference()
    draw = (cfg, r, int(v_rng.integers(2**32)))
    n_steps = int(round(scen.duration_s / scen.sample_time_s))
    assert im.validation_error(pol, [draw], n_steps, scen.sample_time_s) == pytest.approx(min(errs), rel=1e-12)
    # the score is the mean |r - y| over the last third (the episode is shorter than 1000 s)
    with SimulatedPlant(cfg, seed=draw[2]) as plant:
        ctl = LearnedPolicyController(pol)
        y = np.asarray(plant.zone_temperatures())
        ctl.reset(y)
        late = []
        for k in range(n_steps):
            plant.apply(ctl.step(y, r).u)
            plant.advance(scen.sample_time_s)
            y = np.asarray(plant.zone_temperatures())
            if k + 1 >= 2 * n_steps // 3:
                late.append(np.abs(r - y))
    assert float(np.mean(late)) == pytest.approx(min(errs), rel=1e-12)
    with pytest.raises(ValueError, match="validation_episodes"):
        im.ImitationOptions(validation_episodes=-1)
    # "scenario": the same held-out plants and noise seeds, the scenario's own map
    drawn = im.validation_draws(
        scen, plant_config(scen, None), im.ImitationOptions(validation_episodes=2, validation_reference="drawn")
    )
    own = im.validation_draws(
        scen, plant_config(scen, None), im.ImitationOptions(validation_episodes=2, validation_reference="scenario")
    )
    assert [(c, s) for c, _, s in own] == [(c, s) for c, _, s in drawn]
    assert all(np.array_equal(r_, scen.reference()) for _, r_, _ in own)
    nominal = im.validation_draws(
        scen, plant_config(scen, None), im.ImitationOptions(validation_episodes=2, validation_reference="nominal")
    )  # the training configuration itself, the same noise seeds
    assert [s for _, _, s in nominal] == [s for _, _, s in drawn]
    assert all(c == plant_config(scen, None) and np.array_equal(r_, scen.reference()) for c, r_, _ in nominal)
    with pytest.raises(ValueError, match="validation_reference"):
        im.ImitationOptions(validation_reference="camera")
