"""The Quanser driver's command line (the only argparse in drivers/quanser):
`rtctl calibrate` (an `rtctl.commands` entry point, pyproject.toml) and the
options of `python -m drivers.quanser.bench`."""

from __future__ import annotations

import argparse

from rtctl.commands import options

from . import bench
from .calibrate import __doc__ as CALIBRATE_DOC, run_calibrate


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "calibrate", help="Quanser rig: zero the encoder, measure the strain offset, check the strain gain",
        description=CALIBRATE_DOC.splitlines()[0])
    p.add_argument("--rig", required=True, help="rig profile name or .toml path (see docs/quanser.md)")
    options.add_out(p, default="", metavar="FILE", help="calibration file to write (default: the rig's file in "
                                                        "the calibration directory, which runs then read)")
    p.add_argument("--port", default=None, help="Quanser Interactive Labs TCP port (18920-18923)")
    p.add_argument("--samples", type=int, default=400, help="samples per step (default 400)")
    p.add_argument("--rate", type=float, default=200.0, help="sample rate [Hz] (default 200)")
    p.add_argument("--tip-mm", type=float, default=None,
                   help="known tip deflection for the gain check [mm]; positive = the direction of "
                        "positive hub rotation (asked for when omitted)")
    p.add_argument("--skip-gain", action="store_true", help="only zero/offset; keep the profile's gain")
    p.add_argument("--motor-check", type=float, default=0.0, metavar="VOLTS",
                   help="after calibrating, enable the amplifier and apply +VOLTS (<= 2) for 0.3 s to "
                        "check that positive volts turn the hub the positive encoder way (first power-on)")
    p.add_argument("--yes", action="store_true", help="do not wait for Enter (non-interactive)")
    p.set_defaults(func=run_calibrate)


def bench_main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m drivers.quanser.bench", description=bench.__doc__.splitlines()[0])
    ap.add_argument("--rig", default="fake-qube3")
    ap.add_argument("--ticks", type=int, default=20000)
    a = ap.parse_args(argv)
    return bench.report(a.rig, a.ticks)
