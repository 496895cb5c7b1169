"""The Kalman estimator and the regulation schedule (issue 12 item 5: smoother inputs).

Expected values come from closed forms (the zone-mean noise of independent pixels, the scalar
Riccati equation) or from the true state of a plant the test simulates itself; the controller
tests run on the loop harness, where the plant IS the fitted linear model.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from loop_harness import REF, ModelPlant, fit_linear_model
from thermorust.config.controller import ControllerSettings
from thermorust.config.plant import PlantConfig
from thermorust.config.scenario import load_scenario
from thermorust.control.estimation import OutputKalman, SafeStop, plant_zone_noise_c, zone_mean_noise_c
from thermorust.control.mpc.narx_mpc import NarxMpcController
from thermorust.plant.simulated import SimulatedPlant


@pytest.fixture(scope="module")
def linear_model() -> Any:
    return fit_linear_model()


def test_zone_mean_noise_is_the_pixel_noise_over_the_root_of_the_pixel_count() -> None:
    # NETD 0.05 K, counts of 0.04 K (uniform error, variance q^2/12), 64 x 25 pixels
    assert zone_mean_noise_c(0.05, 0.04, [1600])[0] == pytest.approx(math.sqrt(0.05**2 + 0.04**2 / 12) / 40, rel=1e-12)
    with pytest.raises(ValueError, match="n_pixels"):
        zone_mean_noise_c(0.05, 0.04, [0])
    with pytest.raises(ValueError, match="netd_k"):
        zone_mean_noise_c(-1.0, 0.04, [10])


def test_the_simulated_camera_has_the_zone_noise_the_formula_gives() -> None:
    plant = SimulatedPlant(PlantConfig.default(), seed=3)
    plant.apply(np.full(plant.n_heaters, 250.0))
    plant.advance(600.0)
    frames = np.array([plant.zone_temperatures() for _ in range(300)])  # same state, fresh noise
    sigma = plant_zone_noise_c(plant)
    assert sigma is not None and sigma.shape == (plant.n_zones,)
    from thermorust.plant.faults import scenario_plant

    wrapped = plant_zone_noise_c(scenario_plant(load_scenario("flaky-camera")))  # camera-fault wrapper
    assert wrapped is not None and wrapped == pytest.approx(sigma, rel=1e-12)
    ratio = frames.std(axis=0, ddof=1) / sigma
    assert np.mean(ratio) == pytest.approx(1.0, abs=0.05)  # 300 frames: ~1 % on the mean of 15 zones
    assert np.all((ratio > 0.8) & (ratio < 1.2))


def test_a_scalar_filter_reaches_the_riccati_gain() -> None:
    a, q, r = 0.95, 0.02, 0.05
    kf = OutputKalman(1, 1, r, q, 0.0, with_disturbance=False)
    kf.reset(np.zeros(1))
    for _ in range(300):
        kf.update(np.zeros(1), [np.array([[a]])], np.zeros(1))
    # prior variance P solves P = a^2 P R / (P + R) + Q  ->  P^2 + (R (1 - a^2) - Q) P - Q R = 0
    qq, rr = q * q, r * r
    b = rr * (1 - a * a) - qq
    p = (-b + math.sqrt(b * b + 4 * qq * rr)) / 2
    assert kf.gain[0, 0] == pytest.approx(p / (p + rr), rel=1e-9)


def test_the_filter_removes_a_model_bias_and_most_of_the_noise() -> None:
    # T+ = 1.3 T - 0.32 T- + c + bias (the model lacks the bias), y = T + v, v ~ N(0, 0.01^2)
    rng = np.random.default_rng(5)
    a1, a2, c, bias, sigma = 1.3, -0.32, 0.02 * 21.0, 0.05, 0.01
    kf = OutputKalman(1, 2, sigma, 1e-4, 1e-3)
    t = np.array([21.0, 21.0])  # T(t), T(t-1)
    kf.reset(t[:, None])
    err_est, err_raw = [], []
    for k in range(600):
        t = np.array([a1 * t[0] + a2 * t[1] + c + bias, t[0]])
        y = t[:1] + sigma * rng.standard_normal(1)
        prediction = a1 * kf.lags[0] + a2 * kf.lags[1] + c  # F(X_t) on the estimated lags
        est = kf.update(prediction, [np.array([[a1]]), np.array([[a2]])], y)
        if k >= 300:
            err_est.append(est[0] - t[0])
            err_raw.append(y[0] - t[0])
    assert kf.d[0] == pytest.approx(bias, abs=3e-3)
    assert abs(np.mean(err_est)) < 2e-3  # offset-free
    # the filter's own noise model (a disturbance random walk of 0.1 sigma per sample) leaves
    # about 0.6 sigma; the raw measurement is sigma
    assert np.sqrt(np.mean(np.square(err_est))) < 0.7 * np.sqrt(np.mean(np.square(err_raw)))


class _NoisyPlant(ModelPlant):
    """The harness plant read through a noisy camera; ``true`` is the noise-free zone value."""

    def __init__(self, model: Any, bias: np.ndarray, sigma: float, seed: int) -> None:
        super().__init__(model, bias)
        self.sigma, self.rng = sigma, np.random.default_rng(seed)

    def zone_temperatures(self) -> np.ndarray:
        return self._y[0] + self.sigma * self.rng.standard_normal(self.n_zones)

    @property
    def true(self) -> np.ndarray:
        return self._y[0].copy()


def _run(ctrl: NarxMpcController, plant: ModelPlant, refs: list[np.ndarray]) -> dict[str, np.ndarray]:
    plant.reset()
    ctrl.reset(plant.zone_temperatures())
    out: dict[str, list[Any]] = {"y": [], "true": [], "u": [], "est": [], "reg": [], "pred": []}
    for r in refs:
        out["true"].append(getattr(plant, "true", plant.zone_temperatures()))
        y = plant.zone_temperatures()
        st = ctrl.step(y, r)
        plant.apply(st.u)
        plant.advance(6.0)
        out["y"].append(y)
        out["u"].append(st.u)
        out["est"].append(st.signals["estimate_c"])
        out["reg"].append(st.signals["regulating"])
        out["pred"].append(st.signals.get("predicted_c", np.full(len(r), np.nan)))
    return {k: np.array(v) for k, v in out.items()}


def test_the_kalman_estimate_is_closer_to_the_truth_and_the_inputs_move_less(linear_model: Any) -> None:
    sigma, bias = 0.02, np.array([0.3, -0.2, 0.1])
    refs = [REF] * 250
    common = {"regulation_band_c": None, "t_over": 0.5}  # no schedule: the estimators alone
    raw = _run(
        NarxMpcController(linear_model, ControllerSettings(estimator="measured", **common)),
        _NoisyPlant(linear_model, bias, sigma, seed=1),
        refs,
    )
    ctrl = NarxMpcController(linear_model, ControllerSettings(estimator="kalman", measurement_noise_c=sigma, **common))
    kal = _run(ctrl, _NoisyPlant(linear_model, bias, sigma, seed=1), refs)
    late = slice(150, None)

    def rms(e: np.ndarray) -> float:
        return float(np.sqrt(np.mean(np.square(e))))

    assert rms(kal["est"][late] - kal["true"][late]) < 0.7 * rms(kal["y"][late] - kal["true"][late])
    du_raw = np.mean(np.abs(np.diff(raw["u"][late], axis=0)))
    du_kal = np.mean(np.abs(np.diff(kal["u"][late], axis=0)))
    assert du_kal < 0.6 * du_raw
    assert np.max(np.abs(np.mean(kal["true"][late], axis=0) - REF)) < 0.03  # still offset-free


def test_regulation_starts_after_the_dwell_and_ends_at_a_reference_step(linear_model: Any) -> None:
    s = ControllerSettings()  # the shipped schedule: band 1 C, dwell 10 samples
    assert s.estimator == "scheduled" and s.regulation_band_c == 1.0 and s.regulation_dwell == 10
    refs = [REF] * 150 + [REF + 5.0] * 150
    out = _run(NarxMpcController(linear_model, s), ModelPlant(linear_model), refs)
    inside = np.all(np.abs(np.array(refs) - out["y"]) <= 1.0, axis=1)
    first_in = next(k for k in range(9, 150) if inside[k - 9 : k + 1].all())  # 10 samples in the band
    reg = out["reg"] > 0.5
    assert not reg[:first_in].any() and reg[first_in]
    assert reg[149] and not reg[150]  # 5 C away after the step: beyond twice the band
    assert reg[-1]  # and back once settled on the new map
    assert np.max(out["y"][100:150] - REF) < 0.05  # plant == model: the bound still holds in regulation


def test_a_missing_frame_in_regulation_is_bridged_by_the_model(linear_model: Any) -> None:
    ctrl = NarxMpcController(linear_model, ControllerSettings())
    out = _run(ctrl, ModelPlant(linear_model), [REF] * 120)
    assert ctrl.regulating and out["reg"][-1] > 0.5
    st = ctrl.step(np.full(3, np.nan), REF)
    assert st.signals["measured"] == 0.0
    # plant == model (linear): the bridge is the last step's prediction of this sample
    assert st.signals["estimate_c"] == pytest.approx(out["pred"][-1], abs=1e-6)
    for _ in range(ctrl.settings.max_missing_frames - 1):
        ctrl.step(np.full(3, np.nan), REF)
    with pytest.raises(SafeStop):
        ctrl.step(np.full(3, np.nan), REF)


def test_the_pipeline_takes_the_noise_from_the_camera(linear_model: Any) -> None:
    from thermorust.experiments.pipeline import narx_mpc_for

    plant = SimulatedPlant(PlantConfig.default(), seed=0)
    rois = plant.rois
    n = (rois[:, 1] - rois[:, 0]) * (rois[:, 3] - rois[:, 2])
    expected = np.sqrt(0.05**2 + 0.04**2 / 12) / np.sqrt(n)  # the default camera: NETD 0.05 K, 0.04 K counts
    model = _fifteen_zone_stub(linear_model)
    ctrl = narx_mpc_for(load_scenario("paper-sim"), plant, model, "stub")
    assert np.asarray(ctrl.settings.measurement_noise_c) == pytest.approx(expected, rel=1e-12)


def _fifteen_zone_stub(_: Any) -> Any:
    """A 15-zone, 15-heater linear model (T+ = 0.9 T + 0.01 u + 2.1) from the harness's fit routine."""
    from thermorust.identification.dataset import Dataset
    from thermorust.identification.narx import FitOptions, fit_narx

    rng = np.random.default_rng(0)
    u = rng.uniform(0, 500, (400, 15))
    y = np.empty((400, 15))
    y[0] = 21.0
    for k in range(1, 400):
        y[k] = 0.9 * y[k - 1] + 0.01 * u[k - 1] + 2.1
    return fit_narx(Dataset(u, y, 6.0), FitOptions(nonlinear=False, train_fraction=1.0))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"estimator": "ekf"}, "estimator = 'ekf'"),
        ({"estimator": "scheduled", "regulation_band_c": None}, "needs regulation_band_c"),
        ({"measurement_noise_c": 0.0}, "measurement_noise_c"),
        ({"measurement_noise_c": [0.001, -1.0]}, "measurement_noise_c"),
        ({"kalman_process_c": -1.0}, "kalman_process_c"),
        ({"kalman_disturbance_c": float("nan")}, "kalman_disturbance_c"),
        ({"regulation_band_c": 0.0}, "regulation_band_c"),
        ({"regulation_dwell": 0}, "regulation_dwell"),
        ({"regulation_beta": -1.0}, "regulation_beta"),
        ({"regulation_t_over": "high"}, "regulation_t_over"),
        ({"regulation_beta_error_c": -0.1}, "regulation_beta_error_c"),
    ],
)
def test_bad_estimator_and_schedule_settings_are_named(kwargs: dict[str, Any], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        ControllerSettings(**kwargs)


def test_a_wrong_number_of_zone_noises_is_named(linear_model: Any) -> None:
    with pytest.raises(ValueError, match="measurement_noise_c"):
        NarxMpcController(linear_model, ControllerSettings(measurement_noise_c=[0.01, 0.01]))


def test_paper_sim_regulates_smoothly_and_the_approach_is_unchanged(tmp_path: Any) -> None:
    """The simulator in the loop: a short (4000-sample) identification, then paper-sim with the
    shipped schedule and with the raw estimator alone. Up to the first regulating sample the two
    runs are the same run; after 1000 s the schedule's moves meet the issue's 3 W."""
    from thermorust.analysis.phases import smoothness
    from thermorust.experiments.pipeline import identify, run_scenario
    from thermorust.store.run_store import RunStore

    config = PlantConfig.default()
    ident = identify(config, 4000, 0, tmp_path / "model", excitation="coverage")
    scenario = load_scenario("paper-sim")
    runs = {}
    with RunStore(tmp_path / "runs.sqlite") as store:
        for name, overrides in (("schedule", {}), ("raw", {"estimator": "measured", "regulation_band_c": None})):
            res = run_scenario(scenario, ident.model, ident.model_path, store, config=config, overrides=overrides)
            runs[name] = (res.metrics, store.load_run(res.run_id))
    (m_s, run_s), (m_r, run_r) = runs["schedule"], runs["raw"]
    reg = np.nan_to_num(run_s.signals["regulating"]) > 0.5
    first = int(np.flatnonzero(reg)[0])
    assert 300.0 < run_s.time_s[first] < 1000.0  # regulation starts after the heat-up, before 1000 s
    np.testing.assert_array_equal(run_s.powers_w[:first], run_r.powers_w[:first])
    assert m_s["settling_time_s"] == m_r["settling_time_s"]
    du_s, du_r = smoothness(run_s), smoothness(run_r)
    assert du_s is not None and du_r is not None
    assert du_s <= 3.0 < du_r
    assert m_s["avg_error_after_1000s"] <= min(0.05, m_r["avg_error_after_1000s"])


def test_the_regulation_qp_keeps_the_heaters_out_of_service(linear_model: Any) -> None:
    ctrl = NarxMpcController(linear_model, ControllerSettings(out_of_service=(2,)))
    reg = ctrl._mpc_reg
    assert reg is not None
    assert list(reg.settings.u_max) == [500.0, 0.0, 500.0]
    assert reg.settings.beta == 4e-4 and reg.settings.t_over == 0.2  # the shipped regulation weights
    assert ctrl.mpc.settings.beta == 1e-4 and ctrl.mpc.settings.t_over == 0.0  # the approach's
    large = ctrl._mpc_reg_large  # regulation with a zone beyond regulation_beta_error_c
    assert large is not None and list(large.settings.u_max) == [500.0, 0.0, 500.0]
    assert large.settings.beta == 1e-4 and large.settings.t_over == 0.2
