"""Live sinks: serve, connect, spawn and an unreachable viewer. A real
`rerun` process (from rerun-sdk) receives or pulls the stream and saves it,
so what a viewer gets is compared with the file, row for row."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rtctl.core.errors import ConfigError
from rtctl.run.record import COL, COLUMNS
from rtctl.telemetry import open_telemetry, parse_viewer, rerun_command
from rtctl.telemetry.readback import read_recording
from rtctl.telemetry.viewer import free_port, stop_process

RERUN = rerun_command()     # the real binary: terminate() stops it (not a wrapper's child)


def wait_listening(port: int, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise AssertionError(f"nothing listening on {port}")


def rerun_saver(out: Path, *args: str) -> subprocess.Popen:
    """`rerun --save OUT ...` with its own server on a free port (never 9876)."""
    return subprocess.Popen(RERUN + ["--save", str(out), "--port", str(free_port()), *args],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def push_paced(tel, rows, every: int = 50) -> float:
    worst = 0.0
    for k, row in enumerate(rows):
        a = time.perf_counter()
        tel.push(row)
        worst = max(worst, time.perf_counter() - a)
        if k % every == 0:
            time.sleep(0.005)
    return worst


def same_rows(a: Path, b: Path, path: str = "theta") -> None:
    ra, rb = read_recording(a).scalars[path], read_recording(b).scalars[path]
    for x, y in zip(ra, rb):
        assert np.array_equal(x, y)


def test_serve_a_viewer_pulls_everything(tmp_path, make_rows):
    port = free_port()
    tel = open_telemetry(tmp_path / "run", COLUMNS, 1000.0, viewer=f"serve:{port}")
    assert tel.live_state() == "ok"
    assert f"rerun+http://127.0.0.1:{port}/proxy" in tel.banner()
    from rtctl.telemetry.viewer import rerun_command
    assert rerun_command()[0] in tel.banner()              # the venv's rerun by its path, or python -m rerun
    saver = rerun_saver(tmp_path / "pulled.rrd", f"rerun+http://127.0.0.1:{port}/proxy")
    try:
        rows = make_rows(1500)
        push_paced(tel, rows)
        deadline = time.monotonic() + 20
        while not (tmp_path / "pulled.rrd").exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(1.0)
        stats = tel.close()          # server goes away: the saver sees the stream end
        saver.wait(20)
    finally:
        stop_process(saver)
    assert stats["viewer_state"] == "ok" and stats["live_dropped_rows"] == 0 and stats["dropped"] == 0
    same_rows(tmp_path / "run" / "telemetry.rrd", tmp_path / "pulled.rrd")
    assert len(read_recording(tmp_path / "pulled.rrd").scalars["theta"][0]) == 1500


def test_connect_to_a_running_viewer(tmp_path, make_rows):
    port = free_port()
    receiver = subprocess.Popen(RERUN + ["--port", str(port), "--save", str(tmp_path / "live.rrd")],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        wait_listening(port)
        tel = open_telemetry(tmp_path / "run", COLUMNS, 1000.0, viewer=f"rerun+http://127.0.0.1:{port}/proxy")
        push_paced(tel, make_rows(1500))
        stats = tel.close()
        time.sleep(1.0)
    finally:
        stop_process(receiver)
    assert stats["viewer_state"] == "ok" and stats["live_dropped_rows"] == 0
    same_rows(tmp_path / "run" / "telemetry.rrd", tmp_path / "live.rrd")


def test_unreachable_viewer_never_blocks_and_the_file_is_complete(tmp_path, fast_drain):
    """Nothing listens on the URL. Rerun's gRPC client buffers, then its log
    call blocks for good (measured); the live thread stalls, its batches are
    counted as live drops, and the file still gets every row. Many columns
    and fast drains reach that point in seconds instead of a minute (while
    the file side, 5 s chunks at ~0.5 µs per row and entity in rerun's
    Chunk.from_columns, still keeps up with 120 entities at ~10 k rows/s)."""
    fast_drain(0.002)
    columns = ("tick", "t") + tuple(f"c{i}" for i in range(120))
    tel = open_telemetry(tmp_path, columns, 1000.0, viewer=f"rerun+http://127.0.0.1:{free_port()}/proxy")
    row = np.zeros(len(columns))
    k, worst, stalled_at = 0, 0.0, None
    t_end = time.monotonic() + 60
    while time.monotonic() < t_end:
        for _ in range(10):
            row[0], row[1], row[2:] = k, k * 1e-3, k * 0.5
            a = time.perf_counter()
            tel.push(row)
            worst = max(worst, time.perf_counter() - a)
            k += 1
        time.sleep(0.001)
        if stalled_at is None and k % 1000 == 0 and "live_drops=" in tel.status():
            stalled_at = k
        if stalled_at is not None and k >= stalled_at + 3000:   # keep going while stalled
            break
    stalled = stalled_at is not None
    assert stalled, f"the live sink never stalled: {tel.status()}"
    assert "live=stalled" in tel.status() or "live_drops=" in tel.status()
    a = time.monotonic()
    stats = tel.close()
    close_s = time.monotonic() - a
    assert close_s < 20.0                            # bounded even with the live stream stuck
    assert worst < 0.05                              # push never waits (a blocked call would be s)
    assert stats["consumer"] == "ok" and stats["dropped"] == 0 and stats["rows_written"] == k
    assert stats["live_dropped_rows"] > 0 and stats["viewer_state"] in ("stalled", "undelivered")
    rec = read_recording(tmp_path / "telemetry.rrd")
    assert rec.has_footer
    for name in ("c0", "c119"):
        _t, ticks, v = rec.scalars[name]
        assert np.array_equal(ticks, np.arange(k)) and np.array_equal(v, np.arange(k) * 0.5)


def test_spawn_without_display_falls_back_to_file(tmp_path, monkeypatch):
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    tel = open_telemetry(tmp_path, COLUMNS, 1000.0, viewer="spawn")
    assert "no display" in tel.banner()
    row = np.zeros(len(COLUMNS))
    row[COL["theta"]] = 1.0
    tel.push(row)
    stats = tel.close()
    assert stats["viewer_state"] == "no display" and "no display" in stats["message"]
    assert read_recording(tmp_path / "telemetry.rrd").scalars["theta"][2].tolist() == [1.0]


@pytest.mark.parametrize("bad", ["serve:0", "serve:99999", "spawn:x", "http://127.0.0.1:9876", "rerun", "view"])
def test_bad_viewer_specs_are_one_line_config_errors(bad):
    with pytest.raises(ConfigError, match="viewer"):
        parse_viewer(bad)


def test_good_viewer_specs():
    assert parse_viewer(None) == (None, "")
    assert parse_viewer("none") == (None, "")
    assert parse_viewer("serve") == ("serve", "9876")
    assert parse_viewer("serve:9000") == ("serve", "9000")
    assert parse_viewer("rerun+http://10.0.0.2:9876/proxy") == ("connect", "rerun+http://10.0.0.2:9876/proxy")


def test_bad_bind_address_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="bind address"):
        open_telemetry(tmp_path, COLUMNS, 1000.0, viewer="serve", bind="localhost:80")


def test_busy_serve_port_is_a_config_error(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(ConfigError, match=f"port {port} on 127.0.0.1 is not available"):
            open_telemetry(tmp_path, COLUMNS, 1000.0, viewer=f"serve:{port}")


def test_unreachable_viewer_url_is_said_on_the_console(tmp_path, capsys):
    """`--viewer rerun+http://127.0.0.1:1/proxy`: nothing can listen on port 1. The
    operator is told at once; the run goes on and the .rrd stays complete."""
    url = "rerun+http://127.0.0.1:1/proxy"
    tel = open_telemetry(tmp_path, COLUMNS, 1000.0, viewer=url)
    err = capsys.readouterr().err
    assert f"rtctl: warning: no viewer reachable at {url}" in err and "Connection refused" in err
    row = np.zeros(len(COLUMNS))
    for k in range(100):
        row[COL["tick"]], row[COL["t"]], row[COL["theta"]] = k, k * 1e-3, k
        tel.push(row)
    stats = tel.close()
    assert stats["viewer_unreachable_at_start"] and stats["dropped"] == 0 and stats["rows_written"] == 100
    assert read_recording(tmp_path / "telemetry.rrd").scalars["theta"][2].tolist() == list(range(100))
