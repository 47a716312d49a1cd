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
