"""The whole path: `rtctl run --plant serial --port PTY` against `rtctl emulate`."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pyarrow.parquet as pq

# This shared VM stalls for tens of ms at times: a longer watchdog/stale limit
# keeps these functional tests about function (timing is measured separately,
# see docs/serial.md).
SLOW_VM = ("--watchdog-ms", "500")
ROBUST = ("--plant-opt", "watchdog_ms=400", "--plant-opt", "stale_ms=150")


def _run(port, tmp_path, *extra, timeout=60):
    cfg = tmp_path / "slow_vm.toml"          # the loop's own stale limit, loosened like ours
    cfg.write_text("[safety]\nstale_ticks = 100\n")
    cmd = [sys.executable, "-m", "rtctl", "run", "--config", str(cfg), "--plant", "serial", "--port", port,
           "--pace", "hardware",
           "--rate", "500", "--controller", "pdc", "--out", str(tmp_path), "--quiet", *ROBUST, *extra]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    runs = sorted(p for p in tmp_path.iterdir() if p.is_dir())
    assert runs, r.stderr
    summary = json.loads((runs[-1] / "summary.json").read_text())
    ticks = pq.read_table(runs[-1] / "ticks.parquet")
    return r, summary, {c: np.asarray(ticks[c]) for c in ("t", "theta", "theta_d", "tau", "volts")}


def test_rtctl_run_closed_loop_over_a_pty(emulator_factory, tmp_path):
    emu = emulator_factory(*SLOW_VM)
    r, s, cols = _run(emu.port, tmp_path, "--duration", "2")
    assert r.returncode == 0, r.stderr
    assert s["stop_reason"] == "completed" and s["ticks"] >= 900     # (late host: newest sample taken)
    assert s["final_command_nm"] == 0.0
    assert s["plant"]["kind"] == "serial" and s["plant"]["pacing"] == "hardware"
    link = s["plant"]["stats"]                              # the link's counters reach the record
    assert link["samples"] >= s["ticks"] and "seq_gaps" in link
    # the loop closed: PD drove θ from 0 towards θ_d, with real volts on the wire
    theta_d = cols["theta_d"][-1]
    assert theta_d > 0 and abs(cols["theta"][-1] - theta_d) < 0.6 * theta_d
    assert np.nanmax(np.abs(cols["volts"])) > 0.5
    assert np.mean(np.diff(cols["t"]) > 0) > 0.9           # device time: mostly a fresh sample (VM stalls)


def test_rtctl_run_unplug_trips_within_3_periods_and_ends_at_zero(emulator_factory, tmp_path):
    emu = emulator_factory(*SLOW_VM, "--faults", "disconnect=2.5")
    r, s, cols = _run(emu.port, tmp_path, "--duration", "20")
    assert r.returncode != 0 and "serial link lost" in r.stderr and "Traceback" not in r.stderr
    assert s["stop_reason"] == "plant_fault" and "serial link lost" in s["stop_detail"]
    assert s["final_command_nm"] == 0.0
    # the trip comes within 3 ticks of the last fresh sample
    t = cols["t"]
    last_fresh = int(np.flatnonzero(np.diff(t) > 0)[-1]) + 1
    assert s["stop_tick"] - last_fresh <= 3
    assert cols["tau"][-1] == 0.0
