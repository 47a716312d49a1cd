"""Criteria evaluation on hand-made trajectories (rtctl.run.metrics + rtctl.study.study)."""

import math

import numpy as np
import pytest

from rtctl.run.metrics import compute_metrics
from rtctl.study.scenarios import Scenario
from rtctl.study.study import criteria, evaluate

TD = math.pi / 12


def traj(tau_s=0.1, overshoot=0.0, tip0=0.0, tip_rate=5.0, wiggle_t=None, T=10.0, dt=1e-3, torque=0.3):
    """θ: first-order approach with time constant tau_s plus an optional decaying
    overshoot bump; z(L): tip0 e^{-tip_rate t} cos(25 t) (+ a late 1.5 mm blip at wiggle_t)."""
    t = np.arange(0.0, T + dt / 2, dt)
    th = TD * (1 - np.exp(-t / tau_s)) + overshoot * TD * np.exp(-((t - 0.5) / 0.1) ** 2)
    z = tip0 * np.exp(-tip_rate * t) * np.cos(25 * t)
    if wiggle_t is not None:
        z = z + 1.5e-3 * ((t > wiggle_t) & (t < wiggle_t + 0.01))
    tau = torque * np.exp(-t)
    return compute_metrics(t, th, TD, z, tau)


def small():
    return Scenario(name="s", initial_tip_m=0.0)


def large():
    return Scenario(name="l", initial_tip_m=0.088)


def test_settling_time_of_first_order_matches_closed_form():
    m = traj(tau_s=0.1)
    # |θ − θ_d| = θ_d e^{−t/τ} ≤ 0.02 θ_d  ⇔  t ≥ τ ln 50 = 0.391 s
    assert m["settling_time_s"] == pytest.approx(0.1 * math.log(50), abs=2e-3)
    ok, failed = evaluate(m, small())
    assert ok, failed


def test_slow_settling_fails_small_but_passes_large():
    m = traj(tau_s=0.25)               # 0.978 s: > 0.7, < 1.2
    ok, failed = evaluate(m, small())
    assert not ok and any(f.startswith("settling_time_s") for f in failed)
    ok, failed = evaluate(m, large())
    assert ok, failed


def test_overshoot_bounds_2_and_5_percent():
    m = traj(tau_s=0.05, overshoot=0.03)
    assert 2.5 < m["overshoot_pct"] < 3.5
    assert not evaluate(m, small())[0]
    assert evaluate(m, large())[0]


def test_tip_bounds():
    # 88 mm decaying at 3/s: 88 e^{-4.5} = 0.98 mm at 1.5 s (< 2 mm), 88 e^{-7.5} = 0.049 mm at 2.5 s
    m = traj(tip0=0.088, tip_rate=3.0)
    assert m["max_abs_tip_after_1p5s_m"] == pytest.approx(0.088 * math.exp(-4.5), rel=0.05)
    assert evaluate(m, large())[0]
    # decaying at 2/s: 4.4 mm at 1.5 s → fails the 2 mm bound
    m = traj(tip0=0.088, tip_rate=2.0)
    ok, failed = evaluate(m, large())
    assert not ok and any(f.startswith("max_abs_tip_after_1p5s_m") for f in failed)
    # a late 1.5 mm blip after 2.5 s breaks both groups' tip bounds
    m = traj(wiggle_t=5.0)
    assert not evaluate(m, small())[0]
    assert not evaluate(m, large())[0]


def test_torque_limit_and_stopped_runs_fail():
    m = traj(torque=1.2)
    ok, failed = evaluate(m, small())
    assert not ok and any(f.startswith("peak_abs_torque_nm") for f in failed)
    assert evaluate(traj(torque=1.2), Scenario(name="x", torque_limit_nm=1.5))[0]
    ok, failed = evaluate(traj(), small(), stop_reason="safety: theta limit")
    assert not ok and failed[-1].startswith("stopped")


def test_never_settled_is_a_fail_not_a_crash():
    t = np.arange(0, 10.001, 1e-3)
    m = compute_metrics(t, 0.5 * TD * np.ones_like(t), TD, 0 * t, 0 * t)
    assert m["settling_time_s"] is None
    ok, failed = evaluate(m, small())
    assert not ok and "never" in failed[0]


def test_criteria_table_is_complete():
    c = criteria()
    assert c["applies_to"] == "hiftc-tuned"
    small_c, large_c = c["initial_tip_below_0.05m"], c["initial_tip_0.05m_and_above"]
    assert small_c["settling_time_s"] == {"op": "<=", "bound": 0.7}
    assert small_c["overshoot_pct"]["bound"] == 2.0
    assert small_c["max_abs_tip_after_1p5s_m"] == {"op": "<", "bound": 1e-3}
    assert large_c["settling_time_s"]["bound"] == 1.2 and large_c["overshoot_pct"]["bound"] == 5.0
    assert large_c["max_abs_tip_after_1p5s_m"]["bound"] == 2e-3
    assert large_c["max_abs_tip_after_2p5s_m"]["bound"] == 1e-3
    assert small_c["steady_state_error_rad"]["bound"] == large_c["steady_state_error_rad"]["bound"] == 3e-3
