"""BC (44) and PDC (43) with the paper's gains, hand-computed."""

import math

import pytest

from rtctl.control.factories import create_controller
from rtctl.core.state import State


def test_pdc_43():
    c = create_controller("pdc")
    x = State(theta=0.1, theta_dot=0.5, theta_d=math.pi / 12)
    # tau = -kd theta_dot - kp theta_e, kd = 2, kp = 8
    assert c.step(x, 0.0, 0.0) == pytest.approx(-2 * 0.5 - 8 * (0.1 - math.pi / 12), rel=1e-15)
    assert c.step(x, 0.0, 0.0) == pytest.approx(0.2943951023931953, rel=1e-14)


def test_bc_44():
    c = create_controller("bc")
    x = State(theta=0.1, theta_dot=0.5, theta_d=math.pi / 12, z_tip=0.02)
    th_e = 0.1 - math.pi / 12
    u_a = 0.5 + 0.05 * th_e
    # tau = -k u_a - (k1 + T) z_L - I beta2 theta_dot - k_theta theta_e
    want = -0.09 * u_a - (0.1 + 0.1) * 0.02 - 0.0038 * 0.05 * 0.5 - 5.0 * th_e
    assert c.step(x, 0.0, 0.0) == pytest.approx(want, rel=1e-15)
    assert want == pytest.approx(0.7606300, abs=1e-6)   # by hand: -0.044272 - 0.004 - 0.000095 + 0.808997
    assert [s.name for s in c.signals] == ["u_a"] and c.u_a == pytest.approx(u_a)   # its one recorded internal


def test_params_override():
    c = create_controller("pdc", {"kp": 1.0, "kd": 0.0})
    assert c.step(State(theta=0.5), 0.0, 0.0) == -0.5
