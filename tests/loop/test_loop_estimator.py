"""The estimator against known signals and the filter's designed transfer function."""

from __future__ import annotations

import cmath
import math
import random

import numpy as np
import pytest

from rtctl.run.config import EstimatorSection, load_run_config
from rtctl.control.reference import SetPoint
from rtctl.core.errors import ConfigError
from rtctl.estimation.estimator import Estimator, FilteredDerivative, LowPass2
from rtctl.core.plant import Measurement, PlantInfo, StrainCalibration


def designed_response(A: float, w: float, h: float) -> complex:
    """Tustin discretisation of A s/(s+A) evaluated on the unit circle."""
    z = cmath.exp(1j * w * h)
    return 2 * A * (1 - 1 / z) / ((2 + A * h) - (2 - A * h) / z)


def test_ramp_slope_exact_with_jittered_dt():
    # The fixed point y = a holds for every step h: feed the measured h each call.
    d = FilteredDerivative(150.0)
    rng = random.Random(3)
    d.update(-0.3, 0.0)
    t = 0.0
    for _ in range(3000):
        h = 0.001 * (0.5 + rng.random())
        t += h
        y = d.update(2.5 * t - 0.3, h)
    assert y == pytest.approx(2.5, rel=1e-9)


def test_a_long_step_never_flips_the_velocity_estimate():
    """After a host stall (a 30 ms step at A = 150: A h = 4.5) Tustin's pole
    (2 - Ah)/(2 + Ah) = -0.38 would report a hub that stopped as moving
    backwards; the long-step update decays the old estimate by e^(-Ah) and adds
    the mean slope over the step."""
    d = FilteredDerivative(150.0)
    d.update(0.0, 0.0)
    x = 0.0
    for _ in range(200):                      # moving at 2 rad/s, 1 kHz
        x += 0.002
        y = d.update(x, 0.001)
    assert y == pytest.approx(2.0, rel=1e-6)
    y = d.update(x, 0.030)                    # stalled 30 ms; the hub stood still meanwhile
    assert y == pytest.approx(2.0 * math.exp(-4.5), rel=1e-12) and y > 0.0
    d2 = FilteredDerivative(150.0)
    d2.update(0.0, 0.0)
    assert d2.update(0.06, 0.030) == pytest.approx((1 - math.exp(-4.5)) * 2.0)   # the slope over the step
    # ramps stay exact through long steps too
    d3 = FilteredDerivative(150.0)
    d3.update(0.0, 0.0)
    t = 0.0
    for h in [0.001] * 300 + [0.025] + [0.001] * 5 + [0.04]:
        t += h
        y = d3.update(2.5 * t, h)
    assert y == pytest.approx(2.5, rel=1e-9)


@pytest.mark.parametrize("A, f_hz", [(150.0, 4.0), (150.0, 25.0), (50.0, 4.0), (150.0, 150.0)])
def test_sine_gain_and_phase_match_design(A, f_hz):
    h = 1e-3
    w = 2 * math.pi * f_hz
    d = FilteredDerivative(A)
    n = 6000
    k = np.arange(n)
    x = np.sin(w * k * h)
    y = np.array([d.update(float(xi), h if i else 0.0) for i, xi in enumerate(x)])
    # fit the steady-state response (second half) to a sin + b cos
    sel = k >= n // 2
    M = np.column_stack([np.sin(w * k[sel] * h), np.cos(w * k[sel] * h)])
    a, b = np.linalg.lstsq(M, y[sel], rcond=None)[0]
    measured = complex(a, b)           # y = Im(H e^{jwt}) → a + jb = H
    H = designed_response(A, w, h)
    assert abs(measured) == pytest.approx(abs(H), rel=1e-6)
    assert cmath.phase(measured) == pytest.approx(cmath.phase(H), abs=1e-6)
    # And the design is close to the continuous filter below ~1/10 of Nyquist.
    Hc = A * 1j * w / (1j * w + A)
    if w < 0.1 * math.pi / h:
        assert abs(H) == pytest.approx(abs(Hc), rel=0.01)
        assert math.degrees(cmath.phase(H)) == pytest.approx(math.degrees(cmath.phase(Hc)), abs=1.0)


def test_phase_lag_at_first_mode_as_documented():
    # docs: A = 150 rad/s, first mode ≈ 25 rad/s → lag vs the true derivative ≈ 9.5°, gain ≈ 0.986
    H = designed_response(150.0, 25.0, 1e-3)
    lag = 90.0 - math.degrees(cmath.phase(H))
    assert lag == pytest.approx(math.degrees(math.atan(25 / 150)), abs=0.2)
    assert abs(H) / 25.0 == pytest.approx(150 / math.hypot(150, 25), rel=2e-3)


def _info(*sensors, cal=StrainCalibration(2.0, 0.1, 0.05)):
    return PlantInfo(name="p", kind="test", sensors=sensors, torque_limit_nm=1.0, strain=cal)


def test_sources_and_strain_calibration():
    e = Estimator(EstimatorSection(), _info("theta", "theta_dot", "strain_v"))
    assert e.use_tach
    SetPoint(0.26).write(e.state)            # θ_d is the reference block's, not the estimator's
    e.reset()
    m = Measurement(t=0.0, theta=0.1, theta_dot=0.7, strain_v=0.6)
    x = e.update(m, 0.0, 0.0)
    assert x.theta_dot == 0.7 and x.theta_d == 0.26 and x is e.state
    assert x.zpp0 == pytest.approx((0.6 - 0.1) * 2.0)
    assert x.z_tip == pytest.approx((0.6 - 0.1) * 2.0 * 0.05)
    # config overrides win over the plant's calibration
    e2 = Estimator(EstimatorSection(offset_v=0.0, velocity="differentiator"),
                   _info("theta", "theta_dot", "strain_v"))
    assert not e2.use_tach
    assert e2.update(m, 0.0, 0.0).zpp0 == pytest.approx(1.2)


def test_tip_sensor_preferred_then_strain_fallback():
    e = Estimator(EstimatorSection(), _info("theta", "z_tip", "strain_v"))
    x = e.update(Measurement(theta=0.0, z_tip=0.004, strain_v=0.6), 0.0, 0.0)
    assert x.z_tip == 0.004 and x.zpp0 == pytest.approx(1.0)
    x = e.update(Measurement(theta=0.0, z_tip=math.nan, strain_v=0.6), 0.001, 0.001)
    assert x.z_tip == pytest.approx(0.05)          # fell back to the gauge
    e3 = Estimator(EstimatorSection(), _info("theta", "z_tip"))
    x = e3.update(Measurement(theta=0.0, z_tip=0.01), 0.0, 0.0)
    assert x.zpp0 == pytest.approx(0.01 / 0.05)    # z''(0) from z(L) via the mode-shape ratio


def test_missing_sensor_is_nan_not_hidden():
    e = Estimator(EstimatorSection(), _info("theta", "strain_v"))
    x = e.update(Measurement(theta=0.0, strain_v=math.nan), 0.0, 0.0)
    assert math.isnan(x.z_tip)                     # the safety supervisor trips on it


def test_impossible_source_is_a_config_error():
    with pytest.raises(ConfigError, match="tachometer"):
        Estimator(EstimatorSection(velocity="tachometer"), _info("theta"))
    with pytest.raises(ConfigError, match="strain"):
        Estimator(EstimatorSection(deflection="strain"), _info("theta", "z_tip"))


# -- the strain low-pass (2nd-order Butterworth, Tustin) ----------------------

def lowpass_designed(fc_hz: float, w: float, h: float) -> complex:
    """Tustin of wc^2/(s^2 + sqrt(2) wc s + wc^2) on the unit circle: s = (2/h) tanh(jwh/2)."""
    wc = 2 * math.pi * fc_hz
    s = (2 / h) * (1 - cmath.exp(-1j * w * h)) / (1 + cmath.exp(-1j * w * h))
    return wc * wc / (s * s + math.sqrt(2) * wc * s + wc * wc)


def _steady_response(filt_update, w: float, h: float, n: int = 8000) -> complex:
    k = np.arange(n)
    x = np.sin(w * k * h)
    y = np.array([filt_update(float(xi), h if i else 0.0) for i, xi in enumerate(x)])
    sel = k >= n // 2
    M = np.column_stack([np.sin(w * k[sel] * h), np.cos(w * k[sel] * h)])
    a, b = np.linalg.lstsq(M, y[sel], rcond=None)[0]
    return complex(a, b)


@pytest.mark.parametrize("fc, f_hz", [(12.0, 3.3), (12.0, 12.0), (12.0, 20.7), (12.0, 57.0), (20.0, 5.0)])
def test_lowpass_gain_and_phase_match_design(fc, f_hz):
    h = 1e-3
    w = 2 * math.pi * f_hz
    lp = LowPass2(fc)
    measured = _steady_response(lp.update, w, h)
    H = lowpass_designed(fc, w, h)
    assert abs(measured) == pytest.approx(abs(H), rel=1e-6)
    assert cmath.phase(measured) == pytest.approx(cmath.phase(H), abs=1e-6)
    # the continuous Butterworth: |H| = 1/sqrt(1 + (f/fc)^4), phase -atan2(sqrt2 f/fc, 1 - (f/fc)^2)
    r = f_hz / fc
    Hc_mag = 1 / math.sqrt(1 + r ** 4)
    Hc_ph = -math.atan2(math.sqrt(2) * r, 1 - r * r)
    if w < 0.1 * math.pi / h:
        assert abs(H) == pytest.approx(Hc_mag, rel=0.01)
        assert math.degrees(cmath.phase(H)) == pytest.approx(math.degrees(Hc_ph), abs=1.0)


def test_lowpass_documented_numbers_for_rotflex():
    # docs/loop.md: 12 Hz corner at 1 kHz; mode 1 (3.3 Hz) passes at 0.997 with 22.8 deg lag,
    # mode 2 (20.7 Hz) is cut to 0.318, the 57 Hz chatter to 0.043.
    h = 1e-3
    g = lambda f: abs(lowpass_designed(12.0, 2 * math.pi * f, h))
    lag1 = -math.degrees(cmath.phase(lowpass_designed(12.0, 2 * math.pi * 3.3, h)))
    assert g(3.3) == pytest.approx(0.997, abs=2e-3) and lag1 == pytest.approx(22.8, abs=0.3)
    assert g(20.7) == pytest.approx(0.318, abs=0.005)
    assert g(57.0) == pytest.approx(0.043, abs=0.002)


def test_lowpass_step_overshoot_is_butterworths_and_dc_gain_one():
    # zeta = 1/sqrt2: step overshoot exp(-pi zeta/sqrt(1 - zeta^2)) = exp(-pi) = 4.32 %
    lp = LowPass2(12.0)
    assert lp.update(0.0, 0.0) == 0.0
    y = [lp.update(1.0, 1e-4) for _ in range(20000)]    # 10 kHz: close to the continuous filter
    assert max(y) - 1.0 == pytest.approx(math.exp(-math.pi), rel=0.01)
    assert y[-1] == pytest.approx(1.0, abs=1e-9)


def test_lowpass_starts_at_rest_on_its_first_sample_and_holds_on_repeats():
    lp = LowPass2(12.0)
    assert lp.update(0.088, 0.0) == 0.088               # an initial deflection: no start-up transient
    assert all(lp.update(0.088, 1e-3) == pytest.approx(0.088, rel=1e-12) for _ in range(50))
    y = lp.update(0.0, 1e-3)
    assert lp.update(5.0, 0.0) == y                     # h = 0: a repeated sample, hold


def _gauge_estimator(scope):
    cfg = EstimatorSection(strain_lowpass_hz=12.0, strain_lowpass_scope=scope)
    return Estimator(cfg, _info("theta", "strain_v", cal=StrainCalibration(1.0, 0.0, 0.0585)))


@pytest.mark.parametrize("scope", ["tip", "all"])
def test_estimator_lowpass_removes_mode2_from_tip_estimate(scope):
    # strain = static curvature + a 20.7 Hz (mode 2) part; z(L) = z''(0) L^2/3 after the filter
    h, w2 = 1e-3, 2 * math.pi * 20.7
    e = _gauge_estimator(scope)
    zt, zp = [], []
    for k in range(4000):
        sv = 0.3 + 0.5 * math.sin(w2 * k * h)
        x = e.update(Measurement(theta=0.0, strain_v=sv), k * h, h if k else 0.0)
        zt.append(x.z_tip)
        zp.append(x.zpp0)
    k = np.arange(2000, 4000)
    M = np.column_stack([np.ones(k.size), np.sin(w2 * k * h), np.cos(w2 * k * h)])

    def fit(y):                        # (mean, amplitude) of y = c + a sin + b cos
        c, a, b = np.linalg.lstsq(M, np.array(y[2000:]), rcond=None)[0]
        return c, math.hypot(a, b)

    amp = 0.5 * abs(lowpass_designed(12.0, w2, h))
    c, a = fit(zt)
    assert a == pytest.approx(amp * 0.0585, rel=1e-6)
    assert c == pytest.approx(0.3 * 0.0585, rel=1e-6)
    assert fit(zp)[1] == pytest.approx(0.5 if scope == "tip" else amp, rel=1e-6)
    assert "12 Hz" in e.sources["strain_lowpass"]


def test_lowpass_corner_must_be_below_nyquist():
    with pytest.raises(ConfigError, match="estimator.strain_lowpass_hz"):
        load_run_config("rotflex", {"run.rate_hz": 500.0, "estimator.strain_lowpass_hz": 250.0})
    with pytest.raises(ConfigError, match="strain_lowpass_scope"):
        load_run_config("rotflex", {"estimator.strain_lowpass_scope": "both"})
