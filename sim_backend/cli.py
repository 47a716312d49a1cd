"""The simulator's sub-commands of `rtctl` (the only argparse in sim_backend).

Registered through the `rtctl.commands` entry points (pyproject.toml); each
`register_*` adds its parser and sets `func(args) -> exit code`.
"""

from __future__ import annotations

import argparse

from . import identify, replay
from .bench import cmd_bench
from .commands import cmd_check, cmd_modes, cmd_response
from .output_error import GAIN_KEY, OFFSET_KEY
from .params import presets
from .rig_model import FIT_KEYS


def _model_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", default="paper", help=f"link preset ({', '.join(presets)}; default paper)")
    p.add_argument("--segments", default=None, help="finite-difference segments (>= 4; default 19)")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")


def register_model(subparsers) -> None:
    p = subparsers.add_parser("model", help="inspect the simulator's discrete link model")
    sub = p.add_subparsers(dest="model_command", metavar="WHAT", required=True, parser_class=type(p))
    m = sub.add_parser("modes", help="natural frequencies of the discrete model [Hz]")
    _model_args(m)
    m.add_argument("--hub", default="free", help="free (rigid mode excluded) or locked")
    m.add_argument("--tension", default=None, help="axial tension T [N] (default: the preset's)")
    m.add_argument("--count", default="5", help="how many frequencies (default 5)")
    m.set_defaults(func=cmd_modes)
    r = sub.add_parser("response", help="theta and z(L) for a torque held from rest")
    _model_args(r)
    r.add_argument("--torque", required=True, help="hub torque [N m]")
    r.add_argument("--duration", required=True, help="simulated duration [s]")
    r.add_argument("--times", required=True, help="comma-separated sample times [s] within the duration")
    r.set_defaults(func=cmd_response)
    c = sub.add_parser("check", help="energy conservation and ZOH-vs-explicit agreement")
    _model_args(c)
    c.add_argument("--energy-duration", default="10", help="seconds for the energy check (default 10)")
    c.add_argument("--agree-duration", default="2", help="seconds for the agreement check (default 2)")
    c.set_defaults(func=cmd_check)


def register_bench(subparsers) -> None:
    p = subparsers.add_parser("bench-sim", help="benchmark the simulator (ZOH tick, explicit, batch)")
    p.add_argument("--quick", action="store_true", help="short run (1 s batch, 1 s explicit)")
    p.add_argument("--scenarios", default="1000", help="batch size (default 1000)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_bench)


def register_identify(subparsers) -> None:
    p = subparsers.add_parser(
        "identify", help="fit the simulator's link model (EI, c, I, friction, strain gain, motor) to runs",
        description="Output-error fit of the simulator's FD link model to recorded runs (only what the "
                    "rig measures: theta, strain volts, the applied command). Writes the identified rig file "
                    "FILE.rig.toml and a run config FILE.toml that extends BASE with rig = that file, "
                    "so the simulator, the Kalman filter and the controller read the fit. docs/identify.md")
    p.add_argument("runs", nargs="+", metavar="RUN_DIR", help="run directories to fit (runs/<stamp>)")
    p.add_argument("--config", "-c", required=True, metavar="BASE",
                   help="the run config describing the rig (preset or TOML), e.g. rotflex")
    p.add_argument("--out", "-o", required=True, metavar="FILE.toml", help="the run config to write (the rig file goes next to it: FILE.rig.toml)")
    p.add_argument("--holdout", action="append", default=[], metavar="RUN_DIR",
                   help="a run NOT fitted, only predicted (repeatable)")
    p.add_argument("--json", metavar="FILE", help="also write the numbers as JSON")
    p.add_argument("--fit", metavar="KEY,KEY,...",
                   help=f"which [plant] keys to fit (default EI,c,I,hub_friction_nm_s,[motor_k_t,]"
                        f"{GAIN_KEY},{OFFSET_KEY}); allowed: {', '.join(FIT_KEYS)}")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress display")
    p.set_defaults(func=identify.main)


def register_replay(subparsers) -> None:
    p = subparsers.add_parser(
        "replay", help="drive the model with a recorded command: model vs measurement (PNG, .rrd, NRMSE)",
        description="Replay a recorded run's applied command through the model of --config and overlay "
                    "model and measurement (theta, strain, z(L), spectra). docs/identify.md")
    p.add_argument("run", metavar="RUN_DIR", help="a recorded run (runs/<stamp>)")
    p.add_argument("--config", "-c", required=True, metavar="FILE",
                   help="the run config whose [plant] is the model (e.g. what `rtctl identify` wrote)")
    p.add_argument("--out", "-o", metavar="DIR", help="where to write replay.png/.rrd/.json "
                                                       "(default RUN_DIR/replay-<config name>)")
    p.add_argument("--delay", type=float, metavar="PERIODS",
                   help="the command reaches the plant this many periods late (what `rtctl identify` "
                        "reported; default 1 if the config has plant.sensor_delay or its rig sensors.delay_samples = 1, else 0)")
    p.set_defaults(func=replay.main)
