"""The lab workflow behind the CLI: ``rig check``, ``rig roi``, ``identify --rig``, ``run --rig``.

Imported by :mod:`thermorust.cli.commands` only when a command needs the rig (the ``rig`` extra).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from thermorust.config.plant import PlantConfig
from thermorust.config.scenario import Scenario, plant_config
from thermorust.errors import UserInputError
from thermorust.rig import roi
from thermorust.rig.config import RigConfig, RigConfigError
from thermorust.rig.plant import RigPlant
from thermorust.rig.virtual_rig import load_rig_config, open_rig, open_virtual_rig

Say = Callable[[str], None]


def rig_config(rig: str) -> RigConfig:
    try:
        return load_rig_config(rig)
    except RigConfigError as err:
        raise UserInputError(f"--rig {rig!r}: {err}") from err


def open_for_scenario(rig: str, scenario: Scenario, base: PlantConfig | None) -> RigPlant:
    """The rig of ``--rig``; a virtual rig simulates the scenario's plant with the scenario's seed."""
    cfg = rig_config(rig)
    try:
        if cfg.is_virtual:
            cfg = dataclasses.replace(cfg, virtual=dataclasses.replace(cfg.virtual, seed=scenario.seed))
            return open_virtual_rig(cfg, plant_config=plant_config(scenario, base))
        return open_rig(cfg)
    except RigConfigError as err:
        raise UserInputError(f"--rig {rig!r}: {err}") from err


def open_for_identification(rig: str, base: PlantConfig | None, seed: int) -> RigPlant:
    cfg = rig_config(rig)
    try:
        if cfg.is_virtual:
            cfg = dataclasses.replace(cfg, virtual=dataclasses.replace(cfg.virtual, seed=seed))
            return open_virtual_rig(cfg, plant_config=base)
        return open_rig(cfg)
    except RigConfigError as err:
        raise UserInputError(f"--rig {rig!r}: {err}") from err


def identify(args: Any, base: PlantConfig | None, say: Say, progress: bool) -> int:
    from thermorust.rig.experiment import run_identification

    cfg = rig_config(args.rig)
    plant = open_for_identification(args.rig, base, args.seed)
    limit = min(cfg.interlocks.max_pixel_c, cfg.camera.range_max_c)
    result = run_identification(
        plant,
        Path(args.out),
        args.samples,
        args.seed,
        excitation=args.excitation,
        limit_c=limit,
        margin_c=cfg.interlocks.derate_margin_c,
        linear=args.linear,
        time_scale=cfg.virtual.time_scale if cfg.is_virtual else 1.0,
        progress=progress,
        say=say,
    )
    if result.model_path is None:
        say(f"experiment {result.status}: {result.n_samples} of {args.samples} samples stored; run again to continue")
        return 1
    say(f"wrote {', '.join(map(str, result.dataset_paths))} and {result.model_path} ({result.sessions} session(s))")
    return 0


def _rig_arg(args: Any) -> str:
    """The rig of ``rig check|roi``: the argument or ``--rig`` (one of them)."""
    given = [r for r in (getattr(args, "rig_file", None), getattr(args, "rig", None)) if r]
    if not given or (len(given) == 2 and given[0] != given[1]):
        raise UserInputError(f"rig: give the rig once, as RIG or --rig RIG (got {given or 'none'})")
    args.rig = given[0]
    return str(given[0])


def check(args: Any, say: Say) -> int:
    """Link, firmware, camera settings, one frame + ROI overlay, each heater pulsed in turn."""
    cfg = rig_config(_rig_arg(args))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    report: dict[str, Any] = {"rig": cfg.name, "virtual": cfg.is_virtual}
    failures: list[str] = []
    try:
        plant = open_rig(cfg)
    except RigConfigError as err:
        raise UserInputError(f"--rig {args.rig!r}: {err}") from err
    with plant:
        v = plant.link.version
        assert v is not None
        report["firmware"] = {
            "protocol": v.protocol,
            "version": ".".join(map(str, v.firmware)),
            "test_build": v.test_build,
        }
        say(f"link {plant.link.port}: firmware {report['firmware']['version']} (protocol {v.protocol})")
        report["camera"] = plant.camera.describe()
        say(f"camera: {json.dumps(report['camera'])}")
        plant.reset()
        frame = plant.read_frame()
        np.save(out / "frame.npy", frame, allow_pickle=False)
        overlay = roi.draw_overlay(
            frame,
            plant.zones.polygons,
            out / "roi.png",
            plant.kelvin_per_count,
            [list(c) for c in cfg.roi.corners_px] or None,
        )
        say(f"one frame: {frame.shape[1]} x {frame.shape[0]}; regions drawn in {overlay}")
        pulse = float(args.pulse_w)
        seconds = float(args.pulse_s)
        if plant.n_zones != plant.n_heaters:
            raise UserInputError(
                f"rig check pairs heater h with zone h: {plant.n_heaters} heaters, {plant.n_zones} zones in the ROI"
            )
        heaters = _heater_list(getattr(args, "heaters", None), plant.n_heaters)
        rows = []
        warmest: dict[int, int] = {}
        previous = plant.zone_temperatures()
        for h in heaters:
            # heaters off for one pulse length first: the drift over it (ambient, the lag of the
            # previous pulse's heater, which keeps warming its zone) is taken out of the response
            plant.apply(np.zeros(plant.n_heaters))
            plant.advance(seconds)
            before = plant.zone_temperatures()
            drift = before - previous
            u = np.zeros(plant.n_heaters)
            u[h] = pulse
            plant.apply(u)
            plant.advance(seconds)
            plant.apply(np.zeros(plant.n_heaters))
            previous = plant.zone_temperatures()
            response = previous - before - drift
            z = int(np.argmax(response))
            runner_up = float(np.partition(response, -2)[-2])
            warmest[h] = z
            ok = z == h
            rows.append(
                {
                    "heater": h + 1,
                    "warmest_zone": z + 1,
                    "response_c": float(response[z]),
                    "next_c": runner_up,
                    "own_zone_c": float(response[h]),
                    "ok": ok,
                }
            )
            say(
                f"  heater {h + 1:2d} (channel {cfg.link.heater_channels[h]:2d}): warmest zone {z + 1:2d} "
                f"(+{response[z]:.2f} C, next +{runner_up:.2f} C) {'ok' if ok else 'WRONG'}"
            )
        plant.apply(np.zeros(plant.n_heaters))
        failures += _wiring_failures(warmest, cfg.link.heater_channels)
        report["pulses"] = rows
    report["failures"] = failures
    (out / "check.json").write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    say(f"wrote {out / 'check.json'}: {'all checks passed' if not failures else '; '.join(failures)}")
    return 0 if not failures else 1


def _heater_list(text: str | None, n: int) -> list[int]:
    """``--heaters 1,2,5`` (1-based) as 0-based indices; None: all."""
    if not text:
        return list(range(n))
    try:
        hs = [int(v) - 1 for v in text.split(",")]
    except ValueError:
        hs = [-1]
    if not hs or any(not 0 <= h < n for h in hs) or len(set(hs)) != len(hs):
        raise UserInputError(f"invalid --heaters {text!r}: allowed distinct heater numbers 1..{n}, comma-separated")
    return hs


def _wiring_failures(warmest: dict[int, int], channels: tuple[int, ...]) -> list[str]:
    """What the pulses (heater -> warmest zone) say about link.heater_channels: swapped pairs, and
    the corrected map when every heater was pulsed."""
    wrong = [h for h, z in warmest.items() if z != h]
    if not wrong:
        return []
    out = []
    for h in wrong:
        z = warmest[h]
        if warmest.get(z) == h:
            if h > z:
                continue  # reported with the pair's first heater
            out.append(
                f"heaters {h + 1} and {z + 1} are swapped: heater {h + 1} warms zone {z + 1} and heater {z + 1} "
                f"warms zone {h + 1} (link.heater_channels[{h}] = {channels[h]} and [{z}] = {channels[z]})"
            )
        else:
            out.append(f"heater {h + 1} warms zone {z + 1} most (check link.heater_channels and the ROI)")
    full = sorted(warmest) == list(range(len(channels)))
    if full and sorted(warmest.values()) == list(range(len(channels))):  # a permutation: the map is wrong, not the ROI
        fixed = [0] * len(channels)
        for h, z in warmest.items():
            fixed[z] = channels[h]  # the channel pulsed as heater h drives heater z
        out.append(f"set link.heater_channels = {fixed}")
    return out


def calibrate_roi(args: Any, say: Say) -> int:
    """Zone polygons from the four sheet corners, written into the rig file, drawn over a frame."""
    cfg = rig_config(_rig_arg(args))
    try:
        corners = [[float(v) for v in c.split(",")] for c in args.corners]
    except ValueError:
        raise UserInputError(f"--corners {args.corners}: allowed four x,y pixel pairs") from None
    frame = np.load(args.frame, allow_pickle=False) if args.frame else None
    shape = (cfg.camera.height_px, cfg.camera.width_px)
    try:
        polys = roi.zone_polygons(corners, cfg.roi.rows, cfg.roi.cols, cfg.roi.fraction_x, cfg.roi.fraction_y, shape)
    except ValueError as err:
        raise UserInputError(f"--corners: {err}") from err
    new = dataclasses.replace(
        cfg,
        roi=dataclasses.replace(
            cfg.roi,
            corners_px=tuple((c[0], c[1]) for c in corners),
            zones=tuple(tuple((q[0], q[1]) for q in poly) for poly in polys.tolist()),
        ),
    )
    if args.rig != "virtual":
        Path(args.rig).write_text(new.to_toml(), encoding="utf-8")
        say(f"wrote the corners and {len(polys)} zone polygons into {args.rig}")
    if frame is not None:
        png = roi.draw_overlay(frame, polys, Path(args.out), cfg.camera.kelvin_per_count, corners)
        say(f"drew the regions over {args.frame} in {png}")
    return 0
