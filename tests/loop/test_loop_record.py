"""The streaming record: rows on disk while the loop runs, a bounded buffer,
disk trouble as a safety stop, a bad directory refused before the plant opens,
SIGKILL leaves a readable record up to the last ~1 s."""

from __future__ import annotations

import errno
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from rtctl.run import recorder
from rtctl.core.errors import ConfigError
from rtctl.core.plant import OPTIONAL_MEASUREMENT_SIGNALS
from rtctl.run.record import COLUMNS, UNITS

HEAD = COLUMNS[:17]     # tick .. saturated: what every record starts with
from rtctl.run.recorder import read_ticks
from rtctl.run.runner import run


class _OpenSpy:
    """Wraps a plant: records whether open() was reached."""

    def __init__(self, plant):
        self.plant = plant
        self.opened = False
        plant_open = plant.open

        def spy_open(*a, **kw):
            self.opened = True
            return plant_open(*a, **kw)

        plant.open = spy_open


def test_streamed_record_equals_the_in_memory_record_across_ring_wraps(rigid_plant, pd_controller,
                                                                       lockstep_cfg, tmp_path):
    cfg = lockstep_cfg(**{"run.duration_s": 20.0})              # 20 001 rows: the 16 384-row ring wraps
    mem = run(cfg, plant=rigid_plant(), controller=pd_controller(), record_dir=None)
    disk = run(cfg, plant=rigid_plant(), controller=pd_controller(), record_dir=tmp_path)
    assert disk.summary["record"]["complete"] and disk.summary["finished"]
    s = json.loads((disk.run_dir / "summary.json").read_text())
    assert s["ticks"] == 20001 and s["finished"] is True
    assert disk.names == mem.names and disk.names[:len(HEAD)] == HEAD and "steps" in disk.names
    signal_cols = [j for j, c in enumerate(disk.names) if c not in ("wake_latency_us", "compute_us", "wall_s")]
    assert np.array_equal(disk.ticks[:, signal_cols], mem.ticks[:, signal_cols], equal_nan=True)
    assert not (disk.run_dir / recorder.PARTS_DIR).exists()     # merged into one file
    meta = pq.read_schema(disk.run_dir / "ticks.parquet")
    # units travel with the data: each column's declared unit (the test controller's "steps": "1")
    assert {f.name: f.metadata[b"unit"].decode() for f in meta} == {
        c: {"steps": "1", **UNITS, **{o.name: o.unit for o in OPTIONAL_MEASUREMENT_SIGNALS}}[c] for c in disk.names}
    assert pq.ParquetFile(disk.run_dir / "ticks.parquet").num_row_groups >= 2


def test_day_long_lockstep_run_starts_with_a_bounded_buffer(rigid_plant, pd_controller, lockstep_cfg, tmp_path):
    """run.duration_s = 86 400: the buffer is a few seconds of rows, not 86.4 M rows (23 GB)."""
    cfg = lockstep_cfg(**{"run.duration_s": 86400.0})
    def stop_after(n):                # the operator's Ctrl-C after 5000 ticks
        if n == 5000:
            raise KeyboardInterrupt

    import rtctl.loop.control_loop as loop_mod
    made = []
    real = loop_mod.ControlLoop.__init__

    def spy(self, *a, **kw):
        real(self, *a, **kw)
        made.append(self.buffer)

    loop_mod.ControlLoop.__init__ = spy
    try:
        with pytest.raises(KeyboardInterrupt):
            run(cfg, plant=rigid_plant(), controller=pd_controller(hook=stop_after), record_dir=tmp_path)
    finally:
        loop_mod.ControlLoop.__init__ = real
    (buf,) = made
    assert buf.bounded and buf.rows.nbytes < 20e6
    (run_dir,) = tmp_path.iterdir()
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["stop_reason"] == "signal SIGINT" and s["ticks"] == len(read_ticks(run_dir)["t"]) >= 4999


@pytest.mark.parametrize("kind", ["missing-parent", "a-file", "read-only"])
def test_bad_record_dir_refused_before_the_plant_opens(kind, rigid_plant, pd_controller, lockstep_cfg, tmp_path):
    if sys.platform.startswith("win") and kind != "a-file":
        pytest.skip("/proc and POSIX permissions")
    root = getattr(os, "geteuid", lambda: 1)() == 0
    if kind == "missing-parent":
        target = "/proc/nope"                     # cannot be created (procfs)
    elif kind == "a-file":
        target = tmp_path / "file"
        target.write_text("x")
    else:
        target = tmp_path / "ro"
        target.mkdir()
        if root:                                  # root ignores permissions: a read-only mount
            r = subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=1m", "tmpfs", str(target)],
                               capture_output=True, text=True)
            if r.returncode:
                pytest.skip(f"cannot mount a read-only tmpfs here: {r.stderr.strip()}")
        else:
            target.chmod(0o555)
    spy = _OpenSpy(rigid_plant())
    try:
        with pytest.raises(ConfigError) as e:
            run(lockstep_cfg(), plant=spy.plant, controller=pd_controller(), record_dir=target)
    finally:
        if kind == "read-only" and root:
            subprocess.run(["umount", str(target)], capture_output=True)
    msg = str(e.value)
    assert str(target) in msg and "--out DIR" in msg and "\n" not in msg
    assert not spy.opened and spy.plant.writes == []


@pytest.mark.skipif(sys.platform.startswith("win"), reason="/proc")
def test_cli_bad_record_dir_is_one_line(capsys):
    from rtctl.cli.main import main

    code = main(["run", "--out", "/proc/nope", "--pace", "lockstep", "--duration", "0.1", "--no-telemetry"])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("rtctl: error: record directory /proc/nope cannot be created") and err.count("\n") == 1
    assert "record was written" not in err


def test_write_error_mid_run_is_a_safe_stop(rigid_plant, pd_controller, lockstep_cfg, tmp_path, monkeypatch):
    """The third part file hits ENOSPC: the run trips record_failed, commands 0,
    and the two parts written before stay readable; nothing claims a full record."""
    real = pq.write_table
    calls = {"n": 0}

    def failing(table, where, *a, **kw):
        if str(where).endswith(".tmp") and "part-" in str(where):
            calls["n"] += 1
            if calls["n"] == 3:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(table, where, *a, **kw)

    monkeypatch.setattr(pq, "write_table", failing)
    cfg = lockstep_cfg(**{"run.duration_s": 60.0})
    plant = rigid_plant()
    res = run(cfg, plant=plant, controller=pd_controller(), record_dir=tmp_path)
    s = res.summary
    assert s["stop_reason"] == "record_failed" and "No space left on device" in s["stop_detail"]
    assert s["final_command_nm"] == 0.0 and plant.writes[-1] == 0.0 and plant.safe_stops >= 1
    rec = s["record"]
    assert not rec["complete"] and rec["ticks_path"].endswith(recorder.PARTS_DIR)
    on_disk = read_ticks(res.run_dir)
    assert len(on_disk["t"]) == rec["ticks_on_disk"] == s["ticks"] > 0
    assert np.array_equal(on_disk["tick"], np.arange(len(on_disk["t"])))
    from rtctl.run.runner import record_sentence
    assert "INCOMPLETE" in record_sentence(s) and f"{s['ticks']} of " in record_sentence(s)


def _rtctl(*args):
    return [sys.executable, "-m", "rtctl", "run", "--controller", "pdc", "--plant-opt", "preset=paper", *args]


@pytest.mark.skipif(sys.platform.startswith("win"), reason="SIGKILL")
def test_sigkill_mid_run_leaves_the_rows_up_to_the_last_second(tmp_path):
    p = subprocess.Popen(_rtctl("--duration", "60", "--pace", "paced", "--out", str(tmp_path),
                                "--no-telemetry", "--status"),
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    t_seen = 0.0
    try:
        for line in p.stderr:             # status lines, 4 per second: "t   2.25 s ..."
            m = re.match(r"t\s+([0-9.]+) s", line)
            if m:
                t_seen = float(m.group(1))
                if t_seen >= 3.0:
                    break
        p.kill()                          # SIGKILL: no handler, no finally, no flush
        p.wait(10)
    finally:
        if p.poll() is None:
            p.kill()
    (run_dir,) = tmp_path.iterdir()
    assert not (run_dir / "ticks.parquet").exists()
    cols = read_ticks(run_dir)            # ticks.parts/: complete parquet files
    n_before_kill = t_seen * 1000 + 1     # at least: the status line showed tick t_seen*1000
    assert len(cols["t"]) >= n_before_kill - recorder.FLUSH_S * 1000 - 50   # writer period + its write
    assert np.array_equal(cols["tick"], np.arange(len(cols["t"])))
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["finished"] is False and s["stop_reason"] == "unfinished" and s["ticks"] > 0


def _mount_tmpfs(path: Path, size: str) -> None:
    if sys.platform != "linux":
        pytest.skip("tmpfs is Linux")
    path.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                       capture_output=True, text=True)
    if r.returncode:
        pytest.skip(f"mounting a tmpfs is not permitted here ({r.stderr.strip() or r.returncode})")


@pytest.mark.skipif(sys.platform != "linux", reason="tmpfs")
def test_disk_full_mid_run_stops_safely_and_says_so(tmp_path):
    disk = tmp_path / "small"
    _mount_tmpfs(disk, "8m")          # room for the 20 s run (4.8 MB estimated): it starts
    try:
        p = subprocess.Popen(_rtctl("--duration", "20", "--pace", "paced", "--out", str(disk), "--status",
                                    "--no-telemetry"),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            for line in p.stderr:
                if re.match(r"t\s+([0-9.]+) s", line) and float(line.split()[1]) >= 1.5:
                    break
            # another process fills the disk (the run itself was sized to fit)
            # unbuffered: closing must not flush a tail that can no longer fit (ENOSPC at close)
            with open(disk / "filler", "wb", buffering=0) as f:
                try:
                    while True:
                        f.write(b"\0" * (1 << 16))
                except OSError as e:
                    assert e.errno == errno.ENOSPC
            out, err = p.communicate(timeout=60)
        finally:
            if p.poll() is None:
                p.kill()
        run_dir = next(d for d in disk.iterdir() if d.is_dir())
        assert p.returncode == 3, err
        assert "stopped: record_failed" in err and "No space left on device" in err
        assert "INCOMPLETE" in err and "record was written" not in err and "Traceback" not in err
        cols = read_ticks(run_dir)                       # the parts written before the disk filled
        assert len(cols["t"]) >= 500 and np.array_equal(cols["tick"], np.arange(len(cols["t"])))
        s = json.loads((run_dir / "summary.json").read_text())   # the last one that could be written
        assert s["finished"] is False or s["stop_reason"] == "record_failed"
    finally:
        subprocess.run(["umount", "-l", str(disk)], capture_output=True)
