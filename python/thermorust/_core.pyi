"""Type stubs for the private Rust extension module thermorust._core."""

from typing import Any

import numpy as _np
import numpy as np
import numpy.typing as _npt
import numpy.typing as npt
from numpy.typing import NDArray

__version__: str

# --- sim ---

class SheetSimulator:
    def __init__(self, config_json: str, seed: int = 0) -> None: ...
    @property
    def n_heaters(self) -> int: ...
    @property
    def n_zones(self) -> int: ...
    @property
    def time_s(self) -> float: ...
    @property
    def dt_s(self) -> float: ...
    @property
    def stability_limit_s(self) -> float: ...
    @property
    def frame_index(self) -> int: ...
    @property
    def sag_amplitude_m(self) -> float: ...
    @property
    def element_capacity_j_k(self) -> float: ...
    def reset(self) -> None: ...
    @property
    def ambient_c(self) -> float: ...
    def set_ambient_c(self, ambient_c: float) -> None: ...
    def apply(self, powers_w: npt.NDArray[np.float64]) -> None: ...
    def powers(self) -> npt.NDArray[np.float64]: ...
    def advance(self, seconds: float) -> None: ...
    def step(self, h: float) -> None: ...
    def read_frame(self) -> npt.NDArray[np.uint16]: ...
    def zone_temperatures(self) -> npt.NDArray[np.float64]: ...
    def sheet_temperatures(self) -> npt.NDArray[np.float64]: ...
    def heater_temperatures(self) -> npt.NDArray[np.float64]: ...
    def set_state(self, sheet_c: npt.NDArray[np.float64], heater_c: npt.NDArray[np.float64]) -> None: ...
    def run_sequence(
        self, powers_w: npt.NDArray[np.float64], sample_time_s: float = 6.0
    ) -> npt.NDArray[np.float64]: ...
    def view_factors(self) -> npt.NDArray[np.float64]: ...
    def coupling_summary(self) -> tuple[int, float, float]: ...
    def rois(self) -> npt.NDArray[np.int64]: ...
    def energy_ledger(self) -> dict[str, float]: ...
    def load_sheet(self) -> None: ...
    @property
    def frame_temperature_c(self) -> float: ...
    def zone_quads(self) -> npt.NDArray[np.float64]: ...

def default_config_json() -> str: ...
def validate_config_json(config_json: str) -> str: ...
def rois_from_config_json(config_json: str) -> npt.NDArray[np.int64]: ...
def zone_means(
    frame: npt.NDArray[np.uint16], rois: npt.NDArray[np.int64], kelvin_per_count: float = 0.04
) -> npt.NDArray[np.float64]: ...
def view_factor_parallel(
    r1: tuple[float, float, float, float], r2: tuple[float, float, float, float], z: float
) -> float: ...
def steady_state(
    config_json: str, zone_refs_c: npt.NDArray[np.float64]
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]: ...
def steady_state_powers(config_json: str, zone_refs_c: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]: ...
def burst_pattern(
    level: int, heater: int, window: int, n_heaters: int, start_slot: int = 0, count: int | None = None
) -> list[bool]: ...

# --- mpc ---

class MpcController:
    """Stateful condensed linear MPC (dense active set, or clarabel); settings as JSON (see
    thermorust.mpc.MpcSettings). Missing fields take ``mpc_default_settings()``'s values;
    ``constraint_steps`` is "all", "first_quarter_last" or a list of steps (null is refused)."""

    def __init__(self, settings_json: str) -> None: ...
    def settings_json(self) -> str: ...
    def solver_setups(self) -> int: ...
    def step(
        self,
        a: NDArray[np.float64],
        b: NDArray[np.float64],
        c: NDArray[np.float64],
        d: NDArray[np.float64],
        e: NDArray[np.float64],
        f: NDArray[np.float64],
        x0: NDArray[np.float64],
        u_prev: NDArray[np.float64],
        reference: NDArray[np.float64],
        disturbance: NDArray[np.float64] | None = None,
    ) -> dict[str, Any]:
        """Keys: u, u_sequence, du_sequence, y_pred, status, iterations, solve_time_s,
        step_time_s, fallback, max_slack, objective, solver_rebuilt, solves, qp_method."""
        ...
    def condensed_qp(
        self,
        a: NDArray[np.float64],
        b: NDArray[np.float64],
        c: NDArray[np.float64],
        d: NDArray[np.float64],
        e: NDArray[np.float64],
        f: NDArray[np.float64],
        x0: NDArray[np.float64],
        u_prev: NDArray[np.float64],
        reference: NDArray[np.float64],
        disturbance: NDArray[np.float64] | None = None,
    ) -> dict[str, Any]:
        """Keys: H, g, constant, A, b, y0, phi, n_du, n_slack_upper, n_slack_lower."""
        ...

def mpc_default_settings() -> str:
    """JSON of Rust ``MpcSettings::default()``: the shipped controller settings, every field
    including the nested ``solver`` table. The one home of these defaults."""
    ...

def mpc_criterion_settings() -> str:
    """JSON of ``MpcSettings::criterion_bench()``: Np 30, Nc 3, constraint_steps "all",
    clarabel tolerances 1e-8 (the criterion bench's case)."""
    ...

def mpc_large_bank_settings(np: int) -> str:
    """JSON of ``MpcSettings::large_bank(np)``: Nc 1, output bound on steps 1, 5, 10, 20, np
    (those <= np), otherwise as the criterion settings. ValueError for np = 0."""
    ...

def mpc_resolved_constraint_steps(settings_json: str) -> list[int]:
    """The 1-based prediction steps carrying the output bounds for these settings (missing
    fields take the defaults): ``constraint_steps`` ("all", "first_quarter_last" or a list)
    resolved for the settings' np, after validation (ValueError otherwise, e.g. for null)."""
    ...

def mpc_output_disturbance(
    a: NDArray[np.float64],
    b: NDArray[np.float64],
    c: NDArray[np.float64],
    d: NDArray[np.float64],
    e: NDArray[np.float64],
    f: NDArray[np.float64],
    x: NDArray[np.float64],
    u: NDArray[np.float64],
    y_measured: NDArray[np.float64],
) -> NDArray[np.float64]: ...

# --- narx ---

class WaveletNarx:
    """Rust NARX wavelet-network model; build with ``NarxModel.to_rust()`` or ``from_json``."""

    @staticmethod
    def from_json(text: str) -> WaveletNarx: ...
    @property
    def n_zones(self) -> int: ...
    @property
    def n_heaters(self) -> int: ...
    @property
    def lags(self) -> tuple[int, int]: ...
    @property
    def filter_poles(self) -> list[float]: ...
    @property
    def n_regressors(self) -> int: ...
    @property
    def sample_time_s(self) -> float: ...
    def evaluate(self, regressor: _npt.NDArray[_np.float64]) -> _npt.NDArray[_np.float64]: ...
    def evaluate_rows(self, regressors: _npt.NDArray[_np.float64]) -> _npt.NDArray[_np.float64]:
        """F at each row of a [N, n] regressor array: [N, n_zones]."""
        ...
    def jacobian(self, regressor: _npt.NDArray[_np.float64]) -> _npt.NDArray[_np.float64]: ...
    def evaluate_with_jacobian(
        self, regressor: _npt.NDArray[_np.float64]
    ) -> tuple[_npt.NDArray[_np.float64], _npt.NDArray[_np.float64]]:
        """(F(X), dF/dX) in one pass: the numbers of ``evaluate`` and ``jacobian``."""
        ...
    def linearize(
        self, regressor: _npt.NDArray[_np.float64]
    ) -> tuple[
        _npt.NDArray[_np.float64],
        _npt.NDArray[_np.float64],
        _npt.NDArray[_np.float64],
        _npt.NDArray[_np.float64],
        _npt.NDArray[_np.float64],
        _npt.NDArray[_np.float64],
    ]: ...
    def shift(
        self,
        regressor: _npt.NDArray[_np.float64],
        y: _npt.NDArray[_np.float64],
        u: _npt.NDArray[_np.float64],
    ) -> _npt.NDArray[_np.float64]: ...

class FaultChains:
    """The heater fault detector's open-loop chains (mpc_core::fault_chains), one call per sample."""

    def __init__(
        self,
        n_zones: int,
        n_heaters: int,
        output_lags: int,
        input_lags: int,
        filter_poles: list[float],
        horizon: int,
    ) -> None: ...
    def reset(self, y0: _npt.NDArray[_np.float64], u0: _npt.NDArray[_np.float64]) -> None: ...
    def update(
        self, model: WaveletNarx, y: _npt.NDArray[_np.float64], u: _npt.NDArray[_np.float64]
    ) -> tuple[_npt.NDArray[_np.float64], _npt.NDArray[_np.float64]] | None:
        """y all NaN: no frame. The chain completing at this sample: (e [Z], S [Z, H]), or None."""
        ...
