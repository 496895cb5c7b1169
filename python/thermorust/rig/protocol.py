"""The heater link's wire protocol, host side (the firmware side is firmware/thermorust_heaters/protocol.h).

Frame before COBS: ``version u8 | seq u8 | type u8 | payload | crc16 u16 big endian``, the CRC being
CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF) over every byte before it. On the wire: ``COBS(frame)``
followed by a single ``0x00`` delimiter. Multi-byte payload fields are little endian. The byte
layout, the commands and the firmware's answers are specified in docs/heater-link.md.

:func:`classify` is the specification of how the firmware answers any byte string between two
delimiters; the virtual device uses it and the fuzz tests hold the real firmware to it.
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass
from enum import IntEnum

from cobs import cobs

PROTOCOL_VERSION = 1
FIRMWARE_MAJOR = 0
FIRMWARE_MINOR = 1
FIRMWARE_PATCH = 0
N_HEATERS = 15
BAUD = 115200
MAX_ENCODED = 64
HEADER_LEN = 3
CRC_LEN = 2

ACK_LEN = 7
NACK_LEN = 2
VERSION_LEN = 7
STATUS_LEN = 41
CONFIGURE_LEN = 5

DEFAULT_SILENCE_MS = 3000
MIN_SILENCE_MS = 100
MAX_SILENCE_MS = 60000
DEFAULT_WINDOW = 255
MIN_WINDOW = 10
MAX_WINDOW = 2550
DEFAULT_MAINS_HZ = 50
WATCHDOG_MS = 250
STALL_MS = 60


class Command(IntEnum):
    HELLO = 0x01
    SET_LEVELS = 0x02
    GET_STATUS = 0x03
    KEEPALIVE = 0x04
    STOP = 0x05
    CONFIGURE = 0x06
    TEST_HANG = 0x7E


class ReplyType(IntEnum):
    ACK = 0x80
    NACK = 0x81
    VERSION = 0x82
    STATUS = 0x83


class ErrorCode(IntEnum):
    NONE = 0
    MALFORMED = 1
    BAD_CRC = 2
    BAD_VERSION = 3
    UNKNOWN_COMMAND = 4
    BAD_LENGTH = 5
    BAD_ARGUMENT = 6
    OVERSIZE = 7
    RX_OVERRUN = 8
    LOOP_STALL = 9


class OffReason(IntEnum):
    NONE = 0
    BOOT = 1
    SILENCE = 2
    STOP = 3
    ERROR = 4
    WATCHDOG = 5


#: Payload length each command must have (the firmware nacks BAD_LENGTH otherwise).
COMMAND_PAYLOAD_LEN: dict[int, int] = {
    Command.HELLO: 0,
    Command.SET_LEVELS: N_HEATERS,
    Command.GET_STATUS: 0,
    Command.KEEPALIVE: 0,
    Command.STOP: 0,
    Command.CONFIGURE: CONFIGURE_LEN,
}
#: Only the firmware's test build (THR_TEST_BUILD=1) knows this one.
TEST_BUILD_PAYLOAD_LEN: dict[int, int] = {Command.TEST_HANG: 1}

REPLY_PAYLOAD_LEN: dict[int, int] = {
    ReplyType.ACK: ACK_LEN,
    ReplyType.NACK: NACK_LEN,
    ReplyType.VERSION: VERSION_LEN,
    ReplyType.STATUS: STATUS_LEN,
}


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor); check value 0x29B1.

    ``binascii.crc_hqx`` is the CCITT (XMODEM) polynomial with a caller-given start value, as
    avr-libc's ``_crc_xmodem_update`` is on the firmware side.
    """
    return binascii.crc_hqx(data, 0xFFFF)


class FrameError(ValueError):
    """A frame the firmware rejects, with the error code and the sequence/type it would echo in its nack."""

    def __init__(self, code: ErrorCode, seq: int = 0, type_: int = 0, detail: str = "") -> None:
        super().__init__(f"{code.name}{': ' + detail if detail else ''}")
        self.code = code
        self.seq = seq
        self.type = type_


@dataclass(frozen=True)
class Frame:
    version: int
    seq: int
    type: int
    payload: bytes


def pack_frame(seq: int, type_: int, payload: bytes = b"", version: int = PROTOCOL_VERSION) -> bytes:
    """The raw frame (header, payload, CRC) before COBS."""
    body = bytes((version & 0xFF, seq & 0xFF, type_ & 0xFF)) + bytes(payload)
    return body + crc16(body).to_bytes(2, "big")


def encode_frame(seq: int, type_: int, payload: bytes = b"", version: int = PROTOCOL_VERSION) -> bytes:
    """The bytes on the wire: COBS of the raw frame and the 0x00 delimiter."""
    return bytes(cobs.encode(pack_frame(seq, type_, payload, version))) + b"\x00"


def decode_frame(chunk: bytes) -> Frame:
    """Decode the bytes between two delimiters, checked as the firmware checks them (not the command set).

    Raises :class:`FrameError` with MALFORMED (COBS error or too short) or BAD_CRC.
    """
    try:
        raw = bytes(cobs.decode(chunk))
    except cobs.DecodeError as exc:
        raise FrameError(ErrorCode.MALFORMED, 0, 0, str(exc)) from None
    seq = raw[1] if len(raw) >= 2 else 0
    if len(raw) < HEADER_LEN + CRC_LEN:
        raise FrameError(ErrorCode.MALFORMED, seq, 0, f"{len(raw)} bytes decoded")
    if crc16(raw[:-CRC_LEN]) != int.from_bytes(raw[-CRC_LEN:], "big"):
        raise FrameError(ErrorCode.BAD_CRC, seq, 0)
    return Frame(raw[0], raw[1], raw[2], raw[HEADER_LEN:-CRC_LEN])


def check_command(frame: Frame, test_build: bool = False) -> None:
    """Raise :class:`FrameError` as the firmware would for a well-formed frame it does not accept."""
    lengths = dict(COMMAND_PAYLOAD_LEN)
    if test_build:
        lengths.update(TEST_BUILD_PAYLOAD_LEN)
    if frame.version != PROTOCOL_VERSION and frame.type != Command.HELLO:
        raise FrameError(ErrorCode.BAD_VERSION, frame.seq, frame.type, f"version {frame.version}")
    if frame.type not in lengths:
        raise FrameError(ErrorCode.UNKNOWN_COMMAND, frame.seq, frame.type, f"type 0x{frame.type:02x}")
    if len(frame.payload) != lengths[frame.type]:
        raise FrameError(ErrorCode.BAD_LENGTH, frame.seq, frame.type, f"{len(frame.payload)} payload bytes")
    if frame.type == Command.CONFIGURE:
        timeout_ms, window, hz = struct.unpack("<HHB", frame.payload)
        if not (
            MIN_SILENCE_MS <= timeout_ms <= MAX_SILENCE_MS and MIN_WINDOW <= window <= MAX_WINDOW and hz in (50, 60)
        ):
            raise FrameError(ErrorCode.BAD_ARGUMENT, frame.seq, frame.type, f"{timeout_ms} ms, {window}, {hz} Hz")


@dataclass(frozen=True)
class Verdict:
    """What the firmware does with one chunk: ``"ignore"``, ``"nack"`` (with error, seq, type) or ``"accept"``."""

    action: str
    error: ErrorCode = ErrorCode.NONE
    seq: int = 0
    type: int = 0
    frame: Frame | None = None


def classify(chunk: bytes, test_build: bool = False) -> Verdict:
    """The firmware's answer to the bytes ``chunk`` received between two delimiters (chunk holds no 0x00)."""
    if not chunk:
        return Verdict("ignore")
    if len(chunk) > MAX_ENCODED:
        return Verdict("nack", ErrorCode.OVERSIZE)
    try:
        frame = decode_frame(chunk)
        check_command(frame, test_build)
    except FrameError as exc:
        return Verdict("nack", exc.code, exc.seq, exc.type)
    return Verdict("accept", seq=frame.seq, type=frame.type, frame=frame)


# ---- commands ---------------------------------------------------------------------------------


def levels_payload(levels: list[int] | tuple[int, ...] | bytes) -> bytes:
    values = list(levels)
    if len(values) != N_HEATERS:
        raise ValueError(f"need {N_HEATERS} levels, got {len(values)}")
    for v in values:
        if not 0 <= int(v) <= 255:
            raise ValueError(f"level {v} outside 0..255")
    return bytes(int(v) for v in values)


def configure_payload(silence_timeout_ms: int, window_halfcycles: int, mains_hz: int) -> bytes:
    return struct.pack("<HHB", silence_timeout_ms, window_halfcycles, mains_hz)


# ---- replies ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Ack:
    seq: int
    acked_type: int
    off_reason: OffReason
    last_error: ErrorCode
    uptime_ms: int


@dataclass(frozen=True)
class Nack:
    seq: int
    error: ErrorCode
    offending_type: int


@dataclass(frozen=True)
class VersionInfo:
    seq: int
    protocol: int
    firmware: tuple[int, int, int]
    n_heaters: int
    test_build: bool
    max_encoded: int


@dataclass(frozen=True)
class Status:
    seq: int
    levels: tuple[int, ...]
    uptime_ms: int
    frames_ok: int
    frames_rejected: int
    watchdog_trips: int
    last_error: ErrorCode
    off_reason: OffReason
    reset_flags: int
    silence_timeout_ms: int
    window_halfcycles: int
    mains_hz: int
    slot: int


Reply = Ack | Nack | VersionInfo | Status


def _enum(kind: type[IntEnum], value: int) -> IntEnum | int:
    try:
        return kind(value)
    except ValueError:
        return value


def parse_reply(frame: Frame) -> Reply:
    """A typed reply from a decoded frame; ValueError if the type or length is not a reply's."""
    p = frame.payload
    want = REPLY_PAYLOAD_LEN.get(frame.type)
    if want is None:
        raise ValueError(f"frame type 0x{frame.type:02x} is not a reply")
    if len(p) != want:
        raise ValueError(f"reply 0x{frame.type:02x} with {len(p)} payload bytes, expected {want}")
    if frame.type == ReplyType.ACK:
        return Ack(frame.seq, p[0], _enum(OffReason, p[1]), _enum(ErrorCode, p[2]), *struct.unpack_from("<I", p, 3))  # type: ignore[arg-type]
    if frame.type == ReplyType.NACK:
        return Nack(frame.seq, _enum(ErrorCode, p[0]), p[1])  # type: ignore[arg-type]
    if frame.type == ReplyType.VERSION:
        return VersionInfo(frame.seq, p[0], (p[1], p[2], p[3]), p[4], bool(p[5]), p[6])
    uptime, ok, rejected, trips = struct.unpack_from("<IIIH", p, 15)
    timeout_ms, window = struct.unpack_from("<HH", p, 32)
    (slot,) = struct.unpack_from("<I", p, 37)
    return Status(
        seq=frame.seq,
        levels=tuple(p[:N_HEATERS]),
        uptime_ms=uptime,
        frames_ok=ok,
        frames_rejected=rejected,
        watchdog_trips=trips,
        last_error=_enum(ErrorCode, p[29]),  # type: ignore[arg-type]
        off_reason=_enum(OffReason, p[30]),  # type: ignore[arg-type]
        reset_flags=p[31],
        silence_timeout_ms=timeout_ms,
        window_halfcycles=window,
        mains_hz=p[36],
        slot=slot,
    )


def pack_ack(seq: int, acked_type: int, off_reason: int, last_error: int, uptime_ms: int) -> bytes:
    return encode_frame(
        seq, ReplyType.ACK, struct.pack("<BBBI", acked_type, off_reason, last_error, uptime_ms & 0xFFFFFFFF)
    )


def pack_nack(seq: int, error: int, offending_type: int) -> bytes:
    return encode_frame(seq, ReplyType.NACK, bytes((error, offending_type)))


def pack_version(seq: int, protocol: int = PROTOCOL_VERSION, test_build: bool = False) -> bytes:
    payload = bytes((protocol, FIRMWARE_MAJOR, FIRMWARE_MINOR, FIRMWARE_PATCH, N_HEATERS, int(test_build), MAX_ENCODED))
    return encode_frame(seq, ReplyType.VERSION, payload, version=protocol)


def pack_status(status: Status) -> bytes:
    p = bytes(status.levels) + struct.pack(
        "<IIIHBBBHHBI",
        status.uptime_ms & 0xFFFFFFFF,
        status.frames_ok & 0xFFFFFFFF,
        status.frames_rejected & 0xFFFFFFFF,
        status.watchdog_trips & 0xFFFF,
        int(status.last_error),
        int(status.off_reason),
        status.reset_flags,
        status.silence_timeout_ms,
        status.window_halfcycles,
        status.mains_hz,
        status.slot & 0xFFFFFFFF,
    )
    return encode_frame(status.seq, ReplyType.STATUS, p)


class FrameSplitter:
    """Accumulates received bytes and yields the chunks between 0x00 delimiters."""

    def __init__(self, max_len: int = 1024) -> None:
        self._buf = bytearray()
        self._max = max_len
        self.overflowed = 0

    def feed(self, data: bytes) -> list[bytes]:
        chunks = []
        for b in data:
            if b == 0:
                if self._buf:
                    chunks.append(bytes(self._buf))
                self._buf.clear()
            elif len(self._buf) < self._max:
                self._buf.append(b)
            else:
                self.overflowed += 1
        return chunks

    def reset(self) -> None:
        self._buf.clear()
