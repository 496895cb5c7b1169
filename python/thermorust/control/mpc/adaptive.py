"""Adaptive MPC (AMPC) on a physics model: the paper's first comparison controller (Table III).

Each sample the lumped physics model (:class:`~thermorust.control.mpc.physics_model.ZoneLumpedModel`,
zone and heater temperatures as states) is linearized around the measured zone temperatures and
the measured heater surface temperatures, discretized over the sample time, and handed to the
same condensed QP as the NARX-MPC (:class:`LinearMpc` with ``ControllerSettings.mpc_settings()``:
same horizons, weights, bounds and soft output constraint), so a comparison of the two isolates
the model. The heater temperatures are a plant capability
(:attr:`Capability.HEATER_TEMPERATURES`): the simulator has it, the lab rig does not, and the
runner refuses to start this controller on a plant without it.

A refused camera frame (the all-NaN measurement) is bridged with the model's prediction of this
sample for up to ``max_missing_frames`` samples, as the NARX-MPC does; then SafeStop.

Offset-free tracking as the NARX-MPC does it: d = x(t) - x_pred(t | t-1), the measured state minus
the model's one-step prediction from the previous sample, low-pass filtered with
``disturbance_gain`` and added to the state update of every predicted step.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import numpy.typing as npt

from thermorust.config.controller import ControllerSettings
from thermorust.config.plant import PlantConfig
from thermorust.control.estimation import MeasurementHold, missing
from thermorust.control.mpc.linear import LinearMpc, MpcSettings
from thermorust.control.mpc.physics_model import KELVIN, ZoneLumpedModel
from thermorust.control.protocol import ControlStep, SignalSpec
from thermorust.plant.protocol import Capability, Plant

log = logging.getLogger(__name__)
FloatArray = npt.NDArray[np.float64]
NUMERICAL_FAILURES: tuple[type[BaseException], ...] = (ArithmeticError, np.linalg.LinAlgError)

AMPC_SIGNALS: Mapping[str, SignalSpec] = {
    "predicted_c": SignalSpec(
        "zones", "C", "model prediction, made at this sample, of the next sample's zone temperatures", "Tnext_pred{i}_c"
    ),
    "disturbance_c": SignalSpec("zones", "C", "zone-state disturbance estimate per sample", "d{i}_c"),
    "heater_c": SignalSpec("heaters", "C", "measured heater surface temperature the model is linearized at", "th{i}_c"),
    "iterations": SignalSpec("scalar", "1", "QP solver iterations", "iterations", dtype="int"),
    "solve_time_s": SignalSpec("scalar", "s", "wall time of the QP solve", "solve_time_s"),
    "max_slack": SignalSpec("scalar", "C", "largest slack of the soft output bound", "max_slack"),
}


class AdaptiveMpcController:
    """AMPC for one plant configuration; heater temperatures come from ``heater_temperatures``
    (a callable returning deg C per heater, read at every step). :meth:`for_plant` wires both
    from a :class:`Plant` and refuses one without the capability."""

    def __init__(
        self,
        config: PlantConfig,
        heater_temperatures: Callable[[], npt.ArrayLike],
        settings: ControllerSettings | None = None,
        *,
        sample_time_s: float = 6.0,
    ) -> None:
        if not callable(heater_temperatures):
            raise ValueError("heater_temperatures must be a callable returning the heater temperatures (deg C)")
        if not (np.isfinite(sample_time_s) and sample_time_s > 0):
            raise ValueError(f"sample_time_s = {sample_time_s!r} must be a finite number > 0")
        self.settings = settings or ControllerSettings(p_max_w=config.heaters.p_max_w)
        self.model = ZoneLumpedModel(config)
        self._heaters = heater_temperatures
        self._ts = float(sample_time_s)
        self._mpc = LinearMpc(MpcSettings.from_dict(self.settings.mpc_settings()))
        self.n_zones = self.model.n_zones
        self.n_heaters = self.model.n_heaters
        self.reset(np.full(self.n_zones, config.environment.ambient_c))

    @classmethod
    def for_plant(
        cls,
        plant: Plant,
        settings: ControllerSettings | None = None,
        *,
        sample_time_s: float = 6.0,
        model_config: PlantConfig | None = None,
    ) -> AdaptiveMpcController:
        """AMPC reading ``plant``'s heater temperatures; its model from ``model_config`` (what the
        engineer believes the plant is) or, by default, from the plant's own configuration."""
        if Capability.HEATER_TEMPERATURES not in plant.capabilities:
            raise ValueError(
                f"adaptive MPC needs the heater surface temperatures, which {type(plant).__name__} does not "
                f"provide (its capabilities: {sorted(c.value for c in plant.capabilities)}); the NARX-MPC, "
                "PI and learned controllers need zone temperatures only"
            )
        if model_config is None:
            conf = plant.configuration()
            if not conf:
                raise ValueError(
                    f"adaptive MPC needs a plant configuration for its model; {type(plant).__name__} gives none "
                    "(pass model_config)"
                )
            model_config = PlantConfig.from_dict(conf)
        model = cls(model_config, plant.heater_temperatures, settings, sample_time_s=sample_time_s)
        if (model.n_zones, model.n_heaters) != (plant.n_zones, plant.n_heaters):
            raise ValueError(
                f"the model configuration has {model.n_zones} zones and {model.n_heaters} heaters; "
                f"the plant has {plant.n_zones} and {plant.n_heaters}"
            )
        return model

    # ------------------------------------------------------------------ protocol
    @property
    def p_max_w(self) -> float:
        return float(self.settings.p_max_w)

    @property
    def requires(self) -> frozenset[Capability]:
        return frozenset({Capability.HEATER_TEMPERATURES})

    @property
    def signals(self) -> Mapping[str, SignalSpec]:
        return AMPC_SIGNALS

    @property
    def sample_time_s(self) -> float:
        return self._ts  # the model is discretized for this period

    def describe(self) -> dict[str, Any]:
        return {
            **self.settings.to_dict(),
            "constraint_steps": list(self.settings.output_constraint_steps()),
            "controller": "adaptive-mpc",
            "model": "zone-lumped physics (control/mpc/physics_model.py), re-linearized every sample",
        }

    def reset(self, y0: npt.ArrayLike) -> None:
        self._check(y0, self.n_zones, "zone temperatures")
        self._u_prev = np.zeros(self.n_heaters)
        self._d_hat = np.zeros(self.model.n_states)
        self._pred: FloatArray | None = None  # x(t) predicted at t-1 without the disturbance
        self._n_fallbacks = 0
        self._hold = MeasurementHold(self.settings.max_missing_frames)

    @staticmethod
    def _check(v: npt.ArrayLike, n: int, what: str) -> FloatArray:
        a = np.asarray(v, dtype=np.float64)
        if a.shape != (n,) or not np.all(np.isfinite(a)):
            raise ValueError(f"{what} must be {n} finite values, got {a.tolist()}")
        return a

    def step(self, y: npt.ArrayLike, reference: npt.ArrayLike) -> ControlStep:
        t_start = time.perf_counter()
        s = self.settings
        z = self.n_zones
        measured = not missing(y)
        if measured:
            y = self._check(y, self.n_zones, "zone temperatures")
            self._hold.measured()
        else:  # a refused frame: bridge with this sample's prediction (SafeStop past the limit)
            pred = np.full(z, np.nan) if self._pred is None else self._pred[:z] + self._d_hat[:z] - KELVIN
            y = self._hold.bridge(pred)
        r = self._check(reference, self.n_zones, "reference")
        th = self._check(self._heaters(), self.n_heaters, "heater temperatures")
        x = np.concatenate([y, th]) + KELVIN
        u_prev = self._u_prev
        d_saved = self._d_hat.copy()
        m = None
        try:
            if self._pred is not None and s.disturbance == "equation" and measured:
                d_new = self._d_hat + s.disturbance_gain * ((x - self._pred) - self._d_hat)
                if not np.all(np.isfinite(d_new)):
                    raise FloatingPointError(f"non-finite disturbance estimate {d_new.tolist()}")
                self._d_hat = d_new
            m = self.model.discretize(x, u_prev, self._ts)
            e = m.e + self._d_hat
            res = self._mpc.step((m.A, m.B, m.C, np.zeros((z, self.n_heaters)), e, np.zeros(z)), x, u_prev, r + KELVIN)
            u = np.asarray(res.u, dtype=np.float64)
            if not np.all(np.isfinite(u)):
                raise FloatingPointError(f"MPC returned a non-finite input {u.tolist()}")
            status, fallback = str(res.status), bool(res.fallback)
            iterations, solve_time, max_slack = int(res.iterations), float(res.solve_time_s), float(res.max_slack)
        except NUMERICAL_FAILURES as err:
            log.exception("adaptive MPC step failed; applying the %s fallback input", s.fallback)
            self._d_hat = d_saved
            m = None
            u = u_prev.copy() if s.fallback == "hold_previous" else np.zeros(self.n_heaters)
            status, fallback = f"error: {type(err).__name__}: {err}", True
            iterations, solve_time, max_slack = 0, 0.0, 0.0
        self._n_fallbacks = self._n_fallbacks + 1 if fallback else 0
        if self._n_fallbacks >= s.max_consecutive_fallbacks:
            log.error("%d consecutive adaptive MPC fallbacks: all heaters off", self._n_fallbacks)
            u = np.zeros(self.n_heaters)
            status = f"{status}; all off after {self._n_fallbacks} consecutive fallbacks"
        u = np.clip(u, 0.0, s.p_max_w)
        self._u_prev = u
        # the one-step prediction of the input actually applied, for the next estimate
        self._pred = None if m is None else m.A @ x + m.B @ u + m.e
        signals: dict[str, float | int | FloatArray] = {
            "disturbance_c": self._d_hat[:z].copy(),
            "heater_c": th.copy(),
            "iterations": iterations,
            "solve_time_s": solve_time,
            "max_slack": max_slack,
        }
        if self._pred is not None and np.all(np.isfinite(self._pred)):
            signals["predicted_c"] = self._pred[:z] + self._d_hat[:z] - KELVIN
        return ControlStep(
            u=u, status=status, fallback=fallback, step_time_s=time.perf_counter() - t_start, signals=signals
        )
