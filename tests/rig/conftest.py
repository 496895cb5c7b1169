"""Fixtures of the heater-link tests: the firmware built once per session, run under simavr.

Tests that need the AVR toolchain or simavr skip with what to install; with
THERMORUST_REQUIRE_FIRMWARE=1 (set by .ci/run) a missing tool fails them instead.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

pytest.importorskip("serial", reason="the heater link needs pyserial: pip install 'thermorust[rig]'")
pytest.importorskip("cobs", reason="the heater link needs cobs: pip install 'thermorust[rig]'")

from thermorust.rig import simavr
from thermorust.rig.virtual import VirtualHeaterDevice


def _require() -> bool:
    return os.environ.get("THERMORUST_REQUIRE_FIRMWARE", "") not in ("", "0")


@pytest.fixture(scope="session")
def firmware(tmp_path_factory: pytest.TempPathFactory) -> simavr.FirmwareBuild:
    missing = simavr.missing_tools()
    if simavr.firmware_dir() is None:
        missing.append("firmware/ sources (run from a source checkout)")
    if missing:
        msg = f"firmware tests need {', '.join(missing)}: apt-get install {' '.join(simavr.DEBIAN_PACKAGES)}"
        if _require():
            pytest.fail(msg + " (THERMORUST_REQUIRE_FIRMWARE is set)")
        pytest.skip(msg)
    return simavr.build(tmp_path_factory.mktemp("firmware"))


@pytest.fixture
def sim(firmware: simavr.FirmwareBuild) -> Iterator[simavr.SimulatedFirmware]:
    """The production firmware, paced to real time."""
    with simavr.SimulatedFirmware(firmware.harness, firmware.elf) as s:
        yield s


@pytest.fixture
def sim_fast(firmware: simavr.FirmwareBuild) -> Iterator[simavr.SimulatedFirmware]:
    """The production firmware, as fast as the simulator runs."""
    with simavr.SimulatedFirmware(firmware.harness, firmware.elf, fast=True) as s:
        yield s


@pytest.fixture
def sim_test_build(firmware: simavr.FirmwareBuild) -> Iterator[simavr.SimulatedFirmware]:
    """The test build (TEST_HANG), paced."""
    with simavr.SimulatedFirmware(firmware.harness, firmware.test_elf) as s:
        yield s


@pytest.fixture
def vdev() -> Iterator[VirtualHeaterDevice]:
    with VirtualHeaterDevice() as d:
        yield d


def repo_root() -> Path:
    return Path(__file__).resolve().parents[2]
