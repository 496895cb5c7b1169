"""Type stubs for the private Rust extension module thermorust._core."""
__version__: str

# --- narx ---
import numpy as _np
import numpy.typing as _npt

class WaveletNarx:
    """Rust NARX wavelet-network model; build with ``NarxModel.to_rust()`` or ``from_json``."""

    @staticmethod
    def from_json(text: str) -> "WaveletNarx": ...
    @property
    def n_zones(self) -> int: ...
    @property
    def n_heaters(self) -> int: ...
    @property
    def lags(self) -> tuple[int, int]: ...
    @property
    def n_regressors(self) -> int: ...
    @property
    def sample_time_s(self) -> float: ...
    def evaluate(self, regressor: _npt.NDArray[_np.float64]) -> _npt.NDArray[_np.float64]: ...
    def jacobian(self, regressor: _npt.NDArray[_np.float64]) -> _npt.NDArray[_np.float64]: ...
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
