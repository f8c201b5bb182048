"""`motion check`: validate the configuration and print what would run, with the bus load."""

from __future__ import annotations

import argparse
import json

from controller import config as config_mod
from controller import trajectory
from controller.busload import LIMIT_PERCENT, bus_load
from controller.drive.eds import EdsReport, check_axis
from controller.drive.layout import default_layout
from controller.drive.startup import MODE_NAMES


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("check", help="validate the config and print the bus load")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_do_check)


def _do_check(args: argparse.Namespace) -> int:
    cfg = config_mod.load(args.config)
    load = bus_load(cfg)
    drives = {a.name: check_axis(a, cfg) for a in cfg.axes if a.profile == "cia402"}
    problems = [f"axis {n}: {p}" for n, r in drives.items() if r for p in r.problems]
    info = {
        "config": cfg.source,
        "bus": {
            "interface": cfg.bus.interface,
            "channel": cfg.bus.channel,
            "bitrate": cfg.bus.bitrate,
        },
        "loop": {"period_ms": cfg.loop.period_ms, "realtime": cfg.loop.realtime},
        "simulator": cfg.simulator.enabled,
        "planner": trajectory.IMPLEMENTATION,
        "axes": [
            {
                "name": a.name,
                "node_id": a.node_id,
                "profile": a.profile,
                "unit": a.unit,
                "vmax": a.vmax,
                "amax": a.amax,
                "dmax": a.dmax,
                "jmax": a.jmax,
                "soft_limits": list(a.soft_limits),
                "homing_method": a.homing.method,
                "require_homing": a.require_homing,
                **_drive_info(drives.get(a.name), cfg.loop.tpdo2_every, a.profile),
            }
            for a in cfg.axes
        ],
        "bus_load_percent": round(load.percent, 1),
        "bus_load_frames": [{"frame": f, "per_cycle": n, "bits": b} for f, n, b in load.frames],
        "bus_load_verdict": load.verdict,
    }
    refused = load.percent > LIMIT_PERCENT and cfg.bus.interface != "virtual"
    if args.json:
        info["problems"] = problems
        print(json.dumps(info, indent=2))
        return 2 if refused or problems else 0
    print(f"config: {cfg.source} (valid)")
    print(f"bus: {cfg.bus.interface}:{cfg.bus.channel} at {cfg.bus.bitrate} bit/s; "
          f"loop {cfg.loop.period_ms:g} ms, realtime {cfg.loop.realtime}; "
          f"embedded simulator {'on' if cfg.simulator.enabled else 'off'}; "
          f"planner {trajectory.IMPLEMENTATION}")  # fmt: skip
    for a in cfg.axes:
        print(
            f"axis {a.name}: node {a.node_id} ({a.profile}), {a.counts_per_unit:g} "
            f"counts/{a.unit}, "
            f"vmax {a.vmax:g} amax {a.amax:g} dmax {a.dmax:g} jmax {a.jmax:g}, "
            f"soft limits [{a.soft_limits[0]:g}, {a.soft_limits[1]:g}] {a.unit}, homing "
            f"method {a.homing.method}{' (required)' if a.require_homing else ''}"
        )
        drive = _drive_info(drives.get(a.name), cfg.loop.tpdo2_every, a.profile)
        if drive:
            print(f"  drive ({drive['dictionary']}): mode {drive['mode']}")
            for line in drive["layout"]:
                print(f"    {line}")
            for note in drive["notes"]:
                print(f"  note: {note}")
    print(f"bus load: {load.percent:.1f}% of {cfg.bus.bitrate} bit/s at {cfg.loop.period_ms:g} ms "
          f"({load.bits_per_cycle:.0f} bits per cycle, worst case with bit stuffing: "
          + ", ".join(f"{n:g} x {f} {b}" for f, n, b in load.frames) + ")")  # fmt: skip
    if load.verdict is not None:
        where = ("; refused on a real bus" if cfg.bus.interface != "virtual"
                 else "; the virtual bus has no bandwidth limit, so it runs anyway")  # fmt: skip
        print(
            f"{'error' if refused else 'warning'}: {load.verdict}"
            f"{where if load.percent > LIMIT_PERCENT else ''}"
        )
    if problems:  # every one at once
        raise config_mod.ConfigError("bring-up would fail:\n  " + "\n  ".join(problems))
    return 2 if refused else 0


def _drive_info(report: EdsReport | None, tpdo2_every: int, profile: str) -> dict:
    """What bring-up would do to a CiA 402 drive: by its file (``axis.eds``), else the DBC's
    layout, checked against the drive itself at bring-up."""
    if profile != "cia402":
        return {}
    if report is None:
        return {"dictionary": "none (axis.eds unset): learnt from the drive at bring-up",
                "mode": "auto: cyclic synchronous position where 0x6502 lists it, else "
                        "interpolated position",
                "layout": default_layout(8, tpdo2_every).describe(), "notes": []}  # fmt: skip
    mode = "none" if report.mode is None else f"{report.mode} ({MODE_NAMES[report.mode]})"
    lines = [] if report.layout is None else report.layout.describe()
    return {"dictionary": report.source, "mode": mode, "layout": lines,
            "notes": list(dict.fromkeys(report.notes)), "problems": report.problems}  # fmt: skip
