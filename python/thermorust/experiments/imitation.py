"""Training the MPC-guided learned policy: behaviour cloning of the NARX-MPC plus DAgger.

Data come from closed loops on the simulator around the scenario (its plant and reference map):

- every episode draws a reference map (the scenario's map scaled about ambient by U(0.75, 1.1)
  plus N(0, 4 C) per zone, redrawn until the steady-state powers are within
  [power_margin, 1 - power_margin] x p_max, 5 % of p_max from either bound by default) and a
  plant (h_top x U(0.85, 1.15) with h_bot = h_top / 5, gap U(0.14, 0.16) m, absorptivity
  U(0.76, 0.84)), and runs from ambient for the scenario's duration;
- round 0 (behaviour cloning) applies the teacher's input, with exploration noise on a random
  share of the samples (DART: the labels stay the teacher's, the states leave its trajectory);
- rounds 1.. (DAgger) let the current policy drive (a share ``beta`` of samples still takes the
  teacher's input) and label every visited state with what the teacher would do there; the
  teacher's history records what was applied (``NarxMpcController.observe_applied``);
- after each round the MLP is refitted on all data so far (warm start from the last fit), the
  samples with every zone within the settling band weighted ``near_weight`` times (they decide
  the steady error; the heat-up's large moves would otherwise dominate the squared error), to
  the teacher's move minus the policy's integral term (:func:`integral_gain`, from the
  steady-state solver on the training configuration at the scenario's map), through the
  policy's anchor (with ``gated_anchor``, format 3: at rest within 2 C the network's move is zero
  by construction, and the integral term alone acts there);
- in the position form (format 4, the default) the labels are the teacher's level less the
  episode plant's own steady-state powers at its map (known in training only), so at rest on the
  reference the label is zero on every randomised plant; the teacher's commands at p_max or 0 are
  fitted as bounds. The policy's integral state runs along in every episode and only decides
  which states the DAgger rounds visit;
- the teacher is the NARX-MPC as ``compare`` builds it (:func:`teacher_settings`), so a fixed
  seed gives the same weights from every entry point; after each round the deployed policy (with
  ``damping_samples``, file version 5) runs held-out episodes, on the nominal configuration by
  default, and the round with the lowest error is returned (or, with ``ensemble_rounds``, the
  mean of the best few).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from threadpoolctl import threadpool_limits

from thermorust.config.controller import ControllerSettings
from thermorust.config.plant import PlantConfig
from thermorust.config.scenario import Scenario, plant_config
from thermorust.control.baselines.learned import (
    LearnedPolicyController,
    MlpPolicy,
    anchor_inputs,
    ensemble_policy,
    fit_mlp,
    integral_term,
    n_features,
    network_inputs,
    position_rest_features,
)
from thermorust.control.mpc.narx_mpc import NarxMpcController
from thermorust.experiments.pipeline import narx_mpc_for
from thermorust.plant.simulated import SimulatedPlant, simulated_plant, steady_state, steady_state_powers

FloatArray = npt.NDArray[np.float64]
Say = Callable[[str], None]
NEAR_C = 10.0  # the settling band: where the steady error is decided
REST_C = 2.0  # where the integral term is fully on: regulation
VALIDATION_REFERENCES = ("drawn", "scenario", "nominal")
VALIDATION_AFTER_S = 1000.0  # the validation score counts samples from here (the comparison's metric)


@dataclass(frozen=True)
class ImitationOptions:
    """Sizes of the training. Defaults: the benchmark size (benchmarks/RESULTS.md, "Baselines")."""

    episodes: int = 16  # behaviour-cloning episodes
    dagger_rounds: int = 6
    dagger_episodes: int = 6  # per DAgger round
    beta: float = 0.2  # share of DAgger samples that still take the teacher's input
    noise_w: float = 40.0  # exploration noise (std, W) in behaviour-cloning episodes
    noise_share: float = 0.3  # share of samples carrying it
    hidden: tuple[int, ...] = (64, 64)
    max_iter: int = 300
    l2: float = 1e-6
    near_weight: float = 30.0  # loss weight of samples with every zone within NEAR_C of its reference
    rest_weight: float = 1.0  # further factor for samples with every zone within REST_C
    power_margin: float = 0.05  # episodes' steady-state powers within [m, 1 - m] x p_max
    duration_s: float | None = None  # episode length; default: the scenario's
    # T_I of the integral term (None: none); see integral_gain(). The velocity forms (formats 2
    # and 3) were measured with 240 s; format 4 with its rest gate with 480 s (RESULTS.md 19)
    integral_time_s: float | None = 480.0
    dead_zone_c: float = 0.0  # the network's error dead zone (learned.network_inputs)
    # Format 3 (learned.gated_rest_features): the network anchored at the present error within
    # 2 C, per-zone integral weights. Off by default: it measured worse (benchmarks/RESULTS.md 19).
    gated_anchor: bool = False
    # Format 4 (learned.position_features, the default): the network gives the level beside a
    # linearized steady-state feed-forward and the integral state, which is the only accumulating
    # term; labels are the teacher's level less the episode plant's own steady state. False: format 2
    position_form: bool = True
    fine_error_c: float = 5.0  # format 4: the fine error feature tanh(e / fine_error_c)
    # format 4: a teacher's command at p_max (0) is a bound for the level, not a value to fit
    saturation_hinge: bool = True
    position_anchor: bool = True  # format 4: the network's level anchored at rest on the reference
    integral_band_c: tuple[float, float] = (2.0, 4.0)  # format 4: where the integral state integrates
    # format 4: per-zone integration only while |dy| is within this band (C per sample): at rest,
    # not during the approach (learned.rest_weights); None: one bank-wide weight on max|e|
    integral_rest_dy_c: tuple[float, float] | None = (0.01, 0.03)
    # format 4: the deployed policy's damping (learned.MlpPolicy.damping_samples, file version 5):
    # the command less this x J (g_e * dy) within the integral band. A deployment term: the
    # network imitates the teacher without it and the DAgger rounds run the network without it;
    # the validation and the returned policy include it. 0: none (RESULTS.md 19, sixth session)
    damping_samples: float = 20.0
    # True: the DAgger rounds run the damped policy too (they visit its states); the labels stay
    # the teacher's level. Off by default: measured on three seeds only (RESULTS.md 19, sixth)
    damping_in_rounds: bool = False
    # Closed-loop validation: after every round the policy alone runs this many held-out episode
    # draws (their own generator, the same draws every round) and the round with the lowest mean
    # |e| after VALIDATION_AFTER_S is returned (DAgger's guarantee is for the best policy of the
    # sequence, not the last). 0: the last round's policy.
    validation_episodes: int = 4
    # "drawn": the validation maps are drawn like the training maps; "scenario": the scenario's
    # own map (the one the policy is trained for) on randomised plants; "nominal": the scenario's
    # map on the training configuration itself (the user's), only the camera noise drawn: the
    # randomised plants' own offsets ranked the rounds poorly (RESULTS.md 19, sixth session)
    validation_reference: str = "nominal"
    # > 1: the returned policy is the mean of the networks of the rounds with the lowest validation
    # errors, this many of them, fused into one (learned.ensemble_policy); needs validation_episodes
    ensemble_rounds: int = 1
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("episodes", "max_iter"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"imitation option {name} = {v!r}: allowed an integer >= 1")
        for name in ("dagger_rounds", "dagger_episodes", "validation_episodes", "ensemble_rounds"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"imitation option {name} = {v!r}: allowed an integer >= 0")
        for name in ("beta", "noise_share", "power_margin"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"imitation option {name} = {v!r}: allowed a number in [0, 1]")
        t_i = self.integral_time_s
        if t_i is not None and not (isinstance(t_i, int | float) and np.isfinite(t_i) and t_i > 0):
            raise ValueError(f"imitation option integral_time_s = {t_i!r}: allowed None or a number > 0 (s)")
        for name in ("gated_anchor", "position_form", "saturation_hinge", "position_anchor", "damping_in_rounds"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"imitation option {name} = {getattr(self, name)!r}: allowed true or false")
        kd = self.damping_samples
        if isinstance(kd, bool) or not (isinstance(kd, int | float) and np.isfinite(kd) and kd >= 0):
            raise ValueError(f"imitation option damping_samples = {kd!r}: allowed a number >= 0 (samples)")
        if self.position_form and (self.gated_anchor or self.dead_zone_c or t_i is None):
            raise ValueError(
                "imitation option position_form = true needs integral_time_s (a number), gated_anchor = false "
                "and dead_zone_c = 0"
            )
        if self.validation_reference not in VALIDATION_REFERENCES:
            raise ValueError(
                f"imitation option validation_reference = {self.validation_reference!r}: allowed "
                f"{', '.join(map(repr, VALIDATION_REFERENCES))}"
            )
        if self.ensemble_rounds > 1 and (
            self.validation_episodes == 0 or self.ensemble_rounds > self.dagger_rounds + 1
        ):
            raise ValueError(
                f"imitation option ensemble_rounds = {self.ensemble_rounds}: allowed 0 or 1 (no ensemble), or up to "
                f"dagger_rounds + 1 = {self.dagger_rounds + 1} with validation_episodes >= 1 (it ranks the rounds)"
            )
        if not self.hidden or any(h < 1 for h in self.hidden):
            raise ValueError(f"imitation option hidden = {self.hidden!r}: allowed a list of layer sizes >= 1")


def _draw_episode(
    rng: np.random.Generator, scenario: Scenario, base: PlantConfig, margin: float = 0.0
) -> tuple[PlantConfig, FloatArray]:
    ta = scenario.ambient_c
    p_max = base.heaters.p_max_w
    r0 = scenario.reference()
    env = base.environment
    for _ in range(50):
        h_top = env.h_top_w_m2k * rng.uniform(0.85, 1.15)
        cfg = base.replace(
            environment={"h_top_w_m2k": h_top, "h_bot_w_m2k": h_top / 5.0},
            heaters={"gap_m": base.heaters.gap_m * rng.uniform(14 / 15, 16 / 15)},
            sheet={"absorptivity": float(np.clip(base.sheet.absorptivity * rng.uniform(0.95, 1.05), 0.05, 1.0))},
        )
        r = ta + (r0 - ta) * rng.uniform(0.75, 1.1) + rng.normal(0.0, 4.0, size=r0.shape)
        r = np.maximum(r, ta + 5.0)
        try:
            p = steady_state_powers(cfg, r)  # raises when the map needs powers outside [0, p_max]
        except ValueError:
            continue
        # A heater held near a bound leaves the teacher itself with a steady error (its
        # neighbours compromise); such labels would teach the policy to accept an offset.
        if np.min(p) < margin * p_max or np.max(p) > (1.0 - margin) * p_max:
            continue
        return cfg, r
    return plant_config(scenario, base), r0  # no reachable draw: the scenario itself


def _episode(
    teacher: NarxMpcController,
    learner: LearnedPolicyController | None,
    cfg: PlantConfig,
    r: FloatArray,
    n_steps: int,
    ts: float,
    seed: int,
    opts: ImitationOptions,
    rng: np.random.Generator,
    tracker: MlpPolicy,
) -> tuple[FloatArray, FloatArray, FloatArray, npt.NDArray[np.bool_]]:
    p_max = teacher.p_max_w
    # The episode plant's own steady-state powers at its map: known in training only
    level_w = np.asarray(steady_state(cfg, r)["powers_w"], dtype=np.float64) if tracker.position else None
    h = teacher.n_heaters
    shadow = learner if learner is not None else _feature_tracker(tracker)
    xs, ys, ws, sat = [], [], [], []
    with SimulatedPlant(cfg, seed=seed) as plant:
        y = np.asarray(plant.zone_temperatures())
        teacher.reset(y)
        shadow.reset(y)
        for _ in range(n_steps):
            feats = shadow.features(y, r)
            u_t = np.asarray(teacher.step(y, r).u)
            xs.append(feats)
            sat.append(np.stack([u_t >= p_max, u_t <= 0.0]))
            if level_w is None:
                ys.append(shadow.network_target(u_t))  # the teacher's move, from what was applied
            else:  # version 4: the teacher's level less this plant's steady state (module docstring)
                ys.append((u_t - level_w) / p_max)
            e_max = float(np.max(np.abs(r - y)))
            ws.append(opts.near_weight * (opts.rest_weight if e_max <= REST_C else 1.0) if e_max <= NEAR_C else 1.0)
            if learner is None:
                u = u_t
                if rng.random() < opts.noise_share:
                    u = np.clip(u_t + rng.normal(0.0, opts.noise_w, size=h), 0.0, p_max)
            elif rng.random() < opts.beta:
                u = u_t
            else:
                u = np.clip(learner.command(feats), 0.0, p_max)
            teacher.observe_applied(u)
            shadow.observe_applied(y, u)
            plant.apply(u)
            plant.advance(ts)
            y = np.asarray(plant.zone_temperatures())
    return np.asarray(xs), np.asarray(ys), np.asarray(ws), np.asarray(sat)


def validation_draws(
    scenario: Scenario, base: PlantConfig, opts: ImitationOptions
) -> list[tuple[PlantConfig, FloatArray, int]]:
    """The held-out validation episodes (plant, map, noise seed) of ``opts``: drawn like the
    training episodes but from their own generator, so every round is scored on the same ones."""
    v_rng = np.random.default_rng([opts.seed, 1])
    draws = [
        (*_draw_episode(v_rng, scenario, base, opts.power_margin), int(v_rng.integers(2**32)))
        for _ in range(opts.validation_episodes)
    ]
    if opts.validation_reference == "scenario":  # same plants, the scenario's map
        draws = [(cfg, scenario.reference(), seed) for cfg, _, seed in draws]
    elif opts.validation_reference == "nominal":  # same noise seeds, the training configuration and map
        draws = [(plant_config(scenario, base), scenario.reference(), seed) for _, _, seed in draws]
    return draws


def validation_error(
    policy: MlpPolicy, draws: list[tuple[PlantConfig, FloatArray, int]], n_steps: int, ts: float
) -> float:
    """Mean |r - y| over zones and samples from VALIDATION_AFTER_S (or the last third of a shorter
    episode) with the policy alone in the loop, averaged over the draws."""
    start = int(round(VALIDATION_AFTER_S / ts))
    if start >= n_steps:
        start = (2 * n_steps) // 3
    errs = []
    for cfg, r, seed in draws:
        ctl = LearnedPolicyController(policy)
        with SimulatedPlant(cfg, seed=seed) as plant:
            y = np.asarray(plant.zone_temperatures())
            ctl.reset(y)
            for k in range(n_steps):
                plant.apply(ctl.step(y, r).u)
                plant.advance(ts)
                y = np.asarray(plant.zone_temperatures())
                if k + 1 >= start:
                    errs.append(float(np.mean(np.abs(r - y))))
    return float(np.mean(errs))


def steady_state_jacobian(config: PlantConfig, reference_c: FloatArray) -> FloatArray:
    """J = d u_ss / d r [H, Z] in W/C: central differences of 1 C on the steady-state solver, no
    bound check."""
    r = np.asarray(reference_c, dtype=np.float64)
    jac = np.empty((config.heaters.rows * config.heaters.cols, r.size))
    for j in range(r.size):
        d = np.zeros(r.size)
        d[j] = 1.0
        jac[:, j] = (steady_state(config, r + d)["powers_w"] - steady_state(config, r - d)["powers_w"]) / 2.0
    return jac


def integral_gain(
    config: PlantConfig, reference_c: FloatArray, sample_time_s: float, integral_time_s: float
) -> FloatArray:
    """K_I = (Ts / T_I) J / p_max, J = d u_ss / d r the steady-state powers' Jacobian at the map
    (:func:`steady_state_jacobian`): per sample the term moves the powers by Ts / T_I of the
    steady-state change that removes the present error, in every zone at once (J decouples the
    neighbours' heat)."""
    jac = steady_state_jacobian(config, reference_c)
    return np.asarray(jac * (sample_time_s / integral_time_s) / config.heaters.p_max_w)


def _shell(z: int, h: int, p_max: float, ts: float, **structure: Any) -> MlpPolicy:
    """A policy with a zero network and the given structure (integral gain, feed-forward, form)."""
    n_in = n_features(z, h, bool(structure.get("position", False)))
    return MlpPolicy(
        weights=[np.zeros((h, n_in))],
        biases=[np.zeros(h)],
        x_mean=np.zeros(n_in),
        x_std=np.ones(n_in),
        n_zones=z,
        n_heaters=h,
        p_max_w=p_max,
        sample_time_s=ts,
        **structure,
    )


def _feature_tracker(template: MlpPolicy) -> LearnedPolicyController:
    """A controller shell that only keeps the feature history and, in the position form, the
    integral state (behaviour-cloning rounds)."""
    return LearnedPolicyController(template)


def train_policy(
    model: Any,
    scenario: Scenario,
    *,
    config: PlantConfig | None = None,
    settings: ControllerSettings | None = None,
    options: ImitationOptions | None = None,
    say: Say = lambda _: None,
    on_round: Callable[[int, MlpPolicy], None] | None = None,
) -> MlpPolicy:
    """Imitation of the NARX-MPC (``model``, with ``settings``) on the scenario's plant (see the
    module docstring); returns the trained policy, its training record in ``info``.
    ``on_round(round, policy)`` is called after every round's fit (studies of the rounds)."""
    with threadpool_limits(1, "blas"):  # small matrices: threads only contend (benchmarks/RESULTS.md, "Baselines")
        return _train(model, scenario, config, settings, options or ImitationOptions(), say, on_round)


def teacher_settings(model: Any, scenario: Scenario, config: PlantConfig | None = None) -> ControllerSettings:
    """The NARX-MPC's settings on the scenario's plant exactly as ``compare`` and ``run`` build them
    (:func:`thermorust.experiments.pipeline.narx_mpc_for`: the shipped settings, the scenario's
    [controller] table, the camera's zone-mean noise for the Kalman filter). Training against a
    teacher built otherwise imitates a slightly different controller than the one it is compared
    with, and gives other weights for the same seed (benchmarks/RESULTS.md section 19, sixth session)."""
    with simulated_plant(scenario, config) as probe:
        return narx_mpc_for(scenario, probe, model, "(imitation teacher)").settings


def _train(
    model: Any,
    scenario: Scenario,
    config: PlantConfig | None,
    settings: ControllerSettings | None,
    opts: ImitationOptions,
    say: Say,
    on_round: Callable[[int, MlpPolicy], None] | None = None,
) -> MlpPolicy:
    base = plant_config(scenario, config)
    p_max = base.heaters.p_max_w
    settings = settings or teacher_settings(model, scenario, config)
    # The randomised plants deliver more or less heat than the teacher's model expects, which its
    # heater-fault detector would flag; with fault_action = "flag" a flag changes no input, so
    # the labels are the same without the detector.
    if settings.fault_action == "flag":
        settings = settings.with_overrides({"fault_detection": False})
    teacher = NarxMpcController(model, settings)
    ts = scenario.sample_time_s
    n_steps = int(round((opts.duration_s or scenario.duration_s) / ts))
    rng = np.random.default_rng(opts.seed)
    z, h = teacher.n_zones, teacher.n_heaters
    k_i = None if opts.integral_time_s is None else integral_gain(base, scenario.reference(), ts, opts.integral_time_s)
    structure: dict[str, Any] = {"integral_gain": k_i, "dead_zone_c": opts.dead_zone_c, "gated": opts.gated_anchor}
    if opts.position_form:  # u_ff(r) = u0 + J (r - r0) at the scenario's map, on the training configuration
        r0 = scenario.reference()
        structure.update(
            position=True,
            feedforward_u0_w=np.asarray(steady_state(base, r0)["powers_w"], dtype=np.float64),
            feedforward_r0_c=r0,
            feedforward_jacobian=steady_state_jacobian(base, r0),
            fine_error_c=opts.fine_error_c,
            position_anchor=opts.position_anchor,
            integral_band_c=tuple(opts.integral_band_c),
            integral_rest_dy_c=None if opts.integral_rest_dy_c is None else tuple(opts.integral_rest_dy_c),
        )
    tracker = _shell(z, h, p_max, ts, **structure)
    kd = opts.damping_samples if opts.position_form else 0.0

    def deployed(pol: MlpPolicy) -> MlpPolicy:  # the policy as returned: with its damping
        return dataclasses.replace(pol, damping_samples=kd) if kd else pol

    xs: list[FloatArray] = []
    ys: list[FloatArray] = []
    wts: list[FloatArray] = []
    sats: list[npt.NDArray[np.bool_]] = []
    policy: MlpPolicy | None = None
    rounds = []
    v_draws = validation_draws(scenario, base, opts)
    best: tuple[float, int, MlpPolicy] | None = None
    scored: list[tuple[float, int, MlpPolicy]] = []  # (validation error, round, policy) of every round
    t_start = time.perf_counter()
    for rnd in range(opts.dagger_rounds + 1):
        t0 = time.perf_counter()
        n_ep = opts.episodes if rnd == 0 else opts.dagger_episodes
        driver = None if policy is None else (deployed(policy) if opts.damping_in_rounds else policy)
        learner = None if driver is None else LearnedPolicyController(driver)
        for _ in range(n_ep):
            cfg, r = _draw_episode(rng, scenario, base, opts.power_margin)
            x, y, w, s = _episode(teacher, learner, cfg, r, n_steps, ts, int(rng.integers(2**32)), opts, rng, tracker)
            sats.append(s)
            xs.append(x)
            ys.append(y)
            wts.append(w)
        t_data = time.perf_counter() - t0
        x_all, y_all = np.concatenate(xs), np.concatenate(ys)
        if k_i is not None and not opts.position_form:  # the network learns the move beyond the integral term
            y_all = y_all - integral_term(x_all, k_i, z, opts.gated_anchor)
        # version 4: the labels already are the level less the feed-forward and the integral state
        if opts.position_form:
            x_rest = position_rest_features(x_all, z) if opts.position_anchor else None
        else:
            x_rest = anchor_inputs(x_all, z, h, opts.dead_zone_c, opts.gated_anchor)
        sat_all = np.concatenate(sats)
        hinge = opts.position_form and opts.saturation_hinge
        ws, bs, mean, std, info = fit_mlp(
            network_inputs(x_all, z, opts.dead_zone_c),
            y_all,
            hidden=opts.hidden,
            l2=opts.l2,
            max_iter=opts.max_iter,
            seed=opts.seed,
            init=policy,
            sample_weight=np.concatenate(wts),
            x_rest=x_rest,
            at_upper=sat_all[:, 0] if hinge else None,
            at_lower=sat_all[:, 1] if hinge else None,
        )
        policy = MlpPolicy(ws, bs, mean, std, z, h, p_max, ts, **structure)
        rounds.append({"round": rnd, "episodes": n_ep, "data_seconds": t_data, **info})
        if on_round is not None:
            on_round(rnd, deployed(policy))
        said = ""
        if v_draws:
            v_err = validation_error(deployed(policy), v_draws, n_steps, ts)
            rounds[-1]["validation_error_c"] = v_err
            said = f", validation {v_err:.4f} C"
            scored.append((v_err, rnd, policy))
            if best is None or v_err < best[0]:
                best = (v_err, rnd, policy)
        say(
            f"  imitation round {rnd} ({'behaviour cloning' if rnd == 0 else 'DAgger'}): {info['samples']} samples, "
            f"fit rmse {info['train_rmse_fraction'] * p_max:.1f} W in {info['fit_seconds']:.1f} s{said}"
        )
    assert policy is not None  # the loop runs at least once (episodes >= 1)
    if best is None:
        policy = deployed(policy)
    members: list[int] = []
    ensemble_v: float | None = None
    if opts.ensemble_rounds > 1:
        # the mean of several rounds' networks (one round's loop jumps by up to 10x from round to
        # round); measured not reliably better than one round, so off by default (RESULTS.md 19, sixth)
        chosen = sorted(scored, key=lambda t: (t[0], t[1]))[: opts.ensemble_rounds]
        members = sorted(rnd for _, rnd, _ in chosen)
        policy = deployed(ensemble_policy([pol for _, _, pol in sorted(chosen, key=lambda t: t[1])]))
        ensemble_v = validation_error(policy, v_draws, n_steps, ts)
        say(f"  imitation: mean of rounds {members} kept (lowest validation errors), validation {ensemble_v:.4f} C")
    elif best is not None:
        policy = deployed(best[2])
        say(f"  imitation: round {best[1]} kept (lowest validation error, {best[0]:.4f} C)")
    policy.info = {
        "teacher": "narx-mpc",
        "options": {k: (list(v) if isinstance(v, tuple) else v) for k, v in opts.__dict__.items()},
        "rounds": rounds,
        "selected_round": opts.dagger_rounds if best is None else best[1],
        "ensemble_rounds": members,  # [] : one round's network (selected_round)
        "ensemble_validation_error_c": ensemble_v,
        "train_seconds": time.perf_counter() - t_start,
        "scenario": scenario.name,
    }
    return policy
