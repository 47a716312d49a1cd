"""The tuned HIFTC's pieces: reference path, strain filter, gain file, overrides."""

import math

import pytest

from rtctl.control.gains import hiftc_gains
from rtctl.control.hiftc_tuned import TunedExtensions, create, effective_gains, tuned_config
from rtctl.control.reference import SmoothReference
from rtctl.control.factories import create_controller
from rtctl.core.errors import ConfigError
from rtctl.core.state import State


def test_minjerk_endpoints_derivatives_and_peak():
    r = SmoothReference("minjerk", 0.5)
    r.start(0.0, math.pi / 12)
    assert r.at(0.0) == (0.0, 0.0, 0.0)
    assert r.at(0.5) == (math.pi / 12, 0.0, 0.0)
    assert r.at(0.25)[0] == pytest.approx(math.pi / 24)          # symmetric: half way at T/2
    h = 1e-6
    for t in (0.05, 0.2, 0.41):
        p0, v0, a0 = r.at(t)
        p1, v1, _ = r.at(t + h)
        assert (p1 - p0) / h == pytest.approx(v0, rel=1e-4)
        assert (v1 - v0) / h == pytest.approx(a0, rel=1e-3, abs=1e-6)
    s = (3 - math.sqrt(3)) / 6
    assert abs(r.at(s * 0.5)[2]) == pytest.approx(r.peak_acceleration(), rel=1e-9)
    assert r.peak_acceleration() == pytest.approx(10 / math.sqrt(3) * (math.pi / 12) / 0.25)
    step = SmoothReference("step", 0.5)
    step.start(0.0, 1.0)
    assert step.at(0.0) == (1.0, 0.0, 0.0)


def test_effective_gains_of_the_paper_set_by_hand():
    g = hiftc_gains(None, base="paper")
    e = effective_gains(g)
    z1 = 1.0 + (0.3 ** 2 / 1.2) / (4 * 0.8)          # k + h0^2/r(0)/(4 delta)
    assert e["z1"] == pytest.approx(z1)
    assert e["kp_nm_per_rad"] == pytest.approx(z1 * 0.05)
    assert e["kd_nm_s_per_rad"] == pytest.approx(z1 * 1.0)


def test_tuned_file_loads_and_overrides_validate():
    g, ext = tuned_config()
    assert g.sign == "stabilising" and g.inverse == "exact" and g.leak_target == "initial"
    assert ext.strain_feedback and ext.reference == "minjerk"
    c = create({"beta2": 10.0, "strain_gain": 0.0})
    assert c.gains.beta2 == 10.0 and c.ext.strain_gain == 0.0
    assert create_controller("hiftc").name == "hiftc-tuned"
    with pytest.raises(ConfigError, match="unknown key"):
        create({"gain": 1.0})
    with pytest.raises(ConfigError, match="reference"):
        create({"reference": "sine"})
    with pytest.raises(ConfigError, match="strain_corner_rad_s"):
        create({"strain_corner_rad_s": 0.0})


def test_strain_filter_is_G_over_s_plus_a():
    # Hold a constant root curvature: the filter output tends to G/a * z''(0).
    c = create({"strain_gain": 100.0, "strain_corner_rad_s": 10.0, "strain_reference": False,
                "feedforward": False})
    x = State(theta=0.0, theta_d=0.0, zpp0=0.5)
    c.reset()
    dt = 1e-3
    for k in range(5000):
        c.step(x, k * dt, dt if k else 0.0)
    assert c.strain_state == pytest.approx(100.0 / 10.0 * 0.5, rel=1e-6)
    assert c.tau_strain == pytest.approx(c.ext.EI_nom * 5.0, rel=1e-6)
    # after one time constant from zero: 1 - e^{-1} of the final value (Tustin, 1 kHz)
    c.reset()
    for k in range(101):
        c.step(x, k * dt, dt if k else 0.0)
    assert c.strain_state == pytest.approx(5.0 * (1 - math.exp(-1.0)), rel=2e-3)


def test_extensions_off_is_the_paper_law():
    """With every extension off the tuned class computes the same command as HIFTC."""
    off = {"reference": "step", "feedforward": False, "strain_feedback": False, "integral_rate": 0.0}
    g, _ = tuned_config()
    from rtctl.control.hiftc import HIFTC
    a = create(off)
    b = HIFTC(g)
    a.reset()
    b.reset()
    for k in range(50):
        x = State(theta=0.01 * k, theta_dot=0.1, theta_d=math.pi / 12, z_tip=1e-3, zpp0=0.02)
        assert a.step(x, k * 1e-3, 1e-3 if k else 0.0) == pytest.approx(b.step(x, k * 1e-3, 1e-3 if k else 0.0))
    assert TunedExtensions().reference == "minjerk"


def test_integral_in_u_a_and_its_clamp():
    """A constant error e integrates to e*t inside u_a, clamped at integral_limit_rad/λ_i."""
    c = create({"reference": "step", "strain_feedback": False, "integral_rate": 5.0,
                "integral_limit_rad": 0.01})
    c.reset()
    x = State(theta=0.0, theta_d=0.001)           # e = -0.001 rad
    dt = 1e-3
    for k in range(501):
        c.step(x, k * dt, dt if k else 0.0)
    assert c._ie == pytest.approx(-0.001 * 0.5, rel=1e-9)
    for k in range(501, 5001):
        c.step(x, k * dt, dt)
    assert c._ie == pytest.approx(-0.01 / 5.0)    # clamped: abs(λ_i ∫e) <= 0.01 rad


def test_reference_bridge_starts_at_the_measured_state_and_rejoins_the_plan():
    r = SmoothReference("minjerk", 0.5)
    r.start(0.0, math.pi / 12)
    plan = SmoothReference("minjerk", 0.5)
    plan.start(0.0, math.pi / 12)
    t0, T = 0.2, 0.3
    r.bridge(t0, 0.3, -2.0, T)              # measured theta, theta_dot after a stall
    th, thd, _ = r.at(t0)
    assert th == pytest.approx(0.3) and thd == pytest.approx(-2.0)
    h = 1e-6
    for t in (0.25, 0.33, 0.45):            # derivatives by finite differences
        p0, v0, a0 = r.at(t)
        p1, v1, _ = r.at(t + h)
        assert (p1 - p0) / h == pytest.approx(v0, rel=1e-4, abs=1e-6)
        assert (v1 - v0) / h == pytest.approx(a0, rel=1e-3, abs=1e-3)
    for t in (t0 + T, 0.6, 1.0):            # rejoined: exactly the plan again
        assert r.at(t) == plan.at(t)
