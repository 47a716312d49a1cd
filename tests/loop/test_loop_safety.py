"""Every safety trip trips, commands 0, stops the plant and leaves a record naming it."""

from __future__ import annotations

import json
import math
import os
import signal
import types

import numpy as np
import pytest

from rtctl.core.errors import PlantError
from rtctl.run.recorder import read_ticks
from rtctl.run.runner import run
from rtctl.safety.supervisor import SafetySupervisor


def _check_stopped(res, plant, reason, tmp_path):
    s = res.summary
    assert s["stop_reason"] == reason, s["stop_detail"]
    assert s["final_command_nm"] == 0.0
    assert plant.writes[-1] == 0.0                    # zero written last
    assert plant.safe_stops >= 1 and plant.closed      # disabled and closed
    assert all(math.isfinite(w) for w in plant.writes)
    # The record on disk names the trip and holds the rows up to it.
    on_disk = json.loads((res.run_dir / "summary.json").read_text())
    assert on_disk["stop_reason"] == reason
    assert on_disk["final_command_nm"] == 0.0
    cols = read_ticks(res.run_dir)
    assert len(cols["t"]) == s["ticks"] > 0
    assert cols["tau"][-1] == 0.0                     # the trip tick commanded zero
    assert s["stop_tick"] == int(cols["tick"][-1])
    return cols


@pytest.mark.parametrize("reason, plant_kw, ctrl_kw, cfg_kw", [
    ("nan_guard", {}, {"nan_at": 50}, {}),
    ("nan_guard", {"nan_at": 80}, {}, {}),                       # a NaN from a sensor
    ("theta_limit", {}, {"const": 0.5}, {"safety.theta_max": 0.2, "run.theta_d": 0.1}),  # a reference inside
    ("tip_limit", {"z0": 0.05}, {}, {"safety.tip_limit_m": 0.03}),
    ("stale_sensor", {"stale_from": 100}, {}, {"safety.stale_ticks": 5}),
    ("plant_fault", {"fault_at": 120}, {}, {}),
])
def test_each_trip(reason, plant_kw, ctrl_kw, cfg_kw, rigid_plant, pd_controller, lockstep_cfg, tmp_path):
    plant = rigid_plant(**plant_kw)
    cfg = lockstep_cfg(**cfg_kw)
    res = run(cfg, plant=plant, controller=pd_controller(**ctrl_kw), record_dir=tmp_path)
    cols = _check_stopped(res, plant, reason, tmp_path)
    assert res.summary["ticks"] < 1001                # stopped early
    assert np.all(np.isfinite(cols["tau"]))


def test_overrun_trip_in_real_time(rigid_plant, pd_controller, lockstep_cfg, tmp_path):
    # A controller that takes 3.5 periods per tick misses 3 deadlines each tick. It commands zero:
    # a loaded host's stall between wait() and read() must not let the hub run into theta_limit first.
    plant = rigid_plant()
    cfg = lockstep_cfg(**{"run.pace": "realtime", "run.rate_hz": 500.0, "safety.max_consecutive_missed": 9,
                          "run.rt_priority": 0, "run.lock_memory": False})
    res = run(cfg, plant=plant, controller=pd_controller(sleep_s=0.007, const=0.0), record_dir=tmp_path)
    _check_stopped(res, plant, "overrun", tmp_path)
    assert res.summary["timing"]["missed_deadlines"] >= 9


def test_signal_estop_in_process(rigid_plant, pd_controller, lockstep_cfg, tmp_path):
    def hook(n):
        if n == 200:
            os.kill(os.getpid(), signal.SIGTERM)
    plant = rigid_plant()
    res = run(lockstep_cfg(), plant=plant, controller=pd_controller(hook=hook), record_dir=tmp_path,
              install_signals=True)
    _check_stopped(res, plant, "signal SIGTERM", tmp_path)
    assert 200 <= res.summary["ticks"] <= 202
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL   # handler restored


def test_plant_error_mid_run_still_records(rigid_plant, pd_controller, lockstep_cfg, tmp_path):
    plant = rigid_plant(raise_at=300)
    with pytest.raises(PlantError):
        run(lockstep_cfg(), plant=plant, controller=pd_controller(), record_dir=tmp_path)
    (run_dir,) = list(tmp_path.iterdir())
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["stop_reason"] == "error: PlantError" and s["ticks"] == 300
    assert s["final_command_nm"] == 0.0 and plant.writes[-1] == 0.0 and plant.safe_stops >= 1
    assert len(read_ticks(run_dir)["t"]) == 300


def _sup(**kw):
    from rtctl.run.config import SafetySection
    plant_limit = kw.pop("plant", math.inf)
    return SafetySupervisor(SafetySection(**kw), plant_torque_limit_nm=plant_limit)


def _x(theta=0.0, theta_dot=0.0, z=0.0, zpp0=0.0, nis=float("nan")):
    return types.SimpleNamespace(theta=theta, theta_dot=theta_dot, z_tip=z, zpp0=zpp0, nis=nis)


def test_saturation_uses_the_smaller_limit():
    from rtctl.run.config import SafetySection
    s = SafetySupervisor(SafetySection(torque_limit_nm=1.0, slew_limit_nm_per_s=1e9), 0.4)
    assert s.limit(5.0, _x(), 0, 0.001) == 0.4
    assert s.limit(-5.0, _x(), 1, 0.001) == -0.4
    assert s.saturated_ticks == 2 and not s.tripped


def test_slew_limit_ramps():
    s = _sup(torque_limit_nm=1.0, slew_limit_nm_per_s=100.0)   # 0.1 N m per ms
    out = [s.limit(1.0, _x(), k, 0.001) for k in range(12)]
    assert out[0] == pytest.approx(0.1) and out[4] == pytest.approx(0.5)
    assert out[-1] == 1.0 and not s.tripped


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_nan_never_leaves_limit(bad):
    s = _sup()
    assert s.limit(bad, _x(), 7, 0.001) == 0.0
    assert s.tripped and s.reason == "nan_guard" and s.trip_tick == 7
    assert s.limit(0.3, _x(), 8, 0.001) == 0.0        # latched


def test_estop_flag_trips_next_sample():
    s = _sup()
    m = types.SimpleNamespace(seq=1, t=0.001, theta=0.0)
    assert s.check_sample(m, 1, 0, None)
    s.request_stop("signal SIGINT")
    m.seq, m.t = 2, 0.002
    assert not s.check_sample(m, 2, 0, None) and s.reason == "signal SIGINT"


def test_a_refused_write_is_a_plant_fault_and_the_final_state_unknown(rigid_plant, pd_controller, lockstep_cfg,
                                                                     tmp_path):
    """The device refuses writes and cannot say what it holds: plant_fault on that
    tick (its row recorded), final_command_nm unknown (null), never the last command."""
    class Dead(rigid_plant):
        def write(self, torque_nm):
            if self.reads >= 300:
                raise PlantError("test plant: link lost")
            return super().write(torque_nm)

    res = run(lockstep_cfg(), plant=Dead(), controller=pd_controller(), record_dir=tmp_path)
    s = json.loads((res.run_dir / "summary.json").read_text())
    assert s["stop_reason"] == "plant_fault" and "link lost" in s["stop_detail"]
    assert s["final_command_nm"] is None and math.isnan(res.summary["final_command_nm"])
    assert s["ticks"] == 300 and read_ticks(res.run_dir)["tick"][-1] == 299


@pytest.mark.parametrize("stalled", [False, True])
def test_a_plants_own_heartbeat_runs_every_tick(stalled, rigid_plant, pd_controller, lockstep_cfg, tmp_path):
    """The loop skips only the base class's no-op heartbeat: a plant that reloads a
    watchdog in it gets one call per tick, also behind the runner's delegating
    stall wrapper (which is not a Plant and forwards heartbeat to the plant)."""
    from rtctl.run.runner import StallSpec
    plant = rigid_plant()
    beats = []
    plant.heartbeat = types.MethodType(lambda self: beats.append(1), plant)
    stalls = StallSpec(probability=0.01, min_periods=1, max_periods=2, seed=3) if stalled else None
    res = run(lockstep_cfg(), plant=plant, controller=pd_controller(), record_dir=tmp_path, stalls=stalls)
    assert res.summary["stop_reason"] == "completed"
    assert len(beats) == res.summary["ticks"]
