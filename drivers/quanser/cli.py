"""The Quanser driver's command line (the only argparse in drivers/quanser):
`rtctl calibrate` (an `rtctl.commands` entry point, pyproject.toml) and the
options of `python -m drivers.quanser.bench`."""

from __future__ import annotations

import argparse

from drivers.serial.calibrate import run_calibrate as run_serial_calibrate
from rtctl.cli.commands import options

from . import bench
from .calibrate import __doc__ as CALIBRATE_DOC, run_calibrate


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "calibrate", help="Quanser or serial rig: zero the encoder, measure the strain offset, check the "
                          "strain gain",
        description=CALIBRATE_DOC.splitlines()[0] + " With --plant serial: the same for a serial rig, "
                    "plus the encoder direction (drivers/serial/calibrate.py).")
    p.add_argument("--plant", choices=("quanser", "serial"), default="quanser",
                   help="quanser (default: a HIL card, --rig PROFILE) or serial (--port DEVICE)")
    p.add_argument("--rig", default=None, help="quanser: rig profile name or .toml path (see docs/quanser.md), "
                                              "required; serial: rotflex, qube-servo2, ... (default: what "
                                              "the device names, else rotflex)")
    options.add_out(p, default="", metavar="FILE", help="calibration file to write (default: the rig's file in "
                                                        "the calibration directory, which runs then read)")
    p.add_argument("--port", default=None, help="quanser: Quanser Interactive Labs TCP port (18920-18923); "
                                               "serial: the device (/dev/ttyACM0, COM3, socket://...)")
    p.add_argument("--samples", type=int, default=400, help="samples per step (default 400)")
    p.add_argument("--rate", type=float, default=200.0, help="sample rate [Hz] (default 200)")
    p.add_argument("--tip-mm", type=float, default=None,
                   help="known tip deflection for the gain check [mm]; positive = the direction of "
                        "positive hub rotation (asked for when omitted)")
    p.add_argument("--skip-gain", action="store_true", help="only zero/offset; keep the profile's gain")
    p.add_argument("--motor-check", type=float, default=0.0, metavar="VOLTS",
                   help="after calibrating, enable the amplifier and apply +VOLTS (<= 2) for 0.3 s to "
                        "check that positive volts turn the hub the positive encoder way (quanser: on "
                        "request, first power-on; serial: always, default 0.5 V)")
    p.add_argument("--yes", action="store_true", help="do not wait for Enter (non-interactive)")

    def dispatch(args) -> int:
        if args.plant == "serial":
            return run_serial_calibrate(args)
        if not args.rig:
            p.error("the following arguments are required: --rig")
        return run_calibrate(args)

    p.set_defaults(func=dispatch)


def bench_main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m drivers.quanser.bench", description=bench.__doc__.splitlines()[0])
    ap.add_argument("--rig", default="fake-qube3")
    ap.add_argument("--ticks", type=int, default=20000)
    a = ap.parse_args(argv)
    return bench.report(a.rig, a.ticks)
