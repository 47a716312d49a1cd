"""The simulator's sub-commands of `rtctl` (the only argparse in sim_backend).

Registered through the `rtctl.commands` entry points (pyproject.toml); each
`register_*` adds its parser and sets `func(args) -> exit code`.
"""

from __future__ import annotations

import argparse
import importlib

from rtctl.cli.commands import options

from . import importer
from .keys import EFFECTS, FIT_KEYS, FORMATS, GAIN_KEY, OFFSET_KEY


def _later(module: str, name: str):
    """A command's func that imports its module when the command runs: `rtctl` builds every
    parser on each start, and identify, replay, export and the model commands load scipy and the
    simulator's kernels (~0.7 s of each start when imported here)."""
    def call(args):
        return getattr(importlib.import_module(f"sim_backend.{module}"), name)(args)
    return call


def _model_args(p: argparse.ArgumentParser) -> None:
    options.add_config(p, help="the link of this run config's rig (e.g. what `rtctl identify` wrote); "
                               "default: the paper's link (paper-sim)")
    # the old spelling: a link preset (paper, rotflex), the link of --config paper-sim / rotflex (a note says so)
    p.add_argument("--preset", default=None, help=argparse.SUPPRESS)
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
    m.set_defaults(func=_later("commands", "cmd_modes"))
    r = sub.add_parser("response", help="theta and z(L) for a torque held from rest")
    _model_args(r)
    r.add_argument("--torque", required=True, help="hub torque [N m]")
    r.add_argument("--duration", required=True, help="simulated duration [s]")
    r.add_argument("--times", required=True, help="comma-separated sample times [s] within the duration")
    r.set_defaults(func=_later("commands", "cmd_response"))
    c = sub.add_parser("check", help="energy conservation and ZOH-vs-explicit agreement")
    _model_args(c)
    c.add_argument("--energy-duration", default="10", help="seconds for the energy check (default 10)")
    c.add_argument("--agree-duration", default="2", help="seconds for the agreement check (default 2)")
    c.set_defaults(func=_later("commands", "cmd_check"))
    e = sub.add_parser("export", help="write the rig's linear model (A, B, C, D, names, units) for "
                                      "MATLAB / numpy / python-control",
                       description="The linear model the simulator steps and the Kalman filter predicts "
                                   "with, for a run config's rig: continuous, or the exact ZOH at a rate "
                                   "(default: the config's run.rate_hz). docs/tools.md")
    options.add_config(e, help="the run config whose rig is exported (preset or TOML), e.g. rotflex")
    e.add_argument("old_config", nargs="?", metavar="CONFIG", help=argparse.SUPPRESS)   # the old spelling
    e.add_argument("--format", required=True, metavar="FMT", help=f"one of {', '.join(FORMATS)}")
    e.add_argument("--out", "-o", required=True, metavar="FILE", help="the file to write")
    when = e.add_mutually_exclusive_group()
    when.add_argument("--rate", metavar="HZ", help="ZOH-discretise at this rate (default run.rate_hz)")
    when.add_argument("--continuous", action="store_true", help="the continuous model (dt = 0)")
    e.set_defaults(func=_later("export", "cmd_export"))


def register_bench(subparsers) -> None:
    p = subparsers.add_parser("bench-sim", help="benchmark the simulator (ZOH tick, explicit, batch)")
    p.add_argument("--quick", action="store_true", help="short run (1 s batch, 1 s explicit)")
    p.add_argument("--scenarios", default="1000", help="batch size (default 1000)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_later("bench", "cmd_bench"))


def register_identify(subparsers) -> None:
    p = subparsers.add_parser(
        "identify", help="fit the simulator's link model (EI, c, I, friction, strain gain, motor) to runs",
        description="Output-error fit of the simulator's FD link model to recorded runs (only what the "
                    "rig measures: theta, strain volts, the applied command). Writes the identified rig file "
                    "FILE.rig.toml and a run config FILE.toml that extends --config with rig = that file, "
                    "so the simulator, the Kalman filter and the controller read the fit. docs/identify.md")
    p.add_argument("runs", nargs="+", metavar="RUN_DIR", help="run directories to fit (runs/<stamp>)")
    options.add_config(p, required=True, help="the run config describing the rig (preset or TOML), e.g. rotflex")
    options.add_out(p, required=True, metavar="FILE.toml",
                    help="the run config to write (the rig file goes next to it: FILE.rig.toml)")
    p.add_argument("--holdout", action="append", default=[], metavar="RUN_DIR",
                   help="a run NOT fitted, only predicted (repeatable)")
    p.add_argument("--span", metavar="0:END", help="fit only the first END seconds of each run")
    p.add_argument("--holdout-span", metavar="START:END",
                   help="compare held-out runs only on this span [s], the model driven from the run's start; "
                        "without --holdout the fitted runs themselves are held out there")
    p.add_argument("--json", metavar="FILE", help="also write the numbers as JSON")
    p.add_argument("--fit", metavar="KEY,KEY,...",
                   help=f"which [plant] keys to fit (default EI,c,I,hub_friction_nm_s,[motor_k_t,]"
                        f"{GAIN_KEY},{OFFSET_KEY}); allowed: {', '.join(FIT_KEYS)}")
    p.add_argument("--fit-effects", metavar="EFFECT,...|auto",
                   help="also fit these rig effects: " + ", ".join(EFFECTS) + " (gauge = its position "
                        "and low-pass), or auto: those the records show (a score test after the plain fit); "
                        "default none, with a warning naming any effect the records show")
    options.add_quiet(p)
    p.set_defaults(func=_later("identify", "main"))


def register_replay(subparsers) -> None:
    p = subparsers.add_parser(
        "replay", help="drive the model with a recorded command: model vs measurement (PNG, .rrd, NRMSE)",
        description="Replay a recorded run's applied command through the model of --config and overlay "
                    "model and measurement (theta, strain, z(L), spectra, residuals) and the model's frequency "
                    "response over the record's estimate (bode.png). docs/identify.md")
    p.add_argument("run", metavar="RUN_DIR", help="a recorded run (runs/<stamp>)")
    options.add_config(p, required=True,
                       help="the run config whose [plant] is the model (e.g. what `rtctl identify` wrote)")
    options.add_out(p, help="where to write replay.png/.rrd/.json (default RUN_DIR/replay-<config name>)")
    p.add_argument("--delay", type=float, metavar="PERIODS",
                   help="the command reaches the plant this many periods late (what `rtctl identify` "
                        "reported; default 1 if the config has plant.sensor_delay or its rig sensors.delay_samples = 1, else 0)")
    p.set_defaults(func=_later("replay", "main"))


def register_import(subparsers) -> None:
    p = subparsers.add_parser(
        "import", help="a log from another tool (CSV, MATLAB .mat) -> an rtctl run directory",
        description="Convert a CSV or MATLAB .mat log (QUARC To File / To Workspace) into a run directory "
                    "(ticks.parquet + summary.json) that identify, replay and view read. docs/identify.md")
    p.add_argument("--signal", "-s", action="append", default=[], metavar="COLUMN=FILE[:VAR][:COL][:UNIT][:SCALE]",
                   help=f"one record column ({', '.join(importer.COLUMNS)}) from one file; a CSV has no VAR; "
                        "COL counts the signals from 0 (time excluded) or names a CSV header; UNIT e.g. deg, "
                        "rad, V (a gauge in deg/rad: a link deflection angle); SCALE a factor (-1: a sign)")
    p.add_argument("--map", metavar="MAP.toml", help='the same in a file: [signals] COLUMN = "FILE:...", '
                                                      "optional rate_hz and time")
    p.add_argument("--time", metavar="FILE[:VAR][:COL]", help="where the time [s] is (default: the first "
                                                              "signal's row/column 0)")
    p.add_argument("--rate", type=float, metavar="HZ", help="the sample rate (signals without a time)")
    p.add_argument("--out", "-o", required=True, metavar="RUN_DIR", help="the run directory to write")
    p.set_defaults(func=importer.main)


def identify_check_main(argv: list[str] | None = None) -> int:
    """`python -m sim_backend.identify_check`: identify on hidden simulated rigs (sim_backend.identify_check)."""
    from . import identify_check
    p = argparse.ArgumentParser(prog="python -m sim_backend.identify_check", description=identify_check.__doc__.splitlines()[0])
    p.add_argument("--draws", type=int, default=10, help="hidden draws to check (default 10)")
    p.add_argument("--seconds", type=float, default=16.0, help="length of each excite record [s]")
    p.add_argument("--holdout-seconds", type=float, default=10.0, help="length of the held-out record [s]")
    p.add_argument("--seed", type=int, default=1, help="first draw's seed")
    p.add_argument("--bench", action="store_true", help="time identify on one record of --seconds instead")
    p.add_argument("--effects", action="store_true",
                   help="the rig effects instead: each effect on, 500 Hz / 1 kHz excite and closed-loop records")
    p.add_argument("--effect", default=",".join(identify_check.EFFECT_RANGES),
                   help="with --effects: which, comma-separated (default all: %(default)s)")
    p.add_argument("--kind", default=",".join(identify_check.RECORD_KINDS),
                   help="with --effects: which record kinds, comma-separated (default all: %(default)s)")
    a = p.parse_args(argv)
    if a.effects:
        effects, kinds = a.effect.split(","), a.kind.split(",")
        bad = [e for e in effects if e not in identify_check.EFFECT_RANGES] + \
            [k for k in kinds if k not in identify_check.RECORD_KINDS]
        if bad:
            p.error(f"unknown effect or record kind {bad[0]!r}")
        return identify_check.check_effects(a.draws, a.seconds, a.seed, effects=tuple(effects), kinds=tuple(kinds))
    if a.bench:
        return identify_check.bench(a.seconds, a.seed)
    return identify_check.check(a.draws, a.seconds, a.holdout_seconds, a.seed)
