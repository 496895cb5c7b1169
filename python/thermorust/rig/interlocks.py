"""Software interlocks of the rig: each turns every heater off and ends the run with its own status.

| status | trips when |
|---|---|
| ``interlock_over_temperature`` | any sheet pixel of a valid frame is above ``interlocks.max_pixel_c`` |
| ``interlock_camera_silent`` | no frame (or only late / malformed ones) for ``camera_silent_periods`` frame periods |
| ``interlock_camera_frozen`` | the same, the frames being frozen (counter stuck or image bit-identical) |
| ``interlock_link_lost`` | the serial link fails, or the firmware switched off on its own (silence, rejected frame) |
| ``interlock_watchdog`` | the firmware was reset by its watchdog (trip counter grew, or off reason WATCHDOG) |
| ``overrun`` | a sample started later than ``overrun_limit_fraction`` of a period (the lab clock) |
| ``interrupted`` / ``terminated`` | Ctrl-C / SIGTERM (the runner) |

These are software. They are not the last line of defence: SSRs fail stuck on, and a PC, its USB
port and this code all fail. The rig needs a hardwired over-temperature limit that opens a
contactor upstream of the SSRs, and a hardwired e-stop in that contactor's coil circuit
(``docs/rig.md``).
"""

from __future__ import annotations

from thermorust.plant.protocol import PlantStopped
from thermorust.rig import protocol as P

OVER_TEMPERATURE = "interlock_over_temperature"
CAMERA_SILENT = "interlock_camera_silent"
CAMERA_FROZEN = "interlock_camera_frozen"
LINK_LOST = "interlock_link_lost"
WATCHDOG = "interlock_watchdog"
STATUSES = (OVER_TEMPERATURE, CAMERA_SILENT, CAMERA_FROZEN, LINK_LOST, WATCHDOG)


class InterlockTripped(PlantStopped):
    """An interlock ended the run; the heaters were commanded off before this was raised."""


class CameraWatch:
    """How long the camera has been watched without a valid frame, and why the frames were not
    readings. Only time spent waiting on the camera counts: a controller step or a store commit
    that kept the host from looking is not the camera's silence (the lab clock's overrun check
    covers a host that is too slow)."""

    def __init__(self, silent_limit_s: float) -> None:
        self.silent_limit_s = silent_limit_s
        self.last_good_s = 0.0
        self.waited_s = 0.0
        self.last_reason = ""
        self.rejected: dict[str, int] = {}

    def reset(self, now_s: float) -> None:
        self.good(now_s)

    def good(self, now_s: float) -> None:
        self.last_good_s = now_s
        self.waited_s = 0.0
        self.last_reason = ""

    def bad(self, reason: str, waited_s: float) -> str | None:
        """Record a missing/invalid frame after waiting ``waited_s`` on the camera; the interlock
        status if the camera has now been watched too long without a valid frame."""
        if reason != "silent" or not self.last_reason:  # a timeout does not hide why earlier frames failed
            self.last_reason = reason
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
        self.waited_s += waited_s
        if self.waited_s > self.silent_limit_s:
            return CAMERA_FROZEN if self.last_reason == "frozen" else CAMERA_SILENT
        return None


def link_verdict(status: P.Status, trips_at_start: int, heaters_on: bool) -> tuple[str, str] | None:
    """Interlock status and reason from a firmware status, or None if the firmware is as commanded."""
    if status.watchdog_trips > trips_at_start or status.off_reason == P.OffReason.WATCHDOG:
        return WATCHDOG, (
            f"firmware watchdog reset (trips {trips_at_start} -> {status.watchdog_trips}, off reason "
            f"{P.OffReason(status.off_reason).name}, reset flags {status.reset_flags:#x})"
        )
    if heaters_on and status.off_reason in (P.OffReason.SILENCE, P.OffReason.ERROR, P.OffReason.BOOT):
        return LINK_LOST, f"firmware switched the heaters off on its own ({P.OffReason(status.off_reason).name})"
    return None
