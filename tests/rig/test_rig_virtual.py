"""The host driver against the virtual device (fast), and the virtual device's own semantics."""

from __future__ import annotations

import os
import random
import time

import pytest

from thermorust.rig import protocol as P
from thermorust.rig.fuzz import invalid_chunks
from thermorust.rig.link import HeaterLink, LinkClosed, LinkTimeout, NackError, ProtocolMismatch
from thermorust.rig.virtual import VirtualHeaterDevice


def test_round_trip(vdev: VirtualHeaterDevice) -> None:
    with HeaterLink(vdev.port, keepalive_s=None) as link:
        assert link.version is not None and link.version.protocol == P.PROTOCOL_VERSION
        levels = list(range(0, 255, 17))
        ack = link.set_levels(levels)
        assert ack.acked_type == P.Command.SET_LEVELS and ack.off_reason == P.OffReason.NONE
        st = link.status()
        assert st.levels == tuple(levels) and st.frames_ok == 3 and st.frames_rejected == 0
        assert any(vdev.heater_states())
        assert link.set_watts([500.0] * 15).acked_type == P.Command.SET_LEVELS
        assert link.status().levels == (255,) * 15
    assert vdev.levels == [0] * 15 and vdev.off_reason == P.OffReason.STOP  # close() sent STOP


def test_version_mismatch_is_refused() -> None:
    with VirtualHeaterDevice(protocol_version=2) as dev:
        link = HeaterLink(dev.port, keepalive_s=None)
        with pytest.raises(ProtocolMismatch, match=rf"{dev.port}.*protocol 2.*speaks 1"):
            link.open()
        assert not link.is_open


def test_hello_retries_through_boot() -> None:
    with VirtualHeaterDevice(boot_delay_s=0.4) as dev, HeaterLink(dev.port, keepalive_s=None) as link:
        assert link.stats.hello_attempts >= 3
        assert link.version is not None


def test_no_firmware_gives_clear_timeout() -> None:
    master, slave = os.openpty()
    try:
        link = HeaterLink(os.ttyname(slave), keepalive_s=None, hello_gaps_s=(0.05, 0.05))
        with pytest.raises(LinkTimeout, match="no answer to 2 version queries"):
            link.open()
    finally:
        os.close(master)
        os.close(slave)


def test_retry_after_lost_reply() -> None:
    dropped: list[bytes] = []

    def drop_first_ack(reply: bytes) -> bytes | None:
        if not dropped and P.decode_frame(reply[:-1]).type == P.ReplyType.ACK:
            dropped.append(reply)
            return None
        return reply

    with (
        VirtualHeaterDevice(reply_filter=drop_first_ack) as dev,
        HeaterLink(dev.port, keepalive_s=None, reply_timeout_s=0.05) as link,
    ):
        link.set_levels([9] * 15)
        assert dropped and link.stats.retries == 1 and link.stats.timeouts == 1
        assert dev.levels == [9] * 15


def test_refused_argument_raises(vdev: VirtualHeaterDevice) -> None:
    with HeaterLink(vdev.port, keepalive_s=None) as link:
        link.set_levels([200] * 15)
        with pytest.raises(NackError, match="CONFIGURE refused: BAD_ARGUMENT") as info:
            link.configure(3000, 255, 55)
        assert info.value.error == P.ErrorCode.BAD_ARGUMENT
        st = link.status()
        assert (
            st.levels == (0,) * 15 and st.off_reason == P.OffReason.ERROR and st.last_error == P.ErrorCode.BAD_ARGUMENT
        )


def test_silence_and_keepalive_in_scaled_time() -> None:
    # device clock 20x the wall clock: the default 3 s timeout passes in 0.15 s of wall time
    with VirtualHeaterDevice(time_scale=20.0) as dev, HeaterLink(dev.port, keepalive_s=0.05) as link:
        link.set_levels([255] * 15)
        time.sleep(0.4)  # 8 s of device time, kept alive
        assert dev.levels == [255] * 15 and link.stats.keepalives >= 4
        link._ka_stop.set()  # the host goes silent
        time.sleep(0.3)
        assert not any(dev.heater_states()) and dev.off_reason == P.OffReason.SILENCE
        assert link.keepalive().off_reason == P.OffReason.SILENCE
        assert link.stats.firmware_off_events == 1 and link.levels == (0,) * 15


def test_hang_resets_with_heaters_off() -> None:
    with VirtualHeaterDevice(test_build=True) as dev, HeaterLink(dev.port, keepalive_s=None) as link:
        link.set_levels([255] * 15)
        link.test_hang()
        assert not any(dev.heater_states())
        time.sleep(P.WATCHDOG_MS / 1e3 + 0.05)
        st = link.status()
        assert st.watchdog_trips == 1 and st.off_reason == P.OffReason.WATCHDOG and st.levels == (0,) * 15


def test_unplug_raises_clear_error_and_heaters_end_off() -> None:
    dev = VirtualHeaterDevice(time_scale=10.0).start()
    link = HeaterLink(dev.port, keepalive_s=0.05).open()
    link.set_levels([255] * 15)
    dev.unplug()
    with pytest.raises(LinkClosed, match=rf"heater link on {dev.port}: (read|write) failed"):
        for _ in range(50):
            link.status()
            time.sleep(0.01)
    link.close()  # the STOP cannot go out; the firmware's silence timeout takes over
    time.sleep(0.35)  # 3.5 s of device time
    assert not any(dev.heater_states()) and dev.off_reason == P.OffReason.SILENCE


def test_fuzz_virtual_device_100k() -> None:
    """100 000 invalid chunks straight into the device: each answered as classify() says, heaters off after each."""
    dev = VirtualHeaterDevice(test_build=False)
    rng = random.Random(10)
    chunks = invalid_chunks(rng, 100_000)
    on = P.encode_frame(1, P.Command.SET_LEVELS, bytes([255] * 15))[:-1]
    for i, chunk in enumerate(chunks):
        if i % 100 == 0:
            assert P.decode_frame(dev.handle_chunk(on)[:-1]).type == P.ReplyType.ACK  # type: ignore[index]
            assert any(dev.heater_states())
        reply = dev.handle_chunk(chunk)
        v = P.classify(chunk)
        assert reply is not None
        nack = P.parse_reply(P.decode_frame(reply[:-1]))
        assert nack == P.Nack(v.seq, v.error, v.type)
        if i % 100 == 0:
            assert not any(dev.heater_states())
    assert dev.frames_rejected == len(chunks) and dev.resets == 0 and dev.levels == [0] * 15
    assert dev.handle_chunk(b"") is None


def test_fuzz_over_the_pty(vdev: VirtualHeaterDevice) -> None:
    import serial

    chunks = invalid_chunks(random.Random(11), 500)
    with serial.Serial(vdev.port, P.BAUD, timeout=1.0) as ser:
        sp = P.FrameSplitter()
        for chunk in chunks:
            ser.write(chunk + b"\x00")
            got: list[bytes] = []
            while not got:
                data = ser.read(1)
                assert data, "no reply"
                got = sp.feed(data + ser.read(ser.in_waiting))
            v = P.classify(chunk)
            assert P.parse_reply(P.decode_frame(got[0])) == P.Nack(v.seq, v.error, v.type)
    assert vdev.frames_rejected == len(chunks)


def test_hello_frames_hold_no_bang() -> None:
    link = HeaterLink("/dev/null", keepalive_s=None)
    for _ in range(600):
        seq = link._next_seq(avoid_bang=True, cmd=P.Command.HELLO)
        assert 0x21 not in P.encode_frame(seq, P.Command.HELLO)


def test_discovery_by_usb_id(monkeypatch: pytest.MonkeyPatch) -> None:
    from types import SimpleNamespace

    import thermorust.rig.link as link_mod

    ports = [
        SimpleNamespace(device="/dev/ttyACM3", vid=0x2341, pid=0x0042),
        SimpleNamespace(device="/dev/ttyUSB0", vid=0x1A86, pid=0x7523),
    ]
    monkeypatch.setattr(link_mod.serial.tools.list_ports, "comports", lambda: ports)
    assert link_mod.find_ports() == ["/dev/ttyACM3"]
    assert link_mod.find_ports([link_mod.parse_vid_pid("1a86:7523")]) == ["/dev/ttyUSB0"]
    with pytest.raises(link_mod.LinkError, match="no serial port with USB id 2a03:0043"):
        HeaterLink(usb_ids=[(0x2A03, 0x0043)]).open()


def test_import_guard_names_the_extra() -> None:
    import subprocess
    import sys

    code = (
        "import sys, importlib.abc\n"
        "class Block(importlib.abc.MetaPathFinder):\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name == 'serial' or name.startswith('serial.'):\n"
        "            raise ImportError('blocked', name=name)\n"
        "sys.meta_path.insert(0, Block())\n"
        "import thermorust.rig\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False, env=os.environ)
    assert proc.returncode != 0
    assert "pip install 'thermorust[rig]'" in proc.stderr and "serial is missing" in proc.stderr


def test_virtual_device_models_wire_time() -> None:
    with VirtualHeaterDevice(baud=P.BAUD) as dev, HeaterLink(dev.port, keepalive_s=None) as link:
        for _ in range(20):
            link.set_levels([1] * 15)
        rtt = sorted(link.stats.rtt_s)[len(link.stats.rtt_s) // 2]
        assert rtt >= (23 + 12) * 10 / P.BAUD  # a SET_LEVELS frame and its ACK on the wire
