"""The firmware's source and the Python side agree: protocol constants, the pin table, the burst schedule.

These parse (or compile) the firmware's own files, never a Python copy of them.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from enum import IntEnum
from pathlib import Path

import pytest

from thermorust.rig import burst
from thermorust.rig import protocol as P
from thermorust.rig.calibration import PowerCalibration
from thermorust.rig.simavr import ARDUINO_AVR

FW = Path(__file__).resolve().parents[2] / "firmware" / "thermorust_heaters"
ENUMS: dict[str, type[IntEnum]] = {"CMD_": P.Command, "REPLY_": P.ReplyType, "ERR_": P.ErrorCode, "OFF_": P.OffReason}


def header_constants() -> dict[str, int]:
    text = (FW / "protocol.h").read_text()
    return {m[1]: int(m[2], 0) for m in re.finditer(r"^#define THR_(\w+)\s+(0x[0-9A-Fa-f]+|\d+)\b", text, re.MULTILINE)}


def python_value(name: str) -> int | None:
    for prefix, enum in ENUMS.items():
        if name.startswith(prefix):
            member = enum.__members__.get(name[len(prefix) :])
            return None if member is None else int(member)
    value = getattr(P, name, None)
    return value if isinstance(value, int) else None


def test_protocol_constants_match_firmware_header() -> None:
    consts = header_constants()
    assert len(consts) > 40
    mismatched = {k: (v, python_value(k)) for k, v in consts.items() if python_value(k) != v}
    assert not mismatched, f"protocol.h vs protocol.py (header, python): {mismatched}"
    for prefix, enum in ENUMS.items():
        for member in enum:
            assert consts.get(prefix + member.name) == member.value, f"{enum.__name__}.{member.name} not in protocol.h"


def test_payload_lengths_match_firmware() -> None:
    c = header_constants()
    assert P.COMMAND_PAYLOAD_LEN[P.Command.SET_LEVELS] == c["N_HEATERS"]
    assert P.REPLY_PAYLOAD_LEN == {
        0x80: c["ACK_LEN"],
        0x81: c["NACK_LEN"],
        0x82: c["VERSION_LEN"],
        0x83: c["STATUS_LEN"],
    }
    # the firmware's send buffer holds the longest reply
    sketch = (FW / "thermorust_heaters.ino").read_text()
    assert "raw[THR_HEADER_LEN + THR_STATUS_LEN + THR_CRC_LEN]" in sketch


def pin_table() -> list[tuple[int, int, str, int]]:
    text = (FW / "pins.h").read_text()
    return [
        (int(a), int(b), c, int(d)) for a, b, c, d in re.findall(r"HEATER\((\d+),\s*(\d+),\s*([A-L]),\s*(\d)\)", text)
    ]


def test_pin_table_matches_the_mega_variant() -> None:
    table = pin_table()
    assert [i for i, *_ in table] == list(range(P.N_HEATERS))
    assert len({apin for _, apin, _, _ in table}) == P.N_HEATERS
    variant = ARDUINO_AVR / "variants" / "mega" / "pins_arduino.h"
    if not variant.is_file():
        pytest.skip(f"no Arduino Mega variant at {variant}: apt-get install arduino-core-avr")
    # the variant's port table comments read "P<port> <bit> ** <pin> **"
    mapping = {
        int(pin): (port, int(bit))
        for port, bit, pin in re.findall(r"P([A-L]) (\d) \*\* (\d+) \*\*", variant.read_text())
    }
    for _, apin, port, bit in table:
        assert mapping[apin] == (port, bit), (
            f"Arduino pin {apin} is P{mapping[apin][0]}{mapping[apin][1]}, not P{port}{bit}"
        )
    # avoid the serial, SPI and I2C pins and the LED
    assert not {apin for _, apin, _, _ in table} & {0, 1, 13, 20, 21, 50, 51, 52, 53}


BURST_C = r"""
#include <stdio.h>
#define THR_N_HEATERS 15
#include "burst.h"
int main(void) {
    const unsigned windows[] = {10, 100, 255, 2550};
    for (unsigned w = 0; w < 4; w++)
        for (unsigned level = 0; level < 256; level += (level < 4 || level > 250) ? 1 : 7)
            for (unsigned h = 0; h < THR_N_HEATERS; h += 7) {
                unsigned n = thr_burst_on_slots(level, windows[w]);
                unsigned off = thr_burst_offset(h, THR_N_HEATERS, windows[w]);
                printf("%u %u %u %u %u ", windows[w], level, h, n, off);
                for (unsigned k = 0; k < windows[w]; k++) putchar(n && thr_burst_is_on(k, n, windows[w]) ? '1' : '0');
                putchar('\n');
            }
    return 0;
}
"""


def test_burst_schedule_matches_firmware_header(tmp_path: Path) -> None:
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no host C compiler to compile firmware/thermorust_heaters/burst.h")
    (tmp_path / "b.c").write_text(BURST_C)
    subprocess.run([cc, "-O1", "-I", str(FW), str(tmp_path / "b.c"), "-o", str(tmp_path / "b")], check=True)
    out = subprocess.run([str(tmp_path / "b")], capture_output=True, text=True, check=True).stdout
    lines = out.splitlines()
    assert len(lines) > 100
    for line in lines:
        w, level, h, n, off, bits = line.split()
        w, level, h = int(w), int(level), int(h)
        assert int(n) == burst.on_slots(level, w)
        assert int(off) == burst.offset(h, P.N_HEATERS, w)
        assert bits == "".join("1" if burst.is_on(k, int(n), w) and int(n) else "0" for k in range(w))


@pytest.mark.parametrize("window", [10, 100, 255, 256, 2550])
def test_burst_fraction_within_half_a_slot(window: int) -> None:
    for level in range(256):
        for h in (0, 7, 14):
            pat = burst.pattern(level, h, window, P.N_HEATERS, start_slot=12345)
            assert abs(sum(pat) / window - level / 255) <= 0.5 / window + 1e-12
            assert all(not x for x in pat) if level == 0 else True
    assert all(burst.pattern(255, 3, window, P.N_HEATERS))


def test_burst_spreads_on_slots_evenly_and_staggers() -> None:
    w = 255
    pat = burst.pattern(51, 0, w, P.N_HEATERS)  # 20 %: one slot in five
    gaps = {
        b - a
        for a, b in zip([k for k, x in enumerate(pat) if x], [k for k, x in enumerate(pat) if x][1:], strict=False)
    }
    assert gaps == {5}
    starts = [next(s for s in range(w) if burst.heater_on(127, s, h, w, P.N_HEATERS)) for h in range(P.N_HEATERS)]
    assert len(set(starts)) > 1
    # with every heater at 50 %, at most 9 of 15 switch on in the same slot (all 15 without the stagger)
    worst = max(
        sum(burst.heater_on(127, s, h, w, 15) and not burst.heater_on(127, s - 1, h, w, 15) for h in range(15))
        for s in range(1, w)
    )
    assert worst <= 9


def test_calibration_default_and_table() -> None:
    cal = PowerCalibration()
    assert cal.level(0) == 0 and cal.level(500) == 255 and cal.level(250) == 128 and cal.level(900) == 255
    assert cal.watts_of(255) == 500
    table = PowerCalibration(levels=(0, 100, 255), watts=(0, 150, 480))
    assert table.level(150) == 100 and table.level(480) == 255
    assert abs(table.watts_of(table.level(300)) - 300) < 2
    with pytest.raises(ValueError):
        PowerCalibration(levels=(0, 10), watts=(5, 1))
