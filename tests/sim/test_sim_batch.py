"""BatchSim: M scenarios at once equal M single runs; per-scenario models;
divergence names the scenario."""

import math

import numpy as np
import pytest

from rtctl.core.errors import ConfigError, SimulationDiverged
from sim_backend.batch import BatchSim
from sim_backend.integrators import ZOHPropagator
from sim_backend.model import LinkModel
from sim_backend.params import PAPER

M = 7
TIPS = np.linspace(-0.01, 0.02, M)


def inputs(k):
    return 0.03 * np.sin(0.01 * k + np.arange(M)) + 0.01 * ((k // 37) % 2)


def matvec_roundoff_bound(P, V_steps):
    """Componentwise bound on |x_batch − x_single| after len(V_steps) steps of
    x⁺ = P v, v = [x; u], computed by two different summation orders (GEMM
    blocks vs GEMV, whatever the BLAS does): each product is within
    γ_m |P||v| of exact (m = len(v), γ_m = mε/(1 − mε); FMA only helps), so
    the difference obeys e⁺ = Φ e + δ, |δ| ≤ 2 γ_m |P||v|, and after K steps
    |e_K| ≤ Σ_k |Φ^(K−1−k)| |δ_k| (first order: the γ² terms are ~1e-26).
    Derived from the method, not from one run; a wrong input or propagator is
    off by ~1e-3 of the state, far above it."""
    eps = np.finfo(float).eps
    m = P.shape[1]
    gamma = m * eps / (1 - m * eps)
    Phi, absP = P[:, :-1], np.abs(P)
    bound, power = np.zeros((P.shape[0],) + V_steps[0].shape[1:]), np.eye(P.shape[0])
    for V in reversed(V_steps):                   # Φ^0 for the last step, Φ^1 before it, ...
        bound += np.abs(power) @ (2 * gamma * absP @ np.abs(V))
        power = Phi @ power
    return bound


def assert_within_roundoff(got, want, bound):
    err = np.abs(got - want)
    assert np.all(err <= 1.01 * bound), f"max |diff| / bound = {np.max(err / np.maximum(bound, 1e-300)):.3g}"


def run_both(models, steps, thetas=0.0):
    """The batch and one ZOHPropagator per scenario, same inputs; returns
    (batch, stacked single-run states)."""
    sim = BatchSim(models, 1e-3, M if isinstance(models, LinkModel) else None)
    sim.reset(tips=TIPS, thetas=thetas)
    per = [models] * M if isinstance(models, LinkModel) else models
    singles = []
    for j, m in enumerate(per):
        z = ZOHPropagator(m, 1e-3)
        z.reset(m.initial_state(TIPS[j], thetas))
        singles.append(z)
    V = [[] for _ in per]
    for k in range(steps):
        u = inputs(k)
        sim.advance(u)
        for j, z in enumerate(singles):
            V[j].append(np.append(z.x, u[j])[:, None])
            z.advance(u[j])
    X = np.stack([z.x for z in singles], axis=1)
    bound = np.hstack([matvec_roundoff_bound(m.zoh_matrix(1e-3), V[j]) for j, m in enumerate(per)])
    assert_within_roundoff(sim.X, X, bound)                       # GEMM vs GEMV rounding
    return sim, X


def test_shared_model_batch_equals_single_runs():
    m = LinkModel(PAPER)
    sim, X = run_both(m, 300, thetas=0.1)
    np.testing.assert_allclose(sim.theta, X[0])
    np.testing.assert_allclose(sim.z_tip, X[m.N])
    np.testing.assert_allclose(sim.theta_dot, X[m.n])
    np.testing.assert_allclose(sim.zpp0(), 2 * X[1] / m.h ** 2)
    assert sim.t == pytest.approx(0.3)
    assert sim.energies().shape == (M,)


def test_per_scenario_models():
    models = [LinkModel(PAPER.with_overrides(EI=PAPER.EI * s, I=PAPER.I * (2 - s)))
              for s in np.linspace(0.7, 1.3, M)]
    sim, X = run_both(models, 200)
    np.testing.assert_allclose(sim.zpp0(), [2 * X[1, j] / models[j].h ** 2 for j in range(M)])
    assert np.ptp(sim.z_tip) > 1e-3                # the scenarios really differ


def test_blocked_gemm_with_padding_equals_stacked_path():
    """300 scenarios = 3 GEMM blocks (last one padded) vs the per-scenario path."""
    m = LinkModel(PAPER)
    count = 300
    a, b = BatchSim(m, 1e-3, count), BatchSim([m] * count, 1e-3)
    tips = np.linspace(-0.02, 0.02, count)
    for s in (a, b):
        s.reset(tips=tips)
    rng = np.random.default_rng(5)
    V = []
    for _ in range(50):
        u = 0.05 * rng.standard_normal(count)
        V.append(np.vstack([b.X, u[None, :]]))
        a.advance(u)
        b.advance(u)
    assert_within_roundoff(a.X, b.X, matvec_roundoff_bound(m.zoh_matrix(1e-3), V))
    assert a.X.shape == (m.nx, count) and a.theta.shape == (count,)
    assert np.ptp(a.theta) > 0


def test_scalar_input_and_state_broadcast():
    m = LinkModel(PAPER)
    sim = BatchSim(m, 1e-3, 3)
    sim.reset(m.initial_state(0.01))
    for _ in range(10):
        sim.advance(0.02)
    assert np.allclose(sim.X[:, 0], sim.X[:, 2])


@pytest.mark.filterwarnings("ignore:invalid:RuntimeWarning")
def test_batch_divergence_names_scenario_and_time():
    m = LinkModel(PAPER)
    sim = BatchSim(m, 1e-3, 4)
    sim.reset()
    sim.advance(np.zeros(4))
    u = np.array([0.0, 0.0, math.inf, 0.0])
    with pytest.raises(SimulationDiverged, match=r"scenario 2 diverged at t = 0\.002000 s"):
        sim.advance(u)


def test_batch_bad_arguments():
    m = LinkModel(PAPER)
    with pytest.raises(ConfigError, match="count"):
        BatchSim(m, 1e-3)
    with pytest.raises(ConfigError, match="same number of segments"):
        BatchSim([m, LinkModel(PAPER.with_overrides(segments=20))], 1e-3)
    sim = BatchSim(m, 1e-3, 2)
    with pytest.raises(ConfigError, match="shape"):
        sim.reset(np.zeros((5, 2)))
    with pytest.raises(ConfigError, match="NaN"):
        sim.reset(np.full(m.nx, math.nan))
