"""hiftc-tuned's plan from a deflected start (`deflection_plan`, #20): a small step
released from a large initial deflection gets a longer min-jerk path."""

import math

import pytest

from rtctl.control.hiftc_tuned import create
from rtctl.control.reference import SmoothReference, deflection_time
from rtctl.core.state import State
from rtctl.study.scenarios import parse_scenarios
from rtctl.study.study import evaluate, run_one, study_config

L = 0.419          # the paper's link


def test_deflection_time_by_hand():
    # rho = |z| / (L |span|) <= ratio: the plan keeps its duration
    assert deflection_time(0.57, 0.0, L, 0.1, 0.25, 0.125) == 0.57
    assert deflection_time(0.57, 0.25 * L * 0.1, L, 0.1, 0.25, 0.125) == 0.57
    # beyond: + stretch ln(rho / ratio), either sign of the tip and of the step
    rho = 0.088 / (L * 0.1)
    want = 0.57 + 0.125 * math.log(rho / 0.25)
    for z, span in ((0.088, 0.1), (-0.088, 0.1), (0.088, -0.1)):
        assert deflection_time(0.57, z, L, span, 0.25, 0.125) == pytest.approx(want, rel=1e-15)
    # a step stays a step; no step, no ratio or a non-finite tip: unchanged
    assert deflection_time(0.0, 0.088, L, 0.1, 0.25, 0.125) == 0.0
    assert deflection_time(0.57, 0.088, L, 0.0, 0.25, 0.125) == 0.57
    assert deflection_time(0.57, 0.088, L, 0.1, 0.0, 0.125) == 0.57
    assert deflection_time(0.57, math.nan, L, 0.1, 0.25, 0.125) == 0.57


def test_a_retimed_plan_is_the_min_jerk_path_over_the_new_duration():
    r = SmoothReference("minjerk", 0.5)
    r.start(0.1, 0.3)
    r.retime(0.8)
    plan = SmoothReference("minjerk", 0.8)
    plan.start(0.1, 0.3)
    assert r.T == 0.8
    for t in (0.0, 0.2, 0.5, 0.79, 0.8, 2.0):
        assert r.at(t) == plan.at(t)
    step = SmoothReference("step", 0.5)
    step.retime(0.8)
    assert step.T == 0.0


def _first_tick(c, theta, theta_d, z_tip):
    c.reset()
    c.step(State(theta=theta, theta_d=theta_d, z_tip=z_tip), 0.0, 0.0)
    return c.plan_time_s


def test_the_controller_plans_from_the_first_ticks_deflection():
    on = create({"deflection_plan": True})
    off = create()
    assert not off.ext.deflection_plan                     # the shipped set: off
    assert _first_tick(off, 0.0, 0.1, 0.088) == 0.57
    T = _first_tick(on, 0.05, 0.15, 0.088)                 # span 0.1 rad from theta = 0.05
    assert T == pytest.approx(0.57 + 0.125 * math.log(0.088 / (L * 0.1) / 0.25), rel=1e-12)
    assert _first_tick(on, 0.0, math.pi / 12, 0.02) == 0.57   # rho 0.17: unchanged
    on.reset()
    assert on.plan_time_s == 0.57                          # reset: the shipped duration again
    # with rho <= ratio the switch changes nothing, tick for tick
    xs = [State(theta=1e-3 * k, theta_dot=0.01, theta_d=math.pi / 12, z_tip=0.02 - 1e-4 * k, zpp0=0.1)
          for k in range(50)]
    a, b = create({"deflection_plan": True}), create()
    assert [a.step(x, k * 1e-3, 1e-3 if k else 0.0) for k, x in enumerate(xs)] == \
           [b.step(x, k * 1e-3, 1e-3 if k else 0.0) for k, x in enumerate(xs)]


def test_a_small_step_from_88_mm_meets_the_criteria_with_the_plan():
    # #20: theta_d = 0.1 rad released from +88 mm overshot 6.8-7.4 % (bound 5 %)
    s = parse_scenarios({"scenario": [{"name": "small-step-88", "theta_d": 0.1, "initial_tip_m": 0.088,
                                       "faults": "none", "duration_s": 3.0}]}, "t")[0]
    base = study_config("paper-sim")
    off = run_one((s, "hiftc-tuned", False, None, None, base))
    on = run_one((s, "hiftc-tuned", False, None, {"deflection_plan": True}, base))
    assert off.metrics["overshoot_pct"] > 5.0
    ok, failed = evaluate(on.metrics, s, on.stop_reason)
    assert ok, failed
    assert on.metrics["overshoot_pct"] < 3.0
