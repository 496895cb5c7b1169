"""Protocol unit tests: CRC, COBS, frames, the classification every decoder must agree with."""

from __future__ import annotations

import random

import pytest
from cobs import cobs
from hypothesis import given, settings
from hypothesis import strategies as st

from thermorust.rig import protocol as P
from thermorust.rig.fuzz import invalid_chunks, sample_commands


def crc_ccitt_false_bitwise(data: bytes) -> int:
    """An independent definition: MSB-first shift register, poly 0x1021, init 0xFFFF, no xorout."""
    crc = 0xFFFF
    for byte in data:
        for i in range(7, -1, -1):
            bit = (byte >> i) & 1
            top = (crc >> 15) & 1
            crc = (crc << 1) & 0xFFFF
            if top ^ bit:
                crc ^= 0x1021
    return crc


def test_crc_check_value() -> None:
    assert crc_ccitt_false_bitwise(b"123456789") == 0x29B1
    assert P.crc16(b"123456789") == 0x29B1
    assert P.crc16(b"") == 0xFFFF


@given(st.binary(max_size=200))
def test_crc_matches_bitwise_definition(data: bytes) -> None:
    assert P.crc16(data) == crc_ccitt_false_bitwise(data)


# Examples of Cheshire & Baker's COBS (as tabulated in the COBS literature): raw -> encoded.
COBS_VECTORS = [
    (b"\x00", b"\x01\x01"),
    (b"\x00\x00", b"\x01\x01\x01"),
    (b"\x00\x11\x00", b"\x01\x02\x11\x01"),
    (b"\x11\x22\x00\x33", b"\x03\x11\x22\x02\x33"),
    (b"\x11\x22\x33\x44", b"\x05\x11\x22\x33\x44"),
    (b"\x11\x00\x00\x00", b"\x02\x11\x01\x01\x01"),
    (bytes(range(1, 255)), b"\xff" + bytes(range(1, 255))),
    (bytes(range(255)), b"\x01\xff" + bytes(range(1, 255))),
    (bytes(range(1, 256)), b"\xff" + bytes(range(1, 255)) + b"\x02\xff"),
]


@pytest.mark.parametrize(("raw", "encoded"), COBS_VECTORS)
def test_cobs_known_vectors(raw: bytes, encoded: bytes) -> None:
    assert bytes(cobs.encode(raw)) == encoded
    assert bytes(cobs.decode(encoded)) == raw


@given(st.binary(max_size=600))
def test_cobs_round_trip_has_no_zero(raw: bytes) -> None:
    enc = bytes(cobs.encode(raw))
    assert 0 not in enc
    assert bytes(cobs.decode(enc)) == raw


@given(st.integers(0, 255), st.sampled_from(list(P.Command)), st.binary(max_size=20))
def test_frame_round_trip(seq: int, cmd: P.Command, payload: bytes) -> None:
    wire = P.encode_frame(seq, cmd, payload)
    assert wire[-1] == 0 and 0 not in wire[:-1]
    frame = P.decode_frame(wire[:-1])
    assert frame == P.Frame(P.PROTOCOL_VERSION, seq, cmd, payload)


def test_every_single_bit_flip_is_rejected() -> None:
    for wire in sample_commands():
        chunk = wire[:-1]
        for i in range(len(chunk)):
            for bit in range(8):
                flipped = bytearray(chunk)
                flipped[i] ^= 1 << bit
                # a flip to 0x00 splits the frame in two: both halves must be rejected too
                for part in bytes(flipped).split(b"\x00"):
                    assert P.classify(part).action != "accept", (wire.hex(), i, bit)


def test_every_truncation_is_rejected() -> None:
    for wire in sample_commands():
        chunk = wire[:-1]
        for n in range(1, len(chunk)):
            assert P.classify(chunk[:n]).action == "nack"


@settings(max_examples=2000)
@given(st.binary(max_size=100))
def test_random_chunks_never_crash_the_decoder(data: bytes) -> None:
    for chunk in data.split(b"\x00"):
        v = P.classify(chunk)
        assert v.action in ("ignore", "nack", "accept")
        if not chunk:
            assert v.action == "ignore"
        if len(chunk) > P.MAX_ENCODED:
            assert v.error == P.ErrorCode.OVERSIZE
        if v.action == "accept":  # only when the random bytes carry a valid CRC by chance
            assert P.crc16(bytes(cobs.decode(chunk))[:-2]) == int.from_bytes(bytes(cobs.decode(chunk))[-2:], "big")


@settings(max_examples=500)
@given(st.binary(min_size=1, max_size=40), st.integers(0, 7), st.data())
def test_bit_flipped_random_frames_rejected(payload: bytes, bit: int, data: st.DataObject) -> None:
    wire = P.encode_frame(1, P.Command.SET_LEVELS, payload)[:-1]
    i = data.draw(st.integers(0, len(wire) - 1))
    flipped = bytearray(wire)
    flipped[i] ^= 1 << bit
    for part in bytes(flipped).split(b"\x00"):
        assert P.classify(part).action != "accept"


def test_classification_of_each_error() -> None:
    good = P.encode_frame(5, P.Command.SET_LEVELS, bytes(15))[:-1]
    assert P.classify(good).action == "accept"
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0x01
    assert P.classify(bytes(bad_crc)).error == P.ErrorCode.BAD_CRC
    assert P.classify(b"\x05\x01").error == P.ErrorCode.MALFORMED  # code points past the end
    assert P.classify(b"\x03\x01\x02").error == P.ErrorCode.MALFORMED  # 2 bytes: too short
    assert P.classify(P.encode_frame(5, 0x42)[:-1]) == P.Verdict("nack", P.ErrorCode.UNKNOWN_COMMAND, 5, 0x42)
    assert P.classify(P.encode_frame(5, P.Command.SET_LEVELS, bytes(3))[:-1]).error == P.ErrorCode.BAD_LENGTH
    bad_arg = P.encode_frame(5, P.Command.CONFIGURE, P.configure_payload(3000, 255, 55))[:-1]
    assert P.classify(bad_arg).error == P.ErrorCode.BAD_ARGUMENT
    assert P.classify(P.encode_frame(5, P.Command.GET_STATUS, version=2)[:-1]).error == P.ErrorCode.BAD_VERSION
    assert P.classify(P.encode_frame(5, P.Command.HELLO, version=2)[:-1]).action == "accept"
    assert P.classify(b"\x01" * (P.MAX_ENCODED + 1)).error == P.ErrorCode.OVERSIZE
    assert P.classify(P.encode_frame(5, P.Command.TEST_HANG, b"\x00")[:-1]).error == P.ErrorCode.UNKNOWN_COMMAND
    assert P.classify(P.encode_frame(5, P.Command.TEST_HANG, b"\x00")[:-1], test_build=True).action == "accept"


def test_reply_round_trip() -> None:
    status = P.Status(
        3, tuple(range(15)), 123456, 7, 8, 2, P.ErrorCode.BAD_CRC, P.OffReason.ERROR, 8, 3000, 255, 60, 99
    )
    wire = P.pack_status(status)
    assert len(wire) - 1 <= P.MAX_ENCODED + 2
    assert P.parse_reply(P.decode_frame(wire[:-1])) == status
    ack = P.parse_reply(P.decode_frame(P.pack_ack(4, P.Command.STOP, P.OffReason.STOP, 0, 77)[:-1]))
    assert ack == P.Ack(4, P.Command.STOP, P.OffReason.STOP, P.ErrorCode.NONE, 77)
    with pytest.raises(ValueError, match="not a reply"):
        P.parse_reply(P.Frame(1, 1, P.Command.HELLO, b""))


def test_frame_splitter() -> None:
    sp = P.FrameSplitter(max_len=4)
    assert sp.feed(b"\x00\x01\x02\x00\x00\x03") == [b"\x01\x02"]
    assert sp.feed(b"\x04\x00") == [b"\x03\x04"]
    assert sp.feed(b"\x05" * 6 + b"\x00") == [b"\x05" * 4]
    assert sp.overflowed == 2


def test_levels_payload_checks() -> None:
    with pytest.raises(ValueError, match="15 levels"):
        P.levels_payload([1, 2])
    with pytest.raises(ValueError, match="outside"):
        P.levels_payload([256] + [0] * 14)


def test_seeded_fuzz_generator_is_all_invalid() -> None:
    chunks = invalid_chunks(random.Random(1), 2000)
    kinds = {P.classify(c).error for c in chunks}
    assert {P.ErrorCode.MALFORMED, P.ErrorCode.BAD_CRC, P.ErrorCode.OVERSIZE} <= kinds
