"""The host driver against the real firmware: the sketch compiled with avr-gcc, running under simavr.

Times are judged on the firmware's clock (simulated cycles at 16 MHz), not the wall clock.
THERMORUST_FUZZ_FRAMES sets the size of the fuzz run (default 2000; the issue's full run is 100 000,
see benchmarks/link.py).
"""

from __future__ import annotations

import os
import random

import pytest
import serial

from thermorust.rig import burst
from thermorust.rig import protocol as P
from thermorust.rig.fuzz import invalid_chunks
from thermorust.rig.link import HeaterLink, LinkClosed, NackError
from thermorust.rig.simavr import CPU_HZ, SimulatedFirmware

ALL = (1 << P.N_HEATERS) - 1
MS = CPU_HZ // 1000


class Raw:
    """A bare serial connection for frames the driver would never send."""

    def __init__(self, port: str) -> None:
        # generous: under load the simulator may run far behind real time; no test asserts on it
        self.ser = serial.Serial(port, P.BAUD, timeout=10.0)
        self.split = P.FrameSplitter()
        self.pending: list[bytes] = []

    def send(self, data: bytes) -> P.Reply:
        self.ser.write(data)
        while not self.pending:
            got = self.ser.read(1)
            assert got, "no reply from the firmware"
            self.pending += self.split.feed(got + self.ser.read(self.ser.in_waiting))
        return P.parse_reply(P.decode_frame(self.pending.pop(0)))

    def close(self) -> None:
        self.ser.close()


def settle(sim: SimulatedFirmware, ms: float = 2.0) -> int:
    """Let the pin sampler catch up; returns a cycle safely after everything the host has seen."""
    sim.wait_sim_seconds(ms / 1e3)
    return sim.cycle


def test_hello_set_status(sim: SimulatedFirmware) -> None:
    with HeaterLink(sim.pty, keepalive_s=None) as link:
        v = link.version
        assert v is not None and (v.protocol, v.n_heaters, v.test_build) == (P.PROTOCOL_VERSION, 15, False)
        assert v.firmware == (P.FIRMWARE_MAJOR, P.FIRMWARE_MINOR, P.FIRMWARE_PATCH)
        st = link.status()
        assert st.off_reason == P.OffReason.BOOT and st.levels == (0,) * 15 and sim.mask_at(settle(sim)) == 0
        levels = [255] * 8 + [0] * 7
        ack = link.set_levels(levels)
        assert ack.acked_type == P.Command.SET_LEVELS and ack.off_reason == P.OffReason.NONE
        st = link.status()
        assert st.levels == tuple(levels) and st.frames_ok == 4 and st.frames_rejected == 0
        assert (st.silence_timeout_ms, st.window_halfcycles, st.mains_hz) == (3000, 255, 50)
        assert sim.mask_at(settle(sim)) == 0xFF
        link.stop()
        assert sim.mask_at(settle(sim)) == 0
        assert link.status().off_reason == P.OffReason.STOP
    assert sim.events.resets == []


def test_version_header_mismatch(sim: SimulatedFirmware) -> None:
    raw = Raw(sim.pty)
    try:
        hello = raw.send(P.encode_frame(3, P.Command.HELLO, version=9))
        assert isinstance(hello, P.VersionInfo) and hello.protocol == P.PROTOCOL_VERSION  # HELLO answers any version
        nack = raw.send(P.encode_frame(4, P.Command.GET_STATUS, version=9))
        assert nack == P.Nack(4, P.ErrorCode.BAD_VERSION, P.Command.GET_STATUS)
    finally:
        raw.close()


BAD = {
    "bad crc": (P.encode_frame(5, P.Command.KEEPALIVE)[:-2] + b"\x7f\x00", P.ErrorCode.BAD_CRC),
    "unknown": (P.encode_frame(5, 0x42), P.ErrorCode.UNKNOWN_COMMAND),
    "test-only command": (P.encode_frame(5, P.Command.TEST_HANG, b"\x00"), P.ErrorCode.UNKNOWN_COMMAND),
    "malformed cobs": (b"\x09\x01\x02\x00", P.ErrorCode.MALFORMED),
    "too short": (b"\x03\x01\x05\x00", P.ErrorCode.MALFORMED),
    "bad length": (P.encode_frame(5, P.Command.SET_LEVELS, bytes(14)), P.ErrorCode.BAD_LENGTH),
    "bad argument": (
        P.encode_frame(5, P.Command.CONFIGURE, P.configure_payload(50, 255, 50)),
        P.ErrorCode.BAD_ARGUMENT,
    ),
    "oversize": (b"\x01" * 100 + b"\x00", P.ErrorCode.OVERSIZE),
}


def test_invalid_frames_nacked_heaters_off_until_next_command(sim: SimulatedFirmware) -> None:
    raw = Raw(sim.pty)
    on = P.encode_frame(1, P.Command.SET_LEVELS, bytes([255] * 15))
    try:
        for name, (frame, code) in BAD.items():
            assert isinstance(raw.send(on), P.Ack)
            assert sim.mask_at(settle(sim)) == ALL, name
            reply = raw.send(frame)
            v = P.classify(frame[:-1])
            assert reply == P.Nack(v.seq, code, v.type), name
            assert sim.mask_at(settle(sim)) == 0, f"heaters on after {name}"
            # still off after a valid command that does not set levels, until the host sends levels
            st = raw.send(P.encode_frame(2, P.Command.GET_STATUS))
            assert isinstance(st, P.Status) and st.levels == (0,) * 15 and st.last_error == code
            assert st.off_reason == P.OffReason.ERROR
        st = raw.send(P.encode_frame(2, P.Command.GET_STATUS))
        assert isinstance(st, P.Status) and st.frames_rejected == len(BAD)
        raw.ser.write(b"\x00\x00\x00")  # empty frames are ignored: the next reply is the status
        st = raw.send(P.encode_frame(2, P.Command.GET_STATUS))
        assert isinstance(st, P.Status) and st.frames_rejected == len(BAD)
    finally:
        raw.close()


def test_silence_shutoff_on_firmware_clock(sim: SimulatedFirmware) -> None:
    """Kept alive past the 3 s timeout by the driver's thread; then silent: off within timeout + 100 ms."""
    link = HeaterLink(sim.pty, keepalive_s=1.0).open()
    try:
        link.set_levels([255] * 15)
        sim.wait_sim_seconds(4.0)
        assert link.stats.keepalives >= 3
        assert sim.mask_at(sim.cycle) == ALL
        link._ka_stop.set()  # the host falls silent
        link._ka_thread.join()  # type: ignore[union-attr]
        last = link.keepalive()  # the last frame the firmware hears, stamped by its own clock
        sim.wait_sim_seconds(3.5)
        off = [c for c, m in sim.pins_snapshot() if m == 0 and c > last.uptime_ms * MS]
        assert off, "heaters still on after host silence"
        silent_ms = off[0] / MS - last.uptime_ms
        assert P.DEFAULT_SILENCE_MS <= silent_ms <= P.DEFAULT_SILENCE_MS + 100, silent_ms
        assert link.status().off_reason == P.OffReason.SILENCE
    finally:
        link.close()


def test_configure(sim: SimulatedFirmware) -> None:
    with HeaterLink(sim.pty, keepalive_s=None, silence_timeout_ms=500, window_halfcycles=100, mains_hz=60) as link:
        st = link.status()
        assert (st.silence_timeout_ms, st.window_halfcycles, st.mains_hz) == (500, 100, 60)
        with pytest.raises(NackError, match="BAD_ARGUMENT"):
            link.configure(500, 5, 60)
        link.set_levels([255] * 15)
        t0 = link.last_ack.uptime_ms  # type: ignore[union-attr]
        sim.wait_sim_seconds(0.8)
        off = [c for c, m in sim.pins_snapshot() if m == 0 and c > t0 * MS]
        assert off and 500 <= off[0] / MS - t0 <= 600


def test_unplug_raises_and_heaters_end_off(sim: SimulatedFirmware) -> None:
    link = HeaterLink(sim.pty, keepalive_s=1.0).open()
    t0 = link.set_levels([255] * 15).uptime_ms
    sim.unplug()
    with pytest.raises(LinkClosed, match=rf"heater link on {sim.pty}"):
        for _ in range(100):
            link.status()
    link.close()
    sim.wait_sim_seconds(3.3)
    off = [c for c, m in sim.pins_snapshot() if m == 0 and c > t0 * MS]
    assert off and off[0] / MS - t0 <= P.DEFAULT_SILENCE_MS + 1100  # last keep-alive at most 1 s after t0


@pytest.mark.parametrize("disable_interrupts", [False, True], ids=["spin", "spin-cli"])
def test_watchdog_resets_hung_firmware_with_heaters_off(
    sim_test_build: SimulatedFirmware, disable_interrupts: bool
) -> None:
    sim = sim_test_build
    with HeaterLink(sim.pty, keepalive_s=None) as link:
        assert link.version is not None and link.version.test_build
        link.set_levels([255] * 15)
        t0 = link.test_hang(disable_interrupts).uptime_ms
        assert sim.wait_for(lambda ev: ev.resets, 5.0), "no watchdog reset"
        reset_ms = sim.events.resets[0] / MS
        assert sim.wait_for(lambda ev: any(m == 0 and c > t0 * MS for c, m in ev.pins), 5.0), "heaters never went off"
        assert P.WATCHDOG_MS - 20 <= reset_ms - t0 <= P.WATCHDOG_MS + 60, reset_ms - t0
        off = next(c for c, m in sim.pins_snapshot() if m == 0 and c > t0 * MS) / MS
        if disable_interrupts:
            assert off >= reset_ms - 1  # nothing runs: the reset itself releases the pins
        else:
            assert off - t0 <= P.STALL_MS + 5  # the stall interrupt switched them off first
        assert sim.mask_at(settle(sim)) == 0
        st = link.status()
        assert st.watchdog_trips == 1 and st.off_reason == P.OffReason.WATCHDOG and st.levels == (0,) * 15
        assert st.reset_flags & 0x08  # WDRF
        assert st.uptime_ms < 1000  # it rebooted


def test_time_proportioning_on_pins(sim_fast: SimulatedFirmware) -> None:
    """Levels 0, 1, 127, 254, 255: on-fraction per window within one half-cycle; phases staggered;
    the same schedule as burst.py."""
    sim = sim_fast
    levels = [0, 1, 127, 254, 255] + [127] * 10
    with HeaterLink(sim.pty, keepalive_s=None, silence_timeout_ms=60000) as link:
        link.set_levels(levels)
        start = sim.cycle
        window = P.DEFAULT_WINDOW
        slot_cycles = CPU_HZ // (2 * P.DEFAULT_MAINS_HZ)
        sim.wait_cycle(start + (2 * window + 20) * slot_cycles, 60.0)
    pins = [(c, m) for c, m in sim.pins_snapshot() if c > start]
    edges = [c for (c, m), (_, prev) in zip(pins[1:], pins[:-1], strict=False) if m != prev]
    phase = sorted(c % slot_cycles for c in edges)[len(edges) // 2]
    first = (start // slot_cycles + 2) * slot_cycles + phase
    mids = [first + k * slot_cycles + slot_cycles // 2 for k in range(2 * window)]
    measured = [sim.sample(h, mids) for h in range(P.N_HEATERS)]
    for h, level in enumerate(levels):
        for w in range(2):
            frac = sum(measured[h][w * window : (w + 1) * window]) / window
            assert abs(frac - level / 255) <= 1 / window, (h, level, frac)  # within one half-cycle
    # the host's burst.py describes the same schedule, up to where the firmware's slot count stands
    matches = [
        s0
        for s0 in range(window)
        if all(
            measured[h][:window] == burst.pattern(levels[h], h, window, P.N_HEATERS, start_slot=s0)
            for h in range(P.N_HEATERS)
        )
    ]
    assert matches, "pins differ from burst.py"
    firsts = {
        next(k for k in range(window) if measured[h][k] and not measured[h][k - 1])
        for h in range(2, P.N_HEATERS)
        if levels[h] == 127
    }
    assert len(firsts) > 1  # staggered


def fuzz_frames() -> int:
    return int(os.environ.get("THERMORUST_FUZZ_FRAMES", "2000"))


def test_fuzz_real_firmware(sim_fast: SimulatedFirmware) -> None:
    """Random, truncated, bit-flipped and oversized frames, unpaced: each nacked as classify() says,
    no reset, heaters off."""
    sim = sim_fast
    n = fuzz_frames()
    chunks = invalid_chunks(random.Random(2024), n)
    raw = Raw(sim.pty)
    try:
        raw.send(P.encode_frame(1, P.Command.CONFIGURE, P.configure_payload(60000, 255, 50)))
        on = P.encode_frame(2, P.Command.SET_LEVELS, bytes([255] * 15))
        enables = 0
        for i, chunk in enumerate(chunks):
            if i % 200 == 0:
                assert isinstance(raw.send(on), P.Ack)
                enables += 1
            v = P.classify(chunk)
            assert raw.send(chunk + b"\x00") == P.Nack(v.seq, v.error, v.type), chunk.hex()
            if i % 200 == 0:
                assert sim.mask_at(settle(sim)) == 0
        st = raw.send(P.encode_frame(3, P.Command.GET_STATUS))
    finally:
        raw.close()
    assert isinstance(st, P.Status)
    assert st.frames_rejected == n and st.watchdog_trips == 0 and st.levels == (0,) * 15
    assert sim.events.resets == []
    offs = sum(
        1 for (_, m), (_, prev) in zip(sim.events.pins[1:], sim.events.pins[:-1], strict=False) if m == 0 and prev
    )
    assert offs == enables and sim.mask_at(sim.cycle) == 0


def test_sixty_hz_slots_on_pins(sim_fast: SimulatedFirmware) -> None:
    """At 60 Hz the slots are 8.333 ms and a window of 120 slots holds round(level * 120 / 255) on-slots."""
    sim = sim_fast
    window, level = 120, 60
    with HeaterLink(sim.pty, keepalive_s=None, silence_timeout_ms=60000, window_halfcycles=window, mains_hz=60) as link:
        link.set_levels([level] * 15)
        start = sim.cycle
        end = start + int(3.2 * CPU_HZ)
        sim.wait_cycle(end, 60.0)
    slot = CPU_HZ / 120
    # Closing the link turns the heaters off at once, off the slot grid (as it must): only the window counts.
    pins = [(c, m & 1) for c, m in sim.pins_snapshot() if start < c <= end]
    edges = [c for (c, m), (_, prev) in zip(pins[1:], pins[:-1], strict=False) if m != prev]
    assert len(edges) > 20
    off_grid = [
        (b - start, round((b - edges[0]) / slot, 3))
        for b in edges
        if abs((b - edges[0]) / slot - round((b - edges[0]) / slot)) >= 0.02
    ]
    assert not off_grid, f"edges off the 60 Hz slot grid (cycles after start, slots after the first): {off_grid}"
    first = edges[0]
    mids = [int(first + (k + 0.5) * slot) for k in range(2 * window)]
    on = sim.sample(0, mids)
    n = burst.on_slots(level, window)
    assert sum(on[:window]) == n and sum(on[window:]) == n
