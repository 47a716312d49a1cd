"""End to end through the CLI: `rtctl run --plant quanser --rig fake-qube3`
(the fake card, a test double) completes with the simulator's summary
format, and a SIGINT leaves the fake's motor output at 0.0 V."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

RTCTL = [sys.executable, "-m", "rtctl"]


def _env(tmp_path, state):
    env = dict(os.environ, RTCTL_FAKE_HIL_STATE=str(state), RTCTL_CALIBRATION_DIR=str(tmp_path / "cal"))
    env.pop("RTCTL_DEBUG", None)
    return env


def _summary_lines(text: str) -> list[str]:
    """The summary table's row labels (values differ between plants)."""
    return [line.split()[0] for line in text.splitlines() if line.startswith("  ")]


def _run(args, tmp_path, state):
    return subprocess.run(RTCTL + args, capture_output=True, text=True, env=_env(tmp_path, state), timeout=180)


@pytest.fixture(scope="module")
def sim_reference(tmp_path_factory):
    """The simulator's summary table rows and summary.json keys (a short lock-step sim run)."""
    tmp = tmp_path_factory.mktemp("simref")
    ref = _run(["run", "--duration", "0.2", "--pace", "lockstep", "--out", str(tmp / "ref")],
               tmp, tmp / "unused.json")
    assert ref.returncode == 0, ref.stderr
    return _summary_lines(ref.stdout), set(json.loads(next((tmp / "ref").glob("*/summary.json")).read_text()))


def test_run_fake_qube3_5s_lockstep_completes_with_the_simulator_summary_format(tmp_path, sim_reference):
    """Deterministic (the fake's virtual clock): must complete."""
    state = tmp_path / "state.json"
    p = _run(["run", "--plant", "quanser", "--rig", "fake-qube3", "--duration", "5", "--pace", "lockstep",
              "--out", str(tmp_path / "runs")], tmp_path, state)
    assert p.returncode == 0, p.stderr
    assert "stop: completed" in p.stdout and "quanser:fake-qube3 (lockstep), 5001 ticks, 5.000 s" in p.stdout
    rows, keys = sim_reference
    assert _summary_lines(p.stdout) == rows
    assert set(json.loads(next((tmp_path / "runs").glob("*/summary.json")).read_text())) == keys
    s = json.loads(state.read_text())
    assert s["motor_volts"] == 0.0 and not s["amplifier_enabled"] and not s["is_open"]
    assert s["watchdog_reloads"] == 5001 and not s["watchdog_expired"]


@pytest.mark.realtime          # on the wall clock: alone, after the parallel pass (pyproject)
def test_run_fake_qube3_5s_realtime_the_literal_command(tmp_path, sim_reference):
    """`rtctl run --plant quanser --rig fake-qube3 --duration 5` (real time, monotonic clock).
    It completes on a quiet machine; on an overloaded one (load 6-8 on 2 cores) the default
    controller can trip on theta/tip limits exactly as the simulator does under the same load
    (`rtctl run --duration 5` trips too) — then the record must show the host's cycle deficit.
    Either way the card ends at 0 V, disabled and closed, with the simulator's summary format."""
    state = tmp_path / "state.json"
    p = _run(["run", "--plant", "quanser", "--rig", "fake-qube3", "--duration", "5",
              "--out", str(tmp_path / "runs")], tmp_path, state)
    summary = json.loads(next((tmp_path / "runs").glob("*/summary.json")).read_text())
    if p.returncode != 0:
        assert p.returncode == 3, p.stderr
        assert summary["stop_reason"] in ("theta_limit", "tip_limit", "overrun"), p.stderr
        tm = summary["timing"]                                            # the host, not the plant:
        assert tm["cycle_deficit_pct"] > 1.0 or tm["max_consecutive_missed"] >= 10, p.stderr
    else:
        assert "stop: completed" in p.stdout
    rows, keys = sim_reference
    assert _summary_lines(p.stdout) == rows and set(summary) == keys
    s = json.loads(state.read_text())
    assert s["motor_volts"] == 0.0 and not s["amplifier_enabled"] and not s["is_open"]
    assert not s["watchdog_expired"] and s["watchdog_reloads"] > 1000


@pytest.mark.skipif(os.name == "nt", reason="POSIX signal delivery to a child")
def test_sigint_leaves_the_fake_motor_output_at_zero(tmp_path):
    state = tmp_path / "state.json"
    cmd = RTCTL + ["run", "--plant", "quanser", "--rig", "fake-qube3", "--duration", "30",
                   "--pace", "hardware", "--out", str(tmp_path / "runs"), "--status"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=_env(tmp_path, state))
    try:
        t_end = time.monotonic() + 60
        seen = ""
        while time.monotonic() < t_end:          # wait for the live status line: the loop is ticking
            line = proc.stderr.readline()
            seen += line
            if line.startswith("t ") and "rad" in line:
                break
            assert proc.poll() is None, seen
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    s = json.loads(state.read_text())
    assert s["motor_volts"] == 0.0
    assert s["amplifier_enabled"] is False and s["led"] == [1.0, 0.0, 0.0]
    assert s["is_open"] is False and s["tasks_alive"] == 0
    assert "interrupted" in err or "SIGINT" in err
    assert Path(tmp_path / "runs").exists()


def test_missing_sdk_through_the_cli_is_one_line(tmp_path):
    import importlib.util
    if importlib.util.find_spec("quanser") is not None:
        pytest.skip("the Quanser SDK is installed here")
    p = subprocess.run(RTCTL + ["run", "--plant", "quanser", "--rig", "qube-servo3", "--duration", "1",
                                "--out", str(tmp_path)], capture_output=True, text=True, timeout=120,
                       env=_env(tmp_path, tmp_path / "s.json"))
    assert p.returncode == 2
    lines = [line for line in p.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("rtctl: error: cannot import quanser.hardware")
    assert "Traceback" not in p.stderr


QUIET_BANK = '[estimator.kalman]\nmode_noise = 1.27e-10\n'      # docs/rig/rotflex-window.toml's filters
GAUGE_STATE = 'gauge_offset_v = 0.05\ngauge_offset_drift_v_per_sqrt_s = 1e-3\n'


@pytest.mark.parametrize("state_on", [False, True])
def test_the_fake_gauges_zero_error_trips_a_quiet_bank_unless_it_estimates_the_zero(tmp_path, state_on):
    """The fake SRV02's gauge reads 21 mV off the zero its profile gives the driver (no `rtctl
    calibrate` run): rotflex-bank15's 15 filters made quiet explain that constant as the link's modes, a
    wrong stiffness wins, and the supervisor stops the run on estimator_diverged with the output at
    0 V; with the gauge-offset state (docs/loop.md "The gauge's zero") the same run completes."""
    cfg = tmp_path / "quiet.toml"
    cfg.write_text('extends = "rotflex-bank15"\n' + QUIET_BANK + (GAUGE_STATE if state_on else ""))
    state = tmp_path / "state.json"
    p = _run(["run", "--config", str(cfg), "--plant", "quanser", "--rig", "fake-srv02", "--duration", "2",
              "--pace", "lockstep", "--out", str(tmp_path / "runs")], tmp_path, state)
    want = "stop: completed" if state_on else "stop: estimator_diverged"
    assert want in p.stdout, p.stdout + p.stderr
    s = json.loads(state.read_text())
    assert s["motor_volts"] == 0.0 and not s["amplifier_enabled"] and not s["is_open"]
