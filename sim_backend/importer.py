"""`rtctl import`: a log written by another tool → an rtctl run directory.

    rtctl import --signal COLUMN=FILE[:VAR][:COL][:UNIT][:SCALE] ... --out RUN_DIR
                 [--map MAP.toml] [--time FILE[:VAR][:COL]] [--rate HZ]

Reads CSV (delimiter sniffed, `%` or `#` comment lines, an optional header
row) and MATLAB .mat files (`scipy.io.loadmat`): a QUARC *To File* matrix
[n_signals + 1, n] with time in row 0, a *To Workspace* array [n, k] (time in
column 0) in either orientation, or a *To Workspace* struct with `time` and
`signals.values`.  Each `--signal` maps one column of one file to an rtctl
record column (`theta_meas`, `strain_v`, `volts`, `tau_applied`,
`theta_d`), converted to SI by its UNIT and multiplied by SCALE (a sign, a
gain).  The time comes from row/column 0 of the first signal's matrix (or
`--time`), checked uniform; or `--rate` for signals without one.

Writes `ticks.parquet` through the recorder (`rtctl.run.recorder.write_ticks`:
the record's own columns, units as field metadata, the unmapped ones NaN)
and `summary.json` with the rate and an `import` section saying where each
column came from and in which unit; a gauge given as an angle (`strain_v` in
`deg`/`rad`: a link deflection angle) is recorded in rad and identify fits
its gain in rad per 1/m of root curvature (docs/identify.md).

Every bad input is one `ImportError_` line (missing file or variable, ragged
columns, non-uniform time, unknown unit).
"""

from __future__ import annotations

import csv
import io
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rtctl.core.errors import RtctlError

COLUMNS = ("theta_meas", "strain_v", "volts", "tau_applied", "theta_d")
# unit -> (factor to SI, SI unit)
UNITS = {
    "theta_meas": {"rad": 1.0, "deg": math.pi / 180.0, "mrad": 1e-3},
    "theta_d": {"rad": 1.0, "deg": math.pi / 180.0, "mrad": 1e-3},
    "volts": {"V": 1.0, "mV": 1e-3},
    "tau_applied": {"Nm": 1.0, "N m": 1.0, "mNm": 1e-3},
    "strain_v": {"V": 1.0, "mV": 1e-3, "rad": 1.0, "deg": math.pi / 180.0},
}
SI = {"theta_meas": "rad", "theta_d": "rad", "volts": "V", "tau_applied": "N m"}
ANGLE_UNITS = ("rad", "deg")          # a gauge calibrated to a link deflection angle
UNIFORM_TOL = 0.01                    # a sample period may differ from the median by 1 %
_FILE = re.compile(r"^(.+?\.(?:mat|csv|txt|tsv|dat))(?::(.*))?$", re.IGNORECASE)


class ImportError_(RtctlError):
    """A log that cannot be imported as it is (one line)."""


@dataclass
class SignalSpec:
    column: str                 # the rtctl record column
    file: Path
    var: str | None = None      # .mat variable (None: the only one)
    col: str | None = None      # index into the signals (or a CSV header name); None: the first signal
    unit: str | None = None
    scale: float = 1.0


def parse_signal(text: str, root: Path | None = None) -> SignalSpec:
    """`COLUMN=FILE[:VAR][:COL][:UNIT][:SCALE]` (a CSV has no VAR:
    `COLUMN=FILE[:COL][:UNIT][:SCALE]`); empty fields take their defaults."""
    if "=" not in text:
        raise ImportError_(f"--signal {text!r}: expected COLUMN=FILE[:VAR][:COL][:UNIT][:SCALE]")
    column, rest = (s.strip() for s in text.split("=", 1))
    if column not in COLUMNS:
        raise ImportError_(f"--signal {text!r}: unknown record column {column!r}; use one of {', '.join(COLUMNS)}")
    m = _FILE.match(rest)
    if not m:
        raise ImportError_(f"--signal {text!r}: FILE must end in .mat, .csv, .txt, .tsv or .dat")
    path = Path(m.group(1))
    if root is not None and not path.is_absolute():
        path = root / path
    fields = (m.group(2) or "").split(":") if m.group(2) is not None else []
    is_mat = path.suffix.lower() == ".mat"
    names = ["var", "col", "unit", "scale"] if is_mat else ["col", "unit", "scale"]
    if len(fields) > len(names):
        raise ImportError_(f"--signal {text!r}: too many ':' fields for a {path.suffix} file "
                           f"({':'.join(n.upper() for n in names)})")
    got = {n: (f.strip() or None) for n, f in zip(names, fields)}
    unit = got.get("unit")
    if unit is not None and unit not in UNITS[column]:
        raise ImportError_(f"--signal {text!r}: unknown unit {unit!r} for {column}; use one of "
                           f"{', '.join(UNITS[column])}")
    try:
        scale = float(got["scale"]) if got.get("scale") else 1.0
    except ValueError:
        raise ImportError_(f"--signal {text!r}: SCALE {got['scale']!r} is not a number") from None
    if not math.isfinite(scale) or scale == 0.0:
        raise ImportError_(f"--signal {text!r}: SCALE must be a finite non-zero number")
    return SignalSpec(column, path, got.get("var"), got.get("col"), unit, scale)


# -- reading files -------------------------------------------------------------------
@dataclass
class Table:
    """One file's (or variable's) samples: time (None if it has none) and signals [n, k]."""
    time: np.ndarray | None
    values: np.ndarray
    names: list[str]
    where: str


def read_csv(path: Path) -> Table:
    """A CSV/TSV log: `%`/`#` comment lines skipped, delimiter sniffed, an
    optional header row; column 0 is time when its header says so (t, time) or
    when the file has no header."""
    try:
        text = path.read_text("utf-8", errors="replace")
    except OSError as e:
        raise ImportError_(f"{path}: cannot read ({e.strerror or e})") from None
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith(("%", "#"))]
    if len(lines) < 2:
        raise ImportError_(f"{path}: no data rows (after comment lines)")
    try:
        dialect = csv.Sniffer().sniff("\n".join(lines[:20]), delimiters=",;\t ")
        delim = dialect.delimiter
    except csv.Error:
        delim = ","
    rows = list(csv.reader(io.StringIO("\n".join(lines)), delimiter=delim, skipinitialspace=True))
    rows = [[c for c in r if c != ""] if delim == " " else r for r in rows]
    header = None
    try:
        [float(c) for c in rows[0]]
    except ValueError:
        header, rows = [c.strip() for c in rows[0]], rows[1:]
    width = len(header) if header else len(rows[0])
    for i, r in enumerate(rows):
        if len(r) != width:
            raise ImportError_(f"{path}: ragged columns: data row {i + 1} has {len(r)} field(s), "
                               f"the {'header' if header else 'first row'} {width}")
    try:
        data = np.array([[float(c) for c in r] for r in rows], dtype=float)
    except ValueError as e:
        raise ImportError_(f"{path}: a field is not a number ({e})") from None
    names = header or [str(j) for j in range(width)]
    has_time = header is None or names[0].lower() in ("t", "time", "time_s", "t_s", "time [s]", "t [s]")
    if has_time and width >= 2:
        return Table(data[:, 0], data[:, 1:], names[1:], str(path))
    return Table(None, data, names, str(path))


def _mat_table(value, where: str) -> Table:
    """A .mat variable → Table: a struct with time + signals.values, or a
    matrix whose short side holds time + signals (QUARC To File: [k + 1, n];
    To Workspace: [n, k + 1]), or a vector (no time)."""
    if hasattr(value, "_fieldnames") or (isinstance(value, np.ndarray) and value.dtype.names):
        get = (lambda o, k: getattr(o, k)) if hasattr(value, "_fieldnames") else (lambda o, k: o[k].item())
        fields = value._fieldnames if hasattr(value, "_fieldnames") else value.dtype.names
        if "signals" not in fields:
            raise ImportError_(f"{where}: a struct without a signals field (fields {', '.join(fields)})")
        sig = get(value, "signals")
        if isinstance(sig, np.ndarray) and sig.dtype == object:
            sig = sig.flat[0]
        vals = np.atleast_2d(np.asarray(get(sig, "values"), dtype=float))
        if vals.shape[0] == 1 and vals.shape[1] > 1:
            vals = vals.T
        t = np.asarray(get(value, "time"), dtype=float).ravel() if "time" in fields else None
        if t is not None and t.size == 0:
            t = None
        return Table(t, vals, [str(j) for j in range(vals.shape[1])], where)
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ImportError_(f"{where}: not a numeric matrix or a To Workspace struct") from None
    if a.ndim == 1 or 1 in a.shape:
        return Table(None, a.reshape(-1, 1), ["0"], where)
    if a.ndim != 2:
        raise ImportError_(f"{where}: a {a.ndim}-D array; expected [n, k] or [k, n]")
    if a.shape[0] < a.shape[1]:         # QUARC To File: one row per signal, time in row 0
        a = a.T
    return Table(a[:, 0], a[:, 1:], [str(j) for j in range(a.shape[1] - 1)], where)


def read_mat(path: Path, var: str | None) -> Table:
    from scipy.io import loadmat

    try:
        data = loadmat(str(path), squeeze_me=True, struct_as_record=False)
    except FileNotFoundError:
        raise ImportError_(f"{path}: no such file") from None
    except (OSError, ValueError, TypeError, NotImplementedError) as e:
        raise ImportError_(f"{path}: not a MATLAB .mat file scipy can read ({str(e).splitlines()[0][:120]}); "
                           "save it with -v7 (not -v7.3)") from None
    names = [k for k in data if not k.startswith("__")]
    if var is None:
        if len(names) != 1:
            raise ImportError_(f"{path} holds {len(names)} variables ({', '.join(names) or 'none'}): name one "
                               "(FILE:VAR)")
        var = names[0]
    if var not in data:
        raise ImportError_(f"{path}: no variable {var!r} (it has {', '.join(names) or 'none'})")
    return _mat_table(data[var], f"{path}:{var}")


def read_table(path: Path, var: str | None, cache: dict) -> Table:
    key = (str(path), var)
    if key not in cache:
        if not path.exists():
            raise ImportError_(f"{path}: no such file")
        cache[key] = read_mat(path, var) if path.suffix.lower() == ".mat" else read_csv(path)
    return cache[key]


def pick(table: Table, col: str | None) -> np.ndarray:
    """One signal of a table: by index among the signals (0 = the first after
    time) or, in a CSV with a header, by name."""
    if col is None:
        j = 0
    elif col in table.names and not col.isdigit():
        j = table.names.index(col)
    else:
        try:
            j = int(col)
        except ValueError:
            raise ImportError_(f"{table.where}: no column {col!r} (it has {', '.join(table.names)})") from None
    if not 0 <= j < table.values.shape[1]:
        raise ImportError_(f"{table.where}: signal {j} out of range: it has {table.values.shape[1]} signal(s) "
                           "besides time (COL counts from 0, time excluded)")
    return table.values[:, j]


def sample_rate(t: np.ndarray, where: str) -> float:
    """The rate of a time vector [s], checked uniform (one line if not)."""
    if len(t) < 3:
        raise ImportError_(f"{where}: too few samples ({len(t)})")
    if not np.isfinite(t).all():
        raise ImportError_(f"{where}: time has NaN samples")
    dt = np.diff(t)
    med = float(np.median(dt))
    if not med > 0:
        raise ImportError_(f"{where}: time does not advance")
    bad = np.flatnonzero(np.abs(dt - med) > UNIFORM_TOL * med)
    if len(bad):
        i = int(bad[0])
        raise ImportError_(f"{where}: non-uniform time: step {i} is {dt[i]:.6g} s, the median {med:.6g} s "
                           f"({len(bad)} step(s) off by more than {UNIFORM_TOL:.0%}); resample it or give --rate")
    return 1.0 / med


# -- the run directory -----------------------------------------------------------------
def import_log(specs: list[SignalSpec], out: Path, *, time_spec: tuple[Path, str | None, str | None] | None = None,
               rate_hz: float | None = None) -> dict:
    """Read the signals, convert them, write `out`/ticks.parquet + summary.json.

    Args:
        specs: one per record column.
        out: the run directory to write (must not hold a ticks.parquet).
        time_spec: (file, var, col) of the time vector (default: the first signal's table).
        rate_hz: the sample rate when the signals carry no time (or to override it).
    Returns:
        The summary written."""
    from rtctl.run.record import COLUMNS as RECORD_COLUMNS
    from rtctl.run.recorder import write_summary, write_ticks

    seen = [s.column for s in specs]
    for c in set(seen):
        if seen.count(c) > 1:
            raise ImportError_(f"--signal {c} given {seen.count(c)} times")
    if "theta_meas" not in seen:
        raise ImportError_("no --signal theta_meas=...: identification needs the hub angle")
    if ("volts" in seen) == ("tau_applied" in seen):
        raise ImportError_("give exactly one applied command: --signal volts=... (a motor) or "
                           "--signal tau_applied=... (a torque source)")
    cache: dict = {}
    data, n = {}, None
    for s in specs:
        x = pick(read_table(s.file, s.var, cache), s.col)
        if n is not None and len(x) != n:
            raise ImportError_(f"{s.file}: {s.column} has {len(x)} samples, {specs[0].column} {n}: the "
                               "signals must be sampled together")
        n = len(x)
        if not np.isfinite(x).all():
            i = int(np.flatnonzero(~np.isfinite(x))[0])
            raise ImportError_(f"{s.file}: {s.column} has a NaN/inf sample (sample {i})")
        data[s.column] = x * UNITS[s.column].get(s.unit or next(iter(UNITS[s.column])), 1.0) * s.scale
    if time_spec is not None:
        f, var, col = time_spec
        tab = read_table(f, var, cache)
        t = tab.time if col is None and tab.time is not None else pick(tab, col)
        where = tab.where
    else:
        tab = read_table(specs[0].file, specs[0].var, cache)
        t, where = tab.time, tab.where
    if t is not None and len(t) != n:
        raise ImportError_(f"{where}: time has {len(t)} samples, the signals {n}")
    if t is None:
        if rate_hz is None:
            raise ImportError_(f"{where} carries no time: give --rate HZ or --time FILE[:VAR][:COL]")
        t = np.arange(n) / rate_hz
    rate = float(rate_hz) if rate_hz is not None else sample_rate(t, where)
    if rate_hz is None and abs(rate - round(rate)) < 1e-6 * rate:
        rate = float(round(rate))           # 499.99999999999955 from float time steps: the clock's 500
    if not (math.isfinite(rate) and rate > 0):
        raise ImportError_(f"--rate {rate_hz}: must be a positive number")
    if rate_hz is not None:
        t = t[0] + np.arange(n) / rate
    out = Path(out)
    if (out / "ticks.parquet").exists():
        raise ImportError_(f"{out} already holds a ticks.parquet; choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    rows = np.full((n, len(RECORD_COLUMNS)), np.nan)
    idx = {c: j for j, c in enumerate(RECORD_COLUMNS)}
    rows[:, idx["tick"]] = np.arange(n)
    rows[:, idx["t"]] = t - t[0]
    rows[:, idx["theta"]] = data["theta_meas"]          # no estimator: the estimate is the sensor
    for c, x in data.items():
        rows[:, idx[c]] = x
    write_ticks(out, rows)
    strain_unit = next((s.unit for s in specs if s.column == "strain_v"), None)
    units = {s.column: (("rad" if s.unit in ANGLE_UNITS else "V") if s.column == "strain_v" else SI[s.column])
             for s in specs}
    summary = {
        "finished": True, "stop_reason": "imported", "ticks": n,
        "config": {"run": {"rate_hz": rate, "duration_s": n / rate}, "estimator": {"state": "filters"}},
        "import": {
            "signals": {s.column: {"file": str(s.file), "var": s.var, "col": s.col, "unit": s.unit,
                                   "scale": s.scale} for s in specs},
            "units": units,
            "strain_is_angle": strain_unit in ANGLE_UNITS,
            "t0_s": float(t[0]),
        },
    }
    write_summary(out, summary)
    return summary


def load_map(path: Path) -> tuple[list[SignalSpec], dict]:
    """MAP.toml: `[signals] COLUMN = "FILE[:VAR][:COL][:UNIT][:SCALE]"`, optional
    `rate_hz` and `time = "FILE[:VAR][:COL]"`; files relative to the map."""
    import tomllib

    try:
        data = tomllib.loads(path.read_text("utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise ImportError_(f"--map {path}: {e}") from None
    sig = data.get("signals")
    if not isinstance(sig, dict) or not sig:
        raise ImportError_(f"--map {path}: needs a [signals] table (COLUMN = \"FILE:...\")")
    specs = [parse_signal(f"{k}={v}", path.parent) for k, v in sig.items()]
    return specs, {"rate_hz": data.get("rate_hz"), "time": data.get("time")}


def parse_time(text: str, root: Path | None = None) -> tuple[Path, str | None, str | None]:
    s = parse_signal(f"theta_meas={text}", root)
    return s.file, s.var, s.col


def main(args) -> int:
    specs, extra = ([], {})
    if args.map:
        specs, extra = load_map(Path(args.map))
    specs += [parse_signal(s) for s in args.signal]
    if not specs:
        raise ImportError_("nothing to import: give --signal COLUMN=FILE... (or --map MAP.toml)")
    time_text = args.time or extra.get("time")
    rate = args.rate if args.rate is not None else extra.get("rate_hz")
    summary = import_log(specs, Path(args.out),
                         time_spec=parse_time(time_text, Path(args.map).parent if args.map and not args.time
                                              else None) if time_text else None,
                         rate_hz=float(rate) if rate is not None else None)
    imp = summary["import"]
    print(f"rtctl import: {summary['ticks']} samples at {summary['config']['run']['rate_hz']:.6g} Hz "
          f"({summary['config']['run']['duration_s']:.3f} s) -> {args.out}; "
          + ", ".join(f"{c} [{u}]" for c, u in imp["units"].items())
          + ("; strain_v is a link deflection angle: identify fits its gain in rad per 1/m" if imp["strain_is_angle"]
             else ""))
    return 0
