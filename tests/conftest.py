"""Shared fixtures. `emulator_factory`: a real `rtctl emulate` subprocess on a
pty or TCP port, for the serial tests and the identification through the
serial driver. (The in-process device double lives in drivers/serial/loopback.py.)
`stall_free`: a real-time run repeated until the host missed no deadline in it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest

PY = sys.executable


class EmulatorProcess:
    """`rtctl emulate` as a separate process; `.port` is what it printed."""

    def __init__(self, *args: str, timeout: float = 20.0):
        cmd = [PY, "-m", "rtctl", "emulate", *args]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        line = self.proc.stdout.readline()
        if not line.startswith("port: "):
            self.proc.kill()
            raise RuntimeError(f"emulator did not start: {line!r} {self.proc.stderr.read()}")
        self.port = line.split(" ", 1)[1].strip()

    def signal(self, sig):
        self.proc.send_signal(sig)

    def stop(self, timeout: float = 10.0):
        if getattr(self, "_result", None) is not None:
            return self._result
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        err = self.proc.stderr.read()
        self.proc.stdout.close()
        self.proc.stderr.close()
        self._result = (self.proc.returncode, err)
        return self._result


@pytest.fixture
def emulator_factory():
    started = []

    def start(*args):
        if not hasattr(os, "openpty") and "--tcp" not in args:
            pytest.skip("pty emulator is POSIX-only")
        e = EmulatorProcess(*args)
        started.append(e)
        return e

    yield start
    for e in started:
        e.stop()


STALL_TRIES = 3


def stall_free(attempt, tries: int = STALL_TRIES):
    """`attempt(i)` -> (result, missed deadlines) for i = 0, 1, …, repeated up to `tries` times
    until the host missed no deadline; returns (the last result, whether every attempt missed one).

    A real-time run on this shared VM sometimes misses a deadline or two (3 of 16 runs of the
    serial good-rig case, 25 Dec; until session 17 the Kalman bank rebuilt its gap step on the tick
    after, which grew those into 30-period outages, docs/loop.md "Host stalls"), and the device
    holds the last command meanwhile: such a run is evidence about the host, not about the
    controller or the fit it records. A test judges the controller on a run without a stall, and
    only the safe ending on a run with one."""
    for i in range(tries):
        result, missed = attempt(i)
        print(f"stall_free: attempt {i + 1} of {tries}: {missed} missed deadlines")   # shown on a failure
        if not missed:
            return result, False
    return result, True


def pytest_collection_modifyitems(config, items):
    """`slow` tests run only when asked for (`python -m pytest -m slow ...`): the default run
    stays within its few minutes (docs/DEVELOPING.md)."""
    if "slow" in (config.getoption("markexpr") or ""):
        return
    skip = pytest.mark.skip(reason="slow: run with `python -m pytest -m slow`")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)
