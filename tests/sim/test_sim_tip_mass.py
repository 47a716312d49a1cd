"""Tip mass (payload) m_t at y = L: the hub-locked frequencies against the
closed-form clamped-free beam with a tip mass, the FD convergence order, the
hub-free energy balance, and that m_t = 0 is the paper's model to the bit."""

import math

import numpy as np
import pytest

from rtctl.rig.modal import fd_matrices
from sim_backend.commands import frequency_equation_roots
from sim_backend.integrators import ZOHPropagator
from sim_backend.model import LinkModel
from sim_backend.params import PAPER, ROTFLEX

P0 = PAPER.with_overrides(T=0.0, c=0.0)


def tip_mass_lambdas(mu, count=3):
    """Roots of 1 + cos λ cosh λ + μ λ (cos λ sinh λ − sin λ cosh λ) = 0, μ = m_t/(ρ L)."""
    return frequency_equation_roots(math.inf, count, mu)


@pytest.mark.parametrize("tip_mass", [0.005, 0.02, 0.1])
def test_hub_locked_frequencies_match_the_tip_mass_beam(tip_mass):
    mu = tip_mass / (P0.rho * P0.L)
    exact = np.array([(l / P0.L) ** 2 * math.sqrt(P0.EI / P0.rho) / (2 * math.pi) for l in tip_mass_lambdas(mu)])
    errs = {}
    for N in (19, 38, 76):
        f = LinkModel(P0.with_overrides(segments=N, tip_mass=tip_mass)).natural_frequencies_hz("locked", 3)
        errs[N] = np.abs(f - exact) / exact
    assert errs[19][0] < 0.002                       # first mode within 0.2 % at 19 segments
    assert np.all(errs[76] < 0.0015)
    for k in range(3):                               # second order: ≈ 4× per doubling
        assert 3.8 < errs[19][k] / errs[38][k] < 4.2
        assert 3.9 < errs[38][k] / errs[76][k] < 4.1


def test_tip_mass_lowers_the_first_mode_as_the_closed_form_says():
    # 10 g on the ROTFLEX link (65 g): f1 3.30 Hz -> closed form
    p = ROTFLEX.with_overrides(tip_mass=0.010, c=0.0)
    lam = tip_mass_lambdas(0.010 / (p.rho * p.L), 1)[0]
    exact = (lam / p.L) ** 2 * math.sqrt(p.EI / p.rho) / (2 * math.pi)
    f1 = LinkModel(p).natural_frequencies_hz("locked", 1)[0]
    assert exact < 0.95 * ROTFLEX.cantilever_hz(1)
    assert abs(f1 / exact - 1) < 0.002


def test_zero_tip_mass_is_the_papers_matrices_to_the_bit():
    a = fd_matrices(PAPER)
    b = fd_matrices(PAPER.with_overrides(tip_mass=0.0))
    for x, y in zip(a, b):
        assert np.array_equal(x, y)


def test_tip_mass_energy_is_conserved_and_carries_the_payload():
    p = PAPER.with_overrides(c=0.0, tip_mass=0.02)
    m = LinkModel(p)
    x = m.initial_state(tip=0.02)
    x[m.n] = 1.5                                     # hub spinning, link deflected
    # the payload's kinetic energy ½ m_t (L θ̇ + ż_N)² is in E
    e_plain = LinkModel(p.with_overrides(tip_mass=0.0)).energy(x)
    vt = p.L * x[m.n] + x[m.n + m.N]
    assert m.energy(x) - e_plain == pytest.approx(0.5 * 0.02 * vt * vt, rel=1e-12)
    integ = ZOHPropagator(m, 1e-3)
    integ.reset(x)
    e0 = m.energy(integ.x)
    drift = 0.0
    for _ in range(10_000):                          # 10 s, no damping, no input
        integ.advance(0.0)
        drift = max(drift, abs(m.energy(integ.x) / e0 - 1.0))
    assert drift < 1e-9


def test_tip_mass_angular_momentum_follows_the_torque():
    # the θ row of M q̈ + K q = B τ has no stiffness: d/dt (M[0] q̇) = τ exactly
    p = PAPER.with_overrides(c=0.0, T=0.0, tip_mass=0.05)
    m = LinkModel(p)
    integ = ZOHPropagator(m, 1e-3)
    integ.reset(m.initial_state(tip=0.01))
    for _ in range(500):
        integ.advance(0.02)
    h = float(m.M[0] @ integ.x[m.n:])
    assert h == pytest.approx(0.02 * 0.5, rel=1e-9)


def test_tip_mass_is_validated():
    from rtctl.core.errors import ConfigError
    with pytest.raises(ConfigError, match="tip_mass"):
        PAPER.with_overrides(tip_mass=-0.01)


def test_the_fake_hil_link_carries_the_rigs_tip_mass(tmp_path):
    # the fake HIL card builds its link from the rig file: the payload comes for free
    from drivers.quanser.fake_hil import LinkPhysics
    from rtctl.rig import MOTORS
    lab = tmp_path / "lab.toml"
    lab.write_text('extends = "rotflex"\n[link]\ntip_mass = 0.01\n')
    phys = LinkPhysics(MOTORS["srv02"], {"rig": str(lab)}, 1e-3)
    assert phys._on.params.tip_mass == 0.01
    f1 = phys._on.natural_frequencies_hz("locked", 1)[0]
    assert f1 == pytest.approx(LinkModel(ROTFLEX.with_overrides(tip_mass=0.01)).natural_frequencies_hz("locked", 1)[0])
    assert f1 < 0.8 * ROTFLEX.cantilever_hz(1)
