"""The rig's I/O: the heater link to the Arduino Mega firmware (``firmware/``), its protocol, a virtual
device speaking the same protocol over a pty, and the firmware under simavr for tests.

Needs the ``rig`` extra (pyserial, cobs): ``pip install 'thermorust[rig]'``.
"""

from __future__ import annotations

try:
    import cobs  # noqa: F401  # imported only to check that the [rig] extra is installed
    import serial  # noqa: F401  # imported only to check that the [rig] extra is installed
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise ImportError(
        f"thermorust.rig needs pyserial and cobs ({exc.name} is missing): pip install 'thermorust[rig]'"
    ) from exc

from thermorust.rig.calibration import PowerCalibration
from thermorust.rig.link import (
    HeaterLink,
    LinkClosed,
    LinkError,
    LinkStats,
    LinkTimeout,
    NackError,
    ProtocolMismatch,
    find_ports,
)
from thermorust.rig.protocol import PROTOCOL_VERSION, Command, ErrorCode, OffReason, ReplyType, Status

__all__ = [
    "PROTOCOL_VERSION",
    "Command",
    "ErrorCode",
    "HeaterLink",
    "LinkClosed",
    "LinkError",
    "LinkStats",
    "LinkTimeout",
    "NackError",
    "OffReason",
    "PowerCalibration",
    "ProtocolMismatch",
    "ReplyType",
    "Status",
    "find_ports",
]
