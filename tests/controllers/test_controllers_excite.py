"""The `excite` identification controller: signals, segments, safe defaults."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rtctl.control.excite import ExciteParams, Excite, Excitation
from rtctl.control.factories import create_controller
from rtctl.core.errors import ConfigError
from rtctl.core.state import State

RATE = 1000.0


def _signal(p: ExciteParams, amp: float = 0.1):
    e = Excitation(p, amp, RATE)
    t = np.arange(int((p.quiet_s + p.excite_s + 1.0) * RATE)) / RATE
    return t, np.array([e(x) for x in t])


@pytest.mark.parametrize("signal", ["chirp", "multisine", "prbs", "steps"])
def test_each_signal_stays_within_amplitude_and_its_window(signal):
    p = ExciteParams(signal=signal, excite_s=8.0, quiet_s=0.5)
    t, e = _signal(p)
    assert np.max(np.abs(e)) <= 0.1 * (1 + 1e-12)
    assert np.max(np.abs(e)) > 0.05                        # and uses it
    assert np.all(e[t < 0.5] == 0.0)                       # rest first
    assert np.all(e[t >= 0.5 + 8.0] == 0.0)                # free decay after
    assert np.all(np.abs(e[(t > 0.5) & (t < 0.5 + 0.2 * p.fade_s)]) < 0.1 * 0.11)   # faded in


@pytest.mark.parametrize("signal,share", [("chirp", 0.85), ("multisine", 0.85), ("prbs", 0.7)])
def test_power_lies_in_the_band(signal, share):
    """Most of the power between f_min and f_max (the first two rotflex modes,
    3.3-21 Hz hub locked/free, are inside the default 0.5-35 Hz)."""
    p = ExciteParams(signal=signal, excite_s=20.0, quiet_s=0.0, fade_s=0.0)
    _, e = _signal(p)
    e = e[: int(20.0 * RATE)]
    f = np.fft.rfftfreq(len(e), 1.0 / RATE)
    P = np.abs(np.fft.rfft(e)) ** 2
    inside = P[(f >= p.f_min_hz * 0.8) & (f <= p.f_max_hz * 1.25)].sum() / P.sum()
    assert inside > share, inside            # (a PRBS is flat to f_max: sinc² lobes beyond)
    for mode in (3.3, 5.4, 20.4, 20.9):
        near = P[(f > mode * 0.9) & (f < mode * 1.1)].sum() / P.sum()
        assert near > 1e-3, (mode, near)                  # each mode gets excited


def test_defaults_scale_with_the_torque_limit_and_hold_the_start_angle():
    c = create_controller("excite")
    assert isinstance(c, Excite)
    c.configure_loop(RATE, 1.0)                   # the SRV02 + ROTFLEX preset: 1 N m (stall 1.28)
    assert c.amplitude == pytest.approx(0.1) and c.kp == pytest.approx(0.3) and c.kd == pytest.approx(0.03)
    c.configure_loop(RATE, 0.0563)                # a QUBE-Servo 3
    assert c.amplitude == pytest.approx(0.00563)
    c.reset()
    x = State(theta=0.3, theta_dot=0.0, theta_d=math.pi / 12)
    assert c.step(x, 0.0, 0.0) == 0.0             # holds where it starts (not theta_d), at rest
    x.theta = 0.31
    assert c.step(x, 0.1, 1e-3) == pytest.approx(-c.kp * 0.01)


def test_bad_params_are_one_line():
    with pytest.raises(ConfigError, match="f_min_hz"):
        create_controller("excite", {"f_min_hz": 40.0, "f_max_hz": 30.0})
    with pytest.raises(ConfigError, match="signal"):
        create_controller("excite", {"signal": "noise"})
    c = create_controller("excite", {"amplitude": 0.8})
    with pytest.raises(ConfigError, match="half the torque limit"):
        c.configure_loop(RATE, 1.0)
