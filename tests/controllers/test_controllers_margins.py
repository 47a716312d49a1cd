"""Gain, phase and delay margins of the linearised loop (rtctl/control/margins.py, `rtctl margins`)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from rtctl.cli.main import main as cli
from rtctl.cli.commands.margins import loop_of_config
from rtctl.control.margins import LinearLaw, margins, open_loop
from rtctl.rig import Link, MotorDrive

# a hub with a link of negligible mass and very stiff: a rigid inertia J (its modes ~1e7 rad/s,
# damped by c so the closed loop's poles are inside the circle)
J = 0.01
RIGID = Link(EI=1e3, rho=1e-6, L=0.1, I=J, T=0.0, c=1e-3, segments=4)


@pytest.mark.parametrize("kp, kd, rate", [(2.0, 0.2, 2000.0), (50.0, 0.5, 1000.0), (1.0, 0.05, 5000.0)])
def test_pd_around_a_rigid_hub_matches_the_closed_form(kp, kd, rate):
    """L(s) = (kp + kd s)/(J s²): |L| = 1 at ω_c² = (kd² + √(kd⁴ + 4 J² kp²)) / (2 J²), PM = atan(kd ω_c/kp).
    Sampled with a ZOH at T the loop lags a further ω T/2 (the hold's half period) to first order."""
    T = 1.0 / rate
    m = margins(open_loop(RIGID, MotorDrive(None), 0.0, LinearLaw(kp=kp, kd=kd), rate))
    wc = math.sqrt((kd ** 2 + math.sqrt(kd ** 4 + 4 * J ** 2 * kp ** 2)) / (2 * J ** 2))
    pm = math.atan(kd * wc / kp)
    assert m.closed_loop_stable
    assert m.gain_crossover_hz == pytest.approx(wc / (2 * math.pi), rel=2e-3 * wc * T / 0.02)
    assert math.radians(m.phase_margin_deg) == pytest.approx(pm - wc * T / 2, abs=(wc * T) ** 2)
    assert m.delay_margin_s == pytest.approx(pm / wc - T / 2, rel=0.01)
    # the continuous PD has no gain margin; the sampled one only at Nyquist, far out
    assert m.gain_margin_db > 20.0 and not math.isfinite(m.gain_margin_low_db)


def test_a_loop_gain_scaled_past_its_margin_goes_unstable():
    """The rigid PD at 2 kHz: a pure delay of the delay margin puts a closed-loop pole on the circle."""
    rate = 2000.0
    ol = open_loop(RIGID, MotorDrive(None), 0.0, LinearLaw(kp=2.0, kd=0.2), rate)
    m = margins(ol)
    w = 2 * math.pi * m.gain_crossover_hz
    L = ol.L(np.array([w]))[0] * np.exp(-1j * w * m.delay_margin_s)
    assert L == pytest.approx(-1.0, abs=1e-6)


@pytest.fixture(scope="module")
def rotflex():
    ol, lines = loop_of_config("rotflex")
    return ol, lines, margins(ol)


def test_the_shipped_rotflex_set_has_finite_margins(rotflex):
    ol, lines, m = rotflex
    assert m.closed_loop_stable
    assert 3.0 < m.gain_margin_db < 30.0 and 20.0 < m.phase_margin_deg < 90.0
    assert 0.0 < m.delay_margin_s < 0.05 and math.isfinite(m.gain_margin_low_db)
    assert "Kalman" in lines[1] and "strain feedback" in lines[0]


@pytest.mark.parametrize("which", ["gain_margin_db", "gain_margin_low_db"])
def test_the_rotflex_gain_margins_are_where_the_closed_loop_turns_unstable(rotflex, which):
    ol, _lines, m = rotflex
    db = getattr(m, which)

    def stable(scale_db):
        k = 10 ** (scale_db / 20)
        return np.abs(dataclasses.replace(ol, C=k * ol.C).closed_loop_poles()).max() < 1.0

    inside = db - 0.3 if db > 0 else db + 0.3
    outside = db + 0.3 if db > 0 else db - 0.3
    assert stable(inside) and not stable(outside)


def test_margins_cli_prints_them_after_the_lyapunov_conditions(capsys):
    assert cli(["margins", "--config", "rotflex"]) == 0
    out = capsys.readouterr().out
    assert out.index("Lemma 4") < out.index("phase margin")
    assert "gain margin" in out and "delay margin" in out and "closed loop   stable" in out


def test_margins_of_a_controller_without_hiftc_gains_is_one_line(capsys):
    assert cli(["margins", "--config", "rotflex", "--controller", "pdc"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rtctl: error:") and "Traceback" not in err


def test_late_sensors_the_filter_models_are_late_in_the_plant_too():
    """serial-rotflex's filter reads its sensors one period late: linearised with the plant's
    samples a period late as well, the loop is stable (without them it would not be: the
    filter's model and the plant would disagree by a period)."""
    ol, lines = loop_of_config("serial-rotflex-one-filter")     # (the serial preset until 25 Dec 2026)
    m = margins(ol)
    assert "sensors one sample late" in lines[1] and m.closed_loop_stable
    assert 0.0 < m.phase_margin_deg < 90.0 and 0.0 < m.delay_margin_periods < 2.0


def test_margins_takes_the_shared_config_option_and_the_old_positional_with_a_note(capsys):
    assert cli(["margins", "rotflex"]) == 0
    err = capsys.readouterr().err
    assert "--config rotflex" in err and err.count("\n") == 1
    assert cli(["margins"]) == 2
    assert "margins needs a run config" in capsys.readouterr().err


@pytest.mark.parametrize("mode_noise", [None, 0.0])
def test_sample_kick_is_the_filters_own_jump_on_one_encoder_count(mode_noise):
    """rotflex's filter stepped twice from one state, the encoder one count apart: the estimate's
    difference is sample_kick's (the current-estimate update is linear in the sample)."""
    from rtctl.core.plant import Measurement
    from rtctl.core.registry import create_plant
    from rtctl.estimation.estimator import build_estimator
    from rtctl.run.config import load_run_config
    from rtctl.study.sensitivity import count_kick
    over = None if mode_noise is None else {"estimator.kalman.mode_noise": mode_noise}
    cfg = load_run_config("rotflex-one-filter", over)
    plant = create_plant("sim", {k: v for k, v in cfg.plant.factory_config().items() if k != "name"})
    est = build_estimator(cfg.estimator, plant.describe(), cfg.run.rate_hz)
    dt, count = 1.0 / cfg.run.rate_hz, 2 * math.pi / 4096
    est.reset()
    est.update(Measurement(theta=0.25, strain_v=0.1), 0.0, 0.0)          # primes the filter
    est.input(type("A", (), {"volts": 0.3, "torque_nm": 0.0})())
    saved = np.array(est.S, copy=True)
    out = []
    for theta in (0.25, 0.25 + count):
        est.S[:] = saved
        st = est.update(Measurement(theta=theta, strain_v=0.1), dt, dt)
        out.append((st.theta, st.theta_dot, st.zpp0))
    k = count_kick("rotflex-one-filter", over)
    got = [b - a for a, b in zip(*out)]
    # round-off of each run's predict-correct step and output O s, from its operands
    # (γ_m times the sizes of the summed terms), twice (two runs), plus the kick's own O K e
    d = est.design
    A, B, K, _ = d.gains(dt)
    s0 = np.abs(saved[:d.ns])
    pred = np.abs(A) @ s0 + np.abs(B) * 0.3
    y = np.array([0.25 + count, 0.1])
    upd = pred + np.abs(K) @ (y + np.abs(d.C) @ pred)
    gamma = (d.ns + 4) * np.finfo(float).eps
    for r, g, want in zip((0, 1, 4), got, (k.theta, k.theta_dot, k.zpp0)):
        Or = np.abs(d.O[r])
        bound = 2 * gamma * 2 * (Or @ upd) + gamma * (Or @ np.abs(K[:, 0])) * count
        assert abs(g - want) <= bound
    assert k.tau == k.tau_p + k.tau_d + k.tau_strain
