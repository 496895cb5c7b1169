"""`thermorust rig check` and `thermorust rig roi` on the virtual rig, through the CLI.

The virtual rig's heaters sit over the zone of the same number (the plant configuration's 5 x 3
layout), so a pulsed heater h must warm zone h most; `virtual.heater_wiring` wires the virtual
rig independently of what `link.heater_channels` claims, which is how a wiring mistake is made.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("serial")

from thermorust.config.plant import PlantConfig  # noqa: E402
from thermorust.rig.config import RigConfig  # noqa: E402

IDENTITY = list(range(15))
SCALE = 600.0  # 15 pulses of 60 s + 60 s off: 1800 s of lab time


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parents[2] / "python")}
    return subprocess.run(
        [sys.executable, "-c", "import sys; from thermorust.cli import main; sys.exit(main())", *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )


def _rig(path: Path, channels: list[int]) -> Path:
    path.write_text(
        f"[virtual]\ntime_scale = {SCALE}\nheater_wiring = {IDENTITY}\n\n"
        f"[link]\nheater_channels = {channels}\n\n"
        "[interlocks]\ncamera_silent_periods = 6.0\noverrun_limit_fraction = false\n",
        encoding="utf-8",
    )
    return path


def test_rig_check_reports_a_swapped_heater_map_and_confirms_every_other_heater(tmp_path: Path) -> None:
    swapped = IDENTITY.copy()
    swapped[1], swapped[2] = 2, 1  # the file says heater 2 is on channel 2 and heater 3 on channel 1
    rig = _rig(tmp_path / "rig.toml", swapped)
    out = tmp_path / "check"
    r = _cli("rig", "check", "--rig", str(rig), "--out", str(out))
    assert r.returncode == 1, r.stderr
    report = json.loads((out / "check.json").read_text())
    assert [p["heater"] for p in report["pulses"]] == list(range(1, 16))
    warmest = {p["heater"]: p["warmest_zone"] for p in report["pulses"]}
    assert warmest == {**{h: h for h in range(1, 16)}, 2: 3, 3: 2}
    for p in report["pulses"]:
        assert p["ok"] == (p["heater"] not in (2, 3))
        assert p["response_c"] > p["next_c"] + 0.03  # a clear winner, not noise
    swap = [f for f in report["failures"] if "swapped" in f]
    assert len(swap) == 1 and "heaters 2 and 3 are swapped" in swap[0], report["failures"]
    assert f"set link.heater_channels = {IDENTITY}" in report["failures"]  # the true wiring
    assert "heaters 2 and 3 are swapped" in r.stdout
    assert (out / "frame.npy").is_file() and (out / "roi.png").stat().st_size > 0
    assert report["firmware"]["protocol"] == 1 and report["camera"]["kind"] == "simulated"


def test_rig_roi_writes_the_regions_and_rig_check_passes_on_them(tmp_path: Path) -> None:
    rig = _rig(tmp_path / "rig.toml", IDENTITY)
    first = _cli("rig", "check", str(rig), "--out", str(tmp_path / "c0"), "--heaters", "1")
    assert first.returncode == 0, first.stdout + first.stderr
    cam = PlantConfig.default().camera  # the simulated camera sees the sheet as this rectangle
    x0, y0, x1, y1 = cam.sheet_left_px, cam.sheet_top_px, cam.sheet_right_px, cam.sheet_bottom_px
    corners = [f"{x0:g},{y0:g}", f"{x1:g},{y0:g}", f"{x1:g},{y1:g}", f"{x0:g},{y1:g}"]
    png = tmp_path / "roi.png"
    r = _cli(
        "rig", "roi", str(rig), "--corners", *corners, "--frame", str(tmp_path / "c0" / "frame.npy"), "--out", str(png)
    )
    assert r.returncode == 0, r.stderr
    assert png.stat().st_size > 0
    cfg = RigConfig.from_toml(rig)
    assert cfg.is_virtual and cfg.virtual.time_scale == SCALE and list(cfg.link.heater_channels) == IDENTITY
    assert [list(c) for c in cfg.roi.corners_px] == [[x0, y0], [x1, y0], [x1, y1], [x0, y1]]
    # an axis-aligned sheet: zone (row, col) is the central 60 % of its cell (hand computation)
    w, h = (x1 - x0) / 3, (y1 - y0) / 5
    assert len(cfg.roi.zones) == 15
    for r_ in range(5):
        for c in range(3):
            left, right = x0 + w * (c + 0.2), x0 + w * (c + 0.8)
            top, bottom = y0 + h * (r_ + 0.2), y0 + h * (r_ + 0.8)
            expect = [[left, top], [right, top], [right, bottom], [left, bottom]]
            assert np.allclose(cfg.roi.zones[r_ * 3 + c], expect, atol=1e-9), (r_, c)
    again = _cli("rig", "check", str(rig), "--out", str(tmp_path / "c1"), "--heaters", "1,8,15")
    assert again.returncode == 0, again.stdout + again.stderr
    report = json.loads((tmp_path / "c1" / "check.json").read_text())
    assert [(p["heater"], p["warmest_zone"], p["ok"]) for p in report["pulses"]] == [
        (1, 1, True),
        (8, 8, True),
        (15, 15, True),
    ]
    assert report["failures"] == []


def test_rig_check_refuses_a_bad_heater_list(tmp_path: Path) -> None:
    r = _cli("rig", "check", "--rig", "virtual", "--out", str(tmp_path), "--heaters", "0,3")
    assert r.returncode != 0 and "--heaters" in r.stderr and "1..15" in r.stderr
