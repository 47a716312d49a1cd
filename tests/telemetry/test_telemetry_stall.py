"""A telemetry process that stops draining (SIGSTOP: a debugger, a hung disk,
a starved process) never holds the control loop or its exit: lossless mode
waits a bounded time then goes lossy and says so, signals are honoured, and
close() kills and reaps the stuck process."""

from __future__ import annotations

import os
import signal
import sys
import time

import numpy as np
import pytest

import rtctl.telemetry.handle as handle
from rtctl.run.record import COLUMNS
from rtctl.telemetry import open_telemetry
from rtctl.telemetry.ring import RingSpec

pytestmark = pytest.mark.skipif(sys.platform.startswith("win"), reason="SIGSTOP is POSIX")


def _kill_quietly(pid: int) -> None:
    try:
        os.kill(pid, signal.SIGKILL)
    except OSError:
        pass


def test_lossless_push_waits_a_bounded_time_then_goes_lossy(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(handle, "LOSSLESS_WAIT_S", 0.5)
    monkeypatch.setattr(handle, "STUCK_S", 1.0)
    tel = open_telemetry(tmp_path, COLUMNS, 1000.0, lossless=True)
    pid = tel._proc.pid
    cap = tel._spec.capacity
    try:
        os.kill(pid, signal.SIGSTOP)
        row = np.zeros(len(COLUMNS))
        worst, t0 = 0.0, time.monotonic()
        for k in range(3 * cap):
            row[0], row[1] = k, k * 1e-3
            a = time.perf_counter()
            tel.push(row)
            worst = max(worst, time.perf_counter() - a)
        pushing = time.monotonic() - t0
        assert 0.5 <= worst < 2.0 and pushing < 3.0        # one bounded wait, not one per row
        assert "did not drain for 0.5 s" in capsys.readouterr().err
        a = time.monotonic()
        stats = tel.close()
        assert time.monotonic() - a < 8.0                  # STUCK_S + kill + reap, not 60 s
    finally:
        _kill_quietly(pid)
    assert stats["consumer"].startswith("killed: no progress")
    assert stats["lossless_abandoned_at_row"] == cap and stats["dropped"] > 0
    assert tel._proc.poll() is not None                   # reaped: no zombie, no orphan


def test_paced_run_with_a_stopped_consumer_honours_sigint_and_exits(tmp_path, monkeypatch):
    """The issue's case: `kill -STOP` the consumer of a paced run, then Ctrl-C."""
    from rtctl.run.config import load_run_config
    from rtctl.run.runner import run

    monkeypatch.setattr(handle, "LOSSLESS_WAIT_S", 0.3)
    monkeypatch.setattr(handle, "STUCK_S", 1.0)
    monkeypatch.setattr(handle, "ring_spec",                 # a 0.5 s ring: the stall fills it quickly
                        lambda n, rate, pts=0: RingSpec(n_columns=n, capacity=512, profile_points=pts))
    cfg = load_run_config("paper-sim", {"run.pace": "paced", "run.duration_s": 30.0, "controller.name": "pdc",
                                        "run.status_hz": 20.0, "run.lock_memory": False})
    seen = {}

    def status(row, missed, tel):
        t = row[COLUMNS.index("t")]
        if "pid" not in seen and t >= 0.3:
            seen["pid"] = tel._proc.pid
            os.kill(seen["pid"], signal.SIGSTOP)
            seen["t_stop"] = t
        elif "pid" in seen and "t_int" not in seen and t >= seen["t_stop"] + 1.2:
            seen["t_int"] = t
            os.kill(os.getpid(), signal.SIGINT)            # Ctrl-C, handled as a safe stop

    try:
        a = time.monotonic()
        res = run(cfg, record_dir=tmp_path, status=status, install_signals=True)
        took = time.monotonic() - a
    finally:
        if "pid" in seen:
            _kill_quietly(seen["pid"])
    s = res.summary
    assert s["stop_reason"] == "signal SIGINT"
    assert s["ticks"] >= (seen["t_int"] + 0.01) * 1000 - 60   # the loop kept going while the consumer was stopped
    assert took < 20.0
    tel = s["telemetry"]
    assert tel["consumer"].startswith("killed") and tel["lossless_abandoned_at_row"] > 0
    assert s["record"]["complete"] and len(res.col("t")) == s["ticks"]


def test_a_second_signal_cuts_the_wait_for_a_stuck_consumer_short(tmp_path):
    tel = open_telemetry(tmp_path, COLUMNS, 1000.0)
    pid = tel._proc.pid
    try:
        tel.push(np.zeros(len(COLUMNS)))
        os.kill(pid, signal.SIGSTOP)
        a = time.monotonic()
        stats = tel.close(give_up=lambda: True)        # SignalStop.hurry() after a second Ctrl-C
        took = time.monotonic() - a
    finally:
        _kill_quietly(pid)
    assert took < 3.0 and stats["consumer"] == "killed: interrupted by a second signal"
    assert tel._proc.poll() is not None


def test_signal_stop_hurries_on_a_second_signal_or_one_during_shutdown():
    from rtctl.run.config import SafetySection
    from rtctl.safety.supervisor import SafetySupervisor, SignalStop

    sup = SafetySupervisor(SafetySection())
    stop = SignalStop(sup, enabled=False)
    stop._handler(signal.SIGHUP, None)
    assert sup.estop == "signal SIGHUP" and not stop.hurry()
    stop._handler(signal.SIGINT, None)
    assert stop.hurry() and sup.estop == "signal SIGHUP"      # the first reason stays
    late = SignalStop(SafetySupervisor(SafetySection()), enabled=False)
    late.shutting_down()
    late._handler(signal.SIGTERM, None)
    assert late.hurry()
