"""NARX identification: wavelet-network MIMO NARX (and linear ARX), its file, linearization."""
from thermorust.narx.fit import FitOptions, fit_narx
from thermorust.narx.io import ModelFileError
from thermorust.narx.linearize import linearize, shift_matrices
from thermorust.narx.model import NarxModel, build_regressors
from thermorust.narx.wavenet import OutputFunction, UnitSet, WaveletOptions

__all__ = [
    "FitOptions",
    "ModelFileError",
    "NarxModel",
    "OutputFunction",
    "UnitSet",
    "WaveletOptions",
    "build_regressors",
    "fit_narx",
    "linearize",
    "shift_matrices",
]
