"""HIFTC (9)-(26) pinned to hand-computed values; projection; V2_dot sign; exact inverse."""

import math
import random

import pytest
from hypothesis import given, settings, strategies as st

from rtctl.actuation.base import ActuatorPath
from rtctl.actuation.hysteresis import BoucWenParams, HysteresisWrapper
from rtctl.control.gains import HIFTCGains, hiftc_gains
from rtctl.control.hiftc import HIFTC
from rtctl.core.state import State

PI12 = math.pi / 12


def _state(theta=0.0, theta_dot=0.3, z_tip=0.01, theta_d=PI12):
    return State(theta=theta, theta_dot=theta_dot, theta_d=theta_d, z_tip=z_tip)


def test_paper_preset_equals_dataclass_defaults():
    assert hiftc_gains() == HIFTCGains()


def test_first_step_20_21_and_inverse_9_12_hand_values():
    # eps = 1 makes (10)-(11) solvable by hand on the loading branch:
    # zeta_d = (1 - exp(-(s1+s2) u_fd)) / (s1+s2) for u_fd rising from 0.
    c = HIFTC(HIFTCGains(eps=1.0))
    v = c.step(_state(), 0.5, 0.0)
    th_e = -PI12
    u_a = 1.0 * 0.3 + 0.05 * th_e                                     # u_a
    assert u_a == pytest.approx(0.2869100306100403, rel=1e-14)
    r = 0.7 + 0.5 * math.exp(-0.2 * 0.5)                              # r(t)
    z1 = 1.0 + 1 / (4 * 0.8) * (0.1 * 0.01 ** 2 + (0.2 + 0.0038 * 0.05) * 0.3 ** 2
                                + 4.5 * th_e ** 2 + 0.3 ** 2 / math.sqrt(u_a ** 2 * 0.3 ** 2 + r ** 2))  # (21)
    assert c.z1 == pytest.approx(z1, rel=1e-14)
    assert z1 == pytest.approx(1.1263537, abs=1e-6)   # by hand: 1 + 0.404332/3.2
    u_fd = -1.0 * z1 * u_a                                             # (20), stabilising sign
    assert c.u_fd == pytest.approx(u_fd, rel=1e-14)
    assert u_fd < 0   # hub is below theta_d but moving up fast: u_a > 0 brakes
    # u_fd falls from 0: sgn = -1, zeta_d < 0, eps = 1: h_d = 1 - (s1 + s2)|zeta_d|,
    # so zeta_d = -(1 - exp(-(s1+s2)|u_fd|)) / (s1+s2)
    zd = -(1 - math.exp(-1.8 * -u_fd)) / 1.8
    assert c.zeta_d == pytest.approx(zd, abs=1e-8)   # RK4, H_MAX = 0.02
    assert v == pytest.approx(u_fd / 0.32 - (0.32 / 0.32) * c.zeta_d, rel=1e-14)   # (9)
    assert v == pytest.approx(u_fd / 0.32 - zd, abs=1e-8)
    assert 0.32 * v + 0.32 * c.zeta_d == pytest.approx(c.u_fd, rel=1e-12)   # (12) u_fd = mu_hat^T N_d
    assert [s.name for s in c.signals] == ["u_a", "u_fd", "zeta_d", "rho_hat", "h_hat", "mu1_hat", "mu2_hat",
                                           "p_norm"]
    assert c.signal_values() == [c.u_a, c.u_fd, c.zeta_d, 1.0, 0.3, 0.32, 0.32, 0.0]


def test_loading_branch_of_10_11():
    c = HIFTC(HIFTCGains(eps=1.0))
    c.step(_state(theta_dot=-0.3), 0.0, 0.0)   # u_a < 0 -> u_fd > 0 rising
    assert c.u_fd > 0
    assert c.zeta_d == pytest.approx((1 - math.exp(-1.8 * c.u_fd)) / 1.8, abs=1e-8)


def test_literal_sign_is_the_opposite():
    a = HIFTC(HIFTCGains())
    b = HIFTC(HIFTCGains(sign="literal"))
    a.step(_state(), 0.1, 0.0)
    b.step(_state(), 0.1, 0.0)
    assert b.u_fd == pytest.approx(-a.u_fd, rel=1e-15)


def test_rbf_17_hand_values():
    g = HIFTCGains(rbf_centres=((0.0, 0.0), (1.0, -0.5)), rbf_widths=(1.5, 0.5))
    c = HIFTC(g)
    H = [0.0, 0.0]
    c.rbf(0.5, 0.1, H)
    assert H[0] == pytest.approx(math.exp(-(0.25 + 0.01) / 2.25), rel=1e-15)
    assert H[1] == pytest.approx(math.exp(-(0.25 + 0.36) / 0.25), rel=1e-15)


def test_adaptive_laws_22_25_forward_euler_hand_values():
    c = HIFTC(HIFTCGains())
    x = _state()
    c.step(x, 0.0, 0.0)                  # rates from tick 0 ...
    u_a, z1, H0 = c.u_a, c.z1, list(c.H)
    mu = (0.32, 0.32)
    dt = 1e-3
    c.step(x, dt, dt)                    # ... applied over the measured dt at tick 1
    assert c.rho == pytest.approx(1.0 + dt * 0.1 * (z1 * u_a ** 2 - 1.0), rel=1e-14)   # (22)
    assert c.h == pytest.approx(0.3 + dt * 0.1 * (u_a - 0.3), rel=1e-14)              # (23)
    assert (c.mu1, c.mu2) == mu                                 # (24): p_hat(0) = 0 -> no change yet
    p1 = [-dt * 1.0 * u_a * Hi * mu[0] for Hi in H0]            # (25) p_dot = -Gamma_p u_a H mu^T
    assert c.p1 == pytest.approx(p1, rel=1e-14) and c.p2 == pytest.approx(p1, rel=1e-14)
    assert c.p_norm == pytest.approx(math.sqrt(2 * sum(p * p for p in p1)), rel=1e-14)
    u_a1, H1 = c.u_a, list(c.H)
    c.step(x, 2 * dt, dt)
    s = sum(p * h for p, h in zip(p1, H1))                      # p_hat^T H, both columns equal
    assert c.mu1 == pytest.approx(0.32 + dt * 0.5 * u_a1 * s, rel=1e-13)     # (24)
    assert c.mu2 == pytest.approx(c.mu1, rel=1e-15)


def test_leakage_variants_and_floors():
    x = _state(theta_dot=0.0, theta=PI12)   # u_a = 0: only the leakage acts
    paper = HIFTC(HIFTCGains())
    init = HIFTC(HIFTCGains(leak_target="initial"))
    floor = HIFTC(HIFTCGains(rho_min=0.99995, h_min=0.29999))
    for c in (paper, init, floor):
        c.step(x, 0.0, 0.0)
        for k in range(1, 11):
            c.step(x, k * 1e-3, 1e-3)
    assert paper.rho == pytest.approx((1 - 1e-4) ** 10, rel=1e-12)   # leaks toward 0
    assert paper.h == pytest.approx(0.3 * (1 - 1e-4) ** 10, rel=1e-12)
    assert init.rho == 1.0 and init.h == 0.3                          # leaks toward rho0, h0: stays
    assert floor.rho == 0.99995 and floor.h == 0.29999
    ab = HIFTC(HIFTCGains(h_drive="abs_u_a"))
    ab.step(_state(theta_dot=-1.0), 0.0, 0.0)
    ab.step(_state(theta_dot=-1.0), 1e-3, 1e-3)
    assert ab.h > 0.3    # |u_a| drives h_hat up where (23) would drive it down


def test_mu_leak_24_toward_mu0_hand_values_and_off_by_default():
    # u_a = 0 and p_hat = 0: (24) has no drive, only the leak acts
    x = _state(theta_dot=0.0, theta=PI12)
    assert HIFTCGains().kappa_mu == 0.0                     # the paper's (24): no leak
    paper = HIFTC(HIFTCGains())
    leak = HIFTC(HIFTCGains(kappa_mu=2.0, mu0=(0.3, 0.35)))
    for c in (paper, leak):
        c.mu1, c.mu2 = 0.25, 0.38
        c.step(x, 0.0, 0.0)
    assert leak.mu1_rate == pytest.approx(0.5 * -2.0 * (0.25 - 0.3), rel=1e-14)
    assert leak.mu2_rate == pytest.approx(0.5 * -2.0 * (0.38 - 0.35), rel=1e-14)
    dt = 1e-3
    for c in (paper, leak):
        c.step(x, dt, dt)
    assert (paper.mu1, paper.mu2) == (0.25, 0.38)           # no drive, no leak: stays
    assert leak.mu1 == pytest.approx(0.25 + dt * 0.5 * 2.0 * 0.05, rel=1e-14)
    assert leak.mu2 == pytest.approx(0.38 - dt * 0.5 * 2.0 * 0.03, rel=1e-14)


def test_mu_leak_24_with_drive_is_the_drive_minus_the_leak():
    x = _state()
    a = HIFTC(HIFTCGains())
    b = HIFTC(HIFTCGains(kappa_mu=1.5))
    dt = 1e-3
    for c in (a, b):
        for k in range(3):
            c.step(x, k * dt, dt if k else 0.0)
    # the same drive u_a p^T H in both; b's rate adds -Gamma_mu kappa (mu_hat - mu0)
    assert b.mu1 != 0.32
    drive = a.mu1_rate
    assert b.mu1_rate == pytest.approx(drive - 0.5 * 1.5 * (b.mu1 - 0.32), rel=1e-9, abs=1e-15)


def _proj26(xhat, rate, lo, hi, psi):
    """(26) literally, one face at a time, Psi diagonal, P = box."""
    out = list(rate)
    for i in range(len(xhat)):
        for sign, edge in ((1.0, hi[i]), (-1.0, lo[i])):
            on_face = (xhat[i] >= edge) if sign > 0 else (xhat[i] <= edge)
            grad = [0.0] * len(xhat)
            grad[i] = sign
            gd = sum(gj * dj for gj, dj in zip(grad, out))
            if on_face and gd > 0:
                den = sum(gj * psi[j] * gj for j, gj in enumerate(grad))
                out = [dj - psi[j] * grad[j] * gd / den for j, dj in enumerate(out)]
    return out


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(-3, 3), st.floats(-20, 20), st.floats(-0.2, 0.2),
                          st.floats(1e-4, 0.05)), min_size=5, max_size=60),
       st.floats(1.0, 1e4))
def test_projection_keeps_mu_in_box_and_p_in_ball(seq, gain):
    """Adversarial states and huge adaptation gains: mu_hat never leaves its box (26),
    ||p_hat|| never exceeds p_max, and the rate projection is (26) exactly."""
    g = HIFTCGains(gamma_mu=(gain, 3 * gain), gamma_p=gain, p_max=0.7)
    c = HIFTC(g)
    t = 0.0
    for th, thd, z, dt in seq:
        c.step(State(theta=th, theta_dot=thd, theta_d=PI12, z_tip=z), t, dt)
        t += dt
        assert 0.2 <= c.mu1 <= 0.4 and 0.2 <= c.mu2 <= 0.4
        assert c.p_norm <= 0.7 * (1 + 1e-12)
        assert math.sqrt(sum(p * p for p in c.p1 + c.p2)) == pytest.approx(c.p_norm, rel=1e-9, abs=1e-15)
        # the stored mu rate is (26) applied to Gamma_mu u_a p^T H
        s1 = sum(p * h for p, h in zip(c.p1, c.H))
        s2 = sum(p * h for p, h in zip(c.p2, c.H))
        raw = [gain * c.u_a * s1, 3 * gain * c.u_a * s2]
        want = _proj26([c.mu1, c.mu2], raw, g.mu_min, g.mu_max, g.gamma_mu)
        assert [c.mu1_rate, c.mu2_rate] == pytest.approx(want, abs=1e-12)
        # on the ball's surface the p rate has no outward component
        if c.p_norm >= 0.7:
            assert sum(p * q for p, q in zip(c.p1 + c.p2, c.p1_rate + c.p2_rate)) <= 1e-12


def _v2_dot_rigid(sign):
    """One step on the rigid hub (z = 0: EI z''(0) = T z(L) = 0), I theta_ddot = tau (4).
    V2's state part 1/2 I u_a^2 + 1/2 k_theta theta_e^2 (29), its change over one tick."""
    I, dt = 0.0038, 1e-4
    results = []
    for th_e in (-PI12, -0.05, 0.05, PI12):
        c = HIFTC(HIFTCGains(sign=sign, mu0=(0.3, 0.3)))
        path = HysteresisWrapper(ActuatorPath(), BoucWenParams())   # true mu = mu_hat = 0.3
        x = State(theta=PI12 + th_e, theta_dot=0.0, theta_d=PI12)
        tau = path.apply(c.step(x, 0.0, 0.0), 0.0, 0.0)

        def v2(th, thd):
            u_a = 1.0 * thd + 0.05 * (th - PI12)
            return 0.5 * I * u_a ** 2 + 0.5 * 4.5 * (th - PI12) ** 2

        thd1 = x.theta_dot + dt * tau / I                 # semi-implicit Euler of (4)
        th1 = x.theta + dt * thd1
        results.append((v2(th1, thd1) - v2(x.theta, x.theta_dot)) / dt)
        # analytic V2_dot at the tick: u_a (alpha tau + I beta2 theta_dot) + k_theta theta_e theta_dot
        results.append(c.u_a * (1.0 * tau))
    return results


def test_v2_dot_negative_with_stabilising_sign_positive_with_literal():
    assert all(d < 0 for d in _v2_dot_rigid("stabilising"))
    assert all(d > 0 for d in _v2_dot_rigid("literal"))


def test_exact_inverse_cancels_bouc_wen_when_parameters_match():
    """With mu_hat = mu and (sigma1, sigma2, eps) = (beta, chi, n), the exact v-driven
    inverse makes H(v) = u_fd (zeta_d tracks zeta); the paper form (10)-(11) cannot."""
    errs = {}
    for inv in ("exact", "paper"):
        g = HIFTCGains(inverse=inv, mu0=(0.3, 0.3), gamma_mu=(1e-300, 1e-300), sigma1=1.0, sigma2=0.8,
                       eps=1.2, k_theta=40.0)
        c = HIFTC(g)
        hw = HysteresisWrapper(ActuatorPath(), BoucWenParams())
        rng = random.Random(3)
        worst = 0.0
        for k in range(400):
            x = _state(theta=rng.uniform(-0.5, 0.8), theta_dot=rng.uniform(-1, 1), z_tip=0.0)
            u_f = hw.apply(c.step(x, k * 1e-3, 1e-3 if k else 0.0), k * 1e-3, 1e-3)
            worst = max(worst, abs(u_f - c.u_fd) / max(1.0, abs(c.u_fd)))
        errs[inv] = worst
    # exact up to the two RK4 integrations (zeta_d in u_fd, zeta in v; see hysteresis.H_MAX)
    assert errs["exact"] < 1e-5
    assert errs["paper"] > 1e-2


def test_nan_state_gives_nan_and_keeps_estimates():
    c = HIFTC()
    c.step(_state(), 0.0, 0.0)
    before = (c.rho, c.h, c.mu1, c.zeta_d)
    assert math.isnan(c.step(_state(theta_dot=math.nan), 1e-3, 1e-3))
    assert (c.rho, c.h, c.mu1, c.zeta_d) == before


def test_reset_restores_initial_state():
    c = HIFTC()
    for k in range(50):
        c.step(_state(), k * 1e-3, 1e-3 if k else 0.0)
    c.reset()
    fresh = HIFTC()
    assert (c.rho, c.h, c.mu1, c.mu2, c.p_norm, c.zeta_d) == (fresh.rho, fresh.h, fresh.mu1, fresh.mu2, 0.0, 0.0)
    assert c.step(_state(), 0.0, 0.0) == fresh.step(_state(), 0.0, 0.0)
