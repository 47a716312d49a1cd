"""hiftc-tuned's band-pass mode damper (`mode_damping_gain`, #20 item 5): off it changes
nothing; on it adds EI k_m BP(z''(0) - z''_r(0)), BP = scipy.signal.iirpeak at the loop rate
(optionally without its zero at Nyquist, and with k_m scaled by the loop rate)."""

import math

import numpy as np
import pytest
from scipy.signal import freqz, iirpeak, lfilter

from rtctl.control.hiftc_tuned import create
from rtctl.core.errors import ConfigError
from rtctl.core.state import State

RATE = 1000.0
EI = 0.1663


def _ticks(n=400, f_hz=57.0):
    # the hub at rest on its set-point (theta_r = theta_d: no reference strain), a root
    # curvature oscillating at the damper's centre
    return [State(theta=0.0, theta_d=0.0, z_tip=0.0, zpp0=0.02 * math.sin(2 * math.pi * f_hz * k / RATE))
            for k in range(n)]


def _run(params, rate=RATE):
    c = create({"EI_nom": EI, **params})
    c.configure_loop(rate, 1.0)
    c.reset()
    v, tau = [], []
    for k, x in enumerate(_ticks()):
        v.append(c.step(x, k / rate, 1.0 / rate if k else 0.0))
        tau.append(c.tau_mode)
    return c, v, tau


def test_off_by_default_and_its_other_keys_change_nothing():
    c = create()
    assert c.ext.mode_damping_gain == 0.0                  # the shipped set: off
    _, v0, tau0 = _run({})
    _, v1, tau1 = _run({"mode_damping_hz": 80.0, "mode_damping_q": 5.0,
                        "mode_damping_hold_lead_rate_hz": 500.0, "mode_damping_rate_exponent": 1.0})
    assert v0 == v1                                        # to the bit
    assert tau0 == tau1 == [0.0] * len(tau0)


def test_on_it_is_the_scipy_band_pass_of_the_root_strain():
    k_m, f0, q = 0.8, 57.0, 2.0
    _, _, tau = _run({"mode_damping_gain": k_m, "mode_damping_hz": f0, "mode_damping_q": q})
    zpp = np.array([x.zpp0 for x in _ticks()])
    b, a = iirpeak(f0, q, fs=RATE)
    want = EI * k_m * lfilter(b, a, zpp)
    assert np.max(np.abs(np.array(tau) - want)) <= 1e-12 * np.max(np.abs(want))
    # at its centre, in steady state: unit gain, zero phase — the torque in phase with the strain
    late = slice(300, None)
    assert np.array(tau)[late] == pytest.approx(EI * k_m * zpp[late], abs=1e-3 * EI * k_m * 0.02)


def test_hold_lead_drops_the_zero_at_nyquist():
    # iirpeak's numerator b0 (1 - 1/z)(1 + 1/z) becomes 2 b0 (1 - 1/z): the response is the band-pass's
    # divided by (1 + 1/z)/2 = cos(w h/2) exp(-j w h/2), i.e. it leads by the hold's half period
    k_m, f0, q = 0.8, 57.0, 2.0
    on = {"mode_damping_gain": k_m, "mode_damping_hz": f0, "mode_damping_q": q}
    _, _, tau = _run({**on, "mode_damping_hold_lead_rate_hz": RATE})
    # below its rate the band-pass keeps the zero
    assert _run({**on, "mode_damping_hold_lead_rate_hz": 1.5 * RATE})[1:] == _run(on)[1:]
    zpp = np.array([x.zpp0 for x in _ticks()])
    b, a = iirpeak(f0, q, fs=RATE)
    assert b[1] == 0.0 and b[2] == -b[0]
    want = EI * k_m * lfilter([2.0 * b[0], -2.0 * b[0], 0.0], a, zpp)
    assert np.max(np.abs(np.array(tau) - want)) <= 1e-12 * np.max(np.abs(want))
    w = 2.0 * np.pi * np.array([20.0, 57.0, 110.0]) / RATE
    _, h0 = freqz(b, a, worN=w)
    _, h1 = freqz([2.0 * b[0], -2.0 * b[0], 0.0], a, worN=w)
    assert h1 * np.cos(w / 2) * np.exp(-0.5j * w) == pytest.approx(h0, rel=1e-12)


def test_the_rate_exponent_scales_the_gain_from_1_khz():
    # k_m (f / 1 kHz)^p: at 1 kHz k_m itself, at 500 Hz with p = 1 half of it (both exact in binary)
    on = {"mode_damping_gain": 2.0, "mode_damping_hz": 57.0}
    assert _run({**on, "mode_damping_rate_exponent": 1.0})[1:] == _run(on)[1:]
    half = _run({**on, "mode_damping_rate_exponent": 1.0}, rate=500.0)
    assert half[1:] == _run({**on, "mode_damping_gain": 1.0}, rate=500.0)[1:]
    assert max(map(abs, half[2])) > 0.0


def test_a_centre_above_nyquist_is_a_one_line_error():
    c = create({"mode_damping_gain": 1.0, "mode_damping_hz": 300.0})
    with pytest.raises(ConfigError, match="mode_damping_hz"):
        c.configure_loop(500.0, 1.0)
    create({"mode_damping_hz": 300.0}).configure_loop(500.0, 1.0)     # off: not checked
