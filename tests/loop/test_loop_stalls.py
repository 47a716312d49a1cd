"""Host-stall injection in lockstep (runner StallSpec) and HIFTC's overrun recovery.

The stall pattern of docs/loop.md: after 2 % of ticks the next 5-60 periods are
skipped with the torque held (as a stalled real-time run does). Without overrun
recovery hiftc-tuned trips tip_limit on it; with it, it completes and settles.
"""

import dataclasses

import numpy as np
import pytest

from rtctl.core.errors import ConfigError
from rtctl.run.runner import StallSpec, run
from rtctl.study.scenarios import load_scenarios
from rtctl.study.study import run_config

PAPER = load_scenarios("paper")[0]      # 88 mm initial tip, paper faults, hysteresis, 1 kHz


def _run(controller, spec, params=None, duration=None):
    s = PAPER if duration is None else dataclasses.replace(PAPER, duration_s=duration)
    cfg = run_config(s, controller, params=params)
    return run(cfg, record_dir=None, telemetry=None, realtime_tuning=False, stalls=spec)


def test_stalls_are_deterministic_and_skip_grid_points():
    spec = StallSpec(seed=7, until_s=1.0)
    a = _run("pdc", spec, duration=2.0)
    b = _run("pdc", spec, duration=2.0)
    assert np.array_equal(a.col("theta"), b.col("theta"))
    missed = a.col("missed")
    tick, t = a.col("tick"), a.col("t")
    assert missed.sum() > 0 and (missed[t > 1.0 + 0.061] == 0).all()       # none after until_s
    # each stall: the grid index and the plant time jump by 1 + skipped periods
    assert np.array_equal(np.diff(tick), 1 + missed[1:])
    assert np.allclose(np.diff(t), (1 + missed[1:]) * 1e-3)
    assert np.all((missed == 0) | ((missed >= 5) & (missed <= 60)))
    assert len(tick) + missed.sum() == 2001                                # the grid is covered


def test_stall_spec_is_validated():
    with pytest.raises(ConfigError):
        StallSpec(probability=1.5)
    with pytest.raises(ConfigError):
        StallSpec(min_periods=10, max_periods=5)


@pytest.mark.parametrize("seed", [1, 3, 4])
def test_hiftc_tuned_survives_stalls_and_resettles(seed):
    r = _run("hiftc-tuned", StallSpec(seed=seed, until_s=6.0))
    assert r.stop_reason == "completed"
    assert r.col("missed").sum() > 1000                                  # ~40 % of the time stalled
    t = r.col("t")
    tail = t > 8.0
    assert np.max(np.abs(r.col("theta")[tail] - PAPER.theta_d)) < 3e-3   # back in the 2 % band
    assert np.max(np.abs(r.col("z_tip")[tail])) < 1e-3
    assert np.max(np.abs(r.col("v_cmd"))) < 10.0                          # no wind-up of the inverse


def test_without_overrun_recovery_the_same_stalls_trip():
    r = _run("hiftc-tuned", StallSpec(seed=3, until_s=6.0),
             params={"overrun_recovery": False, "saturation_freeze": False})
    assert r.stop_reason == "tip_limit"
