"""Energy: conservation (c = 0, τ = 0), the balance dE/dt = τθ̇ − c∫q̇², the
hub equation (4), and the discrete energy against the continuum integral."""

import math

import numpy as np
import pytest

from sim_backend.integrators import ExplicitIntegrator, ZOHPropagator
from sim_backend.model import LinkModel
from sim_backend.params import PAPER

TIP = 0.01


def paper_energy(p, x, N):
    """E = ½Iθ̇² + ½∫ρq̇² + ½∫EI z''² + ½∫T z'², written out here with the
    trapezoidal rule and ghost points (z_{-1} = z_1, z_{N+1} = 2z_N − z_{N−1})."""
    h = p.L / N
    y = np.arange(N + 1) * h
    z = np.concatenate([[0.0], x[1:N + 1]])
    zd = np.concatenate([[0.0], x[N + 2:]])
    qd = y * x[N + 1] + zd
    trap = np.full(N + 1, h)
    trap[0] = trap[-1] = h / 2
    zg = np.concatenate([[z[1]], z, [2 * z[N] - z[N - 1]]])
    zpp = (zg[2:] - 2 * zg[1:-1] + zg[:-2]) / h ** 2
    zp = np.diff(z) / h
    return (0.5 * p.I * x[N + 1] ** 2 + 0.5 * p.rho * np.dot(trap, qd ** 2)
            + 0.5 * p.EI * np.dot(trap, zpp ** 2) + 0.5 * p.T * h * np.dot(zp, zp))


def test_discrete_energy_is_the_papers_energy():
    m = LinkModel(PAPER)
    rng = np.random.default_rng(1)
    x = rng.standard_normal(m.nx) * 1e-2
    # Both are sums of ~nx products of the same terms, in different orders (BLAS
    # quadratic form vs written-out trapezoid): each is within γ_(nx+5) of the
    # sum of the terms' sizes (_abs_quadratic; K's assembly adds as much again), so
    # 4 (nx + 5) ε Ē bounds the difference, ~7e-14 E here (no cancellation for a
    # random state), whatever the BLAS.
    bound = 4 * (m.nx + 5) * np.finfo(float).eps * _abs_quadratic(x, m.n, m.M, m.K)
    assert abs(m.energy(x) - paper_energy(PAPER, x, PAPER.segments)) <= bound


def test_static_shape_energy_converges_to_continuum():
    # z = z_tip (3ξ² − ξ³)/2:  ∫EI z''² = 3 EI z_tip²/L³,  ∫T z'² = 1.2 T z_tip²/L
    p = PAPER
    exact = 0.5 * (3 * p.EI * TIP ** 2 / p.L ** 3 + 1.2 * p.T * TIP ** 2 / p.L)
    errs = []
    for N in (19, 38, 76):
        m = LinkModel(p.with_overrides(segments=N))
        errs.append(abs(m.energy(m.initial_state(TIP)) - exact) / exact)
    assert errs[0] < 0.01
    assert errs[1] < errs[0] / 3 and errs[2] < errs[1] / 3


def test_rigid_kinetic_energy():
    p = PAPER
    m = LinkModel(p.with_overrides(segments=76))
    x = np.zeros(m.nx)
    x[m.n] = 2.0                                   # θ̇ = 2 rad/s, straight link
    exact = 0.5 * (p.I + p.rho * p.L ** 3 / 3) * 4.0
    assert abs(m.energy(x) - exact) / exact < 1e-4


def max_energy_drift(make_integrator, seconds=10.0):
    """c = 0, τ = 0 from the static tip shape: max |E(t) − E(0)|/E(0) and the
    tip trace."""
    m = LinkModel(PAPER.with_overrides(c=0.0))
    x0 = m.initial_state(TIP)
    e0 = m.energy(x0)
    integ = make_integrator(m)
    integ.reset(x0)
    drift, tips = 0.0, []
    for _ in range(round(seconds * 1000)):
        integ.advance(0.0)
        drift = max(drift, abs(m.energy(integ.x) - e0) / e0)
        tips.append(integ.x[m.N])
    assert integ.t == pytest.approx(seconds)
    assert min(tips) < -0.5 * TIP                  # it oscillates
    return drift


def test_energy_conserved_explicit_10s():
    assert max_energy_drift(lambda m: ExplicitIntegrator(m, 1e-3)) <= 1e-3


def test_energy_conserved_exact_propagator_10s():
    assert max_energy_drift(lambda m: ZOHPropagator(m, 1e-3)) <= 1e-9


def _power_independent(p, x, N, tau):
    """τθ̇ − c∫q̇², ∫ by the trapezoidal rule (q̇ = yθ̇ + ż, q̇(0) = 0)."""
    h = p.L / N
    y = np.arange(N + 1) * h
    qd = y * x[N + 1] + np.concatenate([[0.0], x[N + 2:]])
    trap = np.full(N + 1, h)
    trap[0] = trap[-1] = h / 2
    return tau * x[N + 1] - p.c * np.dot(trap, qd ** 2)


def _abs_quadratic(y, n, M, K):
    """½|q̇|ᵀ|M||q̇| + ½|q|ᵀ|K||q|: the size of the terms summed in E(y), which
    bounds its round-off (γ_n of that sum, with cancellation)."""
    q, qd = np.abs(y[:n]), np.abs(y[n:])
    return 0.5 * qd @ np.abs(M) @ qd + 0.5 * q @ np.abs(K) @ q


def test_energy_balance_with_damping_and_torque():
    """∇E·ẋ = τθ̇ − c∫q̇² at states along a ZOH run, ẋ = A x + B τ.

    E is a quadratic form, so (E(x + s ẋ) − E(x − s ẋ))/(2s) is ∇E·ẋ exactly in
    exact arithmetic — no step-size truncation, no matrix exponential. What is
    left is round-off, bounded from the operands (not from one run): 8·nx·ε ×
    (the terms of the two energies / 2s, the elastic-kinetic exchange K q·q̇
    through the computed M⁻¹ inside A, amplified by cond(M), and the terms of
    the power). The bound is ~1e-9 W against powers of 1e-5–1e-1 W; damping on
    ż only is off by 1e-6–1e-2 W, so a wrong balance fails by > 1000×.
    """
    p = PAPER.with_overrides(c=0.4)                # 10× the paper's damping: a visible loss
    m = LinkModel(p)
    n = m.n
    eps = np.finfo(float).eps
    minv_norm = np.linalg.norm(np.linalg.inv(m.M), 2)
    cond_m = np.linalg.cond(m.M)
    zoh = ZOHPropagator(m, 1e-3)
    zoh.reset(m.initial_state(TIP))
    checked = 0
    for k in range(400):
        tau = 0.05 * math.sin(0.02 * k) + (0.03 if (k // 50) % 2 else -0.03)
        if k % 40 == 7:
            x = zoh.x.copy()
            q, qd = x[:n], x[n:]
            xdot = m.A @ x + m.B * tau
            s = float(np.linalg.norm(x) / np.linalg.norm(xdot))
            dE = (m.energy(x + s * xdot) - m.energy(x - s * xdot)) / (2 * s)
            pw = _power_independent(p, x, p.segments, tau)
            power_terms = abs(tau * qd[0]) + np.abs(qd) @ np.abs(m.C) @ np.abs(qd)
            # two orders of the same ~nx-term sum (C's assembly, the trapezoid): 4 γ_(nx+2)
            assert abs(m.power(x, tau) - pw) <= 4 * (m.nx + 2) * eps * power_terms
            assert abs(pw) > 1e-6
            exchange = (cond_m * minv_norm * np.linalg.norm(m.M @ qd)
                        * np.linalg.norm(m.K @ q + m.C @ qd - m.Bq * tau))
            evaluation = (_abs_quadratic(x + s * xdot, n, m.M, m.K)
                          + _abs_quadratic(x - s * xdot, n, m.M, m.K)) / (2 * s)
            bound = 8 * m.nx * eps * (exchange + evaluation + power_terms)
            assert abs(dE - pw) <= bound
            # The check can fail: damping on ż only (not on q̇ = yθ̇ + ż).
            h = p.L / p.segments
            trap = np.full(p.segments, h)
            trap[-1] = h / 2
            wrong = tau * qd[0] - p.c * np.dot(trap, qd[1:] ** 2)
            assert abs(dE - wrong) > 1000 * bound
            loss = tau * qd[0] - pw
            assert loss > 0                        # damping removes energy
            checked += 1
        zoh.advance(tau)
    assert checked == 10


def test_energy_balance_integrated_over_a_run():
    """E(t) − E(0) = ∫(τθ̇ − c∫q̇²)dt along a ZOH trajectory (fine Simpson grid)."""
    p = PAPER
    m = LinkModel(p)
    sub = 40
    fine = ZOHPropagator(m, 1e-3 / sub)
    fine.reset(m.initial_state(TIP))
    e0 = m.energy(fine.x)
    total = 0.0
    for k in range(300):
        tau = 0.04 * math.cos(0.03 * k)
        pw = [_power_independent(p, fine.x, p.segments, tau)]
        for _ in range(sub):
            fine.advance(tau)
            pw.append(_power_independent(p, fine.x, p.segments, tau))
        h = 1e-3 / sub
        total += h / 3 * (pw[0] + pw[-1] + 4 * sum(pw[1:-1:2]) + 2 * sum(pw[2:-1:2]))
    change = m.energy(fine.x) - e0
    assert abs(change) > 1e-4
    assert abs(change - total) <= 2e-3 * abs(change)


def test_hub_equation_4():
    """The θ row of the assembled system is I θ̈ = EI z''(0) + T z(L) + τ (4)."""
    p = PAPER
    m = LinkModel(p)
    rng = np.random.default_rng(3)
    for _ in range(5):
        x = rng.standard_normal(m.nx) * 1e-2
        tau = float(rng.standard_normal())
        thdd = (m.A @ x + m.B * tau)[m.n]
        h = p.L / p.segments
        expected = (p.EI * 2 * x[1] / h ** 2 + p.T * x[p.segments] + tau) / p.I
        assert abs(thdd - expected) <= 1e-9 * abs(expected)
