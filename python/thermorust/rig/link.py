"""The host driver of the heater link (pyserial).

:class:`HeaterLink` opens the Mega by port or by USB VID:PID, never waits for a boot banner (opening
the port resets the board through DTR and the input is flushed: it queries the version with
retries, backing off so the Mega's stk500v2 bootloader can time out and start the sketch), refuses
firmware of another protocol version, sends each command with acknowledgement and a bounded retry
budget, keeps the firmware's silence watchdog fed from its own thread, keeps link statistics, maps
watts to levels through a :class:`~thermorust.rig.calibration.PowerCalibration`, and sends STOP on
every exit path it controls (``close``, the context manager, garbage collection). Errors name the
port and what happened.
"""

from __future__ import annotations

import contextlib
import statistics
import threading
import time
import weakref
from collections import Counter, deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import serial
import serial.tools.list_ports

from thermorust.rig import protocol as P
from thermorust.rig.calibration import PowerCalibration

if TYPE_CHECKING:
    from typing import Self

#: USB VID:PID of Arduino Mega 2560 boards (Arduino LLC and Arduino SRL, R1..R3 USB firmware).
MEGA_2560_USB_IDS: tuple[tuple[int, int], ...] = (
    (0x2341, 0x0010),
    (0x2341, 0x0042),
    (0x2A03, 0x0010),
    (0x2A03, 0x0042),
)

#: Gaps between version queries after opening: first at once (no reset, or a board whose sketch
#: is already up), then backing off; a gap past the bootloader's receive timeout lets it start
#: the sketch even if an earlier query kept it waiting.
HELLO_GAPS_S: tuple[float, ...] = (0.1, 0.15, 0.25, 0.5, 1.0, 2.0, 4.0)

# Nacks worth another attempt: the frame was damaged on the way (or the firmware saw garbage).
_RETRYABLE = {P.ErrorCode.MALFORMED, P.ErrorCode.BAD_CRC, P.ErrorCode.OVERSIZE, P.ErrorCode.RX_OVERRUN}


class LinkError(RuntimeError):
    """A heater-link failure; the message names the port."""

    def __init__(self, port: str, what: str) -> None:
        super().__init__(f"heater link on {port}: {what}")
        self.port = port
        self.what = what


class LinkTimeout(LinkError):
    """No valid reply within the retry budget."""


class LinkClosed(LinkError):
    """The port went away (unplugged, closed by the other end) or was closed."""


class ProtocolMismatch(LinkError):
    """The firmware speaks another protocol version (or is not the heater firmware)."""


class NackError(LinkError):
    """The firmware refused a command."""

    def __init__(self, port: str, what: str, error: P.ErrorCode | int) -> None:
        super().__init__(port, what)
        self.error = error


@dataclass
class LinkStats:
    """Counters of one link; ``rtt_s`` holds the last 10 000 command round trips."""

    commands: int = 0
    attempts: int = 0
    replies: int = 0
    retries: int = 0
    timeouts: int = 0
    nacks: Counter[str] = field(default_factory=Counter)
    stale_replies: int = 0
    bad_frames: int = 0
    keepalives: int = 0
    bytes_sent: int = 0
    bytes_received: int = 0
    hello_attempts: int = 0
    firmware_off_events: int = 0
    rtt_s: deque[float] = field(default_factory=lambda: deque(maxlen=10_000))

    def summary(self) -> dict[str, Any]:
        rtt = sorted(self.rtt_s)
        out: dict[str, Any] = {k: v for k, v in self.__dict__.items() if k not in ("rtt_s", "nacks")}
        out["nacks"] = dict(self.nacks)
        if rtt:
            out["rtt_median_ms"] = 1e3 * statistics.median(rtt)
            out["rtt_p99_ms"] = 1e3 * rtt[min(len(rtt) - 1, int(0.99 * len(rtt)))]
            out["rtt_max_ms"] = 1e3 * rtt[-1]
        return out


def find_ports(usb_ids: Sequence[tuple[int, int]] = MEGA_2560_USB_IDS) -> list[str]:
    """Serial ports whose USB VID:PID is one of ``usb_ids`` (default: Arduino Mega 2560 boards)."""
    wanted = {(v, p) for v, p in usb_ids}
    return sorted(p.device for p in serial.tools.list_ports.comports() if (p.vid, p.pid) in wanted)


def parse_vid_pid(text: str) -> tuple[int, int]:
    """``"2341:0042"`` -> ``(0x2341, 0x0042)``."""
    vid, _, pid = text.partition(":")
    return int(vid, 16), int(pid, 16)


class HeaterLink:
    """A command link to the heater firmware.

    Parameters: ``port`` (a device path) or ``usb_ids`` for discovery (exactly one match wanted);
    ``reply_timeout_s`` per attempt and ``retries`` extra attempts per command; ``keepalive_s``
    (None: no keep-alive thread); ``silence_timeout_ms``, ``window_halfcycles``, ``mains_hz``: sent
    with CONFIGURE after the version check when given; ``calibration`` for :meth:`set_watts`.
    ``serial_factory`` builds the port object (tests); it takes the port and the baud rate.
    """

    def __init__(
        self,
        port: str | None = None,
        *,
        usb_ids: Sequence[tuple[int, int]] = MEGA_2560_USB_IDS,
        baudrate: int = P.BAUD,
        reply_timeout_s: float = 0.1,
        retries: int = 3,
        hello_gaps_s: Sequence[float] = HELLO_GAPS_S,
        keepalive_s: float | None = 1.0,
        silence_timeout_ms: int | None = None,
        window_halfcycles: int | None = None,
        mains_hz: int | None = None,
        calibration: PowerCalibration | None = None,
        serial_factory: Callable[[str, int], Any] | None = None,
    ) -> None:
        self.port = port or ""
        self._usb_ids = usb_ids
        self.baudrate = baudrate
        self.reply_timeout_s = reply_timeout_s
        self.retries = retries
        self.hello_gaps_s = tuple(hello_gaps_s)
        self.keepalive_s = keepalive_s
        self._config = (silence_timeout_ms, window_halfcycles, mains_hz)
        self.calibration = calibration or PowerCalibration()
        self._factory = serial_factory
        self.stats = LinkStats()
        self.version: P.VersionInfo | None = None
        self.last_ack: P.Ack | None = None
        self.levels: tuple[int, ...] = (0,) * P.N_HEATERS
        self._ser: Any = None
        self._lock = threading.RLock()
        self._seq = 0
        self._splitter = P.FrameSplitter()
        self._pending: deque[bytes] = deque()
        self._last_tx = 0.0
        self._closed_error: LinkError | None = None
        self._ka_stop = threading.Event()
        self._ka_thread: threading.Thread | None = None
        self.keepalive_error: LinkError | None = None
        self._finalizer: weakref.finalize | None = None

    # ---- lifecycle ------------------------------------------------------------------------------

    def open(self) -> HeaterLink:
        if not self.port:
            found = find_ports(self._usb_ids)
            ids = ", ".join(f"{v:04x}:{p:04x}" for v, p in self._usb_ids)
            if not found:
                raise LinkError("(no port)", f"no serial port with USB id {ids}; pass the port explicitly")
            if len(found) > 1:
                raise LinkError(", ".join(found), f"several ports with USB id {ids}; pass the port explicitly")
            self.port = found[0]
        try:
            if self._factory is not None:
                self._ser = self._factory(self.port, self.baudrate)
            else:
                self._ser = serial.Serial(self.port, self.baudrate, timeout=self.reply_timeout_s, write_timeout=1.0)
            self._ser.reset_input_buffer()
        except (serial.SerialException, OSError) as exc:
            raise LinkClosed(self.port, f"cannot open: {exc}") from exc
        self._closed_error = None
        self._finalizer = weakref.finalize(self, HeaterLink._emergency_stop, self._ser)
        try:
            self._write(b"\x00")  # ends whatever partial frame the firmware holds
            self.version = self._hello()
            if self.version.protocol != P.PROTOCOL_VERSION:
                raise ProtocolMismatch(
                    self.port,
                    f"firmware speaks protocol {self.version.protocol}, this host speaks {P.PROTOCOL_VERSION} "
                    f"(firmware {'.'.join(map(str, self.version.firmware))}); flash the firmware of this thermorust",
                )
            if self.version.n_heaters != P.N_HEATERS:
                raise ProtocolMismatch(
                    self.port, f"firmware drives {self.version.n_heaters} heaters, expected {P.N_HEATERS}"
                )
            if any(v is not None for v in self._config):
                t, w, hz = self._config
                self.configure(
                    P.DEFAULT_SILENCE_MS if t is None else t,
                    P.DEFAULT_WINDOW if w is None else w,
                    P.DEFAULT_MAINS_HZ if hz is None else hz,
                )
        except BaseException:
            self._close_port()
            raise
        if self.keepalive_s:
            self._ka_stop.clear()
            self._ka_thread = threading.Thread(
                target=self._keepalive_loop, name=f"heater-keepalive {self.port}", daemon=True
            )
            self._ka_thread.start()
        return self

    def close(self) -> None:
        """Stop the keep-alive thread, command every heater off, close the port."""
        self._ka_stop.set()
        if self._ka_thread is not None and self._ka_thread is not threading.current_thread():
            self._ka_thread.join(timeout=2.0)
        self._ka_thread = None
        if self._ser is not None and self._closed_error is None:
            try:
                self.stop()
            except LinkError:
                pass  # the firmware's silence timeout turns the heaters off
        self._close_port()

    def _close_port(self) -> None:
        if self._finalizer is not None:
            self._finalizer.detach()
            self._finalizer = None
        if self._ser is not None:
            try:
                self._ser.close()
            except (serial.SerialException, OSError):
                pass
        self._ser = None

    @staticmethod
    def _emergency_stop(ser: Any) -> None:
        """Garbage-collected while open: one STOP, no reply awaited."""
        with contextlib.suppress(Exception):  # best effort at interpreter exit
            ser.write(b"\x00" + P.encode_frame(0, P.Command.STOP))
            ser.close()

    def __enter__(self) -> Self:
        if self._ser is None:
            self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def is_open(self) -> bool:
        return self._ser is not None and self._closed_error is None

    # ---- commands -------------------------------------------------------------------------------

    def hello(self) -> P.VersionInfo:
        reply = self._transact(P.Command.HELLO)
        assert isinstance(reply, P.VersionInfo)
        return reply

    def set_levels(self, levels: Sequence[int]) -> P.Ack:
        payload = P.levels_payload(list(levels))
        ack = self._ack(P.Command.SET_LEVELS, payload)
        self.levels = tuple(payload)
        return ack

    def set_watts(self, watts: Sequence[float]) -> P.Ack:
        """Command mean electrical powers through the calibration table."""
        if len(watts) != P.N_HEATERS:
            raise ValueError(f"need {P.N_HEATERS} powers, got {len(watts)}")
        return self.set_levels(self.calibration.levels_for(watts))

    def status(self) -> P.Status:
        reply = self._transact(P.Command.GET_STATUS)
        assert isinstance(reply, P.Status)
        return reply

    def keepalive(self) -> P.Ack:
        self.stats.keepalives += 1
        return self._ack(P.Command.KEEPALIVE)

    def stop(self) -> P.Ack:
        ack = self._ack(P.Command.STOP)
        self.levels = (0,) * P.N_HEATERS
        return ack

    def configure(self, silence_timeout_ms: int, window_halfcycles: int, mains_hz: int) -> P.Ack:
        return self._ack(P.Command.CONFIGURE, P.configure_payload(silence_timeout_ms, window_halfcycles, mains_hz))

    def test_hang(self, disable_interrupts: bool = False) -> P.Ack:
        """Test build only: the firmware acknowledges, then hangs (the watchdog must reset it)."""
        return self._ack(P.Command.TEST_HANG, bytes((int(disable_interrupts),)), retries=0)

    def _ack(self, cmd: P.Command, payload: bytes = b"", retries: int | None = None) -> P.Ack:
        reply = self._transact(cmd, payload, retries=retries)
        if not isinstance(reply, P.Ack) or reply.acked_type != cmd:
            raise LinkError(self.port, f"{cmd.name}: unexpected reply {reply}")
        if reply.off_reason != P.OffReason.NONE and any(self.levels) and cmd != P.Command.STOP:
            # the firmware switched the heaters off on its own (silence, error, watchdog reset)
            self.stats.firmware_off_events += 1
            self.levels = (0,) * P.N_HEATERS
        self.last_ack = reply
        return reply

    # ---- transport ------------------------------------------------------------------------------

    def _check_open(self) -> None:
        if self._closed_error is not None:
            raise self._closed_error
        if self._ser is None:
            raise LinkClosed(self.port or "(no port)", "not open")

    def _fail(self, what: str, exc: BaseException) -> LinkClosed:
        err = LinkClosed(self.port, f"{what}: {exc} (unplugged or closed by the other end?)")
        self._closed_error = err
        self._ka_stop.set()
        return err

    def _write(self, data: bytes) -> None:
        try:
            self._ser.write(data)
        except (serial.SerialException, OSError) as exc:
            raise self._fail("write failed", exc) from exc
        self.stats.bytes_sent += len(data)
        self._last_tx = time.monotonic()

    def _next_seq(self, avoid_bang: bool = False, cmd: int = 0) -> int:
        for _ in range(256):
            self._seq = (self._seq + 1) & 0xFF
            # The stk500v2 bootloader enters its monitor on '!!!' early on: keep '!' out of HELLO.
            if not avoid_bang or 0x21 not in P.encode_frame(self._seq, cmd):
                break
        return self._seq

    def _read_frame(self, deadline: float) -> P.Frame | None:
        """The next well-formed frame received before ``deadline`` (None on timeout)."""
        while True:
            while self._pending:
                chunk = self._pending.popleft()
                try:
                    return P.decode_frame(chunk)
                except P.FrameError:
                    self.stats.bad_frames += 1
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            try:
                self._ser.timeout = remaining
                data = self._ser.read(1)
                if data:
                    waiting = self._ser.in_waiting
                    if waiting:
                        data += self._ser.read(waiting)
            except (serial.SerialException, OSError, TypeError) as exc:
                raise self._fail("read failed", exc) from exc
            self.stats.bytes_received += len(data)
            self._pending.extend(self._splitter.feed(data))

    def _transact(
        self,
        cmd: P.Command,
        payload: bytes = b"",
        *,
        retries: int | None = None,
        timeout_s: float | None = None,
        avoid_bang: bool = False,
    ) -> P.Reply:
        expect = {P.Command.HELLO: P.ReplyType.VERSION, P.Command.GET_STATUS: P.ReplyType.STATUS}.get(
            cmd, P.ReplyType.ACK
        )
        retries = self.retries if retries is None else retries
        timeout_s = self.reply_timeout_s if timeout_s is None else timeout_s
        with self._lock:
            self._check_open()
            self.stats.commands += 1
            last = "no reply"
            for attempt in range(retries + 1):
                if attempt:
                    self.stats.retries += 1
                seq = self._next_seq(avoid_bang, cmd)
                t0 = time.monotonic()
                self._write(P.encode_frame(seq, cmd, payload))
                self.stats.attempts += 1
                deadline = t0 + timeout_s
                while True:
                    frame = self._read_frame(deadline)
                    if frame is None:
                        self.stats.timeouts += 1
                        last = f"no reply within {timeout_s * 1e3:.0f} ms"
                        break
                    try:
                        reply = P.parse_reply(frame)
                    except ValueError:
                        self.stats.bad_frames += 1
                        continue
                    if isinstance(reply, P.Nack) and (reply.seq == seq or reply.seq == 0):
                        name = getattr(reply.error, "name", str(reply.error))
                        self.stats.nacks[name] += 1
                        last = f"nack {name}"
                        if reply.error in _RETRYABLE:
                            break
                        raise NackError(self.port, f"{cmd.name} refused: {name}", reply.error)
                    if reply.seq != seq:
                        self.stats.stale_replies += 1
                        continue
                    if frame.type != expect and not (cmd == P.Command.HELLO and isinstance(reply, P.VersionInfo)):
                        self.stats.bad_frames += 1
                        continue
                    self.stats.replies += 1
                    self.stats.rtt_s.append(time.monotonic() - t0)
                    return reply
            raise LinkTimeout(self.port, f"{cmd.name}: {last} after {retries + 1} attempts")

    def _hello(self) -> P.VersionInfo:
        last: LinkError | None = None
        for gap in self.hello_gaps_s:
            self.stats.hello_attempts += 1
            try:
                reply = self._transact(P.Command.HELLO, retries=0, timeout_s=gap, avoid_bang=True)
            except LinkTimeout as exc:
                last = exc
                continue
            assert isinstance(reply, P.VersionInfo)
            return reply
        total = sum(self.hello_gaps_s)
        raise LinkTimeout(
            self.port,
            f"no answer to {len(self.hello_gaps_s)} version queries in {total:.1f} s; is the heater firmware flashed "
            f"and the baud rate {self.baudrate}? ({last.what if last else 'no attempt'})",
        )

    # ---- keep-alive ---------------------------------------------------------------------------------

    def _keepalive_loop(self) -> None:
        assert self.keepalive_s is not None
        period = self.keepalive_s
        while not self._ka_stop.wait(min(period / 4, 0.25)):
            if time.monotonic() - self._last_tx < period:
                continue
            try:
                self.keepalive()
            except LinkError as exc:
                self.keepalive_error = exc
                if isinstance(exc, LinkClosed):
                    return
