"""The real heater firmware under simavr: build it, run it with UART0 on a pty, watch its SSR pins.

``firmware/build.sh`` compiles the sketch with Debian's gcc-avr, avr-libc and arduino-core-avr and
the harness (``firmware/sim/harness.c``) against libsimavr. :class:`SimulatedFirmware` starts the
harness, hands out the pty to open as the serial port, and records the harness's events (pin
changes, resets, ticks) stamped in simulated CPU cycles, so tests can judge timing on the
firmware's own clock whatever the host's load.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from typing import Self

CPU_HZ = 16_000_000

#: Debian packages the firmware build and the harness need.
DEBIAN_PACKAGES = (
    "gcc-avr",
    "avr-libc",
    "arduino-core-avr",
    "simavr",
    "libsimavr-dev",
    "libelf-dev",
    "gcc",
    "pkg-config",
)

ARDUINO_AVR = Path(os.environ.get("ARDUINO_AVR", "/usr/share/arduino/hardware/arduino/avr"))


def firmware_dir() -> Path | None:
    """``firmware/`` of a source checkout (None in an installed wheel)."""
    root = Path(__file__).resolve().parents[3]
    d = root / "firmware"
    return d if (d / "build.sh").is_file() else None


def missing_tools() -> list[str]:
    """What is missing to build and simulate the firmware (empty: all there)."""
    missing = [
        t for t in ("avr-gcc", "avr-g++", "avr-objcopy", "avr-size", "cc", "pkg-config") if shutil.which(t) is None
    ]
    if not (ARDUINO_AVR / "cores" / "arduino" / "Arduino.h").is_file():
        missing.append(f"arduino-core-avr ({ARDUINO_AVR})")
    if not any(Path(p, "simavr", "sim_avr.h").is_file() for p in ("/usr/include", "/usr/local/include")):
        missing.append("libsimavr-dev (simavr/sim_avr.h)")
    if not any(Path(p, "libelf.h").is_file() for p in ("/usr/include", "/usr/local/include")):
        missing.append("libelf-dev (libelf.h)")
    return missing


@dataclass(frozen=True)
class FirmwareBuild:
    elf: Path
    test_elf: Path
    harness: Path
    size_report: str


def build(out_dir: Path, source: Path | None = None) -> FirmwareBuild:
    """Run ``firmware/build.sh`` into ``out_dir``."""
    src = source or firmware_dir()
    if src is None:
        raise FileNotFoundError("firmware/ not found: build from a source checkout")
    out_dir.mkdir(parents=True, exist_ok=True)
    proc = subprocess.run(["bash", str(src / "build.sh"), str(out_dir)], capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"firmware build failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return FirmwareBuild(
        out_dir / "thermorust_heaters.elf",
        out_dir / "thermorust_heaters_test.elf",
        out_dir / "simavr_harness",
        (out_dir / "size.txt").read_text(),
    )


def avr_size(elf: Path) -> dict[str, int]:
    """Flash (text + data) and RAM (data + bss + noinit) bytes of an .elf, from ``avr-size``."""
    out = subprocess.run(["avr-size", "-A", str(elf)], capture_output=True, text=True, check=True).stdout
    sec: dict[str, int] = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[0].startswith(".") and parts[1].isdigit():
            sec[parts[0]] = int(parts[1])
    return {
        "flash": sec.get(".text", 0) + sec.get(".data", 0),
        "ram": sec.get(".data", 0) + sec.get(".bss", 0) + sec.get(".noinit", 0),
    }


BOOT_S = 0.05  # simulated seconds: well past the sketch's setup() (UART, watchdog, pins)


@dataclass
class Events:
    pins: list[tuple[int, int]] = field(default_factory=list)  # (cycle, mask) at every change
    resets: list[int] = field(default_factory=list)
    cycle: int = 0  # latest simulated cycle reported
    unplugged: bool = False
    exit: str | None = None
    other: list[str] = field(default_factory=list)


class SimulatedFirmware:
    """The harness running one firmware .elf; use as a context manager."""

    def __init__(self, harness: Path, elf: Path, *, fast: bool = False, tick_ms: float = 10.0) -> None:
        self.harness = harness
        self.elf = elf
        self.fast = fast
        self.tick_ms = tick_ms
        self.events = Events()
        self.pty = ""
        self._proc: subprocess.Popen[str] | None = None
        self._cond = threading.Condition()
        self._reader: threading.Thread | None = None

    def start(self) -> SimulatedFirmware:
        args = [str(self.harness), "--tick-ms", str(self.tick_ms)]
        if self.fast:
            args.append("--fast")
        self._proc = subprocess.Popen(
            [*args, str(self.elf)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            bufsize=1,
        )
        assert self._proc.stdout is not None
        for line in self._proc.stdout:
            if line.startswith("PTY "):
                self.pty = line.split(None, 1)[1].strip()
                break
        else:
            err = self._proc.stderr.read() if self._proc.stderr else ""
            raise RuntimeError(f"simavr harness ended before opening its pty: {err.strip()}")
        self._reader = threading.Thread(target=self._read, name="simavr-events", daemon=True)
        self._reader.start()
        # Bytes that reach the UART before the sketch's setup() enables its receiver are lost, as
        # on a real board (where the host retries its version query). Raw test connections do not
        # retry, so the simulator is handed over only once setup has had time to run.
        self.wait_sim_seconds(BOOT_S, timeout_s=60.0)
        return self

    def _read(self) -> None:
        assert self._proc is not None and self._proc.stdout is not None
        ev = self.events
        for line in self._proc.stdout:
            parts = line.split()
            if not parts:
                continue
            with self._cond:
                kind = parts[0]
                if kind == "P" and len(parts) == 3:
                    c, m = int(parts[1]), int(parts[2], 16)
                    ev.pins.append((c, m))
                    ev.cycle = max(ev.cycle, c)
                elif kind == "R":
                    ev.resets.append(int(parts[1]))
                elif kind == "T":
                    ev.cycle = max(ev.cycle, int(parts[1]))
                elif kind == "U":
                    ev.unplugged = True
                elif kind == "X":
                    ev.exit = " ".join(parts[2:])
                else:
                    ev.other.append(line.rstrip())
                self._cond.notify_all()
        with self._cond:
            ev.exit = ev.exit or "eof"
            self._cond.notify_all()

    def __enter__(self) -> Self:
        if self._proc is None:
            self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def stop(self) -> None:
        if self._proc is None:
            return
        try:
            if self._proc.stdin:
                self._proc.stdin.close()
            self._proc.wait(timeout=5)
        except (subprocess.TimeoutExpired, OSError):
            self._proc.kill()
            self._proc.wait()
        if self._reader is not None:
            self._reader.join(timeout=5)
        for stream in (self._proc.stdout, self._proc.stderr):
            if stream:
                stream.close()
        self._proc = None

    def unplug(self) -> None:
        """Close the pty (the firmware keeps running): the host sees its port vanish."""
        assert self._proc is not None and self._proc.stdin is not None
        self._proc.stdin.write("u")
        self._proc.stdin.flush()
        self.wait_for(lambda ev: ev.unplugged, 5.0)

    # ---- simulated time and pins ----------------------------------------------------------------

    @property
    def cycle(self) -> int:
        with self._cond:
            return self.events.cycle

    def wait_for(self, predicate: Callable[[Events], object], timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        with self._cond:
            while not predicate(self.events):
                left = end - time.monotonic()
                if left <= 0 or self.events.exit:
                    return bool(predicate(self.events))
                self._cond.wait(left)
            return True

    def wait_cycle(self, cycle: int, timeout_s: float = 30.0) -> None:
        if not self.wait_for(lambda ev: ev.cycle >= cycle, timeout_s):
            raise TimeoutError(f"simulation did not reach cycle {cycle} (at {self.cycle}, exit {self.events.exit})")

    def wait_sim_seconds(self, seconds: float, timeout_s: float | None = None) -> None:
        """Let ``seconds`` of simulated time pass."""
        target = self.cycle + int(seconds * CPU_HZ)
        self.wait_cycle(target, timeout_s if timeout_s is not None else 10 * seconds + 10)

    def pins_snapshot(self) -> list[tuple[int, int]]:
        with self._cond:
            return list(self.events.pins)

    def mask_at(self, cycle: int) -> int:
        mask = 0
        for c, m in self.pins_snapshot():
            if c > cycle:
                break
            mask = m
        return mask

    def sample(self, heater: int, cycles: list[int]) -> list[bool]:
        """Pin state of ``heater`` at each of the (increasing) ``cycles``."""
        pins = self.pins_snapshot()
        out, i, mask = [], 0, 0
        for c in cycles:
            while i < len(pins) and pins[i][0] <= c:
                mask = pins[i][1]
                i += 1
            out.append(bool(mask >> heater & 1))
        return out
