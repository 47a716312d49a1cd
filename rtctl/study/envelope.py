"""Operating envelopes: `[[envelope]]` tables that draw N scenarios from ranges.

A grid (`[[matrix]]`) tests the corners someone thought of; an envelope spreads
N scenarios over ranges with a scrambled quasi-random sequence
(`scipy.stats.qmc`, Sobol or Halton), seeded, so the same file gives the same
scenarios on every machine (the sequence is scipy's: a scipy release that
changes its scrambling changes the draws):

    [[envelope]]
    name = "env10"                 # the scenarios are env10-000 ... env10-199
    n = 200
    seed = 20                      # the sequence's scramble
    sequence = "sobol"             # sobol | halton
    fault_free = 0.25              # draws 0, 4, 8, ... run without faults (>= 1 in every set)
    theta_d = { low = -0.8, high = 0.8, min_abs = 0.1 }
    initial_tip_m = { low = -0.088, high = 0.088 }
    mu = { low = 0.2, high = 0.4 }
    rate_hz = { choices = [500.0, 1000.0] }
    duration_s = { low = 10.0, high = 30.0 }
    # actuator faults of class (14): windows arriving at `rate` [1/s], `duration` [s] long,
    # efficiency sigma and a floating bias [N m] (one value of each per scenario, drawn)
    faults = { sigma = { low = 0.5, high = 1.0 }, bias = { low = -0.1, high = 0.1 },
               rate = { low = 0.2, high = 1.0 }, duration = { low = 0.2, high = 1.0 }, bias_decay = 0.0 }
    plant = { EI = { scale = { low = 0.9, high = 1.1 } } }   # relative to the config (true_plant)

Any value, at any depth, may be a range `{low, high}` (uniform; with
`min_abs`, a symmetric range without its middle: |x| in [min_abs, high]) or
`{choices = [...]}` (equal shares); the others are constants, and every key
of a `[[scenario]]` is allowed (`seeds`: the sensor-noise seeds each scenario is
judged on). Each range is one dimension of the sequence.
"""

from __future__ import annotations

import math
import warnings
from typing import Any, Mapping

from ..core.errors import ConfigError

SEQUENCES = ("sobol", "halton")
CONTROL_KEYS = ("name", "n", "seed", "sequence", "fault_free")
FAULT_KEYS = ("sigma", "bias", "rate", "duration", "bias_decay")
MAX_DRAWS = 100_000


def _is_dim(v: Any) -> bool:
    return isinstance(v, Mapping) and (set(v) in ({"low", "high"}, {"low", "high", "min_abs"}) or set(v) == {"choices"})


def _dims(v: Any, path: str, out: list) -> None:
    """The paths of every range/choice table in `v`, in file order."""
    if _is_dim(v):
        out.append(path)
    elif isinstance(v, Mapping):
        for k, x in v.items():
            _dims(x, f"{path}.{k}" if path else k, out)


def _check_dim(v: Mapping, where: str) -> None:
    if "choices" in v:
        if not isinstance(v["choices"], list) or not v["choices"]:
            raise ConfigError(f"{where}.choices must be a non-empty list")
        return
    lo, hi = v["low"], v["high"]
    for k, x in (("low", lo), ("high", hi)):
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            raise ConfigError(f"{where}.{k} = {x!r} is not a finite number")
    if not lo <= hi:
        raise ConfigError(f"{where}: low = {lo:g} must not exceed high = {hi:g}")
    m = v.get("min_abs")
    if m is not None and not (isinstance(m, (int, float)) and not isinstance(m, bool) and lo == -hi and 0 <= m < hi):
        raise ConfigError(f"{where}.min_abs = {m!r}: needs a symmetric range (low = -high) and 0 <= min_abs < high")


def _draw(v: Any, u: float) -> Any:
    if "choices" in v:
        c = v["choices"]
        return c[min(int(u * len(c)), len(c) - 1)]
    if v.get("min_abs"):                      # |x| in [min_abs, high], either sign, uniform
        m, hi = v["min_abs"], v["high"]
        x = -hi + u * 2.0 * (hi - m)
        return x if x < -m else x + 2.0 * m
    return v["low"] + u * (v["high"] - v["low"])


def _fill(v: Any, path: str, values: dict) -> Any:
    if _is_dim(v):
        return values[path]
    if isinstance(v, Mapping):
        return {k: _fill(x, f"{path}.{k}" if path else k, values) for k, x in v.items()}
    return v


def _int(table: Mapping, key: str, default: int | None, lo: int, hi: int, where: str) -> int:
    v = table.get(key, default)
    if v is None:
        raise ConfigError(f"missing key {where}.{key} (an integer)")
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise ConfigError(f"{where}.{key} = {v!r} is out of range; allowed: an integer in [{lo}, {hi}]")
    return v


def _fault_table(f: Mapping, seed: int, where: str) -> dict:
    """A drawn class-(14) table -> the random schedule of rtctl.actuation.faults (one sigma,
    bias and window length per scenario; the arrivals seeded per scenario)."""
    unknown = [k for k in f if k not in FAULT_KEYS]
    if unknown:
        raise ConfigError(f"{where}.faults: unknown key {unknown[0]}; allowed: {', '.join(FAULT_KEYS)}, "
                          "or faults = \"paper\" / \"none\"")
    missing = [k for k in ("sigma", "bias", "rate", "duration") if k not in f]
    if missing:
        raise ConfigError(f"missing key {where}.faults.{missing[0]} (a value or {{low, high}})")
    return {"random": {"seed": seed, "rate": f["rate"], "duration_min": f["duration"], "duration_max": f["duration"],
                       "sigma_min": f["sigma"], "sigma_max": f["sigma"], "bias_min": f["bias"],
                       "bias_max": f["bias"], "bias_decay": f.get("bias_decay", 0.0)}}


def expand(table: Mapping, defaults: Mapping, where: str) -> list[dict]:
    """The scenario tables (to be read as [[scenario]]) one [[envelope]] draws."""
    from scipy.stats import qmc
    if not isinstance(table, Mapping):
        raise ConfigError(f"{where} must be a table")
    prefix = table.get("name")
    if not isinstance(prefix, str) or not prefix:
        raise ConfigError(f"missing key {where}.name: the scenarios' prefix, e.g. \"env10\"")
    n = _int(table, "n", None, 1, MAX_DRAWS, where)
    seed = _int(table, "seed", 0, 0, 2**32 - 1, where)
    seq = table.get("sequence", "sobol")
    if seq not in SEQUENCES:
        raise ConfigError(f"{where}.sequence = {seq!r}; use one of {', '.join(SEQUENCES)}")
    ff = table.get("fault_free", 0.25)
    if isinstance(ff, bool) or not isinstance(ff, (int, float)) or not 0.0 < ff <= 1.0:
        raise ConfigError(f"{where}.fault_free = {ff!r} is out of range; allowed: > 0 and <= 1 (fault-free "
                          "runs are part of every set)")
    every = max(1, round(1.0 / ff))
    body = {**defaults, **{k: v for k, v in table.items() if k not in CONTROL_KEYS}}
    if "faults" in body and isinstance(body["faults"], Mapping) and not _is_dim(body["faults"]) \
            and set(body["faults"]) & set(FAULT_KEYS):
        class14 = body["faults"]
    else:
        class14 = None
    paths: list[str] = []
    _dims(body, "", paths)
    for p in paths:
        node: Any = body
        for part in p.split("."):
            node = node[part]
        _check_dim(node, f"{where}.{p}")
    if paths:
        eng = (qmc.Sobol(len(paths), scramble=True, seed=seed) if seq == "sobol"
               else qmc.Halton(len(paths), scramble=True, seed=seed))
        with warnings.catch_warnings():       # Sobol: n not a power of 2 only loses its balance
            warnings.simplefilter("ignore", UserWarning)
            u = eng.random(n)
    width = len(str(n - 1))
    out = []
    for i in range(n):
        values = {}
        for j, p in enumerate(paths):
            node = body
            for part in p.split("."):
                node = node[part]
            values[p] = _draw(node, float(u[i, j]))
        data = _fill(body, "", values)
        if i % every == 0:                    # fault-free: never only fault runs for the fault-free rig
            data["faults"] = "none"
        elif class14 is not None:
            data["faults"] = _fault_table(data["faults"], seed * MAX_DRAWS + i, where)
        data["name"] = f"{prefix}-{i:0{width}d}" + ("-nofault" if data.get("faults") == "none" else "")
        out.append(data)
    return out
