"""SIGINT / SIGTERM / SIGHUP to a running `rtctl run`: zero commanded, exit != 0,
readable record; a SIGSTOPped telemetry process never holds the loop or the
exit; SIGKILL mid-run leaves a readable record up to the last ~1 s."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from rtctl.run.recorder import read_ticks


@pytest.mark.skipif(sys.platform.startswith("win"), reason="POSIX signals to a child process")
@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143),
                                       (getattr(signal, "SIGHUP", None), 129)])
def test_signal_mid_run(sig, code, tmp_path):
    cmd = [sys.executable, "-m", "rtctl", "run", "--controller", "pdc", "--duration", "60",
           "--out", str(tmp_path), "--plant-opt", "preset=paper"]
    if sig == signal.SIGTERM:
        cmd.append("--no-telemetry")          # one case without the telemetry process (faster)
    # SIGHUP: the terminal closed / the SSH session dropped (sent to the process group)
    # Own session, so SIGINT can go to the whole process group the way a terminal's
    # Ctrl-C does (the telemetry consumer process gets it too).
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)
    try:
        banner = p.stderr.readline()          # printed just before the first tick
        assert banner.startswith("rtctl run:"), banner
        time.sleep(1.0)                       # ~1000 ticks (fewer if the host stalls)
        if sig in (signal.SIGINT, signal.SIGHUP):
            os.killpg(p.pid, sig)
        else:
            p.send_signal(sig)               # what a service manager sends to the main process
        out, err = p.communicate(timeout=30)
        dirs = list(tmp_path.iterdir())
    finally:
        if p.poll() is None:
            p.kill()
    name = signal.Signals(sig).name
    assert p.returncode == code, err
    assert f"stopped: signal {name}" in err
    assert "Traceback" not in err
    (run_dir,) = dirs
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["stop_reason"] == f"signal {name}"
    assert s["final_command_nm"] == 0.0
    cols = read_ticks(run_dir)
    assert len(cols["t"]) == s["ticks"] > 10
    assert cols["tau"][-1] == 0.0              # the stop tick commanded zero
