"""A stop signal in the first second of `rtctl run` (imports, kernel
compilation, before the loop routes signals to its safe stop) ends it with
`rtctl: interrupted` and 128 + the signal, never a traceback or a silent -15."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest


def _catches(pid: int, sig: int) -> bool:
    """The process has a handler for `sig` (Linux /proc: SigCgt bit mask)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("SigCgt:"):
                    return bool(int(line.split()[1], 16) >> (sig - 1) & 1)
    except OSError:
        pass
    return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc/<pid>/status")
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_during_imports_is_interrupted_not_a_traceback(sig, tmp_path):
    p = subprocess.Popen([sys.executable, "-m", "rtctl", "run", "--duration", "5", "--out", str(tmp_path)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not _catches(p.pid, signal.SIGTERM) and time.monotonic() < deadline:   # our handler is in
            time.sleep(0.001)
        assert _catches(p.pid, signal.SIGTERM), "rtctl never installed its handler"
        assert p.poll() is None, "rtctl run ended before the signal could be sent"
        p.send_signal(sig)
        out, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert "Traceback" not in err, (p.returncode, err)
    # 128 + the signal; a stop that lands inside an interrupted import can still
    # end as 130 (the interpreter's own exit path after a KeyboardInterrupt)
    assert p.returncode in (128 + sig, 130), err
    assert "rtctl: interrupted" in err or f"stopped: signal {signal.Signals(sig).name}" in err
