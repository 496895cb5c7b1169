"""NARX identification: wavelet-network MIMO NARX (and linear ARX), its file, linearization."""

from thermorust.identification.narx.fit import FitOptions, fit_narx
from thermorust.identification.narx.io import ModelFileError
from thermorust.identification.narx.linearize import linearize, shift_matrices
from thermorust.identification.narx.model import NarxModel, build_regressors
from thermorust.identification.narx.wavenet import OutputFunction, UnitSet, WaveletOptions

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
