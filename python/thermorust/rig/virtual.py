"""A virtual heater device: the firmware's protocol and semantics over a pty, in Python.

For fast tests of the host driver and for a virtual rig: it answers every chunk as
:func:`thermorust.rig.protocol.classify` specifies (the same specification the real firmware is
held to under simavr), forgets the levels on any invalid frame, switches off after host silence
and on STOP, applies the burst-firing schedule of :mod:`thermorust.rig.burst`, and models the
watchdog: a hang (:meth:`VirtualHeaterDevice.hang` or TEST_HANG) ends after the watchdog period in a
reset with heaters off and the trip counted. Its clock can run faster than the wall clock
(``time_scale``), as a time-scaled virtual rig needs.
"""

from __future__ import annotations

import os
import select
import threading
import time
import tty
from collections.abc import Callable
from typing import TYPE_CHECKING

from thermorust.rig import burst
from thermorust.rig import protocol as P

if TYPE_CHECKING:
    from typing import Self

WDRF = 0x08  # MCUSR bit of a watchdog reset
PORF = 0x01


class VirtualHeaterDevice:
    """Opens a pty pair; :attr:`port` is the path to give :class:`~thermorust.rig.link.HeaterLink`."""

    def __init__(
        self,
        *,
        protocol_version: int = P.PROTOCOL_VERSION,
        test_build: bool = False,
        time_scale: float = 1.0,
        boot_delay_s: float = 0.0,
        reply_filter: Callable[[bytes], bytes | None] | None = None,
        baud: int | None = None,
        clock: Callable[[], float] | None = None,
    ) -> None:
        self._clock = clock  # device seconds from another time source (the virtual rig's lab clock)
        self.protocol_version = protocol_version
        self.test_build = test_build
        self.time_scale = time_scale
        self.boot_delay_s = boot_delay_s
        self.reply_filter = reply_filter  # tests: drop (None) or alter a reply on its way out
        self.baud = baud  # None: bytes move instantly; else each reply waits for the frame's and its own wire time
        self._master, self._slave = os.openpty()
        tty.setraw(self._master)
        self.port = os.ttyname(self._slave)
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._wall0 = time.monotonic()
        self.watchdog_trips = 0
        self.resets = 0
        self.log: list[tuple[float, str]] = []  # (device time s, event)
        self._boot(PORF)

    # ---- device state ---------------------------------------------------------------------------

    def now(self) -> float:
        """Device time in seconds since start (scaled, or the given clock's)."""
        if self._clock is not None:
            return self._clock()
        return (time.monotonic() - self._wall0) * self.time_scale

    def _boot(self, reset_flags: int) -> None:
        self._boot_t = self.now()
        self.levels = [0] * P.N_HEATERS
        self.silence_ms = P.DEFAULT_SILENCE_MS
        self.window = P.DEFAULT_WINDOW
        self.mains_hz = P.DEFAULT_MAINS_HZ
        self.off_reason = P.OffReason.WATCHDOG if reset_flags & WDRF else P.OffReason.BOOT
        self.last_error = P.ErrorCode.NONE
        self.frames_ok = 0
        self.frames_rejected = 0
        self.reset_flags = reset_flags
        self._last_rx = self._boot_t
        self._rx = bytearray()
        self._hang_until: float | None = None
        self.log.append((self._boot_t, f"boot flags={reset_flags:#x}"))

    def uptime_ms(self) -> int:
        return int((self.now() - self._boot_t) * 1e3)

    def slot(self) -> int:
        return int((self.now() - self._boot_t) * 2 * self.mains_hz)

    def heater_states(self) -> list[bool]:
        """SSR inputs now (all False while hung past the stall detector, or after a reset)."""
        with self._lock:
            self._tick()
            if self._hang_until is not None:
                return [False] * P.N_HEATERS
            s = self.slot()
            return [burst.heater_on(lv, s, h, self.window, P.N_HEATERS) for h, lv in enumerate(self.levels)]

    def hang(self) -> None:
        """The firmware stops running: no answers, then a watchdog reset after the watchdog period."""
        with self._lock:
            self._hang_until = self.now() + P.WATCHDOG_MS / 1e3
            self.log.append((self.now(), "hang"))

    def _all_off(self, reason: P.OffReason) -> None:
        self.levels = [0] * P.N_HEATERS
        self.off_reason = reason

    def _tick(self) -> None:
        t = self.now()
        if self._hang_until is not None and t >= self._hang_until:
            self.watchdog_trips += 1
            self.resets += 1
            self._boot(WDRF)
        if self.off_reason == P.OffReason.NONE and (t - self._last_rx) * 1e3 > self.silence_ms:
            self._all_off(P.OffReason.SILENCE)
            self.log.append((t, "silence"))

    def status(self, seq: int = 0) -> P.Status:
        return P.Status(
            seq=seq,
            levels=tuple(self.levels),
            uptime_ms=self.uptime_ms(),
            frames_ok=self.frames_ok,
            frames_rejected=self.frames_rejected,
            watchdog_trips=self.watchdog_trips,
            last_error=self.last_error,
            off_reason=self.off_reason,
            reset_flags=self.reset_flags,
            silence_timeout_ms=self.silence_ms,
            window_halfcycles=self.window,
            mains_hz=self.mains_hz,
            slot=self.slot() & 0xFFFFFFFF,
        )

    def _ack(self, seq: int, cmd: int) -> bytes:
        return P.pack_ack(seq, cmd, self.off_reason, self.last_error, self.uptime_ms())

    def handle_chunk(self, chunk: bytes) -> bytes | None:
        """The reply to one chunk received between delimiters (None: ignored)."""
        v = P.classify(chunk, self.test_build)
        if v.action == "ignore":
            return None
        if v.action == "nack":
            self._all_off(P.OffReason.ERROR)
            self.last_error = v.error
            self.frames_rejected += 1
            return P.pack_nack(v.seq, v.error, v.type)
        frame = v.frame
        assert frame is not None
        self.frames_ok += 1
        self._last_rx = self.now()
        cmd, seq, p = frame.type, frame.seq, frame.payload
        if cmd == P.Command.HELLO:
            return P.pack_version(seq, self.protocol_version, self.test_build)
        if cmd == P.Command.GET_STATUS:
            return P.pack_status(self.status(seq))
        if cmd == P.Command.SET_LEVELS:
            self.levels = list(p)
            self.off_reason = P.OffReason.NONE
        elif cmd == P.Command.STOP:
            self._all_off(P.OffReason.STOP)
        elif cmd == P.Command.CONFIGURE:
            self.silence_ms = int.from_bytes(p[0:2], "little")
            self.window = int.from_bytes(p[2:4], "little")
            self.mains_hz = p[4]
        elif cmd == P.Command.TEST_HANG:
            reply = self._ack(seq, cmd)
            self.hang()
            return reply
        return self._ack(seq, cmd)

    def _on_bytes(self, data: bytes) -> None:
        for b in data:
            if b == 0:
                chunk = bytes(self._rx)
                self._rx.clear()
                reply = self.handle_chunk(chunk)
                if reply is not None and self.reply_filter is not None:
                    reply = self.reply_filter(reply)
                if reply is not None:
                    if self.baud:
                        time.sleep((len(chunk) + 1 + len(reply)) * 10 / self.baud)  # 8N1: 10 bits a byte
                    os.write(self._master, reply)
            elif len(self._rx) <= P.MAX_ENCODED:
                self._rx.append(b)

    # ---- thread -------------------------------------------------------------------------------------

    def start(self) -> VirtualHeaterDevice:
        self._thread = threading.Thread(target=self._run, name="virtual-heater-device", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._master], [], [], 0.005)
            except (OSError, ValueError):
                return
            with self._lock:
                self._tick()
                if not ready:
                    continue
                try:
                    data = os.read(self._master, 4096)
                except OSError:
                    continue  # no slave open right now
                if self.now() - self._boot_t < self.boot_delay_s or self._hang_until is not None:
                    continue  # booting (bootloader) or hung: input is lost
                self._on_bytes(data)

    def unplug(self) -> None:
        """Close the pty, as a pulled USB cable: the host's next read or write fails."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass
        self._master = self._slave = -1  # the silence timeout then switches the heaters off, as on the board

    def close(self) -> None:
        if self._master >= 0:
            self.unplug()

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
