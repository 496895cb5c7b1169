"""Heater-link figures: command round trip (median, p99) at 115200 baud against the virtual device and the
real firmware under simavr (paced to real time), frames per second, the fuzz run against the firmware
(unpaced), and the firmware's flash and RAM use from avr-size.

usage: PYTHONPATH=python python benchmarks/link.py [--commands 500] [--fuzz 100000] [--build-dir DIR]
Needs the rig extra; the firmware parts need gcc-avr, avr-libc, arduino-core-avr, simavr, libsimavr-dev.
"""

from __future__ import annotations

import argparse
import json
import random
import statistics
import tempfile
import time
from pathlib import Path

from thermorust.rig import protocol as P
from thermorust.rig import simavr
from thermorust.rig.fuzz import invalid_chunks
from thermorust.rig.link import HeaterLink
from thermorust.rig.virtual import VirtualHeaterDevice


def round_trips(port: str, n: int) -> dict[str, float]:
    with HeaterLink(port, keepalive_s=None) as link:
        rtt: list[float] = []
        t0 = time.perf_counter()
        for i in range(n):
            t = time.perf_counter()
            link.set_levels([(i + h) % 256 for h in range(P.N_HEATERS)])
            rtt.append(time.perf_counter() - t)
        wall = time.perf_counter() - t0
        st = [time.perf_counter()]
        for _ in range(min(n, 100)):
            link.status()
        status_ms = 1e3 * (time.perf_counter() - st[0]) / min(n, 100)
    rtt.sort()
    return {
        "set_levels_median_ms": 1e3 * statistics.median(rtt),
        "set_levels_p99_ms": 1e3 * rtt[min(len(rtt) - 1, int(0.99 * len(rtt)))],
        "commands_per_s": n / wall,
        "get_status_mean_ms": status_ms,
    }


def fuzz(sim: simavr.SimulatedFirmware, n: int) -> dict[str, float]:
    import serial  # type: ignore[import-untyped]

    chunks = invalid_chunks(random.Random(2024), n)
    split = P.FrameSplitter()
    bad = 0
    t0 = time.perf_counter()
    c0 = sim.cycle
    with serial.Serial(sim.pty, P.BAUD, timeout=2.0) as ser:
        ser.write(P.encode_frame(1, P.Command.CONFIGURE, P.configure_payload(60000, 255, 50)))
        got: list[bytes] = []
        while not got:
            got = split.feed(ser.read(1) + ser.read(ser.in_waiting))
        for chunk in chunks:
            ser.write(chunk + b"\x00")
            got = []
            while not got:
                data = ser.read(1)
                if not data:
                    raise RuntimeError("firmware stopped answering")
                got = split.feed(data + ser.read(ser.in_waiting))
            v = P.classify(chunk)
            if P.parse_reply(P.decode_frame(got[0])) != P.Nack(v.seq, v.error, v.type):
                bad += 1
    wall = time.perf_counter() - t0
    return {
        "frames": n,
        "mismatched_replies": bad,
        "resets": len(sim.events.resets),
        "heater_on_events": sum(1 for _, m in sim.events.pins if m),
        "wall_s": wall,
        "simulated_s": (sim.cycle - c0) / simavr.CPU_HZ,
        "frames_per_s": n / wall,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--commands", type=int, default=500)
    ap.add_argument("--fuzz", type=int, default=100_000)
    ap.add_argument("--build-dir", type=Path, default=None)
    args = ap.parse_args()
    out: dict[str, object] = {}
    with VirtualHeaterDevice() as dev:
        out["virtual_device_instant"] = round_trips(dev.port, args.commands)
    with VirtualHeaterDevice(baud=P.BAUD) as dev:
        out["virtual_device_115200"] = round_trips(dev.port, args.commands)
    missing = simavr.missing_tools()
    if missing:
        out["firmware"] = f"skipped: missing {', '.join(missing)}"
    else:
        build_dir = args.build_dir or Path(tempfile.mkdtemp(prefix="thermorust-fw-"))
        fw = simavr.build(build_dir)
        out["firmware_size_bytes"] = simavr.avr_size(fw.elf)
        with simavr.SimulatedFirmware(fw.harness, fw.elf) as sim:
            out["simulated_firmware_paced"] = round_trips(sim.pty, args.commands)
        if args.fuzz:
            with simavr.SimulatedFirmware(fw.harness, fw.elf, fast=True) as sim:
                out["fuzz_unpaced"] = fuzz(sim, args.fuzz)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
