"""The burst-firing schedule: time proportioning in whole mains half-cycles.

This is the host's statement of the schedule in firmware/thermorust_heaters/burst.h (the firmware
is the reference; tests/rig compare this module with the pins of the real firmware under simavr).
The firmware counts half-cycle slots ``s`` (10 ms at 50 Hz, 8.333 ms at 60 Hz). With a window of
``N`` slots, heater ``h`` at level ``L`` is on for ``n = round(L * N / 255)`` slots of every window,
spread evenly (Bresenham), its window shifted by ``h * N // n_heaters`` slots so the bank does not
switch at once.
"""

from __future__ import annotations


def on_slots(level: int, window: int) -> int:
    """Slots on per window: level/255 of the window, rounded half up to a whole slot."""
    return (level * window + 127) // 255


def offset(heater: int, n_heaters: int, window: int) -> int:
    """Where heater ``heater``'s window starts, in slots (phases staggered across the bank)."""
    return (heater * window) // n_heaters


def is_on(position: int, n_on: int, window: int) -> bool:
    """On at ``position`` (0..window-1) of a window with ``n_on`` on-slots spread evenly."""
    return (position + 1) * n_on // window > position * n_on // window


def heater_on(level: int, slot: int, heater: int, window: int, n_heaters: int) -> bool:
    """The SSR input of heater ``heater`` during slot ``slot`` (the firmware's ``apply_outputs``)."""
    n = on_slots(level, window)
    position = (slot % window + window - offset(heater, n_heaters, window)) % window
    return n != 0 and is_on(position, n, window)


def pattern(
    level: int, heater: int, window: int, n_heaters: int, start_slot: int = 0, count: int | None = None
) -> list[bool]:
    """SSR states over ``count`` slots (default one window) from ``start_slot``."""
    count = window if count is None else count
    return [heater_on(level, start_slot + k, heater, window, n_heaters) for k in range(count)]


def slot_seconds(mains_hz: int) -> float:
    """Length of one slot (a mains half-cycle)."""
    return 1.0 / (2.0 * mains_hz)
