"""Build the actuator path from configuration: hysteresis, then faults.

    path = build_actuator_path(BoucWenParams(), "paper")
    tau = path.apply(v, t, dt)        # sigma(t) * H(v) + bias(t)   (5), (14)

Fault specs (`parse_fault_spec`):
    "none" | ""                   no faults
    "paper"                       the paper's schedule (42)
    "path/to/faults.toml"         a file of [[window]] tables
                                  (start, end, sigma, bias, bias_decay)
    "random:seed=1,rate=0.5,duration=0.2..1,sigma=0.3..0.9,bias=-0.1..0.1,decay=0.2,start=0"
                                  a seeded random schedule (keys of RandomFaultSpec;
                                  `duration`, `sigma`, `bias` take lo..hi or one value,
                                  `decay` is bias_decay)
`fault_schedule_from` also takes the parsed TOML forms scenario files use: a
list of window tables, or a table {random = {...}} / {window = [...]}.
"""

from __future__ import annotations

import os
import tomllib
from typing import Any, Mapping

from ..core.registry import FAULTS
from ..core.errors import ConfigError
from ..core.schema import from_mapping
from .base import ActuatorPath
from .faults import (FaultSchedule, FaultWindow, FaultWrapper, RandomFaultSpec, RandomSchedule,
                     WindowSchedule)
from .hysteresis import BoucWenParams, HysteresisWrapper

_RANGE_KEYS = {"duration": ("duration_min", "duration_max"), "sigma": ("sigma_min", "sigma_max"),
               "bias": ("bias_min", "bias_max")}
_ALIASES = {"decay": "bias_decay"}
SPEC_HELP = ("use none, paper, a TOML file of [[window]] tables, or "
             "random:seed=N,rate=R,duration=LO..HI,sigma=LO..HI,bias=LO..HI,decay=D")


def build_actuator_path(hysteresis: BoucWenParams | None,
                        faults: str | FaultSchedule | Any | None) -> ActuatorPath:
    """Identity path, wrapped by Bouc–Wen (if given), wrapped by faults (if any)."""
    path: ActuatorPath = ActuatorPath()
    if hysteresis is not None:
        path = HysteresisWrapper(path, hysteresis)
    schedule = faults if isinstance(faults, FaultSchedule) else fault_schedule_from(faults)
    if schedule is not None:
        path = FaultWrapper(path, schedule)
    return path


def find_wrapper(path: ActuatorPath, cls: type):
    """The first wrapper of type `cls` in the chain (outermost first), or None."""
    p = path
    while True:
        if isinstance(p, cls):
            return p
        inner = getattr(p, "inner", None)
        if inner is None:
            return None
        p = inner


def fault_schedule_from(obj: Any, where: str = "actuator.faults") -> FaultSchedule | None:
    """A schedule from a spec string, a list of window tables, or a table."""
    if obj is None:
        return None
    if isinstance(obj, FaultSchedule):
        return obj
    if isinstance(obj, str):
        return parse_fault_spec(obj, where)
    if isinstance(obj, (list, tuple)):
        return _windows(obj, where)
    if isinstance(obj, Mapping):
        keys = set(obj)
        if keys == {"window"}:
            return _windows(obj["window"], f"{where}.window")
        if keys == {"random"}:
            return RandomSchedule(from_mapping(RandomFaultSpec, obj["random"], where=f"{where}.random"))
        raise ConfigError(f"{where} table must have exactly one key, window or random (got "
                          f"{', '.join(sorted(keys)) or 'none'}); {SPEC_HELP}")
    raise ConfigError(f"{where} = {obj!r} has the wrong type; {SPEC_HELP}")


def parse_fault_spec(spec: str, where: str = "actuator.faults") -> FaultSchedule | None:
    s = spec.strip()
    if s.lower() in ("", "none", "off"):
        return None
    if s.lower() in FAULTS:                      # a named schedule: "paper" (42)
        return FAULTS.load(s.lower())()
    if s.lower() == "random" or s.lower().startswith("random:"):
        return RandomSchedule(_parse_random(s, where))
    if s.lower().endswith(".toml") or os.path.sep in s or "/" in s:
        return _windows_file(s, where)
    raise ConfigError(f"{where} = {spec!r} is not a fault spec; {SPEC_HELP}")


def _parse_random(s: str, where: str) -> RandomFaultSpec:
    body = s[len("random:"):].strip()
    data: dict[str, Any] = {}
    for item in filter(None, (x.strip() for x in body.split(","))):
        if "=" not in item:
            raise ConfigError(f"{where}: {item!r} is not key=value; {SPEC_HELP}")
        key, val = (x.strip() for x in item.split("=", 1))
        key = _ALIASES.get(key, key)
        if key in _RANGE_KEYS:
            lo_s, _, hi_s = val.partition("..")
            lo_k, hi_k = _RANGE_KEYS[key]
            data[lo_k] = _number(f"{where}.random.{key}", lo_s)
            data[hi_k] = _number(f"{where}.random.{key}", hi_s) if hi_s else data[lo_k]
        elif key == "seed":
            try:
                data[key] = int(val)
            except ValueError:
                raise ConfigError(f"{where}.random.seed = {val!r} must be an integer >= 0") from None
        else:
            data[key] = _number(f"{where}.random.{key}", val)
    try:
        return from_mapping(RandomFaultSpec, data, where=f"{where}.random")
    except ConfigError as e:  # unknown keys: list the short spellings too
        if "unknown key" in str(e):
            raise ConfigError(f"{e} (short forms: duration, sigma, bias as lo..hi; decay)") from None
        raise


def _number(key: str, text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise ConfigError(f"{key} = {text!r} is not a number") from None


def _windows(tables: Any, where: str) -> WindowSchedule:
    if not isinstance(tables, (list, tuple)):
        raise ConfigError(f"{where} must be a list of window tables (start, end, sigma, bias, bias_decay)")
    windows = []
    for i, tbl in enumerate(tables):
        key = f"{where}[{i}]"
        try:
            windows.append(from_mapping(FaultWindow, tbl, where=key))
        except ConfigError as e:        # a key error names the path already; a bad window does not
            raise ConfigError(str(e) if key in str(e) else f"{key}: {e}") from None
    try:
        return WindowSchedule(windows)
    except ConfigError as e:            # order/overlap: say which list it is
        raise ConfigError(f"{where}: {e}") from None


def _windows_file(path: str, where: str) -> WindowSchedule:
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{where}: fault file {path!r} not found; {SPEC_HELP}") from None
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise ConfigError(f"{where}: cannot read fault file {path!r}: {e}") from None
    unknown = [k for k in data if k != "window"]
    if unknown or "window" not in data:
        raise ConfigError(f"{path}: expected only [[window]] tables (start, end, sigma, bias, bias_decay)"
                          + (f", found {unknown[0]!r}" if unknown else ", found none"))
    return _windows(data["window"], f"{path}: window")
