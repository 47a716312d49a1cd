"""The serial driver's command line (the only argparse in drivers/serial):
`rtctl emulate` (an `rtctl.commands` entry point, pyproject.toml) and the
options of `python -m drivers.serial.bench`."""

from __future__ import annotations

import argparse

from rtctl.rig.motor import MOTORS

from . import bench
from .emulator import GAUGE_V_PER_CURVATURE, SRV02_VISCOUS_FRICTION, main as emulate


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "emulate", help="serial device emulator (pty or TCP) backed by the simulator",
        description="Emulate a serial-attached rotary flexible link (PROTOCOL.md) in real time. "
                    "Prints `port: PATH` first; connect with `rtctl run --plant serial --port PATH`.")
    p.add_argument("--rate", type=float, default=1000.0,
                   help="device base clock [Hz]: physics tick, max stream rate (default 1000)")
    p.add_argument("--link", default=None, help="also symlink the pty to this path (POSIX)")
    p.add_argument("--tcp", type=int, default=None, metavar="PORT",
                   help="serve TCP on 127.0.0.1:PORT instead of a pty (0 = any free port; Windows)")
    p.add_argument("--faults", default="none",
                   help="drop=P,corrupt=P,garbage=P,stall=AT:SECONDS,disconnect=AT,seed=N "
                        "(times in s from the host's latest HELLO, i.e. its open; stall: the device hangs, its sample "
                        "periods pass unsampled)")
    p.add_argument("--catch-up", action="store_true",
                   help="when this process stalls, advance the physics over the missed ticks with the "
                        "held command (default: device time pauses; the next sample has ST_OVERRUN)")
    p.add_argument("--watchdog-ms", type=int, default=250, help="longest watchdog the device allows")
    p.add_argument("--motor", default="srv02", choices=sorted(MOTORS))
    p.add_argument("--link-model", default="rotflex",
                   help="the rig whose link is emulated (a rig name: rotflex, paper, ...; or a rig file)")
    p.add_argument("--counts-per-rev", type=int, default=4096)
    p.add_argument("--tip", type=float, default=0.0, help="initial tip deflection [m], held still until the host's first command reaches the output, then released")
    p.add_argument("--strain-noise", type=float, default=0.002, help="strain-gauge noise sigma [V]")
    p.add_argument("--hub-friction", type=float, default=SRV02_VISCOUS_FRICTION,
                   help="viscous hub friction [N m s/rad] (SRV02 B_eq)")
    p.add_argument("--link-param", default="", metavar="KEY=VALUE,...",
                   help="override the link preset's parameters (EI, c, I, rho, L, T), e.g. "
                        "EI=0.15,c=0.05,I=0.0024 — a rig whose truth the host does not know")
    p.add_argument("--backlash", type=float, default=None, metavar="RAD",
                   help="gear backlash, half the play b [rad] (default: the --link-model rig's [gear] "
                        "backlash_rad, 0 = none; docs/simulator.md \"Rig effects\")")
    p.add_argument("--strain-gain", type=float, default=GAUGE_V_PER_CURVATURE, metavar="V_PER_CURVATURE",
                   help=f"strain bridge volts per 1/m of z''(0) (default {GAUGE_V_PER_CURVATURE:g}, what "
                        "the serial plant's default calibration assumes)")
    p.add_argument("--protocol", choices=("1.0", "1.1"), default="1.1",
                   help="protocol version of the emulated firmware (1.0: no GAUGE_INFO, seq counts only "
                        "samples sent, a test of an older device)")
    p.add_argument("--reported-strain-gain", type=float, default=None, metavar="V_PER_CURVATURE",
                   help="the gain GAUGE_INFO reports (default: the true --strain-gain; 0 = report none): "
                        "a device whose firmware constant is wrong")
    p.add_argument("--operator-tip", type=float, default=20.0, metavar="MM",
                   help="SIGUSR2 toggles an emulated operator holding the tip still at MM mm "
                        "(for `rtctl calibrate --plant serial` without a person)")
    p.add_argument("--rt-priority", type=int, default=70,
                   help="SCHED_FIFO priority where permitted (0 = don't); a real device has its own CPU")
    p.set_defaults(func=emulate)


def bench_main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m drivers.serial.bench", description=bench.__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=500.0)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--pace", choices=("hardware", "realtime"), default="hardware")
    ap.add_argument("--controller", default="pdc")
    ap.add_argument("--device-rate", type=float, default=1000.0, help="emulator base clock [Hz]")
    ap.add_argument("--emulator-arg", action="append", default=[], help="extra `rtctl emulate` argument")
    ap.add_argument("--stale-ms", type=float, default=50.0,
                    help="plant.stale_ms (50 = the default; this shared VM needs ~250 to finish a run)")
    ap.add_argument("--watchdog-ms", type=int, default=100, help="plant.watchdog_ms (100 = the default)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--baseline-only", action="store_true",
                    help="only time a bare 1 kHz sleep loop (what this machine allows at all)")
    return bench.report(ap.parse_args(argv))
