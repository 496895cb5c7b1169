"""The ``thermorust`` command line: a thin argparse layer over the library."""

from thermorust.cli.app import main

__all__ = ["main"]
