"""Explicit vs exact ZOH agreement, stability limit, divergence, bad parameters."""

import math

import numpy as np
import pytest

from rtctl.core.errors import ConfigError, SimulationDiverged
from sim_backend.integrators import PAPER_DT, ExplicitIntegrator, ZOHPropagator
from sim_backend.model import LinkModel
from sim_backend.params import PAPER, ROTFLEX, LinkParams


def torque(k):
    """A 1 kHz command sequence with steps and a sweep (exercises the ZOH switch)."""
    return 0.05 * math.sin(2 * math.pi * 1.3 * k * 1e-3) + (0.02 if k % 200 < 100 else -0.02)


@pytest.mark.parametrize("params", [PAPER, ROTFLEX], ids=["paper", "rotflex"])
def test_integrators_agree_over_2s(params):
    m = LinkModel(params)
    x0 = m.initial_state(0.01)
    zoh, ex = ZOHPropagator(m, 1e-3), ExplicitIntegrator(m, 1e-3)
    zoh.reset(x0)
    ex.reset(x0)
    assert ex.substeps == 27 and ex.dt <= PAPER_DT
    d_th = d_z = 0.0
    z_scale = 0.0
    for k in range(2000):
        zoh.advance(torque(k))
        ex.advance(torque(k))
        d_th = max(d_th, abs(zoh.x[0] - ex.x[0]))
        d_z = max(d_z, abs(zoh.x[m.N] - ex.x[m.N]))
        z_scale = max(z_scale, abs(zoh.x[m.N]))
    assert abs(zoh.x[0]) > 0.1                     # it rotated
    assert d_th < 1e-4 * max(1.0, abs(zoh.x[0]))
    assert d_z < 1e-3 * z_scale
    assert zoh.t == pytest.approx(2.0) and ex.t == pytest.approx(2.0)


def test_explicit_is_second_order_in_dt():
    m = LinkModel(PAPER)
    x0 = m.initial_state(0.01)
    ref = ZOHPropagator(m, 1e-3)
    ref.reset(x0)
    errs = []
    exs = [ExplicitIntegrator(m, 1e-3, dt) for dt in (1e-4, 5e-5)]
    for e in exs:
        e.reset(x0)
    for k in range(300):
        ref.advance(torque(k))
        for e in exs:
            e.advance(torque(k))
    for e in exs:
        errs.append(abs(e.x[m.N] - ref.x[m.N]))
    assert 3.0 < errs[0] / errs[1] < 5.0


def test_explicit_dt_above_stability_limit_is_rejected():
    m = LinkModel(PAPER)
    limit = 2.0 / m.max_omega()
    ExplicitIntegrator(m, 1e-3, 0.99 * limit)      # fine
    with pytest.raises(ConfigError, match=r"stability limit 2/omega_max = 0\.000195"):
        ExplicitIntegrator(m, 1e-3, 1.01 * limit)
    m76 = LinkModel(PAPER.with_overrides(segments=76))
    with pytest.raises(ConfigError, match="76 segments"):
        ExplicitIntegrator(m76, 1e-3, PAPER_DT)    # Δy/4 needs a 16× smaller step


@pytest.mark.filterwarnings("ignore:overflow:RuntimeWarning", "ignore:invalid:RuntimeWarning")
def test_explicit_divergence_raises_with_time_and_state():
    m = LinkModel(PAPER)
    m.max_omega = lambda: 1.0                      # defeat the guard to get a real blow-up
    ex = ExplicitIntegrator(m, 3e-3, 3e-4)         # 1.5× the true stability limit
    ex.reset(m.initial_state(0.01))
    with pytest.raises(SimulationDiverged) as e:
        for _ in range(100_000):
            ex.advance(0.0)
    msg = str(e.value)
    assert "diverged at t = " in msg and "theta = " in msg and "z(L) = " in msg
    t = float(msg.split("t = ")[1].split(" s")[0])
    assert 0 < t == pytest.approx(ex.t)


@pytest.mark.filterwarnings("ignore:invalid:RuntimeWarning")
def test_zoh_nan_raises_with_time():
    m = LinkModel(PAPER)
    zoh = ZOHPropagator(m, 1e-3)
    zoh.reset(m.initial_state(0.01))
    for _ in range(5):
        zoh.advance(0.0)
    zoh.x[7] = math.nan                            # corrupt one deflection node
    with pytest.raises(SimulationDiverged, match=r"t = 0\.006000 s"):
        zoh.advance(0.0)
    with pytest.raises(SimulationDiverged):
        zoh.step(np.full(m.nx, math.inf), 0.0)
    with pytest.raises(SimulationDiverged):
        zoh.reset(np.full(m.nx, math.nan))


def test_zoh_step_matches_closed_form_rigid_rotation():
    """Straight link, c = 0, held torque: the angular momentum of the whole link
    obeys dH/dt = τ, so J θ + ∫ρ y z dy = τ t²/2 exactly (J = I + ∫ρ y²)."""
    p = PAPER.with_overrides(c=0.0, T=0.0)
    m = LinkModel(p)
    zoh = ZOHPropagator(m, 1e-3)
    x = m.initial_state()
    tau = 0.03
    for _ in range(700):
        zoh.step(x, tau)
    h = p.L / p.segments
    y = np.arange(1, p.segments + 1) * h
    w = np.full(p.segments, h)
    w[-1] = h / 2
    J = p.I + p.rho * np.dot(w, y * y)
    lhs = J * x[0] + p.rho * np.dot(w, y * x[1:p.segments + 1])
    assert lhs == pytest.approx(0.5 * tau * 0.7 ** 2, rel=1e-9)
    assert abs(x[p.segments]) > 1e-4               # and the link did bend


@pytest.mark.parametrize("field,value,limit", [
    ("EI", 0.0, "> 0"), ("EI", -1.0, "> 0"), ("rho", 0.0, "> 0"), ("L", -0.4, "> 0"),
    ("I", 0.0, "> 0"), ("T", -0.1, ">= 0"), ("c", -1.0, ">= 0"), ("segments", 3, ">= 4"),
])
def test_bad_parameters_name_the_parameter_and_limit(field, value, limit):
    with pytest.raises(ConfigError) as e:
        PAPER.with_overrides(**{field: value})
    assert f"link.{field}" in str(e.value) and limit in str(e.value)


def test_bad_parameter_types():
    with pytest.raises(ConfigError, match="segments"):
        LinkParams(EI=1, rho=1, L=1, I=1, segments=4.5)
    with pytest.raises(ConfigError, match="unknown link parameter"):
        PAPER.with_overrides(E=1.0)
    with pytest.raises(ConfigError, match="link.EI"):
        LinkParams(EI=math.nan, rho=1, L=1, I=1)
