"""rtctl.run.metrics on hand-made trajectories with known answers."""

import math

import numpy as np
import pytest

from rtctl.run.metrics import compute_metrics


def test_first_order_step_known_values():
    # theta = θd (1 - e^{-t/τ}) reaches the 2 % band at t = τ ln 50.
    t = np.arange(0, 10.0, 1e-3)
    tau_c, td = 0.2, math.pi / 12
    theta = td * (1 - np.exp(-t / tau_c))
    z = 0.01 * np.exp(-t) * np.cos(20 * t)
    tau = np.full_like(t, 0.5)
    m = compute_metrics(t, theta, td, z, tau)
    assert m["overshoot_pct"] == 0.0
    assert m["settling_time_s"] == pytest.approx(tau_c * math.log(50), abs=2e-3)
    assert m["steady_state_error_rad"] < 1e-12
    assert m["max_abs_tip_m"] == pytest.approx(0.01)
    # |z| < 1 mm for good once e^{-t} < 0.1 (last excursion just before ln 10)
    assert m["tip_below_1mm_after_s"] == pytest.approx(math.log(10), abs=0.16)
    assert m["max_abs_tip_after_1p5s_m"] <= 0.01 * math.exp(-1.5) + 1e-12
    assert m["peak_abs_torque_nm"] == 0.5
    assert m["torque_energy"] == pytest.approx(0.25 * 10.0, rel=1e-3)


def test_overshoot_and_not_settled():
    t = np.linspace(0, 2, 2001)
    td = 1.0
    theta = np.where(t < 1, 1.1 * t, 1.1)          # overshoots 10 % and stays there
    m = compute_metrics(t, theta, td, np.zeros_like(t), np.zeros_like(t))
    assert m["overshoot_pct"] == pytest.approx(10.0)
    assert m["settling_time_s"] is None            # never back in the band
    assert m["steady_state_error_rad"] == pytest.approx(0.1)


# -- continuity: a metric that moves by O(h) when the trajectory moves by O(h) -------------
#
# The band-exit times are read on the linear interpolant of the samples, so their error
# against the continuous trajectory's crossing is the interpolant's: |f - f_lin| <= dt^2/8
# max |f''| over the period, i.e. a time error <= dt^2/8 max|f''| / |f'| at the crossing.
# Snapped to the next sample (as before #20), a 1e-5 change moved them by 0 or a whole period.

def _interp_time_error(dt, fpp_max, fp_cross):
    return dt * dt / 8.0 * fpp_max / abs(fp_cross)


def test_settling_of_a_first_order_step_is_the_exact_crossing_and_moves_by_o_h():
    # theta = θd (1 - e^{-t/τ}): |θ - θd| = 0.02 θd at t = τ ln 50, exactly
    dt, td = 1e-3, math.pi / 12
    t = np.arange(0, 3.0, dt)
    for tau_c in (0.2, 0.2 * (1 + 1e-5)):
        m = compute_metrics(t, td * (1 - np.exp(-t / tau_c)), td, np.zeros_like(t), np.zeros_like(t))
        # f = θd e^{-t/τ} - band: f' = -f/τ and f'' = f/τ² with f = 0.02 θd at the crossing
        band = 0.02 * td
        bound = _interp_time_error(dt, band / tau_c**2 * math.exp(dt / tau_c), band / tau_c) + 1e-15
        assert abs(m["settling_time_s"] - tau_c * math.log(50)) <= bound
    # the two differ by τ h ln 50 = 7.8e-6 s, to within both interpolation errors (f''/f' = 1/τ,
    # 6e-7 s each; e^{dt/τ} < 1.01)
    a = compute_metrics(t, td * (1 - np.exp(-t / 0.2)), td, np.zeros_like(t), np.zeros_like(t))
    b = compute_metrics(t, td * (1 - np.exp(-t / (0.2 * (1 + 1e-5)))), td, np.zeros_like(t), np.zeros_like(t))
    change = b["settling_time_s"] - a["settling_time_s"]
    assert abs(change - 0.2 * 1e-5 * math.log(50)) <= 2 * _interp_time_error(dt, 1.0 / 0.2, 1.0) * 1.01


def _second_order(t, w, zeta=0.3):
    wd = w * math.sqrt(1 - zeta * zeta)
    e = np.exp(-zeta * w * t)
    return 1.0 - e * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta * zeta) * np.sin(wd * t))


def test_settling_of_an_underdamped_step_scales_with_time():
    # θ(t; ω(1+h)) = θ((1+h) t; ω): the continuous settling time is ts(ω)/(1+h), exactly.
    # Sampled at 500 Hz the metric must follow that to within the interpolation error:
    # |θ''| = ω² e^{-ζωt} |cos ω_d t - ζ/√(1-ζ²) sin ω_d t| <= ω²/√(1-ζ²) < 2 ω², |θ'| at the crossing.
    dt, w, h = 2e-3, 2 * math.pi * 2.0, 1e-5
    t = np.arange(0, 5.0, dt)
    a = compute_metrics(t, _second_order(t, w), 1.0, np.zeros_like(t), np.zeros_like(t))["settling_time_s"]
    b = compute_metrics(t, _second_order(t, w * (1 + h)), 1.0, np.zeros_like(t), np.zeros_like(t))["settling_time_s"]
    # θ' at the crossing, from the analytic derivative (central difference at 1e-7 s is ample)
    fp = abs(_second_order(np.array([a + 1e-7]), w)[0] - _second_order(np.array([a - 1e-7]), w)[0]) / 2e-7
    err = _interp_time_error(dt, 2 * w * w, fp)
    assert abs((b - a) - (a / (1 + h) - a)) <= 2 * err
    assert 0.0 < a - b < 2 * a * h            # it moved, by O(h): no tick jump


def test_tip_below_1mm_is_interpolated_too():
    # z = A e^{-σ t} cos ωt: its last exit from |z| < 1 mm lies between two samples, and the
    # metric moves by O(h) under a time scaling of the trajectory
    dt, A, sig, w, h = 2e-3, 0.02, 1.3, 2 * math.pi * 3.3, 1e-5
    t = np.arange(0, 6.0, dt)
    def tip(s):
        return compute_metrics(t, np.full_like(t, 0.1), 0.1, A * np.exp(-sig * s * t) * np.cos(w * s * t),
                               np.zeros_like(t))["tip_below_1mm_after_s"]
    a, b = tip(1.0), tip(1 + h)
    assert 0.0 < a - b < 2 * a * h
