"""The run record: `runs/<timestamp>/ticks.parquet` + `summary.json`, streamed.

`ticks.parquet` holds every column of the run's row layout (what its blocks
declare, rtctl.run.record.record_layout) for every tick that ran (float64, one row per tick, the unit of each column in its field
metadata under b"unit"). `summary.json` carries what scripts read:
stop_reason, finished, ticks, final_command_nm, timing, metrics, config,
versions.

The record is written *while the loop runs*, never by the control thread:

* the loop packs each row into a bounded `RowBuffer` (a ring of a few
  seconds of rows: memory does not grow with the run length) and publishes
  how many rows exist;
* a `RecordWriter` thread wakes every `FLUSH_S` (1 s), or when the ring is
  half full, and writes the new rows as one complete Parquet file
  `ticks.parts/part-NNNNNN.parquet` (write to `.part`, then rename), every
  `PARTS_PER_SEGMENT` parts merged into one `seg-NNNNN.parquet` (one row
  group per part); after each flush it rewrites `summary.json` atomically
  (write + fsync + rename) with `"finished": false`;
* at the end `finish()` merges the segments and parts into the single
  `ticks.parquet` and writes the final summary (`"finished": true`).

So a SIGKILL, an OOM kill or a power loss loses at most the last ~1 s of
rows: `ticks.parts/` stays readable (`read_ticks(run_dir)` reads it, as does
`pyarrow.parquet.read_table(run_dir / "ticks.parts")`), and summary.json
says the run did not finish. A write error (disk full, I/O error) calls
`on_failure(message)`: the runner turns it into the safety trip
`record_failed` (a safe stop), the rows already on disk stay readable.
`prepare_run_dir` checks the directory before the plant opens.
"""

from __future__ import annotations

import datetime as _dt
import functools
import json
import math
import os
import platform
import shutil
import sys
import threading
from pathlib import Path

import numpy as np

from ..core.errors import ConfigError
from ..core.signals import RowLayout
from .record import COLUMNS, UNITS
from ..loop.row_buffer import RowBuffer

FLUSH_S = 1.0                 # rows reach the disk at least this often
PARTS_PER_SEGMENT = 64        # then merged, so a day-long run keeps a few thousand files at most
PARTS_DIR = "ticks.parts"
TICKS_NAME = "ticks.parquet"
SUMMARY_NAME = "summary.json"
# Measured at 1 kHz (docs/loop.md): ticks.parquet ~14 MB/min, telemetry.rrd ~21 MB/min.
BYTES_PER_TICK = {"ticks": 240, "telemetry": 360}
MIN_FREE_S = 60.0             # refuse a run unless the disk holds this much record (or all of it)
# Parquet encodings. No dictionary: float signals rarely repeat, and building the
# dictionary before falling back to plain was most of the writer's time (60 s of
# rows: 0.33 s with it, 0.06 s without) and gave a larger file (16.3 vs 13.2 MB).
# The parts are scratch files read once by the merge: uncompressed (3x faster to read).
FINAL_PARQUET = {"use_dictionary": False, "compression": "snappy"}
PART_PARQUET = {"use_dictionary": False, "compression": "none"}


# -- before the plant opens ----------------------------------------------------------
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


def estimate_bytes(n_ticks: int, telemetry: bool) -> int:
    per = BYTES_PER_TICK["ticks"] + (BYTES_PER_TICK["telemetry"] if telemetry else 0)
    return int(n_ticks * per)


def prepare_run_dir(root: str | os.PathLike, *, n_ticks: int, rate_hz: float,
                    telemetry: bool) -> tuple[Path, str]:
    """Create runs/<stamp>/ under `root` and prove it writable (a probe file
    written, fsynced, removed) with room for the record, before anything is
    switched on. Returns (run_dir, note); note is "" or a one-line warning that
    the disk cannot hold the whole run. Raises ConfigError naming the
    directory and the fix."""
    root = Path(root)
    fix = "choose a writable directory with --out DIR (or [run] record_dir)"
    try:
        d = new_run_dir(root)
    except (NotADirectoryError, FileExistsError):
        raise ConfigError(f"record directory {root} is a file, not a directory; {fix}") from None
    except OSError as e:
        raise ConfigError(f"record directory {root} cannot be created ({e.strerror or e}); {fix}") from None
    probe = d / ".write-probe"
    try:
        with open(probe, "wb") as f:
            f.write(b"\0" * 4096)
            f.flush()
            os.fsync(f.fileno())
        probe.unlink()
    except OSError as e:
        _remove_quietly(probe)
        _rmdir_quietly(d)
        raise ConfigError(f"record directory {root} is not writable ({e.strerror or e}); {fix}") from None
    need = estimate_bytes(n_ticks, telemetry)
    free = shutil.disk_usage(d).free
    floor = min(need, estimate_bytes(int(MIN_FREE_S * rate_hz), telemetry))
    mb = lambda b: f"{b / 1e6:.0f} MB" if b >= 1e6 else f"{b / 1e3:.0f} kB"   # noqa: E731
    if free < floor:
        _rmdir_quietly(d)
        raise ConfigError(f"record directory {root} has {mb(free)} free, the run needs ~{mb(need)} "
                          f"(at least {mb(floor)} to start); free space there or {fix}")
    note = ""
    if free < need:
        note = (f"the record needs ~{mb(need)} and {root} has {mb(free)} free: the run stops safely "
                "(record_failed) if the disk fills")
    return d, note


def _remove_quietly(p: Path) -> None:
    try:
        p.unlink()
    except OSError:
        pass


def _rmdir_quietly(p: Path) -> None:
    try:
        p.rmdir()
    except OSError:
        pass


# -- files -----------------------------------------------------------------------------
@functools.cache
# -- the loop's buffer ---------------------------------------------------------------
def _installed_version(dist: str) -> str | None:
    """A distribution's version from the package metadata (None: not installed),
    never by importing: importing rerun here would start its runtime threads and
    allocator inside the (memory-locked) loop process. Once per process: the
    lookup costs ~0.4 ms, and a study writes a summary per run."""
    from importlib import metadata
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def versions() -> dict:
    out = {"python": sys.version.split()[0], "platform": platform.platform()}
    from .. import __version__
    out["rtctl"] = __version__
    for mod, dist in (("numpy", "numpy"), ("scipy", "scipy"), ("pyarrow", "pyarrow"), ("rerun", "rerun-sdk")):
        m = sys.modules.get(mod)
        v = getattr(m, "__version__", "?") if m is not None else _installed_version(dist)
        if v is not None:
            out[mod] = v
    from ..core import jit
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
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError:
        _remove_quietly(tmp)
        raise


def ticks_schema(layout: RowLayout | None = None):
    """The Parquet schema of a layout's rows (default: rtctl.run.record.COLUMNS):
    float64 columns, each with its unit as field metadata b"unit"."""
    import pyarrow as pa

    names, units = (COLUMNS, UNITS) if layout is None else (layout.names, layout.units)
    return pa.schema([pa.field(name, pa.float64(), metadata={"unit": units[name]}) for name in names])


def _table(rows: np.ndarray, schema):
    import pyarrow as pa

    rows = np.asarray(rows, float)
    return pa.Table.from_arrays([pa.array(np.ascontiguousarray(rows[:, j])) for j in range(len(schema))],
                                schema=schema)


def write_ticks(run_dir: Path, rows: np.ndarray, layout: RowLayout | None = None) -> Path:
    """All rows at once (programmatic use; `rtctl run` streams, RecordWriter)."""
    import pyarrow.parquet as pq

    path = Path(run_dir) / TICKS_NAME
    tmp = path.with_name(path.name + ".part")
    pq.write_table(_table(rows, ticks_schema(layout)), tmp, **FINAL_PARQUET)
    os.replace(tmp, path)
    return path


def write_summary(run_dir: Path, summary: dict, compact: bool = False) -> Path:
    """summary.json, atomically. `compact`: one line, for the progress updates
    the writer thread makes while the loop runs with the garbage collector off:
    json's indenting encoder is pure Python with self-referencing closures (33
    cyclic objects a call, never freed without the collector: measured 3.4 MiB
    over 20 minutes); the compact one is the C encoder, no cycles."""
    path = Path(run_dir) / SUMMARY_NAME
    text = json.dumps(_jsonable(summary), indent=None if compact else 2)
    _atomic_write_bytes(path, (text + "\n").encode("utf-8"))
    return path


def _parquet_files(parts_dir: Path) -> list[Path]:
    """Segments then parts, in row order (the names sort by sequence)."""
    if not parts_dir.is_dir():
        return []
    segs = sorted(parts_dir.glob("seg-*.parquet"))
    parts = sorted(parts_dir.glob("part-*.parquet"))
    return segs + parts


def _merge(files: list[Path], out: Path, schema, options: dict = FINAL_PARQUET) -> None:
    """Concatenate parquet files into `out` (atomically), one row group per
    input row group: memory is one row group, never the whole run."""
    import pyarrow.parquet as pq

    tmp = out.with_name(out.name + ".part")
    try:
        with pq.ParquetWriter(tmp, schema, **options) as w:
            for f in files:
                pf = pq.ParquetFile(f)
                for g in range(pf.num_row_groups):
                    w.write_table(pf.read_row_group(g))
                pf.close()
        os.replace(tmp, out)
    except BaseException:
        _remove_quietly(tmp)
        raise


def read_ticks(path: str | os.PathLike, columns: list[str] | None = None) -> dict:
    """ticks.parquet → {column: numpy array} (tests, studies, reports). A run
    directory whose run did not finish (killed) is read from ticks.parts/."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    p = Path(path)
    if p.is_dir() and p.name != PARTS_DIR:
        if (p / TICKS_NAME).is_file():
            p = p / TICKS_NAME
        else:
            p = p / PARTS_DIR
    if p.is_dir():
        files = _parquet_files(p)
        if not files:
            raise FileNotFoundError(f"no ticks in {p}")
        t = pa.concat_tables([pq.read_table(f, columns=columns) for f in files])
    else:
        t = pq.read_table(p, columns=columns)
    return {name: t.column(name).to_numpy() for name in t.column_names}


# -- the writer thread -----------------------------------------------------------------
class RecordWriter(threading.Thread):
    """Streams a RowBuffer to `run_dir` (see the module doc)."""

    def __init__(self, run_dir: Path, buf: RowBuffer, layout: RowLayout | None = None, progress=None,
                 on_failure=None):
        super().__init__(name="rtctl-record-writer", daemon=True)
        import pyarrow.parquet  # noqa: F401 - imported here, before the loop, not on its first flush
        self.run_dir = Path(run_dir)
        self.parts_dir = self.run_dir / PARTS_DIR
        self.buf = buf
        self.progress = progress            # () -> dict: the summary while running
        self.on_failure = on_failure        # (message) -> None, once
        self.layout = layout
        self.schema = ticks_schema(layout)
        self._t = layout.index["t"] if layout is not None else COLUMNS.index("t")
        self.error: str | None = None
        self.last_t = 0.0                    # plant time of the last row on disk [s]
        self._stopping = False
        self._part = 0
        self._seg = 0
        self.parts_dir.mkdir(exist_ok=True)

    # thread
    def run(self) -> None:
        kick = self.buf.kick
        while True:
            kick.wait(FLUSH_S)
            kick.clear()
            stopping = self._stopping
            self._flush()
            if stopping or self.error:
                break

    def _fail(self, what: str, e: BaseException) -> None:
        why = getattr(e, "strerror", None) or str(e) or type(e).__name__
        self.error = f"writing {what}: {why}"
        self.buf.writer_failed = True
        self.buf.moved.set()
        if self.on_failure is not None:
            self.on_failure(self.error)

    def _flush(self) -> None:
        import pyarrow.parquet as pq

        buf = self.buf
        n, f = buf.n, buf.flushed
        if n > f:
            path = self.parts_dir / f"part-{self._part:06d}.parquet"
            tmp = path.with_name(path.name + ".tmp")
            rows = buf.copy(f, n)
            try:
                pq.write_table(_table(rows, self.schema), tmp, **PART_PARQUET)
                os.replace(tmp, path)
            except Exception as e:  # noqa: BLE001 - disk full, I/O error: a safety event
                _remove_quietly(tmp)
                self._fail(f"{PARTS_DIR}/{path.name}", e)
                return
            self._part += 1
            self.last_t = float(rows[-1, self._t])
            buf.flushed = n
            buf.moved.set()
            if self._part % PARTS_PER_SEGMENT == 0:
                self._segment()
        if self.progress is not None and not self.error:
            try:
                write_summary(self.run_dir, self.progress(), compact=True)
            except Exception as e:  # noqa: BLE001
                self._fail(SUMMARY_NAME, e)

    def _segment(self) -> None:
        parts = sorted(self.parts_dir.glob("part-*.parquet"))
        seg = self.parts_dir / f"seg-{self._seg:05d}.parquet"
        try:
            _merge(parts, seg, self.schema, PART_PARQUET)
        except Exception as e:  # noqa: BLE001
            self._fail(f"{PARTS_DIR}/{seg.name}", e)
            return
        self._seg += 1
        for p in parts:
            _remove_quietly(p)

    # owner
    def stop(self, timeout_s: float = 30.0) -> bool:
        """Flush what is left and end the thread. False: it did not end in
        time (a hung disk); the rows it had written stay."""
        self._stopping = True
        self.buf.kick.set()
        self.join(timeout_s)
        return not self.is_alive()

    def finish(self) -> tuple[bool, str]:
        """After stop(): merge everything into ticks.parquet. Returns (ok, where):
        where = the path holding the rows."""
        files = _parquet_files(self.parts_dir)
        if self.error is None and self.buf.flushed == self.buf.n:
            try:
                if files:
                    _merge(files, self.run_dir / TICKS_NAME, self.schema)
                else:
                    write_ticks(self.run_dir, np.zeros((0, len(self.schema))), self.layout)
            except Exception as e:  # noqa: BLE001
                self._fail(TICKS_NAME, e)
            else:
                shutil.rmtree(self.parts_dir, ignore_errors=True)
                return True, str(self.run_dir / TICKS_NAME)
        return False, str(self.parts_dir)
