"""`rtctl model export CONFIG --format npz|mat|python-control --out FILE`.

Writes the linear model of a run config's rig (sim_backend.linear_model: the
FD link the simulator steps, driven by the rig's actuator) continuous or
ZOH-discretised at a rate, for MATLAB, numpy or python-control:

* npz: arrays A, B, C, D, dt and the names/units as string arrays;
* mat: the same variables for `scipy.io.loadmat` / MATLAB's `load`
  (`ss(A, B, C, D, dt)`; dt = 0 is continuous there as well);
* python-control: a Python file building `sys`, a `control.StateSpace` with
  the state, input and output names: `runpy.run_path(FILE)["sys"]` (needs the
  optional extra: `pip install 'rtctl[control]'`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import scipy.io

from rtctl.cli.commands import options
from rtctl.run.config import load_run_config
from rtctl.core.errors import ConfigError

from .commands import number
from .keys import FORMATS
from .linear_model import StateSpace, state_space
from .rig_model import base_config


def config_state_space(config: str, rate_hz: float | None = None) -> StateSpace:
    """The linear model of a run config (preset or path); ZOH at `rate_hz` if given."""
    ss = state_space(base_config(load_run_config(config).plant.factory_config()))
    return ss.discretised(rate_hz) if rate_hz else ss


def _arrays(ss: StateSpace) -> dict:
    return {"A": ss.A, "B": ss.B, "C": ss.C, "D": ss.D, "dt": np.float64(ss.dt),
            "state_names": np.array(ss.state_names), "state_units": np.array(ss.state_units),
            "input_names": np.array(ss.input_names), "input_units": np.array(ss.input_units),
            "output_names": np.array(ss.output_names), "output_units": np.array(ss.output_units)}


def _literal(a: np.ndarray) -> str:
    """A 2-D array as a nested-list literal, every float to the bit (repr round-trips)."""
    return "[" + ",\n     ".join("[" + ", ".join(repr(float(v)) for v in row) + "]" for row in a) + "]"


def control_source(ss: StateSpace) -> str:
    """A Python file that builds the model as `sys`, a control.StateSpace with its names
    (python-control's systems do not pickle: their signal maps hold lambdas)."""
    kind = "continuous" if not ss.dt else f"ZOH at {1.0 / ss.dt:g} Hz"
    units = lambda names, us: ", ".join(f"{n} [{u}]" for n, u in zip(names, us))   # noqa: E731
    return (f'"""The rig\'s linear model ({kind}), written by `rtctl model export`.\n\n'
            f"inputs: {units(ss.input_names, ss.input_units)}\n"
            f"outputs: {units(ss.output_names, ss.output_units)}\n"
            f"states: {units(ss.state_names, ss.state_units)}\n\n"
            'Load it with `sys = runpy.run_path(FILE)["sys"]` (needs python-control).\n"""\n\n'
            "import control\n\n"
            f"A = {_literal(ss.A)}\nB = {_literal(ss.B)}\nC = {_literal(ss.C)}\nD = {_literal(ss.D)}\n"
            f"dt = {ss.dt!r}\n"
            f"states = {list(ss.state_names)!r}\ninputs = {list(ss.input_names)!r}\n"
            f"outputs = {list(ss.output_names)!r}\n"
            "sys = control.ss(A, B, C, D, dt, states=states, inputs=inputs, outputs=outputs)\n")


def write(ss: StateSpace, fmt: str, out: Path) -> Path:
    """Write the model in `fmt` (FORMATS) to `out`."""
    if fmt == "npz":
        with open(out, "wb") as f:          # savez would append .npz to another suffix
            np.savez(f, **_arrays(ss))
    elif fmt == "mat":
        scipy.io.savemat(out, _arrays(ss))
    else:
        out.write_text(control_source(ss), encoding="utf-8")
    return out


def cmd_export(args) -> int:
    options.take_old_config(args, "model export")
    if args.config is None:
        raise ConfigError("model export needs the run config: --config FILE|PRESET, e.g. --config rotflex")
    if args.format not in FORMATS:
        raise ConfigError(f"--format {args.format!r} is not allowed; use {', '.join(FORMATS)}")
    rate = None if args.continuous else number("--rate", args.rate, float, 0.0, lo_open=True)
    if rate is None and not args.continuous:
        rate = float(load_run_config(args.config).run.rate_hz)
    out = Path(args.out)
    if out.is_dir() or not out.parent.is_dir():
        raise ConfigError(f"--out {str(out)!r} must be a file in an existing directory")
    ss = config_state_space(args.config, rate)
    try:
        write(ss, args.format, out)
    except OSError as e:
        raise ConfigError(f"cannot write --out {str(out)!r}: {e.strerror}") from None
    kind = "continuous" if not ss.dt else f"ZOH at {1.0 / ss.dt:g} Hz"
    print(f"rtctl model export: {args.config} -> {out} ({args.format}, {kind}; {ss.A.shape[0]} states, "
          f"input {ss.input_names[0]} [{ss.input_units[0]}], outputs "
          + ", ".join(f"{n} [{u}]" for n, u in zip(ss.output_names, ss.output_units)) + ")")
    return 0
