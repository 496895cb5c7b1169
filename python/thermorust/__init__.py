"""thermorust: NARX-MPC for the heating phase of thermoforming."""

from thermorust._core import __version__

__all__ = ["__version__"]
