"""The run record: `runs/<timestamp>/ticks.parquet` + `summary.json`.

`ticks.parquet` holds every column of `rtctl.record.COLUMNS` for every tick
that ran (float64, one row per tick).  `summary.json` carries what scripts
read: stop_reason, ticks, final_command_nm, timing, metrics, config, versions.
Both are written on every exit path — completed, tripped, signalled or
crashed — with whatever rows exist; files are written to a temporary name and
renamed so a reader never sees half a file.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import platform
import sys
from pathlib import Path

import numpy as np

from .record import COLUMNS


def new_run_dir(root: str | os.PathLike) -> Path:
    """runs/<UTC timestamp>/ (suffixed -2, -3 … if it exists)."""
    stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%d-%H%M%S")
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    d = root / stamp
    n = 2
    while True:
        try:
            d.mkdir()
            return d
        except FileExistsError:
            d = root / f"{stamp}-{n}"
            n += 1


def versions() -> dict:
    out = {"python": sys.version.split()[0], "platform": platform.platform()}
    from . import __version__
    out["rtctl"] = __version__
    for mod in ("numpy", "scipy", "pyarrow", "rerun"):
        m = sys.modules.get(mod)
        if m is None:
            try:
                m = __import__(mod)
            except ImportError:
                continue
        out[mod] = getattr(m, "__version__", "?")
    from . import jit
    out["kernels"] = jit.describe()
    return out


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        f = float(x)
        return f if math.isfinite(f) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, (str, int, bool)) or x is None:
        return x
    return str(x)


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".part")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_ticks(run_dir: Path, rows: np.ndarray) -> Path:
    import pyarrow as pa
    import pyarrow.parquet as pq

    rows = np.asarray(rows, float)
    table = pa.table({name: pa.array(np.ascontiguousarray(rows[:, j])) for j, name in enumerate(COLUMNS)})
    path = Path(run_dir) / "ticks.parquet"
    tmp = path.with_name(path.name + ".part")
    pq.write_table(table, tmp)
    os.replace(tmp, path)
    return path


def write_summary(run_dir: Path, summary: dict) -> Path:
    path = Path(run_dir) / "summary.json"
    _atomic_write_bytes(path, (json.dumps(_jsonable(summary), indent=2) + "\n").encode("utf-8"))
    return path


def read_ticks(path: str | os.PathLike) -> dict:
    """ticks.parquet → {column: numpy array} (for tests, studies, reports)."""
    import pyarrow.parquet as pq

    p = Path(path)
    if p.is_dir():
        p = p / "ticks.parquet"
    t = pq.read_table(p)
    return {name: t.column(name).to_numpy() for name in t.column_names}
