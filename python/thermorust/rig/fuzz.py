"""Seeded generator of invalid heater-link chunks, for the fuzz tests and ``benchmarks/link.py``."""

from __future__ import annotations

import random

from thermorust.rig import protocol as P


def sample_commands() -> list[bytes]:
    """A few valid command frames (on the wire, delimiter included) to damage."""
    return [
        P.encode_frame(7, P.Command.HELLO),
        P.encode_frame(8, P.Command.SET_LEVELS, bytes(range(0, 255, 17))),
        P.encode_frame(9, P.Command.GET_STATUS),
        P.encode_frame(10, P.Command.CONFIGURE, P.configure_payload(3000, 255, 50)),
        P.encode_frame(0, P.Command.SET_LEVELS, bytes(15)),
    ]


def invalid_chunks(rng: random.Random, n: int) -> list[bytes]:
    """``n`` chunks (no 0x00 inside) the firmware must nack: random, truncated, bit-flipped, oversized.

    Chunks that happen to be valid commands are dropped (so the fuzz never turns a heater on).
    """
    out: list[bytes] = []
    base = [w[:-1] for w in sample_commands()]
    while len(out) < n:
        kind = rng.randrange(4)
        if kind == 0:
            chunk = bytes(rng.randrange(1, 256) for _ in range(rng.randrange(1, 40)))
        elif kind == 1:
            w = rng.choice(base)
            chunk = w[: rng.randrange(1, len(w))]
        elif kind == 2:
            b = bytearray(rng.choice(base))
            for _ in range(rng.randrange(1, 3)):
                b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
            chunk = bytes(b).replace(b"\x00", b"\x01")
        else:
            chunk = bytes(rng.randrange(1, 256) for _ in range(rng.randrange(P.MAX_ENCODED + 1, 3 * P.MAX_ENCODED)))
        if P.classify(chunk).action == "nack":
            out.append(chunk)
    return out
