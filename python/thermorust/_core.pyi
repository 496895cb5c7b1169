"""Type stubs for the private Rust extension module thermorust._core."""
__version__: str

# --- mpc ---
from typing import Any, Optional

import numpy as np
from numpy.typing import NDArray

class MpcController:
    """Stateful condensed linear MPC (clarabel); settings as JSON (see thermorust.mpc.MpcSettings)."""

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
        disturbance: Optional[NDArray[np.float64]] = None,
    ) -> dict[str, Any]:
        """Keys: u, u_sequence, du_sequence, y_pred, status, iterations, solve_time_s,
        step_time_s, fallback, max_slack, objective, solver_rebuilt, solves."""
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
        disturbance: Optional[NDArray[np.float64]] = None,
    ) -> dict[str, Any]:
        """Keys: H, g, constant, A, b, y0, phi, n_du, n_slack_upper, n_slack_lower."""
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
