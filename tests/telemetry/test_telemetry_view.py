"""`rtctl view RUN_DIR`."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from rtctl.cli.main import main
from rtctl.run.record import COLUMNS
from rtctl.telemetry import open_telemetry


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("run")
    tel = open_telemetry(d, COLUMNS, 1000.0)
    tel.push(np.zeros(len(COLUMNS)))
    tel.close()
    return d


def _no_display(monkeypatch):
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)


def test_without_display_prints_the_command(run_dir, monkeypatch, capsys):
    _no_display(monkeypatch)
    assert main(["view", str(run_dir)]) == 0
    out = capsys.readouterr().out
    assert "no display" in out and str(run_dir / "telemetry.rrd") in out and "--serve-web" in out


def test_print_only(run_dir, capsys):
    assert main(["view", str(run_dir), "--print"]) == 0
    cmd = capsys.readouterr().out.strip()
    assert "rerun" in cmd and cmd.endswith("telemetry.rrd")


def test_with_display_launches_the_viewer_detached(run_dir, monkeypatch, capsys):
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.setenv("DISPLAY", ":0")
    launched = []

    class FakePopen:
        def __init__(self, cmd, **kw):
            launched.append((cmd, kw))

    monkeypatch.setattr(subprocess, "Popen", FakePopen)
    assert main(["view", str(run_dir)]) == 0
    (cmd, kw), = launched
    assert cmd[-1] == str((run_dir / "telemetry.rrd").resolve()) and "rerun" in cmd[0]
    assert kw.get("start_new_session") is True


def test_the_printed_command_opens_the_file(run_dir, capsys):
    """The command really is a working rerun CLI: `rerun rrd stats` on the same file."""
    assert main(["view", str(run_dir), "--print"]) == 0
    rerun = capsys.readouterr().out.split()[0]
    r = subprocess.run([rerun, "rrd", "stats", str(run_dir / "telemetry.rrd")], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize("bad", ["does/not/exist", "__empty__"])
def test_bad_run_dir_is_one_line(bad, tmp_path, capsys):
    arg = str(tmp_path) if bad == "__empty__" else bad
    assert main(["view", arg]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rtctl: error: ") and err.count("\n") == 1


def test_only_torques_share_the_n_m_control_view():
    """The "Control chain ... [N m]" view shows the /control entity: only hub
    torques may live there (issue 13: u_a, the law's error signal, was drawn on it)."""
    from rtctl.telemetry.layout import SERIES
    torques = {"u_fd", "v_cmd", "u_f", "tau_cmd", "tau", "tau_applied"}
    assert {s.column for s in SERIES if s.path == "/control" or s.path.startswith("/control/")} == torques
    assert any(s.column == "u_a" and s.path == "/law/u_a" for s in SERIES)
